"""Prescribed-performance design: observer bounds delta and rho, task funnels gamma and rho_max.

Paper references:

- eq. (8): exponential performance functions (``Exponential``);
- eq. (14): the component-wise constraint sum_r |(M_i^-1)_{j,r}| rho_r <= delta_j;
- eq. (15): the older norm constraint ||rho_i|| <= lambda_min(M_i) min_j delta_j
  (Proposition 1 says eq. 14 admits more);
- Example 3 and the case study: rho^t = 2||delta|| r - ||delta||^2, which is only
  meaningful while ||delta|| < r. We use its saturation
  rho^t = r^2 - max(r - ||delta||, 0)^2, equal to it for ||delta|| <= r, C^1, and still
  satisfying Assumption 8 (for ||delta|| >= r the premise of eq. (26) cannot hold);
- Gamma = gamma - rho^t (defined before eq. 28) and its smooth minimum (eq. 31);
- conditions (i)-(iii) of Sec. "Prescribed performance functions design",
  Assumption 10 (both parts: |xi(0)| < rho(0) and the funnel initialisation).

The design is automatic, from the constraints, unless the scenario hand-sets values;
hand-set values are checked the same way. A design never raises for a failed
condition: it returns the failed ``Check`` records with their margins.

The checks are in ``design/checks.py``, the tick and the speed the certificates assume in
``design/tick.py``, and the tasks the design adds or narrows (Remark 9) in ``augment.py``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np

from . import augment, feasibility
from .. import graph as graphs
from .. import stl
from .checks import AUTHORITY, admissible_ratios, check_design  # noqa: F401 - AUTHORITY: named here too
from ..records import (  # noqa: F401 - the design's face
    Check, ConjunctFunnel, Design, EstimateBound, Exponential, TaskFunnel, predicate_kind,
    rho_t_derivative, rho_t_value, task_slots, task_view)
from .start import draw_initial_estimates, initial_states, optimal_robustness, worst_signs
from .checks import (  # noqa: F401 - importable from here too
    componentwise_constraint_holds, initial_disagreement, norm_constraint_holds)
from .tick import (START_SPEED_MARGIN, certificate_horizon, certified_timing, input_speed,
                   largest_observer_tick, observer_levels, observer_rows, slopes_and_ticks,
                   start_speed, times_of_record)
from ..scenarios.scenario import FunnelSpec, Scenario

if TYPE_CHECKING:
    pass


# --- the automatic design ----------------------------------------------------------

def _estimated_weights(kind: str, base, estimated: set[int]) -> tuple[tuple[int, float], ...]:
    """How much each estimated agent's delta enters delta_pred of one predicate.

    Norm predicates read the two position components, each bounded by delta:
    ||p~|| < sqrt(2) delta. Linear ones read sum |a_k| delta.
    """
    if kind == "linear":
        weight: dict[int, float] = {}
        for agent, _, coeff in base.terms:
            if agent in estimated:
                weight[agent] = weight.get(agent, 0.0) + abs(coeff)
        return tuple(sorted(weight.items()))
    return tuple((a, math.sqrt(2.0)) for a in sorted(set(base.agents) & estimated))


@dataclass(frozen=True)
class _ObserverStart:
    """Step 1: rho(0) of every estimate, the common rho(0) of each target's estimators,
    and the initial estimates drawn inside them (Assumption 10)."""

    rho0: dict
    common0: dict
    estimates0: dict


@dataclass(frozen=True)
class _TaskLevel:
    """Step 2: where a task's funnel tops out (rho_max), from where it starts."""

    known: tuple
    est: tuple
    rho_init: float
    rho_opt: float
    rho_max: float
    window: tuple
    funnel: FunnelSpec


