"""Tests of core.design: observer bounds (eq. 14/15, Prop. 1), funnels, conditions
(i)-(iii).

The paper's case study (scenarios/paper16.toml) must be designed feasibly, every condition
re-checked here from its definition; Proposition 1 and Assumption 8 are checked as
properties; hand-set values, among them the paper's own published bounds, are checked
the same way as designed ones.
"""

from __future__ import annotations

import math
import types

import numpy as np
import pytest
from hypothesis import assume, example, given, settings
from hypothesis import strategies as st

from helpers import random_connected_graph
from swarm_runtime.core import design as designs
from swarm_runtime.core.design import feasibility
from swarm_runtime.core import graph as graphs
from swarm_runtime.core.scenarios import scenario as scenarios
from swarm_runtime.core import stl
from swarm_runtime.core.design import (EstimateBound, Exponential, admissible_ratios,
                                       componentwise_constraint_holds, draw_initial_estimates,
                                       initial_disagreement, initial_states,
                                       norm_constraint_holds, rho_t_value)

from helpers import PAPER16  # noqa: E402 - the shared path
FAST = settings(max_examples=80)


@pytest.fixture(scope="module")
def paper():
    from swarm_runtime.runtime import design_file
    s = scenarios.load(PAPER16)
    return s, design_file.design_for(s, None)  # the session's design cache (conftest)


def paper_text() -> str:
    return PAPER16.read_text(encoding="utf-8")


def with_observers(text: str, observers: str) -> str:
    """The scenario with [[design.observers]] entries appended (TOML allows them anywhere)."""
    return text.rstrip() + "\n\n" + observers.strip() + "\n"


def with_funnel(text: str, agent: int, funnel: str) -> str:
    """paper16 with a [tasks.funnel] table added to agent ``agent``'s task."""
    head = f"[[tasks]]\nagent = {agent}\n"
    start = text.index(head)
    end = text.index("\n\n", start)
    return text[:end] + "\n[tasks.funnel]\n" + funnel.strip() + text[end:]


def horizon_grid(d, points=2001) -> np.ndarray:
    end = max([d.scenario.horizon] + [t.window[1] for t in d.tasks.values()])
    return np.linspace(0.0, 2 * end, points)


# --------------------------------------------------------------------------------------
# The case study is designed feasibly
# --------------------------------------------------------------------------------------


def test_paper16_design_is_feasible(paper):
    _, d = paper
    assert d.ok, [f"{c.condition} / {c.subject}: {c.detail}" for c in d.failures()]
    conditions = {c.condition for c in d.checks}
    for needed in ("Lemma 5: M_i positive definite", "Assumption 10: |xi(0)| < rho(0)",
                   "(i) Gamma > 0", "(ii) rho_max - max_window rho^t > 0",
                   "0 < rho_max < rho_opt",
                   "(iii) sup_x min [rho_ij(x) - max rho^t_ij] > 0"):
        assert needed in conditions


def test_a_step_c_check_on_formation_members_is_a_caveat_not_a_certificate(paper):
    """Step C searches formation members (bounded only relative to partners) over their
    disks. In the case study, phi_2 must stay within 8.4 m of agents 5 and 6, which are
    bounded only through chains of 8.4 m pair tasks (disks of 18 m at t = 5): at their
    worst place it cannot, at their best place it can. The design holds on a caveat for
    cluster {1, 2, 3, 4} and is not certified; its other reader clusters hold at the
    worst case."""
    from swarm_runtime.core.scenarios import generate
    _, d = paper
    assert d.ok and d.caveats() and not d.certified
    # (The gradient half of Assumption 9 (i) is not shown for phi_1, 2, 10 and 12 either:
    # ``test_step_c.py``.)
    caveats = [c for c in d.caveats() if c.condition == feasibility.STEP_C]
    assert [c.subject for c in caveats] == ["cluster {1, 2, 3, 4}"]
    for c in caveats:
        assert c.ok and c.condition == feasibility.STEP_C and "formation" in c.caveat
        members = {int(a) for a in c.caveat.split("[")[1].split("]")[0].split(",")}
        assert members == {5, 6} and "short" in c.caveat
    step_c = [c for c in d.checks if c.condition == feasibility.STEP_C]
    assert {c.subject for c in step_c if c.ok and not c.caveat} >= {
        "cluster {5, 9, 10, 11, 12, 13}", "cluster {6}", "cluster {7, 8}"}
    assert designs.design_to_dict(d)["certified"] is False
    # Goal regions everywhere: nothing rests on a caveat.
    s = scenarios.loads(generate.random_scenario(4, seed=7, tasks="goals"))
    g = designs.design(s)
    assert g.ok and g.certified and not g.caveats()


