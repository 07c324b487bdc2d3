"""64 robots start and run as 65 processes on two cores: every agent reports ready (the
supervisor waits on progress, not on a fixed limit), the run reaches its horizon with no
missed deadline, and it is the in-process reference, bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

from swarm_runtime.core import design as designs
from swarm_runtime.core import scenario, sim
from swarm_runtime.runtime import launcher

from conftest import ROOT  # noqa: E402 - the shared paths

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
