"""Tests of swarm_runtime.stl's semantics at one time: exact and smooth robustness, gradients."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st

from helpers import CASE_STUDY, FAST, STATE_SIZES, local_predicates, small
from swarm_runtime.core.stl import (NormPredicate, Not, TrueFormula, agents_of, conjunction,
                                    non_temporal, parse, predicate_gradient, predicate_value,
                                    predicates_of, robustness, robustness_gradient, smooth_min,
                                    smooth_robustness, softmin_weights)

# --------------------------------------------------------------------------------------
# Robustness values
# --------------------------------------------------------------------------------------


def test_predicate_values_by_hand():
    states = {1: np.array([3.0, 1.0]), 2: np.array([1.0, 1.0, 0.2]), 3: np.array([0.0, 4.0, 0.0])}
    assert predicate_value(parse("|p1 - p2 - [1, 0]|^2 <= 4"), states) == pytest.approx(3.0)
    assert predicate_value(parse("|p1 - p2|^2 >= 0.25"), states) == pytest.approx(4.0 - 0.25)
    assert predicate_value(parse("|p1 - [0, 2]|^2 <= 7.05"), states) == pytest.approx(7.05 - 10.0)
    # 2*3 - 0.5*4 + 3 - 1
    assert predicate_value(parse("2*x1[0] - 0.5*x3[1] + 3 >= 1"), states) == pytest.approx(6.0)
    assert predicate_value(parse("x2[2] <= 0.3"), states) == pytest.approx(0.1)
    assert predicate_value(parse("!(x2[2] <= 0.3)"), states) == pytest.approx(-0.1)


def test_robustness_by_hand():
    states = {1: np.array([3.0, 1.0]), 2: np.array([1.0, 1.0, 0.2])}
    psi = parse("|p1 - p2 - [1, 0]|^2 <= 4 & !(x2[2] >= 0) & true")
    assert robustness(psi, states) == pytest.approx(-0.2)
    assert robustness(parse("true"), states) == math.inf
    assert robustness(parse("true & x1[0] >= 1"), states) == pytest.approx(2.0)
    with pytest.raises(TypeError):
        robustness(parse("G[0,1](x1[0] >= 1)"), states)
    with pytest.raises(TypeError):
        smooth_robustness(parse("F[0,1](x1[0] >= 1)"), states, 1.0)


def test_smooth_robustness_single_and_true():
    states = {1: np.array([3.0, 1.0])}
    single = parse("true & |p1 - [0, 0]|^2 <= 12")
    assert smooth_robustness(single, states, eta=0.1) == robustness(single, states) == 2.0
    assert smooth_robustness(parse("true & true"), states, eta=1.0) == math.inf
    assert smooth_min(np.array([-3.25]), 7.0) == -3.25
    with pytest.raises(ValueError):
        smooth_robustness(single, states, eta=0.0)


@FAST
@given(
    st.lists(st.floats(min_value=-1e3, max_value=1e3), min_size=1, max_size=8),
    st.floats(min_value=1e-2, max_value=1e3),
)
def test_smooth_min_bounds(values, eta):
    values = np.array(values)
    s = smooth_min(values, eta)
    exact = values.min()
    assert s <= exact
    assert s >= exact - math.log(len(values)) / eta - 1e-9 * (1 + abs(exact))


def test_smooth_robustness_converges_to_exact():
    states = {1: np.array([1.0, 3.0]), 2: np.array([4.0, 7.0]), 3: np.array([7.0, 3.0])}
    psi = non_temporal(parse(CASE_STUDY[1]))
    exact = robustness(psi, states)
    gaps = [exact - smooth_robustness(psi, states, eta) for eta in (0.1, 1.0, 10.0, 100.0, 1e4)]
    assert all(g >= 0 for g in gaps)
    assert all(later <= earlier for earlier, later in zip(gaps, gaps[1:]))
    assert gaps[-1] < 1e-9
    assert gaps[0] <= math.log(3) / 0.1


def test_smooth_min_is_stable():
    assert smooth_min(np.array([1000.0, 1001.0]), 100.0) == pytest.approx(1000.0, abs=1e-12)
    assert smooth_min(np.array([-1e4, 1e4]), 50.0) == -1e4
    assert smooth_min(np.array([2.0, 2.0]), 1e6) == pytest.approx(2.0 - math.log(2) / 1e6)
    w = softmin_weights(np.array([-1e4, 1e4, -1e4]), 50.0)
    np.testing.assert_allclose(w, [0.5, 0.0, 0.5])
    assert smooth_min(np.array([np.inf, 1.0]), 1.0) == 1.0
    assert smooth_min(np.array([np.inf, np.inf]), 1.0) == math.inf


@FAST
@given(
    st.lists(st.floats(min_value=-20, max_value=20), min_size=1, max_size=6),
    st.floats(min_value=0.1, max_value=5.0),
)
def test_softmin_weights_are_the_derivative_of_smooth_min(values, eta):
    values = np.array(values)
    w = softmin_weights(values, eta)
    assert np.all(w >= 0)
    assert w.sum() == pytest.approx(1.0)
    h = 1e-6
    fd = np.array(
        [
            (smooth_min(values + h * e, eta) - smooth_min(values - h * e, eta)) / (2 * h)
            for e in np.eye(len(values))
        ]
    )
    np.testing.assert_allclose(w, fd, rtol=1e-6, atol=1e-6)


# --------------------------------------------------------------------------------------
# Gradients against central finite differences
# --------------------------------------------------------------------------------------

@st.composite
def local_states(draw):
    return {
        a: np.array(draw(st.lists(small, min_size=n, max_size=n))) for a, n in STATE_SIZES.items()
    }


def _finite_difference(f, states, h=1e-6):
    grads = {}
    for agent, x in states.items():
        g = np.zeros_like(x)
        for k in range(x.size):
            plus = {a: v.copy() for a, v in states.items()}
            minus = {a: v.copy() for a, v in states.items()}
            plus[agent][k] += h
            minus[agent][k] -= h
            g[k] = (f(plus) - f(minus)) / (2 * h)
        grads[agent] = g
    return grads


def _assert_gradients_match(analytic, numeric, agents):
    assert set(analytic) == set(agents)
    scale = max(1.0, max(np.max(np.abs(g)) for g in numeric.values()))
    for agent in agents:
        assert analytic[agent].shape == numeric[agent].shape
        np.testing.assert_allclose(analytic[agent], numeric[agent], rtol=1e-6, atol=1e-6 * scale)


@FAST
@given(local_predicates(), local_states())
def test_predicate_gradient_matches_finite_differences(pred, states):
    analytic = predicate_gradient(pred, states)
    numeric = _finite_difference(lambda s: predicate_value(pred, s), states)
    agents = agents_of(pred)
    _assert_gradients_match(analytic, {a: numeric[a] for a in agents}, agents)
    # The norm predicates read positions only.
    if isinstance(pred.predicate if isinstance(pred, Not) else pred, NormPredicate):
        for agent in agents:
            assert np.all(analytic[agent][2:] == 0.0)


@FAST
@given(st.lists(local_predicates(), min_size=1, max_size=4), st.booleans(), local_states())
def test_exact_robustness_gradient_matches_finite_differences(preds, with_true, states):
    psi = conjunction(*preds, *([TrueFormula()] if with_true else []))
    values = np.sort([predicate_value(p, states) for p in predicates_of(psi)])
    # Away from a kink of the min, where the exact robustness is differentiable.
    assume(len(values) == 1 or values[1] - values[0] > 1e-3)
    analytic = robustness_gradient(psi, states)
    numeric = _finite_difference(lambda s: robustness(psi, s), states)
    agents = agents_of(psi)
    _assert_gradients_match(analytic, {a: numeric[a] for a in agents}, agents)


@FAST
@given(
    st.lists(local_predicates(), min_size=1, max_size=4),
    local_states(),
    st.floats(min_value=0.1, max_value=5.0),
)
def test_smooth_robustness_gradient_matches_finite_differences(preds, states, eta):
    psi = conjunction(*preds)
    analytic = robustness_gradient(psi, states, eta=eta)
    numeric = _finite_difference(lambda s: smooth_robustness(psi, s, eta), states)
    agents = agents_of(psi)
    _assert_gradients_match(analytic, {a: numeric[a] for a in agents}, agents)


def test_exact_gradient_follows_the_first_minimal_conjunct():
    states = {1: np.array([0.0, 0.0]), 2: np.array([1.0, 0.0, 0.5])}
    psi = parse("x1[0] + 1 >= 0 & x2[0] >= 0 & x2[2] >= 0")  # values 1, 1, 0.5
    grad = robustness_gradient(psi, states)
    np.testing.assert_array_equal(grad[1], [0.0, 0.0])
    np.testing.assert_array_equal(grad[2], [0.0, 0.0, 1.0])
    tie = parse("x1[0] + 1 >= 0 & x2[0] >= 0")
    grad = robustness_gradient(tie, states)
    np.testing.assert_array_equal(grad[1], [1.0, 0.0])
    np.testing.assert_array_equal(grad[2], [0.0, 0.0, 0.0])
    # true reads no agent; a conjunct that is not active contributes exactly zero.
    assert robustness_gradient(parse("true"), states) == {}
    grad = robustness_gradient(parse("true & x2[1] >= 5 & x1[1] >= 0"), states)
    np.testing.assert_array_equal(grad[1], [0.0, 0.0])
    np.testing.assert_array_equal(grad[2], [0.0, 1.0, 0.0])
