"""``swarm ros2 --run ID``: a running swarm as ROS 2 topics over rmw_zenoh; ``swarm export
REC.mcap --ros2 OUT.mcap``: a recording as a ROS 2 bag. What they publish and how:
``tools/ros2.py``; how to see it in ROS 2: docs/ros2.md.

``swarm ros2`` joins the run as ``swarm status`` does (its run.json, ``run_file.py``) and
the ROS 2 side with the Zenoh flags (``--connect``, ``--listen``, ``--mode``): by default a
peer that connects to ``tcp/127.0.0.1:7447``, where rmw_zenoh's router (``ros2 run
rmw_zenoh_cpp rmw_zenohd``) listens. Exit status: 0 when the run ended with the world's
Stop, 3 when the world did not answer or went away without one, 2 for bad input.
"""

from __future__ import annotations

import os
import sys

from ..core.errors import EXIT_CUT_SHORT, EXIT_OK, SwarmError
from ..runtime.flags import positive_float

ROS_ROUTER = "tcp/127.0.0.1:7447"  # rmw_zenohd's default listening endpoint
SILENCE = 60.0  # [s] without a message of the run: it is taken as gone


def _domain(text: str) -> int:
    """A ROS domain id (``--domain``, ``$ROS_DOMAIN_ID``)."""
    import argparse
    from ..tools.ros2 import MAX_DOMAIN
    if not text.strip().isdigit() or int(text) > MAX_DOMAIN:
        raise argparse.ArgumentTypeError(f"{text!r}: a ROS domain id is an integer in "
                                         f"0..{MAX_DOMAIN}")
    return int(text)


def add_parsers(sub) -> None:
    """The ``ros2`` and ``export`` subcommands."""
    p = sub.add_parser("ros2", help="republish a running swarm as ROS 2 topics over rmw_zenoh "
                                    "(poses, /tf, markers, the tasks' funnels)",
                       description="Join a running swarm and publish it as ROS 2 topics with "
                                   "rmw_zenoh's key expressions and CDR payloads, for `ros2 "
                                   "topic echo`, RViz and Foxglove with "
                                   "RMW_IMPLEMENTATION=rmw_zenoh_cpp (docs/ros2.md).")
    p.add_argument("--run", required=True,
                   help="the run id (swarm up prints it): its endpoint is read from "
                        "runs/<id>/run.json")
    p.add_argument("--runs", metavar="DIR",
                   help="the folder of runs to look in (default runs)")
    p.add_argument("--world", metavar="ENDPOINT",
                   help="the world's endpoint, over what run.json says")
    p.add_argument("--scenario", metavar="FILE",
                   help="the run's scenario (default: the one in the run's recording, "
                        "runs/<id>/recording.mcap)")
    p.add_argument("--rate", type=float, default=30.0, metavar="HZ",
                   help="publish at most HZ ticks per second, the newest (default 30; 0: "
                        "every tick)")
    p.add_argument("--wait", type=positive_float, default=10.0, metavar="S",
                   help="seconds to wait for the world to answer (default 10)")
    ros = p.add_argument_group("the ROS 2 side (rmw_zenoh)")
    ros.add_argument("--domain", type=_domain, default=os.environ.get("ROS_DOMAIN_ID", "0"),
                     help="the ROS domain id (default $ROS_DOMAIN_ID, else 0)")
    ros.add_argument("--connect", action="append", default=None, metavar="ENDPOINT",
                     help=f"a Zenoh router of the ROS 2 side (repeatable; default {ROS_ROUTER}, "
                          "where rmw_zenohd listens)")
    ros.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                     help="listen here for ROS 2 nodes (repeatable)")
    ros.add_argument("--mode", choices=("peer", "client", "router"), default="peer",
                     help="the Zenoh mode on the ROS 2 side (default peer, as rmw_zenoh's "
                          "nodes; router with --listen: be the ROS 2 side's router)")

    p = sub.add_parser("export", help="write a recording in another format: a ROS 2 bag")
    p.add_argument("recording", help="a recording (.mcap) written by the recorder")
    p.add_argument("--ros2", required=True, metavar="OUT.mcap",
                   help="write a ROS 2 bag (MCAP, CDR) with the topics of swarm ros2, for "
                        "ros2 bag play and Foxglove")
    p.add_argument("--force", action="store_true", help="overwrite OUT.mcap if it exists")


def cmd_export(args) -> int:
    from ..tools.ros2 import export_bag
    summary = export_bag(args.recording, args.ros2, force=args.force)
    messages = sum(summary.counts.values())
    print(f"swarm export: wrote {summary.path}: {summary.ticks} ticks, {messages} messages on "
          f"{len(summary.counts)} topics (ros2 bag play {summary.path})", file=sys.stderr)
    if summary.end_note:
        print(f"swarm export: the bag ends where the recording does: {summary.end_note}",
              file=sys.stderr)
        return EXIT_CUT_SHORT
    return EXIT_OK


