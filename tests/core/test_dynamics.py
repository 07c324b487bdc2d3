"""Tests of core.dynamics: the omni robot's g_i, the printed coupling f_i, the disturbance.

Known answers: g g^T of the case-study robot in closed form, the sign of the coupling as
printed in the paper, and the bounds the disturbance promises (|w| <= amplitude, a
derivative bounded by 2 pi f_max amplitude, a pure function of the seed).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from helpers import FAST  # noqa: E402 - tests/ is on sys.path

from swarm_runtime.core.scenarios import scenario as scenarios
from swarm_runtime.core.dynamics import Disturbance, SwarmModel, omni_B, rotation
from swarm_runtime.core.scenarios.scenario import AgentSpec, CouplingSpec, DisturbanceSpec

from helpers import PAPER16  # noqa: E402 - the shared path


@pytest.fixture(scope="module")
def paper():
    s = scenarios.load(PAPER16)
    return s, SwarmModel.build(s.agents, s.coupling)


def omni_agent(i, R, L, x0=(0.0, 0.0, 0.0)):
    return AgentSpec(id=i, x0=tuple(x0), model="omni", R=R, L=L)


# --------------------------------------------------------------------------------------
# Input matrix of the omni robot: g = A(theta) (B^T)^-1 R
# --------------------------------------------------------------------------------------


@FAST
@given(R=st.floats(0.02, 0.2), L=st.floats(0.05, 0.5), theta=st.floats(-10.0, 10.0))
def test_omni_g_gT_is_diagonal_with_position_block_2R2_over_3(R, L, theta):
    """B B^T = diag(3/2, 3/2, 3 L^2), so g g^T = R^2 A diag(2/3, 2/3, 1/(3L^2)) A^T
    = diag(2R^2/3, 2R^2/3, R^2/(3L^2)) for every heading (MEASUREMENTS.md)."""
    model = SwarmModel.build((omni_agent(1, R, L),), CouplingSpec())
    x = np.array([0.3, -0.2, theta])
    g = model.input_matrix_of(0, x)
    np.testing.assert_allclose(g, rotation(theta) @ np.linalg.inv(omni_B(L).T) * R,
                               rtol=1e-12, atol=1e-15)
    ggT = g @ g.T
    np.testing.assert_allclose(ggT[:2, :2], (2 * R * R / 3) * np.eye(2), rtol=1e-10,
                               atol=1e-14)
    np.testing.assert_allclose(ggT, np.diag([2 * R * R / 3, 2 * R * R / 3, R * R / (3 * L * L)]),
                               rtol=1e-10, atol=1e-14)
    # Assumption 1(ii): g g^T positive definite.
    assert np.linalg.eigvalsh(ggT)[0] > 0


def test_omni_B_is_the_papers_matrix():
    L = 0.2
    c, s = math.cos(math.pi / 6), math.sin(math.pi / 6)
    np.testing.assert_allclose(omni_B(L), [[0, c, -c], [-1, s, s], [L, L, L]])
    # Body velocity from the wheel speeds: B^T v_body = R u; a pure rotation (u = 1,1,1)
    # turns the robot at R/L per unit wheel speed without moving it.
    model = SwarmModel.build((omni_agent(1, 0.05, L),), CouplingSpec())
    v = model.input_matrix_of(0, np.array([0.0, 0.0, 0.7])) @ np.ones(3)
    np.testing.assert_allclose(v, [0.0, 0.0, 0.05 / L], atol=1e-15)


def test_paper16_input_matrices(paper):
    s, model = paper
    rng = np.random.default_rng(0)
    X = np.array([a.x0 for a in s.agents], dtype=float)
    X[:, 2] = rng.uniform(-np.pi, np.pi, size=len(s.agents))
    G = model.input_matrix(X)
    assert G.shape == (16, 3, 3)
    for r, a in enumerate(s.agents):
        np.testing.assert_allclose(G[r], model.input_matrix_of(r, X[r]), rtol=1e-14, atol=1e-17)
        ggT = G[r] @ G[r].T
        np.testing.assert_allclose(ggT[:2, :2], 2 * a.R**2 / 3 * np.eye(2), rtol=1e-10,
                                   atol=1e-15)
        assert np.linalg.eigvalsh(ggT)[0] > 0
        # MEASUREMENTS.md: 0.0017 .. 0.0067 for R in [0.05, 0.1] m.
        assert 0.0016 < ggT[0, 0] < 0.0067


def test_single_integrator_input_matrix_is_identity_in_a_padded_swarm():
    agents = (omni_agent(1, 0.1, 0.2),
              AgentSpec(id=2, x0=(1.0, 2.0), model="single_integrator", dim=2))
    model = SwarmModel.build(agents, CouplingSpec())
    assert model.n == 3
    g = model.input_matrix(np.array([[0.0, 0.0, 1.0], [1.0, 2.0, 0.0]]))[1]
    np.testing.assert_array_equal(g[:2, :2], np.eye(2))
    np.testing.assert_array_equal(g[2], 0.0)
    np.testing.assert_array_equal(g[:, 2], 0.0)


# --------------------------------------------------------------------------------------
# The coupling f_i, with the sign printed in the paper
# --------------------------------------------------------------------------------------


def _pairwise_spread_rate(P, V):
    """d/dt sum_{i<j} |p_i - p_j|^2 for velocities V."""
    N = len(P)
    total = 0.0
    for i in range(N):
        for j in range(i + 1, N):
            total += 2 * np.dot(P[i] - P[j], V[i] - V[j])
    return total


@FAST
@given(seed=st.integers(0, 2**31 - 1), N=st.integers(2, 12), gain=st.floats(0.01, 2.0),
       spread=st.floats(0.01, 20.0))
def test_coupling_as_printed_pulls_the_robots_together(seed, N, gain, spread):
    rng = np.random.default_rng(seed)
    agents = tuple(omni_agent(i + 1, 0.1, 0.2) for i in range(N))
    model = SwarmModel.build(agents, CouplingSpec(gain=gain, sign=-1.0, epsilon=1e-4))
    X = np.c_[rng.normal(size=(N, 2)) * spread, rng.uniform(-3, 3, size=N)]
    F = model.coupling(X)
    assert np.all(F[:, 2] == 0.0)  # only the position rows
    rate = _pairwise_spread_rate(X[:, :2], F[:, :2])
    # Equal gains: the rate is -2 N k sum_{i<j} d^2 / (d + eps) < 0.
    d = np.linalg.norm(X[:, None, :2] - X[None, :, :2], axis=-1)
    iu = np.triu_indices(N, 1)
    expected = -2 * N * gain * np.sum(d[iu] ** 2 / (d[iu] + 1e-4))
    assert rate < 0
    assert rate == pytest.approx(expected, rel=1e-9)
    # With sign +1 the same term pushes them apart.
    repel = SwarmModel.build(agents, CouplingSpec(gain=gain, sign=1.0, epsilon=1e-4))
    assert _pairwise_spread_rate(X[:, :2], repel.coupling(X)[:, :2]) == pytest.approx(-rate)


@FAST
@given(seed=st.integers(0, 2**31 - 1), N=st.integers(2, 12))
def test_coupling_magnitude_is_at_most_k_times_N_minus_1(seed, N):
    rng = np.random.default_rng(seed)
    gains = rng.uniform(0.0, 1.0, size=N)
    agents = tuple(AgentSpec(id=i + 1, x0=(0.0, 0.0, 0.0), model="omni",
                             coupling_gain=float(gains[i])) for i in range(N))
    model = SwarmModel.build(agents, CouplingSpec(gain=5.0))
    np.testing.assert_array_equal(model.gains, gains)
    # Clustered robots (some nearly on top of each other) as well as spread ones.
    X = np.c_[rng.normal(size=(N, 2)) * 10 ** rng.uniform(-5, 1), np.zeros(N)]
    F = model.coupling(X)
    norms = np.linalg.norm(F[:, :2], axis=1)
    assert np.all(norms <= gains * (N - 1) * (1 + 1e-12))


def test_coupling_of_two_robots_is_the_printed_formula():
    agents = (omni_agent(1, 0.1, 0.2), omni_agent(2, 0.1, 0.2))
    model = SwarmModel.build(agents, CouplingSpec(gain=0.1, sign=-1.0, epsilon=1e-4))
    X = np.array([[3.0, 4.0, 1.0], [0.0, 0.0, -1.0]])
    F = model.coupling(X)
    # f_1 = k (p1 - p2) / (|p1 - p2| + eps) = 0.1 [3, 4] / 5.0001; x1' = -f_1.
    np.testing.assert_allclose(F[0], [-0.3 / 5.0001, -0.4 / 5.0001, 0.0], rtol=1e-14)
    np.testing.assert_allclose(F[1], -F[0], rtol=1e-14)


def test_paper16_coupling_is_as_printed(paper):
    s, model = paper
    assert s.coupling.sign == -1.0 and s.coupling.gain == 0.1 and s.coupling.epsilon == 1e-4
    X = np.array([a.x0 for a in s.agents], dtype=float)
    F = model.coupling(X)
    assert _pairwise_spread_rate(X[:, :2], F[:, :2]) < 0
    assert np.all(np.linalg.norm(F[:, :2], axis=1) <= 0.1 * 15)
    # The rates with u = 0 and w = 0 are the coupling alone; with u they add g u.
    np.testing.assert_array_equal(model.rates(X, np.zeros_like(X), np.zeros_like(X)), F)
    U = np.random.default_rng(1).normal(size=X.shape)
    G = model.input_matrix(X)
    np.testing.assert_allclose(model.rates(X, U, np.zeros_like(X)),
                               F + np.einsum("kab,kb->ka", G, U), rtol=1e-14)


# --------------------------------------------------------------------------------------
# Disturbance
# --------------------------------------------------------------------------------------


def _disturbance(seed, spec=None, ids=tuple(range(1, 17)), dims=None):
    spec = spec or DisturbanceSpec(amplitude=1.5, components=4, min_frequency=0.05,
                                   max_frequency=1.0)
    dims = dims or [3] * len(ids)
    return Disturbance(spec, seed, ids, dims, max(dims))


def _trace(w, times):
    return np.array([w(t) for t in times])


def test_disturbance_is_bounded_on_a_long_dense_grid():
    w = _disturbance(seed=1)
    times = np.linspace(0.0, 200.0, 20001)
    W = _trace(w, times)
    assert W.shape == (len(times), 16, 3)
    assert np.max(np.abs(W)) <= 1.5
    # It uses its range: the bound is not vacuous.
    assert np.max(np.abs(W)) > 0.75


@FAST
@given(seed=st.integers(0, 2**32 - 1), amplitude=st.floats(0.0, 5.0),
       components=st.integers(1, 6), t=st.floats(0.0, 1e4))
def test_disturbance_bound_holds_for_any_spec(seed, amplitude, components, t):
    spec = DisturbanceSpec(amplitude=amplitude, components=components, min_frequency=0.0,
                           max_frequency=3.0)
    w = _disturbance(seed, spec, ids=(1, 2, 3), dims=[3, 2, 3])
    value = w(t)
    assert np.all(np.abs(value) <= amplitude * (1 + 1e-12) + 1e-300)  # subnormals round
    assert np.all(value[1, 2:] == 0.0)  # padding of the 2-dimensional agent


def test_disturbance_is_a_pure_function_of_the_seed():
    times = np.linspace(0.0, 20.0, 501)
    a = _trace(_disturbance(seed=7), times)
    b = _trace(_disturbance(seed=7), times)
    np.testing.assert_array_equal(a, b)
    c = _trace(_disturbance(seed=8), times)
    assert not np.allclose(a, c)
    # Each agent's signal depends on (seed, id) only, not on who else is in the swarm.
    alone = _trace(_disturbance(seed=7, ids=(5,), dims=[3]), times)
    np.testing.assert_array_equal(alone[:, 0], a[:, 4])
    # Agents differ from one another.
    assert not np.allclose(a[:, 0], a[:, 1])
    # Calling order does not matter (no hidden state).
    w = _disturbance(seed=7)
    late = w(13.0)
    np.testing.assert_array_equal(w(0.0), a[0])
    np.testing.assert_array_equal(w(13.0), late)


def test_disturbance_is_smooth_with_bounded_rate():
    """|dw/dt| <= 2 pi f_max amplitude, checked by central finite differences."""
    w = _disturbance(seed=3)
    h = 1e-5
    times = np.linspace(0.0, 60.0, 6001)
    rate = np.array([(w(t + h) - w(t - h)) / (2 * h) for t in times])
    bound = 2 * np.pi * 1.0 * 1.5
    assert np.max(np.abs(rate)) <= bound * (1 + 1e-6)
    # Smooth: the derivative itself changes little over a short step (bounded second derivative).
    second = np.array([(w(t + 1e-3) - 2 * w(t) + w(t - 1e-3)) / 1e-6 for t in times[::10]])
    assert np.max(np.abs(second)) <= (2 * np.pi * 1.0) ** 2 * 1.5 * (1 + 1e-3)


def test_paper16_disturbance_spec(paper):
    s, model = paper
    spec = s.disturbance
    assert spec.amplitude == 1.5  # w_i(t) in [-1.5, 1.5]
    w = Disturbance(spec, s.seed, model.ids, model.dims, model.n)
    W = _trace(w, np.linspace(0.0, s.horizon, 2001))
    assert np.max(np.abs(W)) <= 1.5


def test_one_robots_input_in_one_call_is_the_two_step_input_to_the_bit():
    """``SwarmModel.input_of`` (an agent's tick) against g_i(x_i) then eq. (34)'s
    ``control_input``, with and without the actuator bound, omni and single integrator."""
    from swarm_runtime.core.laws import control_input
    rng = np.random.default_rng(3)
    agents = (AgentSpec(1, (0.0, 0.0, 0.3), model="omni", R=0.07, L=0.2),
              AgentSpec(2, (1.0, 0.0), model="single_integrator", dim=2))
    model = SwarmModel.build(agents, CouplingSpec())
    for row in (0, 1):
        for u_max in (None, 0.5):
            x = rng.normal(size=model.n)
            terms = rng.normal(size=model.n) * 10
            want = control_input(model.input_matrix_of(row, x), terms, u_max)
            assert np.array_equal(model.input_of(row, x, terms, u_max), want)


def test_the_coupling_over_each_pair_once_is_the_all_pairs_sum_to_the_bit():
    """kernels.plant.coupling visits each pair once and gives j minus i's term; a plain loop
    over every (i, j), in the order j = 0, 1, ..., must give the same bits."""
    from swarm_runtime.core import kernels
    rng = np.random.default_rng(5)
    for N in (1, 2, 9, 23):
        for _ in range(20):
            X = rng.normal(size=(N, 3)) * rng.uniform(1e-3, 1e3)
            gains = rng.uniform(0.0, 1.0, N)
            want = np.zeros((N, 3))
            for i in range(N):
                fx = fy = 0.0
                for j in range(N):
                    dx, dy = X[i, 0] - X[j, 0], X[i, 1] - X[j, 1]
                    w = 1.0 / (math.sqrt(dx * dx + dy * dy) + 1e-4)
                    fx += dx * w
                    fy += dy * w
                want[i, :2] = -1.0 * gains[i] * fx, -1.0 * gains[i] * fy
            got = np.empty((N, 3))
            kernels.plant.coupling(X, gains, -1.0, 1e-4, got)
            assert np.array_equal(got, want), (N, got - want)
