"""The supervision of a run's processes once they are started (``launcher.up`` starts
them): the world's log echoed, the children's memory sampled, the agents and the recorder
watched through the start, kill and pause faults applied to the processes, the recorder's
backlog waited for, and every process stopped at the end."""

from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Protocol

from . import forking
from .certs import agent_name
from .files import oserror_text, write_atomic


class StartFailures(Protocol):
    """Where ``supervise`` says which process ended at its start (``launcher.Launch``)."""

    recorder_failure: str
    agent_failure: str


def write_json(path: Path, value) -> bool:
    """One of the supervisor's own files (run.json, pids.json, process_faults.json), whole
    or not at all; a disk that refuses it is said, and stops nothing."""
    try:
        write_atomic(path, lambda f: f.write(json.dumps(value, indent=2).encode()))
    except OSError as exc:
        say(f"swarm up: could not write {path.name}: {oserror_text(exc)}")
        return False
    return True


def say(text: str) -> None:
    """A line of the supervisor on stderr; a closed pipe there stops nothing."""
    try:
        sys.stderr.write(text + "\n")
        sys.stderr.flush()
    except (OSError, ValueError):
        pass


ECHO_EVERY = 0.2  # [s] between two looks at the world's log


class Echo:
    """Copies the new lines of a child's log file to our stderr, while anyone reads it."""

    def __init__(self, path: Path):
        self.path, self.offset, self.on, self.last = path, 0, True, 0.0

    def poll(self, force: bool = False) -> None:
        now = time.monotonic()
        if not self.on or (not force and now - self.last < ECHO_EVERY):
            return
        self.last = now
        try:
            with open(self.path, "rb") as f:
                f.seek(self.offset)
                data = f.read()
        except OSError:
            return
        end = data.rfind(b"\n") + 1
        if not end:
            return
        self.offset += end
        try:
            sys.stderr.write(data[:end].decode("utf-8", "replace"))
            sys.stderr.flush()
        except (OSError, ValueError):  # the reader went away: the run goes on, unechoed
            self.on = False


class MemorySampler:
    """The children's memory, read from /proc every SAMPLE_EVERY seconds while they run.

    ``peak_mb``: each process's peak resident set (VmHWM), which counts the pages it
    shares (a forked child shares the supervisor's code and data) in full. ``pss_mb``: the
    largest total proportional set (Pss, shared pages divided among their sharers) seen
    in one sample: what the run as a whole holds.
    """

    SAMPLE_EVERY = 1.0  # [s]

    def __init__(self, procs: dict):
        self.procs, self.last = procs, -math.inf
        self.peak_mb: dict[str, float] = {}
        self.pss_mb = 0.0

    def poll(self) -> None:
        if time.monotonic() - self.last < self.SAMPLE_EVERY:
            return
        self.last = time.monotonic()
        total = 0.0
        for name, proc in self.procs.items():
            hwm, pss = _proc_kb(proc.pid, "status", "VmHWM:"), _proc_kb(
                proc.pid, "smaps_rollup", "Pss:")
            if hwm is not None:
                self.peak_mb[name] = max(self.peak_mb.get(name, 0.0), hwm / 1024)
            total += (pss or 0) / 1024
        self.pss_mb = max(self.pss_mb, total)


def _proc_kb(pid: int, name: str, field: str) -> int | None:
    """A ``field: N kB`` line of /proc/PID/NAME; None if the process or the line is gone."""
    try:
        with open(f"/proc/{pid}/{name}") as f:
            for line in f:
                if line.startswith(field):
                    return int(line.split()[1])
    except (OSError, ValueError, IndexError):
        pass
    return None


