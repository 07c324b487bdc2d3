"""The edges of a run, as a user meets them: a disk too small for the results, a disk that
fills mid-run, a read-only or mistaken ``--out``, a live view that cannot be reached with
``--viewer-optional``, a tool (analyze, export, replay) whose output fills the disk; and
the size estimates those checks rest on, against real files.

Each ends with its documented status and a message that names the path and what was kept,
never a traceback, and leaves no process and no reservation behind. (A recorder that dies
at its start, a dead viewer URL: tests/tools/test_viewers.py; a foreign liveliness token:
tests/system/test_process_faults.py; absurd ticks: tests/core/test_scenario.py.)
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from swarm_runtime.core.scenarios import scenario
from swarm_runtime.core import sim
from swarm_runtime.runtime import design_file
from swarm_runtime.runtime.results import results_size, write_results
from swarm_runtime.tools.recording import read_recording, recording_size

from helpers import PAPER16_PATH as PAPER16  # noqa: E402 - the shared paths
from helpers import RING4_PATH as RING4  # noqa: E402
from helpers import remount_read_only, tmpfs  # noqa: E402

pytestmark = pytest.mark.ci  # each runs a swarm, or refuses one, as a user would

ROOT = Path(__file__).resolve().parents[2]
SWARM = str(Path(sys.executable).parent / "swarm")


def swarm(*argv, timeout=300):
    return subprocess.run([SWARM, *argv], capture_output=True, text=True, timeout=timeout,
                          cwd=ROOT)


def last_word(done) -> str:
    return done.stderr.strip().splitlines()[-1]


def no_traceback_anywhere(done, out: Path) -> None:
    assert "Traceback" not in done.stderr + done.stdout
    for log in out.glob("*.log"):
        assert "Traceback" not in log.read_text(errors="replace"), log.name


def no_process_left(out: Path) -> None:
    pids = json.loads((out / "pids.json").read_text())
    alive = [name for name, pid in pids.items() if name != "restarted"
             and Path(f"/proc/{pid}").exists()
             and "zombie" not in Path(f"/proc/{pid}/status").read_text().lower()]
    assert alive == []


@pytest.fixture(scope="module")
def ring4_run(tmp_path_factory) -> Path:
    """A whole run of the 4-robot ring: its directory, recording included."""
    out = tmp_path_factory.mktemp("ring4") / "run"
    done = swarm("up", RING4, "--out", str(out), "--quiet")
    assert done.returncode == 0, done.stderr
    return out


def test_a_disk_too_small_for_the_results_is_refused_before_any_process(tmp_path):
    """2 MiB for the case study, whose verdict and arrays take up to 3.8 MB: refused at
    once (exit 2), with what is needed and what is free, and nothing started."""
    with tmpfs(tmp_path / "disk", "2m") as disk:
        out = disk / "run"
        done = swarm("up", PAPER16, "--out", str(out))
        assert done.returncode == 2, done.stderr
        assert last_word(done).startswith(f"swarm up: error: --out {out}: 2.")
        assert "MB free, and the run's verdict and arrays need" in last_word(done)
        assert "Traceback" not in done.stderr
        assert not out.exists()  # refused before the run's directory is made


def test_a_disk_that_fills_mid_run_keeps_the_verdict_and_says_what_was_recorded(tmp_path):
    """700 KiB for the 4-robot ring: its results (kept from tick 0) fit, its 0.53 MB
    recording does not. swarm up warns before tick 0; the recorder stops where the disk
    ends, says so, and the run goes on to its horizon unrecorded; the verdict is whole;
    the exit status is 3 (the recording lost data) and the last word names the file, the
    error and the tick the recording is readable to, which the reader confirms."""
    with tmpfs(tmp_path / "disk", "700k") as disk:
        out = disk / "run"
        done = swarm("up", RING4, "--out", str(out))
        assert done.returncode == 3, done.stderr
        no_traceback_anywhere(done, out)
        assert "swarm up: warning: --out" in done.stderr and "it will break off near" in \
            done.stderr
        word = last_word(done)
        assert word.startswith("swarm up: run completed to the horizon: every task and bound "
                               "held; the recorder could not write ")
        assert f"{out / 'recording.mcap'}: No space left on device" in word
        tick = int(word.split("readable up to tick ")[1].split()[0])
        verdict = json.loads((out / "verdict.json").read_text())
        assert verdict["ok"] and verdict["stop_reason"] == "horizon"
        with np.load(out / "result.npz") as arrays:
            assert arrays["X"].shape[0] == 201
        recording = read_recording(out / "recording.mcap")
        assert not recording.complete
        last = max(t for topic, t, _ in recording.messages if topic == "/world/poses")
        assert last == pytest.approx(tick * 0.01 * 1e9, abs=1e3)
        assert 0 < tick < 200
        assert [p.name for p in out.glob(".*")] == []  # no reservation left
        no_process_left(out)


def test_a_read_only_out_is_refused_before_any_process(tmp_path):
    with tmpfs(tmp_path / "disk", "1m") as disk:
        remount_read_only(disk)
        done = swarm("up", RING4, "--out", str(disk / "run"))
        assert done.returncode == 2
        assert last_word(done) == (f"swarm up: error: --out {disk / 'run'}: cannot write there "
                                   "(Read-only file system)")


def test_an_out_that_is_a_file_is_refused(tmp_path):
    (tmp_path / "run").write_text("mine")
    done = swarm("up", RING4, "--out", str(tmp_path / "run"))
    assert done.returncode == 2
    assert last_word(done) == f"swarm up: error: --out {tmp_path / 'run'}: is a file, not a " \
        "directory"
    assert (tmp_path / "run").read_text() == "mine"


def test_the_results_estimate_bounds_what_the_world_writes(tmp_path):
    """results_size (the space the world keeps) is at least what write_results writes, on
    the ring and the case study."""
    for path in (RING4, PAPER16):
        d = design_file.design_for(scenario.load(path), None)
        result = sim.run_lockstep(d)
        out = tmp_path / Path(path).stem
        assert write_results(out, sim.verdict(result, d), result, print)
        written = sum(p.stat().st_size for p in out.iterdir())
        assert written <= results_size(d), (path, written, results_size(d))

def test_the_recording_estimate_is_within_a_quarter_above_a_real_recording(ring4_run):
    d = design_file.design_for(scenario.load(RING4), None)
    real = (ring4_run / "recording.mcap").stat().st_size
    assert real <= recording_size(d) <= 1.25 * real, (real, recording_size(d))


@pytest.mark.parametrize("command", [
    ["analyze", "{recording}", "--out", "{disk}/figures"],
    ["export", "{recording}", "--ros2", "{disk}/bag.mcap"],
    ["replay", "{recording}", "--save", "{disk}/run.rrd"],
])
def test_a_tool_whose_output_fills_the_disk_names_it_and_exits_3(ring4_run, tmp_path, command):
    """The figures, a ROS 2 bag and a Rerun file of the ring's recording, each over 64 KiB,
    written to a 64 KiB disk: a line that names the error and the output, exit status 3
    (data lost), no traceback."""
    with tmpfs(tmp_path / "disk", "64k") as disk:
        argv = [a.format(recording=ring4_run / "recording.mcap", disk=disk) for a in command]
        done = swarm(*argv)
        assert done.returncode == 3, done.stderr
        assert "Traceback" not in done.stderr
        word = next(line for line in done.stderr.splitlines()
                    if line.startswith(f"swarm {command[0]}: error: "))
        assert argv[3] in word and "what was written is incomplete" in word
        assert "No space left on device" in word or "0.00 MB free there" in word


def test_an_agent_that_dies_at_its_start_ends_the_run_at_once(tmp_path):
    """Agent 3 given an id the scenario does not have: it exits at its start (status 2),
    and the supervisor stops the world, whose start barrier would wait 300 s for it, with
    a last word that names the agent and its error and says that nothing ran."""
    from swarm_runtime.runtime import launcher
    from swarm_runtime.runtime.transport import free_port
    out, port, run = tmp_path / "run", free_port(), "run-chaos"
    out.mkdir()
    ids = scenario.load(RING4).agent_ids
    design = launcher._design_once(RING4, None, out, progress=False)
    commands = launcher.process_commands(RING4, ids, run, port, out, 10.0, design=design,
                                         world_flags=["--barrier", "300"])
    commands["agent-3"][commands["agent-3"].index("--id") + 1] = "99"
    began = time.monotonic()
    launch = launcher.up(RING4, ids, out=out, port=port, run=run, commands=commands,
                         progress=False)
    assert time.monotonic() - began < 60  # not the barrier's 300 s
    assert launch.agent_failure.startswith("agent-3 ended at its start (exit status 2: agent 99: "
                                           "error: --id 99: ")
    assert "99" in launch.agent_failure
    assert not launch.ran and launch.cut_short
    assert launch.message.startswith(launch.agent_failure + ", so the run was stopped "
                                     "before tick 0: nothing ran")
    assert "processes that died: agent-3" not in launch.message


def dead_rerun_url() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"rerun+http://127.0.0.1:{s.getsockname()[1]}/proxy"


def test_an_unreachable_viewer_is_a_warning_with_viewer_optional(tmp_path):
    url = dead_rerun_url()
    done = swarm("up", RING4, "--out", str(tmp_path / "run"), "--rerun-connect", url,
                 "--viewer-optional")
    assert done.returncode == 0, done.stderr
    assert (f"swarm up: warning: no live Rerun view (no Rerun viewer at {url}: nothing "
            "answered") in done.stderr
    assert "the run goes on without it (--viewer-optional)" in done.stderr
    command = read_recording(tmp_path / "run" / "recording.mcap").metadata["start"]["command"]
    assert command.startswith("swarm record ") and "rerun" not in command  # not told


def test_a_busy_foxglove_port_is_a_warning_with_viewer_optional_and_an_error_without(tmp_path):
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = str(taken.getsockname()[1])
        refused = swarm("up", RING4, "--out", str(tmp_path / "a"), "--foxglove", port)
        assert refused.returncode == 2 and "Traceback" not in refused.stderr
        assert last_word(refused) == (f"swarm up: error: --foxglove: port {port} on 127.0.0.1 "
                                      "is not free (Address already in use): the recorder "
                                      "serves Foxglove there")
        assert not (tmp_path / "a").exists()  # refused before the directory is made
        done = swarm("up", RING4, "--out", str(tmp_path / "b"), "--foxglove", port,
                     "--viewer-optional")
    assert done.returncode == 0, done.stderr
    assert f"swarm up: warning: no live Foxglove view (--foxglove: port {port}" in done.stderr
    assert "serving the run to Foxglove" not in (tmp_path / "b" / "recorder.log").read_text()
    assert os.path.getsize(tmp_path / "b" / "recording.mcap") > 0
