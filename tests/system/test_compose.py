"""docker-compose.yml, checked without Docker: parsed, then its commands run as processes."""

from __future__ import annotations

import subprocess
import tomllib
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from swarm_runtime.runtime import launcher
from swarm_runtime.core.scenarios import scenario
from swarm_runtime.core import sim
from swarm_runtime.core import design as designs
from swarm_runtime.runtime.transport import free_port

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def compose():
    return yaml.safe_load((ROOT / "docker-compose.yml").read_text())


def flag(command: list[str], name: str) -> str:
    return command[command.index(name) + 1]


# A process's connection flags and the environment variables that stand in for them.
SETTINGS = {"--run": "SWARM_RUN", "--mode": "SWARM_MODE", "--connect": "SWARM_CONNECT"}


def setting(service: dict, name: str) -> str | None:
    """A connection setting of a service: its flag, else its environment's variable."""
    if name in service["command"]:
        return flag(service["command"], name)
    return service.get("environment", {}).get(SETTINGS[name])


def test_compose_has_the_router_the_world_and_every_agent(compose):
    services = compose["services"]
    s = scenario.load(ROOT / flag(services["world"]["command"], "--scenario"))
    assert set(services) == {"router", "world", "recorder"} | {f"agent-{i}" for i in s.agent_ids}
    assert "--recorder" in services["world"]["command"]
    router = services["router"]["command"]
    listen = flag(router, "--listen")
    port = listen.rsplit(":", 1)[1]
    world = services["world"]["command"]
    run = setting(services["world"], "--run")
    assert run == "compose"
    for name, service in services.items():
        if name == "router":
            continue
        cmd = service["command"]
        assert flag(cmd, "--scenario") == flag(world, "--scenario"), name
        assert setting(service, "--run") == run, name
        assert setting(service, "--mode") == "client", name
        assert setting(service, "--connect") == f"tcp/router:{port}", name
        assert "router" in service.get("depends_on", []), name
        if name.startswith("agent-"):
            assert int(flag(cmd, "--id")) == int(name.split("-")[1])
    # An init passes docker stop's SIGTERM on (the world then writes its verdict); the
    # runtime image carries no viewers; the documented command exits with the world's code.
    assert all(svc["init"] is True for svc in services.values())
    # Every service runs the installed package's command; the image has no repository shells.
    assert {tuple(svc["command"][:2]) for svc in services.values()} == {
        ("swarm", "router"), ("swarm", "world"), ("swarm", "record"), ("swarm", "agent")}
    assert {svc["build"]["target"] for svc in services.values()} == {"runtime"}
    assert "AS runtime" in (ROOT / "Dockerfile").read_text()
    assert "up --exit-code-from world" in (ROOT / "docker-compose.yml").read_text()


def localise(service: dict, port: int, out: Path, certs: Path | None = None) -> list[str]:
    """A service's command line as a local process: its environment's connection settings
    as flags, loopback instead of the router's name, and the volume ``/certs`` at ``certs``."""
    command = list(service["command"])
    if command[:2] != ["swarm", "router"]:  # a process of the run (the router: its own flags)
        for name in SETTINGS:
            if name not in command and setting(service, name) is not None:
                command += [name, setting(service, name)]
    assert command[0] == "swarm", command  # the installed package's command, no shell
    cmd = [sys.executable, "-m", "swarm_runtime.cli", *command[1:]]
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
    """Run compose services as local processes, in compose's order (the router, the world
    supervised last), and check that the run is the reference, bit for bit, and was
    recorded. With ``certs``, the certificates are made there first, as the secure
    compose file's header says. ``horizon`` shortens the run (every process of the run gets
    the same --horizon)."""
    port = free_port()
    commands = {name: localise(svc, port, out,
                               certs and certs / cert_directory(svc))
                for name, svc in services.items()}
    if certs is not None:
        scenario_file = flag(commands["world"], "--scenario")
        made = subprocess.run([sys.executable, "-m", "swarm_runtime.cli", "certs", str(certs),
                               scenario_file], cwd=ROOT, capture_output=True, text=True)
        assert made.returncode == 0, made.stderr
    ordered = {"router": commands.pop("router"), **commands}
    if horizon is not None:
        ordered = {name: cmd + (["--horizon", str(horizon)] if name != "router" else [])
                   for name, cmd in ordered.items()}
    s = scenario.load(flag(ordered["world"], "--scenario"))
    launch = launcher.up("", s.agent_ids, out=out, progress=False, commands=ordered)
    # 1: tasks not yet due; 4: they held, but the design is not certified
    assert launch.world_status in (0, 1, 4), launch.message
    v = launch.verdict
    assert v is not None
    assert v.stop_reason == "horizon" and v.counters["deadline_misses"] == 0
    d = designs.design(s, verify=False)  # the numbers, not the verdict on them
    reference = sim.run_lockstep(d, horizon=horizon)
    assert v.ticks == len(reference.times) - 1
    arrays = np.load(out / "result.npz")
    assert np.array_equal(arrays["X"], reference.X)
    assert np.array_equal(arrays["X_hat"], reference.X_hat)
    assert (out / "recording.mcap").stat().st_size > 100_000  # the recorder service recorded
    if horizon is None:  # the whole case study: the reference's verdict, task for task
        assert v.ok and launch.world_status == v.exit_status
        ref_verdict = sim.verdict(reference, d)
        assert v.tasks == ref_verdict.tasks  # every field of every task, least robustness too