def test_paper16_eq10_holds_at_every_time(paper):
    """sum_r |(M_i^-1)_jr| rho_r(t) <= delta_j(t) for every target and estimator, eq. (14)."""
    _, d = paper
    grid = horizon_grid(d, 401)
    for target, mats in d.matrices.items():
        if not mats.order:
            continue
        rho = np.array([d.bounds[(j, target)].rho(grid) for j in mats.order])
        delta = np.array([d.bounds[(j, target)].delta(grid) for j in mats.order])
        for n in range(len(grid)):
            assert componentwise_constraint_holds(mats, rho[:, n], delta[:, n]), (target, grid[n])
        # The design takes delta from eq. (14) with equality: no slack is wasted.
        np.testing.assert_allclose(np.abs(mats.M_inv) @ rho[:, 0], delta[:, 0], rtol=1e-12)
        # ... and the bounds are prescribed performance functions: positive, non-increasing.
        for j in mats.order:
            b = d.bounds[(j, target)]
            assert b.rho.vinf > 0 and b.rho.v0 >= b.rho.vinf and b.rho.l > 0
            assert np.all(np.diff(b.delta(grid)) <= 1e-15)


def test_paper16_initial_estimates_satisfy_assumption_10(paper):
    s, d = paper
    x0 = initial_states(s)
    comm = s.comm_graph()
    pairs = 0
    for target, mats in d.matrices.items():
        if not mats.order:
            continue
        xi0 = initial_disagreement(d, target, x0)
        # initial_disagreement is the definition, eq. (10) ...
        x_tilde = np.array([d.initial_estimates[(j, target)] - x0[target] for j in mats.order])
        np.testing.assert_allclose(xi0, mats.M @ x_tilde, rtol=0, atol=1e-12)
        for r, j in enumerate(mats.order):
            rho0 = d.bounds[(j, target)].rho.v0
            assert np.all(np.abs(xi0[r]) < rho0), (j, target)
            # drawn with |xi(0)| <= init_fraction * rho(0)
            assert np.all(np.abs(xi0[r]) <= s.design.init_fraction * rho0 * (1 + 1e-12))
            pairs += 1
        assert len(mats.order) == len(graphs.khop_neighbours(comm, target, d.k))
    assert pairs == 90  # MEASUREMENTS.md: 90 k-hop pairs in the case study


def test_paper16_funnels_satisfy_conditions_i_and_ii(paper):
    _, d = paper
    fine = np.linspace(0.0, 10.0, 20001)
    for i, task in d.tasks.items():
        G = d.Gamma(i, fine)
        assert np.all(G > 0), f"phi_{i}: least Gamma {G.min()}"              # (i)
        # The law divides by the smooth minimum Gamma_bar (eq. 31), up to ln(z)/eta lower.
        G_bar = -np.log(np.sum(np.exp(-d.eta * G), axis=0)) / d.eta
        assert np.all(G_bar > 0), f"phi_{i}: least Gamma_bar {G_bar.min()}"
        window = np.linspace(*task.window, 501)
        rt = d.rho_t(i, window)
        assert np.all(task.rho_max - rt.max(axis=1) > 0), f"phi_{i}"         # (ii)
        assert 0 < task.rho_max < task.rho_opt, f"phi_{i}"
        for c in task.conjuncts:
            gamma = c.gamma(fine)
            assert np.all(np.diff(gamma) <= 1e-12), f"phi_{i}: gamma increases"
            assert c.gamma.l >= 0 and c.gamma.v0 >= c.gamma.vinf > 0
            # -gamma + rho_max > 0 over the window (eq. 25): gamma(window start) <= rho_max.
            assert c.gamma(task.window[0]) <= task.rho_max * (1 + 1e-12), f"phi_{i}"
        # Gamma_bar is the smooth minimum of the Gamma (eq. 31), below each of them.
        for t in (0.0, 2.0, 4.5):
            Gt = d.Gamma(i, t)
            expected = -np.log(np.sum(np.exp(-d.eta * Gt))) / d.eta
            assert d.Gamma_bar(i, t) == pytest.approx(expected, rel=1e-12)
            assert d.Gamma_bar(i, t) <= Gt.min()


