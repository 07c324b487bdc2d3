"""The design's changes to the tasks (Remark 9), made before it designs and checks them.

Step C (``feasibility.py``) cannot hold for a task that reads, through an estimate, an
agent that has no task at all: no law moves that agent, it drifts, and its disk grows as
(sqrt(2) w_max + k (N - 1)) t. The design then adds the paper's psi^Bound of Remark 9 as
that agent's task (``anchor_tasks``). Where a read agent does have a goal region that its
reader cannot cover from every place in it, the design narrows that region towards the
reader (``tighten_read_goals``); the narrowed task implies the one as written. Measured
on two sets of 20 random scenarios of 4 to 16 robots in the style of the soundness issue,
the two (with ``DesignSpec.reader_head``) took the designed count from 1 to 9 and from 4
to 11, and every designed run held; the rest are refused by Step C or by the tick.
"""

from __future__ import annotations

import math

import numpy as np

from .. import stl
from ..records import Anchor, Tightening
from .joint import joint_feasibility


def _optimize():
    """scipy.optimize, imported on first use: a process that loads a design needs no scipy."""
    from scipy import optimize
    return optimize


# --- anchors: psi^Bound (Remark 9) for agents that only estimates read -------------

# An anchor's centre: at most ANCHOR_SPEED_SHARE * speed * t_a from x(0) (the exponential
# funnel asks for most of the way early: at 0.5, anchored robots of a 13-robot scenario
# peaked at 3.58 m/s against the 3.5 assumed), and as near x(0) as keeps KEEP of the
# best least value of the predicates that read it.
ANCHOR_SPEED_SHARE = 0.35
KEEP = 0.75


def anchor_tasks(s, formulas, x0) -> dict[int, Anchor]:
    """The anchors scenario ``s`` needs, keyed by agent (none for the case study)."""
    comm = s.comm_graph()
    readers: dict[int, list[int]] = {}
    for i, phi in formulas.items():
        neighbours = set(comm.neighbors(i))
        for j in sorted(stl.agents_of(phi)):
            if j != i and j not in neighbours and j not in formulas:
                readers.setdefault(j, []).append(i)
    if not readers:
        return {}
    margins = {(i, n): 0.0 for i, phi in formulas.items()
               for n, _ in enumerate(stl.predicates_of(stl.non_temporal(phi)))}
    dims = {a.id: a.n for a in s.agents}
    _, _, witness = joint_feasibility(formulas, margins, x0, dims)
    funnels = {t.agent: t.funnel for t in s.tasks}
    radius = s.design.anchor_radius
    out = {}
    for m, who in sorted(readers.items()):
        start = min(stl.window(formulas[i], funnels[i].t_star)[0] for i in who)
        start_at = np.asarray(x0[m][:2], float)
        centre = _anchor_centre(m, [formulas[i] for i in who], witness, start_at,
                                ANCHOR_SPEED_SHARE * s.design.speed * start)
        # rho(0) < rho_max < rho_opt = r^2 (Assumption 10) needs the start off the
        # centre: at least half the radius away, towards where the readers are.
        if np.linalg.norm(centre - start_at) < 0.5 * radius:
            towards = np.mean([witness[i][:2] for i in who], axis=0) - start_at
            norm = float(np.linalg.norm(towards))
            u = towards / norm if norm > 1e-9 else np.array([1.0, 0.0])
            centre = start_at + 0.5 * radius * u
        cx, cy = (float(v) for v in centre)
        text = (f"G[{start:.6g},{max(s.horizon, start):.6g}]"
                f"(|p{m} - [{cx:.4f}, {cy:.4f}]|^2 <= {radius ** 2:.6g})")
        out[m] = Anchor(m, text, stl.parse(text), tuple(who))
    return out


def _anchor_centre(m, readers, witness, start_at, reach):
    """Where agent m serves the tasks that read it: the largest least value P* of their
    predicates that involve m (the other agents at the witness), within ``reach`` of its
    start, then the point nearest the start that keeps P >= KEEP P* (SLSQP in the plane)."""
    preds = [p for phi in readers for p in stl.predicates_of(stl.non_temporal(phi))
             if m in stl.agents_of(p)]
    base = {a: np.array(v, float) for a, v in witness.items()}

    def values(y):
        states = dict(base)
        states[m] = base[m].copy()
        states[m][:2] = y[:2]
        return np.array([stl.predicate_value(p, states) for p in preds]) - y[2]

    y0 = np.asarray(witness[m][:2], float)
    if np.linalg.norm(y0 - start_at) > reach:
        y0 = start_at + reach * (y0 - start_at) / np.linalg.norm(y0 - start_at)
    z0 = np.r_[y0, values(np.r_[y0, 0.0]).min()]
    result = _optimize().minimize(
        lambda z: -z[2], z0, method="SLSQP",
        constraints=[{"type": "ineq", "fun": values},
                     {"type": "ineq", "fun": lambda z: reach ** 2 - float(
                         np.sum((z[:2] - start_at) ** 2))}],
        options={"maxiter": 200, "ftol": 1e-9})
    z = result.x if np.all(np.isfinite(result.x)) and result.x[2] >= z0[2] else z0
    if z[2] <= 0:
        return np.asarray(z[:2], float)
    # Then the nearest point to the start that keeps half of that least value.
    keep = KEEP * float(z[2])
    near = _optimize().minimize(
        lambda y: float(np.sum((y - start_at) ** 2)), z[:2], method="SLSQP",
        constraints=[{"type": "ineq", "fun": lambda y: values(np.r_[y, keep])}],
        options={"maxiter": 200, "ftol": 1e-9})
    y = near.x if np.all(np.isfinite(near.x)) and values(np.r_[near.x, keep]).min() >= -1e-6 \
        else z[:2]
    return np.asarray(y, float)


