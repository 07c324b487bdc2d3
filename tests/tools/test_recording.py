"""Recordings: complete, crash-safe, self-describing, and analysed from themselves alone."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import pytest
import rtamt

from datetime import UTC

from helpers import FakeSession, running_swarm, world_up_then_stop
from swarm_runtime.core.wire import protocol
from swarm_runtime.core import stl
from swarm_runtime.tools.analysis.replay import analyze, build_trace, load_scenario
from swarm_runtime.tools.recording import RecordingError, read_recording

ROOT = Path(__file__).resolve().parents[2]
from helpers import PAPER16_PATH as PAPER16, as_run  # noqa: E402 - the shared path
from helpers import strict_json  # noqa: E402
PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def recording(golden):
    """The golden run (tests/data/golden/, recorded by an earlier version): (the run, as
    its verdict and its id, and its recording's path)."""
    return golden, golden.path


@pytest.fixture(scope="module")
def recorded(golden):
    """The golden recording, read once for the tests that only look at it."""
    return golden.recording


@pytest.fixture(scope="module")
def ran(golden):
    """(the golden run's scenario at the tick it ran, its design)."""
    return golden.design.scenario, golden.design


@pytest.fixture(scope="module")
def analysed(recording, tmp_path_factory):
    """``swarm analyze`` of the golden recording, once: (report, its directory)."""
    out = tmp_path_factory.mktemp("analysis")
    return analyze(recording[1], out=out), out


def test_the_analysis_file_is_strict_json(analysed):
    _, out = analysed
    report = strict_json((out / "analysis.json").read_text())
    assert report["ticks_recorded"] > 0


def test_the_recording_agrees_with_the_run_s_verdict(recording, analysed):
    launch, _ = recording
    report, tmp_path = analysed
    assert report.complete and report.ok, report.end_note
    assert report.ticks_recorded == launch.verdict.ticks + 1
    for mine, run in zip(report.tasks, launch.verdict.tasks):
        assert mine.agent == run.agent and mine.satisfied == run.satisfied
        # The run also checked every substep; the recording has the ticks.
        assert mine.least_robustness >= run.least_robustness - 1e-9
        assert (mine.least_robustness - run.least_robustness
                < 0.05 * max(1, abs(run.least_robustness)))
    used = {(e.estimator, e.target): e for e in report.estimates if e.used_by}
    for e in launch.verdict.estimates:
        assert used[(e.estimator, e.target)].max_error_over_delta == \
            pytest.approx(e.max_error_over_delta, rel=1e-12)
    assert len(report.figures) == 5
    for name in report.figures:
        data = (tmp_path / name).read_bytes()
        assert data.startswith(PNG) and len(data) > 10_000
        assert f"({name})" in (tmp_path / "report.md").read_text()


def test_every_message_sent_is_in_the_recording(recording, recorded, ran):
    launch, _ = recording
    s, _ = ran
    rec = recorded
    counts = Counter(topic for topic, _, _ in rec.messages)
    controls = Counter(topic for topic, _, m in rec.messages
                       if isinstance(m, dict) and m.get("type") == "ControlMessage")
    K1 = launch.verdict.ticks + 1
    prefix = ""  # topics are keys without swarm/<run>: the same in every run
    assert not [topic for topic in counts if launch.run in topic]
    assert rec.metadata["scenario"]["run"] == launch.run
    for i in s.agent_ids:
        assert counts[f"{prefix}/world/obs/{i}"] == K1
        assert counts[f"{prefix}/agent/{i}/nbr"] == K1
        assert controls[f"{prefix}/agent/{i}/ctrl"] == K1
        # The agent's final AgentReport shares the key, as do its Waiting notices (a
        # neighbour late at a tick); the recorder drains after the Stop until the run is
        # quiet, and a report later than that is not waited for.
        on_key = Counter(m.get("type") for topic, _, m in rec.messages
                         if topic == f"{prefix}/agent/{i}/ctrl" and isinstance(m, dict))
        assert set(on_key) <= {"ControlMessage", "AgentReport", "Waiting"}, on_key
        assert on_key["AgentReport"] in (0, 1)
    assert counts[f"{prefix}/world/ctl"] == 1  # the Stop
    assert K1 * len(s.agent_ids) == launch.verdict.counters["messages_sent"]
    assert counts["/world/poses"] == K1
    assert all(counts[f"/derived/task/{i}"] == K1 for i in s.agent_ids)
    (status,) = [m for topic, _, m in rec.messages if topic == "/recorder/status"]
    assert status["rejected"] == 0 and status["last_tick"] == K1 - 1
    assert status["received"] == {k: v for k, v in counts.items()
                                  if k.startswith(("/world/obs", "/world/ctl", "/agent/"))}


def test_the_recording_describes_itself(recording, recorded):
    from datetime import datetime
    rec = recorded
    s = load_scenario(rec)
    assert s.name == "ring-4-golden" and len(s.agents) == 4
    design = json.loads(rec.metadata["design"]["json"])
    # One observer estimate for each ordered pair of robots that are not neighbours.
    edges = {frozenset(e) for e in s.edges}
    apart = [(i, j) for i in s.agent_ids for j in s.agent_ids
             if i != j and frozenset((i, j)) not in edges]
    assert design["ok"] and len(design["observer"]) == len(apart) == 4
    assert sorted((o["estimator"], o["target"]) for o in design["observer"]) == sorted(apart)
    # When, where and how it was recorded: the date twice, as one instant.
    start = rec.metadata["start"]
    when = datetime.fromisoformat(start["utc"].replace("Z", "")[:26]).replace(
        tzinfo=UTC)
    assert abs(when.timestamp() - int(start["unix_ns"]) / 1e9) < 1e-5
    assert start["host"]
    assert start["command"].startswith("swarm record --scenario")
    assert json.loads(rec.metadata["scenario"]["overrides"])["tick"] == s.tick == 0.025


def test_the_recording_is_chunked_compressed_indexed_and_typed(recording):
    """Foxglove seeks in it: chunks, zstd, message indexes and a summary; every message has
    the schema of its type: a swarm message validates against its JSON schema, a view's
    message is Foxglove's own in protobuf (decoded by mcap-protobuf-support's decoder); it
    is published when logged, at the wall-clock start plus its simulation time."""
    import fastjsonschema
    from mcap.decoder import DecoderFactory as McapDecoderFactory
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    class JsonDecoder(McapDecoderFactory):
        def decoder_for(self, message_encoding, schema):
            return json.loads if message_encoding == "json" else None
    _, path = recording
    s = recording[0].design.scenario
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory(), JsonDecoder()])
        summary = reader.get_summary()
        chunks = summary.chunk_indexes
        assert len(chunks) > 10 and {c.compression for c in chunks} == {"zstd"}
        compressed = sum(c.compressed_size for c in chunks)
        uncompressed = sum(c.uncompressed_size for c in chunks)
        assert uncompressed >= 3 * compressed, (compressed, uncompressed)
        (start,) = [int(m.metadata["unix_ns"]) for m in reader.iter_metadata()
                    if m.name == "start"]
        # Compiled validators: fastjsonschema, not jsonschema (20 s on the case study's).
        validators = {sid: fastjsonschema.compile(json.loads(sc.data))
                      for sid, sc in summary.schemas.items() if sc.encoding == "jsonschema"}
        seen_types, foxglove, count = set(), Counter(), 0
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            assert message.publish_time == message.log_time
            t = message.log_time - start  # the simulation time
            if channel.message_encoding == "protobuf":
                assert schema.encoding == "protobuf" and schema.name.startswith("foxglove.")
                stamps = ([tf.timestamp for tf in decoded.transforms]
                          if schema.name == "foxglove.FrameTransforms" else
                          [e.timestamp for e in decoded.entities]
                          if schema.name == "foxglove.SceneUpdate" else [decoded.timestamp])
                assert {ts.ToNanoseconds() for ts in stamps} == {message.log_time}
                foxglove[schema.name, channel.topic.startswith("/robots/")] += 1
            else:
                data = decoded
                validators[schema.id](data)  # raises JsonSchemaValueException
                if data.get("type") == "Observation":
                    assert t == round(data["t"] * 1e9)
                elif "tick" in data and "t" not in data:
                    assert t == round(data["tick"] * s.tick * 1e9), channel.topic
                if "type" in data and not channel.topic.startswith(("/derived", "/recorder")):
                    assert schema.name == f"swarm.{data['type']}", channel.topic
                    seen_types.add(data["type"])
            count += 1
        assert count == summary.statistics.message_count
    assert {"Observation", "NeighbourMessage", "ControlMessage", "Stop",
            "AgentReport"} <= seen_types
    K1 = round(s.horizon / s.tick) + 1
    assert foxglove == {("foxglove.PosesInFrame", False): K1, ("foxglove.SceneUpdate", False): K1,
                        ("foxglove.FrameTransforms", False): K1,
                        ("foxglove.PointCloud", True): len(s.agent_ids) * K1}


