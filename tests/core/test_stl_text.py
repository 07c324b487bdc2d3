"""Tests of core.stl's text form: parsing, formatting, round trips and syntax errors."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from helpers import CASE_STUDY
from swarm_runtime.core.errors import StlSyntaxError
from swarm_runtime.core.stl import (Always, And, Eventually, EventuallyAlways, LinearPredicate,
                                    NormPredicate, Not, TrueFormula, format_formula, parse)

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
