"""The scene a viewer draws of a tick (tools/scene.py) shows the faults: a link is red at
the ticks at which the agents' link layers drop its messages, amber while they are
delayed, and a lost agent's robot is pale. The schedule is the agents' own, with the
scenario's faults and those injected into a running swarm."""

from __future__ import annotations

import numpy as np
import pytest

from swarm_runtime.core import design as designs
from swarm_runtime.core.scenarios import scenario
from swarm_runtime.core.faults import Fault, fault_from_json, fault_to_json
from swarm_runtime.tools import scene as scenes

from helpers import ROOT  # noqa: E402 - the shared paths

FAULTS = ROOT / "scenarios" / "paper16-faults.toml"  # link (5, 9) dropped from 2 s to 3 s


@pytest.fixture(scope="module")
def faulted():
    d = designs.design(scenario.load(FAULTS), verify=False)  # the numbers, not the verdict
    s = d.scenario  # at the tick the design runs (it lowers the file's)
    x = {a.id: np.array([float(a.id), 0.5 * a.id, 0.0]) for a in s.agents}
    return s, d, x


def rgba(color) -> tuple[float, float, float, float]:
    return (color.r, color.g, color.b, color.a)


def lines_of(update, colour):
    (links,) = [e for e in update.entities if e.id == "links"]
    return [line for line in links.lines if rgba(line.color) == colour]


def drawn_edges(line, x):
    """The (a, b) pairs a LineList draws, read back from its points."""
    where = {(float(v[0]), float(v[1])): a for a, v in x.items()}
    ends = [where[(p.x, p.y)] for p in line.points]
    return {tuple(sorted(ends[n:n + 2])) for n in range(0, len(ends), 2)}


def test_a_dropped_link_is_red_while_the_schedule_drops_it(faulted):
    s, d, x = faulted
    view = scenes.Scene(d)
    edges = set(view.comm_edges)
    for t, cut in ((1.0, set()), (2.0, {(5, 9)}), (2.995, {(5, 9)}), (3.0, set())):
        tick = round(t / s.tick)
        states = view.link_states(tick)
        assert set(states["cut"]) == cut and set(states["up"]) == edges - cut, t
        update = view.update(int(t * 1e9), t, x, {}, tick=tick)
        red = lines_of(update, scenes.CUT)
        assert {e for line in red for e in drawn_edges(line, x)} == cut, t
        (grey,) = lines_of(update, scenes.GREY)
        assert drawn_edges(grey, x) == edges - cut, t


def test_an_injected_fault_is_drawn_from_its_tick(faulted):
    """What ``swarm fault delay`` sends: the FaultCommand's record, as the recorder reads it."""
    s, d, x = faulted
    view = scenes.Scene(d)
    injected = Fault(kind="delay", source=1, target=2, direction="both", delay=3,
                     start=1.0, duration=0.5)
    view.add_fault(fault_from_json(fault_to_json(injected)))
    assert view.link_states(round(0.9 / s.tick))["delayed"] == []
    assert view.link_states(round(1.2 / s.tick))["delayed"] == [(1, 2)]
    update = view.update(int(1.2e9), 1.2, x, {}, tick=round(1.2 / s.tick))
    (amber,) = lines_of(update, scenes.DELAYED)
    assert drawn_edges(amber, x) == {(1, 2)}


def test_a_lost_agent_is_drawn_pale(faulted):
    _, d, x = faulted
    update = scenes.Scene(d).update(0, 0.0, x, {}, tick=0, down={7})
    (robots,) = [e for e in update.entities if e.id == "robots"]
    colours = [rgba(sp.color) for sp in robots.spheres]
    assert colours[d.scenario.agent_ids.index(7)] == scenes.LOST
    assert colours.count(scenes.ROBOT) == len(colours) - 1


