"""``swarm up``: the world and every agent as separate OS processes, supervised.

The launcher picks a free loopback port and a fresh run id, designs the scenario once
and writes the design to the run directory (``design_file``), starts the world process
(a Zenoh router listening on that port), waits until it listens, then starts the recorder
and one agent process per agent (clients connecting to it), passes the world's
progress through, and reads the world's verdict. Every process loads the one design.
Once they are started, ``supervisor.py`` watches them. It never leaves a process behind:
children get SIGTERM if the launcher dies (PR_SET_PDEATHSIG), and on Ctrl-C, on the
world's exit or on an error every child is terminated, then killed.
"""

from __future__ import annotations

import json
import os
import secrets
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from . import forking
from ..core.errors import EXIT_CUT_SHORT, SwarmError
from .files import oserror_text, release_leftovers, writable_directory
from .certs import agent_name, create_authority, identities, identity_files, own_directory
from ..core.verdict import Verdict, VerdictError
from .supervisor import (STOP_GRACE, Echo, MemorySampler, ProcessFaults, describe_status,
                         last_line, say, stop_all, supervise, wait_for, wait_for_recorder,
                         write_json)


@dataclass
class Launch:
    """What ``up`` started and how it ended."""

    run: str
    out: Path
    world_status: int | None = None
    agent_status: dict = field(default_factory=dict)
    verdict: Verdict | None = None
    verdict_error: str = ""  # why the world's verdict.json could not be read ("" if it was)
    message: str = ""
    wall_time: float = 0.0
    process_faults: list = field(default_factory=list)
    startup_s: float | None = None  # from the command's start to tick 0
    interrupted: bool = False  # stopped by Ctrl-C or SIGTERM
    recording_gap: str = ""  # why the recording does not cover the whole run ("" if it does)
    recorder_status: int | None = None
    recorder_failure: str = ""  # how a recorder that ended at its start ended ("" if none did)
    agent_failure: str = ""  # which agent ended before tick 0, and how ("" if none did)
    memory: MemorySampler | None = None  # the children's memory, sampled while they run
    world_here: bool = True  # False on a host of a multi-host run without the world

    @property
    def died(self) -> dict[str, int]:
        """Processes (agents, recorder) that ended badly, by name: exit status or -signal."""
        return {n: c for n, c in sorted(self.agent_status.items()) if c not in (0, None)}

    @property
    def ran(self) -> bool:
        """The world got to tick 0 (its verdict says when), so the verdict is of a run."""
        return self.verdict is not None and "tick0_unix" in self.verdict.counters

    @property
    def cut_short(self) -> bool:
        """The run did not reach its horizon whole: an abort, a dead process, or a
        recording that ends early. Its verdict then covers less than the scenario asks."""
        v = self.verdict
        return (v is None or v.stop_reason != "horizon" or bool(self.died)
                or bool(self.recording_gap))


def process_commands(scenario_path: str, agent_ids, run: str, port: int, out: Path,
                     deadline: float, overrides: dict | None = None, record: bool = True,
                     rerun: tuple | None = None, world_flags: list[str] | None = None,
                     python: str = sys.executable, foxglove: int | None = None,
                     secure: Path | None = None,
                     design: Path | None = None, net: Net | None = None,
                     ) -> dict[str, list[str]]:
    """The command line of every process of a run on one machine (also used by tests).

    ``secure``: the certificate directory; every process then speaks TLS with its own
    certificate, under the access rules of the scenario's graph. ``design``: the run's
    design file, which every process then loads instead of designing. ``net``: where
    this host's share sits in a run across machines (``Net``); by default the whole run
    is here, the world listening on loopback ``port``.
    """
    net = net or Net()
    endpoint = f"{'tls' if secure else 'tcp'}/127.0.0.1:{port}"
    clients = net.clients(endpoint)
    world_flags = list(world_flags or [])
    if "--pace" not in world_flags:  # a run of its own: never paced by a $SWARM_PACE
        world_flags += ["--pace", "max"]
    shared = [arg for k, v in sorted((overrides or {}).items()) for arg in (f"--{k}", str(v))]
    shared += ["--design", str(design)] if design else []
    shared += net.shared_flags()
    to_clients = [arg for e in clients for arg in ("--connect", e)]

    def own(name: str) -> list[str]:  # each process is given only its own certificate
        return ["--secure", str(own_directory(secure, name))] if secure else []

    world, agent, recorder = (forking.MAINS[n] for n in ("world", "agent", "recorder"))
    commands = {}
    if net.world:
        commands["world"] = [python, "-m", world, "--scenario", scenario_path, "--run", run,
                             *net.world_flags(endpoint), "--out", str(out),
                             "--deadline", str(deadline), *shared, *own("world"),
                             *(world_flags or []), *(["--recorder"] if record else [])]
    if record and net.world:
        commands["recorder"] = [python, "-m", recorder, "--scenario", scenario_path,
                                "--run", run, *to_clients,
                                "--out", str(Path(out) / "recording.mcap"), *shared,
                                *own("recorder")]
        if rerun:  # the recorder's Rerun flags (tools.live.add_rerun_flags)
            mode, target = rerun
            flag = "--rerun-connect" if mode == "connect" else f"--{mode}"
            commands["recorder"] += [flag, *([target] if target else [])]
        if foxglove is not None:
            commands["recorder"] += ["--foxglove", str(foxglove)]
    for i in agent_ids:
        name = agent_name(i)
        commands[name] = [python, "-m", agent, "--scenario", scenario_path, "--id", str(i),
                          "--run", run, *to_clients, *shared, *own(name)]
    return commands


