"""Where each agent can be while every funnel is kept: the disks that Step C
(``feasibility.py``) searches the estimated agents over.

``agent_disks`` gives a disk that holds each agent's position at time t (or over a
cell of times) while every funnel downstream is kept. A task conjunct
``|p_j - c|^2 <= r^2`` with the funnel's lower edge L_j(t) = rho_max - Gamma_bar(t)
gives |p_j - c| < sqrt(r^2 - L_j(t)), because rho_bar <= min_k P_k (Remark 8); a pair
conjunct ``|p_j - p_m - d|^2 <= r^2`` gives the disk of m moved by d and widened by
sqrt(r^2 - L_j) (plus sqrt(2) delta when j reads m through an estimate, eq. (12)). An
agent that no task's law moves drifts at most (sqrt(2) w_max + k (N - 1)) t from x(0)
(Assumption 1 (iii) and the coupling bound). Every robot is also within ``speed * t`` of
x(0), the speed the certificate assumes (``DesignSpec.speed``; the run reports the top
speed it saw). The agent is in every one of those disks at once: its disk is the least of
them and of the disks that hold each pair's intersection (``lens_disk``).

The funnel levels over a cell (``conjunct_Gamma_range``, ``Gamma_bar_range``) and the
estimates' largest errors (``delta_max``) are here too: each is an exponential of eq. (8),
or a monotone function of one, bounded on a cell at its ends or within K h^2 / 8 of its
chord.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .. import stl
from ..records import driven_agents, free_speed, rho_t_value, speed_bound


@dataclass(frozen=True)
class Disk:
    """Positions {p : |p - centre| <= radius}; radius inf means unbounded.

    ``absolute`` is True when the disk comes from a goal region of the agent's own
    task, its free drift or the speed bound; False when it comes only through pair
    conjuncts (a formation: the place is bounded relative to partners).
    """

    centre: tuple[float, float]
    radius: float
    absolute: bool = True

    @property
    def bounded(self) -> bool:
        return math.isfinite(self.radius)

    def moved(self, offset, widen: float) -> Disk:
        return Disk((self.centre[0] + offset[0], self.centre[1] + offset[1]),
                    self.radius + widen, absolute=False)


def lower_edge(design, agent: int, t: float) -> tuple[float, float]:
    """(L(t), Gamma_bar(t)) of ``agent``'s funnel: L = rho_max - Gamma_bar (eq. (30))."""
    G = float(design.Gamma_bar(agent, t))
    return design.tasks[agent].rho_max - G, G


def _at(f, t):
    """An ``Exponential`` at t (an array), its limit where t is inf."""
    t = np.asarray(t, dtype=float)
    return np.where(np.isinf(t), f.vinf, f(np.where(np.isinf(t), 0.0, t)))


def _extremes(f, a, b):
    """(least, largest) of an ``Exponential`` (eq. (8)) over [a, b] (floats or arrays;
    b = inf: up to its limit): it is monotone in t, so both sit at the ends."""
    fa, fb = _at(f, a), _at(f, b)
    lo, hi = np.minimum(fa, fb), np.maximum(fa, fb)
    return (float(lo), float(hi)) if lo.ndim == 0 else (lo, hi)


def delta_max(design, owner: int, agent: int, a: float, b: float) -> float:
    """The largest delta (eq. (12)) of ``owner``'s estimate of ``agent`` over [a, b]."""
    return float(_extremes(design.bounds[(owner, agent)].delta, a, b)[1])


def _curvature(f, a, b):
    """The largest |f'| and |f''| of an ``Exponential`` over [a, b]: both are exponentials
    in t, monotone, so at an end (0 at t = inf)."""
    def at(t, k):
        t = np.asarray(t, dtype=float)
        finite = np.where(np.isinf(t), 0.0, t)
        return np.where(np.isinf(t), 0.0,
                        np.abs(f.l ** k * (f.v0 - f.vinf) * np.exp(-f.l * finite)))
    return np.maximum(at(a, 1), at(b, 1)), np.maximum(at(a, 2), at(b, 2))


