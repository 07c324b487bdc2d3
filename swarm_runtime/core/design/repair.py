"""A repair: the smallest change to a scenario's tasks that makes its design certified.

Where no choice of the free parameters (``choose``) certifies a design, the conditions
that fail or rest on a caveat name the tasks they bind on. ``repair`` tries the changes a
user of the scenario would accept on those tasks, each as a relative change s > 0:

- a goal region's radius r -> (1 + s) r, on the binding task ("goal radius");
- a pair bound's radius r -> (1 + s) r, on the binding task ("pair bound");
- its window moved later by s times its end ("window later");
- the goal radius, or a pair bound, of an agent the binding task reads, r -> (1 - s) r
  ("read agent's goal", "read agent's pair bound");
- a goal region |p_i - c|^2 <= R^2 added to a task whose owner only formation (pair) tasks
  bound (Assumption 9 (iii), and the Step C caveat's advice), centred where condition
  (iii)'s witness puts the agent, R the largest of ``ADDED_RADII`` that serves;
- with u_max set and the input authority short of the funnel's rise, u_max raised;
- the binding task's rho_max lowered, r -> (1 - s) rho_max ("rho_max lowered"), a free
  parameter of Theorem 2 (any 0 < rho_max < rho_opt serves) written as the task's
  ``funnel.rho_max``: it is tried first, since the task stays as written.

The search is smallest change first: every change at each step of ``STEPS``, in turn; the
first that certifies is narrowed by bisection between the step before and its own. Where
no single change certifies, the one that leaves the fewest failures is kept and the search
goes on from it (``ROUNDS`` changes at most; a change made again compounds, to at most
(1 + ``LARGEST``) times the value written, and the table gives it once, compounded).
Every design of the search keeps the free parameters the best choice found for the
scenario as written; the repaired scenario is written with them, so that it is certified
as written.
"""

from __future__ import annotations

import math
import re
import time
from dataclasses import dataclass, field, replace

import numpy as np

from . import checks as conditions, choose, feasibility, joint
from .. import stl
from ..records import Design
from ..scenarios.scenario import Scenario

STEPS = (0.05, 0.1, 0.2, 0.35, 0.5, 0.75, 1.0)
TIGHTEST = 0.6          # a read agent's goal radius shrinks by at most this share
ADDED_RADII = (2.0, 1.5, 1.0, 0.75)  # times the largest pair radius of the task, largest first
BISECTIONS = 3
ROUNDS = 6
LARGEST = 3.0           # a change compounds to at most (1 + this) times the value written
ONCE = ("goal region added", "u_max")  # changes made at most once


@dataclass(frozen=True)
class Change:
    """One kind of change to one task, applied at relative size s by ``apply``."""

    kind: str
    agent: int          # the task changed
    because: int        # the task whose condition asked for it


@dataclass(frozen=True)
class Edit:
    """A change made: the row of the repair's table."""

    change: Change
    size: float         # s; for an added goal region, its radius
    before: str
    after: str
    relative: float     # the relative change (nan for an added goal region)
    unblocked: tuple[str, ...]  # "condition for subject" that held after it, not before


@dataclass(frozen=True)
class Repair:
    given: Design
    design: Design      # of the repaired scenario, as written
    scenario: Scenario  # the repaired scenario
    edits: tuple[Edit, ...]
    designs: int        # how many designs the search made
    seconds: float
    # DesignSpec field -> (as written, chosen): the free parameters ``choose`` moved first
    parameters: dict = field(default_factory=dict)

    @property
    def changed(self) -> bool:
        """Whether the repaired scenario differs from the one written."""
        return bool(self.edits or self.parameters)

    @property
    def certified(self) -> bool:
        return self.design.certified


# --- the changes --------------------------------------------------------------------

