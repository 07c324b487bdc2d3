"""Signal Temporal Logic: the paper's fragment, its text form and its robust semantics.

The paper (section "Signal Temporal Logic (STL)") works with non-temporal formulas

    psi ::= true | mu | not mu | psi_1 and psi_2                       (eq. 1)

and temporal formulas

    phi ::= G[a,b] psi | F[a,b] psi | F[a,b] G[c,d] psi                (eq. 2)

where each predicate ``mu`` holds when its predicate function ``P(x) >= 0``.
Agents are numbered ``1, 2, ...``; the state ``x_i`` of agent ``i`` is a 1-D array
and its planar position is ``p_i = x_i[:2]``.

Two kinds of predicate cover the case study and the usual formation, containment and
half-plane tasks:

* :class:`NormPredicate`: a squared distance to a point or between two agents,
  compared with a bound, ``|p1 - [0, 2]|^2 <= 7.05`` or ``|p1 - p2 - [1, 0]|^2 >= 4``;
* :class:`LinearPredicate`: a linear expression over state components,
  ``2*x1[0] - 0.5*x2[1] + 3 >= 1``.

Text form accepted by :func:`parse` (whitespace is free between tokens)::

    formula   := temporal | psi
    temporal  := "G" interval body | "F" interval body | "F" interval "G" interval body
    body      := unary                      (parenthesise a conjunction: G[4,5](a & b))
    interval  := "[" number "," number "]"
    psi       := unary (("&" | "and" | "∧") unary)*
    unary     := "!" unary | "(" psi ")" | "true" | predicate
    predicate := side ("<=" | ">=" | "<" | ">") side
    side      := norm | linear
    norm      := "|" "p"i [("-" | "+") (vector | "p"j [("-" | "+") vector])] "|" "^" "2"
    vector    := "[" number "," number "]"
    linear    := ["+" | "-"] term (("+" | "-") ["+" | "-"] term)*
    term      := number ["*" var] | var
    var       := ("x" | "p") i "[" k "]"        (p_i[k] = x_i[k], k in {0, 1})

``¬`` may be written for ``!``, and ``≤``, ``≥`` for ``<=``, ``>=``.  Strict comparisons
are read as non-strict: the robustness is the same function.
``!`` applies to a single predicate only, as in eq. (1).
"""

from __future__ import annotations

import math
import numbers
import re
from collections.abc import Mapping
from dataclasses import dataclass
from typing import NamedTuple, Union

import numpy as np

from swarm_runtime.errors import StlSyntaxError

__all__ = [
    "NormPredicate",
    "LinearPredicate",
    "Not",
    "TrueFormula",
    "And",
    "Always",
    "Eventually",
    "EventuallyAlways",
    "Predicate",
    "NonTemporal",
    "Temporal",
    "Formula",
    "conjunction",
    "parse",
    "format_formula",
    "agents_of",
    "predicates_of",
    "non_temporal",
    "window",
    "predicate_value",
    "predicate_gradient",
    "robustness",
    "smooth_robustness",
    "robustness_gradient",
    "softmin_weights",
    "smooth_min",
    "temporal_robustness",
    "robustness_trace",
]

# A sample at t + a - 1e-9 still counts as inside [t + a, t + b]: sample times built as
# k * dt rarely hit the window edges exactly.
WINDOW_TOLERANCE = 1e-9


# --------------------------------------------------------------------------------------
# Validation of constructor arguments
# --------------------------------------------------------------------------------------


def _agent_id(value, what: str) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise TypeError(f"{what} must be an integer agent id, got {value!r}")
    if value < 1:
        raise ValueError(f"{what} must be a positive agent id, got {value!r}")
    return int(value)


