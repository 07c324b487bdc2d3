"""Finding a run by its id (run.json), ``swarm status``, and ``swarm fault --run ID`` with
no port given."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import pytest

from helpers import PAPER16
from helpers import running_swarm

from swarm_runtime import cli
from swarm_runtime.cli.run_file import locate, read_run_file
from swarm_runtime.cli.status import faults_in_force, id_ranges
from swarm_runtime.core.errors import SwarmError
from swarm_runtime.core.faults import Fault, fault_to_json
from swarm_runtime.core.wire.protocol import FaultEvent, Observation
from swarm_runtime.runtime import transport

DEFAULT = "tcp/127.0.0.1:7447"


def _run_json(folder: Path, run: str, endpoint: str, secure: str | None = None) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "run.json"
    path.write_text(json.dumps({"run": run, "endpoint": endpoint, "secure": secure}))
    return path


# --- finding a run ---------------------------------------------------------------------

def test_a_run_is_found_by_its_id_in_the_runs_folder_and_connect_still_wins(tmp_path):
    path = _run_json(tmp_path / "run-1", "run-1", "tcp/127.0.0.1:40001")
    found = locate("run-1", tmp_path, None, None, DEFAULT)
    assert (found.endpoint, found.run_file, found.known) == ("tcp/127.0.0.1:40001", path, True)
    given = locate("run-1", tmp_path, "tcp/10.0.0.2:7447", None, DEFAULT)
    assert given.endpoint == "tcp/10.0.0.2:7447" and given.run_file == path


def test_a_folder_given_to_swarm_up_out_is_found_too_but_only_for_its_own_run(tmp_path):
    path = _run_json(tmp_path, "run-2", "tcp/127.0.0.1:40002")
    assert locate("run-2", tmp_path, None, None, DEFAULT).run_file == path
    other = locate("run-3", tmp_path, None, None, DEFAULT)
    assert (other.run_file, other.endpoint, other.known) == (None, DEFAULT, False)
    assert other.searched == (tmp_path / "run-3" / "run.json", tmp_path / "run.json")


def test_a_secure_run_file_gives_its_certificates_unless_secure_is_given(tmp_path):
    _run_json(tmp_path / "s", "s", "tls/127.0.0.1:40003", secure="/certs/of/the/run")
    assert locate("s", tmp_path, None, None, DEFAULT).secure == "/certs/of/the/run"
    assert locate("s", tmp_path, None, "mine", DEFAULT).secure == "mine"


def test_a_run_file_that_is_not_what_swarm_up_writes_is_an_error_naming_it(tmp_path):
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "run.json").write_text('{"run": "bad", "endpoint": 7447}')
    with pytest.raises(SwarmError, match=r"bad/run.json: expected \{\"run\""):
        read_run_file(tmp_path / "bad" / "run.json", "bad")
    (tmp_path / "bad" / "run.json").write_text("{")
    with pytest.raises(SwarmError, match="not JSON"):
        read_run_file(tmp_path / "bad" / "run.json", "bad")


@pytest.fixture
def nobody_on_the_default_port(monkeypatch):
    """The embedded default moved to a port nobody listens on, whatever else runs here."""
    monkeypatch.setattr(transport, "DEFAULT_PORT", transport.free_port())


@pytest.mark.parametrize("command", [["status"],
                                     ["fault", "drop", "--source", "5", "--target", "9",
                                      "--duration", "1"]])
def test_an_unknown_run_id_names_the_folders_searched_and_exits_2(
        command, tmp_path, capsys, nobody_on_the_default_port):
    started = time.monotonic()
    code = cli.main([*command, "--run", "run-nosuch", "--runs", str(tmp_path), "--wait", "1"])
    err = capsys.readouterr().err
    assert code == 2, err
    assert f"unknown run 'run-nosuch': no {tmp_path}/run-nosuch/run.json or {tmp_path}/run.json" \
        in err and "Traceback" not in err
    assert time.monotonic() - started < 5  # nothing listens: no session waits for a world


def test_status_of_a_known_run_whose_world_is_gone_exits_3_and_points_at_its_verdict(
        tmp_path, capsys):
    folder = tmp_path / "run-done"
    _run_json(folder, "run-done", f"tcp/127.0.0.1:{transport.free_port()}")
    (folder / "verdict.json").write_text("{}")
    assert cli.main(["status", "--run", "run-done", "--runs", str(tmp_path), "--wait", "1"]) == 3
    err = capsys.readouterr().err
    assert "run 'run-done' is not running" in err and f"{folder}/verdict.json" in err


# --- what status reports ---------------------------------------------------------------

def test_faults_in_force_replays_starts_and_heals_in_tick_order_without_repeats():
    a, b = '{"a": 1}', '{"b": 2}'
    events = [(40, "heal", a), (10, "start", a), (10, "start", a),  # the recording and the bus
              (40, "start", b), (60, "heal", b)]
    assert faults_in_force(events[:3]) == []
    assert faults_in_force(events[:4]) == [(40, b)]
    assert faults_in_force(events[1:2] + events[3:4]) == [(10, a), (40, b)]
    assert faults_in_force(events) == []
    # At one tick a heal comes before a start: a fault sent again as it heals is in force.
    assert faults_in_force([(5, "start", a), (9, "start", a), (9, "heal", a)]) == [(9, a)]


def test_id_ranges():
    assert id_ranges([8, 1, 2, 3, 5, 7]) == "1-3, 5, 7-8"
    assert id_ranges([]) == "none"


def test_the_fault_events_of_a_recording_cut_short_are_read_up_to_the_cut(tmp_path):
    import numpy as np

    from swarm_runtime.tools.recorder import message_json
    from swarm_runtime.tools.recording import RecordingWriter, fault_events, message_schema_name
    fault = Fault("drop", start=0.5, duration=1.0, source=5, target=9)
    path = tmp_path / "recording.mcap"
    w = RecordingWriter(path)
    for k in range(200):
        messages = [Observation(1, k, k * 0.01, np.zeros(2), {})]
        if k in (50, 150):
            messages.append(FaultEvent(k, "start" if k == 50 else "heal", fault.describe(),
                                       fault_to_json(fault)))
        for m in messages:
            topic = "/world/faults" if isinstance(m, FaultEvent) else "/world/obs/1"
            w.write(topic, message_schema_name(m), message_json(m), int(k * 1e7))
        if k % 5 == 4:
            w.flush()
        if k == 99:
            cut = w.file.tell() + 10  # inside the next chunk
    w.close()
    whole = fault_events(path)
    assert [(m["tick"], m["phase"]) for m in whole] == [(50, "start"), (150, "heal")]
    assert whole[0]["record"] == fault_to_json(fault)
    data = path.read_bytes()
    path.write_bytes(data[:cut])  # the recorder still writing, or killed
    assert [(m["tick"], m["phase"]) for m in fault_events(path)] == [(50, "start")]
    assert fault_events(tmp_path / "absent.mcap") == []


# --- on a live run -----------------------------------------------------------------------

def _swarm(cwd: Path, *argv: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "swarm_runtime.cli", *argv],
                          capture_output=True, text=True, cwd=cwd, timeout=60)


@pytest.mark.ci
def test_status_and_fault_find_a_swarm_up_run_by_its_id_alone(tmp_path):
    with running_swarm(PAPER16, None, "--horizon", "3", until_tick=20, pace=0.25,
                       cwd=tmp_path) as proc:
        (run_file,) = tmp_path.glob("runs/*/run.json")  # swarm up's default: runs/<id>
        run = run_file.parent.name
        first = _swarm(tmp_path, "status", "--run", run, "--json")
        assert first.returncode == 0, first.stderr
        before = json.loads(first.stdout)
        assert before["world"] and before["recorder"]
        assert before["agents_alive"] == list(range(1, 17)) and before["agents_down"] == {}
        assert before["tick"] >= 20 and before["ticks_per_s"] > 0 and before["faults"] == []
        sent = _swarm(tmp_path, "fault", "drop", "--run", run, "--source", "5", "--target", "9",
                      "--both", "--duration", "2")
        assert sent.returncode == 0 and "in force from tick" in sent.stdout, sent.stderr
        from_tick = int(sent.stdout.split("in force from tick ")[1].split(":")[0])
        table = _swarm(tmp_path, "status", "--run", run)
        assert table.returncode == 0, table.stderr
        after = _swarm(tmp_path, "status", "--run", run, "--json")
        proc.communicate(timeout=120)
    assert "agents    16 alive: 1-16" in table.stdout
    assert f"from tick {from_tick}: drop on 5<->9" in table.stdout
    now = json.loads(after.stdout)
    assert now["tick"] > before["tick"] and now["run_file"] == f"runs/{run}/run.json"
    assert [f["from_tick"] for f in now["faults"]] == [from_tick]
    ended = _swarm(tmp_path, "status", "--run", run, "--wait", "1")
    assert ended.returncode == 3 and "verdict" in ended.stderr
