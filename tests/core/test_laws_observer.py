"""Tests of core.laws: the observer of eqs. (10)-(18), its sampled step and closed loop."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from scipy import optimize

from helpers import random_connected_graph
from swarm_runtime.core import design as designs
from swarm_runtime.core import graph as graphs
from swarm_runtime.core.scenarios import scenario as scenarios
from swarm_runtime.core.laws import (disagreement, observer_rate, observer_step, observer_update,
                                     transform, transform_jacobian)

FAST = settings(max_examples=60)
FEW = settings(max_examples=12)

# `paper` (the case study and its design) is the session fixture of conftest.py.


def xi_from_definition(graph, target, estimates, x_target, k, relay=True):
    """xi_target^j of eq. (10) for every estimator j, through ``laws.disagreement``."""
    out = {}
    for j in graphs.estimators(graph, target, k, relay):
        peers, h = graphs.disagreement_sources(graph, target, j, k, relay)
        out[j] = disagreement(estimates[j], [estimates[l] for l in peers], [x_target] * h)
    return out


# --------------------------------------------------------------------------------------
# Disagreement, eq. (10) = eq. (11)
# --------------------------------------------------------------------------------------


def test_disagreement_equals_M_times_error_for_every_target_of_paper16(paper):
    s, d = paper
    comm = s.comm_graph()
    rng = np.random.default_rng(16)
    checked = 0
    for target in s.agent_ids:
        mats = graphs.khop_matrices(comm, target, d.k, s.relay)
        if not mats.order:
            continue
        x = rng.normal(size=3) * 4.0
        est = {j: x + rng.normal(size=3) for j in mats.order}
        xi = xi_from_definition(comm, target, est, x, d.k, s.relay)
        x_tilde = np.array([est[j] - x for j in mats.order])
        expected = mats.M @ x_tilde
        got = np.array([xi[j] for j in mats.order])
        np.testing.assert_allclose(got, expected, rtol=0, atol=1e-12)
        checked += 1
    assert checked == 16  # every agent of the case study has a 3-hop neighbourhood


def test_disagreement_degree_is_the_diagonal_of_M(paper):
    """xi is affine in the own estimate with slope |peers| + h = (M_i)_jj (what observer_step
    uses)."""
    s, d = paper
    comm = s.comm_graph()
    for target in s.agent_ids:
        mats = graphs.khop_matrices(comm, target, d.k, s.relay)
        for r, j in enumerate(mats.order):
            peers, h = graphs.disagreement_sources(comm, target, j, d.k, s.relay)
            assert len(peers) + h == mats.M[r, r]


@FAST
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(4, 11), extra=st.floats(0.0, 0.4),
       k=st.integers(2, 4), relay=st.booleans())
def test_disagreement_equals_M_times_error_on_random_graphs(seed, n, extra, k, relay):
    rng = np.random.default_rng(seed)
    g = random_connected_graph(rng, n, extra)
    target = int(rng.integers(1, n + 1))
    mats = graphs.khop_matrices(g, target, k, relay)
    assume(mats.order)
    x = rng.normal(size=2)
    est = {j: x + rng.normal(size=2) for j in mats.order}
    xi = xi_from_definition(g, target, est, x, k, relay)
    x_tilde = np.array([est[j] - x for j in mats.order])
    np.testing.assert_allclose(np.array([xi[j] for j in mats.order]), mats.M @ x_tilde,
                               rtol=0, atol=1e-12)


# --------------------------------------------------------------------------------------
# T and J_T (eq. 16)
# --------------------------------------------------------------------------------------


def test_transform_at_zero_and_known_values():
    assert transform(0.0) == 0.0
    assert transform_jacobian(0.0) == 2.0
    # T(e) = 2 artanh(e): T(tanh(s / 2)) = s.
    s = np.linspace(-20.0, 20.0, 81)
    np.testing.assert_allclose(transform(np.tanh(0.5 * s)), s, rtol=1e-9, atol=1e-12)


@FAST
@given(e=st.floats(-0.999, 0.999))
def test_transform_is_odd_and_increasing(e):
    assert transform(-e) == pytest.approx(-transform(e), abs=1e-15)
    assert transform_jacobian(-e) == transform_jacobian(e)
    assert transform_jacobian(e) >= 2.0
    assert transform(min(e + 1e-4, 0.9999)) > transform(e)


@FAST
@given(e=st.floats(-0.99, 0.99))
def test_transform_jacobian_is_the_derivative(e):
    h = 1e-6
    fd = (transform(e + h) - transform(e - h)) / (2 * h)
    assert transform_jacobian(e) == pytest.approx(fd, rel=1e-6)


# --------------------------------------------------------------------------------------
# observer_step: backward Euler with the neighbours held
# --------------------------------------------------------------------------------------

observer_cases = dict(
    ratio=st.floats(-1e4, 1e4),           # xi / rho+, far outside (-1, 1) included
    rho=st.floats(1e-3, 10.0),
    dt=st.floats(1e-6, 0.1),
    degree=st.integers(1, 8),
)


def _independent_root(target: float, c: float) -> float:
    """eps with tanh(eps/2) + c (1 + cosh eps) eps = target, by brentq (not the library's
    Newton)."""
    if target == 0.0:
        return 0.0

    def f(x):
        return np.tanh(0.5 * x) + c * (1.0 + np.cosh(x)) * x - abs(target)

    hi = 1.0
    while f(hi) < 0:
        hi *= 2.0
    root = optimize.brentq(f, 0.0, hi, xtol=1e-300, rtol=4 * np.finfo(float).eps, maxiter=500)
    return float(np.sign(target) * root)


@FAST
@given(**observer_cases)
def test_observer_step_solves_the_implicit_equation(ratio, rho, dt, degree):
    xi = np.array([ratio * rho, -ratio * rho, 0.37 * rho, 0.0])
    own = np.zeros(4)  # no cancellation in own - x_new: the residual is measured exactly
    x_new, e_next = observer_step(own, xi, degree, rho, dt)
    assert np.all(np.abs(e_next) < 1.0)
    c = dt * degree / rho**2
    # x_new = own - dt/rho J(e+)T(e+): the library's J(e+)T(e+) is (own - x_new) rho / dt.
    jt = (own - x_new) * rho / dt
    residual = e_next + c * jt - xi / rho
    assert np.all(np.abs(residual) <= 1e-12 * np.maximum(1.0, np.abs(xi / rho)))
    # ... and it is J(e)T(e) at e = e_next (checked where that product is well conditioned).
    ok = np.abs(e_next) < 1 - 1e-6
    np.testing.assert_allclose(jt[ok], (transform_jacobian(e_next) * transform(e_next))[ok],
                               rtol=1e-8, atol=1e-12)
    # The same root, found independently.
    for comp in range(4):
        eps = _independent_root(float(xi[comp] / rho), c)
        assert e_next[comp] == pytest.approx(np.tanh(0.5 * eps), abs=1e-12)
        assert jt[comp] == pytest.approx((1 + np.cosh(eps)) * eps, rel=1e-9, abs=1e-12)


@FAST
@given(**observer_cases, own_scale=st.floats(0.0, 10.0), seed=st.integers(0, 2**16))
def test_observer_step_is_consistent_with_the_held_neighbour_disagreement(
        ratio, rho, dt, degree, own_scale, seed):
    """x_new = own - dt/rho+ J(e+)T(e+), e+ = (xi - degree (own - x_new)) / rho+."""
    rng = np.random.default_rng(seed)
    own = own_scale * rng.normal(size=3)
    xi = rho * np.array([ratio, -0.5 * ratio, rng.uniform(-0.99, 0.99)])
    x_new, e_next = observer_step(own, xi, degree, rho, dt)
    e_plus = (xi - degree * (own - x_new)) / rho
    # The actual held-neighbour disagreement after the step is the predicted one, up to
    # the rounding of own - x_new ...
    scale = 1e-12 * np.maximum(1.0, np.abs(xi / rho)) + 4e-16 * degree * np.abs(own) / rho
    assert np.all(np.abs(e_plus - e_next) <= scale)
    # ... which lies inside (-1, 1); so does the actual one wherever that rounding cannot
    # carry it across +-1 (xi / rho = 7289 with dt = 1e-6 puts e+ 5e-11 from 1, and the
    # rounding of a 6e4 step is 2e-11 there).
    assert np.all(np.abs(e_next) < 1.0)
    clear = 1.0 - np.abs(e_next) > scale
    assert np.all(np.abs(e_plus[clear]) < 1.0)
    # J(e)T(e) at e = e+ is the step taken. The rounding of e+ (at most ``scale``) enters
    # through d(JT)/de = J'T + J^2, large near |e| = 1: the tolerance follows it.
    jt_taken = (own - x_new) * rho / dt
    J, T = transform_jacobian(e_plus), transform(e_plus)
    jt = J * T
    slope = np.abs(4 * e_plus / (1 - e_plus**2) ** 2 * T) + J**2
    tol = 2 * slope * scale + 1e-10 * np.abs(jt) + 4e-16 * np.abs(own) * rho / dt
    assert np.all(np.abs(jt_taken - jt) <= tol)


@FEW
@given(seed=st.integers(0, 2**31 - 1), rows=st.integers(1, 6))
def test_observer_step_rows_are_independent_targets(seed, rows):
    """An agent steps all its targets at once: row m with its own degree and rho(t_k+1)."""
    rng = np.random.default_rng(seed)
    own = rng.normal(size=(rows, 3))
    rho = 10 ** rng.uniform(-2, 0, size=rows)
    xi = rho[:, None] * rng.uniform(-3, 3, size=(rows, 3))
    degree = rng.integers(1, 6, size=rows)
    x_new, e_next = observer_step(own, xi, degree, rho, 0.01)
    assert x_new.shape == e_next.shape == (rows, 3)
    for m in range(rows):
        x_m, e_m = observer_step(own[m], xi[m], int(degree[m]), float(rho[m]), 0.01)
        np.testing.assert_allclose(x_new[m], x_m, rtol=1e-13, atol=1e-15)
        np.testing.assert_allclose(e_next[m], e_m, rtol=1e-13, atol=1e-15)


@FEW
@given(seed=st.integers(0, 2**31 - 1), rows=st.integers(1, 6))
def test_observer_update_is_disagreement_then_observer_step_to_the_bit(seed, rows):
    """The agent's tick (one compiled pass over all targets) is eq. (10) row by row,
    then one step of eq. (18): the same floats, not only close ones."""
    rng = np.random.default_rng(seed)
    own = rng.normal(size=(rows, 3))
    counts = rng.integers(1, 5, size=rows)
    sources = [own[r] + rng.normal(scale=0.1, size=3) for r in range(rows)
               for _ in range(counts[r])]
    starts = [0, *np.cumsum(counts).tolist()]
    rho = 10 ** rng.uniform(-1, 0.5, size=rows)
    new, xi = observer_update(own, sources, starts, rho, 0.01)
    for r in range(rows):
        expected = disagreement(own[r], sources[starts[r]:starts[r + 1]], [])
        assert np.array_equal(xi[r], expected)
        stepped, _ = observer_step(own[r], expected, float(counts[r]), float(rho[r]), 0.01)
        assert np.array_equal(new[r], stepped)


def test_observer_step_with_huge_disagreement_stays_inside():
    """|xi| >> rho (e.g. a restarted agent): the step is finite and e+ is strictly inside."""
    for ratio in (1e2, 1e4, 1e6):
        for dt in (1e-4, 1e-2):
            xi = np.array([ratio, -ratio]) * 0.01
            x_new, e_next = observer_step(np.zeros(2), xi, 3, 0.01, dt)
            assert np.all(np.isfinite(x_new))
            assert np.all(np.abs(e_next) < 1.0)
            # It moves the estimate against the disagreement.
            assert x_new[0] < 0 < x_new[1]


@FAST
@given(e=st.floats(-0.95, 0.95).filter(lambda v: abs(v) > 0.05), rho=st.floats(0.01, 2.0),
       degree=st.integers(1, 6))
def test_observer_step_matches_explicit_euler_to_first_order(e, rho, degree):
    """As dt -> 0, backward and forward Euler differ by dt^2 deg/rho^3 (JT)'(e) JT(e) + O(dt^3)."""
    xi = np.array([e * rho])
    own = np.zeros(1)
    jt = transform_jacobian(e) * transform(e)
    djt = 4 * e / (1 - e * e) ** 2 * transform(e) + transform_jacobian(e) ** 2
    leading = degree / rho**3 * djt * jt
    ratios = []
    for c in (1e-4 / djt, 1e-5 / djt):  # dt small against the local stiffness c (JT)'(e)
        dt = c * rho**2 / degree
        x_be, _ = observer_step(own, xi, degree, rho, dt)
        x_fe = own + dt * observer_rate(xi, rho)
        # First order: the two agree to O(dt^2), relative to the step itself.
        assert abs(x_be[0] - x_fe[0]) <= 1e-3 * abs(x_fe[0] - own[0])
        ratios.append((x_be[0] - x_fe[0]) / dt**2)
    for r in ratios:
        assert r == pytest.approx(leading, rel=5e-3)


