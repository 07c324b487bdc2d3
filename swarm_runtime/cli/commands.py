"""What each ``swarm`` command does: ``cmd_NAME(args)`` returns the exit status, and the
text it prints is shaped in ``report.py``."""

from __future__ import annotations

import os
import signal
import sys
import time
from pathlib import Path

from .started import STARTED_UNIX
from ..core import jsonio
from ..core.errors import (EXIT_BAD_INPUT, EXIT_CUT_SHORT, EXIT_FAILED, EXIT_NOT_CERTIFIED, EXIT_OK,
                           FlagError, Interrupted, StopNow, SwarmError)
from ..core.verdict import Verdict
from ..runtime.flags import timing_overrides
from ..runtime.forking import MAINS
from . import bundled
from .falsify import cmd_falsify
from .report import (ReadingProgress, bench_figures, design_headline, graph_report,
                     print_analysis, print_bench, print_design, print_graph, print_run,
                     print_verdict)
from .status import cmd_status
from .ros2 import cmd_export, cmd_ros2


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
    d = design_file.design_for(s, None)  # from the design cache when it holds it
    if args.save:
        Path(args.save).mkdir(parents=True, exist_ok=True)
        saved = design_file.save(d, s, design_file.cached_path(s, args.save))
        print(f"saved to {saved}", file=sys.stderr)
    if args.json:
        print(jsonio.dumps(design_to_dict(d)))
    else:
        print_design(d)
    return design_exit_status(d)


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


def _check_port_free(port: int, flag: str, why: str) -> None:
    """A loopback port for ``flag`` that nobody listens on; else an error naming it."""
    import socket

    from ..core.errors import ScenarioError
    if not 0 < port < 65536:
        raise ScenarioError(f"expected a port in 1..65535, got {port}", flag)
    with socket.socket() as probe:
        try:
            probe.bind(("127.0.0.1", port))
        except OSError as exc:
            raise PortBusy(f"port {port} on 127.0.0.1 is not free ({exc.strerror}): "
                           f"{why}", flag) from None


class PortBusy(SwarmError):
    """A port a flag names is taken (``_check_port_free``)."""

    def __init__(self, message: str, flag: str):
        super().__init__(f"{flag}: {message}")


def _check_space(out: Path, d, record: bool) -> None:
    """Room in ``out`` for the run's verdict and arrays (the world keeps it from tick 0:
    world.results_size) and the design, else a SwarmError that says what is needed and
    what is free; and a warning when the recording will not fit
    (tools.recording.recording_size): it would break off mid-run, and the run go on
    unrecorded."""
    from ..runtime.files import free_bytes
    from ..runtime.world import results_size
    from ..tools import recorder
    from ..tools.recording import recording_size, recording_tick_size
    import pickle
    free = free_bytes(out)
    need = (results_size(d) + len(pickle.dumps(d)) + LOGS_SPACE
            + (recorder.RESERVE if record else 0))
    if free < need:
        raise SwarmError(f"--out {out}: {free / 1e6:.2f} MB free, and the run's verdict and "
                         f"arrays need {need / 1e6:.2f} MB: free some space or give another "
                         "--out")
    if record and free < need + (size := recording_size(d)):
        s = d.scenario
        fits = (free - need) / recording_tick_size(d) * s.tick
        _tell(f"swarm up: warning: --out {out} has {free / 1e6:.2f} MB free, and the recording "
              f"needs about {size / 1e6:.1f} MB: it will break off near t = {fits:.1f} s of "
              f"{s.horizon:g} s, and the rest of the run go unrecorded (exit status 3; the "
              "verdict is kept). --no-record runs it without one", sys.stderr)


LOGS_SPACE = 64 * 1024  # [B] the processes' logs, about


def _check_scheduling_variable() -> None:
    """$SWARM_SCHEDULING, read by every process a launch starts: named here, not in a log."""
    from ..runtime.flags import ENV_SCHEDULING, check_scheduling
    check_scheduling(os.environ.get(ENV_SCHEDULING) or "batch")