def conjunct_Gamma_range(design, agent: int, a, b) -> tuple[np.ndarray, np.ndarray]:
    """Bounds on Gamma_{i,j} = gamma_{i,j} - rho^t_{i,j} (before eq. (28)) of every conjunct
    over [a, b]: (least, largest), each of shape (z,) for float ends, (z,) + a.shape for
    arrays of cells (b may be inf: the tail up to the limits).

    Two bounds, and the tighter of them. (1) gamma and each delta are exponentials (eq.
    (8)), monotone, so their extremes over the cell are at its ends; rho^t rises with the
    bound delta_pred on the estimated part (Example 3, ``rho_t_value``: r^2 - (r - d)^2 for
    "<=", 2 r d + d^2 for ">=", d for a linear predicate, each non-decreasing for d >= 0),
    and delta_pred is a sum of deltas with positive weights: Gamma >= min gamma - rho^t(max
    d). Exact for gamma or rho^t alone, but gamma and rho^t fall together, and (1) pairs
    the least of one with the largest of the other. (2) Gamma is C^1 with |Gamma''| <= K on
    the cell, so it is within K h^2 / 8 of the chord between its ends, h = b - a:
    K = |gamma''| + |rho^t''|, with rho^t'' = 2 (r - d) d'' - 2 d'^2 ("<=", 0 once d >= r),
    (2 r + 2 d) d'' + 2 d'^2 (">="), d'' (linear), and d', d'' sums of the deltas'
    derivatives, each an exponential whose largest magnitude is at an end (``_curvature``).
    (2) loses O(h^2): it is what lets a cell be wide where Gamma moves fast.
    """
    a_arr, b_arr = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    finite = ~np.isinf(b_arr)
    h = np.where(finite, b_arr - a_arr, 0.0)
    lo, hi = [], []
    for c in design.tasks[agent].conjuncts:
        g_lo, g_hi = _extremes(c.gamma, a_arr, b_arr)
        d_lo = d_hi = d1 = d2 = np.zeros_like(h)
        for m, w in c.estimated:
            delta = design.bounds[(agent, m)].delta
            e_lo, e_hi = _extremes(delta, a_arr, b_arr)
            e1, e2 = _curvature(delta, a_arr, b_arr)
            d_lo, d_hi, d1, d2 = d_lo + w * e_lo, d_hi + w * e_hi, d1 + w * e1, d2 + w * e2
        low = g_lo - rho_t_value(c.kind, c.r, d_hi)
        high = g_hi - rho_t_value(c.kind, c.r, d_lo)
        if c.kind == "upper":
            rt2 = 2.0 * c.r * d2 + 2.0 * d1 * d1
        elif c.kind == "lower":
            rt2 = (2.0 * c.r + 2.0 * d_hi) * d2 + 2.0 * d1 * d1
        else:
            rt2 = d2
        K = _curvature(c.gamma, a_arr, b_arr)[1] + rt2
        ends = [_at(c.gamma, t) - rho_t_value(c.kind, c.r, sum(
            (w * _at(design.bounds[(agent, m)].delta, t) for m, w in c.estimated),
            np.zeros_like(h))) for t in (a_arr, b_arr)]
        slack = K * h * h / 8.0
        low = np.where(finite, np.maximum(low, np.minimum(*ends) - slack), low)
        high = np.where(finite, np.minimum(high, np.maximum(*ends) + slack), high)
        lo.append(low)
        hi.append(high)
    return np.array(lo, dtype=float), np.array(hi, dtype=float)


def Gamma_bar_range(design, agent: int, a: float, b: float) -> tuple[float, float]:
    """(least, largest) bounds on Gamma_bar (eq. (31)) over [a, b]: the smooth minimum is
    non-decreasing in each Gamma_{i,j}, so it is bounded by those of their bounds."""
    lo, hi = conjunct_Gamma_range(design, agent, a, b)
    return float(stl.smooth_min(lo, design.eta)), float(stl.smooth_min(hi, design.eta))


