"""The swarm as ROS 2 topics, without ROS 2 installed: live over Zenoh as rmw_zenoh speaks
it (``swarm ros2 --run ID``), and as a ROS 2 bag made from a recording (``swarm export
REC.mcap --ros2 OUT.mcap``). Both publish the same topics, built by ``SwarmTopics``:

=========================  ==================================  ==========================
topic                      type                                what
=========================  ==================================  ==========================
``/swarm/poses``           ``geometry_msgs/msg/PoseArray``     every robot's pose (frame
                                                               ``world``), by agent id
``/tf``                    ``tf2_msgs/msg/TFMessage``          ``world`` -> ``robot_<i>``
``/swarm/markers``         ``visualization_msgs/msg/           the scene of ``scene.py``:
                           MarkerArray``                       robots, links, goal regions,
                                                               uncertainty discs
``/swarm/task/agent_<i>``  ``std_msgs/msg/Float64MultiArray``  task i: rho_hat, e,
                                                               funnel_lower, rho_max,
                                                               rho_true (``TASK_FIELDS``)
=========================  ==================================  ==========================

rmw_zenoh's wire format (its ``docs/design.md``, ``liveliness_utils.cpp``,
``attachment_helpers.cpp``), as this module writes it:

- a topic's key expression is ``<domain>/<topic without its leading />/<pkg::msg::dds_::
  Name_>/<RIHS01 hash>``; its payload is CDR with its encapsulation header
  (``ros2_msgs.py``);
- each sample has an attachment: its sequence number (from 1, per publisher) and the
  source timestamp [ns since the Unix epoch], each an int64 little-endian, then the
  publisher's 16-byte GID behind its length (one byte, 16);
- the graph is made of liveliness tokens: one for the node (``@ros2_lv/<domain>/<zid>/
  <nid>/<nid>/NN/%/%/<node>``) and one per publisher (``.../<nid>/<id>/MP/%/%/<node>/
  <topic with / as %>/<type>/<hash>/<qos>``); the GID is XXH3-128 of the token's key.
"""

from __future__ import annotations

import math
import os
import struct
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..core.errors import ProtocolError
from ..core import stl
from ..core.wire.protocol import Diagnostics
from .recording import RecordingError
from .ros2_msgs import dds_type_name, encode, rihs01, schema_text
from .scene import Scene, heading_zw

FRAME = "world"
NODE = "swarm"               # the ROS 2 node the republisher declares (namespace /)
POSES, TF, MARKERS = "/swarm/poses", "/tf", "/swarm/markers"
POSE_ARRAY, TF_MESSAGE = "geometry_msgs/msg/PoseArray", "tf2_msgs/msg/TFMessage"
MARKER_ARRAY, FLOAT64_ARRAY = "visualization_msgs/msg/MarkerArray", "std_msgs/msg/Float64MultiArray"
TASK_FIELDS = ("rho_hat", "e", "funnel_lower", "rho_max", "rho_true")
LINE_WIDTH = 0.01    # [m] of a marker line per pixel of the Foxglove scene's line thickness
TEXT_HEIGHT = 0.15   # [m] of a robot's label
# Marker types and actions (visualization_msgs/msg/Marker)
SPHERE, CYLINDER, LINE_STRIP, LINE_LIST, TEXT_VIEW_FACING = 2, 3, 4, 5, 9
DELETEALL = 3
MAX_DOMAIN = 232     # the largest ROS_DOMAIN_ID that ROS 2 documents
DRAIN = 1.0          # [s] heard after the world's token goes, for its Stop
BACKLOG = 1.0        # [s] of ticks at the rate that the live view may run behind


def task_topic(agent: int) -> str:
    """Agent ``agent``'s task topic (a ROS name: no token starts with a digit)."""
    return f"/swarm/task/agent_{agent}"


def robot_frame(agent: int) -> str:
    return f"robot_{agent}"