def agent_list(text: str | None, s, default_all: bool) -> tuple[int, ...]:
    """``--agents 1-4,9``: the agents named, each one of the scenario's; a SwarmError
    that names what is wrong."""
    if text is None:
        return tuple(s.agent_ids) if default_all else ()
    chosen: list[int] = []
    for part in text.split(","):
        first, dash, last = part.strip().partition("-")
        try:
            ids = range(int(first), int(last) + 1) if dash else [int(first)]
        except ValueError:
            raise SwarmError(f"--agents {text!r}: expected ids and ranges such as 1-4,9, got "
                             f"{part.strip()!r}") from None
        chosen += [i for i in ids if i not in chosen]
    unknown = [i for i in chosen if i not in s.agent_ids]
    if unknown or not chosen:
        raise SwarmError(f"--agents {text!r}: the scenario has agents {min(s.agent_ids)}-"
                         f"{max(s.agent_ids)}" + (f"; no agent {unknown}" if unknown else ""))
    return tuple(chosen)


def run_net(args):
    """Where this host's share sits (``launcher.Net``), from the flags of up and host."""
    from ..runtime.launcher import Net
    from ..runtime.transport import check_endpoint
    world = args.command == "up" or args.world
    try:
        for e in [*args.listen, *args.connect]:
            check_endpoint(e)
    except ValueError as exc:
        raise SwarmError(f"--listen/--connect: {exc}") from None
    if not world and not args.connect:
        raise SwarmError("swarm host without --world needs --connect ENDPOINT: the router on "
                         "this host, or the hub's address")
    if not world and args.listen:
        raise SwarmError("--listen is where the world listens: give it with --world")
    if args.zenoh_config:
        from ..runtime.transport import config_from_file
        config_from_file(args.zenoh_config)  # read here: a bad file is named before any start
    return Net(world=world, listen=tuple(args.listen), connect=tuple(args.connect),
               mode=args.mode, zenoh_config=args.zenoh_config, lease=args.lease)


def cmd_up(args) -> int:
    from ..runtime import design_file, launcher
    from ..tools.recording import coverage_gap
    from ..core.scenarios import scenario
    _check_scheduling_variable()
    s = scenario.load(args.scenario, **timing_overrides(args))
    net = run_net(args)
    here = agent_list(args.agents, s, default_all=args.command == "up")
    if not net.world and not here:
        raise SwarmError("swarm host: nothing to run here: give --agents LIST, or --world")
    if not net.world and (args.rerun or args.foxglove is not None):
        raise SwarmError("the Rerun flags and --foxglove come from the recorder, which runs "
                         "with the world: give them on the host with --world")
    if args.command == "host" and args.secure == "":
        raise SwarmError("swarm host --secure needs DIR: every host of a run uses "
                         "certificates of one authority (swarm certs DIR SCENARIO)")
    if args.port is not None and args.listen:
        raise SwarmError("--port is the loopback port of a run on one machine; with --listen "
                         "the world listens where --listen says")
    if args.port is not None:
        _check_port_free(args.port, "--port", "the world listens there")
    from ..runtime.files import writable_directory
    # Before the design's seconds; made by the launch, after every other check.
    out_dir = writable_directory(args.out or "runs", "--out", create=False)
    rerun = _optional_view(args, "Rerun", lambda: _live_view(args)) if args.rerun else None
    if args.foxglove is not None:
        from ..core.errors import ScenarioError
        if args.no_record:
            raise ScenarioError("the live view comes from the recorder: drop --no-record",
                                "--foxglove")
        args.foxglove = _optional_view(args, "Foxglove", lambda: _foxglove_port(args.foxglove))
    # Designed here (or taken from the design cache), once: the launch writes it for the
    # run's processes, and the first line says what the run can show.
    d = design_file.design_for(s, None)
    if net.world:
        _check_space(out_dir, d, record=not args.no_record)
    headline = design_headline(d)
    if headline and not args.json:
        _tell(headline, sys.stdout)
    if not args.quiet:
        share = (f"{len(here)} agent processes" if len(here) < len(s.agents)
                 else f"{len(s.agents)} agent processes")
        _tell(f"swarm {args.command}: {s.name}: " + ("a world and " if net.world else "")
              + share + ("" if len(here) == len(s.agents) else
                         f" of {len(s.agents)} ({', '.join(map(str, here))})"), sys.stderr)
        if args.secure is not None:
            where = args.secure or "a throwaway CA in OUT/certs"
            _tell(f"swarm up: secure mode: mutual TLS and access control from the graph; "
                  f"certificates: {where}", sys.stderr)
    signals = []

    def interrupted(signum, frame):
        # The first Ctrl-C or SIGTERM: the launcher stops the run through the world. The
        # next one: at once, wherever it lands (even inside that stop).
        signals.append(signum)
        raise Interrupted(signum) if len(signals) == 1 else StopNow

    signal.signal(signal.SIGINT, interrupted)
    signal.signal(signal.SIGTERM, interrupted)
    launch = launcher.up(args.scenario, here, out=args.out, port=args.port, run=args.run,
                         deadline=args.deadline, progress=not args.quiet,
                         overrides=timing_overrides(args), record=not args.no_record,
                         rerun=rerun, foxglove=args.foxglove,
                         world_flags=["--on-loss", args.on_loss,
                                      "--missing-input", args.missing_input,
                                      *(["--pace", repr(args.pace)] if args.pace else [])],
                         secure=args.secure, started_unix=STARTED_UNIX,
                         recording_check=coverage_gap, design=d, net=net)
    v = launch.verdict
    code = up_exit_status(launch) if net.world else host_exit_status(launch)
    if args.json and not net.world:
        print(jsonio.dumps({"run": launch.run, "processes": launch.agent_status,
                            "message": launch.message, "exit_status": code}))
    elif args.json:
        out = v.to_json() if v is not None else {"ok": False}
        out["supervisor"] = {"message": launch.message, "exit_status": code,
                             "died": launch.died, "recording_gap": launch.recording_gap,
                             "recorder_failure": launch.recorder_failure,
                             "agent_failure": launch.agent_failure,
                             "reached_tick_0": launch.ran}
        print(jsonio.dumps(out))
    elif v is not None and launch.ran:  # no table of a run stopped before tick 0
        print_run(v, launch.run)
    if launch.startup_s is not None and not args.json:
        print(f"start-up: {launch.startup_s:.1f} s from the command to tick 0")
    print(f"swarm {args.command}: {launch.message}; files in {launch.out}", file=sys.stderr)
    return code


