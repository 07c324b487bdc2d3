"""Step C and the funnel conditions for every t, not at sample times.

The margin of a cluster over a cell [a, b] (``feasibility.cluster_margin`` with ``until``)
bounds its margin at every time of the cell from below; the design reports the least such
bound over [0, end of the cluster's last window] (``feasibility.margin_over_time``).
"""

from __future__ import annotations

import numpy as np
import pytest

from swarm_runtime.core import design as designs
from swarm_runtime.core.design import checks, feasibility, reach
from swarm_runtime.core.scenarios import scenario

from helpers import ROOT

DATA = ROOT / "tests" / "data"
EARLY = DATA / "step-c-early-13.toml"


def _margin_at(d, cluster, t):
    return feasibility.cluster_margin(d, cluster, t, reach.agent_disks(d, t)).margin


def _step_c(d, cluster):
    label = feasibility.cluster_label(cluster)
    (c,) = [c for c in d.checks if c.condition == feasibility.STEP_C and c.subject == label]
    return c


@pytest.mark.parametrize("a,b", [(3.5, 4.0), (4.0, 4.5), (1.0, 1.5)])
def test_a_cell_bounds_every_time_inside_it(paper, a, b):
    """The cell's bound is at most the least the search meets at each time of the cell on
    the cell's disks (case study, the cluster whose least margin is between the old sample
    times). The margin at a time on that time's own disks is no comparison: those disks
    are each a bound on where the agents are, and one need not hold the other (the disks
    at t = 4.0 reach 3.6 m outside the cell [4.0, 4.5]'s, where no agent is)."""
    _, d = paper
    cluster = (5, 9, 10, 11, 12, 13)
    disks = reach.agent_disks(d, a, b)
    cell = feasibility.cluster_margin(d, cluster, a, disks, until=b)
    for t in np.linspace(a, b, 5):
        assert cell.margin <= feasibility.cluster_margin(d, cluster, t, disks).searched + 1e-6


def test_the_cell_disks_hold_every_robot_of_a_run_at_every_tick_of_the_cell(paper, reference):
    """Where the agents of the case study's run are, at every tick: inside the disks of
    every cell that holds the tick (``reach.agent_disks`` over [a, b])."""
    _, d = paper
    times = reference.times
    for a in np.arange(0.0, 5.0, 0.25):
        b = a + 0.25
        disks = reach.agent_disks(d, a, b)
        ticks = (times >= a - 1e-12) & (times <= b + 1e-12)
        for row, agent in enumerate(d.scenario.agent_ids):
            disk = disks[agent]
            if not disk.bounded:
                continue
            far = np.linalg.norm(reference.X[ticks, row, :2] - np.asarray(disk.centre), axis=1)
            assert far.max() <= disk.radius + 1e-9, (agent, a, far.max(), disk.radius)


def test_the_case_study_reports_its_least_margin_over_time(paper):
    """Sampled at the windows' ends and at 0.25/0.5/0.75 of the first start, cluster
    {5, 9-13} reported 8.83; at t = 3.75 its margin is 7.90."""
    _, d = paper
    cluster = (5, 9, 10, 11, 12, 13)
    at = _margin_at(d, cluster, 3.75)
    assert at == pytest.approx(7.90, abs=0.01)
    c = _step_c(d, cluster)
    assert c.ok and c.margin <= at
    assert "cells over [0, 5]" in c.detail


def test_the_gamma_bounds_hold_between_their_ends(paper):
    """``conjunct_Gamma_range`` holds Gamma over the whole cell (sampled densely)."""
    _, d = paper
    for agent in (2, 10, 16):
        for a, b in ((0.0, 0.4), (1.0, 2.5), (3.9, 4.0)):
            lo, hi = reach.conjunct_Gamma_range(d, agent, a, b)
            G = d.Gamma(agent, np.linspace(a, b, 201))
            assert np.all(G.min(axis=1) >= lo - 1e-9) and np.all(G.max(axis=1) <= hi + 1e-9)
        lo, hi = reach.Gamma_bar_range(d, agent, 5.0, np.inf)
        G_bar = [d.Gamma_bar(agent, t) for t in (5.0, 8.0, 30.0, 1e4)]
        assert lo - 1e-9 <= min(G_bar) and max(G_bar) <= hi + 1e-9


def test_a_margin_that_fails_between_sample_times_is_found():
    """13 robots: the design as it stood reported +0.0013 for cluster {3} from five sample
    times, while at t = 0.5 its margin is negative. The check over every t reports a bound
    at most the margin at t = 0.5, and refuses."""
    s = scenario.load(EARLY)
    d = designs.design(s, verify=False)
    (c,) = [c for c in feasibility.robust_checks(d) if c.subject == "cluster {3}"]
    at = _margin_at(d, (3,), 0.5)
    assert at < 0
    assert not c.ok and c.margin <= at
    assert "phi_3" in c.detail and "[1]" in c.detail


