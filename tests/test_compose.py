"""docker-compose.yml, checked without Docker: parsed, then its commands run as processes."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from swarm_runtime import launcher, scenario, sim
from swarm_runtime import design as designs
from swarm_runtime.transport import free_port

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def compose():
    return yaml.safe_load((ROOT / "docker-compose.yml").read_text())


def flag(command: list[str], name: str) -> str:
    return command[command.index(name) + 1]


def test_compose_has_the_router_the_world_and_every_agent(compose):
    services = compose["services"]
    s = scenario.load(ROOT / flag(services["world"]["command"], "--scenario"))
    assert set(services) == {"router", "world", "recorder"} | {f"agent-{i}" for i in s.agent_ids}
    assert "--recorder" in services["world"]["command"]
    router = services["router"]["command"]
    listen = flag(router, "--listen")
    port = listen.rsplit(":", 1)[1]
    world = services["world"]["command"]
    for name, service in services.items():
        if name == "router":
            continue
        cmd = service["command"]
        assert flag(cmd, "--scenario") == flag(world, "--scenario"), name
        assert flag(cmd, "--run") == flag(world, "--run"), name
        assert flag(cmd, "--connect") == f"tcp/router:{port}", name
        assert "router" in service.get("depends_on", []), name
        if name.startswith("agent-"):
            assert int(flag(cmd, "--id")) == int(name.split("-")[1])
    assert (ROOT / "Dockerfile").exists()


def localise(command: list[str], port: int, out: Path) -> list[str]:
    """A service's command line as a local process: loopback instead of the router's name."""
    head = {"swarm": [sys.executable, "-m", "swarm_runtime.cli"], "python": [sys.executable]}
    cmd = head.get(command[0], [command[0]]) + list(command[1:])
    cmd = [c.replace("tcp/router:", "tcp/127.0.0.1:").replace("tcp/0.0.0.0:", "tcp/127.0.0.1:")
           for c in cmd]
    cmd = [c.replace(":7447", f":{port}") if c.startswith("tcp/") else c for c in cmd]
    if "--out" in cmd:
        given = Path(cmd[cmd.index("--out") + 1])
        cmd[cmd.index("--out") + 1] = str(out / given.name if given.suffix else out)
    if "--scenario" in cmd:
        cmd[cmd.index("--scenario") + 1] = str(ROOT / flag(cmd, "--scenario"))
    return cmd


def test_compose_services_run_as_processes_and_reach_the_reference_verdict(compose, tmp_path):
    port = free_port()
    out = tmp_path / "compose"
    commands = {name: localise(svc["command"], port, out)
                for name, svc in compose["services"].items()}
    # The router first, as compose's depends_on says; the world is supervised last.
    ordered = {"router": commands.pop("router"), **commands}
    s = scenario.load(flag(ordered["world"], "--scenario"))
    launch = launcher.up("", s.agent_ids, out=out, progress=False, commands=ordered)
    assert launch.world_status == 0, launch.message
    v = launch.verdict
    assert v["ok"] and v["counters"]["ticks"] == 500
    reference = sim.run_lockstep(designs.design(s))
    arrays = np.load(out / "result.npz")
    assert np.array_equal(arrays["X"], reference.X)
    assert np.array_equal(arrays["X_hat"], reference.X_hat)
    assert (out / "recording.mcap").stat().st_size > 1_000_000  # the recorder service recorded
    ref_verdict = sim.verdict(reference, designs.design(s))
    for a, b in zip(v["tasks"], ref_verdict["tasks"]):
        assert a["least_robustness"] == b["least_robustness"]
