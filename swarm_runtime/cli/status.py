"""``swarm status --run ID``: who is alive in a running swarm, its tick, and the faults in
force. It joins as a client and only listens: it declares no publisher, and what it
subscribes to the world sends anyway (to the agents and the recorder).

What it reads, and from where (keys: ``core/wire/protocol.py``):

- who is alive: the liveliness tokens ``alive/world``, ``alive/recorder`` and
  ``alive/agent/<i>``, and the world's last ``Membership`` heard on ``world/ctl`` (the
  agents it stopped waiting for);
- the tick: the observations of one agent (``world/obs/<i>``, the first agent whose token
  it sees), one small message a tick; in a secure run, whose operator may not hear them,
  the recorder's progress (``recorder/progress``: the tick recorded so far);
- the faults in force: the world's fault events (``world/faults``, a start and a heal for
  every fault, of the scenario or sent with ``swarm fault``) and its answers to ``swarm
  fault`` (``FaultCommand`` on ``world/ctl``), as heard while it listens and, for what came
  before, as the run's recording holds them (``runs/<id>/recording.mcap``).

Exit status: 0 when the world answered; 3 (``EXIT_CUT_SHORT``) when a known run's world
does not answer (it has ended, or never started); 2 for a run id found nowhere.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field

from ..core import jsonio
from ..core.errors import EXIT_BAD_INPUT, EXIT_CUT_SHORT, EXIT_OK, ProtocolError
from .run_file import RunAddress, locate_run

WATCH = 0.5  # [s] listened to once the world answers: its tokens, a few ticks, a rate


@dataclass
class Heard:
    """What ``swarm status`` heard of a run, in arrival order where it matters."""

    world: bool = False
    recorder: bool = False
    agents: set[int] = field(default_factory=set)        # tokens present
    ticks: list[tuple[float, int, float]] = field(default_factory=list)  # (monotonic, k, t)
    recorded: int | None = None                          # the recorder's last tick on disk
    down: dict[int, int] = field(default_factory=dict)   # the world's last Membership
    membership: str = ""
    events: list[tuple[int, str, str]] = field(default_factory=list)  # (tick, phase, record)
    stopped: str | None = None                           # the world's Stop, if heard


def faults_in_force(events) -> list[tuple[int, str]]:
    """The faults in force after ``events``: (tick it started, record JSON), by start.

    ``events``: (tick, phase, record) with phase "start" or "heal", in any order and
    with repeats (the recording and the bus overlap); replayed in tick order, heals
    before starts at one tick (``faults.event_order``), a heal ends the record's fault.
    """
    active: dict[str, int] = {}
    for tick, phase, record in sorted(set(events), key=lambda e: (e[0], e[1] != "heal")):
        if phase == "heal":
            active.pop(record, None)
        else:
            active.setdefault(record, tick)
    return sorted(((tick, record) for record, tick in active.items()))


def recorded_fault_events(address: RunAddress) -> list[tuple[int, str, str]]:
    """The fault events in the run's recording so far (none without a run folder or a
    recording)."""
    if address.folder is None:
        return []
    from ..tools.recording import fault_events
    return [(m["tick"], m["phase"], m["record"]) for m in
            fault_events(address.folder / "recording.mcap")
            if isinstance(m, dict) and isinstance(m.get("tick"), int)
            and m.get("phase") in ("start", "heal") and isinstance(m.get("record"), str)]


def listen(session, run: str, secure: bool, wait: float) -> Heard:
    """Listen to run ``run`` for up to ``wait`` seconds until the world's token shows,
    then for ``WATCH`` seconds more."""
    from ..core.wire import protocol
    from ..runtime.transport import Deadline, Inbox
    keys = protocol.Keys(run)
    heard = Heard()
    inbox = Inbox(session)
    inbox.subscribe(keys.world_control)
    inbox.subscribe(keys.faults)
    if secure:
        inbox.subscribe(keys.recorder_progress)
    for key in (keys.world_alive, keys.recorder_alive, keys.all_agents_alive):
        inbox.watch_liveliness(key)
    deadline, watched = Deadline(wait), None
    observed = None  # the agent whose observations give the tick
    while not (watched or deadline).passed():
        item = inbox.get((watched or deadline).left())
        if item is None:
            continue
        kind, key, payload = item
        if kind != "data":
            alive = kind == "alive"
            if key == keys.world_alive:
                heard.world = alive
                if alive and watched is None:
                    watched = Deadline(WATCH)
            elif key == keys.recorder_alive:
                heard.recorder = alive
            elif (i := keys.agent_of_key(key)) is not None:
                (heard.agents.add if alive else heard.agents.discard)(i)
                if alive and observed is None and not secure:
                    observed = i
                    inbox.subscribe(keys.observation(i))
            continue
        try:
            message = protocol.decode(payload)
        except ProtocolError:
            continue  # not ours to judge; the world and the recorder count such messages
        if isinstance(message, protocol.Observation):
            heard.ticks.append((time.monotonic(), message.tick, message.t))
        elif isinstance(message, protocol.Recorded):
            heard.recorded = message.tick
        elif isinstance(message, protocol.FaultEvent):
            heard.events.append((message.tick, message.phase, message.record))
        elif isinstance(message, protocol.FaultCommand):  # the world's answer: from its tick
            heard.events.append((message.tick, "start", message.record))
        elif isinstance(message, protocol.Membership):
            heard.down, heard.membership = dict(message.down), message.reason
        elif isinstance(message, protocol.Stop):
            heard.stopped = message.reason
    return heard


def status_report(address: RunAddress, heard: Heard, recorded_events) -> dict:
    """The status as one JSON object (what ``--json`` prints)."""
    from ..core.faults import fault_from_json
    tick = t = rate = None
    if heard.ticks:
        (t0, k0, _), (t1, tick, t) = heard.ticks[0], heard.ticks[-1]
        rate = (tick - k0) / (t1 - t0) if t1 > t0 else None
    faults = []
    for start, record in faults_in_force([*recorded_events, *heard.events]):
        try:
            description = fault_from_json(record).describe()
        except ValueError:  # a record this build cannot read: shown as it is
            description = record
        faults.append({"from_tick": start, "fault": description})
    return {"run": address.run, "endpoint": address.endpoint,
            "run_file": None if address.run_file is None else str(address.run_file),
            "secure": address.secure is not None,
            "world": heard.world, "recorder": heard.recorder,
            "agents_alive": sorted(heard.agents),
            "agents_down": {str(i): k for i, k in sorted(heard.down.items())},
            "membership": heard.membership or None,
            "tick": tick, "t": t, "ticks_per_s": rate, "recorded_tick": heard.recorded,
            "faults": faults, "stopped": heard.stopped}


def id_ranges(ids) -> str:
    """1, 2, 3, 5, 7, 8 as "1-3, 5, 7-8"."""
    parts: list[list[int]] = []
    for i in sorted(ids):
        if parts and parts[-1][1] == i - 1:
            parts[-1][1] = i
        else:
            parts.append([i, i])
    return ", ".join(f"{a}" if a == b else f"{a}-{b}" for a, b in parts) or "none"


def print_status(report: dict) -> None:
    """The status as a short table."""
    where = f" ({report['run_file']})" if report["run_file"] else ""
    print(f"run       {report['run']} on {report['endpoint']}{where}")
    if report["tick"] is not None:
        rate = f", {report['ticks_per_s']:.0f} ticks/s" if report["ticks_per_s"] else ""
        clock = f"tick {report['tick']} (t = {report['t']:.3f} s){rate}"
    elif report["recorded_tick"] is not None:
        clock = f"recorded up to tick {report['recorded_tick']}"
    else:
        clock = f"no tick within {WATCH:g} s (before tick 0, or stalled)"
    print(f"world     alive, {clock}")
    print(f"recorder  {'alive' if report['recorder'] else 'none'}")
    print(f"agents    {len(report['agents_alive'])} alive: {id_ranges(report['agents_alive'])}")
    if report["agents_down"]:
        down = ", ".join(f"{i} (from tick {k})" for i, k in report["agents_down"].items())
        print(f"          down: {down}; {report['membership']}")
    print(f"faults    {len(report['faults'])} in force"
          + "".join(f"\n          from tick {f['from_tick']}: {f['fault']}"
                    for f in report["faults"]))
    if report["stopped"]:
        print(f"stopped   {report['stopped']}")


def cmd_status(args) -> int:
    from ..core.wire import protocol
    from ..runtime.transport import ConnectError, Connection, close_quietly
    protocol.Keys(args.run)  # a run id that cannot be a key chunk: a FlagError, exit 2
    address = locate_run(args)
    try:
        session = Connection("client", (address.endpoint,), run=args.run,
                             secure=address.secure).open("operator", None, patience=args.wait)
    except ConnectError as exc:
        return _not_there(address, str(exc))
    try:
        heard = listen(session, args.run, address.secure is not None, args.wait)
    finally:
        close_quietly(session)
    if not heard.world:
        return _not_there(address, f"no world of the run answered within {args.wait:g} s")
    report = status_report(address, heard, recorded_fault_events(address))
    if args.json:
        print(jsonio.dumps(report))
    else:
        print_status(report)
    return EXIT_OK


def _not_there(address: RunAddress, why: str) -> int:
    """A known run whose world does not answer: exit 3, and its verdict if it has one; a
    run found nowhere: the places searched, exit 2."""
    if not address.known:
        print(f"swarm status: error: {address.unknown()}", file=sys.stderr)
        return EXIT_BAD_INPUT
    ended = ""
    if address.folder is not None and (address.folder / "verdict.json").is_file():
        ended = f"; it has ended: its verdict is {address.folder / 'verdict.json'}"
    print(f"swarm status: run {address.run!r} is not running on {address.endpoint}: "
          f"{why}{ended}", file=sys.stderr)
    return EXIT_CUT_SHORT