@pytest.mark.ci
def test_the_design_of_the_early_failure_is_refused_or_bounded():
    """The whole design (which lowers a refused cluster's rho_max and checks again): cluster
    {3} is refused, or its reported margin is at most its margin at t = 0.5."""
    d = designs.design(scenario.load(EARLY))
    c = _step_c(d, (3,))
    assert not c.ok or c.margin <= _margin_at(d, (3,), 0.5)
    assert not d.certified


def test_an_increasing_gamma_is_refused():
    """The proof of Theorem 2 takes gamma non-increasing (X(t2) within X(t1) for t1 < t2):
    a hand-set gamma0 below gamma_inf is refused, by name."""
    from test_soundness import STEP_C
    rising = STEP_C.replace('formula = "G[4,5](|p4 - [5, 0]|^2 <= 4)"',
                            'formula = "G[4,5](|p4 - [5, 0]|^2 <= 4)"\n'
                            'funnel = { gamma0 = [30.0], gamma_inf = [60.0], l = [0.5] }')
    assert rising != STEP_C
    d = designs.design(scenario.loads(rising), verify=False)
    (c,) = [c for c in d.failures() if c.condition.startswith("gamma non-increasing")]
    assert c.subject == "phi_4 conjunct 1" and "gamma0=30" in c.detail
    # gamma's largest value in the window is at the window's end, not its start.
    (w,) = [c for c in d.checks if c.condition == "gamma <= rho_max in the window"
            and c.subject == "phi_4 conjunct 1"]
    task = d.tasks[4]
    assert w.margin == pytest.approx(task.rho_max - float(task.conjuncts[0].gamma(5.0)) + 1e-9)
    plain = designs.design(scenario.loads(STEP_C), verify=False)
    assert not [c for c in plain.checks if c.condition.startswith("gamma non-increasing")]


def test_condition_i_is_a_bound_over_every_cell(paper):
    """The reported least Gamma is at most Gamma at every time, densely sampled, the tail
    after the horizon included."""
    _, d = paper
    for agent in (2, 16):
        (c,) = [c for c in d.checks if c.condition == "(i) Gamma_bar > 0 (eq. 31)"
                and c.subject == f"phi_{agent}"]
        times = np.concatenate([np.linspace(0.0, 10.0, 5001), np.geomspace(10.0, 1e5, 200)])
        assert c.ok and c.margin <= min(d.Gamma_bar(agent, t) for t in times) + 1e-9


# --------------------------------------------------------------------------------------
# Assumption 9 from the formulas
# --------------------------------------------------------------------------------------


def test_an_unbounded_pair_task_is_not_certified():
    """The only task bounds |p1 - p2|: both robots may drift off together. Every robot used
    to get a disk of radius speed * t, so 'bounded' was always true and this was certified.
    Now Assumption 9 (iii) fails, naming the direction, and says what to add."""
    d = designs.design(scenario.load(DATA / "unbounded-pair.toml"))
    assert not d.certified and not d.ok
    (c,) = [c for c in d.failures() if c.condition == checks.WELL_POSED]
    assert c.subject == "phi_1" and "[1, 2]" in c.detail and "psi^Bound" in c.detail
    # A goal region for one of them bounds both, through the pair conjunct.
    goal = (DATA / "unbounded-pair.toml").read_text().replace(
        '"G[2,3](|p1 - p2|^2 <= 4)"', '"G[2,3](|p1 - p2|^2 <= 4 & |p2 - [3, 0]|^2 <= 4)"')
    bounded, why = checks.well_posed(designs.design(scenario.loads(goal), verify=False))
    assert bounded == {1} and not why


@pytest.mark.parametrize("formula,ok", [
    ("x1[0] >= 0 & x1[1] >= 0 & 4 - x1[0] - x1[1] >= 0", True),    # a triangle
    ("x1[0] >= 0 & x1[1] >= 0 & 4 + x1[0] - x1[1] >= 0", False),   # an open wedge
    ("x1[0] >= 0 & 4 - x1[0] >= 0", False),                          # a strip
    ("|p1 - [1, 1]|^2 <= 4 & x1[0] - x1[1] >= -5", True),            # a goal and a half-plane
    ("|p1 - [1, 1]|^2 <= 4 & |p1 - p2|^2 >= 1", False),              # p2 only kept away
    ("|p1 - p2|^2 <= 4 & |p2 - [3, 0]|^2 <= 9", True),               # the partner's goal
])
@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # rho_opt of an open set is inf
def test_well_posedness_is_the_recession_cone_of_the_task(formula, ok):
    text = (DATA / "unbounded-pair.toml").read_text().replace(
        '"G[2,3](|p1 - p2|^2 <= 4)"', f'"G[2,3]({formula})"')
    d = designs.design(scenario.loads(text), verify=False)
    bounded, why = checks.well_posed(d)
    assert (1 in bounded) == ok, why


