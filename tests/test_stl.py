"""Tests of swarm_runtime.stl: the paper's STL fragment, its text form and semantics."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from swarm_runtime import stl
from swarm_runtime.errors import StlSyntaxError
from swarm_runtime.stl import (
    Always,
    And,
    Eventually,
    EventuallyAlways,
    LinearPredicate,
    NormPredicate,
    Not,
    TrueFormula,
    agents_of,
    conjunction,
    format_formula,
    non_temporal,
    parse,
    predicate_gradient,
    predicate_value,
    predicates_of,
    robustness,
    robustness_gradient,
    robustness_trace,
    smooth_min,
    smooth_robustness,
    softmin_weights,
    temporal_robustness,
    window,
)

FAST = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])

# --------------------------------------------------------------------------------------
# The paper's case study (section "Case Study"): phi_1 .. phi_16
# --------------------------------------------------------------------------------------

CASE_STUDY = {
    1: "G[4,5](|p1 - [0,2]|^2 <= 7.05 & |p1 - p2|^2 <= 26.75 & |p1 - p3|^2 <= 70.05)",
    2: "G[4,5](|p2 - p3|^2 <= 70.05 & |p2 - p5|^2 <= 70.05 & |p2 - p6|^2 <= 70.05)",
    3: "G[4,5](|p3 - [-1.175, -1.618]|^2 <= 7.05)",
    4: "G[4,5](|p4 - p3|^2 <= 26.75)",
    5: "G[4,5](|p5 - p9|^2 <= 70.04)",
    6: "G[4,5](|p6 - p10|^2 <= 70.04)",
    7: "G[4,5](|p7 - p8|^2 <= 70.04)",
    8: "G[4,5](|p8 - p6|^2 <= 70.04)",
    9: "G[4,5](|p9 - p10|^2 <= 70.04)",
    10: "G[4,5](|p10 - p11|^2 <= 70.04 & |p10 - p14|^2 <= 70.04)",
    11: "G[4,5](|p11 - p13|^2 <= 70.04)",
    12: "G[4,5](|p12 - p11|^2 <= 70.04 & |p12 - p13|^2 <= 70.04)",
    13: "G[4,5](|p13 - p16|^2 <= 70.04)",
    14: "G[4,5](|p14 - p15|^2 <= 70.04)",
    15: "G[4,5](|p15 - p16|^2 <= 70.04)",
    16: "G[4,5](|p16 - [-1.175, -1.618]|^2 <= 7.05)",
}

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
# Parsing: accepted forms
# --------------------------------------------------------------------------------------


def test_pair_with_offset_and_reverse_inequality():
    assert parse("|p1 - p2 - [1, 0]|^2 <= 4") == NormPredicate((1, 2), (1.0, 0.0), 4.0, True)
    assert parse("|p1 - p2 + [1, 0]|^2 <= 4") == NormPredicate((1, 2), (-1.0, 0.0), 4.0, True)
    assert parse("|p1 - p2|^2 >= 0.25") == NormPredicate((1, 2), (0.0, 0.0), 0.25, False)
    assert parse("0.25 <= |p1 - p2|^2") == NormPredicate((1, 2), (0.0, 0.0), 0.25, False)
    assert parse("|p3|^2 < 9") == NormPredicate((3,), (0.0, 0.0), 9.0, True)


def test_linear_predicates_collect_into_p():
    assert parse("2*x1[0] - 0.5*x2[1] + 3 >= 1") == LinearPredicate(
        ((1, 0, 2.0), (2, 1, -0.5)), 2.0
    )
    assert parse("x1[2] <= 0.3") == LinearPredicate(((1, 2, -1.0),), 0.3)
    assert parse("-p4[0] + p5[0] >= 0.5") == LinearPredicate(((4, 0, -1.0), (5, 0, 1.0)), -0.5)
    # Terms on both sides, repeated terms merged, p_i[k] is x_i[k], strict as non-strict.
    assert parse("x1[0] + 2 > 3*p2[1] - x1[0] + 1e-1") == LinearPredicate(
        ((1, 0, 2.0), (2, 1, -3.0)), 2.0 - 0.1
    )
    assert parse("1.5E2 < x3[1]") == LinearPredicate(((3, 1, 1.0),), -150.0)


def test_negation_true_grouping_and_keywords():
    pred = NormPredicate((1, 2), (0.0, 0.0), 1.0, True)
    assert parse("!(|p1 - p2|^2 <= 1)") == Not(pred)
    assert parse("!|p1 - p2|^2 <= 1") == Not(pred)
    assert parse("true") == TrueFormula()
    flat = parse("true & (|p1 - p2|^2 <= 1 and (x1[0] >= 0 ∧ x2[1] >= 0))")
    assert isinstance(flat, And) and len(flat.children) == 4
    assert flat == parse("true & |p1 - p2|^2 <= 1 & x1[0] >= 0 & x2[1] >= 0")
    assert parse("((x1[0] >= 0))") == LinearPredicate(((1, 0, 1.0),), 0.0)


def test_temporal_forms_and_whitespace():
    psi = NormPredicate((1,), (0.0, 2.0), 7.05, True)
    assert parse("G[4,5](|p1 - [0,2]|^2 <= 7.05)") == Always(4, 5, psi)
    assert parse("F[0, 3.5](|p1-[0,2]|^2<=7.05)") == Eventually(0, 3.5, psi)
    assert parse(" F [ 1 , 2 ]\tG [ 0 , 1e0 ] ( | p1 - [ 0 , 2 ] | ^ 2 <= 7.05 ) ") == (
        EventuallyAlways(1, 2, 0, 1, psi)
    )
    assert parse("G[4,5] |p1 - [0,2]|^2 <= 7.05") == Always(4, 5, psi)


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
# Round trip
# --------------------------------------------------------------------------------------

finite = st.floats(allow_nan=False, allow_infinity=False)
agent_ids = st.integers(min_value=1, max_value=10**6)


@st.composite
def norm_predicates(draw):
    pair = draw(st.booleans())
    if pair:
        agents = tuple(draw(st.lists(agent_ids, min_size=2, max_size=2, unique=True)))
    else:
        agents = (draw(agent_ids),)
    return NormPredicate(agents, (draw(finite), draw(finite)), draw(finite), draw(st.booleans()))


@st.composite
def linear_predicates(draw):
    coefficients = draw(
        st.dictionaries(
            st.tuples(agent_ids, st.integers(min_value=0, max_value=50)),
            finite,
            min_size=1,
            max_size=4,
        )
    )
    return LinearPredicate(tuple((a, k, c) for (a, k), c in coefficients.items()), draw(finite))


predicates = st.one_of(norm_predicates(), linear_predicates())
literals = st.one_of(predicates, predicates.map(Not), st.just(TrueFormula()))
psis = st.one_of(literals, st.lists(literals, min_size=2, max_size=5).map(lambda c: And(tuple(c))))
times_ = st.floats(min_value=0.0, max_value=1e300)


@st.composite
def intervals(draw):
    return tuple(sorted((draw(times_), draw(times_))))


@st.composite
def formulas(draw):
    psi = draw(psis)
    kind = draw(st.sampled_from(["psi", "G", "F", "FG"]))
    if kind == "psi":
        return psi
    a, b = draw(intervals())
    if kind == "G":
        return Always(a, b, psi)
    if kind == "F":
        return Eventually(a, b, psi)
    c, d = draw(intervals())
    return EventuallyAlways(a, b, c, d, psi)


@settings(max_examples=300, deadline=None)
@given(formulas())
def test_round_trip_generated_formulas(phi):
    text = format_formula(phi)
    assert parse(text) == phi
    assert format_formula(parse(text)) == text


def test_round_trip_handwritten():
    for text in [
        "|p1 - p2 - [1, 0]|^2 <= 4",
        "F[0, 2] G[1, 3](!(x1[0] >= 0) & true & |p7 - [-1e-300, 5e+300]|^2 >= -2)",
        "2*x1[0] - 0.5*x2[1] + 3 >= 1",
        "-p4[0] + p5[0] >= 0.5",
    ]:
        phi = parse(text)
        assert parse(format_formula(phi)) == phi


# --------------------------------------------------------------------------------------
# Syntax errors
# --------------------------------------------------------------------------------------

BAD = [
    ("", 1, "expected a formula"),
    ("G[4,5(|p1 - p2|^2 <= 1)", 6, "expected ']'"),
    ("G[5,4](|p1 - p2|^2 <= 1)", 2, "interval [5,4] has a > b"),
    ("G[-1,5](true)", 2, "a < 0"),
    ("F[0,1] G[2,1](true)", 9, "interval [2,1] has a > b"),
    ("G(true)", 2, "expected '['"),
    ("|q1 - p2|^2 <= 1", 2, "unknown identifier 'q1'"),
    ("|p0 - p2|^2 <= 1", 3, "agent index must be a positive integer"),
    ("x0[1] >= 0", 2, "agent index must be a positive integer"),
    ("p[0] >= 0", 2, "expected an agent index"),
    ("!(|p1 - p2|^2 <= 1 & |p1 - p3|^2 <= 1)", 2, "negation applies to a single predicate only"),
    ("!!x1[0] >= 0", 2, "negation applies to a single predicate only"),
    ("!true", 2, "negation applies to a single predicate only"),
    ("G[4,5](true", 12, "expected ')'"),
    ("true)", 5, "expected '&' or end of input"),
    ("x1[0] >= ", 10, "expected a number"),
    ("2x1[0] >= 0", 2, "malformed number"),
    ("1e >= x1[0]", 2, "exponent"),
    ("1.2.3 >= x1[0]", 4, "malformed number"),
    ("x1[0.5] >= 0", 4, "component index must be a non-negative integer"),
    ("x1 >= 0", 4, "expected '['"),
    ("p1[2] >= 0", 4, "position component must be 0 or 1"),
    ("x1[0]*2 >= 0", 6, "coefficient goes before"),
    ("2*3 >= x1[0]", 3, "after '*'"),
    ("|p1 - p1|^2 <= 1", 7, "two distinct agents"),
    ("|p1 - p2|^3 <= 1", 11, "exponent 2"),
    ("|p1 - p2| <= 1", 11, "'^2'"),
    ("|x1 - p2|^2 <= 1", 2, "position p<i>"),
    ("|p1[0] - p2|^2 <= 1", 4, "whole position"),
    ("|p1 + p2|^2 <= 1", 7, "expected '['"),
    ("|p1 - [1,2,3]|^2 <= 1", 11, "exactly 2 components"),
    ("|p1 - p2|^2 <= x1[0]", 16, "number on the other side"),
    ("3 >= 1", 1, "does not depend on any agent"),
    ("0 <= x1[0] <= 1", 12, "chained comparisons"),
    ("G[4,5](true) & true", 14, "cannot be conjoined"),
    ("G[4,5] x1[0] >= 0 & true", 19, "cannot be conjoined"),
    ("G[0,1] F[0,1] true", 8, "temporal operator 'F'"),
    ("x1[0] >= 0 & G[0,1](true)", 14, "temporal operator 'G'"),
    ("1e999*x1[0] >= 0", 1, "out of range"),
    ("1e308*x1[0] + 1e308*x1[0] >= 0", 1, "finite"),
    ("x1[0] = 1", 7, "unexpected character '='"),
    ("x1[0] >= 0 @", 12, "unexpected character '@'"),
    ("x1[0] >= 0 x", 12, "expected '&' or end of input"),
    ("x1[٣] >= 0", 4, "unexpected character"),
    ("(" * 60 + "true" + ")" * 60, 51, "nested"),
    ("!" * 5000 + "x1[0] >= 0", 51, "nested"),
    ("p" + "9" * 5000 + "[0] >= 0", 2, "too large"),
]


@pytest.mark.parametrize(("text", "column", "message"), BAD)
def test_syntax_errors_name_the_column(text, column, message):
    with pytest.raises(StlSyntaxError) as info:
        parse(text)
    assert info.value.column == column
    assert message in str(info.value)
    assert info.value.text == text


def test_syntax_error_carries_the_field():
    with pytest.raises(StlSyntaxError) as info:
        parse("G[4,5](q1)", field="tasks[3].formula")
    assert info.value.field == "tasks[3].formula"
    assert str(info.value).startswith("tasks[3].formula: unknown identifier 'q1' at column 8")
    assert isinstance(info.value, ValueError)


def _parses_or_fails_cleanly(text):
    try:
        phi = parse(text)
    except StlSyntaxError as exc:
        assert 1 <= exc.column <= len(text) + 1
        return
    # Whatever parses is a formula that survives the round trip.
    assert parse(format_formula(phi)) == phi


@settings(max_examples=400, deadline=None)
@given(st.text())
def test_fuzz_arbitrary_text(text):
    _parses_or_fails_cleanly(text)


GRAMMAR_PIECES = st.sampled_from(
    list("GFpx0123456789[](),.|^*+-!&<>= e")
    + ["<=", ">=", "true", "and", "p1", "x2[", "1e5", "∧"]
)


@settings(max_examples=400, deadline=None)
@given(st.lists(GRAMMAR_PIECES, max_size=40).map("".join))
def test_fuzz_grammar_alphabet(text):
    _parses_or_fails_cleanly(text)


@settings(max_examples=300, deadline=None)
@given(
    st.sampled_from(
        sorted(CASE_STUDY.values()) + ["F[0,1] G[2,3](!(2*x1[0] - x2[1] >= 3) & true)"]
    ),
    st.data(),
)
def test_fuzz_mutated_valid_formulas(text, data):
    position = data.draw(st.integers(min_value=0, max_value=len(text)))
    action = data.draw(st.sampled_from(["delete", "insert", "replace"]))
    char = data.draw(st.sampled_from(list("[](),|^*+-!&<>=.e0p x")))
    if action == "delete":
        text = text[:position] + text[position + 1:]
    elif action == "insert":
        text = text[:position] + char + text[position:]
    else:
        text = text[:position] + char + text[position + 1:]
    _parses_or_fails_cleanly(text)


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

STATE_SIZES = {1: 2, 2: 3, 3: 3}  # heterogeneous: a 2-D point robot and two omni-robots
small = st.floats(min_value=-3.0, max_value=3.0)


@st.composite
def local_predicates(draw):
    kind = draw(st.sampled_from(["point", "pair", "pair-offset", "linear"]))
    if kind == "linear":
        terms = draw(
            st.lists(
                st.sampled_from([(a, k) for a, n in STATE_SIZES.items() for k in range(n)]).flatmap(
                    lambda key: small.map(lambda c: (key[0], key[1], c))
                ),
                min_size=1,
                max_size=4,
            )
        )
        pred = LinearPredicate(tuple(terms), draw(small))
    elif kind == "point":
        pred = NormPredicate(
            (draw(st.sampled_from(list(STATE_SIZES))),),
            (draw(small), draw(small)),
            draw(st.floats(min_value=0.0, max_value=10.0)),
            draw(st.booleans()),
        )
    else:
        agents = tuple(draw(st.permutations(list(STATE_SIZES)))[:2])
        offset = (draw(small), draw(small)) if kind == "pair-offset" else (0.0, 0.0)
        pred = NormPredicate(agents, offset, draw(st.floats(0.0, 10.0)), draw(st.booleans()))
    return Not(pred) if draw(st.booleans()) else pred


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
