"""docker-compose.yml, checked without Docker: parsed, then its commands run as processes."""

from __future__ import annotations

import subprocess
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


def localise(command: list[str], port: int, out: Path, certs: Path | None = None) -> list[str]:
    """A service's command line as a local process: loopback instead of the router's name,
    and the certificate volume ``/certs`` at ``certs``."""
    head = {"swarm": [sys.executable, "-m", "swarm_runtime.cli"], "python": [sys.executable]}
    cmd = head.get(command[0], [command[0]]) + list(command[1:])
    for proto in ("tcp", "tls"):
        cmd = [c.replace(f"{proto}/router:", f"{proto}/127.0.0.1:")
               .replace(f"{proto}/0.0.0.0:", f"{proto}/127.0.0.1:") for c in cmd]
    cmd = [c.replace(":7447", f":{port}") if c.startswith(("tcp/", "tls/")) else c for c in cmd]
    if certs is not None:
        cmd = [str(certs) if c == "/certs" else c for c in cmd]
    if "--out" in cmd:
        given = Path(cmd[cmd.index("--out") + 1])
        cmd[cmd.index("--out") + 1] = str(out / given.name if given.suffix else out)
    if "--scenario" in cmd:
        cmd[cmd.index("--scenario") + 1] = str(ROOT / flag(cmd, "--scenario"))
    return cmd


def run_as_processes(services: dict, out: Path, certs: Path | None = None,
                     horizon: float | None = None) -> None:
    """Run compose services as local processes, in compose's order (a one-shot certs
    service to completion, then the router, the world supervised last), and check that
    the run is the reference, bit for bit, and was recorded. ``horizon`` shortens the run
    (every process of the run gets the same --horizon)."""
    port = free_port()
    commands = {name: localise(svc["command"], port, out,
                               certs and certs / mounted_subpath(svc))
                for name, svc in services.items()}
    if "certs" in commands:
        assert subprocess.run(commands.pop("certs"), cwd=ROOT).returncode == 0
    ordered = {"router": commands.pop("router"), **commands}
    if horizon is not None:
        ordered = {name: cmd + (["--horizon", str(horizon)] if name != "router" else [])
                   for name, cmd in ordered.items()}
    s = scenario.load(flag(ordered["world"], "--scenario"))
    launch = launcher.up("", s.agent_ids, out=out, progress=False, commands=ordered)
    assert launch.world_status in (0, 1), launch.message  # 1: tasks not yet due
    v = launch.verdict
    assert v["stop_reason"] == "horizon" and v["counters"]["deadline_misses"] == 0
    d = designs.design(s)
    reference = sim.run_lockstep(d, horizon=horizon)
    assert v["counters"]["ticks"] == len(reference.times) - 1
    arrays = np.load(out / "result.npz")
    assert np.array_equal(arrays["X"], reference.X)
    assert np.array_equal(arrays["X_hat"], reference.X_hat)
    assert (out / "recording.mcap").stat().st_size > 100_000  # the recorder service recorded
    if horizon is None:  # the whole case study: the reference's verdict, task for task
        assert v["ok"] and launch.world_status == 0
        ref_verdict = sim.verdict(reference, d)
        for a, b in zip(v["tasks"], ref_verdict["tasks"]):
            assert a["least_robustness"] == b["least_robustness"]


def mounted_subpath(service: dict) -> str:
    """The part of the certs volume a service mounts at /certs ("" for all of it)."""
    for v in service.get("volumes", []):
        if isinstance(v, dict) and v.get("target") == "/certs":
            return v.get("volume", {}).get("subpath", "")
        if isinstance(v, str) and v.split(":")[1:2] == ["/certs"]:
            return ""
    return ""


def test_compose_services_run_as_processes_and_reach_the_reference_verdict(compose, tmp_path):
    # Shortened: the whole plain case study over processes is tests/test_runtime.py's.
    run_as_processes(compose["services"], tmp_path / "compose", horizon=1.0)


# --- the secure override -------------------------------------------------------------------

@pytest.fixture(scope="module")
def secure_compose(compose):
    """docker-compose.yml with docker-compose.secure.yml over it, merged as compose does
    for these keys: a command is replaced, volumes and depends_on are added to."""
    override = yaml.safe_load((ROOT / "docker-compose.secure.yml").read_text())
    merged = {name: dict(svc) for name, svc in compose["services"].items()}
    for name, svc in override["services"].items():
        base = merged.setdefault(name, {})
        base["command"] = svc["command"]
        base["volumes"] = list(base.get("volumes", [])) + list(svc.get("volumes", []))
        deps = base.get("depends_on", [])
        deps = dict.fromkeys(deps, {"condition": "service_started"}) if isinstance(
            deps, list) else dict(deps)
        base["depends_on"] = deps | dict(svc.get("depends_on", {}))
    return merged, override


def test_the_secure_override_puts_every_service_on_tls_with_its_certificate(secure_compose):
    merged, override = secure_compose
    assert set(override["services"]) == set(merged)  # nothing left on the plain commands
    assert "certs" in override["volumes"]
    merged = dict(merged)
    certs = merged.pop("certs")
    assert certs["command"][:3] == ["swarm", "certs", "/certs"]
    for name, svc in merged.items():
        cmd = svc["command"]
        assert flag(cmd, "--secure") == "/certs", name
        assert not any(c.startswith("tcp/") for c in cmd), name
        assert svc["depends_on"]["certs"] == {"condition": "service_completed_successfully"}
        # Each service mounts, read-only, only its own identity's directory.
        (mount,) = [v for v in svc["volumes"] if isinstance(v, dict)]
        assert mount["source"] == "certs" and mount["read_only"], name
        assert mounted_subpath(svc) == name, name
        assert flag(cmd, "--run") == flag(merged["world"]["command"], "--run"), name
    assert flag(merged["router"]["command"], "--listen").startswith("tls/")


def test_the_secure_services_run_as_processes_and_reach_the_reference_verdict(
        secure_compose, tmp_path):
    run_as_processes(secure_compose[0], tmp_path / "compose-secure", tmp_path / "certs")