@dataclass(frozen=True)
class Net:
    """Where one host's share of a run sits, for runs across machines (``swarm host``).

    ``world``: the world (and the recorder) run on this host. ``listen``: the world's
    endpoints (default: loopback, the port ``up`` picks). ``connect``: with the world, the
    routers it joins (a router mesh); without it, where this host's processes connect
    (a router on this host, or the world's host). ``mode``: the world's Zenoh mode.
    ``zenoh_config`` and ``lease`` go to every process.
    """

    world: bool = True
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    mode: str = "router"
    zenoh_config: str | None = None
    lease: float | None = None

    def clients(self, loopback: str) -> list[str]:
        """Where this host's agents and recorder connect."""
        if not self.world:
            return list(self.connect)
        if not self.listen:
            return [loopback]
        proto, _, address = self.listen[0].partition("/")
        host, _, port = address.rpartition(":")
        if host in ("0.0.0.0", "[::]"):  # every interface: this host reaches it on loopback
            host = "127.0.0.1" if host == "0.0.0.0" else "[::1]"
        return [f"{proto}/{host}:{port}"]

    def world_flags(self, loopback: str) -> list[str]:
        flags = ["--mode", self.mode]
        for e in self.listen or (loopback,):
            flags += ["--listen", e]
        for e in self.connect:
            flags += ["--connect", e]
        return flags

    def shared_flags(self) -> list[str]:
        return ([*(["--zenoh-config", self.zenoh_config] if self.zenoh_config else []),
                 *(["--lease", repr(self.lease)] if self.lease is not None else [])])


