"""The ``swarm`` command's flags: one parser, a subparser per command."""

from __future__ import annotations

import argparse

from .. import __version__
from ..core.errors import SwarmError
from . import bundled
from .ros2 import add_parsers as add_ros2_parsers
from ..runtime.flags import add_lease_flag, add_scheduling_flag, add_timing_flags, pace, \
    positive_float, positive_int
from ..tools.live import add_rerun_flags, legacy_rerun_flag

# tools.foxglove_live.DEFAULT_PORT, which is not imported here: it loads the recording's
# schemas, and every command would pay for them (a test keeps the two equal).
FOXGLOVE_PORT = 8765


def add_run_secure_flag(p, what: str = "") -> None:
    """``--secure [DIR]`` of the commands that start a run (``up``, ``bench``): the
    certificates in DIR, or a throwaway authority made for the run. The commands and
    processes that join a run (``fault``, ``router``, the processes) take ``--secure DIR``:
    they need certificates of the run's authority."""
    p.add_argument("--secure", nargs="?", const="", metavar="DIR",
                   help=(what + ": " if what else "") + "secure mode: mutual TLS and access "
                        "control from the graph; with the certificates in DIR, or a "
                        "throwaway authority made for the run")


def add_scenario_json_flag(q) -> None:
    q.add_argument("--json", action="store_true",
                   help="print one JSON object: the scenario's name, and its TOML (without "
                        "--out) or where it was written")