def test_paper16_rho_t_is_example_3_with_the_estimate_bounds(paper):
    """rho^t = r^2 - max(r - ||delta||, 0)^2, ||delta|| = sqrt(2) delta for a planar estimate."""
    _, d = paper
    t = np.linspace(0.0, 6.0, 61)
    seen = 0
    for i, task in d.tasks.items():
        rt = d.rho_t(i, t)
        for n, c in enumerate(task.conjuncts):
            pred = c.predicate
            others = [a for a in pred.agents if a in task.estimated]
            if not others:
                np.testing.assert_array_equal(rt[n], 0.0)   # only known states: rho^t = 0
                continue
            (a,) = others
            norm_delta = math.sqrt(2.0) * d.bounds[(i, a)].delta(t)
            r = math.sqrt(pred.bound)
            expected = np.where(norm_delta <= r, 2 * norm_delta * r - norm_delta**2, r * r)
            np.testing.assert_allclose(rt[n], expected, rtol=1e-12)
            seen += 1
    assert seen == 6  # the six used estimates of MEASUREMENTS.md


def test_paper16_optimal_robustness_and_initial_robustness(paper):
    """rho_opt of a conjunction of concave norm predicates that can all be maximal at once
    is the smooth minimum of their bounds; rho_init is the smooth robustness at t = 0."""
    s, d = paper
    x0 = initial_states(s)
    for i, task in d.tasks.items():
        psi = stl.non_temporal(task.formula)
        bounds = np.array([p.bound for p in stl.predicates_of(psi)])
        assert task.rho_opt == pytest.approx(stl.smooth_min(bounds, d.eta), rel=1e-9)
        view = designs.task_view(task, x0, d.initial_estimates)
        assert task.rho_init == pytest.approx(stl.smooth_robustness(psi, view, d.eta), rel=1e-12)
        # Assumption 10, recomputed.
        assert -d.Gamma_bar(i, 0.0) < task.rho_init - task.rho_max < 0, f"phi_{i}"


def test_paper16_condition_iii_has_a_witness(paper):
    """A hand-built configuration where every conjunct beats its worst-case rho^t."""
    s, d = paper
    goal_1 = np.array([0.0, 2.0])
    goal_3 = np.array([-1.175, -1.618])
    x = {a: np.r_[0.5 * (goal_1 + goal_3), 0.0] for a in s.agent_ids}
    x[1] = np.r_[goal_1, 0.0]
    x[3] = np.r_[goal_3, 0.0]
    x[16] = np.r_[goal_3, 0.0]
    margins = []
    for i, task in d.tasks.items():
        window = np.linspace(*task.window, 201)
        rt = d.rho_t(i, window).max(axis=1)
        for n, pred in enumerate(stl.predicates_of(stl.non_temporal(task.formula))):
            margins.append(stl.predicate_value(pred, x) - rt[n])
    assert min(margins) > 0
    (iii,) = [c for c in d.checks if c.condition.startswith("(iii)")]
    assert iii.margin >= min(margins) - 1e-6  # the design's sup is at least our witness


# --------------------------------------------------------------------------------------
# rho^t and Assumption 8
# --------------------------------------------------------------------------------------


@FAST
@given(r=st.floats(0.01, 20.0), delta=st.floats(0.0, 40.0))
@example(r=16.855771449993885, delta=0.0)  # r**2 - r**2 by pow once gave -5.7e-14
def test_rho_t_upper_is_example_3_saturated(r, delta):
    value = float(rho_t_value("upper", r, delta))
    if delta <= r:
        assert value == pytest.approx(2 * delta * r - delta**2, rel=1e-12, abs=1e-12)
    else:
        assert value == r * r
    assert 0.0 <= value <= r * r
    # Continuous and C^1 at delta = r: the derivative 2 (r - delta) vanishes there.
    assert float(rho_t_value("upper", r, r)) == pytest.approx(r * r)
    assert float(designs.rho_t_derivative("upper", r, r, 1.0)) == 0.0
    assert float(rho_t_value("lower", r, delta)) == pytest.approx((r + delta) ** 2 - r * r)
    assert float(rho_t_value("linear", 0.0, delta)) == delta