def _optional_view(args, name: str, check):
    """``check()``, the live view it makes ready; with ``--viewer-optional``, a view that
    cannot start or be reached (a ViewerError, a missing extra, a busy port) is a warning
    and None: the run goes on without it. A misuse of the flags stays an error."""
    from ..core.errors import MissingExtraError
    from ..tools.live import ViewerError
    try:
        return check()
    except (ViewerError, MissingExtraError, PortBusy) as exc:
        if not args.viewer_optional:
            raise
        _tell(f"swarm {args.command}: warning: no live {name} view ({exc}); the run goes on "
              "without it (--viewer-optional)", sys.stderr)
        return None


def _foxglove_port(port: int) -> int:
    """``--foxglove PORT``, checked before any process starts."""
    from ..core.errors import require
    require("foxglove", "viz", "--foxglove")
    _check_port_free(port, "--foxglove", "the recorder serves Foxglove there")
    return port


def _live_view(args) -> tuple[str, str | None]:
    """The Rerun view of ``swarm up``, checked before any process starts: a viewer that
    cannot start, or a URL where none listens, is an error now, not a recorder that dies
    while the world waits for it. ``--spawn`` starts the viewer here (the recorder then
    connects to it)."""
    from ..core.errors import ScenarioError
    from ..tools.live import check_reachable, parse_rerun_flag, spawn_viewer
    flag = "--rerun-connect" if args.rerun[0] == "connect" else f"--{args.rerun[0]}"
    try:
        rerun = parse_rerun_flag(args.rerun)
    except ValueError as exc:
        raise ScenarioError(str(exc).replace("--connect", "--rerun-connect"), None) from None
    assert rerun is not None  # None only when the flag is not given
    if args.no_record:
        raise ScenarioError("the live view comes from the recorder: drop --no-record", flag)
    mode, target = rerun
    if mode == "serve":
        assert target is not None  # serve comes with its port
        if args.secure is not None:
            raise ScenarioError("Rerun's server listens on every interface with no "
                                "authentication: a secure run cannot serve it; use "
                                "--save FILE.rrd", flag)
        _check_port_free(int(target), flag, "the recorder serves Rerun there")
    elif mode == "spawn":
        url = spawn_viewer()
        if not args.quiet:
            _tell(f"swarm {args.command}: the Rerun viewer listens at {url}", sys.stderr)
        return "connect", url
    elif mode == "connect":
        return mode, check_reachable(target)
    return mode, target


def host_exit_status(launch) -> int:
    """``swarm host`` without the world: 0 when every process of this host ended at the
    world's Stop, 3 when one did not (died, or ended without it) or on Ctrl-C."""
    if launch.interrupted:
        return EXIT_CUT_SHORT
    return EXIT_CUT_SHORT if launch.died or not launch.agent_status else EXIT_OK