def design(s: Scenario, verify: bool = True, choose: bool | None = None,
           given: Design | None = None) -> Design:
    """Design every performance function of scenario ``s`` and check the paper's conditions.

    Where the design of the free parameters as given (``DesignSpec``) is not certified,
    and ``DesignSpec.choose`` is on (or ``choose=True``), the design searches them
    (``choose.best``: rho_max's position, the share of estimation, gamma's level, the
    reader's head, the decay rate)
    for a choice that is, or failing that the one with the fewest failed conditions and
    the largest least margin; ``Design.chosen`` says what it moved. ``verify=False`` designs
    as given.
    """
    given = given if given is not None else design_as_given(s, verify)  # ``given``: of ``s``
    if not verify or not (s.design.choose if choose is None else choose):
        return given
    from . import choose as choices
    return choices.best(s, given, lambda c: design_as_given(c, True, timed=False),
                        lambda c: design_as_given(c, True))


def design_as_given(s: Scenario, verify: bool = True, timed: bool = True) -> Design:
    """Design every performance function of scenario ``s``, its free parameters as given.

    The steps, each a function of what the ones before it give: the tasks as the design
    runs them (Remark 9's anchors and narrowed goals, ``augment``), the observer's start
    (1), the tasks' levels (2), what each read estimate must reach by its window (3), the
    observer bounds delta and rho (4), the task funnels (5), then the tick and the checks.

    Where Theorem 2's Step C alone refuses, the design lowers the refused clusters'
    rho_max (6., ``_lowered_for_step_c``) and checks again.

    ``verify=False`` skips the costly robust-feasibility check (``feasibility``), and with
    it step 6: the numbers before any rho_max is lowered. The processes of a run load the
    run's design file, or design with ``verify=True``, so that they all run one design.
    ``timed=False`` skips the tick's certificate (the design's tasks and bounds do not
    depend on it): the search of ``choose`` compares designs so, and certifies the tick of
    the one it keeps.
    """
    comm = s.comm_graph()
    k = s.k_value
    x0 = initial_states(s)
    formulas = s.formulas()
    anchors = augment.anchor_tasks(s, formulas, x0)
    formulas = formulas | {m: a.formula for m, a in anchors.items()}
    formulas, tightened = augment.tighten_read_goals(s, formulas, keep=set(anchors))

    matrices = {i: graphs.khop_matrices(comm, i, k, s.relay) for i in s.agent_ids}
    row_sums = {i: np.abs(m.M_inv).sum(axis=1) if m.order else np.zeros(0)
                for i, m in matrices.items()}
    # Which estimates do tasks read? (estimator, target) -> [task agents]
    slots = {i: task_slots(comm, i, phi) for i, phi in formulas.items()}
    used: dict[tuple[int, int], list[int]] = {}
    for i, (_, est) in slots.items():
        for j in est:
            used.setdefault((i, j), []).append(i)

    signs = worst_signs(formulas, slots, x0, s.eta) if s.design.init_direction == "worst" \
        else None
    start = _observer_start(s, matrices, row_sums, x0, signs)

    def build(lowered: dict[int, float]) -> Design:
        levels = _task_levels(s, formulas, slots, x0, start.estimates0, lowered)
        need = _needs_at_window(s, formulas, levels)
        bounds = _observer_bounds(s, matrices, row_sums, start.common0, need, used)
        tasks = _task_funnels(s, formulas, levels, bounds)
        d = Design(s, k, s.eta, matrices, bounds, tasks, start.estimates0, anchors=anchors,
                   tightened=tightened, lowered=lowered)
        return _timed_and_checked(d, verify, timed)

    d = build({})
    return _lowered_for_step_c(s, d, build) if verify else d


def _delta0_of(s: Scenario, pair) -> float:
    o = _overrides(s).get(pair)
    return o.delta0 if o is not None and o.delta0 is not None else s.design.delta0


def _overrides(s: Scenario) -> dict:
    return {(o.estimator, o.target): o for o in s.design.observers}


