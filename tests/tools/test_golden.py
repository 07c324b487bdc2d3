"""The golden run (tests/data/golden/, made by its make.py: four robots on a ring for 2 s,
tests/data/ring4.toml, run as processes with the recorder by an earlier version), read
without a live swarm by today's reader and analysis, against the verdict.json and the
analysis.json that run wrote.
"""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from swarm_runtime.core.scenarios import scenario
from swarm_runtime.tools.analysis.replay import analyze
from swarm_runtime.tools.recording import RecordingError, read_recording

RING4 = Path(__file__).resolve().parents[1] / "data" / "ring4.toml"


@pytest.fixture(scope="module")
def golden(golden):
    """(the recording, read; the run's verdict; the recording's path)"""
    return golden.recording, golden.verdict, golden.path


def test_the_golden_recording_describes_its_run(golden):
    rec, verdict, _ = golden
    s = scenario.loads(rec.metadata["scenario"]["toml"])
    assert s.name == "ring-4-golden" and s.agent_ids == scenario.load(RING4).agent_ids
    counts = Counter(topic for topic, _, _ in rec.messages)
    K1 = verdict.ticks + 1
    for i in s.agent_ids:
        assert counts[f"/world/obs/{i}"] == K1 and counts[f"/agent/{i}/nbr"] == K1
    assert counts["/world/poses"] == K1
    assert K1 * len(s.agent_ids) == verdict.counters["messages_sent"]


def test_the_analysis_of_the_golden_recording_agrees_with_its_verdict(golden, tmp_path):
    _, verdict, path = golden
    report = analyze(path, out=tmp_path)
    assert report.complete and report.ok == verdict.ok
    assert report.ticks_recorded == verdict.ticks + 1
    assert [t.agent for t in report.tasks] == [t.agent for t in verdict.tasks]
    for mine, run in zip(report.tasks, verdict.tasks):
        assert mine.satisfied == run.satisfied
        # The run also checked every substep; the recording has the ticks.
        assert mine.least_robustness >= run.least_robustness - 1e-9
        assert mine.least_robustness - run.least_robustness < 0.05 * abs(run.least_robustness)
    by_pair = {(e.estimator, e.target): e for e in report.estimates}
    for e in verdict.estimates:
        assert by_pair[(e.estimator, e.target)].max_error_over_delta == \
            pytest.approx(e.max_error_over_delta, rel=1e-12)


def test_today_s_analysis_of_the_golden_recording_is_the_one_its_version_wrote(golden,
                                                                             monkeypatch):
    """analysis.json as the version that recorded the run wrote it (make.py): today's
    reader and analysis give the same report of the same file, field for field (the
    figures aside: make.py drew them, the analysis without ``out`` draws none)."""
    from helpers import GOLDEN
    from swarm_runtime.core import jsonio
    _, _, path = golden
    then = json.loads((GOLDEN / "analysis.json").read_text())
    monkeypatch.chdir(GOLDEN.parents[2])  # the recording named as make.py names it
    now = json.loads(jsonio.dumps(analyze(path.relative_to(GOLDEN.parents[2])).to_json()))
    assert len(then.pop("figures")) == 5 and now.pop("figures") == []
    assert now == then


def test_a_cut_golden_recording_is_read_up_to_the_cut(golden, tmp_path):
    whole, _, path = golden
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    rec = read_recording(cut)
    assert 0 < len(rec.messages) < len(whole.messages)
    assert rec.messages == whole.messages[: len(rec.messages)]
    cut.write_bytes(data[:40])
    with pytest.raises(RecordingError):
        read_recording(cut)


