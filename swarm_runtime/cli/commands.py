"""What each ``swarm`` command does: ``cmd_NAME(args)`` returns the exit status, and the
text it prints is shaped in ``report.py``. The larger groups have modules of their own:
``up.py`` (up, host), ``bench.py``, ``falsify.py``, ``status.py``, ``ros2.py`` (ros2,
export); ``COMMANDS`` below maps every name to its function."""

from __future__ import annotations

import os
import signal
import sys
import time
from pathlib import Path

from ..core.errors import ProtocolError
from ..core import jsonio
from ..core.errors import (EXIT_BAD_INPUT, EXIT_CUT_SHORT, EXIT_FAILED, EXIT_NOT_CERTIFIED, EXIT_OK,
                           FlagError, SwarmError)
from ..runtime.flags import timing_overrides
from ..runtime.forking import MAINS
from . import bundled
from .bench import cmd_bench
from .falsify import cmd_falsify
from .report import (ReadingProgress, design_headline, graph_report, print_analysis,
                     print_design, print_graph, print_verdict)
from .status import cmd_status
from .ros2 import cmd_export, cmd_ros2
from .up import check_port_free, cmd_up


# --- graph ---------------------------------------------------------------------------

def cmd_graph(args) -> int:
    from ..core.scenarios import scenario
    report = graph_report(scenario.load(args.scenario))
    if args.json:
        print(jsonio.dumps(report))
        return EXIT_OK
    print_graph(report)
    return EXIT_OK


# --- design --------------------------------------------------------------------------

def cmd_layout(args) -> int:
    from ..runtime import design_file
    from ..core.scenarios import scenario
    from ..tools.foxglove_layout import layout_json
    text = layout_json(design_file.design_for(scenario.load(args.scenario), None))
    if not args.out:
        sys.stdout.write(text)
        return EXIT_OK
    Path(args.out).write_text(text)
    print(f"swarm layout: wrote {args.out} (Foxglove: Layouts, Import from file)",
          file=sys.stderr)
    return EXIT_OK


def cmd_design(args) -> int:
    from ..core.scenarios import scenario
    from ..core.design import design_to_dict
    from ..runtime import design_file
    s = scenario.load(args.scenario)
    if args.repair:
        _writable(args.repair, "--repair")
    d = design_file.design_for(s, None)  # from the design cache when it holds it
    if args.choose and not d.certified and not args.repair:
        from ..core import design as designs
        d = designs.design(s, choose=True, given=d)
    if args.repair:
        return _repair(s, d, args)
    if args.save:
        Path(args.save).mkdir(parents=True, exist_ok=True)
        saved = design_file.save(d, s, design_file.cached_path(s, args.save))
        print(f"saved to {saved}", file=sys.stderr)
    if args.json:
        print(jsonio.dumps(design_to_dict(d)))
    else:
        print_design(d)
    return design_exit_status(d)


def _writable(path: str, flag: str) -> None:
    """Fail before a long search, not after it, when ``path`` cannot be written."""
    out = Path(path)
    parent = out.parent if str(out.parent) else Path(".")
    if out.is_dir():
        raise FlagError(f"{flag} {path}: is a directory; give a file name, e.g. "
                        f"{out / 'repaired.toml'}")
    if not parent.is_dir():
        raise FlagError(f"{flag} {path}: the directory {parent} does not exist")
    if not os.access(parent, os.W_OK):
        raise FlagError(f"{flag} {path}: the directory {parent} is not writable")