def _observer_start(s: Scenario, matrices, row_sums, x0, signs=None) -> _ObserverStart:
    """1. Initial bounds: delta(0) -> rho(0) from eq. (14) with equality and a rho(0)
    common to all estimators of one target (the largest admitted)."""
    overrides = _overrides(s)
    rho0: dict[tuple[int, int], float] = {}
    common0: dict[int, float] = {}
    for target, mats in matrices.items():
        if not mats.order:
            continue
        common = min(_delta0_of(s, (j, target)) / row_sums[target][r]
                     for r, j in enumerate(mats.order))
        common0[target] = common
        for j in mats.order:
            o = overrides.get((j, target))
            rho0[(j, target)] = o.rho0 if o is not None and o.rho0 is not None else common
    estimates0 = draw_initial_estimates(matrices, rho0, x0, s.seed, s.design.init_fraction,
                                        signs)
    return _ObserverStart(rho0, common0, estimates0)


def _task_levels(s: Scenario, formulas, slots, x0, estimates0,
                 lowered: dict[int, float]) -> dict[int, _TaskLevel]:
    """2. rho_max of each task, from its initial estimated robustness and its optimum:
    at ``rho_max_position`` of the way, or at ``lowered[i]`` of it (step 6)."""
    levels = {}
    for i, phi in formulas.items():
        known, est = slots[i]
        view = {j: x0[j] for j in known} | {j: estimates0[(i, j)] for j in est}
        psi = stl.non_temporal(phi)
        rho_init = stl.smooth_robustness(psi, view, s.eta)
        rho_opt = optimal_robustness(phi, x0, s.eta)
        funnel = next((t.funnel for t in s.tasks if t.agent == i), FunnelSpec())
        if funnel.rho_max is not None:
            rho_max = funnel.rho_max
        else:
            floor = max(rho_init, 0.0)
            rho_max = floor + lowered.get(i, s.design.rho_max_position) * (rho_opt - floor)
        window = stl.window(phi, funnel.t_star)
        levels[i] = _TaskLevel(known, est, rho_init, rho_opt, rho_max, window, funnel)
    return levels


def _needs_at_window(s: Scenario, formulas, levels) -> dict[tuple[int, int], tuple]:
    """3. The final bound each used estimate needs: rho^t of every conjunct that reads it
    must stay below estimation_share * rho_max from the window's start on. Per
    (estimator, target): (the delta it needs, the earliest window start that needs it)."""
    need_at_window: dict[tuple[int, int], tuple[float, float]] = {}
    for i, level in levels.items():
        est, rho_max, window = level.est, level.rho_max, level.window
        budget = s.design.estimation_share * rho_max
        for pred in stl.predicates_of(stl.non_temporal(formulas[i])):
            kind, base = predicate_kind(pred)
            weights = _estimated_weights(kind, base, set(est))
            if not weights:
                continue
            r = math.sqrt(base.bound) if isinstance(base, stl.NormPredicate) else 0.0
            if kind == "upper":
                d_pred = r - math.sqrt(max(r * r - budget, 0.0))
            elif kind == "lower":
                d_pred = -r + math.sqrt(r * r + budget)
            else:
                d_pred = budget
            share = d_pred / sum(w for _, w in weights)
            for agent, _ in weights:
                pair = (i, agent)
                t_a = window[0]
                old = need_at_window.get(pair)
                if old is None or share < old[0] or t_a < old[1]:
                    need_at_window[pair] = (min(share, old[0]) if old else share,
                                            min(t_a, old[1]) if old else t_a)
    return need_at_window


