"""64 robots start and run as 65 processes on two cores: every agent reports ready (the
supervisor waits on progress, not on a fixed limit), the run reaches its horizon with no
missed deadline, and it is the in-process reference, bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

from swarm_runtime.core import design as designs
from swarm_runtime.core.scenarios import scenario
from swarm_runtime.core import sim
from swarm_runtime.runtime import launcher

from helpers import ROOT  # noqa: E402 - the shared paths

GRID64 = ROOT / "scenarios" / "grid64.toml"  # swarm scenario grid --agents 64
HORIZON = 0.25  # [s]: 50 ticks at the certified 5 ms, enough to cross every start-up path


@pytest.mark.ci
def test_64_robots_start_run_to_their_horizon_and_equal_the_reference(tmp_path):
    s = scenario.load(GRID64, horizon=HORIZON)
    assert len(s.agent_ids) == 64
    d = designs.design(s, verify=False)  # the numbers; its tick is the one the run takes
    launch = launcher.up(str(GRID64), s.agent_ids, out=tmp_path, progress=False,
                         overrides={"horizon": HORIZON}, record=False)
    v = launch.verdict
    assert v is not None and launch.world_status in (0, 1, 4), launch.message
    assert v.stop_reason == "horizon" and v.counters["deadline_misses"] == 0
    assert v.ticks == round(HORIZON / d.scenario.tick)
    assert v.counters["messages_sent"] == (v.ticks + 1) * 64
    assert launch.startup_s is not None and launch.startup_s > 0
    reference = sim.run_lockstep(d)
    assert np.array_equal(np.load(tmp_path / "result.npz")["X"], reference.X)


# --- swarm bench --agents N,N,...: the curve against N ---------------------------------

def test_a_comma_list_of_swarm_sizes_is_read_in_order():
    from swarm_runtime.cli.parser import bench_agent_counts
    assert bench_agent_counts("16,64,128,256") == (16, 64, 128, 256)
    assert bench_agent_counts(" 64 , 16") == (64, 16)
    assert bench_agent_counts("64") == (64,)


@pytest.mark.parametrize("text,says", [
    ("16,x", "--agents 16,x: expected a whole number, got 'x'"),
    ("0", "--agents 0: expected a positive whole number, got '0'"),
    ("16,,64", "--agents 16,,64: expected a whole number, got ''"),
    ("16,1", "--agents 16,1: a swarm needs at least 2 robots, got 1"),
    ("16,64,16", "--agents 16,64,16: 16 is given twice"),
    ("16,-4", "--agents 16,-4: expected a positive whole number, got '-4'"),
])
def test_a_bad_list_of_swarm_sizes_is_named(text, says):
    from swarm_runtime.cli.parser import bench_agent_counts
    from swarm_runtime.core.errors import SwarmError
    with pytest.raises(SwarmError) as caught:
        bench_agent_counts(text)
    assert str(caught.value) == says


def test_a_bad_list_of_swarm_sizes_is_one_line_and_exit_2(capsys):
    from swarm_runtime import cli
    assert cli.main(["bench", "--agents", "16,x"]) == 2  # in this process: nothing starts
    out, err = capsys.readouterr()
    assert out == "" and err.splitlines() == [
        "swarm bench: error: --agents 16,x: expected a whole number, got 'x'"]


@pytest.mark.ci  # two swarms
def test_bench_of_a_list_prints_one_row_per_swarm_and_leaves_no_process(tmp_path):
    """`swarm bench --agents 3,4`: a row per N, in the order given, each run held, and
    nothing of the runs left afterwards; with --json, the same as a list."""
    import json
    import subprocess
    import sys
    argv = [sys.executable, "-m", "swarm_runtime.cli", "bench", "--agents", "4,3",
            "--horizon", "0.2"]
    done = subprocess.run(argv + ["--json"], capture_output=True, text=True, cwd=ROOT,
                          timeout=300)
    assert done.returncode == 0, done.stderr
    rows = json.loads(done.stdout)
    assert [f["agents"] for f in rows] == [4, 3]
    for f in rows:
        # 0.2 s ends before the task windows: held to the horizon, not satisfied.
        assert f["held_to_horizon"] and not f["distributed_ok"]
        assert f["left_behind"] == [] and not f["short_horizon"]
        assert f["distributed_ticks"] == f["ticks"] == round(0.2 / f["tick_s"])
        assert f["design_s"] >= 0 and f["distributed_startup_s"] > 0
        assert set(f["memory"]["peak_rss_mb"]) == {"world"} | {
            f"agent-{i}" for i in range(1, f["agents"] + 1)}
    done = subprocess.run(argv, capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    assert lines[0].split()[:2] == ["N", "ticks"]
    assert [line.split()[0] for line in lines[1:3]] == ["4", "3"]
    assert all(" held to horizon " in line for line in lines[1:3])


def test_the_curves_large_swarms_take_a_horizon_that_falls_as_one_over_n_squared():
    from swarm_runtime.cli.bench import CURVE_FULL_HORIZON_UP_TO, curve_short_horizon
    assert CURVE_FULL_HORIZON_UP_TO == 64
    assert [curve_short_horizon(n) for n in (128, 256, 512)] == [1.0, 0.25, 0.062]
    assert curve_short_horizon(100) == 1.6  # two significant digits
