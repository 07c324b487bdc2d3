"""The case study's answer (docs/case-study.md): its design is not certified, the gap of
Step C is real, and Remark 9's psi^Bound closes it; what is left is the gradient half of
Assumption 9 (i), which a conjunction with partners does not give.

- ``scenarios/paper16.toml``: the design holds every condition; the worst-case Step C of
  cluster {1, 2, 3, 4} only on a caveat about agents 5 and 6, and the gradient half of
  Assumption 9 (i) is not shown for four tasks near t = 0 (exit status 4).
- ``scenarios/paper16-worst.toml``: a constant disturbance at the paper's bound pushes 5
  and 6 apart, each inside its own funnel; phi_2 is held at its funnel's lower edge and
  the loop blows up before the horizon, with every premise kept until then.
- ``scenarios/paper16-bounded.toml``: every task with psi^Bound (|p_i| <= 6 m) holds the
  worst-case Step C at the case study's tick, with no caveat but the gradient half of
  Assumption 9 (i) (each task is now a goal with partners), and holds, in lockstep, in
  continuous mode and under that same push.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from swarm_runtime.core.design import checks, feasibility
from swarm_runtime.core.scenarios import scenario
from swarm_runtime.core import sim
from swarm_runtime.runtime import design_file

from helpers import ROOT

pytestmark = pytest.mark.ci  # four designs of 16 robots and five runs: minutes on 2 cores

WORST = ROOT / "scenarios" / "paper16-worst.toml"
BOUNDED = ROOT / "scenarios" / "paper16-bounded.toml"
BOUND = 6.0  # [m] psi^Bound's radius in BOUNDED


def _design(path):
    return design_file.design_for(scenario.load(str(path)), None)


def _positions(result, agent):
    return result.X[:, list(result.ids).index(agent), :2]


@pytest.fixture(scope="module")
def worst_run():
    d = _design(WORST)
    return d, sim.run_lockstep(d)


@pytest.fixture(scope="module")
def bounded():
    return _design(BOUNDED)


def test_the_case_study_is_not_certified_because_of_agents_5_and_6(paper):
    _, d = paper
    assert d.ok and not d.certified and d.status == "caveat"
    (caveat,) = [c for c in d.caveats() if c.condition == feasibility.STEP_C]
    assert caveat.subject == "cluster {1, 2, 3, 4}"
    assert "[5, 6]" in caveat.caveat and "phi_2" in caveat.caveat
    assert {c.condition for c in d.caveats()} == {feasibility.STEP_C, checks.STATIONARY}


def test_the_worst_case_disturbance_is_within_the_papers_bound():
    s = scenario.load(str(WORST))
    paper = scenario.load(str(ROOT / "scenarios" / "paper16.toml"))
    assert s.disturbance.kind == "piecewise" and s.disturbance.amplitude == 1.5
    for entry in s.disturbance.values:
        assert np.all(np.abs(entry.w) <= s.disturbance.amplitude)
    # the same swarm and the same tasks: only the disturbance (and the name) differ
    assert s.agents == paper.agents and s.tasks == paper.tasks
    assert s.edges == paper.edges


def test_the_worst_case_breaks_phi_2s_funnel_with_5_and_6_inside_their_own(worst_run):
    d, r = worst_run
    assert not d.certified and d.ok
    assert r.status != 0, "the loop was expected to blow up before the horizon"
    assert 4.5 < r.times[-1] < d.scenario.horizon
    assert not sim.verdict(r, d).ok
    column = {agent: c for c, agent in enumerate(r.task_agents)}
    e = r.e_task
    # phi_2 is pressed to its funnel's lower edge for the last second and a half ...
    late = r.times >= 3.5
    assert np.nanmax(e[late, column[2]]) < -0.99
    # ... while 5 and 6 never come near the edges of their own funnels
    assert np.nanmin(e[:, column[5]]) > -0.5 and np.nanmin(e[:, column[6]]) > -0.5
    gap = np.linalg.norm(_positions(r, 5) - _positions(r, 6), axis=1)
    assert gap[0] < 2.5 and gap.max() > 12.5
    # every premise of the certificates held until the blow-up: the observer bounds ...
    assert r.counters["observer_bound_violations"] == 0
    assert r.counters["estimate_bound_violations"] == 0
    # ... and the assumed speed, broken only by robot 2 in the blow-up itself
    first_over = r.speed[:, 2]
    assert np.all(first_over > r.times[-1] - 0.05)


def test_the_bounded_variant_closes_step_c_at_the_case_studys_tick(paper, bounded):
    _, d = paper
    assert bounded.ok, [str(c) for c in bounded.failures()]
    # Step C holds at the worst case; what is not shown is the gradient of conjunctions
    assert {c.condition for c in bounded.caveats()} == {checks.STATIONARY}
    assert bounded.scenario.tick == pytest.approx(d.scenario.tick, rel=1e-12)
    # psi^Bound is added to the paper's tasks, not put in place of them
    paper_tasks = {t.agent: t.formula for t in d.scenario.tasks}
    for t in bounded.scenario.tasks:
        assert t.formula.startswith(paper_tasks[t.agent][:-1] + " & ")
        assert t.formula.endswith(f"& |p{t.agent}|^2 <= {BOUND ** 2:g})")


@pytest.mark.parametrize("mode", ["lockstep", "continuous"])
def test_the_bounded_variant_holds(bounded, mode):
    r = sim.run_lockstep(bounded) if mode == "lockstep" else sim.run_continuous(bounded)
    v = sim.verdict(r, bounded)
    assert r.status == 0 and v.ok, r.message


def test_the_bounded_variant_holds_under_the_push_that_breaks_the_case_study(bounded):
    worst = scenario.load(str(WORST)).disturbance
    s = scenario.load(str(BOUNDED))
    d = design_file.design_for(s.replace(disturbance=dataclasses.replace(worst)), None)
    assert d.ok and {c.condition for c in d.caveats()} <= {checks.STATIONARY}
    r = sim.run_lockstep(d)
    assert r.status == 0 and sim.verdict(r, d).ok, r.message
    window = r.times >= 4.0 - 1e-9
    for agent in (5, 6):
        assert np.linalg.norm(_positions(r, agent)[window], axis=1).max() < BOUND
    c = r.task_agents.index(2)
    assert r.rho_true[window, c].min() > 0
