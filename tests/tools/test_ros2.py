"""The swarm as ROS 2 topics, checked without ROS 2: the type hashes against published ones
and rosbags' own computation, the CDR against rosbags' (an independent encoder and
decoder, with ROS 2 Jazzy's definitions), the bag read back with rosbags' reader, and the
live republisher's keys, tokens, attachments and payloads as a plain Zenoh subscriber
hears them in a real run."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import threading
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
import xxhash
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from swarm_runtime import cli
from swarm_runtime.core.scenarios import scenario
from swarm_runtime.runtime import design_file
from swarm_runtime.tools import ros2_msgs
from swarm_runtime.tools.recording import read_recording
from swarm_runtime.tools.ros2 import (FLOAT64_ARRAY, MARKER_ARRAY, MARKERS, POSE_ARRAY, POSES,
                                      TASK_FIELDS, TF, TF_MESSAGE, SwarmTopics, attachment,
                                      gid_of, node_token, parse_attachment, publisher_token,
                                      scene_markers, task_topic, topic_key)

from helpers import RING4_PATH as RING4  # noqa: E402 - the shared paths
from helpers import running_swarm  # noqa: E402

JAZZY = get_typestore(Stores.ROS2_JAZZY)

# Hashes published for rmw_zenoh: std_msgs/String in its design.md's key expressions; Header
# and PoseStamped in ZettaScaleLabs/ros-z's hash regression tests, checked there against
# rmw_zenoh_cpp.
PUBLISHED = {
    "std_msgs/msg/String":
        "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18",
    "std_msgs/msg/Header":
        "RIHS01_f49fb3ae2cf070f793645ff749683ac6b06203e41c891e17701b1cb597ce6a01",
    "geometry_msgs/msg/PoseStamped":
        "RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8",
}


def _clear_caches():
    for f in (ros2_msgs.message_type, ros2_msgs.rihs01, ros2_msgs.schema_text):
        f.cache_clear()


@pytest.fixture
def definitions(monkeypatch):
    """``ros2_msgs.DEFINITIONS`` with the published types added; a test may change it."""
    more = dict(ros2_msgs.DEFINITIONS)
    more["std_msgs/msg/String"] = "string data"
    more["geometry_msgs/msg/PoseStamped"] = "std_msgs/Header header\nPose pose"
    monkeypatch.setattr(ros2_msgs, "DEFINITIONS", more)
    _clear_caches()
    yield more
    _clear_caches()


def test_the_type_hashes_are_the_published_ones(definitions):
    assert {name: ros2_msgs.rihs01(name) for name in PUBLISHED} == PUBLISHED


@pytest.mark.parametrize("name", sorted(ros2_msgs.DEFINITIONS))
def test_every_type_hash_is_rosbags_jazzy_hash(name):
    assert ros2_msgs.rihs01(name) == JAZZY.hash_rihs01(name)


def test_a_changed_definition_changes_the_hash(definitions):
    """The check above can fail: Point with two fields swapped hashes differently, and so
    does every type built from it."""
    definitions["geometry_msgs/msg/Point"] = "float64 y\nfloat64 x\nfloat64 z"
    _clear_caches()
    point = "geometry_msgs/msg/Point"
    assert ros2_msgs.rihs01(point) != JAZZY.hash_rihs01(point)
    assert ros2_msgs.rihs01(POSE_ARRAY) != JAZZY.hash_rihs01(POSE_ARRAY)


@pytest.mark.parametrize("name", [POSE_ARRAY, TF_MESSAGE, MARKER_ARRAY, FLOAT64_ARRAY])
def test_the_schema_text_is_read_by_rosbags_as_the_same_type(name):
    """A bag's ros2msg schema, parsed by rosbags alone into an empty type store, is the
    type: the same hash as ROS 2 Jazzy's."""
    store = get_typestore(Stores.EMPTY)
    store.register(get_types_from_msg(ros2_msgs.schema_text(name), name))
    assert store.hash_rihs01(name) == JAZZY.hash_rihs01(name)