def supervise(procs: dict[str, subprocess.Popen], chaos: ProcessFaults,
              echo: Echo | None = None, memory: MemorySampler | None = None,
              launch: StartFailures | None = None) -> int | None:
    """Wait for the world, which ends the run (or, on a host without the world, for
    every process of this host); apply process faults as they fall due. The world's exit
    status, or None.

    A recorder that ends before it declared itself (a viewer that cannot start, a file it
    cannot write) would leave the world in its start barrier, waiting for it: the world is
    stopped at once, and ``launch.recorder_failure`` says why. A recorder that ends later
    is the world's to notice (its token goes): the run goes on unrecorded, and the
    recording's gap says so at the end.
    """
    world = procs.get("world")
    recorder = procs.get("recorder")
    # Agents watched until tick 0: one that ends before it would hold the world in its
    # start barrier (up to --barrier between two declarations), waiting for it.
    starting = {n: p for n, p in procs.items() if n.startswith("agent-")} if world else {}
    next_look = 0.0

    def running() -> bool:
        if world is not None:
            return world.poll() is None
        return any(p.poll() is None for p in procs.values()) or chaos.restarts_due()

    while running():
        chaos.poll()
        if echo is not None:
            echo.poll()
        if memory is not None:
            memory.poll()
        if recorder is not None and recorder.poll() is not None:
            if world is not None and chaos.ended_at_start(recorder.returncode):
                failure = f"{describe_status(recorder.returncode)}: " + last_line(
                    chaos.out / "recorder.log")
                say(f"swarm up: the recorder ended at its start ({failure}); stopping the "
                    "world, which would wait for it")
                if launch is not None:
                    launch.recorder_failure = failure
                world.send_signal(signal.SIGTERM)
            recorder = None  # looked at once
        if starting and time.monotonic() >= next_look:
            next_look = time.monotonic() + START_LOOK
            ended = next((n for n, p in starting.items() if p.poll() is not None), None)
            if world_started(chaos.out):
                starting = {}
            elif ended is not None:
                how = describe_status(starting[ended].returncode)
                said = last_line(chaos.out / f"{ended}.log")
                failure = f"{ended} ended at its start ({how}: {said})"
                say(f"swarm up: {failure}; stopping the world, which would wait for it")
                if launch is not None:
                    launch.agent_failure = failure
                assert world is not None  # agents are watched only with the world here
                world.send_signal(signal.SIGTERM)
                starting = {}
        time.sleep(0.02)
    if echo is not None:
        echo.poll(force=True)
    return None if world is None else world.returncode


START_LOOK = 0.25  # [s] between looks at the agents, until tick 0
TICK_0_LINE = b"agents ready; running"  # the world's line at tick 0 (world.WorldProcess.run)


def world_started(out: Path) -> bool:
    """The world has reached tick 0: its log has its line of the start."""
    try:
        with open(out / "world.log", "rb") as f:
            return TICK_0_LINE in f.read(1 << 16)
    except OSError:
        return False


def last_line(path: Path) -> str:
    """The last line a process wrote to its log (its error, when it failed at its start)."""
    try:
        lines = path.read_bytes().decode("utf-8", "replace").strip().splitlines()
    except OSError:
        return "no log"
    return lines[-1].strip()[:400] if lines else "no output"