def test_the_gradient_condition_is_shown_or_said(paper):
    """Assumption 9 (i)'s second half: shown for a task on its owner alone and for one pair
    predicate; for a goal with a partner, the owner's best level with the partner held may
    fall below rho_max inside the funnel (the compromise point): the case study's phi_1 at
    t = 0 (agents 2 and 3 at their starts), a caveat that says so."""
    _, d = paper
    stationary = {c.subject: c for c in d.checks if c.condition == checks.STATIONARY}
    assert not stationary["phi_3"].caveat          # |p3 - c|^2 <= r^2 alone
    assert "phi_1's best level" in stationary["phi_1"].caveat
    assert stationary["phi_1"].ok and not d.certified
    # With the partners held at their starts the level is below rho_max: a stationary
    # point of rho_bar in x_1 inside the funnel (rho_hat(0) < level < rho_max).
    from scipy import optimize
    from swarm_runtime.core import stl
    task = d.tasks[1]
    x0 = {a.id: np.asarray(a.x0, float) for a in d.scenario.agents}
    psi = stl.non_temporal(task.formula)

    def rho(p):
        view = dict(x0)
        view[1] = np.r_[p, x0[1][2:]]
        return stl.smooth_robustness(psi, view, d.eta)
    best = optimize.minimize(lambda p: -rho(p), x0[1][:2], method="Nelder-Mead")
    assert task.rho_init < -best.fun < task.rho_max


def _vertex_least(d, cluster, t):
    """The inner max at every combination of the estimates' polygon vertices at time t, by
    enumeration (the case study's cluster {5, 9-13} reads two estimates: 256 of them)."""
    import itertools
    import math
    from swarm_runtime.core.design.joint import InnerProblem
    disks = reach.agent_disks(d, t)
    owners = sorted(i for i in cluster if i in d.tasks)
    need = {i: d.tasks[i].rho_max - (1 - feasibility.MARGIN) * reach.Gamma_bar_range(
        d, i, t, t)[0] for i in owners}
    slots = [(i, m) for i in owners for m in d.tasks[i].estimated]
    free = sorted({a for i in owners for a in d.tasks[i].known})
    x0 = {a.id: np.asarray(a.x0, float) for a in d.scenario.agents}
    ring = feasibility._polygon(feasibility.BOUNDARY_POINTS)
    vertices = {(i, m): np.asarray(disks[m].centre) + (disks[m].radius + math.sqrt(2) *
                                                       reach.delta_max(d, i, m, t, t)) * ring
                for i, m in slots}
    problem = InnerProblem(d, owners, free, x0, need)
    values = [problem.solve(dict(zip(slots, pick)))[0]
              for pick in itertools.product(*vertices.values())]
    return min(values), len(slots)


@pytest.mark.parametrize("t", [3.75, 4.0])
def test_the_least_over_several_estimates_is_proven_not_searched(paper, t):
    """With two estimates the search's least is a value at one place; the margin is the
    branch and bound's bound over every combination: at most the enumerated least, within
    PROOF_SLACK of it, and the search's least at least that."""
    _, d = paper
    cluster = (5, 9, 10, 11, 12, 13)
    least, slots = _vertex_least(d, cluster, t)
    assert slots == 2
    m = feasibility.cluster_margin(d, cluster, t, reach.agent_disks(d, t))
    assert m.margin <= least + 1e-6  # the solver's own noise between two solves
    assert m.margin >= (1 - feasibility.PROOF_SLACK) * least - 1e-6
    assert m.searched >= least - 1e-6


def test_a_search_that_misses_the_worst_place_does_not_lift_the_margin(paper, monkeypatch):
    """No sweeps: the search stays at the disks' centres, where the cluster does better than
    at its worst vertex (as the margin would say without the proof); the margin is still a
    bound on every vertex, and the proof's last box is the worst combination itself."""
    _, d = paper
    cluster, t = (5, 9, 10, 11, 12, 13), 4.0
    least, _ = _vertex_least(d, cluster, t)
    monkeypatch.setattr(feasibility, "SWEEPS", 0)
    m = feasibility.cluster_margin(d, cluster, t, reach.agent_disks(d, t))
    assert m.margin <= least + 1e-6
    assert m.searched == pytest.approx(least, abs=1e-6)
    monkeypatch.setattr(feasibility, "_proven_least", lambda *a, **k: (np.inf, 0, None))
    unproven = feasibility.cluster_margin(d, cluster, t, reach.agent_disks(d, t))
    assert unproven.margin > least + 1.0  # the centres are far from the worst place