def test_the_cdr_of_a_field_left_out_is_its_default():
    """A quaternion left out is the identity (its definition's default w = 1), a sequence
    left out is empty."""
    data = ros2_msgs.encode("geometry_msgs/msg/Pose", {"position": {"x": 2.5}})
    pose = JAZZY.deserialize_cdr(data, "geometry_msgs/msg/Pose")
    assert (pose.position.x, pose.orientation.w, pose.orientation.z) == (2.5, 1.0, 0.0)
    assert data[:4] == ros2_msgs.CDR_HEADER
    with pytest.raises(ValueError, match="sec"):
        ros2_msgs.encode("builtin_interfaces/msg/Time", {"sec": "one"})


@pytest.fixture(scope="module")
def ring4():
    """The ring of four's design and a tick of its topics, with made-up estimates and
    funnel values."""
    d = design_file.design_for(scenario.load(RING4), None)
    view = SwarmTopics(d)
    rng = np.random.default_rng(3)
    x = {a.id: rng.normal(size=a.n) for a in d.scenario.agents}
    estimates = {i: {j: x[j] + 0.01 for j in x if j != i} for i in x}
    funnels = {a: (0.5 + a, 2.0 + a, -0.1 * a) for a in d.tasks}
    return view, x, estimates, funnels, view.messages(1_500_000_123, 7, 0.07, x, estimates,
                                                      funnels, down={3})


def test_every_message_is_rosbags_cdr_byte_for_byte(ring4):
    view, *_, messages = ring4
    types = dict(view.topics)
    assert [topic for topic, _ in messages] == [topic for topic, _ in view.topics]
    for topic, message in messages:
        data = ros2_msgs.encode(types[topic], message)
        decoded = JAZZY.deserialize_cdr(data, types[topic])
        assert JAZZY.serialize_cdr(decoded, types[topic]) == data, topic


def test_the_messages_of_a_tick_carry_its_states_and_funnels(ring4):
    view, x, _, funnels, messages = ring4
    types, by_topic = dict(view.topics), dict(messages)
    decode = lambda topic: JAZZY.deserialize_cdr(  # noqa: E731
        ros2_msgs.encode(types[topic], by_topic[topic]), types[topic])
    poses = decode(POSES)
    assert poses.header.frame_id == "world"
    assert (poses.header.stamp.sec, poses.header.stamp.nanosec) == (1, 500_000_123)
    for a, pose in zip(view.ids, poses.poses):
        assert (pose.position.x, pose.position.y) == (x[a][0], x[a][1])
        assert math.isclose(2 * math.atan2(pose.orientation.z, pose.orientation.w),
                            math.remainder(x[a][2], 2 * math.pi), abs_tol=1e-12)
    tf = decode(TF)
    assert [t.child_frame_id for t in tf.transforms] == [f"robot_{a}" for a in view.ids]
    assert [t.transform.translation.x for t in tf.transforms] == [x[a][0] for a in view.ids]
    for a, task in view.tasks.items():
        values = decode(task_topic(a))
        assert values.layout.dim[0].label == ",".join(TASK_FIELDS)
        rho_hat, Gamma_bar, e = funnels[a]
        assert list(values.data[:4]) == [rho_hat, e, task.rho_max - Gamma_bar, task.rho_max]


def test_the_markers_are_the_scenes_primitives(ring4):
    view, x, estimates, _, messages = ring4
    update = view.scene.update(0, 0.07, x, estimates, tick=7, down={3})
    markers = dict(messages)[MARKERS]["markers"]
    assert markers == scene_markers(update, markers[0]["header"])
    assert markers[0]["action"] == 3  # DELETEALL, then one marker per primitive
    primitives = [(e.id, kind, p) for e in update.entities
                  for kind in ("spheres", "cylinders", "lines", "texts") for p in getattr(e, kind)]
    assert len(markers) == 1 + len(primitives)
    for marker, (entity, kind, p) in zip(markers[1:], primitives):
        assert marker["ns"] == entity
        assert marker["color"] == {c: getattr(p.color, c) for c in "rgba"}
        if kind == "lines":
            assert marker["points"] == [{"x": q.x, "y": q.y, "z": q.z} for q in p.points]
            assert marker["type"] == 5  # LINE_LIST
        if kind == "texts":
            assert marker["text"] == p.text
    robots = [m for m in markers if m.get("ns") == "robots" and m["type"] == 2]
    assert [m["pose"]["position"]["x"] for m in robots] == [float(x[a][0]) for a in view.ids]