class ProcessFaults:
    """Applies kill and pause faults to the agents' processes when the world says so.

    The world times every fault and publishes a ``FaultEvent`` (with the record) at its
    start and at its heal, for faults of the scenario and for those sent with ``swarm
    fault``; this is the side that owns the processes, so it sends the signals: kill:
    SIGKILL, healed by starting the agent again with ``--rejoin``; pause: SIGSTOP, healed
    by SIGCONT. What it did, with wall-clock times, goes to ``process_faults.json``.
    """

    def __init__(self, run: str, endpoint: str | None, procs, commands, out: Path, env,
                 logs, secure: Path | None = None, lease: float | None = None,
                 zenoh_config: str | None = None):
        from ..core.wire.protocol import Keys
        from .transport import Inbox, open_session
        self.procs, self.commands, self.out, self.env, self.logs = procs, commands, out, env, logs
        self.applied: list[dict] = []
        self.restarted: list[int] = []
        self.killed: set[str] = set()  # killed by a fault, restarted at its heal
        self.world_up = False  # the world's token is up (it may still heal a kill)
        self.recorder_declared = False  # the recorder's token seen (it got past its start)
        self.session = self.inbox = None
        if endpoint is None:  # processes started from given commands (compose): no faults
            return
        settings = None
        if secure:  # the operator's certificate: it may hear world/faults, nothing more
            from .security import run_settings
            settings = run_settings(secure, "operator", False, run)
        # As patient as the world's start barrier: on a loaded machine it takes a while
        # before the world listens.
        self.session = open_session("client", [endpoint], [], patience=60.0, settings=settings,
                                    lease=lease, config_file=zenoh_config)
        self.inbox = Inbox(self.session)
        self.inbox.subscribe(Keys(run).faults)
        self.connected = False  # the world's token seen: fault events can reach us
        self.world_key, self.recorder_key = Keys(run).world_alive, Keys(run).recorder_alive
        self.inbox.watch_liveliness(self.world_key)
        if "recorder" in procs:
            self.inbox.watch_liveliness(self.recorder_key)

    def poll(self) -> None:
        from ..core.wire import protocol
        from ..core.faults import PROCESS_KINDS, fault_from_json
        while self.inbox is not None and (item := self.inbox.get(0.0)) is not None:
            if item[0] != "data":
                if item[1] == self.recorder_key:
                    self.recorder_declared = self.recorder_declared or item[0] == "alive"
                    continue
                self.connected = self.connected or item[0] == "alive"
                self.world_up = item[0] == "alive"
                continue
            try:
                event = protocol.decode(item[2])
                fault = fault_from_json(event.record) if isinstance(event, protocol.FaultEvent) \
                    else None
            except ValueError as exc:
                say(f"swarm up: ignored a fault event: {exc}")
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
            self.killed.discard(name)
            if proc.poll() is None:
                return  # never died: nothing to restart
            log = open(self.out / f"{name}.log", "ab")
            self.logs.append(log)
            self.procs[name] = subprocess.Popen(
                self.commands[name] + ["--rejoin"], stdout=log, stderr=subprocess.STDOUT,
                env=self.env, preexec_fn=forking.die_with_parent, start_new_session=True)
            self.restarted.append(self.procs[name].pid)
            write_json(self.out / "pids.json",
                       {n: p.pid for n, p in self.procs.items()} | {"restarted": self.restarted})
        elif proc.poll() is None:
            proc.send_signal(getattr(signal, action))
            if action == "SIGKILL":
                self.killed.add(name)
        self.applied.append({"agent": fault.agent, "action": action, "tick": tick,
                             "wall_time": sent, "fault": fault.describe()})
        say(f"swarm up: {action} {name} (tick {tick}: {fault.describe()})")

    def ended_at_start(self, status: int) -> bool:
        """A recorder that ended with ``status`` ended before it declared itself: its token
        never came (or, without a session to see tokens, it exited as on bad input)."""
        if self.inbox is None:
            from ..core.errors import EXIT_BAD_INPUT
            return status == EXIT_BAD_INPUT
        self.poll()
        return not self.recorder_declared

    def restarts_due(self) -> bool:
        """An agent of this host was killed by a fault whose heal (its restart) is still
        to come from a world that is up."""
        self.poll()
        return bool(self.killed) and self.world_up

    def close(self) -> list[dict]:
        from .transport import close_quietly
        if self.session is not None and not self.connected:
            say("swarm up: the supervisor never saw the world's liveliness token, so it was "
                "not connected to the run and could apply no process fault")
        for proc in self.procs.values():  # nobody stays stopped
            if proc.poll() is None:
                proc.send_signal(signal.SIGCONT)
        if self.session is not None:
            close_quietly(self.session)
        write_json(self.out / "process_faults.json", self.applied)
        return self.applied


RECORDER_STALL = 10.0  # [s] a recorder whose file stops growing this long is stopped
BACKLOG_REPORT = 5.0  # [s] between "the recorder is writing its backlog" lines


def wait_for_recorder(procs: dict[str, subprocess.Popen], path: Path, progress: bool) -> None:
    """After the world's end, let the recorder write what it still holds.

    The recorder is the slowest reader of the run (it writes every message); when the
    lockstep runs faster than it records, it is still working through its queue at the
    Stop. It ends by itself once it has recorded the Stop and drained; it is waited for
    while its file grows.
    """
    recorder = procs.get("recorder")
    if recorder is None:
        return
    size, grew, last_report = -1, time.monotonic(), time.monotonic()
    while recorder.poll() is None:
        now = time.monotonic()
        current = path.stat().st_size if path.exists() else 0
        if current != size:
            size, grew = current, now
        elif now - grew > RECORDER_STALL:
            return
        if progress and now - last_report >= BACKLOG_REPORT:
            last_report = now
            say(f"swarm up: the recorder is writing its backlog ({size / 1e6:.0f} MB so far)")
        time.sleep(0.1)


def stop_all(procs: dict[str, subprocess.Popen], grace: float) -> None:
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


STOP_GRACE = 15.0  # [s] for the world to end its tick and write the verdict when stopped


def wait_for(proc: subprocess.Popen, seconds: float) -> None:
    limit = time.monotonic() + seconds
    while proc.poll() is None and time.monotonic() < limit:
        time.sleep(0.02)


def describe_status(code: int | None) -> str:
    if code is None:
        return "still running"
    if code < 0:
        return f"killed by {signal.Signals(-code).name}"
    return f"exit status {code}"