@FAST
@given(seed=st.integers(0, 2**31 - 1), r=st.floats(0.1, 10.0), delta=st.floats(0.0, 5.0),
       lower=st.booleans(), depth=st.floats(0.0, 1.0, exclude_max=True), corner=st.booleans())
def test_assumption_8_norm_predicates(seed, r, delta, lower, depth, corner):
    """rho(x_hat) - rho^t > 0 implies rho(x) > 0 whenever each estimated component is within delta.

    P = r^2 - |p_i - p_j - d|^2 (upper) or |p_i - p_j - d|^2 - r^2 (lower, a negated
    upper predicate), p_j estimated with |p_hat_j - p_j|_inf <= delta, so that
    ||p_hat_j - p_j|| <= sqrt(2) delta = delta_pred (the design's weight sqrt(2)).
    """
    rng = np.random.default_rng(seed)
    offset = rng.normal(size=2)
    base = stl.NormPredicate((1, 2), tuple(offset), r * r, True)
    pred = stl.Not(base) if lower else base
    kind, _ = designs.predicate_kind(pred)
    assert kind == ("lower" if lower else "upper")
    assert designs._estimated_weights(kind, base, {2}) == ((2, math.sqrt(2.0)),)
    delta_pred = math.sqrt(2.0) * delta
    rho_t = float(rho_t_value(kind, r, delta_pred))
    # The premise P(x_hat) > rho^t reads |v_hat| < r - delta_pred (upper), which is empty
    # once delta_pred >= r, or |v_hat| > r + delta_pred (lower). Pick v_hat inside it.
    if lower:
        size = (r + delta_pred) * (1.0 + 1e-9 + depth)
    else:
        assume(delta_pred < r)
        size = (r - delta_pred) * (1.0 - depth) * (1 - 1e-9)
    angle = rng.uniform(0, 2 * np.pi)
    v_hat = size * np.array([math.cos(angle), math.sin(angle)])
    p_i = rng.normal(size=2) * 3
    p_hat = p_i - offset - v_hat
    assert stl.predicate_value(pred, {1: p_i, 2: p_hat}) - rho_t > 0
    # The true position anywhere in the box |p - p_hat|_inf <= delta, corners included.
    shift = rng.choice([-1.0, 1.0], size=2) if corner else rng.uniform(-1, 1, size=2)
    p_true = p_hat + delta * shift
    assert stl.predicate_value(pred, {1: p_i, 2: p_true}) > 0


@FAST
@given(seed=st.integers(0, 2**31 - 1), negated=st.booleans(),
       margin=st.floats(1e-6, 2.0), corner=st.booleans())
def test_assumption_8_linear_predicates(seed, negated, margin, corner):
    """rho^t = sum_k |a_k| delta_k for a linear predicate reading an estimated agent."""
    rng = np.random.default_rng(seed)
    coeffs = rng.normal(size=3)
    x1, x_hat = rng.normal(size=3), rng.normal(size=3)
    delta = float(rng.uniform(0, 1))       # bound on each component of agent 2's estimate
    terms = ((1, 0, coeffs[0]), (2, 0, coeffs[1]), (2, 2, coeffs[2]))
    weights = designs._estimated_weights("linear", stl.LinearPredicate(terms, 0.0), {2})
    assert weights[0][0] == 2 and len(weights) == 1
    assert weights[0][1] == pytest.approx(abs(coeffs[1]) + abs(coeffs[2]))
    rho_t = float(rho_t_value("linear", 0.0, weights[0][1] * delta))
    # The constant that puts P(x_hat) exactly ``margin`` above rho^t.
    value0 = coeffs[0] * x1[0] + coeffs[1] * x_hat[0] + coeffs[2] * x_hat[2]
    const = (rho_t + margin - value0) if not negated else (-(rho_t + margin) - value0)
    base = stl.LinearPredicate(terms, float(const))
    pred = stl.Not(base) if negated else base
    assert designs.predicate_kind(pred)[0] == "linear"
    assert stl.predicate_value(pred, {1: x1, 2: x_hat}) - rho_t == pytest.approx(margin, abs=1e-9)
    shift = rng.choice([-1.0, 1.0], size=3) if corner else rng.uniform(-1, 1, size=3)
    x_true = x_hat + delta * shift
    assert stl.predicate_value(pred, {1: x1, 2: x_true}) > 0