def test_log_times_are_wall_clock_and_the_reader_gives_simulation_time(tmp_path):
    """The file holds start + t; read_recording and recorded_until give t back, from a
    finished file (its summary) and from one cut short (read as a stream), and the
    ``start`` metadata and the header say when, where, how and by what it was written."""
    import datetime
    import socket

    import numpy as np
    from mcap.reader import make_reader

    from swarm_runtime import __version__
    from swarm_runtime.tools.recorder import message_json
    from swarm_runtime.tools.recording import (RecordingWriter, message_schema_name,
                                               recorded_until)
    start, dt = 1_798_125_194_123_456_789, 0.01  # 2026-12-24T15:13:14.123456789Z
    path = tmp_path / "r.mcap"
    w = RecordingWriter(path, start_ns=start, command=["swarm", "up", "a b.toml"])
    w.metadata("scenario", {"toml": "", "name": "x", "run": "r"})
    for k in range(50):
        m = protocol.Observation(1, k, k * dt, np.zeros(2), {})
        w.write("/world/obs/1", message_schema_name(m), message_json(m), round(k * dt * 1e9))
        if k % 10 == 9:
            w.flush()
            if k == 29:
                cut = w.file.tell() + 10  # inside the next chunk
    w.close()
    with open(path, "rb") as f:
        reader = make_reader(f)
        assert reader.get_header().library == f"swarm-runtime {__version__}"
        logged = [m.log_time for _, _, m in reader.iter_messages()]
        (meta,) = [m.metadata for m in reader.iter_metadata() if m.name == "start"]
    assert logged == [start + round(k * dt * 1e9) for k in range(50)]
    assert meta == {"unix_ns": str(start), "utc": "2026-12-24T15:13:14.123456789Z",
                    "command": "swarm up 'a b.toml'", "host": socket.gethostname()}
    utc = datetime.datetime.fromisoformat(meta["utc"][:19]).replace(tzinfo=datetime.UTC)
    assert int(utc.timestamp()) * 10**9 + int(meta["utc"][20:29]) == start
    rec = read_recording(path)
    assert [(t, m["tick"]) for _, t, m in rec.messages] == \
        [(round(k * dt * 1e9), k) for k in range(50)]
    assert recorded_until(path) == (49 * dt, "")
    broken = tmp_path / "cut.mcap"
    broken.write_bytes(path.read_bytes()[:cut])
    last, note = recorded_until(broken)
    assert last == pytest.approx(29 * dt, abs=1e-12) and note
    rec = read_recording(broken)
    assert not rec.complete and rec.messages[-1][1] == round(29 * dt * 1e9)
    assert "at t = 0.290 s" in rec.end_note