def _stamp(ns: int) -> dict:
    return {"sec": ns // 10**9, "nanosec": ns % 10**9}


def _rotation(state) -> dict:
    """The heading of a state (x, y, theta, ...) as a quaternion; none below 3 components."""
    z, w = heading_zw(state)
    return {"x": 0.0, "y": 0.0, "z": z, "w": w}


def _xyz(v) -> dict:
    return {"x": v.x, "y": v.y, "z": v.z}


def _color(c) -> dict:
    return {"r": c.r, "g": c.g, "b": c.b, "a": c.a}


def _pose(p) -> dict:
    q = p.orientation
    return {"position": _xyz(p.position), "orientation": {"x": q.x, "y": q.y, "z": q.z,
                                                          "w": q.w}}


def scene_markers(update, header: dict) -> list[dict]:
    """The markers of a ``scene.Scene.update`` (Foxglove's SceneUpdate, protobuf), one per
    primitive, after a DELETEALL: an entity that the tick no longer draws (an estimate not
    sent) does not linger. Namespace: the entity's id; ids count within it."""
    markers: list[dict] = [{"header": header, "action": DELETEALL}]
    for entity in update.entities:
        drawn: list[tuple[int, Any, dict]] = []  # (marker type, primitive, its own fields)
        drawn += [(SPHERE, p, {"scale": _xyz(p.size)}) for p in entity.spheres]
        drawn += [(CYLINDER, p, {"scale": _xyz(p.size)}) for p in entity.cylinders]
        for line in entity.lines:
            points = [_xyz(q) for q in line.points]
            if line.type == 1 and points:  # a loop: a strip back to its start
                points.append(points[0])
            drawn.append((LINE_LIST if line.type == 2 else LINE_STRIP, line, {
                "scale": {"x": line.thickness * LINE_WIDTH, "y": 0.0, "z": 0.0},
                "points": points}))
        drawn += [(TEXT_VIEW_FACING, p, {"scale": {"x": 0.0, "y": 0.0, "z": TEXT_HEIGHT},
                                         "text": p.text}) for p in entity.texts]
        markers += [{"header": header, "ns": entity.id, "id": n, "type": kind,
                     "pose": _pose(primitive.pose), "color": _color(primitive.color), **extra}
                    for n, (kind, primitive, extra) in enumerate(drawn)]
    return markers


class SwarmTopics:
    """The ROS 2 topics of a run of design ``d``, and their messages at one tick."""

    def __init__(self, d) -> None:
        self.design = d
        s = d.scenario
        self.scene = Scene(d)
        self.ids = tuple(s.agent_ids)
        self.dims = {a.id: a.n for a in s.agents}
        self.tasks = dict(sorted(d.tasks.items()))
        self.formulas = {a: stl.non_temporal(t.formula) for a, t in self.tasks.items()}
        self.topics: tuple[tuple[str, str], ...] = (
            (POSES, POSE_ARRAY), (TF, TF_MESSAGE), (MARKERS, MARKER_ARRAY),
            *((task_topic(a), FLOAT64_ARRAY) for a in self.tasks))

    def messages(self, stamp_ns: int, tick: int, t: float, x: dict, estimates: dict,
                 funnels: dict, down=()) -> list[tuple[str, dict]]:
        """(topic, message) of every topic at one tick.

        Parameters
        ----------
        stamp_ns : the headers' stamp [ns].
        x : agent -> its true state, shape (n_i,).
        estimates : agent i -> {j: x^i_j, shape (n_j,)}, what the agents estimated.
        funnels : task agent -> (rho_hat, Gamma_bar, e), as its diagnostics say.
        down : the agents the world does not wait for (drawn pale).
        """
        header = {"stamp": _stamp(stamp_ns), "frame_id": FRAME}
        poses, transforms = [], []
        for a in self.ids:
            state = np.asarray(x[a], dtype=float)
            position = {"x": float(state[0]), "y": float(state[1]), "z": 0.0}
            rotation = _rotation(state[: self.dims[a]])
            poses.append({"position": position, "orientation": rotation})
            transforms.append({"header": header, "child_frame_id": robot_frame(a),
                               "transform": {"translation": position, "rotation": rotation}})
        out: list[tuple[str, dict]] = [(POSES, {"header": header, "poses": poses}),
                                       (TF, {"transforms": transforms})]
        update = self.scene.update(stamp_ns, t, x, estimates, tick=tick, down=down)
        out.append((MARKERS, {"markers": scene_markers(update, header)}))
        states = {a: np.asarray(x[a], dtype=float)[: self.dims[a]] for a in self.ids}
        for a, task in self.tasks.items():
            rho_hat, Gamma_bar, e = funnels.get(a, (math.nan,) * 3)
            values = [rho_hat, e, task.rho_max - Gamma_bar, task.rho_max,
                      stl.robustness(self.formulas[a], states)]
            out.append((task_topic(a), {
                "layout": {"dim": [{"label": ",".join(TASK_FIELDS), "size": len(TASK_FIELDS),
                                    "stride": len(TASK_FIELDS)}], "data_offset": 0},
                "data": [float(v) for v in values]}))
        return out


def _finite_estimates(estimates: dict) -> dict:
    """Only the estimates an agent sent (the analysis's trace has NaN for the others)."""
    return {i: {j: v for j, v in row.items() if np.all(np.isfinite(v))}
            for i, row in estimates.items()}


# --- the bag ---------------------------------------------------------------------------

# Each topic's QoS as rosbag2 (Jazzy) writes it: reliable, volatile, keep the last 10.
INFINITE = "{sec: 9223372036, nsec: 854775807}"
QOS_PROFILES = ("- history: keep_last\n  depth: 10\n  reliability: reliable\n"
                "  durability: volatile\n"
                f"  deadline: {INFINITE}\n  lifespan: {INFINITE}\n  liveliness: automatic\n"
                f"  liveliness_lease_duration: {INFINITE}\n"
                "  avoid_ros_namespace_conventions: false")


@dataclass
class BagSummary:
    """What ``export_bag`` wrote: messages per topic, the ticks, and where the recording
    ends if it breaks off (``end_note``, "" when it is whole)."""

    path: Path
    ticks: int
    counts: dict[str, int] = field(default_factory=dict)
    end_note: str = ""


def _membership_at(changes: list[tuple[int, dict, dict]]):
    """A function tick -> the agents silent at that tick, from the world's Membership
    messages (tick, down, back), each in force from its tick on."""
    changes = sorted(changes, key=lambda c: c[0])

    def silent(tick: int) -> set[int]:
        down: dict = {}
        back: dict = {}
        for k, d, b in changes:
            if k > tick:
                break
            down, back = d, b
        return set(down) | {a for a, r in back.items() if tick < r}
    return silent


def _int_keys(value) -> dict[int, int]:
    return {int(k): int(v) for k, v in value.items()} if isinstance(value, dict) else {}


def export_bag(recording: str | Path, out: str | Path, force: bool = False) -> BagSummary:
    """Write the ROS 2 bag of a recording: MCAP, profile ``ros2``, ``ros2msg`` schemas,
    CDR messages, the topics of ``SwarmTopics`` at every complete tick, at the log time
    of that tick's observations in the recording: the recording's wall-clock start (its
    ``start`` metadata) plus the simulation time, so that ROS tools show the run's date.

    Raises RecordingError for a file that is not a recording or holds no complete tick,
    FileExistsError for an ``out`` that exists (unless ``force``).
    """
    from ..core.faults import fault_from_json
    from ..runtime import design_file
    from .analysis.replay import build_trace, load_scenario
    from .recording import read_recording, start_ns
    out = Path(out)
    if out.exists() and not force:
        raise FileExistsError(17, "the file exists (--force overwrites it)", str(out))
    if out.resolve() == Path(recording).resolve():
        raise RecordingError(f"{out}: the bag would overwrite its own recording")
    rec = read_recording(recording)
    s = load_scenario(rec)
    trace = build_trace(rec, s)
    view = SwarmTopics(design_file.design_for(s, None))
    start = start_ns(rec.metadata.get("start"))
    log_times: dict[int, int] = {}
    memberships = []
    for topic, log_time, msg in rec.messages:
        kind = msg.get("type") if isinstance(msg, dict) else None
        try:
            if kind == "Observation":
                log_times.setdefault(int(msg["tick"]), start + log_time)
            elif kind == "Membership":
                memberships.append((int(msg["tick"]), _int_keys(msg["down"]),
                                    _int_keys(msg["back"])))
            elif kind == "FaultCommand" and topic == "/world/ctl":
                view.scene.add_fault(fault_from_json(msg["record"]))
        except (KeyError, TypeError, ValueError):
            continue  # counted by the trace's reading, which the analysis reports
    silent = _membership_at(memberships)
    summary = BagSummary(out, len(trace.times), end_note="" if rec.complete else rec.end_note)
    partial = out.with_name(f"{out.name}.{os.getpid()}.tmp")  # a reader sees all or nothing
    try:
        with open(partial, "wb") as stream:
            _write_bag(stream, view, trace, start, log_times, silent, summary)
        os.replace(partial, out)
    finally:
        partial.unlink(missing_ok=True)
    return summary


def _write_bag(stream, view: SwarmTopics, trace, start: int, log_times: dict, silent,
               summary) -> None:
    from mcap.writer import CompressionType, Writer
    writer = Writer(stream, compression=CompressionType.ZSTD)
    writer.start(profile="ros2", library="swarm-runtime")
    channels = {}
    for topic, type_name in view.topics:
        schema = writer.register_schema(type_name, "ros2msg",
                                        schema_text(type_name).encode())
        channels[topic] = (type_name, writer.register_channel(
            topic, "cdr", schema, metadata={"offered_qos_profiles": QOS_PROFILES,
                                            "topic_type_hash": rihs01(type_name)}))
        summary.counts[topic] = 0
    pairs = sorted(trace.X_hat)
    sequence = 0
    for k, t in enumerate(trace.times):
        ns = log_times.get(k, start + int(round(float(t) * 1e9)))
        x = {a: trace.X[a][k] for a in trace.ids}
        estimates: dict[int, dict] = {}
        for i, j in pairs:
            estimates.setdefault(i, {})[j] = trace.X_hat[(i, j)][k]
        funnels = {a: (trace.rho_hat[a][k], trace.Gamma_bar[a][k], trace.e_task[a][k])
                   for a in trace.rho_hat}
        for topic, message in view.messages(ns, k, float(t), x,
                                            _finite_estimates(estimates), funnels,
                                            down=silent(k)):
            type_name, channel = channels[topic]
            writer.add_message(channel, log_time=ns, publish_time=ns, sequence=sequence,
                               data=encode(type_name, message))
            summary.counts[topic] += 1
            sequence += 1
    writer.finish()



# --- live: rmw_zenoh -------------------------------------------------------------------

def topic_key(domain: int, topic: str, type_name: str) -> str:
    """rmw_zenoh's key expression of a topic.

    >>> topic_key(0, "/swarm/poses", "geometry_msgs/msg/PoseArray")  # doctest: +ELLIPSIS
    '0/swarm/poses/geometry_msgs::msg::dds_::PoseArray_/RIHS01_af0cc36d190e104d...'
    """
    return f"{domain}/{topic.strip('/')}/{dds_type_name(type_name)}/{rihs01(type_name)}"


def _mangle(name: str) -> str:
    return name.replace("/", "%")


# The publishers' QoS in their tokens, in rmw_zenoh's form: reliability, durability,
# history,depth, deadline, lifespan, liveliness (empty: rmw_zenoh's default, which is
# reliable, volatile, keep last); a depth of 10, as rclcpp's default profile has.
QOS_TOKEN = "::,10:,:,:,,"


def node_token(domain: int, zid: str, node_id: int = 0, node: str = NODE) -> str:
    """The liveliness token of a node in namespace / with no enclave."""
    return f"@ros2_lv/{domain}/{zid}/{node_id}/{node_id}/NN/%/%/{node}"


def publisher_token(domain: int, zid: str, node_id: int, entity_id: int, topic: str,
                    type_name: str, node: str = NODE) -> str:
    """The liveliness token of a publisher of ``topic`` on node ``node``."""
    return (f"@ros2_lv/{domain}/{zid}/{node_id}/{entity_id}/MP/%/%/{node}/{_mangle(topic)}/"
            f"{dds_type_name(type_name)}/{rihs01(type_name)}/{QOS_TOKEN}")


def gid_of(token: str) -> bytes:
    """A publisher's GID: XXH3-128 of its liveliness token's key, the low 64 bits first,
    each little-endian."""
    from ..core.errors import require
    xxhash = require("xxhash", "ros2", "swarm ros2 (the publishers' GIDs, as rmw_zenoh's)")
    return int(xxhash.xxh3_128_intdigest(token.encode())).to_bytes(16, "little")


_ATTACHMENT = struct.Struct("<qqB16s")


def attachment(sequence: int, timestamp_ns: int, gid: bytes) -> bytes:
    """rmw_zenoh's attachment of a sample (33 bytes)."""
    return _ATTACHMENT.pack(sequence, timestamp_ns, len(gid), gid)


def parse_attachment(data: bytes) -> tuple[int, int, bytes]:
    """(sequence number, source timestamp [ns], GID) of an attachment; a ProtocolError
    if it is not one."""
    if len(data) != _ATTACHMENT.size:
        raise ProtocolError(f"attachment of {len(data)} bytes, rmw_zenoh's has {_ATTACHMENT.size}")
    sequence, stamp, size, gid = _ATTACHMENT.unpack(data)
    if size != 16:
        raise ProtocolError(f"attachment's GID length is {size}, not 16")
    return sequence, stamp, gid


@dataclass
class _Publisher:
    type_name: str
    publisher: Any  # zenoh's Publisher and LivelinessToken
    token: Any
    gid: bytes
    sequence: int = 0


class Republisher:
    """A running swarm's ticks, republished as ROS 2 topics over rmw_zenoh.

    It listens on the swarm's session (``swarm``), as the recorder does but to fewer
    keys (the world's observations and control, the agents' inputs), and publishes on the
    ROS 2 side's session (``ros``): a node ``/swarm`` with one publisher per topic of
    ``SwarmTopics``. A tick is published once every agent's state and input of it are in
    (a lost agent's last input stands for it); the ticks go out in order, at most ``rate``
    per second of wall time (0: every tick, at once): a run faster than that is shown at
    most ``BACKLOG`` seconds behind, the oldest ticks left out.
    Publishers drop under congestion (Zenoh's default): a slow ROS 2 subscriber never
    holds up the run, nor this process.
    """

    def __init__(self, d, keys, swarm, ros, domain: int, rate: float):
        from ..runtime.transport import Inbox
        self.view = SwarmTopics(d)
        self.keys, self.domain, self.rate = keys, domain, rate
        self.inbox = Inbox(swarm)
        self.inbox.subscribe(keys.world_control)
        for i in self.view.ids:
            self.inbox.subscribe(keys.observation(i))
            self.inbox.subscribe(keys.control(i))
        self.inbox.watch_liveliness(keys.world_alive)
        zid = str(ros.info.zid())
        self.tokens = [ros.liveliness().declare_token(node_token(domain, zid))]
        self.publishers: dict[str, _Publisher] = {}
        for n, (topic, type_name) in enumerate(self.view.topics, start=1):
            token = publisher_token(domain, zid, 0, n, topic, type_name)
            self.publishers[topic] = _Publisher(
                type_name, ros.declare_publisher(topic_key(domain, topic, type_name)),
                ros.liveliness().declare_token(token), gid_of(token))
        self.states: dict[int, dict[int, np.ndarray]] = {}
        self.inputs: dict[int, dict[int, Diagnostics]] = {}
        self.last_input: dict[int, Diagnostics] = {}
        self.down: set[int] = set()
        self.back: dict[int, int] = {}
        self.published = 0
        self.left_out = 0  # complete ticks not published: more than BACKLOG behind
        self.last_published = -math.inf
        self.world_seen = False
        self.stop_reason: str | None = None

    def run(self, wait: float, silence: float) -> None:
        """Republish until the world's Stop, its token's end, or ``silence`` seconds
        without a message; ``wait``: how long to wait for the world's token at first."""
        from ..core.wire import protocol
        from ..runtime.transport import Deadline
        deadline = Deadline(wait)
        ready: deque[int] = deque()  # complete ticks not yet published, oldest first
        newest = -1                  # the newest tick that was complete
        backlog = max(1, int(self.rate * BACKLOG))
        gone = False  # the world's token went: what is in flight, for DRAIN seconds
        while True:
            # The ticks go out in order at the rate, also when nothing else comes: the
            # world runs in bursts (as far ahead of the recorder as it may), which the
            # queue evens out; past BACKLOG seconds behind, the oldest are left out.
            wait_for = min(deadline.left(), 0.2)
            while ready:
                due = self.last_published + (1 / self.rate if self.rate else 0)
                if time.monotonic() < due:
                    wait_for = min(wait_for, due - time.monotonic())
                    break
                self._publish(ready.popleft())
            item = self.inbox.get(max(wait_for, 0.0))
            if item is None:
                if deadline.passed():
                    break
                continue
            kind, key, payload = item
            if kind == "alive":
                self.world_seen, gone = True, False
                deadline = Deadline(silence)
            if kind == "gone":
                # Its token and its last messages take different paths: its Stop may
                # still be on the way.
                deadline, gone = Deadline(DRAIN), True
                continue
            if kind != "data":
                continue
            if not gone:
                deadline = Deadline(silence)
            try:
                message = protocol.decode(payload)
            except ProtocolError:
                continue  # not ours to judge; the world and the recorder count such messages
            tick = self._take(key, message)
            if isinstance(message, protocol.Stop):
                self.stop_reason = message.reason
                break
            if tick is not None and tick > newest and self._complete(tick):
                newest = tick
                ready.append(tick)
                while len(ready) > backlog and self.rate:
                    ready.popleft()
                    self.left_out += 1
        if ready:  # the run's last state, at once
            self.left_out += len(ready) - 1
            self._publish(ready[-1])

    def _take(self, key: str, message) -> int | None:
        from ..core.wire import protocol
        from ..core.faults import fault_from_json
        if isinstance(message, protocol.Observation):
            self.states.setdefault(message.tick, {})[message.agent] = message.own
            return message.tick
        if isinstance(message, protocol.ControlMessage) and message.diagnostics is not None:
            self.inputs.setdefault(message.tick, {})[message.sender] = message.diagnostics
            self.last_input[message.sender] = message.diagnostics
            return message.tick
        if isinstance(message, protocol.Membership):
            self.down, self.back = set(message.down), dict(message.back)
        elif isinstance(message, protocol.FaultCommand) and key == self.keys.world_control:
            try:
                self.view.scene.add_fault(fault_from_json(message.record))
            except ValueError:
                pass  # a record this build cannot draw: the links show as they were
        return None

    def _silent(self, tick: int) -> set[int]:
        return self.down | {a for a, r in self.back.items() if tick < r}

    def _complete(self, tick: int) -> bool:
        states, inputs = self.states.get(tick, {}), self.inputs.get(tick, {})
        silent = self._silent(tick)
        return len(states) == len(self.view.ids) and all(
            a in inputs or (a in silent and a in self.last_input) for a in self.view.ids)

    def _publish(self, tick: int) -> None:
        x = self.states[tick]
        inputs = {a: self.inputs.get(tick, {}).get(a) or self.last_input[a]
                  for a in self.view.ids}
        for old in [k for k in self.states if k <= tick]:
            del self.states[old]
        for old in [k for k in self.inputs if k <= tick]:
            del self.inputs[old]
        now = time.time_ns()
        t = tick * self.view.design.scenario.tick
        messages = self.view.messages(
            now, tick, t, x, {a: dg.estimates for a, dg in inputs.items()},
            {a: (dg.rho_bar, dg.Gamma_bar, dg.e_task) for a, dg in inputs.items()},
            down=self._silent(tick))
        for topic, message in messages:
            p = self.publishers[topic]
            p.sequence += 1
            p.publisher.put(encode(p.type_name, message),
                            attachment=attachment(p.sequence, now, p.gid))
        self.published += 1
        self.last_published = time.monotonic()

    def close(self) -> None:
        for p in self.publishers.values():
            p.token.undeclare()
        for token in self.tokens:
            token.undeclare()