CERTS = "./runs/certs/"  # where the secure compose file's header makes the certificates


def cert_directory(service: dict) -> str:
    """The directory under CERTS that a service mounts at /certs ("" if none)."""
    for v in service.get("volumes", []):
        source, target, *mode = v.split(":")
        if target == "/certs":
            assert source.startswith(CERTS) and mode == ["ro"], v
            return source[len(CERTS):]
    return ""


# In the ci tier: every service designs for itself, a slow start (the container tier
# runs the same commands in podman).
@pytest.mark.ci
def test_compose_services_run_as_processes_and_reach_the_reference_verdict(compose, tmp_path):
    # Shortened: the whole plain case study over processes is tests/system/test_runtime.py's.
    run_as_processes(compose["services"], tmp_path / "compose", horizon=1.0)


# --- the secure compose file -------------------------------------------------------------------

@pytest.fixture(scope="module")
def secure_compose():
    return yaml.safe_load((ROOT / "docker-compose.secure.yml").read_text())


def test_the_secure_compose_file_puts_every_service_on_tls_with_its_certificate(
        compose, secure_compose):
    services = secure_compose["services"]
    # The same services as the plain file, built alike; none left on the plain commands.
    assert set(services) == set(compose["services"])
    differ = ("command", "volumes", "environment")
    for name, svc in services.items():
        plain = compose["services"][name]
        assert {k: v for k, v in svc.items() if k not in differ} == {
            k: v for k, v in plain.items() if k not in differ}, name
    # No one-shot service: its exit would end a stack run with --exit-code-from world.
    header = (ROOT / "docker-compose.secure.yml").read_text()
    assert "run --rm --no-deps world swarm certs runs/certs scenarios/paper16.toml" in header
    assert "up --exit-code-from world" in header
    for name, svc in services.items():
        cmd = svc["command"]
        assert flag(cmd, "--secure") == "/certs", name
        assert not any(c.startswith("tcp/") for c in cmd), name
        # Each service mounts, read-only, only its own identity's directory.
        assert cert_directory(svc) == name, name
        if name != "router":
            assert setting(svc, "--run") == flag(services["router"]["command"], "--run"), name
            assert setting(svc, "--connect").startswith("tls/"), name
    assert flag(services["router"]["command"], "--listen").startswith("tls/")
    assert flag(services["router"]["command"], "--run") == "compose-secure"


# In the ci tier: every service designs for itself, a slow start (the container tier
# runs the same commands in podman).
@pytest.mark.ci
def test_the_secure_services_run_as_processes_and_reach_the_reference_verdict(
        secure_compose, tmp_path):
    run_as_processes(secure_compose["services"], tmp_path / "compose-secure", tmp_path / "certs")


# --- swarm compose: the files are its output --------------------------------------------------

def swarm_compose(monkeypatch, capsys, *argv: str) -> tuple[int, str, str]:
    """``swarm compose ARGV`` in the project's directory: exit status, stdout, stderr."""
    from swarm_runtime.cli import main
    monkeypatch.chdir(ROOT)
    code = main(["compose", *argv])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


@pytest.mark.parametrize("name, flags", [("docker-compose.yml", []),
                                         ("docker-compose.secure.yml", ["--secure"])])
def test_the_committed_compose_files_are_what_swarm_compose_writes(monkeypatch, capsys,
                                                                   name, flags):
    code, out, err = swarm_compose(monkeypatch, capsys, "scenarios/paper16.toml", *flags)
    assert code == 0, err
    assert out == (ROOT / name).read_text(encoding="utf-8"), (
        f"{name} is not `swarm compose scenarios/paper16.toml {' '.join(flags)} --out {name}`: "
        "change the generator (swarm_runtime/runtime/compose.py) and write the file again")