def _observer_bounds(s: Scenario, matrices, row_sums, common0, need_at_window,
                     used) -> dict[tuple[int, int], EstimateBound]:
    """4. delta(t) per estimate as an exponential with rate l (faster if the window needs),
    then the common rho of each target from eq. (14), and delta back with equality."""
    overrides, lam = _overrides(s), s.design.decay
    delta_req: dict[tuple[int, int], Exponential] = {}
    for target, mats in matrices.items():
        for j in mats.order:
            pair = (j, target)
            d0 = _delta0_of(s, pair)
            o = overrides.get(pair)
            if o is not None and o.delta_inf is not None:
                delta_req[pair] = Exponential(d0, o.delta_inf, o.l if o.l is not None else lam)
                continue
            if pair in need_at_window:
                d_a, t_a = need_at_window[pair]
                delta_req[pair] = _exponential_through(d0, d_a, t_a, lam)
            else:
                delta_req[pair] = Exponential(d0, min(s.design.delta_inf, d0), lam)

    bounds: dict[tuple[int, int], EstimateBound] = {}
    for target, mats in matrices.items():
        if not mats.order:
            continue
        rs = row_sums[target]
        # rho(0) is the one the initial estimates were drawn with (Assumption 10).
        r0 = common0[target]
        rinf = min(delta_req[(j, target)].vinf / rs[r] for r, j in enumerate(mats.order))
        rl = max(delta_req[(j, target)].l for j in mats.order)
        common = Exponential(r0, min(rinf, r0), rl)
        rho = {}
        for j in mats.order:
            o = overrides.get((j, target))
            if o is not None and (o.rho0 is not None or o.rho_inf is not None):
                rho[j] = Exponential(o.rho0 if o.rho0 is not None else common.v0,
                                     o.rho_inf if o.rho_inf is not None else common.vinf,
                                     o.l if o.l is not None else common.l)
            else:
                rho[j] = common
        for r, j in enumerate(mats.order):
            o = overrides.get((j, target))
            if o is not None and o.delta_inf is not None:
                delta = delta_req[(j, target)]
            else:
                # eq. (14) with equality; exact when the rho share one rate.
                A = np.abs(mats.M_inv[r])
                delta = Exponential(
                    float(sum(A[c] * rho[q].v0 for c, q in enumerate(mats.order))),
                    float(sum(A[c] * rho[q].vinf for c, q in enumerate(mats.order))),
                    max(rho[q].l for q in mats.order))
            bounds[(j, target)] = EstimateBound(j, target, delta, rho[j],
                                                tuple(used.get((j, target), ())))
    return bounds


def _task_funnels(s: Scenario, formulas, levels, bounds) -> dict[int, TaskFunnel]:
    """5. Task funnels, conjunct by conjunct (Remark 8)."""
    spec, lam, eta = s.design, s.design.decay, s.eta
    tasks: dict[int, TaskFunnel] = {}
    for i, level in levels.items():
        known, est, rho_init, rho_max = level.known, level.est, level.rho_init, level.rho_max
        window, funnel = level.window, level.funnel
        preds = stl.predicates_of(stl.non_temporal(formulas[i]))
        z = len(preds)
        t_a = window[0]
        head = 1.25 * (rho_max - rho_init) + math.log(max(z, 1)) / eta + 0.05 * abs(rho_max)
        if est:
            # Step C: until the agents it estimates have contracted into their own
            # funnels, they may be anywhere their speed allows; a task that reads them
            # starts wide, so its lower edge rises late (``DesignSpec.reader_head``).
            head = max(head, spec.reader_head * rho_max)
        conjuncts = []
        for n, pred in enumerate(preds):
            kind, base = predicate_kind(pred)
            weights = _estimated_weights(kind, base, set(est))
            r = math.sqrt(base.bound) if isinstance(base, stl.NormPredicate) else 0.0
            probe = ConjunctFunnel(pred, kind, r, weights, Exponential(0, 0, 0))

            def rt(t, p=probe, i=i):
                return rho_t_value(p.kind, p.r, p.delta_pred(bounds, i, t))

            # gamma is non-increasing (the proof of Theorem 2 needs it): it starts wide
            # enough for Assumption 10, at least as wide as in the window, and is at most
            # gamma_window * rho_max at the window's start: equal when it starts above
            # that (it decays onto it), below when it starts there (g0 = g_win, rate l).
            g_win = spec.gamma_window * rho_max
            ginf = 0.5 * g_win + 0.5 * float(rt(1e6))
            if t_a <= 0:
                g0, gl = g_win, lam
            else:
                g0 = max(float(rt(0.0)) + max(head, 0.0), g_win)
                gl = math.log((g0 - ginf) / (g_win - ginf)) / t_a if g0 > g_win else lam
            gamma = Exponential(g0, ginf, gl)
            gamma = Exponential(_pick(funnel.gamma0, n, gamma.v0),
                                _pick(funnel.gamma_inf, n, gamma.vinf),
                                _pick(funnel.l, n, gamma.l))
            conjuncts.append(ConjunctFunnel(pred, kind, r, weights, gamma))
        tasks[i] = TaskFunnel(i, formulas[i], window, float(rho_max), float(level.rho_opt),
                              float(rho_init), tuple(conjuncts), known, est)
    return tasks