def test_a_flush_the_disk_refused_is_whole_exactly_when_its_chunk_is(tmp_path):
    """A disk that fills in a flush may leave the chunk whole and its message indexes cut
    (the recorder then says the flush's tick is readable), or the chunk cut (it is not).
    ``flushed_whole`` is asked of the file cut at every length from the last good flush
    on, and must agree with the reader at each."""
    import numpy as np

    from swarm_runtime.tools.recorder import message_json
    from swarm_runtime.tools.recording import RecordingWriter, message_schema_name
    path = tmp_path / "r.mcap"
    w = RecordingWriter(path)
    w.metadata("scenario", {"toml": "", "name": "x", "run": "r"})

    def obs(k):
        m = protocol.Observation(1, k, k * 0.01, np.full(3, k * 0.5), {})
        w.write("/world/obs/1", message_schema_name(m), message_json(m), k * 10_000_000)
    for k in range(10):
        obs(k)
    w.flush()
    good = w.synced
    assert good == path.stat().st_size  # a flush leaves nothing in the file's buffer
    for k in range(10, 20):
        obs(k)
    w.writer.flush()  # the next flush, its bookkeeping not done: as if it had raised
    w.file.flush()
    whole = path.read_bytes()
    verdicts = set()
    for cut in range(good, len(whole) + 1, 7):
        path.write_bytes(whole[:cut])
        ticks = [m["tick"] for _, _, m in read_recording(path).messages]
        assert ticks in (list(range(10)), list(range(20))), cut
        assert w.flushed_whole() == (ticks[-1] == 19), cut
        verdicts.add(w.flushed_whole())
    assert verdicts == {True, False}


def test_a_recording_without_start_metadata_keeps_its_log_times(tmp_path):
    """Recordings from before the ``start`` metadata logged simulation time: read as is."""
    from mcap.writer import Writer

    from swarm_runtime.tools.recording import recorded_until
    path = tmp_path / "old.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        w.add_metadata("scenario", {"toml": "", "name": "x", "run": "r"})
        channel = w.register_channel("/world/ctl", "json", w.register_schema("s", "jsonschema",
                                                                             b"{}"))
        w.add_message(channel, log_time=500_000_000, publish_time=500_000_000,
                      data=b'{"type": "Stop"}')
        w.finish()
    assert read_recording(path).messages == [("/world/ctl", 500_000_000, {"type": "Stop"})]
    assert recorded_until(path) == (0.5, "")