def add_join_flags(p) -> None:
    """How ``swarm fault`` and ``swarm status`` find a running swarm: by its id, through
    the run.json that ``swarm up`` writes (``run_file.py``); ``--connect`` and ``--secure``
    win over what the file says."""
    p.add_argument("--run", required=True,
                   help="the run id (swarm up prints it): its endpoint and certificates are "
                        "read from runs/<id>/run.json")
    p.add_argument("--runs", metavar="DIR",
                   help="the folder of runs to look in: DIR/<id>/run.json, or DIR/run.json "
                        "(a swarm up --out DIR; default runs)")
    p.add_argument("--connect", metavar="ENDPOINT",
                   help="the world's endpoint, over what run.json says (without either: "
                        "tcp/127.0.0.1:7447, tls/ with --secure)")
    p.add_argument("--secure", metavar="DIR",
                   help="a secure run: the certificates (operator.pem) in DIR, over those "
                        "run.json names; connect to tls/")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="swarm", description="Multi-agent STL control with k-hop prescribed-performance "
                                  "observers (Zaccherini, Liu, Dimarogonas).")
    parser.add_argument("--version", action="version", version=f"swarm-runtime {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("graph", help="graph analysis: k-hop sets, M_i, clusters, cluster graph")
    p.add_argument("scenario", help="scenario TOML file")
    p.add_argument("--json", action="store_true", help="print one JSON object")

    p = sub.add_parser("design", help="the full funnel and observer design and its verdict")
    p.add_argument("scenario", help="scenario TOML file")
    p.add_argument("--json", action="store_true", help="print the design as JSON")
    p.add_argument("--save", metavar="DIR",
                   help="also write the design into the design cache DIR, where a process "
                        "that SWARM_DESIGNS points to DIR finds it (the container image's "
                        "designs are made so)")
    p.add_argument("--choose", action="store_true",
                   help="where the design as written is not certified, search Theorem 2's free "
                        "parameters for a choice that is (as [design] choose = true does), "
                        "and print what it moved")
    p.add_argument("--repair", metavar="OUT.toml",
                   help="where the design is not certified, search the smallest change to "
                        "the tasks (a goal radius, a pair bound, a later window, a goal region "
                        "added, a read agent's bound, u_max) that certifies it; write the "
                        "repaired scenario to OUT.toml and print what changed (docs/design.md)")

    p = sub.add_parser("layout", help="a Foxglove layout for the scenario's runs: the swarm, "
                                      "the funnels and the observer errors")
    p.add_argument("scenario", help="scenario TOML file")
    p.add_argument("--out", metavar="FILE", help="write the layout here (default: stdout)")

    p = sub.add_parser("compose", help="the docker-compose file that runs the scenario as "
                                       "containers: a router, the world, the recorder and "
                                       "one service per agent")
    p.add_argument("scenario", help="scenario TOML file, under the project's scenarios/ (the "
                                    "image holds those); run from the project's directory")
    p.add_argument("--secure", action="store_true",
                   help="secure mode: mutual TLS and access control from the graph, each "
                        "service with its own certificates (docker-compose.secure.yml)")
    p.add_argument("--out", metavar="FILE", help="write the file here (default: stdout); the "
                                                 "build context and ./runs are given from it")
    p.add_argument("--run", metavar="ID", help="the run id, and the directory under runs/ "
                                               "(default compose, or compose-secure)")

    p = sub.add_parser("sim", help="run the in-process reference simulation and print a verdict")
    p.add_argument("scenario", help="scenario TOML file")
    p.add_argument("--mode", choices=("lockstep", "continuous"), default="lockstep",
                   help="lockstep: the sampled-data scheme of the runtime (default); "
                        "continuous: the stiff-solver ground truth")
    add_timing_flags(p)
    p.add_argument("--json", action="store_true", help="print the verdict as JSON")

    p = sub.add_parser("falsify", help="search the disturbance within its bound and the "
                                       "initial errors for the least margins of the design")
    p.add_argument("scenario", help="scenario TOML file")
    p.add_argument("--budget", type=positive_int, default=24, metavar="N",
                   help="lockstep runs of the search, in all (default 24)")
    p.add_argument("--seed", type=int, default=0, help="seed of the search (default 0)")
    p.add_argument("--out", metavar="WORST.toml",
                   help="write the worst case found as a scenario file (swarm sim runs it)")
    p.add_argument("--force", action="store_true", help="overwrite the --out file")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")
    p.add_argument("--json", action="store_true", help="print the result as JSON")

    p = sub.add_parser("up", help="run the swarm as processes: a world and one per agent")
    _add_run_flags(p, host=False)

    p = sub.add_parser("host", help="start this host's share of a run across machines: "
                                    "some agents, or the world, supervised as swarm up does")
    _add_run_flags(p, host=True)

    p = sub.add_parser("certs", help="create a throwaway certificate authority and one "
                                     "certificate per process, for secure mode")
    p.add_argument("dir", help="directory to write ca.pem and NAME.pem/NAME.key into")
    p.add_argument("scenario", nargs="?",
                   help="scenario whose agents get certificates (default: the bundled case "
                        "study, swarm scenario paper16)")
    p.add_argument("--days", type=int, default=30, help="validity in days (default 30)")
    p.add_argument("--json", action="store_true", help="print what was written as JSON")

    p = sub.add_parser("bench", help="ticks per second: distributed run against the in-process "
                                     "reference, with the time per phase")
    p.add_argument("scenario", nargs="?", help="scenario TOML file (or --agents N)")
    # Read as text, checked by bench_agent_counts in cmd_bench: a bad list is then one
    # line on stderr, where argparse would print its usage first.
    p.add_argument("--agents", metavar="N[,N...]",
                   help="bench a generated grid swarm of N robots (swarm scenario grid) "
                        "instead of a scenario file; a comma list (16,64,128,256) prints "
                        "one row per N: the curve against N")
    p.add_argument("--json", action="store_true", help="print the figures as JSON")
    add_run_secure_flag(p, "also run it in secure mode and compare the two")
    add_timing_flags(p)

    p = sub.add_parser("analyze", help="analyse a recording: tasks, bounds, links, figures")
    p.add_argument("recording", help="a recording (.mcap) written by the recorder")
    p.add_argument("--out", metavar="DIR",
                   help="write report.md, report.html, analysis.json and the figures here")
    p.add_argument("--agent", type=int, default=None,
                   help="the agent of the figures (default 2, as in the paper's Fig. 4, or "
                        "the lowest id if there is no agent 2)")
    p.add_argument("--json", action="store_true", help="print the analysis as JSON")
    p.add_argument("--format", action="append", metavar="FMT",
                   help="the figures' format: png (default), svg, pdf; repeated or "
                        "comma-separated for several (report.html embeds svg if asked, "
                        "else png)")
    p.add_argument("--dpi", type=positive_int, default=None,
                   help="the resolution of png figures, in dots per inch (default 200)")

    p = sub.add_parser("replay", help="stream a recording to Rerun, as the live view does "
                                      "(--serve: until Ctrl-C)")
    # Optional to argparse only: --connect [URL] and --serve [PORT] take a recording written
    # after them as their own value; reclaim_scenario gives it back, or says it is missing.
    p.add_argument("recording", nargs="?", help="a recording (.mcap) written by the recorder")
    add_rerun_flags(p, required=True)
    p.add_argument("--json", action="store_true", help="print what was streamed as JSON")

    p = sub.add_parser("fault", help="send a link fault to a running swarm")
    p.add_argument("kind", choices=("drop", "loss", "delay", "partition", "kill", "pause"))
    add_join_flags(p)
    p.add_argument("--source", type=int, help="link faults: the sender")
    p.add_argument("--target", type=int, help="link faults: the receiver")
    p.add_argument("--both", action="store_true", help="both directions of the link")
    p.add_argument("--loss", type=float, default=0.0, help="loss probability (kind loss)")
    p.add_argument("--correlation", type=float, default=0.0,
                   help="Gilbert-Elliott stickiness of the bad state (kind loss)")
    p.add_argument("--delay", type=int, default=0, help="ticks (kind delay)")
    p.add_argument("--groups", help='partition groups, e.g. "1,2,3|4,5,6"')
    p.add_argument("--agent", type=int, help="kill, pause: the agent (swarm up applies it)")
    p.add_argument("--duration", type=positive_float, required=True, metavar="S",
                   help="seconds until the heal")
    p.add_argument("--wait", type=positive_float, default=10.0, metavar="S",
                   help="seconds to wait for the world to confirm (default 10)")
    p.add_argument("--json", action="store_true", help="print the outcome as JSON")

    p = sub.add_parser("status", help="who is alive in a running swarm, its tick and the "
                                      "faults in force (it only listens)")
    add_join_flags(p)
    p.add_argument("--wait", type=positive_float, default=5.0, metavar="S",
                   help="seconds to wait for the world to answer (default 5)")
    p.add_argument("--json", action="store_true", help="print one JSON object")

    add_ros2_parsers(sub)  # ros2, export

    p = sub.add_parser("scenario", help="generate a valid scenario file: a random swarm, or "
                                        "robots on a grid, a ring or a line; or write a "
                                        "bundled one by name (paper16: the case study)")
    layouts = p.add_subparsers(dest="layout", required=True, metavar="LAYOUT|NAME")
    for layout, text in (("random", "omni robots on a jittered grid with a sparse random graph"),
                         ("grid", "robots on a square grid, linked to their grid neighbours"),
                         ("ring", "robots on a circle, each linked to the next"),
                         ("line", "robots on a line, each linked to the next")):
        q = layouts.add_parser(layout, help=text, description=text + "; prints the TOML, or "
                               "writes it with --out")
        q.add_argument("--agents", type=int, required=True, metavar="N", help="number of robots")
        q.add_argument("--k", type=int, default=3, help="hops of the observer (default 3)")
        q.add_argument("--seed", type=int, default=0,
                       help="seed of the draw and of the disturbance (default 0)")
        if layout == "random":
            q.add_argument("--tasks", choices=("mix", "paper", "goals"), default="mix",
                           help="mix: goals, distances, avoidance and linear predicates under "
                                "G, F and F G (default); paper: G[4,5] goals and distances as "
                                "the case study; goals: goal regions only")
        q.add_argument("--out", metavar="FILE", help="write the scenario here (default: stdout)")
        q.add_argument("--force", action="store_true", help="overwrite FILE if it exists")
        add_scenario_json_flag(q)
    for name in bundled.names():  # the package's own files, as they are
        text = f"bundled: {bundled.describe(name) or 'a scenario file'}"
        q = layouts.add_parser(name, help=text, description=text + "; prints the TOML, or "
                               "writes it with --out")
        q.add_argument("--out", metavar="FILE", help="write the scenario here (default: stdout)")
        q.add_argument("--force", action="store_true", help="overwrite FILE if it exists")
        add_scenario_json_flag(q)
        q.set_defaults(bundled=name)

    p = sub.add_parser("router", help="run a Zenoh router for runs across machines")
    p.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                   help="endpoint to listen on (default tcp/0.0.0.0:7447; repeatable)")
    p.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                   help="another router to connect to (repeatable)")
    p.add_argument("--secure", metavar="DIR",
                   help="secure mode: router.pem from DIR, tls/ only, the access rules of "
                        "--scenario and --run")
    p.add_argument("--scenario", help="secure mode: the scenario whose graph gives the rules")
    p.add_argument("--run", default="default", help="secure mode: the run id the rules cover")
    p.add_argument("--zenoh-config", metavar="FILE",
                   help="a Zenoh configuration file (JSON5) to start from; the run's own "
                        "settings go on top")
    add_lease_flag(p)
    add_scheduling_flag(p)  # it carries every message of the run
    warm = sub.add_parser("warm", help="compile every kernel into numba's cache, once after "
                                       "an install, so that no run's start-up pays for it")
    warm.add_argument("--quiet", action="store_true", help="print nothing")

    # The processes of a run, with their own flags (`swarm agent --help`): cli.main hands
    # their argv to the process's main before this parser reads it.
    for name, text in PROCESS_HELP.items():
        sub.add_parser(name, help=text, add_help=False)
    return parser


