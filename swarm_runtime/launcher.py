"""``swarm up``: the world and every agent as separate OS processes, supervised.

The launcher picks a free loopback port and a fresh run id, starts ``python -m world``
(a Zenoh router listening on that port) and one ``python -m agent`` per agent (clients
connecting to it), passes the world's progress through, and reads the world's verdict.
It never leaves a process behind: children get SIGTERM if the launcher dies
(PR_SET_PDEATHSIG), and on Ctrl-C, on the world's exit or on an error every child is
terminated, then killed.
"""

from __future__ import annotations

import ctypes
import json
import os
import secrets
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from .certs import agent_name, create_authority, identities, identity_files, own_directory

PR_SET_PDEATHSIG = 1


def _die_with_parent() -> None:  # runs in the child between fork and exec
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
    except OSError:
        pass


@dataclass
class Launch:
    """What ``up`` started and how it ended."""

    run: str
    out: Path
    world_status: int | None = None
    agent_status: dict = field(default_factory=dict)
    verdict: dict | None = None
    message: str = ""
    wall_time: float = 0.0
    process_faults: list = field(default_factory=list)


def process_commands(scenario_path: str, agent_ids, run: str, port: int, out: Path,
                     deadline: float, overrides: dict | None = None, record: bool = True,
                     rerun: tuple | None = None, world_flags: list[str] | None = None,
                     python: str = sys.executable,
                     secure: Path | None = None) -> dict[str, list[str]]:
    """The command line of every process of a run on one machine (also used by tests).

    ``secure``: the certificate directory; every process then speaks TLS with its own
    certificate, under the access rules of the scenario's graph.
    """
    endpoint = f"{'tls' if secure else 'tcp'}/127.0.0.1:{port}"
    shared = [arg for k, v in sorted((overrides or {}).items()) for arg in (f"--{k}", str(v))]

    def own(name: str) -> list[str]:  # each process is given only its own certificate
        return ["--secure", str(own_directory(secure, name))] if secure else []

    commands = {"world": [python, "-m", "world", "--scenario", scenario_path, "--run", run,
                          "--listen", endpoint, "--out", str(out), "--deadline", str(deadline),
                          *shared, *own("world"), *(world_flags or []),
                          *(["--recorder"] if record else [])]}
    if record:
        commands["recorder"] = [python, "-m", "tools.recorder", "--scenario", scenario_path,
                                "--run", run, "--connect", endpoint,
                                "--out", str(Path(out) / "recording.mcap"), *shared,
                                *own("recorder")]
        if rerun:
            commands["recorder"] += ["--rerun", *[v for v in rerun if v]]
    for i in agent_ids:
        name = agent_name(i)
        commands[name] = [python, "-m", "agent", "--scenario", scenario_path, "--id", str(i),
                          "--run", run, "--connect", endpoint, *shared, *own(name)]
    return commands


