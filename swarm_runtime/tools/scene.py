"""What a viewer draws of a tick: robots, links, target regions and uncertainty regions.

``Scene.update`` builds the tick's ``foxglove.SceneUpdate`` (Foxglove's 3D panel), a
protobuf message of Foxglove's schemas (foxglove-schemas-protobuf); the recorder writes it
on ``/world/scene``, and the live Foxglove view serves what the recorder writes. Its
entities, each replaced at every tick:

- ``robots``: a sphere and a label per robot; a robot whose agent is lost (killed or
  paused, ``down``) is drawn pale;
- ``links``: the communication links and the task graph's edges (blue), between the
  robots' current positions. A link is grey while it delivers, red at a tick at which a
  link fault (dropped, partitioned or lost) keeps a message from one end to the other, and
  amber while one is delayed: the same deterministic schedule as the agents' link layer
  (``faults.LinkSchedule``), with the faults of the scenario and those injected into the
  running swarm (``add_fault``);
- ``targets``: the target regions of the tasks' goal predicates (red discs);
- ``x^i_j``, for each estimate that a task reads: a disc at agent i's estimate of agent j,
  of radius sqrt(2) delta(t), where agent j is while the observer's bound |x~| <= delta
  holds (per coordinate; the paper's Fig. 4a; orange).

The robots' own messages, which Rerun's MCAP importer turns into entities as well:
``Scene.poses`` (``foxglove.PosesInFrame``, every robot's pose), ``Scene.transforms``
(``foxglove.FrameTransforms``: the frame ``robot_<i>`` in ``world``) and
``Scene.robot_point`` (``foxglove.PointCloud`` of one point: robot i where it is).

The parts that do not change in a run (the target discs, the colours, the point cloud's
layout) are built once; a tick builds only what moves. ``goal_regions`` and
``uncertainty_radius`` are shared with the Rerun view.
"""

from __future__ import annotations

import math
import struct

import numpy as np
from foxglove_schemas_protobuf.Color_pb2 import Color
from foxglove_schemas_protobuf.CylinderPrimitive_pb2 import CylinderPrimitive
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.LinePrimitive_pb2 import LinePrimitive
from foxglove_schemas_protobuf.PackedElementField_pb2 import PackedElementField
from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud
from foxglove_schemas_protobuf.PosesInFrame_pb2 import PosesInFrame
from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

from ..core import stl
from ..core.faults import Fault, schedule_for

ROBOT_SIZE = 0.16    # [m] sphere diameter
FLAT = 0.01          # [m] the height of a disc
GREY, BLUE = (0.6, 0.6, 0.6, 0.8), (0.2, 0.4, 0.9, 0.9)
CUT, DELAYED = (0.9, 0.1, 0.1, 1.0), (0.95, 0.65, 0.0, 1.0)
LOST = (0.75, 0.75, 0.75, 0.6)
RED, ORANGE, WHITE = (0.86, 0.16, 0.16, 0.25), (0.95, 0.55, 0.1, 0.2), (1.0, 1.0, 1.0, 1.0)
ROBOT = (0.1, 0.1, 0.1, 1.0)
WORLD = "world"  # the fixed frame of every message


def robot_frame(agent: int) -> str:
    """The frame of robot ``agent`` (the child frame of its transform on ``/tf``)."""
    return f"robot_{agent}"


def goal_regions(design) -> list[tuple[tuple[float, float], float]]:
    """(centre, radius) of every goal predicate ``|p_i - c|^2 <= r^2`` of the design's tasks."""
    regions = []
    for task in design.tasks.values():
        for c in task.conjuncts:
            base = c.predicate.predicate if isinstance(c.predicate, stl.Not) else c.predicate
            if isinstance(base, stl.NormPredicate) and len(base.agents) == 1 and c.kind == "upper":
                regions.append(((float(base.offset[0]), float(base.offset[1])),
                                math.sqrt(base.bound)))
    return regions