def _timed_and_checked(d: Design, verify: bool, timed: bool = True) -> Design:
    """The speed the certificates assume, the tick (lowered to a certified one where the
    scenario's is too large), then every check: each a new Design, none changed after.
    Untimed, every check but the tick's."""
    s = d.scenario
    top = start_speed(d)
    # With u_max the speed is proven (input_speed); without, it is a premise the run checks.
    speed = input_speed(d) if s.u_max is not None else \
        max(s.design.speed, START_SPEED_MARGIN * top[1] if top else 0.0)
    d = replace(d, start_speed=top, speed=speed)
    if not timed:
        return replace(d, checks=check_design(d, robust=verify, tick=False))
    slopes, held = slopes_and_ticks(d)
    d = replace(d, observer_slopes=slopes)
    certified, binding = largest_observer_tick(d, held)
    d = replace(d, tick_certified=certified, tick_binding=binding)
    tick, substep = certified_timing(s.tick, s.substep, certified, times_of_record(d),
                                     s.horizon)
    rows = observer_rows(d)
    for _ in range(20):  # the bound grows with the tick, but is not shown to be monotone
        if tick >= s.tick or observer_levels(rows, tick, certificate_horizon(d)).holds:
            break
        tick, substep = certified_timing(s.tick, s.substep, tick * (1.0 - 1e-9),
                                         times_of_record(d), s.horizon)
    if tick < s.tick:
        d = replace(d, requested_tick=s.tick, scenario=s.replace(tick=tick, substep=substep))
    d = replace(d, checks=check_design(d, robust=verify))
    return replace(d, admissible_ratio=admissible_ratios(d))


# Step 6 tries the refused clusters' rho_max at these fractions of the way from
# max(rho(0), 0) to rho_opt, in turn, below the scenario's rho_max_position.
LOWER_POSITIONS = (0.6, 0.4, 0.25, 0.15)


def _lowered_for_step_c(s: Scenario, d: Design, build) -> Design:
    """6. Where Step C alone refuses a cluster, lower its tasks' rho_max.

    Step C asks a reader to lift its task to rho_max - 0.9 Gamma_bar wherever the agents
    it estimates may be; that level scales with rho_max, and at 0.9 of the way to rho_opt
    it can ask more than the reader reaches from the read agents' worst place (a goal
    region at its far edge) while a lower one is within reach. rho_max is the design's
    choice, not the task's (any 0 < rho_max < rho_opt serves Theorem 2), so the design
    tries the refused clusters' tasks at each of ``LOWER_POSITIONS`` and keeps the first
    design that every condition holds on. Clusters that a lowered task refuses in turn
    (a lower edge widens the disk its readers search) join the lowered ones. A task with
    a hand-set rho_max keeps it. If none serves, or a lower rho_max fails another
    condition (Gamma_bar > 0, eq. (31), the tick), the first refusal stands, and says so.
    """
    owners = feasibility.refused_owners(d)
    if not owners or any(c.condition != feasibility.STEP_C for c in d.failures()):
        return d
    hand_set = {t.agent for t in s.tasks if t.funnel.rho_max is not None}
    lowered: set[int] = set()
    last = d
    for position in LOWER_POSITIONS:
        lowered |= owners - hand_set
        if position >= s.design.rho_max_position or not lowered:
            continue
        last = build({i: position for i in sorted(lowered)})
        if last.ok:
            return last
        owners = feasibility.refused_owners(last)
        if not owners:  # a lower rho_max fails another condition: go no lower
            break
    note = ""
    if last is not d:  # last.lowered holds one position: the lowest tried
        tried = ", ".join(f"phi_{i}" for i in sorted(last.lowered))
        why = "; ".join(sorted({f"{c.condition} for {c.subject}" for c in last.failures()}))
        note = (f"; with rho_max lowered to {min(last.lowered.values()):g} of the way to "
                f"rho_opt ({tried}) the design still fails: {why}")
    return replace(d, checks=[replace(c, detail=c.detail + note)
                              if c.condition == feasibility.STEP_C and not c.ok else c
                              for c in d.checks])


