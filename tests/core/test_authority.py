"""The input-authority check (beyond the paper): with an actuator bound u_max, the design
shows, for a task that moves its owner alone toward a goal region, that the saturated law
lifts rho as fast as the funnel's lower edge rises against the worst drift; for any other
task it says that it does not show it."""

from __future__ import annotations

import re

import numpy as np
import pytest

from swarm_runtime.core import design as designs
from swarm_runtime.core.scenarios import scenario
from swarm_runtime.core import sim

from helpers import ROOT

THREE = """
[scenario]
name = "authority"
k = 2
horizon = 5.0
seed = 1
u_max = {u_max}

[disturbance]
amplitude = 1.5

[graph]
edges = [[1, 2], [2, 3]]

[[tasks]]
agent = 1
formula = "G[3, 5](|p1 - [3, 0]|^2 <= 2)"

[[tasks]]
agent = 2
formula = "G[3, 5](|p2 - p3|^2 <= 4)"

[[tasks]]
agent = 3
formula = "G[3, 5](|p3 - [0, 4]|^2 <= 2)"

[[agents]]
id = 1
x0 = [0, 0, 0]
[[agents]]
id = 2
x0 = [1, 1, 0]
[[agents]]
id = 3
x0 = [0, 2, 0]
"""


def _authority(d):
    return {c.subject: c for c in d.checks if c.condition == designs.AUTHORITY}


def _needed(check) -> float:
    found = re.search(r"holds for u_max >= ([0-9.e+-]+)", check.detail)
    assert found, check.detail
    return float(found.group(1))


def test_the_authority_check_names_the_tasks_it_cannot_show():
    d = designs.design(scenario.loads(THREE.format(u_max=400.0)))
    checks = _authority(d)
    assert set(checks) == {"phi_1", "phi_2", "phi_3"}
    assert checks["phi_1"].ok and not checks["phi_1"].caveat
    assert "reads other agents" in checks["phi_2"].caveat
    assert "agent(s) [2] move it too" in checks["phi_3"].caveat
    assert d.ok and not d.certified
    # Without u_max, Theorem 2's law is unbounded: there is no such check.
    plain = designs.design(scenario.loads(THREE.replace("u_max = {u_max}\n", "")))
    assert not _authority(plain)


def test_the_bound_it_reports_is_where_the_check_turns():
    """The check reports the least u_max it holds for; designed again just below and just
    above that value, it fails and holds."""
    d = designs.design(scenario.loads(THREE.format(u_max=400.0)))
    need = _needed(_authority(d)["phi_1"])
    below = _authority(designs.design(scenario.loads(THREE.format(u_max=0.97 * need))))
    above = _authority(designs.design(scenario.loads(THREE.format(u_max=1.03 * need))))
    assert not below["phi_1"].ok and above["phi_1"].ok
    # Below the drift (s u_max <= w), no funnel is shown at any rate.
    low = _authority(designs.design(scenario.loads(THREE.format(u_max=5.0))))["phi_1"]
    assert not low.ok and "against a drift of" in low.detail


def _one_robot(u_max: float) -> scenario.Scenario:
    """One robot far from a small goal, no disturbance and no coupling: the funnel's edge
    rises fast, and the law needs most of what the check asks."""
    text = (ROOT / "tests" / "data" / "one_robot.toml").read_text()
    text = text.replace("amplitude = 1.5", "amplitude = 0.0").replace("gain = 0.1", "gain = 0.0")
    text = text.replace("F[1, 2](|p1 - [0.5, 0.5]|^2 <= 2.43)",
                        "G[1, 2](|p1 - [2.5, 0.5]|^2 <= 0.5)")
    return scenario.loads(text.replace("seed = 3\n", f"seed = 3\nu_max = {u_max!r}\n"))


@pytest.mark.parametrize("mode", ["lockstep", "continuous"])
def test_with_the_authority_shown_the_saturated_law_keeps_its_funnel(mode):
    need = _needed(_authority(designs.design(_one_robot(1000.0)))["phi_1"])
    d = designs.design(_one_robot(1.02 * need))
    assert d.certified, [c.detail for c in d.failures()]
    run = sim.run_lockstep(d) if mode == "lockstep" else sim.run_continuous(d)
    v = sim.verdict(run, d)
    assert v.ok, v.message
    assert float(np.min(run.e_task)) > -1.0
    if mode == "lockstep":
        # The law comes close to the bound: the check is not far from what it needs.
        used = float(np.linalg.norm(run.U, axis=2).max())
        assert 0.5 * d.scenario.u_max < used <= d.scenario.u_max * (1 + 1e-9)


def test_far_below_the_bound_the_saturated_law_loses_its_funnel():
    """The mechanism the check guards against, measured: at a third of the u_max it asks,
    the input saturates, rho falls behind the rising edge (e below -1), and the task fails."""
    need = _needed(_authority(designs.design(_one_robot(1000.0)))["phi_1"])
    d = designs.design(_one_robot(0.3 * need))
    assert not d.ok and [c.subject for c in d.failures()] == ["phi_1"]
    run = sim.run_lockstep(d)
    assert float(np.min(run.e_task)) < -1.0
    assert not sim.verdict(run, d).tasks[0].satisfied


def test_with_u_max_the_speed_is_derived_and_the_run_keeps_it():
    """With the input saturated, the speed the certificates rest on is proven, not
    assumed: |p'| <= R sqrt(2/3) u_max + sqrt(2) w_max + |k| (N - 1), and a run keeps it."""
    need = _needed(_authority(designs.design(_one_robot(1000.0)))["phi_1"])
    d = designs.design(_one_robot(1.02 * need))
    robot = d.scenario.agents[0]
    assert d.speed == pytest.approx(np.sqrt(2.0 / 3.0) * robot.R * d.scenario.u_max)
    assert d.speed != d.scenario.design.speed
    run = sim.run_lockstep(d)
    steps = np.linalg.norm(np.diff(run.X[:, :, :2], axis=0), axis=2) / d.scenario.tick
    assert 0.3 * d.speed < float(steps.max()) <= d.speed