def _rebuild(phi, fn):
    """``phi`` with every predicate p replaced by fn(p)."""
    def walk(psi):
        if isinstance(psi, stl.And):
            return stl.conjunction(*(walk(c) for c in psi.children))
        if isinstance(psi, (stl.NormPredicate, stl.LinearPredicate, stl.Not)):
            return fn(psi)
        return psi
    return _with_psi(phi, walk(stl.non_temporal(phi)))


def _with_psi(phi, psi):
    if isinstance(phi, (stl.Always, stl.Eventually, stl.EventuallyAlways)):
        return replace(phi, psi=psi)
    return psi


def _goal(pred, agent: int) -> bool:
    return isinstance(pred, stl.NormPredicate) and pred.upper and pred.agents == (agent,)


def _pair(pred, agent: int) -> bool:
    return isinstance(pred, stl.NormPredicate) and pred.upper and len(pred.agents) == 2 \
        and agent in pred.agents


def _scaled(kind: str, agent: int, factor: float):
    test = _goal if kind == "goal" else _pair

    def fn(pred):
        if test(pred, agent):
            return replace(pred, bound=pred.bound * factor * factor)
        return pred
    return fn


def _later(phi, s: float):
    end = stl.window(phi)[1]
    shift = s * end
    if isinstance(phi, stl.Always):
        return replace(phi, a=phi.a + shift, b=phi.b + shift)
    if isinstance(phi, (stl.Eventually, stl.EventuallyAlways)):
        return replace(phi, b=phi.b + shift)
    return phi


def _applicable(kind: str, phi, agent: int) -> bool:
    preds = stl.predicates_of(stl.non_temporal(phi))
    if kind == "goal radius" or kind == "read agent's goal":
        return any(_goal(p, agent) for p in preds)
    if kind == "pair bound" or kind == "read agent's pair bound":
        return any(_pair(p, agent) for p in preds)
    if kind == "window later":
        return isinstance(phi, (stl.Always, stl.Eventually, stl.EventuallyAlways)) \
            and stl.window(phi)[1] > 0
    if kind == "goal region added":
        return not any(_goal(p, agent) for p in preds)
    return kind in ("u_max", "rho_max lowered")


def _witness(s: Scenario) -> dict[int, np.ndarray]:
    """Condition (iii)'s maximiser for the tasks as written: where the added goals go."""
    from .start import initial_states
    formulas = s.formulas()
    margins = {(i, n): 0.0 for i, phi in formulas.items()
               for n, _ in enumerate(stl.predicates_of(stl.non_temporal(phi)))}
    x0 = initial_states(s)
    _, _, x = joint.joint_feasibility(formulas, margins, x0, {a.id: a.n for a in s.agents})
    return x


def _pair_scale(phi, agent: int) -> float:
    radii = [math.sqrt(p.bound) for p in stl.predicates_of(stl.non_temporal(phi))
             if _pair(p, agent) and p.bound > 0]
    return max(radii, default=1.0)


