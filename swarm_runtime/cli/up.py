"""``swarm up`` and ``swarm host``: the checks made before any process starts (ports, disk
space, the agents named, the network flags, the live views), the launch, and the exit
status of what ran."""

from __future__ import annotations

import os
import signal
import sys
from pathlib import Path

from .started import STARTED_UNIX
from ..core import jsonio
from ..core.errors import EXIT_CUT_SHORT, EXIT_FAILED, EXIT_OK, Interrupted, StopNow, SwarmError
from ..runtime.flags import timing_overrides
from .report import design_headline, print_run


def check_port_free(port: int, flag: str, why: str) -> None:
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
    """A port a flag names is taken (``check_port_free``)."""

    def __init__(self, message: str, flag: str):
        super().__init__(f"{flag}: {message}")


def _check_space(out: Path, d, record: bool) -> None:
    """Room in ``out`` for the run's verdict and arrays (the world keeps it from tick 0:
    results.results_size) and the design, else a SwarmError that says what is needed and
    what is free; and a warning when the recording will not fit
    (tools.recording.recording_size): it would break off mid-run, and the run go on
    unrecorded."""
    from ..runtime.files import free_bytes
    from ..runtime.results import results_size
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


def check_scheduling_variable() -> None:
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
    check_scheduling_variable()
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
        check_port_free(args.port, "--port", "the world listens there")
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
    check_port_free(port, "--foxglove", "the recorder serves Foxglove there")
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
        check_port_free(int(target), flag, "the recorder serves Rerun there")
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
    nothing, as it stops nothing once the run is under way (``supervisor.say``)."""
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