def test_a_start_metadata_without_a_time_is_named(tmp_path):
    from mcap.writer import Writer
    path = tmp_path / "bad.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        w.add_metadata("start", {"unix_ns": "yesterday"})
        w.add_metadata("scenario", {"toml": ""})
        w.finish()
    with pytest.raises(RecordingError, match="bad.mcap: its 'start' metadata has no time"):
        read_recording(path)


def _states_by_tick(rec) -> dict[int, dict[int, list[float]]]:
    """Tick -> agent -> its true state, from the recorded Observations."""
    states: dict[int, dict[int, list[float]]] = {}
    for _, _, m in rec.messages:
        if isinstance(m, dict) and m.get("type") == "Observation":
            states.setdefault(m["tick"], {})[m["agent"]] = m["own"]
    return states


def test_every_robot_message_puts_each_robot_where_its_observation_does(recorded, ran):
    """/world/poses (PosesInFrame), /tf (FrameTransforms: robot_<i> in world) and
    /robots/<i> (a PointCloud of one point), at each tick k: the reader's time is k * tick,
    as before, the message's stamp the wall-clock start plus that, and the robots stand
    where the world observed them."""
    import struct
    rec = recorded
    s, _ = ran
    start = int(rec.metadata["start"]["unix_ns"])
    states = _states_by_tick(rec)
    seen: Counter = Counter()
    for topic, t, m in rec.messages:
        if topic not in ("/world/poses", "/tf") and not topic.startswith("/robots/"):
            continue
        tick = round(t / 1e9 / s.tick)
        assert t == round(tick * s.tick * 1e9), (topic, t)
        x = states[tick]
        if topic == "/world/poses":
            assert m.timestamp.ToNanoseconds() == start + t and m.frame_id == "world"
            got = [(p.position.x, p.position.y, p.orientation.z, p.orientation.w)
                   for p in m.poses]
            headings = {a: x[a][2] if len(x[a]) > 2 else 0.0 for a in s.agent_ids}
            assert got == [(x[a][0], x[a][1], math.sin(headings[a] / 2),
                            math.cos(headings[a] / 2)) for a in s.agent_ids]
        elif topic == "/tf":
            assert [(tf.parent_frame_id, tf.child_frame_id) for tf in m.transforms] == \
                [("world", f"robot_{a}") for a in s.agent_ids]
            assert all(tf.timestamp.ToNanoseconds() == start + t for tf in m.transforms)
            assert [(tf.translation.x, tf.translation.y) for tf in m.transforms] == \
                [(x[a][0], x[a][1]) for a in s.agent_ids]
        else:
            a = int(topic.rsplit("/", 1)[1])
            assert m.timestamp.ToNanoseconds() == start + t and m.point_stride == 12
            assert [(f.name, f.offset) for f in m.fields] == [("x", 0), ("y", 4), ("z", 8)]
            assert struct.unpack("<fff", m.data) == pytest.approx((x[a][0], x[a][1], 0.0),
                                                                    rel=1e-6)
        seen[topic] += 1
    K1 = round(s.horizon / s.tick) + 1
    assert seen == {"/world/poses": K1, "/tf": K1, **{f"/robots/{a}": K1 for a in s.agent_ids}}


def _rrd_columns(rrd: Path, entity: str, column: str) -> tuple[list, list[int]]:
    """(the values of ``column``, its rows' message_log_time [ns]) over the temporal chunks
    of ``entity`` in an .rrd file."""
    from rerun.chunk import RrdReader
    values, times = [], []
    for chunk in RrdReader(rrd).stream():
        if chunk.entity_path != entity or chunk.is_static:
            continue
        batch = chunk.to_record_batch()
        if column in batch.schema.names:
            values += batch.column(column).to_pylist()
            times += batch.column("message_log_time").cast("int64").to_pylist()
    return values, times