def _pick(values, n, default):
    if values is None:
        return default
    return values[n] if len(values) > 1 else values[0]


def _exponential_through(d0: float, d_at: float, t_at: float, lam: float) -> Exponential:
    """An exponential from d0 that is at most d_at at t_at, with rate lam if it can be."""
    if d0 <= d_at:
        return Exponential(d0, d0, lam)
    decay = math.exp(-lam * t_at)
    dinf = (d_at - d0 * decay) / (1.0 - decay) if t_at > 0 else d_at
    if dinf > 0.25 * d_at:
        return Exponential(d0, dinf, lam)
    # Rate lam is too slow to reach d_at in time: keep dinf = d_at / 2, raise the rate.
    dinf = 0.5 * d_at
    if t_at <= 0:
        return Exponential(d_at, d_at, lam)
    rate = math.log((d0 - dinf) / (d_at - dinf)) / t_at
    return Exponential(d0, dinf, rate)


# --- plain data -------------------------------------------------------------------

def design_to_dict(d: Design) -> dict:
    return {
        "scenario": d.scenario.name,
        "k": d.k,
        "eta": d.eta,
        "ok": d.ok,
        "certified": d.certified,
        "status": d.status,  # "certified", "caveat" or "refused": the exit status 0, 4, 1
        "observer": [
            {"estimator": b.estimator, "target": b.target, "delta": b.delta.to_dict(),
             "rho": b.rho.to_dict(), "used_by": list(b.used_by)}
            for b in sorted(d.bounds.values(), key=lambda b: (b.target, b.estimator))],
        "tasks": [
            {"agent": t.agent, "formula": stl.format_formula(t.formula),
             "window": list(t.window), "rho_max": t.rho_max, "rho_opt": t.rho_opt,
             "rho_init": t.rho_init, "known": list(t.known), "estimated": list(t.estimated),
             **d.task_origin(t.agent), "rho_max_lowered_to": d.lowered.get(t.agent),
             "conjuncts": [{"predicate": stl.format_formula(c.predicate), "kind": c.kind,
                            "r": c.r, "estimated": [list(e) for e in c.estimated],
                            "gamma": c.gamma.to_dict()} for c in t.conjuncts]}
            for t in sorted(d.tasks.values(), key=lambda t: t.agent)],
        "chosen": {name: {"given": a, "chosen": b} for name, (a, b) in sorted(d.chosen.items())},
        "admissible_ratio": {str(k): v for k, v in sorted(d.admissible_ratio.items())},
        "admissible_ratio_uniform_delta0": {
            str(k): v for k, v in sorted(admissible_ratios(d, initial=True).items())},
        "tick": {"certified": d.tick_certified if math.isfinite(d.tick_certified) else None,
                 "used": d.scenario.tick, "substep": d.scenario.substep,
                 "requested": d.requested_tick, "speed": d.speed,
                 "speed_requested": d.scenario.design.speed,
                 "start_speed": {"robot": d.start_speed[0], "speed": d.start_speed[1]}
                 if d.start_speed else None,
                 "binding": list(d.tick_binding[:2]) if d.tick_binding else None},
        "checks": [{"condition": c.condition, "subject": c.subject, "margin": c.margin,
                    "ok": c.ok, "detail": c.detail, "caveat": c.caveat} for c in d.checks],
    }
