"""Theorem 2's free parameters, chosen for the scenario instead of fixed.

Theorem 2 holds for any performance functions that meet its conditions: how much of each
task's funnel goes to estimation (``estimation_share``: the delta each read estimate must
reach), where rho_max sits between rho(0) and rho_opt (``rho_max_position``), the level
gamma has reached at the window (``gamma_window``), how wide a reader's funnel starts
(``reader_head``) and the rate l of every exponential (``decay``, eq. (8)) are the design's
to choose. ``best`` searches them where the values as given do not certify the design:
coordinate by coordinate, each parameter over ``FREE``'s values (nearest the default
first) with the others held at the best so far, two passes, and it stops at the first
choice that certifies. Designs are compared by ``score``: certified before a caveat before
a refusal, then fewer failed conditions, fewer caveats, and a larger least margin over the
conditions that have one.

What no parameter changes, the search does not try: a task whose superlevel set is
unbounded (Assumption 9 (iii)), an avoidance predicate (Assumption 9 (i)'s concavity), a
task that does not read its owner (the rank condition), M_i (Lemma 5). Those are the
scenario's to change: ``design.repair`` proposes the changes.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace

from . import checks as conditions, feasibility
from ..records import Design
from ..scenarios.scenario import Scenario

# DesignSpec field -> the values the search tries, nearest the default first.
FREE: dict[str, tuple[float, ...]] = {
    "rho_max_position": (0.7, 0.5, 0.3),
    "estimation_share": (0.3, 0.7),
    "reader_head": (2.0, 4.5),
    "gamma_window": (0.75,),
    "decay": (1.0, 0.3),
}
PASSES = 2

# Conditions that no choice of the free parameters changes.
STRUCTURAL = (conditions.WELL_POSED, "Assumption 9 (i): every predicate concave",
              "Theorem 2 rank: the task reads its owner's state", "Lemma 5: M_i positive definite")

# Conditions whose margin is a distance to failing (the others are 1 or -1).
MARGINS = ("(i) Gamma > 0", "(i) Gamma_bar > 0 (eq. 31)", "(ii) rho_max - max_window rho^t > 0",
           "(iii) sup_x min [rho_ij(x) - max rho^t_ij] > 0",
           "Assumption 10: -Gamma(0) < rho_hat(0) - rho_max", "Assumption 10: rho_hat(0) < rho_max",
           feasibility.STEP_C, conditions.AUTHORITY, conditions.TICK_CONDITION)


def structural(d: Design) -> list:
    """The failed or caveated checks that no choice of the free parameters changes."""
    return [c for c in d.failures() + d.caveats()
            if c.condition in STRUCTURAL
            or (c.condition == conditions.AUTHORITY and c.caveat.startswith("input authority "
                                                                            "not shown"))]


def least_margin(d: Design) -> float:
    """The least margin over the conditions that have one (inf if none)."""
    return min((c.margin for c in d.checks if c.condition in MARGINS), default=math.inf)


def score(d: Design) -> tuple:
    """Smaller is better: (refused 2 / caveat 1 / certified 0, failed conditions, caveats,
    how far the caveats are from being shown (``Check.short``), the negative margins summed,
    minus the least margin)."""
    rank = 0 if d.certified else 1 if d.ok else 2
    return (rank, len(d.failures()), len(d.caveats()), sum(c.short for c in d.caveats()),
            -sum(min(c.margin, 0.0) for c in d.checks if c.condition in MARGINS),
            -least_margin(d))


def best(s: Scenario, given: Design, quick: Callable[[Scenario], Design],
         full: Callable[[Scenario], Design]) -> Design:
    """The design of the best choice of the free parameters of ``s`` (``given`` is the
    design of them as given; ``quick`` designs without the tick's certificate, ``full``
    with it). ``given`` when it is certified or fails only where no choice helps."""
    if given.certified or structural(given):
        return given
    spec, held, tried = s.design, score(given), 0
    found = False
    for _ in range(PASSES):
        moved = False
        for name, values in FREE.items():
            for value in values:
                if value == getattr(spec, name):
                    continue
                candidate = replace(spec, **{name: value})  # type: ignore[arg-type]
                d = quick(s.replace(design=candidate))
                tried += 1
                if score(d) < held:
                    spec, held, moved = candidate, score(d), True
                if d.certified:
                    found = True
                    break
            if found:
                break
        if found or not moved:
            break
    if spec == s.design:
        return replace(given, chosen_tried=tried)
    d = full(s.replace(design=spec))
    if score(d) >= score(given):  # the tick's certificate undid the gain
        return replace(given, chosen_tried=tried)
    chosen = {name: (float(getattr(s.design, name)), float(getattr(spec, name)))
              for name in FREE if getattr(spec, name) != getattr(s.design, name)}
    return replace(d, chosen=chosen, chosen_tried=tried)