def up(scenario_path: str, agent_ids, out: Path | None = None, port: int | None = None,
       deadline: float = 10.0, progress: bool = True, run: str | None = None,
       commands: dict[str, list[str]] | None = None, overrides: dict | None = None,
       record: bool = True, rerun: tuple | None = None,
       world_flags: list[str] | None = None, secure: Path | str | None = None) -> Launch:
    """Run a scenario as processes and wait for the world's verdict.

    ``secure``: a certificate directory, or "" for a throwaway authority made for this
    run in ``out/certs``.
    """
    from .transport import free_port

    run = run or f"run-{secrets.token_hex(4)}"
    out = Path(out or Path("runs") / run)
    out.mkdir(parents=True, exist_ok=True)
    port = port or free_port()
    if secure == "":  # the world is the router here: no router certificate
        secure = create_authority(out / "certs", identities(agent_ids, router=False),
                                  split=True)
    secure = Path(secure).resolve() if secure else None
    if secure and commands is None:  # every certificate in place before anything starts
        for name in identities(agent_ids, router=False):
            identity_files(secure, name)
    endpoint = f"{'tls' if secure else 'tcp'}/127.0.0.1:{port}"
    own = commands is None  # our own commands: we know the world's endpoint
    commands = commands or process_commands(scenario_path, agent_ids, run, port,
                                            out, deadline, overrides, record, rerun,
                                            world_flags, secure=secure)
    (out / "run.json").write_text(json.dumps({"run": run, "endpoint": endpoint,
                                              "secure": str(secure) if secure else None}))
    launch = Launch(run, out)
    started = time.perf_counter()
    procs: dict[str, subprocess.Popen] = {}
    logs = []
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    try:
        for name, cmd in commands.items():
            if name == "world":
                stderr = None if progress else subprocess.DEVNULL
                procs[name] = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=stderr,
                                               env=env, preexec_fn=_die_with_parent,
                                               start_new_session=True)
            else:
                log = open(out / f"{name}.log", "wb")
                logs.append(log)
                procs[name] = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env,
                                               preexec_fn=_die_with_parent,
                                               start_new_session=True)
        (out / "pids.json").write_text(json.dumps({n: p.pid for n, p in procs.items()}))
        chaos = ProcessFaults(run, endpoint if own else None, procs, commands, out, env, logs,
                              secure)
        try:
            launch.world_status = _supervise(procs, chaos)
        finally:
            launch.process_faults = chaos.close()
        _stop_all(procs, grace=5.0)  # the recorder closes its file at the world's Stop
    except KeyboardInterrupt:
        launch.message = "interrupted (Ctrl-C): every process stopped"
        _stop_all(procs, grace=2.0)
    finally:
        _stop_all(procs, grace=0.0)
        for log in logs:
            log.close()
    launch.agent_status = {n: p.returncode for n, p in procs.items() if n != "world"}
    verdict_file = out / "verdict.json"
    if verdict_file.exists():
        launch.verdict = json.loads(verdict_file.read_text())
    if not launch.message:
        launch.message = _explain(launch)
    launch.wall_time = time.perf_counter() - started
    return launch


def _supervise(procs: dict[str, subprocess.Popen], chaos: "ProcessFaults") -> int:
    """Wait for the world, which ends the run; apply process faults as they fall due."""
    world = procs["world"]
    while world.poll() is None:
        chaos.poll()
        time.sleep(0.02)
    return world.returncode