def _scenario(args, address):
    """The run's scenario: ``--scenario``, else the one its recording holds."""
    from ..core.scenarios import scenario
    if args.scenario:
        return scenario.load(args.scenario)
    if address.folder is None:
        raise SwarmError(f"run {args.run!r}: no run folder here to read its scenario from "
                         "(give --scenario FILE)")
    from ..tools.analysis.replay import load_scenario
    from ..tools.recording import RecordingError, read_recording
    path = address.folder / "recording.mcap"
    try:
        return load_scenario(read_recording(path))
    except RecordingError as exc:
        raise SwarmError(f"run {args.run!r}: its scenario is read from its recording, but "
                         f"{exc} (give --scenario FILE)") from None


def cmd_ros2(args) -> int:
    from ..core.wire import protocol
    from ..runtime import design_file
    from ..runtime.transport import ConnectError, Connection, close_quietly, default_endpoint, \
        open_session
    from ..tools.ros2 import gid_of
    from .run_file import listening, locate
    keys = protocol.Keys(args.run)  # a run id that cannot be a key chunk: exit 2
    if args.rate < 0:
        raise SwarmError(f"--rate {args.rate:g}: expected 0 (every tick) or a positive rate")
    args.secure = None
    address = locate(args.run, args.runs, args.world, None, default_endpoint(args))
    if address.secure is not None:
        raise SwarmError(f"run {args.run!r} is a secure run: its access rules let no process "
                         "but the agents, the world and the recorder hear the robots' states")
    if not address.known and not listening(address.endpoint):
        raise address.unknown()
    s = _scenario(args, address)
    d = design_file.design_for(s, None)
    gid_of("")  # the xxhash extra, before anything joins
    try:
        swarm = Connection("client", (address.endpoint,), run=args.run).open(
            "operator", None, patience=args.wait)
    except ConnectError as exc:
        print(f"swarm ros2: run {args.run!r} is not running on {address.endpoint}: {exc}",
              file=sys.stderr)
        return EXIT_CUT_SHORT
    try:
        connect = args.connect if args.connect is not None else (
            [] if args.mode == "router" and args.listen else [ROS_ROUTER])
        # A client does not open without its router; a peer opens and keeps trying.
        for endpoint in connect if args.mode == "peer" else ():
            if not listening(endpoint):
                print(f"swarm ros2: nothing listens on {endpoint} yet (rmw_zenoh's router: ros2 "
                      "run rmw_zenoh_cpp rmw_zenohd); it is joined once it is up",
                      file=sys.stderr)
        try:
            ros = open_session(args.mode, connect, args.listen, patience=args.wait)
        except ConnectError as exc:
            raise SwarmError(f"the ROS 2 side: {exc}; start rmw_zenoh's router (ros2 run "
                             "rmw_zenoh_cpp rmw_zenohd) or be one (--mode router --listen "
                             "tcp/0.0.0.0:7447)") from None
        try:
            return _republish(args, d, keys, swarm, ros)
        finally:
            close_quietly(ros)
    finally:
        close_quietly(swarm)


def _republish(args, d, keys, swarm, ros) -> int:
    from ..tools.ros2 import Republisher
    republisher = Republisher(d, keys, swarm, ros, args.domain, args.rate)
    topics = ", ".join(topic for topic, _ in republisher.view.topics[:3])
    print(f"swarm ros2: run {args.run} as node /swarm on ROS domain {args.domain}: {topics} "
          f"and {len(republisher.view.tasks)} task topics /swarm/task/agent_<i> "
          f"(RMW_IMPLEMENTATION=rmw_zenoh_cpp ros2 topic list)", file=sys.stderr, flush=True)
    try:
        republisher.run(args.wait, SILENCE)
    finally:
        republisher.close()
    ticks = f"{republisher.published} ticks republished" + (
        f", {republisher.left_out} left out (more than the rate allows)"
        if republisher.left_out else "")
    if not republisher.world_seen:
        print(f"swarm ros2: run {args.run!r}: no world of the run answered within "
              f"{args.wait:g} s", file=sys.stderr)
        return EXIT_CUT_SHORT
    if republisher.stop_reason is None:
        print(f"swarm ros2: the world went away without its Stop; {ticks}", file=sys.stderr)
        return EXIT_CUT_SHORT
    print(f"swarm ros2: the run ended ({republisher.stop_reason}); {ticks}", file=sys.stderr)
    return EXIT_OK