def uncertainty_radius(delta):
    """Where agent j is around x^i_j while |x~| <= delta holds per coordinate (Fig. 4a)."""
    return math.sqrt(2) * np.asarray(delta)


def _color(rgba) -> Color:
    r, g, b, a = rgba
    return Color(r=r, g=g, b=b, a=a)


def _place(pose, x: float, y: float, z: float = 0.0) -> None:
    """Set a Pose in place: at (x, y, z), not rotated."""
    pose.position.x, pose.position.y, pose.position.z = x, y, z
    pose.orientation.w = 1.0


def _disc(centre, radius: float, rgba) -> CylinderPrimitive:
    disc = CylinderPrimitive(bottom_scale=1.0, top_scale=1.0, color=_color(rgba))
    _place(disc.pose, float(centre[0]), float(centre[1]))
    disc.size.x = disc.size.y = 2 * radius
    disc.size.z = FLAT
    return disc


def _line_list(entity: SceneEntity, edges, xy: dict, color: Color, thickness: float) -> None:
    line = entity.lines.add(type=LinePrimitive.LINE_LIST, thickness=thickness,
                            scale_invariant=True)
    line.pose.orientation.w = 1.0
    line.color.CopyFrom(color)
    add = line.points.add
    for edge in edges:
        for a in edge:
            add(x=xy[a][0], y=xy[a][1])


def heading(state) -> float:
    """A robot's heading [rad]: a unicycle's third state, 0 for a point robot."""
    return float(state[2]) if len(state) > 2 else 0.0


def heading_zw(state) -> tuple[float, float]:
    """The z and w of the quaternion of a robot's heading (a rotation about z)."""
    theta = heading(state)
    return math.sin(theta / 2), math.cos(theta / 2)


# A robot's point: x, y, z as float32 at offsets 0, 4, 8.
POINT_FIELDS = [PackedElementField(name=name, offset=4 * n, type=PackedElementField.FLOAT32)
                for n, name in enumerate("xyz")]
_POINT = struct.Struct("<fff")