def test_rerun_imports_the_robots_as_entities(recording, recorded, ran, tmp_path):
    """Rerun's MCAP importer (``rerun mcap convert``) turns each robot's /robots/<i> into a
    Points3D entity where the robot is, /tf into Transform3D (robot_<i> in world) and
    /world/poses into InstancePoses3D, on the recording's wall-clock log times."""
    _, path = recording
    rerun = Path(sys.executable).parent / "rerun"
    rrd = tmp_path / "imported.rrd"
    env = dict(os.environ, RERUN_ANALYTICS="0")
    subprocess.run([str(rerun), "mcap", "convert", str(path), "-o", str(rrd)], check=True,
                   capture_output=True, env=env, timeout=300)
    s, _ = ran
    K1 = round(s.horizon / s.tick) + 1
    start = int(recorded.metadata["start"]["unix_ns"])
    states = _states_by_tick(recorded)
    for a in s.agent_ids:
        points, times = _rrd_columns(rrd, f"/robots/{a}", "Points3D:positions")
        assert len(points) == K1, a
        for (point,), t in zip(points, times):
            tick = round((t - start) / 1e9 / s.tick)
            assert point == pytest.approx([*states[tick][a][:2], 0.0], rel=1e-6), (a, tick)
    frames, times = _rrd_columns(rrd, "/tf", "Transform3D:child_frame")
    n = len(s.agent_ids)
    assert len(frames) == K1 * n and {f for (f,) in frames} == {f"robot_{a}" for a in s.agent_ids}
    assert min(times) == start  # tick 0: the run's date, not 1970
    parents, _ = _rrd_columns(rrd, "/tf", "Transform3D:parent_frame")
    assert {f for (f,) in parents} == {"world"}
    poses, _ = _rrd_columns(rrd, "/world/poses", "InstancePoses3D:translations")
    assert len(poses) == K1 and all(len(p) == n for p in poses)


def rtamt_text(psi) -> tuple[str, set[str]]:
    """psi in rtamt's syntax, built from our predicate objects, and its variables."""
    parts, names = [], set()
    for pred in stl.predicates_of(psi):
        assert isinstance(pred, stl.NormPredicate) and pred.upper
        a = pred.agents[0]
        names |= {f"p{a}x", f"p{a}y"}
        if len(pred.agents) == 1:
            dx, dy = f"p{a}x - {pred.offset[0]!r}", f"p{a}y - {pred.offset[1]!r}"
        else:
            b = pred.agents[1]
            names |= {f"p{b}x", f"p{b}y"}
            dx = f"p{a}x - p{b}x - {pred.offset[0]!r}"
            dy = f"p{a}y - p{b}y - {pred.offset[1]!r}"
        parts.append(f"(({pred.bound!r} - (({dx})*({dx}) + ({dy})*({dy}))) >= 0)")
    return " and ".join(parts), names


@pytest.mark.ci
def test_task_robustness_agrees_with_an_independent_monitor(recording, tmp_path):
    """rtamt evaluates G[4,5](...) over the recorded true trace: the same least robustness."""
    _, path = recording
    report = analyze(path)
    rec = read_recording(path)
    s = load_scenario(rec)
    trace = build_trace(rec, s)
    for row in report.tasks:
        phi = stl.parse(row.formula)
        body, names = rtamt_text(stl.non_temporal(phi))
        spec = rtamt.StlDiscreteTimeOfflineSpecification()  # a fresh one per evaluation
        for name in sorted(names):
            spec.declare_var(name, "float")
        # rtamt wants the window's bounds in whole sampling periods: the time is counted
        # in ticks (the design's tick, 1/140 s, is no whole number of ms).
        a, b = (round(x / s.tick) for x in row.window)
        spec.spec = f"always[{a},{b}]({body})"
        spec.set_sampling_period(1, "s", 0.1)
        spec.parse()
        data = {"time": [round(x / s.tick) for x in trace.times]}
        for name in names:
            agent, comp = int(name[1:-1]), 0 if name[-1] == "x" else 1
            data[name] = list(trace.X[agent][:, comp])
        value = spec.evaluate(data)[0][1]
        assert value == pytest.approx(row.least_robustness, rel=1e-9, abs=1e-9), row.agent


@pytest.mark.ci
def test_truncated_recordings_are_read_up_to_the_break(recording, tmp_path):
    _, path = recording
    data = path.read_bytes()
    previous = 0
    for fraction in (0.2, 0.3, 0.6, 0.9, 0.999):  # the head: metadata, channels, no tick
        cut = tmp_path / f"cut-{fraction}.mcap"
        cut.write_bytes(data[: int(len(data) * fraction)])
        report = analyze(cut)
        assert not report.complete
        assert "breaks after" in report.end_note
        assert report.ticks_recorded >= previous
        previous = report.ticks_recorded
    assert previous >= 75  # of 81: 99.9% of the file keeps all but the last few ticks


@pytest.mark.parametrize("content", [b"", b"not an mcap file at all", b"\x89MCAP0\r\n" + b"\0" * 9,
                                     PNG + b"\0" * 100])
def test_files_that_are_not_recordings_give_a_clear_error(tmp_path, content):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(content)
    with pytest.raises(RecordingError, match="bad.mcap"):
        analyze(bad)