def apply(s: Scenario, change: Change, size: float, witness=None,
          design: Design | None = None) -> tuple[Scenario, str, str]:
    """``s`` with ``change`` made at ``size``: (the scenario, the part before, after).
    ``design`` (of ``s``) gives the rho_max that "rho_max lowered" lowers."""
    if change.kind == "rho_max lowered":
        assert design is not None
        old = design.tasks[change.agent].rho_max
        new_max = old * (1.0 - size)
        tasks = tuple(replace(t, funnel=replace(t.funnel, rho_max=new_max))
                      if t.agent == change.agent else t for t in s.tasks)
        return s.replace(tasks=tasks), f"rho_max = {old:.6g}", f"rho_max = {new_max:.6g}"
    if change.kind == "u_max":
        assert s.u_max is not None
        u = s.u_max * (1.0 + size)
        return s.replace(u_max=u), f"u_max = {s.u_max:.4g}", f"u_max = {u:.4g}"
    task = next(t for t in s.tasks if t.agent == change.agent)
    phi = stl.parse(task.formula)
    horizon = s.horizon
    if change.kind == "goal radius":
        new = _rebuild(phi, _scaled("goal", change.agent, 1.0 + size))
    elif change.kind == "pair bound":
        new = _rebuild(phi, _scaled("pair", change.agent, 1.0 + size))
    elif change.kind == "read agent's goal":
        new = _rebuild(phi, _scaled("goal", change.agent, 1.0 - size))
    elif change.kind == "read agent's pair bound":
        new = _rebuild(phi, _scaled("pair", change.agent, 1.0 - size))
    elif change.kind == "window later":
        new = _later(phi, size)
        horizon = max(horizon, stl.window(new)[1])
    elif change.kind == "goal region added":
        centre = np.asarray((witness or _witness(s))[change.agent][:2], float)
        c = (float(round(centre[0], 4)), float(round(centre[1], 4)))
        goal = stl.NormPredicate((change.agent,), c, float(round(size * size, 4)), True)
        new = _with_psi(phi, stl.conjunction(stl.non_temporal(phi), goal))
    else:
        raise ValueError(f"no change of kind {change.kind!r}")  # a caller's bug
    before, after = stl.format_formula(phi), stl.format_formula(new)
    tasks = tuple(replace(t, formula=after) if t.agent == change.agent else t for t in s.tasks)
    return s.replace(tasks=tasks, horizon=horizon), before, after


def relative_change(change: Change, size: float) -> float:
    return math.nan if change.kind == "goal region added" else size


# Changes of a free parameter of Theorem 2, not of the task as the user wrote it.
PARAMETERS = ("rho_max lowered", "u_max")


# --- which changes a design asks for ------------------------------------------------

_PHI = re.compile(r"phi_(\d+)")


def _owners(d: Design, check) -> list[int]:
    """The tasks a failed or caveated check binds on, the binding one first."""
    found: list[int] = []
    for text in (check.subject, check.detail, check.caveat):
        for m in _PHI.finditer(text):
            i = int(m.group(1))
            if i in d.tasks and i not in found:
                found.append(i)
    if check.subject.startswith("cluster"):
        for i in map(int, re.findall(r"\d+", check.subject)):
            if i in d.tasks and i not in found:
                found.append(i)
    return found


def changes_for(d: Design, first: bool = False) -> list[Change]:
    """Every change the design's failed and caveated checks ask for, each once (``first``:
    those of the first check that asks for any)."""
    s = d.scenario
    formulas = s.formulas()
    out: list[Change] = []

    def add(kind: str, agent: int, because: int) -> None:
        if agent in formulas and _applicable(kind, formulas[agent], agent) and \
                all((c.kind, c.agent) != (kind, agent) for c in out):
            out.append(Change(kind, agent, because))

    for check in d.failures() + d.caveats():
        if check.condition == conditions.AUTHORITY and not check.ok and s.u_max is not None:
            if all(c.kind != "u_max" for c in out):  # one bound for every robot
                owner = next(iter(_owners(d, check)), 0)
                out.append(Change("u_max", owner, owner))
            continue
        for i in _owners(d, check):
            if check.condition in (conditions.STATIONARY, feasibility.STEP_C):
                add("rho_max lowered", i, i)  # a free parameter first: the task stays
            if check.condition == conditions.WELL_POSED:
                # the owner's own set is unbounded, or an agent it reads is
                loose = [int(a) for a in re.findall(r"\d+", check.detail.split("[")[1].split(
                    "]")[0])] if "through estimates" in check.detail else [i]
                for a in loose:
                    add("goal region added", a, i)
                continue
            for kind in ("goal radius", "pair bound", "window later"):
                add(kind, i, i)
            task = d.tasks[i]
            for j in list(task.estimated) + [a for a in task.known if a != i]:
                add("read agent's goal", j, i)
                add("read agent's pair bound", j, i)
                add("goal region added", j, i)
            if check.condition == feasibility.STEP_C and check.caveat:
                for j in map(int, re.findall(r"\d+", check.caveat.split("]")[0])):
                    add("goal region added", j, i)
        if first and out:
            break
    return out