def _real(value, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TypeError(f"{what} must be a real number, got {value!r}")
    if not math.isfinite(value):
        raise ValueError(f"{what} must be finite, got {value!r}")
    return float(value)


def _tuple(value, what: str) -> tuple:
    if isinstance(value, (str, bytes)) or not isinstance(value, (tuple, list)):
        raise TypeError(f"{what} must be a tuple, got {value!r}")
    return tuple(value)


# --------------------------------------------------------------------------------------
# Formulas
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class NormPredicate:
    """Squared-distance predicate on planar positions.

    ``q(x) = ||p_a - c||^2`` when ``agents == (a,)`` (``c = offset`` is a point), or
    ``q(x) = ||p_a - p_b - d||^2`` when ``agents == (a, b)`` (``d = offset`` is the
    desired relative position, as in the paper's Example 3).  The predicate function is
    ``P(x) = bound - q(x)`` if ``upper`` (text ``... <= bound``) and ``q(x) - bound``
    otherwise (text ``... >= bound``).

    Parameters
    ----------
    agents : tuple of int
        One agent, or two distinct agents.
    offset : tuple of float
        The point ``c`` or the relative offset ``d``, 2 components.
    bound : float
        Squared radius, as written in the text (e.g. ``7.05``).
    upper : bool
        ``True`` for ``q <= bound``, ``False`` for ``q >= bound``.
    """

    agents: tuple[int, ...]
    offset: tuple[float, float]
    bound: float
    upper: bool

    def __post_init__(self):
        agents = tuple(
            _agent_id(a, "NormPredicate.agents")
            for a in _tuple(self.agents, "NormPredicate.agents")
        )
        if len(agents) not in (1, 2):
            raise ValueError(f"NormPredicate.agents must hold 1 or 2 agents, got {agents!r}")
        if len(agents) == 2 and agents[0] == agents[1]:
            raise ValueError(f"NormPredicate.agents needs two distinct agents, got {agents!r}")
        offset = _tuple(self.offset, "NormPredicate.offset")
        if len(offset) != 2:
            raise ValueError(f"NormPredicate.offset must have 2 components, got {offset!r}")
        offset = tuple(_real(v, "NormPredicate.offset") for v in offset)
        if not isinstance(self.upper, (bool, np.bool_)):
            raise TypeError(f"NormPredicate.upper must be a bool, got {self.upper!r}")
        object.__setattr__(self, "agents", agents)
        object.__setattr__(self, "offset", offset)
        object.__setattr__(self, "bound", _real(self.bound, "NormPredicate.bound"))
        object.__setattr__(self, "upper", bool(self.upper))


@dataclass(frozen=True)
class LinearPredicate:
    """Linear predicate ``P(x) = sum(coeff * x_agent[component]) + const >= 0``.

    Parameters
    ----------
    terms : tuple of (int, int, float)
        ``(agent, component, coefficient)``.  Stored merged (coefficients of the same
        ``(agent, component)`` summed) and sorted by ``(agent, component)``, so that two
        equal functions written in a different order compare equal.
    const : float
        Constant term.
    """

    terms: tuple[tuple[int, int, float], ...]
    const: float

    def __post_init__(self):
        merged: dict[tuple[int, int], float] = {}
        for term in _tuple(self.terms, "LinearPredicate.terms"):
            term = _tuple(term, "LinearPredicate.terms[...]")
            if len(term) != 3:
                raise ValueError(
                    f"LinearPredicate term must be (agent, component, coefficient), got {term!r}"
                )
            agent = _agent_id(term[0], "LinearPredicate agent")
            component = term[1]
            if isinstance(component, bool) or not isinstance(component, numbers.Integral):
                raise TypeError(f"LinearPredicate component must be an integer, got {component!r}")
            if component < 0:
                raise ValueError(f"LinearPredicate component must be >= 0, got {component!r}")
            key = (agent, int(component))
            merged[key] = merged.get(key, 0.0) + _real(term[2], "LinearPredicate coefficient")
        if not merged:
            raise ValueError("LinearPredicate needs at least one term")
        terms = tuple((a, k, c) for (a, k), c in sorted(merged.items()))
        for a, k, c in terms:
            # Summing finite coefficients can still overflow.
            _real(c, f"LinearPredicate coefficient of x{a}[{k}]")
        object.__setattr__(self, "terms", terms)
        object.__setattr__(self, "const", _real(self.const, "LinearPredicate.const"))


Predicate = Union[NormPredicate, LinearPredicate]


@dataclass(frozen=True)
class Not:
    """Negation of a single predicate, ``P -> -P`` (the fragment has only ``not mu``)."""

    predicate: Predicate

    def __post_init__(self):
        if not isinstance(self.predicate, (NormPredicate, LinearPredicate)):
            raise TypeError(f"Not applies to a single predicate only, got {self.predicate!r}")


@dataclass(frozen=True)
class TrueFormula:
    """The formula ``true``; its robustness is ``+inf``."""


@dataclass(frozen=True)
class And:
    """n-ary conjunction of non-temporal formulas.

    :func:`parse` and :func:`conjunction` build it flattened (no ``And`` child); a
    nested ``And`` is accepted and means the same, since ``min`` is associative.
    """

    children: tuple

    def __post_init__(self):
        children = _tuple(self.children, "And.children")
        if len(children) < 2:
            raise ValueError(
                f"And needs at least 2 children, got {len(children)}; use conjunction()"
            )
        for child in children:
            if not isinstance(child, _NON_TEMPORAL):
                raise TypeError(f"And children must be non-temporal formulas, got {child!r}")
        object.__setattr__(self, "children", children)


_PREDICATES = (NormPredicate, LinearPredicate, Not)
_NON_TEMPORAL = (NormPredicate, LinearPredicate, Not, TrueFormula, And)
NonTemporal = Union[NormPredicate, LinearPredicate, Not, TrueFormula, And]


def _interval(a, b, label: str) -> tuple[float, float]:
    a = _real(a, f"{label} start")
    b = _real(b, f"{label} end")
    if not 0.0 <= a <= b:
        raise ValueError(f"interval {label}[{a!r}, {b!r}] needs 0 <= a <= b")
    return a, b


def _require_psi(psi, label: str):
    if not isinstance(psi, _NON_TEMPORAL):
        raise TypeError(f"{label} applies to a non-temporal formula, got {psi!r}")


@dataclass(frozen=True)
class Always:
    """``G[a,b] psi``: psi holds at every time in ``[t + a, t + b]``."""

    a: float
    b: float
    psi: NonTemporal

    def __post_init__(self):
        a, b = _interval(self.a, self.b, "G")
        _require_psi(self.psi, "G")
        object.__setattr__(self, "a", a)
        object.__setattr__(self, "b", b)


@dataclass(frozen=True)
class Eventually:
    """``F[a,b] psi``: psi holds at some time in ``[t + a, t + b]``."""

    a: float
    b: float
    psi: NonTemporal

    def __post_init__(self):
        a, b = _interval(self.a, self.b, "F")
        _require_psi(self.psi, "F")
        object.__setattr__(self, "a", a)
        object.__setattr__(self, "b", b)


@dataclass(frozen=True)
class EventuallyAlways:
    """``F[a,b] G[c,d] psi``: from some ``t1`` in ``[t + a, t + b]``, psi holds on
    ``[t1 + c, t1 + d]``."""

    a: float
    b: float
    c: float
    d: float
    psi: NonTemporal

    def __post_init__(self):
        a, b = _interval(self.a, self.b, "F")
        c, d = _interval(self.c, self.d, "G")
        _require_psi(self.psi, "F G")
        object.__setattr__(self, "a", a)
        object.__setattr__(self, "b", b)
        object.__setattr__(self, "c", c)
        object.__setattr__(self, "d", d)


_TEMPORAL = (Always, Eventually, EventuallyAlways)
Temporal = Union[Always, Eventually, EventuallyAlways]
Formula = Union[NonTemporal, Temporal]


def conjunction(*children) -> NonTemporal:
    """Conjunction of non-temporal formulas, flattened.

    Parameters
    ----------
    *children : non-temporal formulas
        ``And`` children are spliced in place.

    Returns
    -------
    formula
        ``TrueFormula()`` for no child, the child itself for one, an ``And`` otherwise.
    """
    flat = []
    for child in children:
        _require_psi(child, "conjunction")
        if isinstance(child, And):
            inner = conjunction(*child.children)
            flat.extend(inner.children if isinstance(inner, And) else (inner,))
        else:
            flat.append(child)
    if not flat:
        return TrueFormula()
    if len(flat) == 1:
        return flat[0]
    return And(tuple(flat))


# --------------------------------------------------------------------------------------
# Structure
# --------------------------------------------------------------------------------------


def non_temporal(formula) -> NonTemporal:
    """The non-temporal part psi of a temporal formula; psi itself for a psi."""
    if isinstance(formula, _TEMPORAL):
        return formula.psi
    if isinstance(formula, _NON_TEMPORAL):
        return formula
    raise TypeError(f"not an STL formula: {formula!r}")


def predicates_of(formula) -> tuple:
    """The conjuncts psi_{i,j} of the paper's Remark on composite tasks.

    Parameters
    ----------
    formula : formula
        Temporal or not.

    Returns
    -------
    tuple
        ``NormPredicate``, ``LinearPredicate`` and ``Not`` leaves in text order;
        ``true`` contributes none.
    """
    found: list = []
    _collect_predicates(non_temporal(formula), found)
    return tuple(found)


def _collect_predicates(psi, found: list) -> None:
    if isinstance(psi, And):
        for child in psi.children:
            _collect_predicates(child, found)
    elif isinstance(psi, _PREDICATES):
        found.append(psi)


def _predicate_agents(pred) -> tuple[int, ...]:
    if isinstance(pred, Not):
        pred = pred.predicate
    if isinstance(pred, NormPredicate):
        return pred.agents
    return tuple(dict.fromkeys(agent for agent, _, _ in pred.terms))


def agents_of(formula) -> frozenset[int]:
    """Every agent whose state the formula reads."""
    return frozenset(a for pred in predicates_of(formula) for a in _predicate_agents(pred))


def window(formula, t_star: float | None = None) -> tuple[float, float]:
    """The time window T^wdw over which the task must hold (section "Observer-based
    task satisfaction").

    Parameters
    ----------
    formula : Always, Eventually or EventuallyAlways
    t_star : float, optional
        Satisfaction time ``t*`` in ``[a, b]`` of an F or F G task (default ``b``).
        Ignored for G, whose window does not depend on it.

    Returns
    -------
    (float, float)
        ``[a, b]`` for G, ``(t*, t*)`` for F, ``[t* + c, t* + d]`` for F G.
    """
    if isinstance(formula, Always):
        return (formula.a, formula.b)
    if not isinstance(formula, (Eventually, EventuallyAlways)):
        raise TypeError(f"window is defined for temporal formulas, got {formula!r}")
    if t_star is None:
        t = formula.b
    else:
        t = _real(t_star, "t_star")
        if not formula.a <= t <= formula.b:
            raise ValueError(
                f"t_star = {t!r} is outside the interval F[{formula.a!r}, {formula.b!r}]"
            )
    if isinstance(formula, Eventually):
        return (t, t)
    return (t + formula.c, t + formula.d)


# --------------------------------------------------------------------------------------
# Text form
# --------------------------------------------------------------------------------------

# ASCII only: str.isdigit and \d accept other scripts' digits, which float() would then
# read silently.
_NUMBER = re.compile(r"(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?")
_IDENTIFIER = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
_AGENT_REF = re.compile(r"([px])([0-9]*)")
_KEYWORDS = ("G", "F", "true", "and")
_COMPARISONS = ("<=", ">=", "<", ">")
_SYMBOLS = {
    "(": "(", ")": ")", "[": "[", "]": "]", ",": ",", "|": "|", "^": "^", "*": "*",
    "+": "+", "-": "-", "!": "!", "¬": "!", "&": "&", "∧": "&", "<": "<", ">": ">",
    "≤": "<=", "≥": ">=",
}
# Python's int() refuses digit strings past 4300 characters; no agent id needs 19 digits.
_MAX_INDEX_DIGITS = 18
# Each level costs a few stack frames; this keeps any input far from RecursionError.
_MAX_NESTING = 50


class _Token(NamedTuple):
    kind: str  # "num", "ident", "end", or the symbol itself ("(", "<=", "&", ...)
    text: str
    start: int  # 0-based index into the text
    value: float = 0.0


def _describe(token: _Token) -> str:
    return "end of input" if token.kind == "end" else repr(token.text)


class _Linear(NamedTuple):
    coefficients: dict
    const: float


class _Norm(NamedTuple):
    agents: tuple
    offset: tuple


class _Parser:
    """Recursive descent over a token list; every failure is a StlSyntaxError."""

    def __init__(self, text: str, field: str | None):
        self.text = text
        self.field = field
        self.depth = 0
        self.pos = 0
        self.tokens = self._tokenize()

    # -- plumbing ---------------------------------------------------------------------

    def error(self, message: str, column: int) -> StlSyntaxError:
        return StlSyntaxError(message, self.text, column, self.field)

    def _tokenize(self) -> list[_Token]:
        text, n, i = self.text, len(self.text), 0
        tokens = []
        while i < n:
            ch = text[i]
            if ch.isspace():
                i += 1
                continue
            if ch in "0123456789" or (ch == "." and i + 1 < n and text[i + 1] in "0123456789"):
                match = _NUMBER.match(text, i)
                j = match.end()
                if j < n and (text[j].isalnum() or text[j] in "._"):
                    if text[j] in "eE":
                        hint = ", the exponent needs digits"
                    elif text[j].isalpha():
                        hint = ", use '*' for a product"
                    else:
                        hint = ""
                    raise self.error(
                        f"malformed number {text[i:j]!r}: unexpected {text[j]!r}{hint}", j + 1
                    )
                value = float(match.group())
                if not math.isfinite(value):
                    raise self.error(f"number {match.group()!r} is out of range", i + 1)
                tokens.append(_Token("num", match.group(), i, value))
                i = j
                continue
            if ch.isascii() and (ch.isalpha() or ch == "_"):
                word = _IDENTIFIER.match(text, i).group()
                tokens.append(_Token("&" if word == "and" else "ident", word, i))
                i += len(word)
                continue
            two = text[i:i + 2]
            if two in ("<=", ">="):
                tokens.append(_Token(two, two, i))
                i += 2
                continue
            if ch in _SYMBOLS:
                tokens.append(_Token(_SYMBOLS[ch], ch, i))
                i += 1
                continue
            hint = "; comparisons are <=, >=, < and >" if ch == "=" else ""
            raise self.error(f"unexpected character {ch!r}{hint}", i + 1)
        tokens.append(_Token("end", "", n))
        return tokens

    def peek(self) -> _Token:
        return self.tokens[self.pos]

    def advance(self) -> _Token:
        token = self.tokens[self.pos]
        if token.kind != "end":
            self.pos += 1
        return token

    def expect(self, kind: str, what: str) -> _Token:
        token = self.peek()
        if token.kind != kind:
            raise self.error(f"expected {what}, found {_describe(token)}", token.start + 1)
        return self.advance()

    def keyword(self, token: _Token, *words: str) -> bool:
        return token.kind == "ident" and token.text in words

    def build(self, column: int, cls, *args):
        # The parser checks what it can at the right column first; this catches the rest
        # (e.g. coefficients that overflow when summed) so that only StlSyntaxError escapes.
        try:
            return cls(*args)
        except (ValueError, TypeError) as exc:
            raise self.error(str(exc), column) from None

    def enter(self, token: _Token) -> None:
        self.depth += 1
        if self.depth > _MAX_NESTING:
            raise self.error(
                f"formula nested more than {_MAX_NESTING} levels deep", token.start + 1
            )

    # -- grammar ----------------------------------------------------------------------

    def formula(self):
        first = self.peek()
        if first.kind == "end":
            raise self.error("expected a formula, found end of input", first.start + 1)
        if self.keyword(first, "G", "F"):
            result = self.temporal()
            rest = self.peek()
            if rest.kind == "&":
                raise self.error(
                    "a temporal formula cannot be conjoined: write the conjunction in "
                    "parentheses after the operator, G[a,b](psi1 & psi2)",
                    rest.start + 1,
                )
            if rest.kind != "end":
                raise self.error(
                    f"expected end of input after the temporal formula, found {_describe(rest)}",
                    rest.start + 1,
                )
            return result
        result = self.psi()
        rest = self.peek()
        if rest.kind != "end":
            raise self.error(
                f"expected '&' or end of input, found {_describe(rest)}", rest.start + 1
            )
        return result

    def temporal(self):
        op = self.advance()
        a, b = self.interval(op)
        if op.text == "F" and self.keyword(self.peek(), "G"):
            inner = self.advance()
            c, d = self.interval(inner)
            return self.build(op.start + 1, EventuallyAlways, a, b, c, d, self.unary())
        cls = Always if op.text == "G" else Eventually
        return self.build(op.start + 1, cls, a, b, self.unary())

    def interval(self, op: _Token) -> tuple[float, float]:
        left = self.expect("[", f"'[' after '{op.text}'")
        a = self.signed_number("the interval start")
        self.expect(",", "',' between the interval bounds")
        b = self.signed_number("the interval end")
        right = self.expect("]", "']' after the interval end")
        written = self.text[left.start:right.start + 1]
        if a < 0:
            raise self.error(f"interval {written} has a < 0", left.start + 1)
        if a > b:
            raise self.error(f"interval {written} has a > b", left.start + 1)
        return a, b

    def signed_number(self, what: str) -> float:
        sign = self.optional_sign()
        token = self.peek()
        if token.kind != "num":
            raise self.error(
                f"expected a number for {what}, found {_describe(token)}", token.start + 1
            )
        self.advance()
        return sign * token.value

    def optional_sign(self) -> float:
        token = self.peek()
        if token.kind in ("+", "-"):
            self.advance()
            return -1.0 if token.kind == "-" else 1.0
        return 1.0

    def psi(self):
        children = [self.unary()]
        while self.peek().kind == "&":
            self.advance()
            children.append(self.unary())
        if len(children) == 1:
            return children[0]
        flat = []
        for child in children:
            # A parenthesised child was flattened when it was parsed: one level suffices.
            flat.extend(child.children if isinstance(child, And) else (child,))
        return And(tuple(flat))

    def unary(self):
        token = self.peek()
        if token.kind == "!":
            self.advance()
            operand = self.peek()
            self.enter(token)
            inner = self.unary()
            self.depth -= 1
            if not isinstance(inner, (NormPredicate, LinearPredicate)):
                raise self.error("negation applies to a single predicate only", operand.start + 1)
            return Not(inner)
        if token.kind == "(":
            self.advance()
            self.enter(token)
            inner = self.psi()
            self.depth -= 1
            self.expect(")", f"')' to close the '(' at column {token.start + 1}")
            return inner
        if self.keyword(token, "true"):
            self.advance()
            return TrueFormula()
        if self.keyword(token, "G", "F"):
            raise self.error(
                f"temporal operator '{token.text}' is only allowed at the start of a formula "
                "(the fragment is G[a,b] psi, F[a,b] psi and F[a,b] G[c,d] psi)",
                token.start + 1,
            )
        if token.kind in ("|", "num", "+", "-", "ident"):
            return self.predicate()
        raise self.error(
            f"expected a predicate, 'true', '!' or '(', found {_describe(token)}", token.start + 1
        )

    def predicate(self):
        start = self.peek()
        column = start.start + 1
        lhs = self.side()
        op = self.peek()
        if op.kind not in _COMPARISONS:
            raise self.error(
                f"expected a comparison '<=' or '>=', found {_describe(op)}", op.start + 1
            )
        self.advance()
        rhs_token = self.peek()
        rhs = self.side()
        after = self.peek()
        if after.kind in _COMPARISONS:
            raise self.error(
                "chained comparisons are not supported: write a conjunction", after.start + 1
            )
        less = op.kind in ("<=", "<")
        if isinstance(lhs, _Norm):
            if not isinstance(rhs, _Linear) or rhs.coefficients:
                raise self.error(
                    "expected a number on the other side of a squared norm", rhs_token.start + 1
                )
            return self.build(column, NormPredicate, lhs.agents, lhs.offset, rhs.const, less)
        if isinstance(rhs, _Norm):
            if lhs.coefficients:
                raise self.error("expected a number on the other side of a squared norm", column)
            return self.build(column, NormPredicate, rhs.agents, rhs.offset, lhs.const, not less)
        # P = lhs - rhs for '>=' and rhs - lhs for '<=', so that the predicate holds at P >= 0.
        plus, minus = (rhs, lhs) if less else (lhs, rhs)
        coefficients = dict(plus.coefficients)
        for key, coeff in minus.coefficients.items():
            coefficients[key] = coefficients.get(key, 0.0) - coeff
        if not coefficients:
            raise self.error("predicate does not depend on any agent", column)
        terms = tuple((agent, k, coeff) for (agent, k), coeff in coefficients.items())
        return self.build(column, LinearPredicate, terms, plus.const - minus.const)

    def side(self):
        return self.norm() if self.peek().kind == "|" else self.linear()

    def linear(self) -> _Linear:
        coefficients: dict[tuple[int, int], float] = {}
        const = 0.0
        sign = self.optional_sign()
        while True:
            token = self.peek()
            if token.kind == "num":
                self.advance()
                if self.peek().kind == "*":
                    self.advance()
                    key = self.variable()
                    coefficients[key] = coefficients.get(key, 0.0) + sign * token.value
                else:
                    const += sign * token.value
            elif token.kind == "ident":
                key = self.variable()
                coefficients[key] = coefficients.get(key, 0.0) + sign
            else:
                raise self.error(
                    f"expected a number, x<i>[k] or p<i>[k], found {_describe(token)}",
                    token.start + 1,
                )
            joiner = self.peek()
            if joiner.kind == "*":
                raise self.error(
                    "expected '+', '-' or a comparison; a coefficient goes before its "
                    "variable (c*x<i>[k]) and variables do not multiply",
                    joiner.start + 1,
                )
            if joiner.kind not in ("+", "-"):
                return _Linear(coefficients, const)
            self.advance()
            sign = (-1.0 if joiner.kind == "-" else 1.0) * self.optional_sign()

    def agent_ref(self, token: _Token, what: str) -> tuple[str, int]:
        match = _AGENT_REF.fullmatch(token.text) if token.kind == "ident" else None
        if match is None:
            if token.kind == "ident" and token.text not in _KEYWORDS:
                raise self.error(f"unknown identifier {token.text!r}", token.start + 1)
            raise self.error(f"expected {what}, found {_describe(token)}", token.start + 1)
        letter, digits = match.groups()
        index_column = token.start + 2
        if not digits:
            raise self.error(f"expected an agent index after {letter!r}", index_column)
        if len(digits) > _MAX_INDEX_DIGITS:
            raise self.error("agent index is too large", index_column)
        agent = int(digits)
        if agent < 1:
            raise self.error("agent index must be a positive integer", index_column)
        return letter, agent

    def variable(self) -> tuple[int, int]:
        token = self.peek()
        if token.kind != "ident":
            raise self.error(
                f"expected x<i>[k] or p<i>[k] after '*', found {_describe(token)}", token.start + 1
            )
        letter, agent = self.agent_ref(token, "x<i>[k] or p<i>[k]")
        self.advance()
        self.expect("[", f"'[' after '{token.text}' (write {token.text}[k] for component k)")
        index = self.peek()
        if index.kind != "num":
            raise self.error(
                f"expected a component index, found {_describe(index)}", index.start + 1
            )
        if not index.text.isdigit():
            raise self.error("component index must be a non-negative integer", index.start + 1)
        if len(index.text) > _MAX_INDEX_DIGITS:
            raise self.error("component index is too large", index.start + 1)
        component = int(index.text)
        if letter == "p" and component > 1:
            raise self.error(
                f"position component must be 0 or 1, got {component}", index.start + 1
            )
        self.advance()
        self.expect("]", "']' after the component index")
        return agent, component

    def position(self) -> int:
        token = self.peek()
        letter, agent = self.agent_ref(token, "a position p<i>")
        if letter != "p":
            raise self.error(
                f"expected a position p<i> inside |...|, found {token.text!r}", token.start + 1
            )
        self.advance()
        if self.peek().kind == "[":
            raise self.error(
                "inside |...| write the whole position p<i>, not a component",
                self.peek().start + 1,
            )
        return agent

    def vector(self) -> tuple[float, float]:
        self.expect("[", "'[' to open the offset vector")
        first = self.signed_number("the first offset component")
        self.expect(",", "',' between the offset components")
        second = self.signed_number("the second offset component")
        token = self.peek()
        if token.kind == ",":
            raise self.error(
                "an offset has exactly 2 components (a planar position)", token.start + 1
            )
        self.expect("]", "']' after the offset vector")
        return first, second

    def signed_vector(self, sign: _Token) -> tuple[float, float]:
        x, y = self.vector()
        return (x, y) if sign.kind == "-" else (-x, -y)

    def norm(self) -> _Norm:
        self.advance()  # "|"
        first = self.position()
        agents, offset = (first,), (0.0, 0.0)
        sign = self.peek()
        if sign.kind in ("+", "-"):
            self.advance()
            token = self.peek()
            if token.kind == "[":
                offset = self.signed_vector(sign)
            elif sign.kind == "+":
                raise self.error(
                    "expected '[' after '+': two positions are compared by their difference "
                    "p<i> - p<j>",
                    token.start + 1,
                )
            else:
                second = self.position()
                if second == first:
                    raise self.error(
                        f"a pair predicate needs two distinct agents, got p{first} twice",
                        token.start + 1,
                    )
                agents = (first, second)
                sign = self.peek()
                if sign.kind in ("+", "-"):
                    self.advance()
                    offset = self.signed_vector(sign)
        self.expect("|", "'|' to close the norm")
        caret = self.peek()
        if caret.kind != "^":
            raise self.error(
                f"expected '^2' after the norm (predicates use the squared norm), found "
                f"{_describe(caret)}",
                caret.start + 1,
            )
        self.advance()
        exponent = self.peek()
        if exponent.kind != "num" or exponent.value != 2.0:
            raise self.error(
                f"expected exponent 2 after '^', found {_describe(exponent)}", exponent.start + 1
            )
        self.advance()
        return _Norm(agents, offset)


def parse(text: str, field: str | None = None) -> Formula:
    """Read a formula from its text form (grammar in the module docstring).

    Parameters
    ----------
    text : str
        E.g. ``"G[4,5](|p1 - [0,2]|^2 <= 7.05 & |p1 - p2|^2 <= 26.75)"``.
    field : str, optional
        Dotted path of the scenario field the text came from, for the error message.

    Returns
    -------
    formula
        A temporal formula, or a non-temporal psi when no operator is written.

    Raises
    ------
    StlSyntaxError
        For any text that does not parse, with the 1-based column of the offending
        character and what was expected there.
    """
    if not isinstance(text, str):
        raise TypeError(f"parse expects a str, got {type(text).__name__}")
    return _Parser(text, field).formula()


def _number(value: float) -> str:
    # repr() is the shortest text that reads back to the same float; integers print bare
    # so that the case-study tasks read as written.
    if value == 0.0:
        return "0"
    if value.is_integer() and abs(value) < 1e15:
        return str(int(value))
    return repr(value)


def _format_psi(psi) -> str:
    if isinstance(psi, TrueFormula):
        return "true"
    if isinstance(psi, Not):
        return f"!({_format_psi(psi.predicate)})"
    if isinstance(psi, NormPredicate):
        inside = f"p{psi.agents[0]}"
        if len(psi.agents) == 2:
            inside += f" - p{psi.agents[1]}"
        if len(psi.agents) == 1 or psi.offset != (0.0, 0.0):
            inside += f" - [{_number(psi.offset[0])}, {_number(psi.offset[1])}]"
        return f"|{inside}|^2 {'<=' if psi.upper else '>='} {_number(psi.bound)}"
    if isinstance(psi, LinearPredicate):
        parts = []
        for agent, k, coeff in psi.terms:
            magnitude = abs(coeff)
            term = f"x{agent}[{k}]" if magnitude == 1.0 else f"{_number(magnitude)}*x{agent}[{k}]"
            if parts:
                parts.append(f" - {term}" if coeff < 0 else f" + {term}")
            else:
                parts.append(f"-{term}" if coeff < 0 else term)
        return f"{''.join(parts)} >= {_number(-psi.const)}"
    if isinstance(psi, And):
        return " & ".join(
            f"({_format_psi(c)})" if isinstance(c, And) else _format_psi(c) for c in psi.children
        )
    raise TypeError(f"not an STL formula: {psi!r}")


def format_formula(formula) -> str:
    """Text form of a formula; ``parse(format_formula(f)) == f`` for every flattened
    formula (those that :func:`parse` and :func:`conjunction` build).

    Parameters
    ----------
    formula : formula

    Returns
    -------
    str
    """
    if isinstance(formula, Always):
        return f"G[{_number(formula.a)}, {_number(formula.b)}]({_format_psi(formula.psi)})"
    if isinstance(formula, Eventually):
        return f"F[{_number(formula.a)}, {_number(formula.b)}]({_format_psi(formula.psi)})"
    if isinstance(formula, EventuallyAlways):
        return (
            f"F[{_number(formula.a)}, {_number(formula.b)}] "
            f"G[{_number(formula.c)}, {_number(formula.d)}]({_format_psi(formula.psi)})"
        )
    return _format_psi(formula)


# --------------------------------------------------------------------------------------
# Predicate functions and their gradients
# --------------------------------------------------------------------------------------


def _state(states: Mapping, agent: int, ndim: int) -> np.ndarray:
    try:
        x = states[agent]
    except KeyError:
        raise KeyError(f"no state given for agent {agent}") from None
    x = np.asarray(x, dtype=float)
    if x.ndim != ndim:
        shape = "(n,)" if ndim == 1 else "(len(times), n)"
        raise ValueError(f"state of agent {agent} must have shape {shape}, got {x.shape}")
    return x


def _evaluate(pred, states: Mapping[int, np.ndarray]):
    """P over states of shape (n_i,) or, for a trace, (T, n_i); returns shape () or (T,)."""
    if isinstance(pred, Not):
        return -_evaluate(pred.predicate, states)
    if isinstance(pred, NormPredicate):
        e = _position(states, pred.agents[0]) - np.asarray(pred.offset)
        if len(pred.agents) == 2:
            e = e - _position(states, pred.agents[1])
        q = np.sum(e * e, axis=-1)
        return pred.bound - q if pred.upper else q - pred.bound
    total = pred.const
    for agent, k, coeff in pred.terms:
        total = total + coeff * _component(states, agent, k)
    return total


def _position(states, agent):
    x = states[agent]
    if x.shape[-1] < 2:
        raise ValueError(
            f"state of agent {agent} has {x.shape[-1]} component(s); a position needs 2"
        )
    return x[..., :2]


def _component(states, agent, k):
    x = states[agent]
    if k >= x.shape[-1]:
        raise ValueError(
            f"state of agent {agent} has {x.shape[-1]} component(s); "
            f"the predicate reads x{agent}[{k}]"
        )
    return x[..., k]


def _require_predicate(pred) -> None:
    if not isinstance(pred, _PREDICATES):
        raise TypeError(
            f"expected a predicate (NormPredicate, LinearPredicate or Not), got {pred!r}"
        )


def predicate_value(pred, states: Mapping[int, np.ndarray]) -> float:
    """Predicate function P at one instant.

    Parameters
    ----------
    pred : NormPredicate, LinearPredicate or Not
    states : Mapping[int, ndarray]
        State ``x_i``, shape ``(n_i,)``, of at least every agent the predicate reads.

    Returns
    -------
    float
    """
    _require_predicate(pred)
    local = {a: _state(states, a, 1) for a in _predicate_agents(pred)}
    return float(_evaluate(pred, local))


def predicate_gradient(pred, states: Mapping[int, np.ndarray]) -> dict[int, np.ndarray]:
    """Gradient of P with respect to the full state of each agent it reads.

    Parameters
    ----------
    pred : NormPredicate, LinearPredicate or Not
    states : Mapping[int, ndarray]
        State ``x_i``, shape ``(n_i,)``.

    Returns
    -------
    dict[int, ndarray]
        ``dP/dx_i``, shape ``(n_i,)``, for each agent ``i`` of the predicate; components
        beyond the position are zero for a norm predicate.
    """
    _require_predicate(pred)
    sign = 1.0
    if isinstance(pred, Not):
        sign, pred = -1.0, pred.predicate
    local = {a: _state(states, a, 1) for a in _predicate_agents(pred)}
    grads = {a: np.zeros(x.shape[0]) for a, x in local.items()}
    if isinstance(pred, NormPredicate):
        e = _position(local, pred.agents[0]) - np.asarray(pred.offset)
        if len(pred.agents) == 2:
            e = e - _position(local, pred.agents[1])
        # dq/dp_a = 2e, dq/dp_b = -2e; P = bound - q flips the sign.
        dq = 2.0 * e * (-sign if pred.upper else sign)
        grads[pred.agents[0]][:2] = dq
        if len(pred.agents) == 2:
            grads[pred.agents[1]][:2] = -dq
        return grads
    for agent, k, coeff in pred.terms:
        _component(local, agent, k)
        grads[agent][k] += sign * coeff
    return grads


# --------------------------------------------------------------------------------------
# Robustness of psi
# --------------------------------------------------------------------------------------


def _eta(eta) -> float:
    eta = _real(eta, "eta")
    if eta <= 0.0:
        raise ValueError(f"eta must be > 0, got {eta!r}")
    return eta


def _require_non_temporal(psi, name: str) -> None:
    if isinstance(psi, _TEMPORAL):
        raise TypeError(
            f"{name} takes a non-temporal formula psi; use temporal_robustness for {psi!r}"
        )
    if not isinstance(psi, _NON_TEMPORAL):
        raise TypeError(f"not an STL formula: {psi!r}")


def _smooth_min_axis0(values: np.ndarray, eta: float) -> np.ndarray:
    m = np.min(values, axis=0)
    finite = np.isfinite(m)
    # Subtracting the minimum keeps every exponent <= 0: no overflow, and the minimal
    # entry contributes exactly 1, so the result never exceeds the exact minimum.
    shift = np.where(finite, m, 0.0)
    with np.errstate(over="ignore", divide="ignore", invalid="ignore"):
        total = np.sum(np.exp(-eta * (values - shift)), axis=0)
        smooth = shift - np.log(total) / eta
    return np.where(finite, smooth, m)


def _values_1d(values, name: str) -> np.ndarray:
    values = np.asarray(values, dtype=float)
    if values.ndim != 1 or values.size == 0:
        raise ValueError(f"{name} needs a non-empty 1-D array of values, got shape {values.shape}")
    return values


def smooth_min(values: np.ndarray, eta: float) -> float:
    """Smooth minimum ``-1/eta ln(sum_j exp(-eta v_j))`` (the paper's smooth minimum
    among modified robustness / funnels).

    Parameters
    ----------
    values : ndarray, shape (z,)
    eta : float
        Sharpness, > 0.

    Returns
    -------
    float
        At most ``min(values)`` and at least ``min(values) - ln(z)/eta``; equal to the
        value itself when ``z == 1``.
    """
    values = _values_1d(values, "smooth_min")
    return float(_smooth_min_axis0(values[:, None], _eta(eta))[0])


def softmin_weights(values: np.ndarray, eta: float) -> np.ndarray:
    """Derivative of :func:`smooth_min` with respect to each value.

    Parameters
    ----------
    values : ndarray, shape (z,)
    eta : float
        Sharpness, > 0.

    Returns
    -------
    ndarray, shape (z,)
        ``exp(-eta v_j) / sum_k exp(-eta v_k)``: non-negative, sums to 1.
    """
    values = _values_1d(values, "softmin_weights")
    eta = _eta(eta)
    m = np.min(values)
    if not np.isfinite(m):
        # All +inf, or some -inf: the limit shares the weight among the minimal entries.
        at_min = (values == m).astype(float)
        return at_min / np.sum(at_min)
    z = np.exp(-eta * (values - m))
    return z / np.sum(z)


def robustness(psi, states: Mapping[int, np.ndarray]) -> float:
    """Exact robustness rho^psi: min over conjuncts, -P under negation, +inf for true.

    Parameters
    ----------
    psi : non-temporal formula
    states : Mapping[int, ndarray]
        State ``x_i``, shape ``(n_i,)``, of every agent in ``agents_of(psi)``.

    Returns
    -------
    float
    """
    _require_non_temporal(psi, "robustness")
    values = [predicate_value(p, states) for p in predicates_of(psi)]
    return min(values) if values else math.inf


def smooth_robustness(psi, states: Mapping[int, np.ndarray], eta: float) -> float:
    """Smooth robustness bar-rho^psi: :func:`smooth_min` over the flattened conjuncts.

    Parameters
    ----------
    psi : non-temporal formula
    states : Mapping[int, ndarray]
        State ``x_i``, shape ``(n_i,)``.
    eta : float
        Sharpness, > 0.

    Returns
    -------
    float
        The predicate value itself for a single conjunct; +inf when every conjunct is
        ``true``.
    """
    _require_non_temporal(psi, "smooth_robustness")
    eta = _eta(eta)
    values = [predicate_value(p, states) for p in predicates_of(psi)]
    if not values:
        return math.inf
    if len(values) == 1:
        return values[0]
    return smooth_min(np.array(values), eta)


def robustness_gradient(
    psi, states: Mapping[int, np.ndarray], eta: float | None = None
) -> dict[int, np.ndarray]:
    """Gradient of the robustness of psi with respect to each agent's state.

    Parameters
    ----------
    psi : non-temporal formula
    states : Mapping[int, ndarray]
        State ``x_i``, shape ``(n_i,)``.
    eta : float, optional
        With it, the gradient of :func:`smooth_robustness` (softmin weights times the
        predicate gradients); without it, that of :func:`robustness`, i.e. of the
        minimal conjunct (the first one on a tie).

    Returns
    -------
    dict[int, ndarray]
        ``d rho / d x_i``, shape ``(n_i,)``, for every ``i`` in ``agents_of(psi)``
        (zeros for an agent that the active conjunct does not read).
    """
    _require_non_temporal(psi, "robustness_gradient")
    if eta is not None:
        eta = _eta(eta)
    grads = {a: np.zeros(_state(states, a, 1).shape[0]) for a in sorted(agents_of(psi))}
    preds = predicates_of(psi)
    if not preds:
        return grads
    values = np.array([predicate_value(p, states) for p in preds])
    if eta is None:
        weights = np.zeros(len(preds))
        weights[int(np.argmin(values))] = 1.0
    else:
        weights = softmin_weights(values, eta)
    for weight, pred in zip(weights, preds):
        if weight == 0.0:
            continue
        for agent, g in predicate_gradient(pred, states).items():
            grads[agent] += weight * g
    return grads


# --------------------------------------------------------------------------------------
# Monitoring a sampled trace
# --------------------------------------------------------------------------------------


def _times(times) -> np.ndarray:
    times = np.asarray(times, dtype=float)
    if times.ndim != 1 or times.size == 0:
        raise ValueError(f"times must be a non-empty 1-D array, got shape {times.shape}")
    if not np.all(np.isfinite(times)):
        raise ValueError("times must be finite")
    return times


def robustness_trace(
    psi, times: np.ndarray, trace: Mapping[int, np.ndarray], eta: float | None = None
) -> np.ndarray:
    """Robustness of psi at every sample of a trace.

    Parameters
    ----------
    psi : non-temporal formula
    times : ndarray, shape (T,)
        Sample times.
    trace : Mapping[int, ndarray]
        ``trace[i]``, shape ``(T, n_i)``: agent ``i``'s state at each sample.
    eta : float, optional
        Use the smooth robustness with this sharpness instead of the exact one.

    Returns
    -------
    ndarray, shape (T,)
    """
    _require_non_temporal(psi, "robustness_trace")
    if eta is not None:
        eta = _eta(eta)
    times = _times(times)
    preds = predicates_of(psi)
    if not preds:
        return np.full(times.shape, np.inf)
    states = {}
    for agent in agents_of(psi):
        x = _state(trace, agent, 2)
        if x.shape[0] != times.shape[0]:
            raise ValueError(
                f"trace of agent {agent} has {x.shape[0]} samples, times has {times.shape[0]}"
            )
        states[agent] = x
    values = np.stack([np.broadcast_to(_evaluate(p, states), times.shape) for p in preds])
    if eta is None or len(preds) == 1:
        return values.min(axis=0)
    return _smooth_min_axis0(values, eta)


def _sample_range(times: np.ndarray, start: float, end: float, label: str) -> tuple[int, int]:
    lo = int(np.searchsorted(times, start - WINDOW_TOLERANCE, side="left"))
    hi = int(np.searchsorted(times, end + WINDOW_TOLERANCE, side="right"))
    if hi <= lo:
        raise ValueError(
            f"no sample of the trace falls in the window [{start!r}, {end!r}] of {label}"
        )
    return lo, hi


def temporal_robustness(
    phi,
    times: np.ndarray,
    trace: Mapping[int, np.ndarray],
    t: float = 0.0,
    eta: float | None = None,
) -> float:
    """Robustness of a temporal formula at time t over a sampled trace.

    The robust semantics of the paper with the max/min over ``[t + a, t + b]`` taken
    over the samples that fall in it (edges widened by ``WINDOW_TOLERANCE``).  Only the
    samples are seen: a window that runs past the end of the trace is judged on the
    samples it holds.

    Parameters
    ----------
    phi : Always, Eventually or EventuallyAlways
    times : ndarray, shape (T,)
        Sample times, strictly increasing.
    trace : Mapping[int, ndarray]
        ``trace[i]``, shape ``(T, n_i)``.
    t : float
        Time at which the formula is evaluated.
    eta : float, optional
        Smooth robustness of psi with this sharpness instead of the exact one.

    Returns
    -------
    float

    Raises
    ------
    ValueError
        If no sample falls in a window (naming it), or the times are not increasing.
    """
    if not isinstance(phi, _TEMPORAL):
        raise TypeError(f"temporal_robustness takes G, F or F G formulas, got {phi!r}")
    t = _real(t, "t")
    times = _times(times)
    if np.any(np.diff(times) <= 0.0):
        raise ValueError("times must be strictly increasing")
    rho = robustness_trace(phi.psi, times, trace, eta)
    if isinstance(phi, Always):
        lo, hi = _sample_range(times, t + phi.a, t + phi.b, f"G[{phi.a!r}, {phi.b!r}]")
        return float(np.min(rho[lo:hi]))
    if isinstance(phi, Eventually):
        lo, hi = _sample_range(times, t + phi.a, t + phi.b, f"F[{phi.a!r}, {phi.b!r}]")
        return float(np.max(rho[lo:hi]))
    lo, hi = _sample_range(times, t + phi.a, t + phi.b, f"F[{phi.a!r}, {phi.b!r}]")
    t1 = times[lo:hi]
    inner_lo = np.searchsorted(times, t1 + phi.c - WINDOW_TOLERANCE, side="left")
    inner_hi = np.searchsorted(times, t1 + phi.d + WINDOW_TOLERANCE, side="right")
    empty = np.flatnonzero(inner_hi <= inner_lo)
    if empty.size:
        first = t1[empty[0]]
        raise ValueError(
            f"no sample of the trace falls in the window [{first + phi.c!r}, {first + phi.d!r}] "
            f"of G[{phi.c!r}, {phi.d!r}] at t1 = {first!r}"
        )
    # One reduceat over interleaved (start, end) pairs gives every inner-window minimum
    # without a Python loop; the padding keeps an end index equal to T in range, and the
    # odd slots (between windows) are discarded.
    padded = np.append(rho, np.inf)
    bounds = np.empty(2 * t1.size, dtype=np.intp)
    bounds[0::2] = inner_lo
    bounds[1::2] = inner_hi
    inner_min = np.minimum.reduceat(padded, bounds)[0::2]
    return float(np.max(inner_min))