PROCESS_HELP = {"world": "the world process of a run: the physics in lockstep, the verdict",
                "agent": "one agent process of a run: the observer and the funnel law",
                "record": "the recorder process of a run: every message into an MCAP file"}


def _add_run_flags(p, host: bool) -> None:
    """The flags of ``swarm up`` (the whole run here) and ``swarm host`` (this host's
    share of a run across machines: ``--agents``, and ``--world`` on the hub)."""
    # Optional to argparse only: --secure [DIR], --rerun-connect [URL] and --serve [PORT]
    # take a scenario written after them as their own value; reclaim_scenario gives it back,
    # or says it is missing.
    p.add_argument("scenario", nargs="?", help="scenario TOML file")
    p.add_argument("--out", metavar="DIR", help="where the run writes (default runs/<run id>)")
    p.add_argument("--deadline", type=positive_float, default=10.0, metavar="S",
                   help="per-tick deadline of the world for every input (default 10 s)")
    p.add_argument("--port", type=int, help="loopback port of the world (default: a free one)")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")
    p.add_argument("--json", action="store_true", help="print the verdict as JSON")
    p.add_argument("--no-record", action="store_true",
                   help="do not start the recorder (default: DIR/recording.mcap)")
    add_rerun_flags(p, connect="--rerun-connect")  # --connect is Zenoh's here
    p.add_argument("--foxglove", type=int, nargs="?", const=FOXGLOVE_PORT, metavar="PORT",
                   help="serve the run live to Foxglove over WebSocket (default port "
                        f"{FOXGLOVE_PORT})")
    p.add_argument("--viewer-optional", action="store_true",
                   help="a live view (Rerun, Foxglove) that cannot start or be reached is a "
                        "warning, and the run goes on without it (default: an error before "
                        "tick 0)")
    p.add_argument("--on-loss", choices=("continue", "abort"), default="continue",
                   help="a lost agent (killed, paused, past its deadline): carry on without "
                        "it until it rejoins, or end the run (default continue)")
    p.add_argument("--missing-input", choices=("hold", "zero"), default="hold",
                   help="a lost agent's robot: its last hold, or zero input (default hold)")
    p.add_argument("--pace", type=pace, metavar="X",
                   help="run at most X times real time (1: real time, for hardware in the "
                        "loop or to watch it live; default: max, as fast as it goes, "
                        "whatever $SWARM_PACE says)")
    add_run_secure_flag(p)
    add_timing_flags(p)
    net = p.add_argument_group("across machines (docs/deploy.md)")
    if host:
        net.add_argument("--world", action="store_true",
                         help="run the world (and the recorder, unless --no-record) here: "
                              "the hub of the run, listening on --listen")
    net.add_argument("--run", required=host, metavar="ID",
                     help="the run id, the same on every host" + ("" if host else
                                                                   " (default: a fresh one)"))
    net.add_argument("--agents", metavar="LIST",
                     help="the agents to run here, e.g. 1-4,9 (default: "
                          + ("none" if host else "all") + ")")
    net.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                     help="the world listens here, e.g. tcp/0.0.0.0:7447 (repeatable; "
                          "default: a free loopback port)")
    net.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                     help=("where this host's processes connect (a router here, or the "
                           "hub); with --world, " if host else "")
                          + "the routers the world joins (repeatable)")
    net.add_argument("--mode", choices=("router", "peer"), default="router",
                     help="the world's Zenoh mode (default router)")
    net.add_argument("--zenoh-config", metavar="FILE",
                     help="a Zenoh configuration file (JSON5) for every process; the run's "
                          "own settings go on top")
    add_lease_flag(net)