def test_keys_and_tokens_have_rmw_zenohs_form(definitions):
    """The examples of rmw_zenoh's design.md: a topic's key, a node's token and a
    publisher's token (whose QoS chunk has its talker's depth, 7, where ours has 10)."""
    string = "std_msgs/msg/String"
    assert topic_key(0, "/chatter", string) == \
        f"0/chatter/std_msgs::msg::dds_::String_/{PUBLISHED[string]}"
    assert topic_key(5, "/swarm/task/agent_2", FLOAT64_ARRAY).startswith(
        "5/swarm/task/agent_2/std_msgs::msg::dds_::Float64MultiArray_/RIHS01_")
    assert node_token(0, "aac3178e146ba6f1fc6e6a4085e77f21", 0, "listener") == \
        "@ros2_lv/0/aac3178e146ba6f1fc6e6a4085e77f21/0/0/NN/%/%/listener"
    token = publisher_token(0, "8b20917502ee955ac4476e0266340d5c", 0, 10, "/chatter", string,
                            node="talker")
    published = ("@ros2_lv/0/8b20917502ee955ac4476e0266340d5c/0/10/MP/%/%/talker/%chatter/"
                 f"std_msgs::msg::dds_::String_/{PUBLISHED[string]}/::,7:,:,:,,")
    assert token.replace("::,10:", "::,7:") == published
    assert len(token.split("/")) == 13


def test_the_attachment_is_rmw_zenohs():
    token = publisher_token(0, "1", 0, 1, POSES, POSE_ARRAY)
    gid = gid_of(token)
    # XXH3-128 stored as rmw_zenoh does: the low 64 bits, then the high, each little-endian:
    # the canonical (big-endian) digest reversed.
    assert gid == xxhash.xxh3_128_digest(token.encode())[::-1]
    data = attachment(3, 1_700_000_000_123_456_789, gid)
    assert len(data) == 33 and data[16] == 16
    assert parse_attachment(data) == (3, 1_700_000_000_123_456_789, gid)
    with pytest.raises(ValueError, match="33"):
        parse_attachment(data[:-1])