def _tell(text: str, stream) -> None:
    """A line before the launch: a reader that went away (`swarm up ... | head -1`) stops
    nothing, as it stops nothing once the run is under way (``launcher._say``)."""
    try:
        stream.write(text + "\n")
        stream.flush()
    except (OSError, ValueError):
        pass


def up_exit_status(launch) -> int:
    """``swarm up``: 3 cut short; else the verdict's (0, 4 or 1) when the world's exit
    status says the same; 1 when there is no verdict, or the world says otherwise."""
    v = launch.verdict
    if launch.cut_short or launch.interrupted:
        return EXIT_CUT_SHORT
    if v is None or launch.world_status != v.exit_status:
        return EXIT_FAILED
    return v.exit_status


def cmd_bench(args) -> int:
    import tempfile

    from .parser import bench_agent_counts
    if (args.scenario is None) == (args.agents is None):
        raise SwarmError("give a scenario file or --agents N (a generated grid swarm), "
                         "not both and not neither")
    _check_scheduling_variable()
    counts = bench_agent_counts(args.agents) if args.agents is not None else ()
    if len(counts) > 1 or (args.agents is not None and "," in args.agents):
        return _bench_curve(args, counts)
    generated = None
    if counts:
        from ..core.scenarios import generate
        generated = tempfile.TemporaryDirectory()
        args.scenario = str(Path(generated.name) / f"grid{counts[0]}.toml")
        Path(args.scenario).write_text(generate.grid_scenario(counts[0]), encoding="utf-8")
    try:
        figures = _bench_one(args, args.scenario, timing_overrides(args))
    finally:
        if generated is not None:
            generated.cleanup()
    if args.json:
        print(jsonio.dumps(figures))
    else:
        print_bench(figures)
    ok = figures["distributed_ok"] and (args.secure is None or figures["secure"]["ok"])
    return EXIT_OK if ok else EXIT_FAILED


# swarm bench --agents N,N,...: above this many robots a run takes a short horizon
# unless --horizon is given, so that 256 robots finish in minutes, not an hour.
CURVE_FULL_HORIZON_UP_TO = 64


def curve_short_horizon(agents: int) -> float:
    """The horizon [s] of a curve's run of ``agents`` robots, above
    ``CURVE_FULL_HORIZON_UP_TO``: 1 s at 128, falling as 1 / N^2 (the design's tick falls
    3.1 times from 64 robots to 128, and each tick costs about N), to two significant
    digits.

    >>> curve_short_horizon(128), curve_short_horizon(256)
    (1.0, 0.25)
    """
    return float(f"{(128 / agents) ** 2:.2g}")


def _bench_one(args, path: str, overrides: dict) -> dict:
    """``swarm bench`` of one scenario file: the reference, the distributed run (and the
    secure one with --secure), as ``report.bench_figures``; with the seconds its design
    took in this process (``design_s``: 0 or so when the design cache had it)."""
    import tempfile

    from ..runtime import design_file, launcher
    from ..core import kernels, sim
    from ..core.scenarios import scenario
    s = scenario.load(path, **overrides)
    t_design = time.perf_counter()
    d = design_file.design_for(s, None)
    design_s = time.perf_counter() - t_design
    # Compiled kernels loaded first: the distributed run's processes load theirs before
    # tick 0 too (kernels.warm), and 0.1-0.3 s each is start-up, not ticks.
    kernels.warm()
    t0 = time.perf_counter()
    ref = sim.run_lockstep(d)
    ref_wall = time.perf_counter() - t0
    K = len(ref.times) - 1

    def distributed(secure) -> tuple[Verdict | None, dict]:
        """One run as processes: its verdict, and ok, ticks/s, lockstep, wall and start-up
        seconds (start-up: from the launch, design included, to tick 0)."""
        with tempfile.TemporaryDirectory() as tmp:
            launch = launcher.up(path, s.agent_ids, out=tmp, progress=False,
                                 overrides=overrides, record=False, secure=secure,
                                 started_unix=time.time(), sample_memory=True)
        v = launch.verdict
        c = v.counters if v is not None else {}
        run_s, ticks = c.get("run_seconds", float("nan")), c.get("ticks", 0)
        memory = launch.memory
        return v, {"ok": v is not None and v.ok, "ticks": ticks,
                   "ticks_per_s": ticks / run_s if ticks else 0.0, "lockstep_s": run_s,
                   "wall_s": launch.wall_time, "startup_s": launch.startup_s,
                   "memory": {"pss_total_mb": memory.pss_mb,
                              "peak_rss_mb": dict(memory.peak_mb)} if memory else {}}

    v, plain = distributed(None)
    # The secure run in the same invocation, so that the ratio means something.
    secure = distributed(args.secure)[1] if args.secure is not None else None
    figures = bench_figures(d.scenario, K, ref_wall, v, plain, secure)  # the tick it ran
    figures["design_s"] = design_s
    figures["held_to_horizon"] = _held_to_horizon(v)
    return figures