def test_a_missing_file_gives_a_clear_error(tmp_path):
    with pytest.raises(RecordingError, match="cannot open"):
        analyze(tmp_path / "missing.mcap")


@pytest.mark.ci  # a live run of its own: the ci tier
def test_a_recorder_killed_mid_run_leaves_a_readable_recording(tmp_path):
    from swarm_runtime.runtime.world import RECORDER_WINDOW
    out = tmp_path / "run"
    until = 100
    with running_swarm(PAPER16, out, "--horizon", "2", "--json", until_tick=until) as proc:
        pids = json.loads((out / "pids.json").read_text())
        os.kill(pids["recorder"], signal.SIGKILL)
        stdout, stderr = proc.communicate(timeout=120)
    verdict = json.loads(stdout)
    # The run goes on without its recorder, to its (shortened) horizon.
    ticks = round(2.0 / as_run(PAPER16, horizon=2.0).tick)
    assert verdict["stop_reason"] == "horizon" and verdict["counters"]["ticks"] == ticks
    assert "the recorder is gone" in stderr
    # ... and swarm up says the recording does not cover it, and exits "cut short".
    assert proc.returncode == 3 and "recording incomplete: ends at t = " in stderr
    assert verdict["supervisor"]["died"] == {"recorder": -signal.SIGKILL}
    report = analyze(out / "recording.mcap", out=tmp_path / "report")
    assert not report.complete and "breaks after" in report.end_note
    # The world ran at most RECORDER_WINDOW ticks ahead of what was on disk.
    assert report.ticks_recorded >= until - RECORDER_WINDOW, "readable up to a recent tick"
    assert all(not t.window_recorded for t in report.tasks)
    assert "truncated" in (tmp_path / "report" / "report.md").read_text()


def paced_world(paper, *flags):
    from swarm_runtime.runtime.world import WorldProcess, build_parser
    _, d = paper
    args = build_parser().parse_args(["--scenario", str(PAPER16), "--recorder", *flags])
    return WorldProcess(d, protocol.Keys("r"), FakeSession(), args)


def test_the_world_waits_for_a_recorder_that_falls_behind(paper):
    from swarm_runtime.runtime.world import RECORDER_WINDOW
    world = paced_world(paper, "--deadline", "0.5")
    keys = world.keys
    k = 3 * RECORDER_WINDOW
    for tick in (RECORDER_WINDOW - 5, 2 * RECORDER_WINDOW, 2 * RECORDER_WINDOW + 5):
        world.inbox.queue.put(("data", keys.recorder_progress, protocol.Recorded(tick).encode()))
    world.inbox.queue.put(("data", keys.recorder_progress, b"not a message"))
    world.pace(k)
    # It read up to the first report that lets tick k go, and no further.
    assert world.recorded == 2 * RECORDER_WINDOW and world.paced
    # The two after it are still in the inbox (queued, or taken in order ahead of the
    # hot channels: transport.Inbox).
    assert world.counters["rejected"] == 0
    assert len(world.inbox.pending) + world.inbox.queue.qsize() == 2
    world.pace(k + 5)
    assert world.recorded == 2 * RECORDER_WINDOW + 5
    assert world.counters["rejected"] == 0
    world.pace(k + 6)  # the malformed report is dropped, then nothing comes: it gives up
    assert world.counters["rejected"] == 1 and not world.paced


def test_the_world_stops_waiting_for_a_recorder_that_is_gone(paper):
    world = paced_world(paper)
    world.inbox.queue.put(("gone", world.keys.recorder_alive, b""))
    started = time.monotonic()
    world.pace(1000)
    assert not world.paced and time.monotonic() - started < 1.0


def design_of(s):
    from swarm_runtime.core import design as designs
    return s, designs.design(s, verify=False)  # the numbers, not the verdict on them