def test_the_live_rerun_view_colours_the_links_as_the_scene_does(faulted, tmp_path):
    """What the recorder logs to Rerun at a tick inside the fault: (5, 9) red, the rest grey."""
    pytest.importorskip("rerun")
    from swarm_runtime.tools.live import LINK_STATE_COLOR, RerunSink
    s, d, x = faulted
    sink = RerunSink(d, "save", str(tmp_path / "live.rrd"), run="test")
    logged = {}

    class Capture:  # stands in for the recording stream: what is logged, by entity
        def log(self, entity, archetype, static=False):
            logged[entity] = archetype

        def set_time(self, *args, **kwargs):
            pass
    sink.rec = Capture()
    view = scenes.Scene(d)
    for t, red_edges in ((1.0, set()), (2.5, {(5, 9)})):
        k = round(t / s.tick)
        sink.tick(k, t, x, {}, links=view.link_states(k))
        strips = logged["world/comm_graph"]
        colours = strips.colors.as_arrow_array().to_pylist()
        points = [np.asarray(p) for p in strips.strips.as_arrow_array().to_pylist()]
        packed = {state: (r << 24) | (g << 16) | (b << 8) | 255
                  for state, (r, g, b) in LINK_STATE_COLOR.items()}
        where = {(float(v[0]), float(v[1])): a for a, v in x.items()}
        red = {tuple(sorted(where[tuple(map(float, q))] for q in strip))
               for strip, c in zip(points, colours) if c == packed["cut"]}
        assert red == red_edges and len(colours) == len(view.comm_edges), t


def test_the_robots_messages_put_each_robot_where_it_is_at_every_call(faulted):
    """PosesInFrame, FrameTransforms and each robot's one-point PointCloud, as Foxglove's
    protobuf decodes them; built once and updated in place, each call says the new tick."""
    import math
    import struct

    from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
    from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud
    from foxglove_schemas_protobuf.PosesInFrame_pb2 import PosesInFrame
    s, d, x = faulted
    view = scenes.Scene(d)
    for ns, shift in ((1_000, 0.0), (2_000_000_001, 0.5)):
        moved = {a: v + np.array([shift, -shift, 0.3 * shift]) for a, v in x.items()}
        poses = PosesInFrame.FromString(view.poses(ns, moved).SerializeToString())
        tfs = FrameTransforms.FromString(view.transforms(ns, moved).SerializeToString())
        assert poses.timestamp.ToNanoseconds() == ns and poses.frame_id == "world"
        for a, pose, tf in zip(s.agent_ids, poses.poses, tfs.transforms, strict=True):
            theta = moved[a][2] if s.agents[0].n > 2 else 0.0
            assert (pose.position.x, pose.position.y) == (moved[a][0], moved[a][1])
            assert (pose.orientation.z, pose.orientation.w) == \
                pytest.approx((math.sin(theta / 2), math.cos(theta / 2)))
            assert (tf.parent_frame_id, tf.child_frame_id) == ("world", f"robot_{a}")
            assert tf.timestamp.ToNanoseconds() == ns
            assert (tf.translation.x, tf.translation.y) == (moved[a][0], moved[a][1])
            cloud = PointCloud.FromString(view.robot_point(ns, a, moved[a]).SerializeToString())
            assert cloud.timestamp.ToNanoseconds() == ns and cloud.frame_id == "world"
            assert struct.unpack("<fff", cloud.data) == \
                pytest.approx((moved[a][0], moved[a][1], 0.0), rel=1e-6)


def test_the_scene_update_is_foxglove_protobuf_with_its_entities_stamped(faulted):
    from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
    s, d, x = faulted
    view = scenes.Scene(d)
    estimates: dict[int, dict[int, np.ndarray]] = {}
    for i, j in view.read:
        estimates.setdefault(i, {})[j] = x[j] + 0.01
    update = SceneUpdate.FromString(view.update(1_798_000_000_000_000_007, 1.0, x, estimates,
                                                tick=round(1.0 / s.tick)).SerializeToString())
    ids = [e.id for e in update.entities]
    assert ids[:3] == ["robots", "links", "targets"]
    assert set(ids[3:]) == {f"x^{i}_{j}" for i, j in view.read}
    assert {e.timestamp.ToNanoseconds() for e in update.entities} == {1_798_000_000_000_000_007}
    (robots,) = [e for e in update.entities if e.id == "robots"]
    assert [t.text for t in robots.texts] == [str(a) for a in s.agent_ids]
    assert all(sp.pose.orientation.w == 1.0 and sp.size.x == scenes.ROBOT_SIZE
               for sp in robots.spheres)
    (targets,) = [e for e in update.entities if e.id == "targets"]
    assert [(c.pose.position.x, c.pose.position.y, c.size.x / 2) for c in targets.cylinders] == \
        [(c[0], c[1], r) for c, r in scenes.goal_regions(d)]