def test_swarm_compose_writes_any_scenario_with_the_same_conventions(monkeypatch, capsys,
                                                                     compose, tmp_path):
    from swarm_runtime import __version__
    code, out, err = swarm_compose(monkeypatch, capsys, "scenarios/grid64.toml")
    assert code == 0, err
    services = yaml.safe_load(out)["services"]
    s = scenario.load(ROOT / "scenarios/grid64.toml")
    assert set(services) == {"router", "world", "recorder"} | {f"agent-{i}" for i in s.agent_ids}
    case_study = compose["services"]["world"]
    for name, svc in services.items():
        # built with this scenario's design, under a tag of its own, as the case study's are
        assert svc["build"] == {**case_study["build"], "args": {
            **case_study["build"]["args"], "SCENARIOS": "scenarios/grid64.toml"}}, name
        assert svc["image"] == "swarm-runtime:grid64"
        assert svc["build"]["args"]["VERSION"] == __version__
        if name != "router":
            assert svc["depends_on"] == {"router": {"condition": "service_healthy"}}, name
            assert flag(svc["command"], "--scenario") == "scenarios/grid64.toml", name
        assert svc["environment"] == case_study["environment"], name
    assert flag(services["agent-64"]["command"], "--id") == "64"
    assert services["router"]["healthcheck"] == compose["services"]["router"]["healthcheck"]
    # --out elsewhere: the build context and ./runs are the project's, given from the file.
    target = tmp_path / "deep" / "grid64.yml"
    target.parent.mkdir()
    code, _, err = swarm_compose(monkeypatch, capsys, "scenarios/grid64.toml", "--out",
                                 str(target), "--run", "grid")
    assert code == 0 and str(target) in err
    written = yaml.safe_load(target.read_text())["services"]
    assert (target.parent / written["world"]["build"]["context"]).resolve() == ROOT
    mount = written["world"]["volumes"][0].split(":")
    assert (target.parent / mount[0]).resolve() == ROOT / "runs" and mount[1] == "/app/runs"
    assert flag(written["world"]["command"], "--out") == "runs/grid"
    assert written["world"]["environment"]["SWARM_RUN"] == "grid"


def test_the_router_is_healthy_when_it_accepts_a_connection_on_its_port(compose):
    """The health check's own command, run here against a port that listens and one that
    does not (compose runs it inside the router's container)."""
    import shlex
    import socket
    test = compose["services"]["router"]["healthcheck"]["test"]
    assert test[0] == "CMD-SHELL" and len(test) == 2  # podman-compose 1.0.3 garbles CMD lists
    words = shlex.split(test[1])
    assert words[0] == "python" and "7447" in words[-1]
    with socket.socket() as server:
        server.bind(("127.0.0.1", 0))
        port = server.getsockname()[1]
        probe = [sys.executable, *words[1:-1], words[-1].replace("7447", str(port))]
        server.listen()
        assert subprocess.run(probe, capture_output=True).returncode == 0
    assert subprocess.run(probe, capture_output=True).returncode != 0  # closed now


@pytest.mark.parametrize("argv, says", [
    (["scenarios/no-such.toml"], "scenarios/no-such.toml: cannot read scenario file"),
    (["{tmp}/bad.toml"], "agents: is required"),
    (["{tmp}/paper16.toml"], "not under ./scenarios"),
    (["scenarios/paper16.toml", "--out", "{tmp}/no-such-dir/x.yml"], "No such file"),
])
def test_swarm_compose_refuses_bad_input_in_one_line(monkeypatch, capsys, tmp_path, argv, says):
    (tmp_path / "bad.toml").write_text('[scenario]\nname = "x"\n')
    (tmp_path / "paper16.toml").write_text((ROOT / "scenarios/paper16.toml").read_text())
    code, out, err = swarm_compose(monkeypatch, capsys,
                                   *(a.format(tmp=tmp_path) for a in argv))
    assert code == 2 and out == ""
    assert err.startswith("swarm compose: error: ") and err.count("\n") == 1, err
    assert says in err


# --- the image ------------------------------------------------------------------------------

def test_the_image_runs_as_a_user_and_is_labelled_from_the_package():
    dockerfile = (ROOT / "Dockerfile").read_text()
    runtime = dockerfile.split("AS runtime", 1)[1].split("\nFROM ", 1)[0]
    users = [line.split()[1] for line in runtime.splitlines() if line.startswith("USER ")]
    assert users and users[-1] not in ("root", "0"), users
    for label in ("title", "description", "source", "licenses", "version"):
        assert f"org.opencontainers.image.{label}=" in runtime, label
    # The version is the build argument the compose files pass from the package, not a copy.
    assert 'org.opencontainers.image.version="${VERSION:-unknown}"' in runtime
    from swarm_runtime import __version__
    assert __version__ not in dockerfile
    assert tomllib.loads((ROOT / "pyproject.toml").read_text())["project"][
        "version"] == __version__
    ignored = (ROOT / ".dockerignore").read_text().split()
    for path in (".venv", "runs", ".git", "**/__pycache__", ".pytest_cache", ".hypothesis",
                 ".mypy_cache", ".containers"):
        assert path in ignored, path