@pytest.mark.ci
def test_replay_to_rerun_round_trips_through_an_rrd_file(recording, tmp_path):
    """Headless: stream a recording to an .rrd, then read it back with the rerun CLI."""
    from swarm_runtime.tools.live import replay
    _, path = recording
    rrd = tmp_path / "replay.rrd"
    ticks = replay(path, "save", str(rrd))
    s = recording[0].design.scenario
    assert ticks == round(s.horizon / s.tick) + 1
    rerun = Path(sys.executable).parent / "rerun"
    env = dict(os.environ, RERUN_ANALYTICS="false")
    subprocess.run([str(rerun), "rrd", "verify", str(rrd)], check=True, capture_output=True,
                   env=env)
    printed = subprocess.run([str(rerun), "rrd", "print", str(rrd)], check=True,
                             capture_output=True, text=True, env=env).stdout
    # x^1_3, the one estimate robot 1's task reads (robot 3 is two hops away).
    for entity in ("/world/agents", "/world/comm_graph", "/world/targets", "/world/trails/4",
                   "/world/estimates/1_3", "/plots/observer/1_3/xi_x",
                   "/plots/observer/1_3/rho_upper", "/plots/error/1_3/norm",
                   "/plots/task/2/rho_hat", "/plots/task/2/funnel_lower"):
        assert entity in printed, entity
    # Sent as columns: each time series is one chunk of every tick, not a chunk per tick.
    for entity in ("/world/agents", "/world/comm_graph", "/plots/task/2/rho_hat",
                   "/plots/observer/1_3/xi_x", "/world/estimates/1_3"):
        chunks = [line for line in printed.splitlines()
                  if line.startswith("Chunk(") and f" - {entity} - " in line]
        assert len(chunks) == 1 and f" with {ticks} rows " in chunks[0], (entity, chunks)
    # The blueprint travels with the data: a view per task, two per estimate, the swarm.
    _, d = design_of(s)
    views = printed.count("ViewBlueprint:space_origin")
    read = sum(1 for b in d.bounds.values() if b.used_by)
    assert views == 1 + len(d.tasks) + 2 * read, views


def test_bad_rerun_flags_are_named():
    from swarm_runtime.tools.live import parse_rerun_flag
    for bad in (["show"], ["save"], ["save", "x.txt"], ["spawn", "now"], ["connect", "a", "b"]):
        with pytest.raises(ValueError, match="expected --spawn, --connect"):
            parse_rerun_flag(bad)
    for bad in (["serve", "x"], ["serve", "0"], ["serve", "70000"], ["serve", "1", "2"]):
        with pytest.raises(ValueError, match="serve"):
            parse_rerun_flag(bad)
    assert parse_rerun_flag(["save", "a.rrd"]) == ("save", "a.rrd")
    assert parse_rerun_flag(["connect"]) == ("connect", None)
    assert parse_rerun_flag(["serve"]) == ("serve", "9876")
    assert parse_rerun_flag(["serve", "9000"]) == ("serve", "9000")


