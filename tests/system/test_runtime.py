"""The distributed runtime: real processes on loopback, against the in-process reference."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from helpers import running_swarm
from swarm_runtime.core.verdict import Verdict

ROOT = Path(__file__).resolve().parents[2]
from helpers import PAPER16_PATH as PAPER16  # noqa: E402 - the shared path


def test_distributed_case_study_holds(distributed, paper):
    launch, _ = distributed
    v = launch.verdict
    assert v is not None and v.ok and v.stop_reason == "horizon"
    # 0 on a certified design, 4 on one that is not (the case study's is on a caveat)
    assert launch.world_status == v.exit_status == (0 if v.certified else 4), launch.message
    s = paper[1].scenario  # at the tick the design runs (it lowers the file's)
    assert v.ticks == round(s.horizon / s.tick)
    assert v.counters["deadline_misses"] == 0 and v.counters["rejected"] == 0
    assert all(t.satisfied for t in v.tasks)
    assert all(code == 0 for code in launch.agent_status.values()), launch.agent_status


def test_distributed_run_equals_the_reference_bit_for_bit(distributed, reference):
    """The backbone: same scenario and seed, same world state and estimates, every tick.

    Bit-equal, not merely close: every agent process runs the same functions on the
    same float64 inputs in the same order (the wire carries float64 exactly, sums run
    in a fixed order), so nothing differs.
    """
    _, arrays = distributed
    assert np.array_equal(arrays["times"], reference.times)
    assert np.array_equal(arrays["X"], reference.X)
    assert np.array_equal(arrays["X_hat"], reference.X_hat)
    assert np.array_equal(arrays["xi"], reference.xi)
    assert np.array_equal(arrays["U"], reference.U)
    assert [tuple(p) for p in arrays["pairs"]] == reference.pairs


def test_agents_hear_only_their_neighbours_and_the_world(distributed, paper):
    s, _ = paper
    launch, _ = distributed
    comm = s.comm_graph()
    assert launch.verdict is not None and launch.verdict.distributed is not None
    heard = launch.verdict.distributed.received_by
    assert set(heard) == set(s.agent_ids)
    K = launch.verdict.ticks
    for agent, senders in heard.items():
        allowed = set(comm.neighbors(agent)) | {0}
        assert set(senders) <= allowed, f"agent {agent} heard from {set(senders) - allowed}"
        # Every neighbour's message of every tick arrived, and the world's K+1 plus its Stop.
        assert set(senders) == allowed
        assert senders[0] == K + 2
        assert all(n == K + 1 for j, n in senders.items() if j != 0)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie is not alive
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split()[2] != "Z"
    except FileNotFoundError:
        return False


def test_a_killed_agent_ends_the_run_with_a_clear_message_under_abort(tmp_path):
    out = tmp_path / "run"
    with running_swarm(PAPER16, out, "--json", "--on-loss", "abort", until_tick=50) as proc:
        pids = json.loads((out / "pids.json").read_text())
        # The clock is read before the kill: the world can see a SIGKILLed token end
        # (2-4 ms) before this process is scheduled again after os.kill.
        killed_at, killed_wall = time.monotonic(), time.time()
        os.kill(pids["agent-7"], signal.SIGKILL)
        stdout, _ = proc.communicate(timeout=30)
        took = time.monotonic() - killed_at
    assert proc.returncode == 3  # cut short: not a verdict on the whole run
    v = json.loads(stdout)
    assert not v["ok"]
    assert v["supervisor"]["died"].get("agent-7") == -signal.SIGKILL
    assert "agent-7 killed by SIGKILL" in v["supervisor"]["message"]
    assert "agent(s) [7] lost at tick" in v["stop_reason"]
    assert "liveliness lost" in v["stop_reason"] and "decision: abort" in v["stop_reason"]
    (decision,) = v["counters"]["decisions"]
    assert decision["decision"] == "abort" and decision["missing"] == [7]
    detected = decision["wall_time"] - killed_wall
    assert 0 <= detected < 1.0, f"the world took {detected:.2f} s to see the kill"
    assert took < 10, f"took {took:.1f} s to end"
    assert not any(_alive(pid) for pid in pids.values()), "a process was left behind"


def test_the_maths_imports_no_transport():
    code = ("import sys; import swarm_runtime.core.sim, swarm_runtime.core.design, "
            "swarm_runtime.core.laws, swarm_runtime.core.node, swarm_runtime.core.physics, "
            "swarm_runtime.core.wire.protocol, swarm_runtime.core.stl, swarm_runtime.core.graph, "
            "swarm_runtime.cli; "
            "bad = [m for m in ('zenoh', 'mcap', 'rerun') if m in sys.modules]; "
            "assert not bad, bad")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT)


def test_a_reader_that_goes_away_stops_nothing(tmp_path):
    """`swarm up ... 2>&1 | head -1`: the run goes on to its horizon, and the world's log
    holds what it printed."""
    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "swarm_runtime.cli", "up", PAPER16,
                             "--out", str(out), "--horizon", "0.5"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, cwd=ROOT)
    try:
        # the first line: what the run can show (its design is not certified), or the launch
        assert proc.stdout.readline().startswith((b"design: ", b"swarm up: "))
        proc.stdout.close()  # head -1 has what it wanted
        proc.wait(timeout=180)
    finally:
        if proc.poll() is None:
            proc.kill()
    verdict = Verdict.from_json(json.loads((out / "verdict.json").read_text()))
    assert verdict.stop_reason == "horizon"
    assert verdict.ticks == round(0.5 / verdict.timing.tick)
    assert "all 16 agents ready" in (out / "world.log").read_text()


def test_a_flood_of_dropped_messages_is_logged_in_a_few_lines(monkeypatch):
    from swarm_runtime.runtime import transport
    now = [0.0]
    monkeypatch.setattr(transport.time, "monotonic", lambda: now[0])
    lines = []
    log = transport.ThrottledLog(lines.append, interval=5.0, burst=5)
    for second in range(60):           # 1000 rogue messages a second for a minute
        now[0] = float(second)
        for n in range(1000):
            log(f"dropped message {second}.{n}")
    log.flush()
    assert len(lines) == 12 * 5 + 12  # per 5 s: 5 lines, then one count
    counts = [int(line.split()[2]) for line in lines if line.startswith("... and")]
    assert sum(counts) + 12 * 5 == 60_000  # every message is either shown or counted


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_to_swarm_up_stops_the_run_cleanly_and_is_named(tmp_path, sig):
    """The supervisor passes it on to the world (SIGINT: a Ctrl-C), which ends its tick and
    writes its verdict, naming the signal; the recorder closes its file with its summary;
    no process is left."""
    out = tmp_path / "run"
    with running_swarm(PAPER16, out, "--json", until_tick=100) as proc:
        proc.send_signal(sig)
        stdout, stderr = proc.communicate(timeout=60)
    pids = json.loads((out / "pids.json").read_text())
    v = json.loads(stdout)
    stopped = f"stopped early by {signal.Signals(sig).name}"
    assert proc.returncode == 3 and v["stop_reason"] == stopped
    assert v["counters"]["ticks"] >= 100 and not v["ok"]
    assert v["supervisor"]["message"].startswith("interrupted; run cut short")
    assert "Traceback" not in stderr
    assert not any(_alive(p) for p in pids.values()), "a process was left behind"
    from swarm_runtime.tools.analysis.replay import analyze
    report = analyze(out / "recording.mcap")
    assert report.complete and report.stop_reason == stopped


def test_a_second_ctrl_c_stops_at_once_without_a_traceback(tmp_path):
    out = tmp_path / "run"
    with running_swarm(PAPER16, out, until_tick=50) as proc:
        proc.send_signal(signal.SIGINT)
        # The second one lands while the first one's stop is under way (the recorder
        # alone drains for tools.recorder.DRAIN_QUIET after the world's Stop).
        for line in proc.stderr:
            if line.startswith("swarm up: stopping"):
                break
        proc.send_signal(signal.SIGINT)
        _, stderr = proc.communicate(timeout=30)
    pids = json.loads((out / "pids.json").read_text())
    assert proc.returncode == 130 and "swarm up: interrupted" in stderr
    assert "Traceback" not in stderr
    assert not any(_alive(p) for p in pids.values()), "a process was left behind"