def parse_args(argv: list[str] | None = None):
    """The ``swarm`` command line as flags, with ``--rerun MODE [VALUE]`` of earlier
    versions read as today's flags (and a line on stderr that says so)."""
    import sys
    argv, note = legacy_rerun_flag(sys.argv[1:] if argv is None else list(argv))
    args = build_parser().parse_args(argv)
    if note:
        print(f"swarm {args.command}: note: {note}", file=sys.stderr)
    return args


def bench_agent_counts(text: str) -> tuple[int, ...]:
    """``swarm bench --agents 16,64,128``: the swarm sizes, in the order given; a
    SwarmError that names the item and what was expected (a whole number of at least 2,
    each once).

    >>> bench_agent_counts("16, 64,256")
    (16, 64, 256)
    """
    counts: list[int] = []
    for item in text.split(","):
        try:
            n = positive_int(item.strip())
        except argparse.ArgumentTypeError as exc:
            raise SwarmError(f"--agents {text}: {exc}") from None
        if n < 2:
            raise SwarmError(f"--agents {text}: a swarm needs at least 2 robots, got {n}")
        if n in counts:
            raise SwarmError(f"--agents {text}: {n} is given twice")
        counts.append(n)
    return tuple(counts)


# The positional that a flag with an optional value may have taken, by command.
_POSITIONAL = {"up": ("scenario", ".toml"), "host": ("scenario", ".toml"),
               "bench": ("scenario", ".toml"), "replay": ("recording", ".mcap")}


def reclaim_scenario(args) -> None:
    """``swarm up --secure paper16.toml``, ``swarm up --serve paper16.toml`` and ``swarm
    replay --serve rec.mcap`` (and ``swarm bench --secure FILE``): argparse hands the
    file to the flag before it. A file of the positional's kind there is the positional."""
    name, suffix = _POSITIONAL.get(args.command, (None, ""))
    if name is None or getattr(args, name) is not None:
        return
    rerun = getattr(args, "rerun", None)
    if getattr(args, "secure", None) and args.secure.endswith(suffix):
        setattr(args, name, args.secure)
        args.secure = ""
    elif rerun and len(rerun) == 2 and rerun[0] in ("connect", "serve") \
            and rerun[1].endswith(suffix):
        setattr(args, name, rerun.pop())
    if getattr(args, name) is None and args.command != "bench":
        what = "scenario file" if name == "scenario" else "recording"
        raise SwarmError(f"no {what}: swarm {args.command} FILE{suffix} [flags] (a value "
                         "written right after --secure, --rerun-connect, --connect or "
                         "--serve is taken as theirs)")