# --- the search ---------------------------------------------------------------------

def _keyed(d: Design) -> set[str]:
    return {f"{c.condition} for {c.subject}" for c in d.failures() + d.caveats()}


def repair(s: Scenario, given: Design | None = None) -> Repair:
    """The smallest change to ``s`` found that its design certifies (see the module)."""
    from . import design as design_of, design_as_given
    started = time.perf_counter()
    given = given if given is not None else design_of(s)
    if not given.certified and not given.chosen_tried:  # the free parameters first
        given = design_of(s, choose=True, given=given)
    spec = given.scenario.design  # the free parameters as the best choice left them
    current = s.replace(design=replace(spec, choose=False), tick=s.tick, substep=s.substep)
    count = [0]

    def quick(c: Scenario) -> Design:
        count[0] += 1
        return design_as_given(c, True, timed=False)

    edits: list[Edit] = []
    now = given
    witness = _witness(s) if any(c.kind == "goal region added" for c in changes_for(given)) \
        else None
    for _ in range(ROUNDS):
        if now.certified:
            break
        found = _first_certified(current, now, quick, witness, _factors(edits))
        if found is None:
            break
        current, edit, now, done = found
        edits.append(edit)
        if done:
            break
    edits = _merged(edits)
    final = design_as_given(current, True) if edits else given
    count[0] += (1 if edits else 0) + given.chosen_tried
    named = current.replace(name=f"{s.name}-repaired")
    return Repair(given, final, named if edits or given.chosen else s, tuple(edits), count[0],
                  time.perf_counter() - started, dict(given.chosen))


def _shrinks(kind: str) -> bool:
    return kind.startswith("read agent's") or kind == "rho_max lowered"


def _factors(edits: list[Edit]) -> dict[tuple[str, int], float]:
    """(kind, task) -> the factor its edits so far compound to (a radius, a window's end,
    rho_max, over the value written)."""
    out: dict[tuple[str, int], float] = {}
    for e in edits:
        key = (e.change.kind, e.change.agent)
        step = 1.0 - e.size if _shrinks(e.change.kind) else 1.0 + e.size
        out[key] = out.get(key, 1.0) * step
    return out


def _room(kind: str, factor: float) -> float:
    """How much more a change may be made, as its next size at most (0: none)."""
    if kind in ONCE:
        return 0.0
    if _shrinks(kind):
        return max(1.0 - (1.0 - TIGHTEST) / factor, 0.0)
    return max((1.0 + LARGEST) / factor - 1.0, 0.0)


def _merged(edits: list[Edit]) -> list[Edit]:
    """One row per (kind, task): its sizes compounded, from the first before to the last
    after."""
    out: list[Edit] = []
    for e in edits:
        same = next((n for n, o in enumerate(out)
                     if (o.change.kind, o.change.agent) == (e.change.kind, e.change.agent)), None)
        if same is None:
            out.append(e)
            continue
        o = out[same]
        f = (1.0 - o.size) * (1.0 - e.size) if _shrinks(e.change.kind) else \
            (1.0 + o.size) * (1.0 + e.size)
        size = 1.0 - f if _shrinks(e.change.kind) else f - 1.0
        out[same] = Edit(o.change, size, o.before, e.after, size,
                         tuple(sorted(set(o.unblocked) | set(e.unblocked))))
    return out