# --------------------------------------------------------------------------------------
# Proposition 1: eq. (15) implies eq. (14)
# --------------------------------------------------------------------------------------


@FAST
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(4, 12), extra=st.floats(0.0, 0.5),
       k=st.integers(2, 4), relay=st.booleans(), fill=st.floats(0.01, 0.999))
def test_proposition_1_norm_design_is_admitted_componentwise(seed, n, extra, k, relay, fill):
    rng = np.random.default_rng(seed)
    g = random_connected_graph(rng, n, extra)
    target = int(rng.integers(1, n + 1))
    mats = graphs.khop_matrices(g, target, k, relay)
    assume(mats.order)
    eta = len(mats.order)
    assert mats.min_eigenvalue() > 0  # Lemma 5
    delta = rng.uniform(0.05, 3.0, size=eta)
    # A random positive rho on or inside the ball of eq. (15).
    direction = rng.uniform(0.01, 1.0, size=eta)
    rho = fill * mats.min_eigenvalue() * delta.min() * direction / np.linalg.norm(direction)
    assert norm_constraint_holds(mats, rho, delta)
    assert componentwise_constraint_holds(mats, rho, delta)
    # The uniform rho of each design, and their ratio (admissible_ratios), which is >= 1.
    comp = float(np.min(delta / np.abs(mats.M_inv).sum(axis=1)))
    norm = mats.min_eigenvalue() * delta.min() / math.sqrt(eta)
    assert componentwise_constraint_holds(mats, np.full(eta, comp), delta)
    assert not componentwise_constraint_holds(mats, np.full(eta, comp * (1 + 1e-6)), delta)
    assert norm_constraint_holds(mats, np.full(eta, norm * (1 - 1e-9)), delta)
    fake = types.SimpleNamespace(
        matrices={target: mats},
        bounds={(j, target): EstimateBound(j, target, Exponential(float(delta[r]), 0.1, 0.5),
                                           Exponential(1.0, 0.1, 0.5))
                for r, j in enumerate(mats.order)})
    ratio = admissible_ratios(fake)[target]
    assert ratio == pytest.approx(comp / norm, rel=1e-12)
    assert ratio >= 1 - 1e-12


def test_paper16_admissible_ratios(paper):
    _, d = paper
    assert set(d.admissible_ratio) == set(d.scenario.agent_ids)
    assert all(r >= 1 for r in d.admissible_ratio.values())
    # Each ratio is the componentwise bound's uniform rho over eq. (15)'s, from the
    # design's own M_j and delta(0), computed here from their definitions.
    for target, mats in d.matrices.items():
        delta = np.array([d.bounds[(j, target)].delta.v0 for j in mats.order])
        comp = np.min(delta / np.abs(mats.M_inv).sum(axis=1))
        norm = mats.min_eigenvalue() * delta.min() / math.sqrt(len(mats.order))
        assert d.admissible_ratio[target] == pytest.approx(comp / norm, rel=1e-9), target


# --------------------------------------------------------------------------------------
# Hand-set values are checked, not trusted
# --------------------------------------------------------------------------------------


def test_hand_set_rho_max_above_rho_opt_is_reported():
    text = with_funnel(paper_text(), 3, "rho_max = 9.0")   # rho_opt of phi_3 is 7.05
    d = designs.design(scenarios.loads(text))
    assert not d.ok
    failed = [(c.condition, c.subject) for c in d.failures()]
    assert ("0 < rho_max < rho_opt", "phi_3") in failed
    assert all(subject in ("phi_3", "all tasks") or subject.startswith("phi_3 ")
               for _, subject in failed), failed


