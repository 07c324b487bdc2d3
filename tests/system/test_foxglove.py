"""The live Foxglove view (``swarm up --foxglove PORT``): a WebSocket client of the Foxglove
protocol sees the recording's channels, with their encodings (Foxglove's protobuf, the
swarm's JSON), and the messages it gets are the recorded ones."""

from __future__ import annotations

import json
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest

from swarm_runtime.runtime.transport import free_port
from swarm_runtime.tools.recording import read_recording

ROOT = Path(__file__).resolve().parents[2]
from helpers import PAPER16_PATH as PAPER16  # noqa: E402 - the shared path
WANTED = ("/world/poses", "/derived/task/2")


def _connect(port: int, proc):
    from websockets.sync.client import connect
    from websockets.typing import Subprotocol
    while proc.poll() is None:
        try:
            return connect(f"ws://127.0.0.1:{port}", subprotocols=[Subprotocol("foxglove.sdk.v1")],
                           open_timeout=2)
        except OSError:
            time.sleep(0.1)
    pytest.fail(f"swarm up ended before the Foxglove server listened: {proc.stderr.read()}")


@pytest.mark.ci  # a live run of its own: the ci tier
def test_a_foxglove_client_gets_the_recorded_channels_and_messages_live(tmp_path):
    port, out = free_port(), tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "swarm_runtime.cli", "up", PAPER16,
                             "--horizon", "1", "--foxglove", str(port), "--out", str(out),
                             "--quiet"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            text=True, cwd=ROOT)
    advertised, subscribed, got = {}, {}, {topic: [] for topic in WANTED}
    try:
        ws = _connect(port, proc)
        with ws:
            deadline = time.monotonic() + 60
            while time.monotonic() < deadline and min(len(v) for v in got.values()) < 20:
                frame = ws.recv(timeout=30)
                if isinstance(frame, str):
                    op = json.loads(frame)
                    for c in op.get("channels", []) if op["op"] == "advertise" else []:
                        advertised[c["topic"]] = c
                        if c["topic"] in WANTED:
                            sid = len(subscribed) + 1
                            subscribed[sid] = c["topic"]
                            ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                                {"id": sid, "channelId": c["id"]}]}))
                else:  # opcode 1: message data, subscription id, log time, payload
                    opcode, sid, log_time = struct.unpack_from("<BIQ", frame)
                    assert opcode == 1
                    got[subscribed[sid]].append((log_time, bytes(frame[13:])))
        assert proc.wait(timeout=120) in (0, 1)  # a 1 s horizon reaches no task window
    finally:
        if proc.poll() is None:
            proc.kill()
    poses = advertised["/world/poses"]
    assert poses["schemaName"] == "foxglove.PosesInFrame" and poses["encoding"] == "protobuf"
    assert poses["schemaEncoding"] == "protobuf"
    assert advertised["/world/scene"]["schemaName"] == "foxglove.SceneUpdate"
    assert advertised["/tf"]["schemaName"] == "foxglove.FrameTransforms"
    assert advertised["/derived/task/2"]["schemaName"] == "swarm.TaskFunnel"
    assert advertised["/derived/task/2"]["encoding"] == "json"
    assert {f"/world/obs/{i}" for i in range(1, 17)} <= set(advertised)
    assert all(len(v) >= 20 for v in got.values())
    # Live is what is recorded: the same message at the same (wall-clock) time, which the
    # reader gives back as simulation time.
    rec = read_recording(out / "recording.mcap")
    start = int(rec.metadata["start"]["unix_ns"])
    recorded = {(topic, t): m for topic, t, m in rec.messages}
    for log_time, data in got["/derived/task/2"]:
        assert recorded[("/derived/task/2", log_time - start)] == json.loads(data)
    for log_time, data in got["/world/poses"]:
        message = recorded[("/world/poses", log_time - start)]
        assert message.SerializeToString() == data
        assert message.timestamp.ToNanoseconds() == log_time


def test_foxglove_needs_the_recorder_and_a_free_port():
    def up(*flags):
        return subprocess.run([sys.executable, "-m", "swarm_runtime.cli", "up", PAPER16, *flags],
                              capture_output=True, text=True, cwd=ROOT, timeout=60)
    done = up("--foxglove", "--no-record")
    assert done.returncode == 2 and "drop --no-record" in done.stderr
    done = up("--foxglove", "70000")
    assert done.returncode == 2 and "--foxglove: expected a port in 1..65535" in done.stderr
    assert "Traceback" not in done.stderr