@pytest.mark.ci
def test_replay_serves_a_recording_to_a_viewer_that_connects(recording, ran, tmp_path):
    """Headless: `swarm replay --rerun serve PORT`, and a Rerun viewer process elsewhere that
    connects and saves what it receives; SIGTERM then ends the server cleanly."""
    _, path = recording
    from swarm_runtime.runtime.transport import free_port
    port = free_port()
    swarm = Path(sys.executable).parent / "swarm"
    env = dict(os.environ, RERUN_ANALYTICS="false")
    server = subprocess.Popen([str(swarm), "replay", str(path), "--rerun", "serve", str(port)],
                              stderr=subprocess.PIPE, text=True, env=env)
    try:
        import select
        said, ready_by = b"", time.monotonic() + 120
        while b"Ctrl-C stops" not in said:  # the end of the line that gives the URL
            assert time.monotonic() < ready_by, "swarm replay did not serve within 120 s"
            if select.select([server.stderr], [], [], 5)[0]:
                chunk = os.read(server.stderr.fileno(), 65536)
                assert chunk, f"swarm replay ended before serving: {said.decode()}"
                said += chunk
        url = said.decode().split("serving at ")[1].split(";")[0]
        assert url == f"rerun+http://127.0.0.1:{port}/proxy"
        saved = tmp_path / "served.rrd"
        viewer = subprocess.Popen([str(Path(sys.executable).parent / "rerun"), url, "--save",
                                   str(saved), "--port", str(free_port())],
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
        rerun = Path(sys.executable).parent / "rerun"
        s = ran[0]
        ticks, rows, last = round(s.horizon / s.tick) + 1, None, s.tasks[-1].agent
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:  # until the last column has arrived
            time.sleep(1)
            printed = subprocess.run([str(rerun), "rrd", "print", str(saved)], capture_output=True,
                                     text=True, env=env).stdout
            rows = [line for line in printed.splitlines()
                    if f" - /plots/task/{last}/funnel_lower - " in line]
            if rows:
                break
        viewer.terminate()
        viewer.wait(timeout=30)
        assert rows and f" with {ticks} rows " in rows[0], rows
        server.send_signal(signal.SIGTERM)
        assert server.wait(timeout=30) == 0
        assert f"{ticks} ticks streamed to Rerun (serve {port})" in server.stderr.read()
    finally:
        if server.poll() is None:
            server.kill()


def test_the_foxglove_layout_in_the_docs_is_the_one_the_code_builds(paper):
    from swarm_runtime.tools.foxglove_layout import layout_json
    _, d = paper
    committed = Path(__file__).resolve().parents[2] / "docs" / "foxglove" / "paper16.json"
    assert committed.read_text() == layout_json(d), \
        "regenerate it: swarm layout scenarios/paper16.toml --out docs/foxglove/paper16.json"


def test_every_topic_and_field_of_the_foxglove_layout_is_in_the_recording(recorded, ran):
    from swarm_runtime.tools.foxglove_layout import layout_json
    _, d = ran
    text = layout_json(d)
    panels = json.loads(text)
    values, topics = [], set()

    def walk(node):
        if isinstance(node, dict):
            if node.get("panelType") == "ThreeDee":
                topics.update(node["config"]["topics"])
            if isinstance(node.get("value"), str):
                values.append(node["value"])
            for v in node.values():
                walk(v)
        elif isinstance(node, list):
            for v in node:
                walk(v)
    walk(panels)
    last = {}
    for topic, _, m in recorded.messages:
        last[topic] = m
    assert topics == {"/world/scene", "/world/poses"} and topics <= set(last)
    read = sum(1 for b in d.bounds.values() if b.used_by)
    assert len(values) == len(d.tasks) * 5 + 2 * read  # e, and four per task; two per estimate
    for value in values:
        topic, field = value.rsplit(".", 1)
        assert topic in last and field in last[topic], value
        assert isinstance(last[topic][field], (int, float)), value


def test_every_scene_message_is_a_foxglove_scene_update_that_shows_the_run(recorded, ran):
    """Each /world/scene message is Foxglove's SceneUpdate (protobuf); its robots stand
    where the poses put them, its links join them, and every uncertainty disc holds the
    robot it bounds (the observer's bound held in this run)."""
    rec = recorded
    _, d = ran
    read = {f"x^{i}_{j}": (i, j) for (i, j), b in d.bounds.items() if b.used_by}
    start = int(rec.metadata["start"]["unix_ns"])
    poses = {log_time: m for topic, log_time, m in rec.messages if topic == "/world/poses"}
    n = discs = 0
    for topic, log_time, m in rec.messages:
        if topic != "/world/scene":
            continue
        assert type(m).DESCRIPTOR.full_name == "foxglove.SceneUpdate" and not m.deletions
        entities = {e.id: e for e in m.entities}
        assert set(entities) == {"robots", "links", "targets"} | set(read)
        assert all(e.frame_id == "world" and e.timestamp.ToNanoseconds() == start + log_time
                   for e in m.entities)
        pose = poses[log_time].poses
        spheres = entities["robots"].spheres
        assert [(sp.pose.position.x, sp.pose.position.y) for sp in spheres] == \
               [(p.position.x, p.position.y) for p in pose]
        assert [t.text for t in entities["robots"].texts] == \
               [str(a) for a in d.scenario.agent_ids]
        robots = {(p.position.x, p.position.y) for p in pose}
        (grey, *_) = entities["links"].lines
        assert grey.type == 2 and {(q.x, q.y) for q in grey.points} <= robots  # LINE_LIST
        where = {a: pose[k].position for k, a in enumerate(d.scenario.agent_ids)}
        for name, (_, j) in read.items():
            (disc,) = entities[name].cylinders
            c, r = disc.pose.position, disc.size.x / 2
            assert math.hypot(c.x - where[j].x, c.y - where[j].y) <= r, (name, log_time)
            discs += 1
        assert len(entities["targets"].cylinders) >= 1
        n += 1
    s = d.scenario
    assert n == round(s.horizon / s.tick) + 1 and discs == n * len(read)


def test_the_recorder_waits_for_a_live_world_that_is_still_gathering_the_agents(paper, tmp_path):
    """Before tick 0, a world whose token is up is not 'silent': its start barrier waits
    while 67 containers import on two cores. The recorder waits past its own silence limit
    and ends with the world's Stop (before, it gave up after 60 s, and the run went on
    unrecorded)."""
    from swarm_runtime.tools.recorder import Recorder
    _, d = paper
    keys = protocol.Keys("gather")
    rec = Recorder(d, Path(PAPER16).read_text(), keys, FakeSession(), tmp_path / "r.mcap", 0.2)
    late, _ = world_up_then_stop(rec.inbox, keys, 1.0)
    began = time.monotonic()
    try:
        rec.run()
    finally:
        late.cancel()
    assert time.monotonic() - began >= 0.9  # five times its silence limit, still waiting
    recorded = read_recording(tmp_path / "r.mcap")
    assert [m for topic, _, m in recorded.messages
            if isinstance(m, dict) and m.get("type") == "Stop"]