def _held_to_horizon(v: Verdict | None) -> bool:
    """The distributed run reached its horizon with no missed deadline, and held there:
    every estimate within its bound, every funnel's e in (-1, 0), every task whose window
    it reached satisfied. A horizon cut short of the task windows (the curve's large
    swarms) leaves them unreached, which the verdict counts as not satisfied."""
    if v is None or v.status != 0 or v.stop_reason != "horizon":
        return False
    lo, hi = v.task_e_range
    return (v.counters.get("deadline_misses", 0) == 0 and -1.0 < lo and hi < 0.0
            and v.all_pairs_max_xi_over_rho < 1.0 and all(e.held for e in v.estimates)
            and all(t.satisfied or not t.evaluated for t in v.tasks))


def _bench_curve(args, counts: tuple[int, ...]) -> int:
    """``swarm bench --agents 16,64,...``: one generated grid per N, benched in turn; one
    table row per N (with --json, a list of the one-N figures, each with the horizon it
    ran and the processes it left behind).

    Each N is benched by a ``swarm bench --agents N --json`` of its own: a process that
    has run a swarm no longer forks the next one's processes (``forking.safe``), and
    each would start by exec, slower and larger than the one-N bench measures."""
    import json
    import subprocess

    from .report import print_bench_curve
    rows = []
    for n in counts:
        overrides = timing_overrides(args)
        short = n > CURVE_FULL_HORIZON_UP_TO and "horizon" not in overrides
        if short:
            overrides["horizon"] = curve_short_horizon(n)
        argv = [sys.executable, "-m", "swarm_runtime.cli", "bench", "--agents", str(n),
                "--json", *(x for k, v in overrides.items() for x in (f"--{k}", str(v)))]
        if args.secure is not None:
            argv += ["--secure", args.secure] if args.secure else ["--secure"]
        print(f"swarm bench: {n} robots"
              + (f", horizon {overrides['horizon']:g} s (short, above "
                 f"{CURVE_FULL_HORIZON_UP_TO} robots; --horizon sets it)" if short else "")
              + " ...", file=sys.stderr, flush=True)
        done = subprocess.run(argv, stdout=subprocess.PIPE, text=True)
        try:
            figures = json.loads(done.stdout)
        except ValueError:
            raise SwarmError(f"the bench of {n} robots gave no figures (exit status "
                             f"{done.returncode}); its errors are above") from None
        figures["horizon_s"] = figures["ticks"] * figures["tick_s"]
        figures["short_horizon"] = short
        figures["left_behind"] = _processes_running(argv)
        rows.append(figures)
    if args.json:
        print(jsonio.dumps(rows))
    else:
        print_bench_curve(rows)
    ok = all(f["held_to_horizon"] and not f["left_behind"]
             and (args.secure is None or f["secure"]["ok"]) for f in rows)
    return EXIT_OK if ok else EXIT_FAILED


def _processes_running(argv: list[str]) -> list[int]:
    """The ids of the processes whose command line is ``argv``: a bench's own process and
    its forked children carry it (none once it has exited and stopped every process)."""
    want, found = "\0".join(argv) + "\0", []
    for entry in Path("/proc").iterdir() if Path("/proc").is_dir() else ():
        if not entry.name.isdigit():
            continue
        try:
            if (entry / "cmdline").read_text(errors="replace") == want:
                found.append(int(entry.name))
        except OSError:
            continue  # it ended meanwhile
    return sorted(found)


def cmd_analyze(args) -> int:
    from ..tools.analyze import analyze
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
            _check_port_free(int(target), "--serve", "swarm replay serves Rerun there")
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
                except protocol.ProtocolError:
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
    from ..core import kernels
    began = time.perf_counter()
    kernels.warm()
    took = time.perf_counter() - began
    dispatchers = list(kernels.dispatchers().values())
    compiled = sum(1 for f in dispatchers if f.stats.cache_misses)
    if not args.quiet:
        where = dispatchers[0].stats.cache_path if dispatchers else "nowhere"
        print(f"swarm warm: {len(dispatchers)} kernels in {took:.1f} s: {compiled} compiled, "
              f"{len(dispatchers) - compiled} loaded from the cache ({where})")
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
