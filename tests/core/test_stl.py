"""Tests of swarm_runtime.stl: formula types and structure, the case study, the monitor."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from helpers import CASE_STUDY, FAST, STATE_SIZES, local_predicates
from swarm_runtime.core import stl
from swarm_runtime.core.stl import (Always, And, Eventually, EventuallyAlways, LinearPredicate,
                                    NormPredicate, Not, TrueFormula, agents_of, conjunction,
                                    format_formula, non_temporal, parse, predicate_value,
                                    predicates_of, robustness, robustness_trace,
                                    smooth_robustness, temporal_robustness, window)

# --------------------------------------------------------------------------------------
# The paper's case study (section "Case Study"): phi_1 .. phi_16
# --------------------------------------------------------------------------------------

# CASE_STUDY itself is in helpers.py: the text and semantics tests use it too.
# Conjuncts of each task as (agents, offset, bound), read off the paper by hand.
CASE_STUDY_CONJUNCTS = {
    1: [((1,), (0.0, 2.0), 7.05), ((1, 2), (0.0, 0.0), 26.75), ((1, 3), (0.0, 0.0), 70.05)],
    2: [((2, 3), (0.0, 0.0), 70.05), ((2, 5), (0.0, 0.0), 70.05), ((2, 6), (0.0, 0.0), 70.05)],
    3: [((3,), (-1.175, -1.618), 7.05)],
    4: [((4, 3), (0.0, 0.0), 26.75)],
    5: [((5, 9), (0.0, 0.0), 70.04)],
    6: [((6, 10), (0.0, 0.0), 70.04)],
    7: [((7, 8), (0.0, 0.0), 70.04)],
    8: [((8, 6), (0.0, 0.0), 70.04)],
    9: [((9, 10), (0.0, 0.0), 70.04)],
    10: [((10, 11), (0.0, 0.0), 70.04), ((10, 14), (0.0, 0.0), 70.04)],
    11: [((11, 13), (0.0, 0.0), 70.04)],
    12: [((12, 11), (0.0, 0.0), 70.04), ((12, 13), (0.0, 0.0), 70.04)],
    13: [((13, 16), (0.0, 0.0), 70.04)],
    14: [((14, 15), (0.0, 0.0), 70.04)],
    15: [((15, 16), (0.0, 0.0), 70.04)],
    16: [((16,), (-1.175, -1.618), 7.05)],
}

# Task graph G_T (i depends on j) as listed in the case-study notes that complete the paper.
CASE_STUDY_TASK_EDGES = {
    (1, 2), (1, 3), (2, 3), (2, 5), (2, 6), (4, 3), (5, 9), (6, 10), (7, 8), (8, 6),
    (9, 10), (10, 11), (10, 14), (11, 13), (12, 11), (12, 13), (13, 16), (14, 15), (15, 16),
}


@pytest.mark.parametrize("agent", sorted(CASE_STUDY))
def test_case_study_task_structure(agent):
    phi = parse(CASE_STUDY[agent])
    assert isinstance(phi, Always)
    assert window(phi) == (4.0, 5.0)
    expected = CASE_STUDY_CONJUNCTS[agent]
    conjuncts = predicates_of(phi)
    assert len(conjuncts) == len(expected)
    for pred, (agents, offset, bound) in zip(conjuncts, expected):
        assert pred == NormPredicate(agents, offset, bound, True)
    assert agents_of(phi) == frozenset(a for agents, _, _ in expected for a in agents)
    # Every task of the case study is the task of the agent it is named after.
    assert all(pred.agents[0] == agent for pred in conjuncts)
    assert parse(format_formula(phi)) == phi


def test_case_study_induces_the_published_task_graph():
    edges = {
        (i, pred.agents[1])
        for i, text in CASE_STUDY.items()
        for pred in predicates_of(parse(text))
        if len(pred.agents) == 2
    }
    assert edges == CASE_STUDY_TASK_EDGES


def test_case_study_phi1_robustness_by_hand():
    psi = non_temporal(parse(CASE_STUDY[1]))
    p1 = np.array([1.0, 3.0, 0.3])  # |p1 - [0,2]|^2 = 2
    states = {1: p1, 2: p1 + [3.0, 4.0, 0.0], 3: p1 + [6.0, 0.0, 1.0]}  # 25 and 36
    assert robustness(psi, states) == pytest.approx(26.75 - 25.0)
    values = [predicate_value(p, states) for p in predicates_of(psi)]
    assert values == pytest.approx([7.05 - 2.0, 26.75 - 25.0, 70.05 - 36.0])


# --------------------------------------------------------------------------------------
# Constructors
# --------------------------------------------------------------------------------------


def test_temporal_intervals_are_validated():
    psi = TrueFormula()
    with pytest.raises(ValueError, match=r"G\["):
        Always(5, 4, psi)
    with pytest.raises(ValueError, match=r"F\["):
        Eventually(-1, 4, psi)
    with pytest.raises(ValueError, match=r"G\["):
        EventuallyAlways(0, 1, 3, 2, psi)
    with pytest.raises(ValueError, match=r"F\["):
        EventuallyAlways(2, 1, 0, 1, psi)
    with pytest.raises(TypeError):
        Always(0, 1, Always(0, 1, psi))


def test_predicate_constructors_are_strict_and_canonical():
    assert LinearPredicate(((2, 0, 1.0), (1, 1, 2.0), (2, 0, 0.5)), 0) == LinearPredicate(
        ((1, 1, 2.0), (2, 0, 1.5)), 0.0
    )
    with pytest.raises(TypeError):
        Not(TrueFormula())
    with pytest.raises(TypeError):
        Not(Not(LinearPredicate(((1, 0, 1.0),), 0.0)))
    with pytest.raises(ValueError):
        NormPredicate((1, 1), (0, 0), 1.0, True)
    with pytest.raises(ValueError):
        NormPredicate((0,), (0, 0), 1.0, True)
    with pytest.raises(TypeError):
        NormPredicate((1,), (0, 0), "7.05", True)
    with pytest.raises(ValueError):
        LinearPredicate((), 1.0)
    with pytest.raises(ValueError):
        And((TrueFormula(),))


def test_conjunction_helper_flattens():
    a, b, c = (LinearPredicate(((i, 0, 1.0),), 0.0) for i in (1, 2, 3))
    assert conjunction(a, conjunction(b, c)) == And((a, b, c))
    assert conjunction(And((a, And((b, c))))) == And((a, b, c))
    assert conjunction(a) == a
    assert conjunction() == TrueFormula()
    # A nested And built by hand means the same conjunction.
    nested = And((a, And((b, c))))
    assert predicates_of(nested) == (a, b, c)
    assert parse(format_formula(nested)) == And((a, b, c))


# --------------------------------------------------------------------------------------
# Structure queries
# --------------------------------------------------------------------------------------


def test_agents_predicates_and_non_temporal():
    phi = parse("F[0,1] G[2,3](true & !(|p4 - p2|^2 <= 1) & 2*x7[2] >= 0)")
    preds = predicates_of(phi)
    assert preds == (
        Not(NormPredicate((4, 2), (0.0, 0.0), 1.0, True)),
        LinearPredicate(((7, 2, 2.0),), 0.0),
    )
    assert agents_of(phi) == frozenset({2, 4, 7})
    assert non_temporal(phi) == phi.psi
    assert non_temporal(phi.psi) is phi.psi
    assert predicates_of(parse("true")) == ()
    assert agents_of(parse("G[0,1](true)")) == frozenset()


def test_window():
    psi = TrueFormula()
    assert window(Always(4, 5, psi)) == (4.0, 5.0)
    assert window(Always(4, 5, psi), t_star=4.5) == (4.0, 5.0)
    assert window(Eventually(1, 3, psi)) == (3.0, 3.0)
    assert window(Eventually(1, 3, psi), t_star=2.0) == (2.0, 2.0)
    assert window(EventuallyAlways(1, 3, 0.5, 2, psi)) == (3.5, 5.0)
    assert window(EventuallyAlways(1, 3, 0.5, 2, psi), t_star=1.0) == (1.5, 3.0)
    with pytest.raises(ValueError, match="outside"):
        window(Eventually(1, 3, psi), t_star=3.5)
    with pytest.raises(ValueError, match="outside"):
        window(EventuallyAlways(1, 3, 0, 1, psi), t_star=0.5)
    with pytest.raises(TypeError):
        window(psi)


# --------------------------------------------------------------------------------------
# Monitor over a sampled trace
# --------------------------------------------------------------------------------------


def _bump_trace():
    # Agent 1 moves along the x axis, x1(t) = [t, 0, 0]; with the predicate
    # |p1 - [5, 0]|^2 <= 1 its robustness is 1 - (t - 5)^2, a bump peaking at t = 5.
    times = 0.1 * np.arange(101)
    x1 = np.column_stack([times, np.zeros_like(times), np.zeros_like(times)])
    return times, {1: x1}


def test_monitor_always_eventually_on_a_bump():
    times, trace = _bump_trace()
    psi = "|p1 - [5, 0]|^2 <= 1"
    assert temporal_robustness(parse(f"G[4,6]({psi})"), times, trace) == pytest.approx(0.0)
    assert temporal_robustness(parse(f"G[4.5,5.5]({psi})"), times, trace) == pytest.approx(0.75)
    assert temporal_robustness(parse(f"F[0,10]({psi})"), times, trace) == pytest.approx(1.0)
    assert temporal_robustness(parse(f"F[0,2]({psi})"), times, trace) == pytest.approx(-8.0)
    # Shifting t shifts the window: G[0,1] at t = 4.5 looks at [4.5, 5.5].
    assert temporal_robustness(parse(f"G[0,1]({psi})"), times, trace, t=4.5) == pytest.approx(0.75)


def test_monitor_eventually_always_on_a_bump():
    times, trace = _bump_trace()
    psi = "|p1 - [5, 0]|^2 <= 1"
    # Best t1 = 4.5: psi then holds on [4.5, 5.5] with margin 1 - 0.5^2.
    assert temporal_robustness(parse(f"F[0,9] G[0,1]({psi})"), times, trace) == pytest.approx(0.75)
    # t1 restricted to [0, 2]: best is t1 = 2, window [3, 4], worst at t = 3.
    assert temporal_robustness(parse(f"F[0,2] G[1,2]({psi})"), times, trace) == pytest.approx(-3.0)


def test_monitor_window_edges_have_a_tolerance():
    # 0.1 * 3 and 0.1 * 7 are a little above 0.3 and 0.7; both still belong to [0.3, 0.7].
    times = 0.1 * np.arange(11)
    signal = np.ones(11)
    signal[7] = -1.0
    signal[8] = -5.0
    trace = {1: signal[:, None]}
    assert temporal_robustness(parse("G[0.3,0.7](x1[0] >= 0)"), times, trace) == -1.0
    signal[7], signal[2] = 1.0, -3.0
    assert temporal_robustness(parse("G[0.3,0.7](x1[0] >= 0)"), times, trace) == 1.0


def test_monitor_empty_window_is_an_error():
    times = np.array([0.0, 1.0, 2.0])
    trace = {1: np.zeros((3, 2))}
    with pytest.raises(ValueError, match=r"G\[0\.2, 0\.8\]"):
        temporal_robustness(parse("G[0.2,0.8](x1[0] >= 0)"), times, trace)
    with pytest.raises(ValueError, match=r"F\[5\.0, 6\.0\]"):
        temporal_robustness(parse("F[5,6](x1[0] >= 0)"), times, trace)
    with pytest.raises(ValueError, match=r"G\[0\.2, 0\.8\]"):
        temporal_robustness(parse("F[0,2] G[0.2,0.8](x1[0] >= 0)"), times, trace)
    with pytest.raises(TypeError):
        temporal_robustness(parse("x1[0] >= 0"), times, trace)


def test_monitor_with_smooth_semantics():
    rng = np.random.default_rng(3)
    times = np.linspace(0.0, 6.0, 61)
    trace = {1: rng.normal(size=(61, 3)), 2: rng.normal(size=(61, 2))}
    phi = parse("G[4,5](|p1 - p2|^2 <= 4 & x1[2] >= -1)")
    smooth = robustness_trace(phi.psi, times, trace, eta=2.0)
    in_window = (times >= 4 - 1e-9) & (times <= 5 + 1e-9)
    assert temporal_robustness(phi, times, trace, eta=2.0) == pytest.approx(smooth[in_window].min())
    assert temporal_robustness(phi, times, trace, eta=2.0) <= temporal_robustness(phi, times, trace)


@FAST
@given(
    st.lists(local_predicates(), min_size=1, max_size=4),
    st.integers(min_value=1, max_value=30),
    st.integers(min_value=0, max_value=2**32 - 1),
    st.floats(min_value=0.1, max_value=5.0),
)
def test_robustness_trace_matches_pointwise_robustness(preds, samples, seed, eta):
    psi = conjunction(*preds)
    rng = np.random.default_rng(seed)
    times = np.arange(samples) * 0.05
    trace = {a: rng.uniform(-3, 3, size=(samples, n)) for a, n in STATE_SIZES.items()}
    exact = robustness_trace(psi, times, trace)
    smooth = robustness_trace(psi, times, trace, eta=eta)
    assert exact.shape == smooth.shape == (samples,)
    for k in range(samples):
        states = {a: x[k] for a, x in trace.items()}
        assert exact[k] == pytest.approx(robustness(psi, states), rel=1e-12, abs=1e-12)
        assert smooth[k] == pytest.approx(smooth_robustness(psi, states, eta), rel=1e-12, abs=1e-12)


def test_temporal_robustness_matches_a_reference_loop():
    rng = np.random.default_rng(11)
    times = np.linspace(0.0, 8.0, 81)
    trace = {1: rng.normal(size=(81, 2)), 2: rng.normal(size=(81, 3))}
    phi = parse("F[1,3] G[0.5,2](|p1 - p2 - [0.5, 0]|^2 <= 3 & !(x2[2] >= 1))")
    rho = robustness_trace(phi.psi, times, trace)
    tol = 1e-9
    best = -np.inf
    for t1 in times[(times >= 1 - tol) & (times <= 3 + tol)]:
        inner = (times >= t1 + 0.5 - tol) & (times <= t1 + 2 + tol)
        best = max(best, rho[inner].min())
    assert temporal_robustness(phi, times, trace) == best


def test_robustness_trace_validates_shapes():
    times = np.linspace(0, 1, 5)
    with pytest.raises(ValueError, match="samples"):
        robustness_trace(parse("x1[0] >= 0"), times, {1: np.zeros((4, 2))})
    with pytest.raises(ValueError, match="component"):
        robustness_trace(parse("x1[2] >= 0"), times, {1: np.zeros((5, 2))})
    np.testing.assert_array_equal(robustness_trace(parse("true"), times, {}), np.full(5, np.inf))


# --- an independent monitor on G, F, F G, norm and linear predicates ---------------------

def _rtamt_atom(pred) -> str:
    """One predicate in rtamt's syntax (positions as p{i}x / p{i}y, components as x{i}c{k})."""
    sign = 1.0
    if isinstance(pred, stl.Not):
        sign, pred = -1.0, pred.predicate
    if isinstance(pred, stl.NormPredicate):
        a = pred.agents[0]
        dx, dy = f"p{a}x - {pred.offset[0]!r}", f"p{a}y - {pred.offset[1]!r}"
        if len(pred.agents) == 2:
            b = pred.agents[1]
            dx, dy = f"{dx} - p{b}x", f"{dy} - p{b}y"
        q = f"(({dx})*({dx}) + ({dy})*({dy}))"
        body = f"({pred.bound!r} - {q})" if pred.upper else f"({q} - {pred.bound!r})"
    else:
        terms = " + ".join(f"({c!r})*({f'p{a}x' if k == 0 else f'p{a}y'})"
                           for a, k, c in pred.terms)
        body = f"({terms} + {pred.const!r})"
    return f"(({sign!r})*{body} >= 0)"


