"""A committed recording, read by today's code: the reader and the analysis without a live
swarm, and a check that recordings made by an earlier version still open.

tests/data/golden4.mcap is a distributed run (``swarm up tests/data/golden4.toml``) of four
robots on a ring for 2 s, with the verdict.json that run wrote beside it. Record it again
only when the recording format or the design of its scenario changes on purpose (the
analysis designs the recorded scenario again), and say so in the commit.
"""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

import pytest

from swarm_runtime import scenario
from swarm_runtime.verdict import Verdict
from tools.analyze import analyze
from tools.recording import RecordingError, read_recording

DATA = Path(__file__).resolve().parent / "data"
GOLDEN = DATA / "golden4.mcap"


@pytest.fixture(scope="module")
def golden():
    verdict = Verdict.from_json(json.loads((DATA / "golden4.verdict.json").read_text()))
    return read_recording(GOLDEN), verdict


def test_the_golden_recording_describes_its_run(golden):
    rec, verdict = golden
    s = scenario.loads(rec.metadata["scenario"]["toml"])
    assert s.name == "golden-4" and s.agent_ids == scenario.load(DATA / "golden4.toml").agent_ids
    counts = Counter(topic for topic, _, _ in rec.messages)
    K1 = verdict.ticks + 1
    for i in s.agent_ids:
        assert counts[f"/world/obs/{i}"] == K1 and counts[f"/agent/{i}/nbr"] == K1
    assert counts["/world/poses"] == K1
    assert K1 * len(s.agent_ids) == verdict.counters["messages_sent"]


def test_the_analysis_of_the_golden_recording_agrees_with_its_verdict(golden, tmp_path):
    _, verdict = golden
    report = analyze(GOLDEN, out=tmp_path)
    assert report["complete"] and report["ok"] == verdict.ok
    assert report["ticks_recorded"] == verdict.ticks + 1
    assert [t["agent"] for t in report["tasks"]] == [t.agent for t in verdict.tasks]
    for mine, run in zip(report["tasks"], verdict.tasks):
        assert mine["satisfied"] == run.satisfied
        # The run also checked every substep; the recording has the ticks.
        assert mine["least_robustness"] >= run.least_robustness - 1e-9
        assert mine["least_robustness"] - run.least_robustness < 0.05 * abs(run.least_robustness)
    by_pair = {(e["estimator"], e["target"]): e for e in report["estimates"]}
    for e in verdict.estimates:
        assert by_pair[(e.estimator, e.target)]["max_error_over_delta"] == \
            pytest.approx(e.max_error_over_delta, rel=1e-12)


def test_a_cut_golden_recording_is_read_up_to_the_cut(tmp_path):
    data = GOLDEN.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    rec = read_recording(cut)
    whole = read_recording(GOLDEN)
    assert 0 < len(rec.messages) < len(whole.messages)
    assert rec.messages == whole.messages[: len(rec.messages)]
    cut.write_bytes(data[:40])
    with pytest.raises(RecordingError):
        read_recording(cut)