def lens_disk(a: Disk, b: Disk) -> Disk:
    """The smallest disk that holds the intersection of disks ``a`` and ``b``.

    Where the chord between the two circles has each centre on its own side, that is
    the disk on the chord as diameter; otherwise the smaller disk (or the one whose arc
    inside the other spans more than a half circle). Absolute if either disk is."""
    absolute = a.absolute or b.absolute
    small = a if a.radius <= b.radius else b
    if not (a.bounded and b.bounded):
        return Disk(small.centre, small.radius, absolute)
    ca, cb = np.asarray(a.centre, float), np.asarray(b.centre, float)
    gap = float(np.linalg.norm(cb - ca))
    if gap >= a.radius + b.radius or gap <= abs(a.radius - b.radius):
        return Disk(small.centre, small.radius, absolute)  # empty, a point, or nested
    along = (gap * gap + a.radius ** 2 - b.radius ** 2) / (2.0 * gap)  # from a's centre
    if along < 0:
        return Disk(a.centre, a.radius, absolute)
    if gap - along < 0:
        return Disk(b.centre, b.radius, absolute)
    mid = ca + along * (cb - ca) / gap
    half = math.sqrt(max(a.radius ** 2 - along ** 2, 0.0))
    return Disk((float(mid[0]), float(mid[1])), half, absolute)


def tightest_disk(disks: list[Disk]) -> Disk:
    """The least of the disks, and of the disks holding each pair's intersection: the
    agent is in every one of them, so it is in each of those."""
    best = min(disks, key=lambda k: k.radius)
    for n, a in enumerate(disks):
        for b in disks[n + 1:]:
            lens = lens_disk(a, b)
            if lens.radius < best.radius:
                best = lens
    return best


def agent_disks(design, t: float, until: float | None = None) -> dict[int, Disk]:
    """A disk holding each agent's position at every time of [t, until] (at t alone when
    ``until`` is None) while every funnel is kept.

    Over a cell each radius is taken at its largest: a goal disk's at the least lower edge
    (the largest Gamma_bar, ``Gamma_bar_range``), each delta at its largest, the drift and
    speed disks at the cell's end. The agent is in each of those disks at every time of the
    cell, so in their intersection, which the least of them and of their lenses holds.
    """
    b = t if until is None else until
    x0 = {a.id: a.x0 for a in design.scenario.agents}
    driven = driven_agents(design)
    out: dict[int, Disk] = {}

    def disk(j: int) -> Disk:
        if j in out:
            return out[j]
        out[j] = Disk((x0[j][0], x0[j][1]), math.inf)  # guards a (non-existent) cycle
        found: list[Disk] = []
        task = design.tasks.get(j)
        if task is not None:
            L = task.rho_max - Gamma_bar_range(design, j, t, b)[1]
            for c in task.conjuncts:
                pred = c.predicate
                if c.kind != "upper" or j not in pred.agents:
                    continue
                if pred.bound <= L:
                    reach = 0.0
                else:
                    reach = math.sqrt(pred.bound - L)
                if len(pred.agents) == 1:
                    found.append(Disk(pred.offset, reach))
                else:
                    # v = p_a - d - p_b: p_a = p_b + d + v, p_b = p_a - d - v.
                    a, b_ = pred.agents
                    other = b_ if j == a else a
                    sign = 1.0 if j == a else -1.0
                    widen = reach
                    if other in task.estimated:
                        widen += math.sqrt(2.0) * delta_max(design, j, other, t, b)
                    base = disk(other)
                    found.append(base.moved((sign * pred.offset[0], sign * pred.offset[1]),
                                            widen))
        if not found:
            found.append(Disk((x0[j][0], x0[j][1]),
                              math.inf if j in driven else free_speed(design, j) * b))
        # The speed the certificate assumes bounds every robot from its start; a
        # formation member stays one (its place is still taken relative to partners).
        found.append(Disk((x0[j][0], x0[j][1]), speed_bound(design, j, driven) * b,
                          any(k.absolute for k in found)))
        out[j] = tightest_disk(found)
        return out[j]

    for a in design.scenario.agent_ids:
        disk(a)
    return out