def test_export_refuses_what_is_not_a_recording_and_an_existing_bag(tmp_path, capsys):
    foreign = tmp_path / "foreign.mcap"
    foreign.write_bytes(b"not an mcap file at all" * 10)
    assert cli.main(["export", str(foreign), "--ros2", str(tmp_path / "bag.mcap")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "not a readable MCAP recording" in err, err
    assert not (tmp_path / "bag.mcap").exists()
    there = tmp_path / "there.mcap"
    there.write_bytes(b"x")
    assert cli.main(["export", str(foreign), "--ros2", str(there)]) == 2
    assert "the file exists (--force overwrites it)" in capsys.readouterr().err
    assert there.read_bytes() == b"x"


def test_ros2_refuses_a_bad_domain_and_an_unknown_run(tmp_path, capsys):
    with pytest.raises(SystemExit):
        cli.main(["ros2", "--run", "x", "--domain", "300"])
    assert "0..232" in capsys.readouterr().err
    assert cli.main(["ros2", "--run", "x", "--rate", "-1"]) == 2
    assert "--rate -1: expected 0 (every tick) or a positive rate" in capsys.readouterr().err
    code = cli.main(["ros2", "--run", "nowhere", "--runs", str(tmp_path),
                     "--world", "tcp/127.0.0.1:1"])
    # A run id given an endpoint is tried there; with no run folder, no scenario to show.
    assert code == 2 and "give --scenario FILE" in capsys.readouterr().err


# --- the bag of a real run, read back with rosbags ----------------------------------------

@pytest.fixture(scope="module")
def golden_bag(golden, tmp_path_factory):
    """The committed golden recording (tests/data/golden/) and its bag."""
    bag = tmp_path_factory.mktemp("ring4-ros2") / "ring4-ros2.mcap"
    assert cli.main(["export", str(golden.path), "--ros2", str(bag)]) == 0
    return golden.recording, bag


def _recorded(rec):
    """Per tick of a recording: its log time, each agent's state and each agent's
    diagnostics, as the recorder wrote them."""
    times, states, diagnostics = {}, defaultdict(dict), defaultdict(dict)
    for _, log_time, msg in rec.messages:
        if not isinstance(msg, dict):  # a Foxglove channel's protobuf message
            continue
        if msg.get("type") == "Observation":
            times.setdefault(msg["tick"], log_time)
            states[msg["tick"]][msg["agent"]] = msg["own"]
        elif msg.get("type") == "ControlMessage":
            diagnostics[msg["tick"]][msg["sender"]] = msg["diagnostics"]
    return times, states, diagnostics


@pytest.mark.ci
def test_the_bag_is_read_back_by_rosbags_with_the_recordings_values(golden_bag):
    from rosbags.rosbag2 import Reader
    rec, bag = golden_bag
    times, states, diagnostics = _recorded(rec)
    ids = sorted(states[0])
    ticks = sorted(k for k in states if len(states[k]) == len(ids))
    tasks = [task_topic(a) for a in ids]  # every robot of the ring has a task
    expected = {POSES: POSE_ARRAY, TF: TF_MESSAGE, MARKERS: MARKER_ARRAY,
                **dict.fromkeys(tasks, FLOAT64_ARRAY)}
    seen: dict[str, list] = defaultdict(list)
    with Reader(bag) as reader:
        assert {c.topic: c.msgtype for c in reader.connections} == expected
        for c in reader.connections:
            assert c.msgcount == len(ticks), c.topic
            qos = c.ext.offered_qos_profiles[0]
            assert (qos.reliability.name, qos.durability.name) == ("RELIABLE", "VOLATILE")
        for connection, log_time, raw in reader.messages():
            seen[connection.topic].append(
                (log_time, JAZZY.deserialize_cdr(raw, connection.msgtype)))
    start = int(rec.metadata["start"]["unix_ns"])
    assert start > 1.7e18  # a wall-clock start (2023 on), not the epoch
    for k, (log_time, poses) in zip(ticks, seen[POSES]):
        assert log_time == start + times[k]  # the recording's log time of the tick
        assert [(p.position.x, p.position.y) for p in poses.poses] == \
            [tuple(states[k][a][:2]) for a in ids]
    for k, (_, tf) in zip(ticks, seen[TF]):
        assert [t.transform.translation.y for t in tf.transforms] == [states[k][a][1] for a in ids]
    for a, topic in zip(ids, tasks):
        for k, (_, values) in zip(ticks, seen[topic]):
            rho_hat, e = values.data[0], values.data[1]
            assert (rho_hat, e) == (diagnostics[k][a]["rho_bar"], diagnostics[k][a]["e_task"])
    first = seen[MARKERS][0][1].markers
    assert first[0].action == 3 and {m.ns for m in first[1:]} >= {"robots", "links", "targets"}


@pytest.mark.ci
def test_a_recording_cut_short_gives_the_bag_up_to_the_cut(golden_bag, tmp_path, capsys):
    rec, _ = golden_bag
    data = rec.path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 2 // 3])
    bag = tmp_path / "cut-ros2.mcap"
    assert cli.main(["export", str(cut), "--ros2", str(bag)]) == 3
    err = capsys.readouterr().err
    assert "the bag ends where the recording does: the recording breaks after" in err, err
    from rosbags.rosbag2 import Reader
    with Reader(bag) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
    whole = len(_recorded(rec)[0])
    assert 0 < counts[POSES] < whole and len(set(counts.values())) == 1
    cut.write_bytes(data[:200])  # the metadata at most: no tick
    assert cli.main(["export", str(cut), "--ros2", str(bag), "--force"]) == 2
    assert "error:" in capsys.readouterr().err


# --- live: a real run, heard by a plain Zenoh subscriber ----------------------------------

def _ros_type(dds: str) -> str:
    """``pkg::msg::dds_::Name_`` as ``pkg/msg/Name``."""
    package, kind, _, name = dds.split("::")
    return f"{package}/{kind}/{name[:-1]}"


@pytest.mark.ci
def test_the_live_republisher_speaks_rmw_zenoh(tmp_path):
    import zenoh

    from swarm_runtime.runtime.transport import free_port
    port, domain = free_port(), 7
    conf = zenoh.Config()
    conf.insert_json5("mode", '"router"')
    conf.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    lock = threading.Lock()
    samples: list[tuple[str, bytes, bytes | None]] = []
    tokens: set[str] = set()

    def on_sample(sample):
        with lock:
            samples.append((str(sample.key_expr), sample.payload.to_bytes(),
                            None if sample.attachment is None else sample.attachment.to_bytes()))

    def on_token(sample):
        if sample.kind == zenoh.SampleKind.PUT:
            with lock:
                tokens.add(str(sample.key_expr))

    session = zenoh.open(conf)
    try:
        session.declare_subscriber(f"{domain}/**", on_sample)
        session.liveliness().declare_subscriber(f"@ros2_lv/{domain}/**", on_token, history=True)
        out = tmp_path / "run"
        with running_swarm(RING4, out, until_tick=1, pace=0.2) as up:
            run = json.loads((out / "run.json").read_text())["run"]
            bridge = subprocess.run(
                [sys.executable, "-m", "swarm_runtime.cli", "ros2", "--run", run, "--runs",
                 str(out), "--domain", str(domain), "--mode", "client", "--connect",
                 f"tcp/127.0.0.1:{port}", "--rate", "0"],
                capture_output=True, text=True, timeout=120)
            up.wait(timeout=60)
        assert bridge.returncode == 0, bridge.stderr
        assert "the run ended (horizon)" in bridge.stderr
    finally:
        session.close()
    rec = read_recording(out / "recording.mcap")
    _, states, _ = _recorded(rec)
    ids = sorted(states[0])
    recorded_poses = {tuple(tuple(states[k][a][:2]) for a in ids) for k in states
                      if len(states[k]) == len(ids)}
    topics = {POSES: POSE_ARRAY, TF: TF_MESSAGE, MARKERS: MARKER_ARRAY,
              **{task_topic(a): FLOAT64_ARRAY for a in ids}}
    expected_keys = {f"{domain}/{t.strip('/')}/{n.split('/')[0]}::msg::dds_::{n.split('/')[2]}_/"
                     f"{JAZZY.hash_rihs01(n)}": n for t, n in topics.items()}
    by_key = defaultdict(list)
    for key, payload, attached in samples:
        by_key[key].append((payload, attached))
    assert set(by_key) == set(expected_keys)
    publishers = {}
    for token in tokens:
        chunks = token.split("/")
        if chunks[5] == "MP":
            assert len(chunks) == 13 and chunks[8] == "swarm", token
            publishers[chunks[9].replace("%", "/")] = token
        else:
            assert chunks[5] == "NN" and chunks[8] == "swarm", token
    assert set(publishers) == set(topics)
    for key, heard in by_key.items():
        chunks = key.split("/")
        type_name = _ros_type(chunks[-2])
        assert type_name == expected_keys[key] and chunks[-1] == JAZZY.hash_rihs01(type_name)
        topic = "/" + "/".join(chunks[1:-2])
        sequences = []
        for payload, attached in heard:
            message = JAZZY.deserialize_cdr(payload, type_name)
            sequence, _, gid = parse_attachment(attached)
            assert gid == xxhash.xxh3_128_digest(publishers[topic].encode())[::-1]
            sequences.append(sequence)
            if topic == POSES:
                assert tuple((p.position.x, p.position.y) for p in message.poses) in recorded_poses
        assert sequences == list(range(1, len(heard) + 1)), topic
    assert len(by_key[next(k for k, n in expected_keys.items() if n == POSE_ARRAY)]) > 10
    assert Path(out / "recording.mcap").exists()


def test_the_modules_examples_hold():
    """The docstring examples of tools/ros2_msgs.py and tools/ros2.py (the doctest run
    covers the core only)."""
    import doctest

    from swarm_runtime.tools import ros2
    for module in (ros2_msgs, ros2):
        result = doctest.testmod(module, optionflags=doctest.ELLIPSIS)
        assert result.attempted >= 1 and result.failed == 0, module.__name__


def test_the_bag_draws_a_lost_agent_from_its_membership_on():
    from swarm_runtime.tools.ros2 import _membership_at
    silent = _membership_at([(9, {}, {7: 12}), (5, {7: 5}, {})])  # in any order
    assert [sorted(silent(k)) for k in (4, 5, 10, 11, 12)] == [[], [7], [7], [7], []]


class FakeRos:
    """A ROS 2 side's session: its tokens, and what each publisher puts."""

    def __init__(self):
        from types import SimpleNamespace
        self.tokens: list[str] = []
        self.puts: dict[str, list[tuple[bytes, bytes]]] = defaultdict(list)
        self.info = SimpleNamespace(zid=lambda: "1f2e")

    def liveliness(self):
        from types import SimpleNamespace

        def declare_token(key):
            self.tokens.append(key)
            return SimpleNamespace(undeclare=lambda: None)
        return SimpleNamespace(declare_token=declare_token)

    def declare_publisher(self, key):
        from types import SimpleNamespace
        return SimpleNamespace(put=lambda payload, attachment: self.puts[key].append(
            (payload, attachment)))


def test_the_republisher_publishes_a_tick_once_every_agent_is_in(ring4):
    """A tick goes out once every robot's state and every agent's input of it are in; a
    lost agent's last input stands for its own."""
    from helpers import FakeSession
    from swarm_runtime.core.wire import protocol
    from swarm_runtime.tools.ros2 import Republisher
    view, x, estimates, *_ = ring4
    ros = FakeRos()
    republisher = Republisher(view.design, protocol.Keys("r"), FakeSession(), ros, 3, rate=0)
    assert ros.tokens[0] == "@ros2_lv/3/1f2e/0/0/NN/%/%/swarm" and len(ros.tokens) == 1 + 7

    def diagnostics(a, tick):
        return protocol.Diagnostics(estimates[a], {}, rho_bar=0.1 * tick, Gamma_bar=1.0,
                                    e_task=0.0)
    hold = protocol.Hold({}, {}, {}, {})
    for tick in (0, 1):
        for a in view.ids:
            republisher._take("", protocol.Observation(a, tick, 0.01 * tick, x[a], {}))
        for a in view.ids:
            if tick == 1 and a == 4:
                continue  # agent 4 is lost at tick 1
            assert not republisher._complete(tick)
            republisher._take("", protocol.ControlMessage(a, tick, np.zeros(3), hold,
                                                          diagnostics(a, tick)))
        if tick == 0:
            assert republisher._complete(0)
            republisher._publish(0)
    assert not republisher._complete(1)  # agent 4's input is missing, and it is not down
    republisher._take("", protocol.Membership(1, {4: 1}, {}, "agent 4 lost"))
    assert republisher._complete(1)
    republisher._publish(1)
    task_key = topic_key(3, task_topic(4), FLOAT64_ARRAY)
    values = [JAZZY.deserialize_cdr(p, FLOAT64_ARRAY).data[0] for p, _ in ros.puts[task_key]]
    assert values == [0.0, 0.0]  # agent 4's tick-0 input stood for its tick 1
    assert [parse_attachment(a)[0] for _, a in ros.puts[task_key]] == [1, 2]
    assert republisher.published == 2 and not republisher.states