def test_observer_rate_is_eq_15():
    xi, rho = np.array([0.3, -0.1, 0.0]), 0.5
    e = xi / rho
    expected = -(2 / (1 - e**2)) * np.log((1 + e) / (1 - e)) / rho
    np.testing.assert_allclose(observer_rate(xi, rho), expected, rtol=1e-14)


# --------------------------------------------------------------------------------------
# Closed observer loop: |xi| < rho at every tick
# --------------------------------------------------------------------------------------


@FEW
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(5, 10), extra=st.floats(0.0, 0.3),
       k=st.integers(2, 3), rho_inf=st.floats(0.05, 0.5), decay=st.floats(0.2, 2.0),
       dt=st.sampled_from([0.002, 0.005, 0.01]))
def test_sampled_observer_keeps_the_disagreement_inside_its_funnel(
        seed, n, extra, k, rho_inf, decay, dt):
    rng = np.random.default_rng(seed)
    g = random_connected_graph(rng, n, extra)
    candidates = [i for i in g.nodes if graphs.estimators(g, i, k)]
    assume(candidates)
    target = int(rng.choice(candidates))
    mats = graphs.khop_matrices(g, target, k)
    order = mats.order
    rho = designs.Exponential(rng.uniform(1.0, 3.0) * rho_inf, rho_inf, decay)
    sources = {j: graphs.disagreement_sources(g, target, j, k) for j in order}
    degree = {j: len(p) + h for j, (p, h) in sources.items()}
    h_max = max(h for _, h in sources.values())
    # True state: smooth and slow, at most 2% of rho_inf per tick through the relays.
    speed = 0.02 * rho_inf / (dt * max(h_max, 1))
    omega = rng.uniform(0.3, 1.5, size=2)
    phase = rng.uniform(0, 2 * np.pi, size=2)
    x0 = rng.normal(size=2)

    def true_state(t):
        return x0 + speed / omega * np.sin(omega * t + phase)

    # Assumption 10 as the design draws it: xi(0) = f rho(0) U(-1, 1), x_hat(0) = x(0) + M^-1 xi(0),
    # f = init_fraction = 0.5. (Every estimator steps at once with its neighbours held, so
    # the tick-1 xi is not the predicted one: from |xi(0)| near rho(0) and a stiff tick,
    # dt M_jj / rho^2 of order 1-10, it can leave the funnel at tick 1.)
    fraction = scenarios.DesignSpec().init_fraction
    assert 0 < fraction <= 0.5
    xi0 = fraction * rho.v0 * rng.uniform(-1, 1, size=(len(order), 2))
    err = np.linalg.solve(mats.M, xi0)
    est = {j: true_state(0.0) + err[r] for r, j in enumerate(order)}
    worst = 0.0
    steps = int(round(2.0 / dt))
    for tick in range(steps + 1):
        t = tick * dt
        x = true_state(t)
        xi = xi_from_definition(g, target, est, x, k)
        ratio = max(float(np.max(np.abs(v))) for v in xi.values()) / float(rho(t))
        worst = max(worst, ratio)
        assert ratio < 1.0, f"|xi| / rho = {ratio:.3f} at tick {tick}"
        # Every estimator steps from tick-k data, its neighbours held.
        rho_next = float(rho(t + dt))
        est = {j: observer_step(est[j], xi[j], degree[j], rho_next, dt)[0] for j in order}
    assert worst > 0.0