def up(scenario_path: str, agent_ids, out: Path | str | None = None, port: int | None = None,
       deadline: float = 10.0, progress: bool = True, run: str | None = None,
       commands: dict[str, list[str]] | None = None, overrides: dict | None = None,
       record: bool = True, rerun: tuple | None = None,
       world_flags: list[str] | None = None, secure: Path | str | None = None,
       started_unix: float | None = None, foxglove: int | None = None,
       sample_memory: bool = False,
       recording_check: Callable[[Path, Verdict | None], str] | None = None,
       design=None, net: Net | None = None) -> Launch:
    """Run a scenario as processes and wait for the world's verdict.

    ``secure``: a certificate directory, or "" for a throwaway authority made for this
    run in ``out/certs``. ``started_unix``: when the command started (time.time()), from
    which the start-up is counted; by default, now. ``sample_memory``: read every child's
    memory from /proc while it runs (``Launch.memory``; swarm bench asks for it).
    ``recording_check(path, verdict)``: why the recording does not cover the run, "" if
    it does (``tools.recording.coverage_gap``; the supervisor does not read recordings
    itself, so that the runtime imports no tool). ``design``: the scenario's design, when
    the caller has made it already (as ``design_file.design_for`` of the scenario after
    ``overrides``); else it is made here. ``net``: this host's share of a run across
    machines (``Net``): without the world, the launch supervises this host's processes
    until they end (they end at the world's Stop), and has no verdict of its own.
    """
    from .transport import free_port
    started_unix = started_unix or time.time()

    run = run or f"run-{secrets.token_hex(4)}"
    out = writable_directory(out or Path("runs") / run, "--out")
    port = port or free_port()
    if secure == "":  # the world is the router here: no router certificate
        secure = create_authority(out / "certs", identities(agent_ids, router=False),
                                  split=True)
    secure = Path(secure).resolve() if secure else None
    if secure and commands is None:  # every certificate in place before anything starts
        for name in identities(agent_ids, router=False):
            identity_files(secure, name)
    net = net or Net()
    endpoint = net.clients(f"{'tls' if secure else 'tcp'}/127.0.0.1:{port}")[0]
    own = commands is None  # our own commands: we know the world's endpoint
    if commands is None:
        design_path = _design_once(scenario_path, overrides, out, progress, design)
        commands = process_commands(scenario_path, agent_ids, run, port, out, deadline,
                                    overrides, record, rerun, world_flags, secure=secure,
                                    foxglove=foxglove,
                                    design=design_path, net=net)
    write_json(out / "run.json", {"run": run, "endpoint": endpoint,
                                  "secure": str(secure) if secure else None})
    launch = Launch(run, out, world_here=net.world)
    started = time.perf_counter()
    procs: dict[str, subprocess.Popen] = {}
    logs = []
    echo = None
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    fork = own and forking.safe()
    if fork:  # imported once here, and every process forked from here (forking.py)
        forking.preload({entry[0] for entry in map(forking.entry_point, commands.values())
                         if entry is not None})
    try:
        for name, cmd in commands.items():
            # Each child has its own log: a reader of our stderr that goes away
            # (`swarm up ... | head -1`) must not take the world with it. We echo the world's.
            log = open(out / f"{name}.log", "wb")
            logs.append(log)
            procs[name] = _start(cmd, log, env, name, fork=fork)
            if name == "world":
                echo = Echo(out / "world.log") if progress else None
                if own and not _wait_listening(endpoint, procs[name], progress):
                    break  # the world ended before it listened: its status says why
        write_json(out / "pids.json", {n: p.pid for n, p in procs.items()})
        chaos = ProcessFaults(run, endpoint if own else None, procs, commands, out, env, logs,
                              secure, net.lease, net.zenoh_config)
        try:
            launch.memory = MemorySampler(procs) if sample_memory else None
            launch.world_status = supervise(procs, chaos, echo, launch.memory, launch)
        finally:
            launch.process_faults = chaos.close()
        wait_for_recorder(procs, out / "recording.mcap", progress)
        stop_all(procs, grace=5.0)  # the recorder closes its file at the world's Stop
    except KeyboardInterrupt as exc:  # Ctrl-C, or SIGTERM (cli.cmd_up): stop the run, not
        launch.interrupted = True     # the tools; the world is told by the same signal
        # (the processes run in sessions of their own: a terminal's Ctrl-C reaches only here)
        stop_signal = getattr(exc, "signum", signal.SIGINT)
        if progress:
            say("swarm up: stopping: the world ends its tick and writes the verdict "
                "(Ctrl-C again to stop at once)")
        world = procs.get("world")
        if world is not None and world.poll() is None:
            world.send_signal(stop_signal)
            wait_for(world, STOP_GRACE)
        wait_for_recorder(procs, out / "recording.mcap", progress)
        stop_all(procs, grace=2.0)
    finally:
        stop_all(procs, grace=0.0)
        for log in logs:
            log.close()
        release_leftovers(out)
    launch.agent_status = {n: p.returncode for n, p in procs.items() if n != "world"}
    verdict_file = out / "verdict.json"
    if verdict_file.exists():
        launch.verdict, launch.verdict_error = read_verdict(verdict_file)
    if "recorder" in procs and recording_check is not None:
        launch.recording_gap = recording_check(out / "recording.mcap", launch.verdict)
    if not launch.message:
        launch.message = ("interrupted; " if launch.interrupted else "") + _explain(launch)
    launch.wall_time = time.perf_counter() - started
    tick0 = launch.verdict.counters.get("tick0_unix") if launch.verdict else None
    launch.startup_s = tick0 - started_unix if tick0 else None
    return launch


def _start(cmd: list[str], log, env: dict, name: str, fork: bool):
    """One child of the run: forked from this process when ``fork`` and the command is one
    of ours (``ENTRY_POINTS``), else started with exec."""
    entry = forking.entry_point(cmd) if fork else None
    if entry is not None:
        return forking.Forked(*entry, log, name)
    return subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env,
                            preexec_fn=forking.die_with_parent, start_new_session=True)


def _design_once(scenario_path: str, overrides: dict | None, out: Path, progress: bool,
                 design=None) -> Path:
    """Design the scenario here, once (or take the caller's ``design``), and write the
    run's design file."""
    from . import design_file
    from ..core import kernels
    from ..core.scenarios import scenario
    began = time.perf_counter()
    kernels.warm()  # compiled here once, so that the processes load it from the cache
    s = scenario.load(scenario_path, **(overrides or {}))
    d = design if design is not None else design_file.design_for(s, None)
    try:
        path = design_file.save(d, s, out / design_file.NAME)
    except OSError as exc:
        raise SwarmError(f"--out {out}: cannot write the run's design "
                         f"({oserror_text(exc)})") from None
    if progress:
        say(f"swarm up: designed (or taken from the design cache) in "
            f"{time.perf_counter() - began:.1f} s; every process loads {path.name}")
    return path