class ProcessFaults:
    """Applies kill and pause faults to the agents' processes when the world says so.

    The world times every fault and publishes a ``FaultEvent`` (with the record) at its
    start and at its heal, for faults of the scenario and for those sent with ``swarm
    fault``; this is the side that owns the processes, so it sends the signals: kill:
    SIGKILL, healed by starting the agent again with ``--rejoin``; pause: SIGSTOP, healed
    by SIGCONT. What it did, with wall-clock times, goes to ``process_faults.json``.
    """

    def __init__(self, run: str, endpoint: str | None, procs, commands, out: Path, env,
                 logs, secure: Path | None = None):
        from .protocol import Keys
        from .transport import Inbox, open_session
        self.procs, self.commands, self.out, self.env, self.logs = procs, commands, out, env, logs
        self.applied: list[dict] = []
        self.restarted: list[int] = []
        self.session = self.inbox = None
        if endpoint is None:  # processes started from given commands (compose): no faults
            return
        settings = None
        if secure:  # the operator's certificate: it may hear world/faults, nothing more
            from .security import run_settings
            settings = run_settings(secure, "operator", False, run)
        # As patient as the world's start barrier: on a loaded machine it takes a while
        # before the world listens.
        self.session = open_session("client", [endpoint], [], patience=60.0, settings=settings)
        self.inbox = Inbox(self.session)
        self.inbox.subscribe(Keys(run).faults)
        self.connected = False  # the world's token seen: fault events can reach us
        self.inbox.watch_liveliness(Keys(run).world_alive)

    def poll(self) -> None:
        from . import protocol
        from .faults import PROCESS_KINDS, fault_from_json
        while self.inbox is not None and (item := self.inbox.get(0.0)) is not None:
            if item[0] != "data":
                self.connected = self.connected or item[0] == "alive"
                continue
            try:
                event = protocol.decode(item[2])
                fault = fault_from_json(event.record) if isinstance(event, protocol.FaultEvent) \
                    else None
            except ValueError as exc:
                print(f"swarm up: ignored a fault event: {exc}", file=sys.stderr)
                continue
            if fault is not None and fault.kind in PROCESS_KINDS:
                self.apply(fault, event.phase, event.tick)

    def apply(self, fault, phase: str, tick: int) -> None:
        name = agent_name(fault.agent)
        proc = self.procs.get(name)
        if proc is None:
            return
        action = {("kill", "start"): "SIGKILL", ("kill", "heal"): "restart",
                  ("pause", "start"): "SIGSTOP", ("pause", "heal"): "SIGCONT"}[fault.kind, phase]
        # Stamped before the signal: the world may see the loss before this process runs again.
        sent = time.time()
        if action == "restart":
            if proc.poll() is None:
                return  # never died: nothing to restart
            log = open(self.out / f"{name}.log", "ab")
            self.logs.append(log)
            self.procs[name] = subprocess.Popen(
                self.commands[name] + ["--rejoin"], stdout=log, stderr=subprocess.STDOUT,
                env=self.env, preexec_fn=_die_with_parent, start_new_session=True)
            self.restarted.append(self.procs[name].pid)
            (self.out / "pids.json").write_text(json.dumps(
                {n: p.pid for n, p in self.procs.items()} | {"restarted": self.restarted}))
        elif proc.poll() is None:
            proc.send_signal(getattr(signal, action))
        self.applied.append({"agent": fault.agent, "action": action, "tick": tick,
                             "wall_time": sent, "fault": fault.describe()})
        print(f"swarm up: {action} {name} (tick {tick}: {fault.describe()})", file=sys.stderr,
              flush=True)

    def close(self) -> list[dict]:
        from .transport import close_quietly
        if self.session is not None and not self.connected:
            print("swarm up: the supervisor never saw the world's liveliness token, so it was "
                  "not connected to the run and could apply no process fault", file=sys.stderr)
        for proc in self.procs.values():  # nobody stays stopped
            if proc.poll() is None:
                proc.send_signal(signal.SIGCONT)
        if self.session is not None:
            close_quietly(self.session)
        (self.out / "process_faults.json").write_text(json.dumps(self.applied, indent=2))
        return self.applied


def _stop_all(procs: dict[str, subprocess.Popen], grace: float) -> None:
    """SIGTERM whoever is still running, wait up to ``grace`` s, then SIGKILL."""
    limit = time.monotonic() + grace
    for p in procs.values():
        while p.poll() is None and time.monotonic() < limit:
            time.sleep(0.02)
    for p in procs.values():
        if p.poll() is None:
            p.terminate()
    limit = time.monotonic() + 1.0
    for p in procs.values():
        while p.poll() is None and time.monotonic() < limit:
            time.sleep(0.02)
        if p.poll() is None:
            p.kill()
            p.wait()


def _describe_status(code: int | None) -> str:
    if code is None:
        return "still running"
    if code < 0:
        return f"killed by {signal.Signals(-code).name}"
    return f"exit status {code}"


def _explain(launch: Launch) -> str:
    v = launch.verdict
    died = {n: c for n, c in launch.agent_status.items() if c not in (0, None)}
    if v is None:
        return (f"the world ended with {_describe_status(launch.world_status)} and wrote no "
                f"verdict" + (f"; agents that failed: {died}" if died else ""))
    if v.get("stop_reason") not in (None, "horizon"):
        extra = ""
        if died:
            extra = "; " + ", ".join(f"{n}: {_describe_status(c)}" for n, c in sorted(died.items()))
        return f"run aborted: {v['stop_reason']}{extra}"
    return "run completed"
