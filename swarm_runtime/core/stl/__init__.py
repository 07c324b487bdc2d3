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

The modules: ``syntax`` (the formula types and their structure), ``text`` (parse and
format), ``semantics`` (robustness at one time, exact and smooth, and gradients) and
``monitor`` (robustness over a sampled trace).
"""

from __future__ import annotations

from .monitor import robustness_trace, temporal_robustness
from .semantics import (predicate_gradient, predicate_value, robustness, robustness_gradient,
                        smooth_min, smooth_robustness, softmin_weights)
from .semantics import _smooth_min_axis0  # noqa: F401 - the design's funnel bank uses it
from .syntax import (Always, And, Eventually, EventuallyAlways, Formula,
                     LinearPredicate, NonTemporal, NormPredicate, Not, Predicate, Temporal,
                     TrueFormula, agents_of, conjunction, non_temporal, predicates_of, window)
from .text import format_formula, parse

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
