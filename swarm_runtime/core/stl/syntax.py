"""The paper's STL fragment as data: predicates, non-temporal formulas (eq. 1) and
temporal formulas (eq. 2), with the structural queries the design asks of them."""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass

import numpy as np

from ..errors import StlError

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
        raise StlError(f"{what} must be a positive agent id, got {value!r}")
    return int(value)


def _real(value, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TypeError(f"{what} must be a real number, got {value!r}")
    if not math.isfinite(value):
        raise StlError(f"{what} must be finite, got {value!r}")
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
            raise StlError(f"NormPredicate.agents must hold 1 or 2 agents, got {agents!r}")
        if len(agents) == 2 and agents[0] == agents[1]:
            raise StlError(f"NormPredicate.agents needs two distinct agents, got {agents!r}")
        offset = _tuple(self.offset, "NormPredicate.offset")
        if len(offset) != 2:
            raise StlError(f"NormPredicate.offset must have 2 components, got {offset!r}")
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
                raise StlError(
                    f"LinearPredicate term must be (agent, component, coefficient), got {term!r}"
                )
            agent = _agent_id(term[0], "LinearPredicate agent")
            component = term[1]
            if isinstance(component, bool) or not isinstance(component, numbers.Integral):
                raise TypeError(f"LinearPredicate component must be an integer, got {component!r}")
            if component < 0:
                raise StlError(f"LinearPredicate component must be >= 0, got {component!r}")
            key = (agent, int(component))
            merged[key] = merged.get(key, 0.0) + _real(term[2], "LinearPredicate coefficient")
        if not merged:
            raise StlError("LinearPredicate needs at least one term")
        terms = tuple((a, k, c) for (a, k), c in sorted(merged.items()))
        for a, k, c in terms:
            # Summing finite coefficients can still overflow.
            _real(c, f"LinearPredicate coefficient of x{a}[{k}]")
        object.__setattr__(self, "terms", terms)
        object.__setattr__(self, "const", _real(self.const, "LinearPredicate.const"))


Predicate = NormPredicate | LinearPredicate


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
            raise StlError(
                f"And needs at least 2 children, got {len(children)}; use conjunction()"
            )
        for child in children:
            if not isinstance(child, _NON_TEMPORAL):
                raise TypeError(f"And children must be non-temporal formulas, got {child!r}")
        object.__setattr__(self, "children", children)


_PREDICATES = (NormPredicate, LinearPredicate, Not)
_NON_TEMPORAL = (NormPredicate, LinearPredicate, Not, TrueFormula, And)
NonTemporal = NormPredicate | LinearPredicate | Not | TrueFormula | And


def _interval(a, b, label: str) -> tuple[float, float]:
    a = _real(a, f"{label} start")
    b = _real(b, f"{label} end")
    if not 0.0 <= a <= b:
        raise StlError(f"interval {label}[{a!r}, {b!r}] needs 0 <= a <= b")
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
Temporal = Always | Eventually | EventuallyAlways
Formula = NonTemporal | Temporal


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
    flat: list = []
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
            raise StlError(
                f"t_star = {t!r} is outside the interval F[{formula.a!r}, {formula.b!r}]"
            )
    if isinstance(formula, Eventually):
        return (t, t)
    return (t + formula.c, t + formula.d)