def test_the_analysis_file_is_the_typed_analysis_and_the_docs_name_every_field(golden, tmp_path):
    """analysis.json is ``Analysis.to_json()``, key for key, and docs/recordings.md has a
    row for every field it holds."""
    import re

    from swarm_runtime.core import jsonio
    _, _, path = golden
    report = analyze(path, out=tmp_path)
    written = json.loads((tmp_path / "analysis.json").read_text())
    assert written == json.loads(jsonio.dumps(report.to_json()))
    assert written["ok"] == report.ok and len(written["figures"]) == len(report.figures) == 5
    doc = (Path(__file__).resolve().parents[2] / "docs" / "recordings.md").read_text()
    section = doc[doc.index("## The analysis (analysis.json)"):]
    documented = {name.removesuffix("[]")
                  for row in re.findall(r"^\| (`[^|]+) \|", section, flags=re.M)
                  for name in re.findall(r"`([^`]+)`", row)}

    def names(obj, prefix=""):
        """Every field's path, a list of records by its records' fields (a[].b)."""
        out = set()
        for key, value in obj.items():
            if isinstance(value, list) and value and isinstance(value[0], dict):
                out |= names(value[0], f"{prefix}{key}[].")
            else:
                out.add(prefix + key)
        return out

    def is_documented(name):  # an empty list of records: documented by its records' fields
        return name in documented or any(d.startswith(name + "[].") for d in documented)
    found = names(written)
    assert {"tasks[].least_robustness", "estimates[].used_by", "links[].from"} <= found
    assert all(map(is_documented, found)), sorted(n for n in found if not is_documented(n))


def test_a_byte_changed_in_a_finished_recording_is_damage_not_a_new_verdict(golden, tmp_path):
    """One byte inside one compressed chunk changed: still valid MCAP framing. The chunk's
    CRC (or its decompression) catches it: complete false, 'damaged', not ok."""
    from mcap.reader import make_reader
    _, _, path = golden
    with open(path, "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    middle = chunks[len(chunks) // 2]
    data = bytearray(path.read_bytes())
    at = middle.chunk_start_offset + middle.chunk_length // 2
    data[at] ^= 0x10
    bad = tmp_path / "one-byte.mcap"
    bad.write_bytes(bytes(data))
    report = analyze(bad, out=tmp_path / "report")
    assert not report.complete and not report.ok
    # The chunk either decompresses to bytes whose CRC differs, or does not decompress.
    assert "damaged" in report.end_note
    assert "CRC" in report.end_note or "does not decompress" in report.end_note
    assert "The recording is damaged" in (tmp_path / "report" / "report.md").read_text()
    assert analyze(path).complete  # the original checks out


def test_corrupted_recordings_never_raise_anything_but_a_recording_error(golden, tmp_path):
    _, _, path = golden
    data = bytearray(path.read_bytes())  # metadata, channels, ticks, summary
    rng = np.random.default_rng(4)
    for n in range(25):
        corrupt = bytearray(data)
        for offset in rng.integers(0, len(corrupt), size=int(rng.integers(1, 8))):
            corrupt[offset] ^= 1 << int(rng.integers(0, 8))
        if n % 5 == 0:  # a record length made huge: must not allocate it
            at = int(rng.integers(16, 2000))
            corrupt[at: at + 8] = (2**62).to_bytes(8, "little")
        bad = tmp_path / f"corrupt-{n}.mcap"
        bad.write_bytes(bytes(corrupt))
        try:
            report = analyze(bad)
        except RecordingError:
            pass
        else:
            assert isinstance(report.ticks_recorded, int)


def test_the_world_s_arrays_and_the_recording_tell_one_run(golden):
    """result.npz (the world's arrays) and the recording (the recorder's, from the
    messages) of the golden run: at each tick, every robot where its Observation put it,
    at the tick's time."""
    from helpers import GOLDEN
    rec, verdict, _ = golden
    with np.load(GOLDEN / "result.npz") as arrays:
        times, X, ids = arrays["times"], arrays["X"], [int(i) for i in arrays["ids"]]
    assert len(times) == verdict.ticks + 1 == X.shape[0] and X.shape[1] == len(ids) == 4
    seen = 0
    for _, _, m in rec.messages:
        if isinstance(m, dict) and m.get("type") == "Observation":
            k = m["tick"]
            assert m["t"] == pytest.approx(times[k], abs=1e-12)
            np.testing.assert_array_equal(m["own"], X[k, ids.index(m["agent"])])
            seen += 1
    assert seen == X.shape[0] * X.shape[1]