WORLD_LISTEN_REPORT = 5.0  # [s] between "waiting for the world" lines


def _wait_listening(endpoint: str, world: subprocess.Popen, progress: bool) -> bool:
    """Wait until the world accepts connections on ``endpoint``, for as long as it runs.

    Starting the agents only then keeps the world from competing with 64 importing
    processes for two cores before it listens (they would give up connecting).
    """
    import socket
    proto, _, address = endpoint.partition("/")
    host, _, port = address.rpartition(":")
    if proto not in ("tcp", "tls") or not port.isdigit():  # nothing a TCP probe can see:
        time.sleep(1.0)                                    # give it a moment, then go on
        return world.poll() is None
    began = last = time.monotonic()
    while world.poll() is None:
        try:
            with socket.create_connection((host.strip("[]"), int(port)), timeout=0.2):
                return True
        except OSError:  # not listening yet (or a name that does not resolve: the
            pass         # world then fails to listen, and exits saying so)
        if progress and time.monotonic() - last >= WORLD_LISTEN_REPORT:
            last = time.monotonic()
            say(f"swarm up: waiting for the world to listen ({last - began:.0f} s)")
        time.sleep(0.05)
    return False


def read_verdict(path: Path) -> tuple[Verdict | None, str]:
    """The verdict the world wrote at ``path``, or None and why it cannot be read."""
    try:
        return Verdict.from_json(json.loads(path.read_text())), ""
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, VerdictError) as exc:
        return None, f"{path.name} unreadable: {exc}"


def _process_order(name: str) -> tuple:
    head, _, number = name.partition("-")
    return (head, int(number) if number.isdigit() else 0)


def _explain(launch: Launch) -> str:
    """The supervisor's last word: what happened, from the verdict, the exit status of
    every process and the recording."""
    v = launch.verdict
    if not launch.world_here:
        return _explain_host(launch)
    groups: dict[str, list[str]] = {}
    # A recorder that ended by itself mid-run says why in its log: that, not its status.
    said = (last_line(launch.out / "recorder.log")
            if launch.died.get("recorder") == EXIT_CUT_SHORT and not launch.recorder_failure
            else "")
    own_words = said.startswith("recorder: ")
    at_start = launch.agent_failure.split(" ", 1)[0]  # said below, not among the dead
    for n, c in launch.died.items():
        if (own_words and n == "recorder") or n == at_start:
            continue
        how = ("ended without the world's Stop (exit status 3)" if c == 3
               else describe_status(c))
        groups.setdefault(how, []).append(n)
    died = "; ".join(f"{', '.join(sorted(names, key=_process_order))} {how}"
                     for how, names in groups.items() if launch.recorder_failure == ""
                     or names != ["recorder"])
    parts = []
    if launch.agent_failure:  # the world was stopped for it, as for the recorder below
        parts.append(f"{launch.agent_failure}, so the run was stopped before tick 0: "
                     "nothing ran")
    elif launch.recorder_failure:  # the world was stopped for it: its stop reason says no more
        parts.append(f"the recorder ended at its start ({launch.recorder_failure}), so the run "
                     "was stopped " + ("after tick 0, unrecorded" if launch.ran else
                                       "before tick 0: nothing ran and nothing was recorded"))
    elif v is None:
        parts.append(f"the world ended with {describe_status(launch.world_status)} and "
                     + (f"its {launch.verdict_error}" if launch.verdict_error
                        else "wrote no verdict"))
    elif v.stop_reason not in (None, "horizon"):
        parts.append(f"run cut short: {v.stop_reason}")
    else:
        parts.append("run completed to the horizon: " + ("every task and bound held" if v.ok
                                                         else "FAILED (see the verdict)"))
        if v.ok and not v.certified:
            parts.append("nothing certifies it (see the verdict)")
    if died:
        parts.append(f"processes that died: {died}")
    if own_words:
        parts.append("the recorder " + said.removeprefix("recorder: "))
    if launch.recording_gap and not launch.recorder_failure:
        parts.append(launch.recording_gap)
    return "; ".join(parts)


def _explain_host(launch: Launch) -> str:
    """The last word of a host without the world: how its processes ended."""
    ended = sorted((n for n, c in launch.agent_status.items() if c == 0), key=_process_order)
    died = {n: c for n, c in launch.agent_status.items() if c != 0}
    parts = [f"{len(ended)} of {len(launch.agent_status)} processes of this host ended at the "
             "world's Stop"]
    for n in sorted(died, key=_process_order):
        c = died[n]
        parts.append(f"{n} " + ("ended without the world's Stop (exit status 3)" if c == 3
                                else describe_status(c)))
    return "; ".join(parts)