class Scene:
    """The parts of a scenario's scene that do not change in a run, and the tick's update."""

    def __init__(self, design):
        s = design.scenario
        self.design = design
        self.ids = list(s.agent_ids)
        self.comm_edges = sorted(tuple(sorted(e)) for e in s.comm_graph().edges)
        self.task_edges = sorted(tuple(sorted(e)) for e in s.task_graph().edges
                                 if e[0] != e[1])
        self.targets = [_disc(c, r, RED) for c, r in goal_regions(design)]
        self.read = sorted(p for p, b in design.bounds.items() if b.used_by)
        self.schedule = schedule_for(s)
        self.colors = {name: _color(rgba) for name, rgba in (
            ("robot", ROBOT), ("lost", LOST), ("white", WHITE), ("up", GREY), ("cut", CUT),
            ("delayed", DELAYED), ("task", BLUE))}
        self._poses = PosesInFrame(frame_id=WORLD)
        for _ in self.ids:
            self._poses.poses.add().orientation.w = 1.0
        self._transforms = FrameTransforms()
        for a in self.ids:
            tf = self._transforms.transforms.add(parent_frame_id=WORLD,
                                                 child_frame_id=robot_frame(a))
            tf.rotation.w = 1.0
        self._points = {a: PointCloud(frame_id=WORLD, point_stride=_POINT.size,
                                      fields=POINT_FIELDS) for a in self.ids}
        for cloud in self._points.values():
            cloud.pose.orientation.w = 1.0

    def add_fault(self, fault: Fault) -> None:
        """A link fault injected into the running swarm (``swarm fault``), from its tick on."""
        self.schedule.add(fault)

    def link_states(self, tick: int) -> dict[str, list[tuple[int, int]]]:
        """The communication links at ``tick``: "cut" where a message of either end does
        not arrive, "delayed" where one arrives late, "up" otherwise."""
        states: dict[str, list[tuple[int, int]]] = {"up": [], "cut": [], "delayed": []}
        for a, b in self.comm_edges:
            got = (self.schedule.delivery(a, b, tick), self.schedule.delivery(b, a, tick))
            state = ("cut" if None in got else
                     "delayed" if any(k is not None and k < tick for k in got) else "up")
            states[state].append((a, b))
        return states

    def update(self, ns: int, t: float, x: dict, estimates: dict, tick: int | None = None,
               down=()) -> SceneUpdate:
        """The SceneUpdate of the tick stamped ``ns`` [ns since the epoch] (time ``t``,
        lockstep ``tick``): true states ``x`` (agent -> state), the agents' estimates
        (agent -> {target: x^i_j}) and the agents that are lost (``down``)."""
        update = SceneUpdate()
        xy = {a: (float(x[a][0]), float(x[a][1])) for a in self.ids}
        robots = self._entity(update, "robots", ns)
        for a in self.ids:
            px, py = xy[a]
            sphere = robots.spheres.add()
            _place(sphere.pose, px, py)
            sphere.size.x = sphere.size.y = sphere.size.z = ROBOT_SIZE
            sphere.color.CopyFrom(self.colors["lost" if a in down else "robot"])
            text = robots.texts.add(billboard=True, font_size=14.0, scale_invariant=True,
                                    text=str(a))
            _place(text.pose, px, py, ROBOT_SIZE)
            text.color.CopyFrom(self.colors["white"])
        links = self.link_states(tick) if tick is not None else {"up": self.comm_edges}
        lines = self._entity(update, "links", ns)
        _line_list(lines, links["up"], xy, self.colors["up"], 1.5)
        for state in ("cut", "delayed"):
            if links.get(state):
                _line_list(lines, links[state], xy, self.colors[state], 3.0)
        if self.task_edges:
            _line_list(lines, self.task_edges, xy, self.colors["task"], 3.0)
        self._entity(update, "targets", ns).cylinders.extend(self.targets)
        for (i, j) in self.read:
            est = estimates.get(i, {}).get(j)
            if est is not None:
                radius = float(uncertainty_radius(self.design.bounds[(i, j)].delta(t)))
                self._entity(update, f"x^{i}_{j}", ns).cylinders.append(
                    _disc(np.asarray(est)[:2], radius, ORANGE))
        return update

    @staticmethod
    def _entity(update: SceneUpdate, entity_id: str, ns: int) -> SceneEntity:
        entity = update.entities.add(frame_id=WORLD, id=entity_id)
        entity.timestamp.FromNanoseconds(ns)
        return entity

    # The robots' messages have the same shape at every tick: each is built once and updated
    # in place, so that a tick sets only the numbers (the recorder writes 18 of them a tick).
    # A call returns the same object as the last: encode it before the next call.

    def poses(self, ns: int, x: dict) -> PosesInFrame:
        """Every robot's pose (position, heading), in the order of the scenario's agents."""
        message = self._poses
        message.timestamp.FromNanoseconds(ns)
        for a, pose in zip(self.ids, message.poses):
            pose.position.x, pose.position.y = float(x[a][0]), float(x[a][1])
            pose.orientation.z, pose.orientation.w = heading_zw(x[a])
        return message

    def transforms(self, ns: int, x: dict) -> FrameTransforms:
        """The frame ``robot_<i>`` of each robot in ``world``: where it is, its heading."""
        message = self._transforms
        for a, tf in zip(self.ids, message.transforms):
            tf.timestamp.FromNanoseconds(ns)
            tf.translation.x, tf.translation.y = float(x[a][0]), float(x[a][1])
            tf.rotation.z, tf.rotation.w = heading_zw(x[a])
        return message

    def robot_point(self, ns: int, agent: int, state) -> PointCloud:
        """Robot ``agent`` where it is (``state``): a point cloud of one point, in ``world``."""
        message = self._points[agent]
        message.timestamp.FromNanoseconds(ns)
        message.data = _POINT.pack(float(state[0]), float(state[1]), 0.0)
        return message