def _repair(s, d, args) -> int:
    """``swarm design FILE --repair OUT``: 0 when OUT's design is certified (or FILE's
    already was, and OUT is not written), 1 when no repair was found."""
    from ..core.design import design_to_dict, repair as repairs
    from ..core.scenarios import scenario, scenario_toml
    from .report import design_status, print_repair
    if d.certified:
        print(f"{s.name}: certified as written; nothing to repair ({args.repair} not written)")
        return EXIT_OK
    if not args.json:
        print(f"{s.name}: {design_status(d)}; searching for a repair ...", flush=True)
    r = repairs.repair(s, d)
    if r.changed:
        text = scenario_toml.dumps(r.scenario)
        if scenario.loads(text) != r.scenario:
            raise AssertionError("the repaired scenario does not read back as written")  # a bug
        Path(args.repair).write_text(text, encoding="utf-8")
    if args.json:
        print(jsonio.dumps({
            "scenario": s.name, "given": d.status, "repaired": r.design.status,
            "out": args.repair if r.changed else None, "designs": r.designs,
            "seconds": r.seconds,
            "edits": [dict(zip(("task", "before", "after", "relative", "unblocked"), row))
                      for row in repairs.table(r)],
            "design": design_to_dict(r.design)}))
    else:
        print_repair(r, args.repair)
    return EXIT_OK if r.certified else EXIT_FAILED


def design_exit_status(d) -> int:
    """``swarm design``: 0 certified, 4 designed on a caveat (it runs, but nothing
    certifies it), 1 refused."""
    return {"certified": EXIT_OK, "caveat": EXIT_NOT_CERTIFIED}.get(d.status, EXIT_FAILED)


# --- compose -------------------------------------------------------------------------

def cmd_compose(args) -> int:
    from ..core.scenarios import scenario
    from ..runtime.compose import compose_file
    here = Path.cwd()
    if not (here / "Dockerfile").is_file():
        raise SwarmError(f"no Dockerfile in {here}: run swarm compose from the project's "
                         "directory, the build context of the image")
    s = scenario.load(args.scenario)
    try:
        in_image = Path(os.path.abspath(args.scenario)).relative_to(here / "scenarios")
    except ValueError:
        raise SwarmError(f"{args.scenario}: not under ./scenarios, the directory the image "
                         "holds (the package's swarm_runtime/scenarios); put the scenario "
                         "there") from None
    out = Path(args.out) if args.out else None
    root = Path(os.path.relpath(here, os.path.abspath(out.parent))).as_posix() if out else "."
    text = compose_file(s, f"scenarios/{in_image.as_posix()}", secure=args.secure,
                        root=root, run=args.run, name=out.name if out else None)
    if out is None:
        sys.stdout.write(text)
        return EXIT_OK
    out.write_text(text, encoding="utf-8")
    print(f"swarm compose: wrote {out} ({len(s.agents) + 3} services; "
          f"`docker compose -f {out} up --exit-code-from world` runs it)", file=sys.stderr)
    return EXIT_OK


# --- sim -----------------------------------------------------------------------------

def cmd_sim(args) -> int:
    from ..runtime import design_file
    from ..core.scenarios import scenario
    from ..core import sim
    s = scenario.load(args.scenario, **timing_overrides(args))
    d = design_file.design_for(s, None)
    from ..core.faults import process_faults
    if process_faults(s.faults):
        print("swarm sim: note: kill and pause faults act on processes, under swarm up; "
              "the reference runs without them", file=sys.stderr)
    if not args.json:
        headline = design_headline(d)
        if headline:  # the first line: what the run below can and cannot show
            print(headline, flush=True)
        for c in d.failures():
            print(f"design: FAILED {c.condition} for {c.subject}: {c.detail}", file=sys.stderr)
    if args.mode == "continuous":
        result = sim.run_continuous(d)
    else:
        result = sim.run_lockstep(d)
    v = sim.verdict(result, d)
    if args.json:
        print(jsonio.dumps(v.to_json()))
    else:
        print_verdict(v)
    return v.exit_status