def _first_certified(s: Scenario, d: Design, quick, witness, made=None):
    """(scenario, edit, design, certified?) of the smallest change that certifies; else of
    the one that leaves the best score; None when no change improves on ``d``. ``made``:
    (kind, task) -> the factor the edits so far compound to; a change compounds to at most
    ``LARGEST`` (``TIGHTEST`` for one that shrinks), and those in ``ONCE`` are made once."""
    made = made or {}

    def room(c: Change) -> float:
        key = (c.kind, c.agent)
        return _room(c.kind, made[key]) if key in made else math.inf

    # The first binding check's changes; the others' once those are all made.
    changes = [c for c in changes_for(d, first=True) if room(c) > 0] or \
        [c for c in changes_for(d) if room(c) > 0]
    before = _keyed(d)
    best = None  # (score, scenario, edit, design)
    for n in range(len(STEPS)):
        for change in changes:
            size = _size(change, n, s, d)
            if size is None or size > room(change) + 1e-12:
                continue
            candidate, b, a = apply(s, change, size, witness, d)
            e = quick(candidate)
            if e.certified:
                low = STEPS[n - 1] if n else 0.0
                for _ in range(BISECTIONS if change.kind not in ("goal region added", "u_max")
                               else 0):
                    mid = 0.5 * (low + size)  # narrow it between the step before and this
                    c2, b2, a2 = apply(s, change, mid, witness, d)
                    e2 = quick(c2)
                    if e2.certified:
                        candidate, b, a, e, size = c2, b2, a2, e2, mid
                    else:
                        low = mid
                edit = Edit(change, size, b, a, relative_change(change, size),
                            tuple(sorted(before - _keyed(e))))
                return candidate, edit, e, True
            score = choose.score(e)
            if score < choose.score(d) and (best is None or score < best[0]):
                edit = Edit(change, size, b, a, relative_change(change, size),
                            tuple(sorted(before - _keyed(e))))
                best = (score, candidate, edit, e)
    if best is None:
        return None
    return best[1], best[2], best[3], False


def least_u_max(d: Design) -> float | None:
    """The least u_max that the failed input-authority checks ask for ("holds for u_max >=
    ..." in their detail), 1% above it; None if none says."""
    asked = [float(m.group(1)) for c in d.failures() if c.condition == conditions.AUTHORITY
             for m in [re.search(r"holds for u_max >= ([0-9.eE+-]+)", c.detail)] if m]
    return 1.01 * max(asked) if asked else None


def _size(change: Change, n: int, s: Scenario, d: Design | None = None) -> float | None:
    """The change's size at step n of ``STEPS``; None past its reach. u_max's first size is
    the least the authority checks ask for (``least_u_max``)."""
    if change.kind == "u_max" and d is not None and s.u_max:
        least = least_u_max(d)
        if least is not None:
            return least / s.u_max - 1.0 if n == 0 else None
    if change.kind.startswith("read agent's") or change.kind == "rho_max lowered":
        return STEPS[n] if STEPS[n] <= TIGHTEST else None
    if change.kind == "goal region added":
        if n >= len(ADDED_RADII):
            return None
        phi = stl.parse(next(t for t in s.tasks if t.agent == change.agent).formula)
        return ADDED_RADII[n] * _pair_scale(phi, change.agent)
    return STEPS[n]


def table(r: Repair) -> list[list[str]]:
    """The repair's rows: task, before, after, relative change, condition unblocked."""
    rows = [[f"[design] {name}", f"{a:g}", f"{b:g}", f"{b / a - 1:+.1%}" if a else "-",
             "the free parameters of Theorem 2, chosen (design.choose)"]
            for name, (a, b) in sorted(r.parameters.items())]
    for e in r.edits:
        rel = "added" if math.isnan(e.relative) else f"{e.relative:+.1%}" \
            if not e.change.kind.startswith("read agent's") and e.change.kind != \
            "rho_max lowered" else f"{-e.relative:+.1%}"
        rows.append([f"phi_{e.change.agent} ({e.change.kind})", e.before, e.after, rel,
                     "; ".join(e.unblocked) or "-"])
    return rows


__all__ = ["Change", "Edit", "Repair", "apply", "changes_for", "repair", "table"]