# --- tightened goals: a read agent's goal region, narrowed for its readers ---------

READER_SHARE = 0.8  # of a reader's radii (goal + pair) that the worst case may use
GOAL_FLOOR = 0.5    # [m] the least radius a narrowed goal region keeps
# ... and r^2 >= this * ln(z) / eta: the smooth minimum of z conjuncts sits up to
# ln(z)/eta below the least one, and Gamma_bar (eq. (31)) must stay positive.
SMOOTH_MIN_FLOOR = 6.5


def _own_goal(phi, agent: int):
    """(index, predicate) of the first goal conjunct ``|p_agent - c|^2 <= r^2`` of phi."""
    for n, p in enumerate(stl.predicates_of(stl.non_temporal(phi))):
        if isinstance(p, stl.NormPredicate) and p.upper and p.agents == (agent,):
            return n, p
    return None


def _with_predicate(phi, n: int, predicate):
    """phi with its n-th conjunct replaced."""
    import dataclasses
    preds = list(stl.predicates_of(stl.non_temporal(phi)))
    preds[n] = predicate
    psi = preds[0] if len(preds) == 1 else stl.conjunction(*preds)
    return dataclasses.replace(phi, psi=psi)


def tighten_read_goals(s, formulas, keep=()) -> tuple[dict, dict[int, Tightening]]:
    """Narrow the goal region of an agent that a task with a goal of its own reads
    through an estimate, where the worst case cannot be met.

    Step C takes the read agent m anywhere in its goal disk (c_m, r_m). The reader i,
    held in its own goal disk (c_i, r_i), must reach p_m + d within sqrt(b). For every
    place of m that needs D + r_m <= reach, with D = |c_i - (c_m + d)| and reach =
    READER_SHARE (r_i + sqrt(b)) (the funnels keep the predicates above their lower
    edges, not at 0). When it fails, m's disk shrinks towards the reader, touching the
    original from inside: r' = (reach - D + r_m) / 2, c' = c_m + (r_m - r') u, the
    largest disk that meets the inequality, but no smaller than the floor (then it only
    helps, and Step C decides). Tasks of agents in ``keep`` (the anchors, already placed
    for their readers) are left as they are.
    """
    comm = s.comm_graph()
    new = dict(formulas)
    done: dict[int, Tightening] = {}
    for i, phi in sorted(formulas.items()):
        own = _own_goal(phi, i)
        if own is None:
            continue
        ci, ri = np.asarray(own[1].offset), math.sqrt(own[1].bound)
        neighbours = set(comm.neighbors(i))
        for p in stl.predicates_of(stl.non_temporal(phi)):
            if not (isinstance(p, stl.NormPredicate) and p.upper and len(p.agents) == 2
                    and i in p.agents):
                continue
            m = p.agents[1] if p.agents[0] == i else p.agents[0]
            goal = (_own_goal(new[m], m) if m in new and m not in neighbours and m not in keep
                    else None)
            if goal is None:
                continue
            n, g = goal
            cm, rm = np.asarray(g.offset), math.sqrt(g.bound)
            d = np.asarray(p.offset)
            target = cm + d if p.agents[0] == i else cm - d  # where p_i is needed
            gap = float(np.linalg.norm(ci - target))
            reach = READER_SHARE * (ri + math.sqrt(p.bound))
            if gap + rm <= reach:
                continue
            z = len(stl.predicates_of(stl.non_temporal(new[m])))
            floor = math.sqrt(max(GOAL_FLOOR ** 2, SMOOTH_MIN_FLOOR * math.log(z) / s.eta))
            r_new = max(0.5 * (reach - gap + rm), floor)
            if r_new >= rm:
                continue
            u = (ci - target) / gap if gap > 1e-9 else np.zeros(2)
            c_new = cm + (rm - r_new) * u
            before = done[m].before if m in done else stl.format_formula(formulas[m])
            narrowed = stl.NormPredicate((m,), (round(float(c_new[0]), 4),
                                                round(float(c_new[1]), 4)),
                                         round(r_new * r_new, 6), True)
            new[m] = _with_predicate(new[m], n, narrowed)
            readers = (done[m].readers if m in done else ()) + (i,)
            done[m] = Tightening(m, before, stl.format_formula(new[m]), readers)
    return new, done