def cmd_analyze(args) -> int:
    from ..tools.analysis.replay import analyze
    from ..tools.recording import RecordingError
    try:
        with ReadingProgress("analyze", args.recording, shown=not args.json) as progress:
            report = analyze(args.recording, out=args.out, agent=args.agent, progress=progress,
                             formats=args.format, dpi=args.dpi)
    except RecordingError as exc:
        print(f"swarm analyze: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    if args.json:
        print(jsonio.dumps(report.to_json()))
        return EXIT_OK if report.ok else EXIT_FAILED
    print_analysis(report, args.out)
    return EXIT_OK if report.ok else EXIT_FAILED


def cmd_replay(args) -> int:
    from ..tools.live import check_reachable, parse_rerun_flag, replay, spawn_viewer
    from ..tools.recording import RecordingError
    try:
        flag = parse_rerun_flag(args.rerun)
        assert flag is not None  # one of the Rerun flags is required
        mode, target = flag
        if mode == "serve":
            assert target is not None  # serve comes with its port
            check_port_free(int(target), "--serve", "swarm replay serves Rerun there")
        elif mode == "spawn":  # before the recording is read: a viewer that cannot start
            mode, target = "connect", spawn_viewer()
        elif mode == "connect":
            target = check_reachable(target)
        with ReadingProgress("replay", args.recording, shown=not args.json) as progress:
            ticks = replay(args.recording, mode, target, progress=progress,
                           serving=_serve_until_stopped)
    except (RecordingError, ValueError) as exc:
        print(f"swarm replay: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except RuntimeError as exc:  # rerun-sdk's file writer: a disk that refuses the .rrd
        if mode != "save":
            raise
        from ..runtime.files import free_bytes
        free = free_bytes(Path(target or ".").parent) / 1e6
        print(f"swarm replay: error: could not write {target}: Rerun's file writer stopped "
              f"({exc}; {free:.2f} MB free there); what was written is incomplete",
              file=sys.stderr)
        return EXIT_CUT_SHORT
    if args.json:
        print(jsonio.dumps({"recording": args.recording, "ticks": ticks,
                            "rerun": {"mode": args.rerun[0], "target": target}}))
    else:
        print(f"swarm replay: {ticks} ticks streamed to Rerun ({args.rerun[0]} {target})",
              file=sys.stderr)
    return EXIT_OK


def _serve_until_stopped(url: str) -> None:
    """Keep the Rerun server of ``swarm replay --serve`` up until Ctrl-C or SIGTERM."""
    import threading
    stop = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: stop.set())
                for sig in (signal.SIGINT, signal.SIGTERM)}
    print(f"swarm replay: serving at {url}; open it with `rerun --connect {url}`; "
          "Ctrl-C stops", file=sys.stderr, flush=True)
    try:
        while not stop.wait(0.5):
            pass
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def cmd_fault(args) -> int:
    from ..core.wire import protocol
    from ..core.errors import ScenarioError
    from ..core.faults import Fault, fault_from_json, fault_to_json
    from ..runtime.transport import (ConnectError, Connection, Deadline, Inbox,
                                     lockstep_publisher, not_connected)
    from .run_file import locate_run
    try:
        groups: tuple[tuple[int, ...], ...] = ()
        if args.groups:
            try:
                groups = tuple(tuple(int(a) for a in g.split(",")) for g in args.groups.split("|"))
            except ValueError:
                raise ScenarioError(f"expected groups like 1,2|3,4, got {args.groups!r}",
                                    "--groups") from None
        fault = Fault(args.kind, start=1.0, duration=args.duration, source=args.source,
                      target=args.target, direction="both" if args.both else "to",
                      loss=args.loss, correlation=args.correlation, delay=args.delay,
                      groups=groups, agent=args.agent)
        keys = protocol.Keys(args.run)
        address = locate_run(args)
        connection = Connection("client", (address.endpoint,), run=args.run,
                                secure=address.secure)
        session = connection.open("operator", None, patience=5.0)
    except (ScenarioError, ConnectError, ValueError) as exc:
        print(f"swarm fault: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        inbox = Inbox(session)
        inbox.subscribe(keys.world_control)
        inbox.watch_liveliness(keys.world_alive)
        publisher = lockstep_publisher(session, keys.fault_commands)
        deadline = Deadline(args.wait)
        sent = False
        while not deadline.passed():
            item = inbox.get(deadline.left())
            if item is None:
                break
            kind, key, payload = item
            if kind == "alive" and not sent:  # connected, and the world is there
                publisher.put(protocol.FaultCommand(0, fault_to_json(fault)).encode())
                sent = True
            elif kind == "data" and sent:
                try:
                    message = protocol.decode(payload)
                except ProtocolError:
                    continue
                if isinstance(message, protocol.FaultCommand):
                    active = fault_from_json(message.record)
                    if args.json:
                        print(jsonio.dumps(_fault_outcome(args, active, message.tick)))
                    else:
                        print(f"swarm fault: in force from tick {message.tick}: "
                              f"{active.describe()}")
                    return EXIT_OK
        if not sent and not address.known:
            print(f"swarm fault: error: {address.unknown()}", file=sys.stderr)
            return EXIT_BAD_INPUT
        print(f"swarm fault: error: no world of run {args.run!r} confirmed the fault within "
              f"{args.wait:g} s" if sent else f"swarm fault: error: {not_connected(args.wait)}",
              file=sys.stderr)
        if args.json:
            print(jsonio.dumps(_fault_outcome(args, fault, None, sent)))
        return EXIT_FAILED
    finally:
        session.close()


def _fault_outcome(args, fault, tick: int | None, sent: bool = True) -> dict:
    """What ``swarm fault --json`` prints: the fault, and whether (and from which tick) the
    world put it in force."""
    import json

    from ..core.faults import fault_to_json
    return {"run": args.run, "fault": fault.describe(), "record": json.loads(fault_to_json(fault)),
            "sent": sent, "confirmed": tick is not None, "from_tick": tick}


def cmd_certs(args) -> int:
    from ..core.scenarios import scenario
    from ..runtime.certs import create_authority, identities
    if args.days < 1:
        from ..core.errors import ScenarioError
        raise ScenarioError(f"expected at least 1 day, got {args.days}", "--days")
    s = scenario.load(args.scenario or bundled.path(bundled.CASE_STUDY))
    names = identities(s.agent_ids)
    out = create_authority(args.dir, names, days=args.days, split=True)
    if args.json:
        print(jsonio.dumps({"dir": str(out), "days": args.days, "identities": names,
                            "directories": {n: str(Path(out) / n) for n in names}}))
        return EXIT_OK
    print(f"swarm certs: a throwaway CA and {len(names)} certificates (valid {args.days} "
          f"days), one directory per process in {out}: {', '.join(names)}")
    print(f"give each process only its own directory: --secure {out}/NAME "
          f"(swarm up --secure {out} does)")
    return EXIT_OK


def cmd_scenario(args) -> int:
    from ..core.scenarios import generate
    from ..core.errors import ScenarioError
    if getattr(args, "bundled", None):  # swarm scenario paper16: the package's file
        name = f"the bundled {args.bundled}"
        text = bundled.path(args.bundled).read_text(encoding="utf-8")
        summary: dict = {"name": args.bundled, "bundled": True}
    else:
        try:
            made = generate.generate(args.layout, args.agents, args.k, args.seed,
                                     getattr(args, "tasks", "mix"))
        except ScenarioError as exc:
            raise ScenarioError(str(exc).split(": ", 1)[-1], f"--{exc.field}") from None
        name, text = made.name, made.text
        summary = {"name": made.name, "layout": args.layout, "agents": args.agents,
                   "k": args.k, "seed": args.seed}
    if args.out is None:
        if args.json:
            print(jsonio.dumps({**summary, "out": None, "toml": text}))
        else:
            sys.stdout.write(text)
        return EXIT_OK
    if Path(args.out).is_dir():
        print(f"swarm scenario: error: {args.out} is a directory; --out takes a file name",
              file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        with open(args.out, "w" if args.force else "x", encoding="utf-8") as f:
            f.write(text)
    except FileExistsError:
        print(f"swarm scenario: error: {args.out} exists; pass --force to overwrite it",
              file=sys.stderr)
        return EXIT_BAD_INPUT
    except OSError as exc:
        print(f"swarm scenario: error: cannot write {args.out}: {exc.strerror}", file=sys.stderr)
        return EXIT_BAD_INPUT
    if args.json:
        print(jsonio.dumps({**summary, "out": args.out}))
    print(f"swarm scenario: wrote {args.out} ({name}; `swarm design {args.out}` designs it)",
          file=sys.stderr)
    return EXIT_OK


# --- warm, and the processes of a run ---------------------------------------------------

def cmd_warm(args) -> int:
    import shutil

    from ..core import kernels
    began = time.perf_counter()
    kernels.warm()
    took = time.perf_counter() - began
    stale = kernels.stale_caches()
    for old in stale:  # the machine code of sources this package no longer has
        shutil.rmtree(old, ignore_errors=True)
    dispatchers = list(kernels.dispatchers().values())
    compiled = sum(1 for f in dispatchers if f.stats.cache_misses)
    if not args.quiet:
        where = dispatchers[0].stats.cache_path if dispatchers else "nowhere"
        print(f"swarm warm: {len(dispatchers)} kernels in {took:.1f} s: {compiled} compiled, "
              f"{len(dispatchers) - compiled} loaded from the cache ({where})"
              + (f"; removed {len(stale)} cache(s) of older sources" if stale else ""))
    return EXIT_OK


# swarm world|agent|record ARGS: the module whose main(argv) each runs, with its own flags;
# the launcher forks the same mains.
PROCESSES = {"world": MAINS["world"], "agent": MAINS["agent"], "record": MAINS["recorder"]}


def run_process(name: str, argv: list[str]) -> int:
    """``swarm NAME ARGS``: the process ``NAME`` of a run, as ``python -m`` would run it."""
    import importlib
    return importlib.import_module(PROCESSES[name]).main(argv)


def cmd_router(args) -> int:
    import signal
    import threading

    from ..core.scenarios import scenario
    from ..core.errors import SwarmError
    from ..runtime.flags import lease_from
    from ..runtime.transport import Connection, share_the_cores
    listen = args.listen or [f"{'tls' if args.secure else 'tcp'}/0.0.0.0:7447"]
    try:
        share_the_cores(args.scheduling)  # it carries every message of the run
        if args.secure and not args.scenario:
            raise FlagError("--secure needs --scenario (and --run): the access rules come "
                             "from the scenario's graph and the run id")
        s = scenario.load(args.scenario) if args.secure else None
        connection = Connection("router", tuple(args.connect or ()), tuple(listen),
                                run=args.run, secure=args.secure,
                                zenoh_config=args.zenoh_config, lease=lease_from(args.lease))
        session = connection.open("router", s)
    except (SwarmError, ValueError) as exc:
        print(f"swarm router: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    print(f"swarm router: routing on {', '.join(listen)} (Ctrl-C to stop)", file=sys.stderr,
          flush=True)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    try:
        stop.wait()
    except KeyboardInterrupt:
        pass
    session.close()
    return EXIT_OK


COMMANDS = {"graph": cmd_graph, "design": cmd_design, "sim": cmd_sim, "up": cmd_up,
            "host": cmd_up,
            "bench": cmd_bench, "router": cmd_router, "analyze": cmd_analyze,
            "replay": cmd_replay, "fault": cmd_fault, "certs": cmd_certs,
            "scenario": cmd_scenario, "layout": cmd_layout,
            "falsify": cmd_falsify, "status": cmd_status, "compose": cmd_compose,
            "ros2": cmd_ros2, "export": cmd_export, "warm": cmd_warm}