def test_hand_set_gamma0_too_small_breaks_assumption_9():
    # phi_16 starts at rho(0) = -59.2 with rho_max = 3.525: it needs Gamma(0) > 62.8.
    text = with_funnel(paper_text(), 16, "gamma0 = [10.0]")
    d = designs.design(scenarios.loads(text))
    assert not d.ok
    failed = {(c.condition, c.subject) for c in d.failures()}
    assert ("Assumption 10: -Gamma(0) < rho_hat(0) - rho_max", "phi_16") in failed
    (check,) = [c for c in d.failures() if c.subject == "phi_16"
                and c.condition.startswith("Assumption 10: -Gamma")]
    task = d.tasks[16]
    assert task.conjuncts[0].gamma.v0 == 10.0
    assert check.margin == pytest.approx(task.rho_init - task.rho_max + d.Gamma_bar(16, 0.0))


PAPER_BOUNDS_2_5 = """
[[design.observers]]
estimator = 2
target = 5
delta0 = 5.684
delta_inf = 0.209
rho0 = 0.104
rho_inf = 0.004
l = 0.5
"""


@pytest.fixture(scope="module")
def paper_bounds():
    """paper16 with the paper's published bounds for agent 2's estimate of agent 5."""
    s = scenarios.loads(with_observers(paper_text(), PAPER_BOUNDS_2_5))
    return s, designs.design(s)


def test_paper_published_bounds_for_agent_2_estimating_5_hold_eq10_with_slack(paper_bounds):
    s, d = paper_bounds
    b = d.bounds[(2, 5)]
    assert (b.delta.v0, b.delta.vinf, b.delta.l) == (5.684, 0.209, 0.5)
    assert (b.rho.v0, b.rho.vinf, b.rho.l) == (0.104, 0.004, 0.5)
    # delta ~ 5.475 e^-0.5t + 0.209 and rho ~ 0.1 e^-0.5t + 0.004, as printed.
    assert b.delta(0.0) - b.delta.vinf == pytest.approx(5.475)
    assert b.rho(0.0) - b.rho.vinf == pytest.approx(0.1)
    mats = d.matrices[5]
    row = mats.order.index(2)
    A = np.abs(mats.M_inv)
    assert A[row].sum() == pytest.approx(1.0)   # MEASUREMENTS.md: eq. (14) admits rho = delta
    grid = np.linspace(0.0, s.horizon, 501)
    rho = np.array([d.bounds[(j, 5)].rho(grid) for j in mats.order])
    ratio = b.delta(grid) / (A[row] @ rho)
    print(f"delta / sum_r |M_5^-1|_(2,r) rho_r over [0, {s.horizon}]: "
          f"{ratio.max():.1f} at t=0 down to {ratio.min():.1f}")
    # The other estimators of 5 keep their designed (larger) rho, so this row has less
    # slack than with the paper's rho everywhere, but eq. (14) still holds with room.
    assert ratio.min() > 2
    # With every estimator of 5 at the paper's rho, the slack is the 52-55x of MEASUREMENTS.md.
    paper_rho = Exponential(0.104, 0.004, 0.5)(grid)
    uniform = b.delta(grid) / (A[row].sum() * paper_rho)
    assert 52 < uniform.min() and uniform.max() < 55
    (eq10,) = [c for c in d.checks if c.condition.startswith("eq. (14)")
               and c.subject == "estimates of 5"]
    assert eq10.ok


def test_hand_set_bounds_leave_the_designed_estimates_satisfying_assumption_10(paper_bounds):
    """Only (2, 5) is hand-set; every other estimate of 5 is designed and drawn by the library,
    so Assumption 10 (|xi(0)| < rho(0)) must hold for them (the paper initialises every
    estimate so that it does)."""
    s, d = paper_bounds
    x0 = initial_states(s)
    mats = d.matrices[5]
    xi0 = initial_disagreement(d, 5, x0)
    violations = {j: (float(np.max(np.abs(xi0[r]))), float(d.bounds[(j, 5)].rho.v0))
                  for r, j in enumerate(mats.order)
                  if not np.all(np.abs(xi0[r]) < d.bounds[(j, 5)].rho.v0)}
    assert violations == {}, (
        f"designed estimates of agent 5 start outside their funnel, "
        f"estimator: (max|xi(0)|, rho(0)) = {violations}")