@pytest.mark.parametrize("text", [
    "G[1,2](|p1 - [0.5, 0]|^2 <= 2 & |p1 - p2|^2 <= 3)",
    "F[0.5,2.5](|p2 - [1, 1]|^2 <= 1.5)",
    "F[0.5,1.5] G[0.2,0.8](|p1 - p2|^2 <= 2.5 & x1[0] - x2[1] <= 1)",
    "G[0,3](x1[0] + 2 * x2[1] >= -1 & |p2 - p1|^2 >= 0.1)",
    "F[1,3](!(|p1 - [0, 0]|^2 >= 4))",
])
def test_temporal_robustness_agrees_with_rtamt(text):
    rtamt = pytest.importorskip("rtamt")
    phi = stl.parse(text)
    dt = 0.01
    times = np.arange(0.0, 4.0 + dt / 2, dt)
    rng = np.random.default_rng(7)
    trace = {}
    for agent in (1, 2):
        f = rng.uniform(0.2, 1.0, size=3)
        ph = rng.uniform(-np.pi, np.pi, size=3)
        trace[agent] = np.stack([1.5 * np.sin(f[c] * times + ph[c]) for c in range(3)], axis=1)
    ours = stl.temporal_robustness(phi, times, trace)
    psi = " and ".join(_rtamt_atom(p) for p in stl.predicates_of(stl.non_temporal(phi)))
    if isinstance(phi, stl.Always):
        body = f"always[{phi.a:g},{phi.b:g}]({psi})"
    elif isinstance(phi, stl.Eventually):
        body = f"eventually[{phi.a:g},{phi.b:g}]({psi})"
    else:
        body = f"eventually[{phi.a:g},{phi.b:g}](always[{phi.c:g},{phi.d:g}]({psi}))"
    spec = rtamt.StlDiscreteTimeOfflineSpecification()
    names = {f"p{a}{c}" for a in (1, 2) for c in "xy"}
    for name in sorted(names):
        spec.declare_var(name, "float")
    spec.spec = body
    spec.set_sampling_period(10, "ms", 0.1)
    spec.parse()
    data = {"time": list(times)}
    for name in names:
        data[name] = list(trace[int(name[1])][:, 0 if name[2] == "x" else 1])
    theirs = spec.evaluate(data)[0][1]
    assert ours == pytest.approx(theirs, rel=1e-9, abs=1e-9)