def test_hand_set_observer_bounds_for_every_estimator_are_used_and_checked():
    """All nine estimators of 5 at the paper's rho: the draw uses them and Assumption 10 holds."""
    s0 = scenarios.load(PAPER16)
    order = graphs.estimators(s0.comm_graph(), 5, 3)
    table = "\n".join(
        f"[[design.observers]]\nestimator = {j}\ntarget = 5\nrho0 = 0.104\nrho_inf = 0.004\n"
        f"l = 0.5\n" for j in order)
    d = designs.design(scenarios.loads(with_observers(paper_text(), table)))
    mats = d.matrices[5]
    for j in order:
        assert (d.bounds[(j, 5)].rho.v0, d.bounds[(j, 5)].rho.vinf) == (0.104, 0.004)
    xi0 = initial_disagreement(d, 5, initial_states(d.scenario))
    assert np.all(np.abs(xi0) < 0.104)
    # delta from eq. (14) with equality: row sums of |M_5^-1| times the common rho.
    rows = np.abs(mats.M_inv).sum(axis=1)
    for r, j in enumerate(mats.order):
        assert d.bounds[(j, 5)].delta.v0 == pytest.approx(rows[r] * 0.104, rel=1e-12)
    relevant = [c for c in d.checks
                if c.subject == "estimates of 5" or c.subject.startswith("xi_5^")]
    assert len(relevant) == 1 + len(order)
    assert all(c.ok for c in relevant), [c for c in relevant if not c.ok]


# --------------------------------------------------------------------------------------
# Determinism of the initial estimates
# --------------------------------------------------------------------------------------


def test_design_is_deterministic_and_seeded(paper):
    s, d = paper
    # verify=False: the initial estimates are drawn before any check (Step C lowers
    # no rho_max of the case study, and would not change them if it did)
    again = designs.design(scenarios.load(PAPER16), verify=False)
    assert again.initial_estimates.keys() == d.initial_estimates.keys()
    for key, value in d.initial_estimates.items():
        np.testing.assert_array_equal(again.initial_estimates[key], value)
    other = designs.design(s.replace(seed=s.seed + 1), verify=False)
    differs = [key for key, value in d.initial_estimates.items()
               if not np.array_equal(other.initial_estimates[key], value)]
    assert len(differs) == len(d.initial_estimates)
    # The other seed still satisfies Assumption 10.
    assert not [c for c in other.failures() if c.condition.startswith("Assumption 10: |xi(0)|")]


def test_initial_draw_does_not_depend_on_target_order(paper):
    s, d = paper
    x0 = initial_states(s)
    rho0 = {key: b.rho.v0 for key, b in d.bounds.items()}
    forward = draw_initial_estimates(d.matrices, rho0, x0, s.seed, s.design.init_fraction)
    backward = draw_initial_estimates(dict(reversed(list(d.matrices.items()))), rho0, x0,
                                      s.seed, s.design.init_fraction)
    for key in forward:
        np.testing.assert_array_equal(forward[key], backward[key])


def test_the_initial_draw_keeps_assumption_10_and_the_worst_signs_sit_on_its_bound(paper):
    """Assumption 10 (the start): xi(0) = M_i (x_hat(0) - x(0)), stacked over target i's
    estimators, lies within fraction * rho(0) in every component; the random draw uses
    the room (not a zero error), and with every sign +1 every component is at its bound."""
    s, d = paper
    x0 = initial_states(s)
    rho0 = {key: b.rho.v0 for key, b in d.bounds.items()}
    fraction = s.design.init_fraction
    drawn = draw_initial_estimates(d.matrices, rho0, x0, s.seed, fraction)
    ones = {i: np.ones_like(x) for i, x in x0.items()}
    worst = draw_initial_estimates(d.matrices, rho0, x0, s.seed, fraction, signs=ones)
    checked = 0
    for target, mats in d.matrices.items():
        if not mats.order:
            continue
        bound = fraction * np.array([rho0[(j, target)] for j in mats.order])[:, None]
        err = np.array([drawn[(j, target)] - x0[target] for j in mats.order])
        xi = mats.M @ err
        assert np.all(np.abs(xi) <= bound * (1 + 1e-12)), target
        assert np.any(np.abs(err) > 1e-3 * bound), target  # a draw, not x(0) itself
        at_bound = mats.M @ np.array([worst[(j, target)] - x0[target] for j in mats.order])
        np.testing.assert_allclose(at_bound, np.broadcast_to(bound, at_bound.shape),
                                   rtol=1e-9)
        checked += 1
    assert checked == len({t for (_, t) in d.bounds})  # every target with an estimator


@pytest.mark.parametrize("source", ["paper16", "goals-8-12"])
def test_a_lowered_tick_samples_every_time_of_record_and_is_the_largest_certified(source,
                                                                                 paper):
    """Where the scenario's tick is not certified, the run's tick is the largest certified
    one that puts the horizon, every window's ends and every fault's on a tick: the case
    study at 1/140 s; a generated scenario whose design narrows F[4.5, 6.5] to the instant
    6.5 s, at 1/114 s (a tick of 1/113 s would sample no instant of that window)."""
    from swarm_runtime.core.scenarios import generate, scenario
    from swarm_runtime.core import sim
    from swarm_runtime.core.design.tick import times_of_record
    if source == "paper16":
        d = paper[1]
    else:
        d = designs.design(scenario.loads(generate.random_scenario(8, seed=12, tasks="goals")))
    tick, asked = d.scenario.tick, d.requested_tick
    assert asked == pytest.approx(0.01) and tick <= d.tick_certified < asked
    counts = [x / tick for x in times_of_record(d)]
    assert all(abs(c - round(c)) < 1e-6 for c in counts), counts
    grid = tick * math.gcd(*[round(c) for c in counts if round(c) > 0])
    assert grid / (round(grid / tick) - 1) > d.tick_certified  # one fewer: not certified
    if source != "paper16":
        assert any(t.window[0] == t.window[1] for t in d.tasks.values())
        v = sim.verdict(sim.run_lockstep(d), d)
        assert all(t.evaluated for t in v.tasks) and v.ok


def test_the_tick_rule_at_its_edges():
    """certified_timing: a certificate that is an exact divisor of the grid is itself the
    tick; one that is not a positive number lowers nothing (the tick check then refuses);
    no tick needs more than MAX_TICKS over the horizon; times past the horizon, or off
    the scenario's grid, set no grid."""
    from swarm_runtime.core.design.tick import certified_timing
    from swarm_runtime.core.scenarios.scenario import MAX_TICKS
    assert certified_timing(0.01, 0.001, 1 / 196, [5.0], 5.0)[0] == 5.0 / 980
    for bad in (0.0, -1e-3, math.nan):
        assert certified_timing(0.01, 0.001, bad, [5.0], 5.0) == (0.01, 0.001)
    tick, substep = certified_timing(0.01, 0.001, 1e-9, [5.0], 5.0)
    assert 5.0 / tick == pytest.approx(MAX_TICKS) and substep == tick  # 1 ms > the tick
    # A lowered tick keeps the substep (the largest step up to it that divides the tick),
    # not the count: 10 ms in 1 ms steps, lowered to 1/140 s, is 8 steps of 0.89 ms.
    tick, substep = certified_timing(0.01, 0.001, 1 / 140, [5.0], 5.0)
    assert tick == 1 / 140 and substep == pytest.approx(tick / 8) and substep <= 0.001
    tick, substep = certified_timing(10.0, 0.001, 1 / 140, [5.0], 5.0)
    assert substep == pytest.approx(tick / 8)
    # 5.37 (a window's end past the 5 s horizon) and 2.0031 (off the 10 ms grid) ignored:
    assert certified_timing(0.01, 0.001, 1 / 140, [5.0, 4.0, 5.37, 2.0031, 1e300],
                            5.0)[0] == 1 / 140
    # A fault on the grid (0.35 s to 0.85 s) makes the grid 0.05 s, not 2 s: the same
    # tick to the bit (a live-injected fault, replayed into the reference, relied on it).
    assert certified_timing(0.01, 0.001, 1 / 140, [2.0, 0.35, 0.85], 2.0)[0] == 1 / 140
