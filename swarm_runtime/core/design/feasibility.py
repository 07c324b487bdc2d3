"""Robust feasibility of each cluster's funnels: Step C of Theorem 2, made checkable.

Theorem 2 is proved cluster by cluster, leaves first. For a cluster that reads other
clusters' agents through its estimates, its proof takes the downstream funnels as
kept, and then needs the cluster's own funnels to stay feasible, with the owner's
gradient d rho / d x_{l_i} nonzero at the lower edge (Assumption 9 (i) and the rank
argument of Step B). The paper's condition (iii) asks only that *some* joint state
satisfies every task (a sup over x of all agents). That does not suffice: an agent of
another cluster is not moved by this cluster's law; it goes wherever its own funnel
lets it, and a conjunction such as "stay in my goal region and near agent j" can be
infeasible for some of those places. Measured on the two reproducers of the soundness
issue (a goal-and-distance task reading a robot that wanders in its own goal region; a
goal-and-distance task reading a robot that no law moves), that is how designs that
passed (iii) failed, in continuous time as well as at any tick.

The check here closes that gap with sets a reader can verify by hand:

- ``agent_disks``: a disk that holds each agent's position at time t while every
  funnel downstream is kept. A task conjunct ``|p_j - c|^2 <= r^2`` with the funnel's
  lower edge L_j(t) = rho_max - Gamma_bar(t) gives |p_j - c| < sqrt(r^2 - L_j(t)),
  because rho_bar <= min_k P_k (Remark 8); a pair conjunct ``|p_j - p_m - d|^2 <= r^2``
  gives the disk of m moved by d and widened by sqrt(r^2 - L_j) (plus sqrt(2) delta
  when j reads m through an estimate, eq. (12)). An agent that no task's law moves
  drifts at most (sqrt(2) w_max + k (N - 1)) t from x(0) (Assumption 1 (iii) and the
  coupling bound). Every robot is also within ``speed * t`` of x(0), the speed the
  certificate assumes (``DesignSpec.speed``; the run reports the top speed it saw).
  The agent is in every one of those disks at once: its disk is the least of them and
  of the disks that hold each pair's intersection (``lens_disk``).
- ``cluster_margin``: for one cluster at time t, the worst case over the estimated
  agents' positions (each estimate anywhere in its disk, widened by its delta) of the
  best the cluster can do jointly: max over the cluster's own states of
  min_i [rho_bar_i - L_i(t) - margin * Gamma_bar_i(t)]. Positive means every task of
  the cluster can be kept at least ``margin`` of its funnel width above its lower edge,
  wherever the agents it does not control go. The inner max is concave (Assumption 9
  (i) for "<=" and linear predicates); the value kept is the min over tasks at the
  point found, a lower bound on it whatever the solver does. The outer min is over a
  concave function of the estimated positions (the sup over the cluster's states of a
  jointly concave function), so it sits at an extreme point of the set searched. Each
  disk is replaced by the 16-gon circumscribed about it, which holds it: for one
  estimate the least value over the polygon's vertices bounds the disk's minimum from
  below. For several, the search visits the vertices of the product by coordinate
  sweeps (up to three, until one finds nothing lower): numerical, not a proof of the
  global minimum. On the 200-scenario sweep, the 8 points on the circle and one sweep
  that stood here before missed a worst case by 0.52 to 1.03 (16 robots, seed 30: 8
  points -1.03, 16 points -0.73, 32 points -0.52 below zero; the design had been
  certified).
- ``margin_over_time``: the margin for every t in [0, end of the cluster's last window],
  not at sample times. Over a cell [a, b] every disk is taken at its largest and every
  level at its highest (each is an exponential of eq. (8), or a monotone function of
  one, bounded on the cell at its ends or within K h^2 / 8 of its chord,
  ``conjunct_Gamma_range``), so one evaluation bounds the margin at every time of the
  cell from below; the cells are halved where that bound does not yet show it positive.
  A cheap bound comes first (one cluster state for every vertex at once); the search
  over vertices only where it does not suffice.
- Formation members (agents bounded only through pair conjuncts, as in the case study)
  are searched like every other estimated agent: their disks (through their partners')
  are wide, and that is where their own funnels let them go. Where the check fails
  only at their worst place, ``robust_checks`` runs it again with them at their best
  place inside their disks (the inner problem moves them, as condition (iii) lets every
  agent do); if that holds, the design holds on a caveat that gives the worst case's
  shortfall, and it is not certified.

Where the check cannot hold because of a read agent's task (it has none, or a goal
region wider than its reader can follow), the design changes the tasks before it checks
them: ``augment.py`` (Remark 9).

Condition (iii) (``joint_feasibility``) lives here too: its maximiser is the witness
that anchors are placed around.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field

import numpy as np

from .. import graph as graphs
from .. import stl
from ..records import Check, driven_agents, free_speed, rho_t_value, speed_bound
from ..laws import FunnelBank, TaskInstance


def _optimize():
    """scipy.optimize, imported on first use: a process that loads a design needs no scipy."""
    from scipy import optimize
    return optimize


MARGIN = 0.1          # share of Gamma_bar(t) kept between the reachable level and L(t)
BOUNDARY_POINTS = 16  # vertices per estimate of the polygon circumscribed about its disk
SHARP = 20.0          # smooth-min sharpness of the inner search
SWEEPS = 3            # coordinate sweeps of the outer search (it stops when one finds nothing)
POOL = 16             # cluster states kept to rule vertices out without a solve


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


def clusters_with_tasks(design) -> list[tuple[int, ...]]:
    """The clusters of G_CT (Sec. "Cluster-induced graph") that hold at least one task."""
    s = design.scenario
    return [tuple(sorted(c)) for c in graphs.clusters(s.comm_graph(), s.task_graph())
            if any(a in design.tasks for a in c)]


@dataclass(frozen=True)
class ClusterMargin:
    margin: float                 # > 0: every task of the cluster stays feasible
    binding: int                  # the task whose level is hardest to reach
    worst: dict                   # (owner, estimated agent) -> worst estimated position
    unbounded: tuple[int, ...]    # estimated agents with no disk (margin -inf)
    formation: tuple[int, ...] = ()  # estimated agents bounded only through pair conjuncts
    at_best: bool = False         # formation members were placed at their best, not searched
    radius: dict = field(default_factory=dict)  # (owner, estimated agent) -> searched radius
    solves: int = 0               # inner problems solved to find it


def _polygon(sides: int) -> np.ndarray:
    """Vertices of the regular polygon circumscribed about the unit circle, shape (sides, 2).

    A concave function's minimum over a convex polygon sits at a vertex, and the polygon
    holds the disk: the least value over its vertices bounds the disk's from below."""
    angles = np.linspace(0.0, 2 * np.pi, sides, endpoint=False)
    return np.stack([np.cos(angles), np.sin(angles)], axis=1) / math.cos(math.pi / sides)


def cluster_margin(design, cluster, t: float, disks: dict[int, Disk],
                   formation_at_best: bool = False, until: float | None = None,
                   one_state: bool = False, pool: list | None = None) -> ClusterMargin:
    """Worst case over estimated positions of the cluster's best joint funnel margin.

    At time t, or, with ``until``, a lower bound on it over every time of [t, until]:
    ``disks`` must then hold the agents over the whole cell (``agent_disks(d, t, until)``),
    each estimate's disk is widened by its largest delta there, and each task asks its
    highest level there, rho_max - (1 - MARGIN) * (least Gamma_bar) (``Gamma_bar_range``).
    At every time of the cell the disks searched hold those of that time and the levels
    asked are at least that time's, and the inner max only falls as the levels rise, so
    the value bounds each time's from below (up to the search, as below).

    Every estimated agent is searched over its disk, formation members too (their disks
    come through their partners' and are wide: that is where their own funnels let them
    go). ``formation_at_best`` instead lets the inner problem place formation members
    anywhere inside their disks (the best place, as condition (iii) lets every agent do):
    not a proof (a wider disk lets them do better, so over a cell it is not even a bound),
    only what ``robust_checks`` falls back on to tell a design it cannot certify from one
    it must refuse.

    ``one_state`` asks for less work and a lower value: one state of the cluster that
    serves every vertex of every estimate's polygon at once (max over states of the least
    over vertices; each task reads its own estimates only, so the least over the product
    of polygons is the least, task by task, over its own vertices' combinations, all of
    them in the problem). The max-min is at most the min-max, so this bounds the search's
    value from below, with no search over the vertices at all; -inf where a task reads
    more than two estimates (too many combinations).

    ``pool`` (a list, kept by the caller between calls on one cluster) collects the
    cluster states the solves found. A vertex is solved for only if no state of the pool
    keeps every task there at or above the least value found so far: the inner max at
    that vertex is at least the value at any one state, so such a vertex cannot lower it.
    """
    b = t if until is None else until
    owners = sorted(i for i in cluster if i in design.tasks)
    need = {i: design.tasks[i].rho_max - (1.0 - MARGIN) * Gamma_bar_range(design, i, t, b)[0]
            for i in owners}
    slots = [(i, m) for i in owners for m in design.tasks[i].estimated]
    unbounded = tuple(sorted({m for _, m in slots if not disks[m].bounded}))
    if unbounded:
        return ClusterMargin(-math.inf, owners[0], {}, unbounded)
    free = sorted({a for i in owners for a in design.tasks[i].known})
    x0 = {a.id: np.asarray(a.x0, dtype=float) for a in design.scenario.agents}
    radius = {(i, m): disks[m].radius + math.sqrt(2.0) * delta_max(design, i, m, t, b)
              for i, m in slots}
    centre = {(i, m): np.asarray(disks[m].centre) for i, m in slots}
    formation = tuple(sorted({m for _, m in slots if not disks[m].absolute}))
    if formation_at_best:
        searched = [slot for slot in slots if disks[slot[1]].absolute]
        movable = {slot: (centre[slot], radius[slot]) for slot in slots
                   if not disks[slot[1]].absolute}
    else:
        searched, movable = slots, {}
    ring = _polygon(BOUNDARY_POINTS)
    if one_state and not movable:
        places = {slot: tuple(map(float, centre[slot])) for slot in slots}
        if any(len(design.tasks[i].estimated) > 2 for i in owners):
            return ClusterMargin(-math.inf, owners[0], places, (), formation, False, radius)
        vertices = {slot: centre[slot] + radius[slot] * ring for slot in slots}
        screen = _InnerProblem(design, owners, free, x0, need, vertices=vertices)
        v, binding = screen.solve({})
        if pool is not None:
            pool.append(screen.start)
        return ClusterMargin(v, binding, places, (), formation, False, radius, 1)
    problem = _InnerProblem(design, owners, free, x0, need, movable)
    pool = [] if pool is None or movable else pool

    solves = 0

    def value(y):
        nonlocal solves
        solves += 1
        v = problem.solve(y)
        pool.append(problem.start)
        del pool[:-POOL]
        return v

    y = {slot: centre[slot] for slot in slots}
    best, binding = value(y)
    # Coordinate sweeps over the slots' vertices. A slot's sweep is a function of the
    # other slots' places only, so it is repeated only once another slot has moved since
    # (one slot: one sweep, the exact least value over its polygon's vertices).
    swept_at: dict = {}
    moves = 0
    for _ in range(SWEEPS if searched else 0):
        improved = False
        for slot in searched:
            if swept_at.get(slot) == moves:
                continue
            moved = False
            for point in centre[slot] + radius[slot] * ring:
                trial = dict(y)
                trial[slot] = point
                if any(problem.least(z, trial) >= best - 1e-9 for z in reversed(pool)):
                    continue
                v, b_ = value(trial)
                if v < best - 1e-9:
                    best, binding, y, moved = v, b_, trial, True
            moves += moved
            swept_at[slot] = moves
            improved |= moved
        if not improved:
            break
    return ClusterMargin(best, binding, {k: tuple(map(float, v)) for k, v in y.items()}, (),
                         formation, formation_at_best, radius, solves)


class _InnerProblem:
    """max over the cluster's states of min_i [rho_bar_i - L_i - MARGIN Gamma_bar_i].

    The cluster's tasks are one ``laws.FunnelBank`` (one instance per owner) over a source
    array S: one row per agent the cluster moves (the optimisation variables), then one
    row per estimated slot (owner, agent), whose position is the candidate y.

    With ``vertices`` (slot -> points, shape (V, 2)), there is instead one row per slot and
    point, and one instance per owner and combination of its slots' points: the problem is
    then max over the cluster's states of the least over every owner and combination, for
    states that must serve every place of the estimates at once.
    """

    def __init__(self, design, owners, free, x0, need, movable=None, vertices=None):
        self.owners = owners
        self.n = max(v.shape[0] for v in x0.values())
        self.free = free
        slots = [(i, m) for i in owners for m in design.tasks[i].estimated]
        self.slots = [] if vertices is not None else slots
        row = {a: r for r, a in enumerate(free)}
        points = {slot: vertices[slot] if vertices is not None else None for slot in slots}
        slot_rows: dict = {}
        rows = len(free)
        for slot in slots:
            at = points[slot]
            count = 1 if at is None else len(at)
            slot_rows[slot] = list(range(rows, rows + count))
            rows += count
        self.S0 = np.zeros((rows, self.n))
        for a, r in row.items():
            self.S0[r, : x0[a].shape[0]] = x0[a]
        for (i, m), where in slot_rows.items():
            for k, r in enumerate(where):
                self.S0[r, : x0[m].shape[0]] = x0[m]
                if (at := points[(i, m)]) is not None:
                    self.S0[r, :2] = at[k]
        instances, self.inst_owner = [], []
        for i in owners:
            task = design.tasks[i]
            own = [(a, slot_rows[(i, a)]) for a in task.estimated]
            for combo in itertools.product(*(where for _, where in own)):
                sources = {a: row[a] for a in task.known}
                sources.update({a: r for (a, _), r in zip(own, combo)})
                instances.append(TaskInstance(task, i, sources))
                self.inst_owner.append(i)
        self.need = np.array([need[i] for i in self.inst_owner])
        self.bank = FunnelBank(design, instances, self.n)
        self.mask = np.zeros(self.S0.shape, bool)
        for r, a in enumerate(free):
            self.mask[r, : x0[a].shape[0]] = True
        # Slots placed by the search: y = c + R v / sqrt(1 + |v|^2), v free (inside the disk).
        movable = movable or {}
        self.movable = [(slot_rows[slot][0], np.asarray(c, float), float(R))
                        for slot, (c, R) in movable.items()]
        self.n_state = int(self.mask.sum())
        self.start = None

    def _sources(self, z, y):
        """The source array at cluster state z and estimated places y, and the chain
        rule of each placed formation member's position in its free parameters."""
        S = self.S0.copy()
        S[self.mask] = z[: self.n_state]
        for r, slot in enumerate(self.slots):
            S[len(self.free) + r, :2] = y[slot]
        chains = []
        for m, (row, c, R) in enumerate(self.movable):
            v = z[self.n_state + 2 * m: self.n_state + 2 * m + 2]
            scale = math.sqrt(1.0 + float(v @ v))
            S[row, :2] = c + R * v / scale
            chains.append(R * (np.eye(2) / scale - np.outer(v, v) / scale ** 3))
        return S, chains

    def least(self, z, y) -> float:
        """min_i [rho_bar_i - need_i] at the cluster state z: a lower bound on the inner max."""
        P, _ = self.bank.predicate_values(self._sources(z, y)[0])
        return float((self.bank._smooth_min(P)[0] - self.need).min())

    def _values_and_jac(self, z, y):
        S, chains = self._sources(z, y)
        b = self.bank
        P, v = b.predicate_values(S)
        rho_bar, w = b._smooth_min(P)
        # d rho_bar_i / d S, one (rows, n) block per task: softmin weights times the
        # predicate gradients (norm: -2 sign v at its first agent, +2 sign v at its second).
        G = np.zeros((b.n_inst,) + S.shape)
        if len(b.norm_pred):
            g = (w[b.norm_pred] * b.norm_sign * -2.0)[:, None] * v
            t_norm = b.pred_inst[b.norm_pred]
            has_b = b.norm_has_b
            for c in (0, 1):
                np.add.at(G[:, :, c], (t_norm, b.norm_a), g[:, c])
                np.add.at(G[:, :, c], (t_norm[has_b], b.norm_b[has_b]), -g[has_b, c])
        if len(b.lin_pred):
            np.add.at(G, (b.pred_inst[b.lin_pred], b.lin_src, b.lin_comp),
                      w[b.lin_pred] * b.lin_coeff)
        jac = G[:, self.mask]
        if self.movable:
            extra = [G[:, row, :2] @ chain for (row, _, _), chain in zip(self.movable, chains)]
            jac = np.hstack([jac] + extra)
        return rho_bar - self.need, jac

    def solve(self, y) -> tuple[float, int]:
        """A lower bound on the inner max: the min over tasks at the point that
        maximises their smooth minimum (sharpness SHARP; BFGS, warm-started)."""

        def objective(z):
            vals, jac = self._values_and_jac(z, y)
            low = vals.min()
            w = np.exp(-SHARP * (vals - low))
            total = w.sum()
            return -(low - math.log(total) / SHARP), -(w / total) @ jac

        z0 = self.start if self.start is not None else np.concatenate(
            [self.S0[self.mask], np.zeros(2 * len(self.movable))])
        result = _optimize().minimize(objective, z0, jac=True, method="BFGS",
                                   options={"maxiter": 60, "gtol": 1e-6})
        z = result.x if np.all(np.isfinite(result.x)) else z0
        v, _ = self._values_and_jac(z, y)
        v0, _ = self._values_and_jac(z0, y)
        if not np.all(np.isfinite(v)) or v.min() < v0.min():
            z, v = z0, v0
        self.start = z
        worst = int(np.argmin(v))
        return float(v[worst]), self.inst_owner[worst]


def joint_feasibility(formulas, margins, x0, agent_dims) -> tuple[float, tuple[int, int], dict]:
    """Condition (iii): sup_x min_{i,j} [P_ij(x) - max_window rho^t_ij], and the binding conjunct.

    Solved as the epigraph problem max s s.t. P_ij(x) - c_ij >= s (SLSQP); a global
    optimum for concave predicates. The third value is the maximiser, per agent: the
    witness that the anchors (``augment.anchor_tasks``) are centred on.
    """
    agents = sorted(x0)
    sizes = [agent_dims[a] for a in agents]
    offsets = dict(zip(agents, np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(int)))
    nz = int(sum(sizes))
    items = [(i, j, pred, margins[(i, j)])
             for i, phi in formulas.items()
             for j, pred in enumerate(stl.predicates_of(stl.non_temporal(phi)))]
    if not items:
        return math.inf, (0, 0), {a: np.asarray(x0[a], float) for a in agents}

    def states(z):
        return {a: z[offsets[a]: offsets[a] + agent_dims[a]] for a in agents}

    def values(z):
        st = states(z[:nz])
        return np.array([stl.predicate_value(p, st) - c for _, _, p, c in items])

    def constraint(z):
        return values(z) - z[nz]

    def constraint_jac(z):
        st = states(z[:nz])
        jac = np.zeros((len(items), nz + 1))
        for row, (_, _, p, _) in enumerate(items):
            for a, g in stl.predicate_gradient(p, st).items():
                jac[row, offsets[a]: offsets[a] + agent_dims[a]] = g
        jac[:, nz] = -1.0
        return jac

    z0 = np.concatenate([x0[a] for a in agents] + [[values(np.concatenate(
        [x0[a] for a in agents] + [[0.0]])).min()]])
    result = _optimize().minimize(
        lambda z: -z[nz], z0, jac=lambda z: np.r_[np.zeros(nz), -1.0], method="SLSQP",
        constraints=[{"type": "ineq", "fun": constraint, "jac": constraint_jac}],
        options={"maxiter": 500, "ftol": 1e-10})
    v = values(result.x)
    worst = int(np.argmin(v))
    return float(v[worst]), (items[worst][0], items[worst][1]), states(result.x[:nz])


# Step C over time: [0, end of the cluster's last window] in cells, each bounded from
# below by ``cluster_margin`` over the cell. The first partition cuts at the windows' ends
# and keeps cells at most end / INITIAL_CELLS wide; then the least cell is halved until it
# is positive and at most end / RESOLUTION wide, or a time inside it fails by itself, or
# it is MIN_CELL wide, or the search has solved SOLVE_BUDGET inner problems.
INITIAL_CELLS = 4
RESOLUTION = 16
MIN_CELL = 1e-3   # [s]
SOLVE_BUDGET = 1200


@dataclass(frozen=True)
class MarginOverTime:
    """Step C's margin for every t in [0, end]: the least of the cells' lower bounds."""

    margin: float                       # at most the cluster's margin at every t in [0, end]
    span: tuple[float, float]           # the cell it comes from (a time, where one failed)
    worst: ClusterMargin                # that cell's record
    failed_at: float | None             # a time whose own margin is <= 0, if one was found
    cells: int                          # cells of the final partition
    evaluations: int                    # inner problems solved
    end: float


def step_c_end(design, cluster) -> float:
    """The end of the cluster's last window: Step C is checked on [0, step_c_end]."""
    return max([design.tasks[i].window[1] for i in cluster if i in design.tasks] + [0.0])


def _first_cells(design, cluster, end: float) -> list[tuple[float, float]]:
    if end <= 0:
        return [(0.0, 0.0)]
    owners = [i for i in cluster if i in design.tasks]
    cuts = sorted({0.0, end} | {w for i in owners for w in design.tasks[i].window if 0 < w < end})
    cells = []
    for a, b in zip(cuts, cuts[1:]):
        n = max(1, math.ceil((b - a) * INITIAL_CELLS / end - 1e-9))
        edges = np.linspace(a, b, n + 1)
        cells += [(float(lo), float(hi)) for lo, hi in zip(edges[:-1], edges[1:])]
    return cells


def margin_over_time(design, cluster, cache=None, formation_at_best=False) -> MarginOverTime:
    """A lower bound on the cluster's Step C margin at every t in [0, end of its last window].

    The margin at a time is that of ``cluster_margin``; over a cell [a, b], ``cluster_margin``
    with the cell's disks and levels bounds it from below at every time of the cell (its
    docstring says why). The least cell is halved where the bound does not yet show the
    margin positive, or is too coarse to say how small it gets: the bound tightens as the
    cell narrows (each disk's radius and each level are continuous in t). A time of a
    failing cell is evaluated by itself before the cell is split: if it fails too, no
    partition can certify the cluster, and the search stops there.
    """
    cache = {} if cache is None else cache
    evaluations = 0
    pool: list = []  # cluster states found so far: they rule vertices out (``cluster_margin``)

    def evaluate(a: float, b: float, one_state: bool) -> ClusterMargin:
        nonlocal evaluations
        if (a, b) not in cache:
            cache[(a, b)] = agent_disks(design, a, b)
        m = cluster_margin(design, cluster, a, cache[(a, b)], formation_at_best, until=b,
                           one_state=one_state and not formation_at_best, pool=pool)
        evaluations += m.solves
        return m

    def bound(cell: tuple[float, float]) -> tuple[ClusterMargin, bool]:
        """The cell's bound, and whether it is the full search's: the cheap one-state bound
        first (it suffices where the disks are small), the search where it does not."""
        a, b = cell
        quick = evaluate(a, b, one_state=True)
        if quick.margin > 0 and not formation_at_best:
            return quick, False
        return max(quick, evaluate(a, b, one_state=False), key=lambda m: m.margin), True

    end = step_c_end(design, cluster)
    results = {cell: bound(cell) for cell in _first_cells(design, cluster, end)}
    failed: tuple[float, ClusterMargin] | None = None
    while True:
        cell = min(results, key=lambda c: results[c][0].margin)
        (m, full), width = results[cell], cell[1] - cell[0]
        if m.margin > 0 and width <= end / RESOLUTION:
            break
        if m.unbounded or width <= MIN_CELL or evaluations >= SOLVE_BUDGET:
            break
        if not full:  # the search may lift it above another cell: try that before a split
            searched = evaluate(cell[0], cell[1], one_state=False)
            results[cell] = (max(m, searched, key=lambda m: m.margin), True)
            continue
        mid = 0.5 * (cell[0] + cell[1])
        if m.margin <= 0:
            point = evaluate(mid, mid, one_state=False)
            if point.margin <= 0:
                failed = (mid, point)
                break
        del results[cell]
        for half in ((cell[0], mid), (mid, cell[1])):
            results[half] = bound(half)
    cell = min(results, key=lambda c: results[c][0].margin)
    worst, span = results[cell][0], cell
    if failed is not None and failed[1].margin <= worst.margin:
        worst, span = failed[1], (failed[0], failed[0])
    return MarginOverTime(worst.margin, span, worst, failed[0] if failed else None,
                          len(results), evaluations, end)


def _when(span: tuple[float, float]) -> str:
    a, b = span
    return f"t={a:.3f}" if a == b else f"t in [{a:.3f}, {b:.3f}]"


STEP_C = ("Step C, worst case (a sufficient condition of this design, beyond the paper's Step C): "
          "every task of the cluster stays reachable wherever the agents it estimates go")


def cluster_label(cluster) -> str:
    """The subject of a cluster's Step C check: ``cluster {7, 11}``."""
    return "cluster {" + ", ".join(map(str, cluster)) + "}"


def refused_owners(design) -> set[int]:
    """The task owners of every cluster whose Step C check fails."""
    refused = {c.subject for c in design.checks if c.condition == STEP_C and not c.ok}
    return {a for cluster in clusters_with_tasks(design) if cluster_label(cluster) in refused
            for a in cluster if a in design.tasks}


def robust_checks(design) -> list:
    """Per cluster: the least margin over [0, end of its last window] (``margin_over_time``),
    a ``design.checks.Check`` each.

    The check is the worst case over every estimated agent's disk. Where it fails only
    because of formation members (agents bounded only through pair conjuncts), the
    check is run again with them at their best place inside their disks: if that holds,
    the check holds on a caveat that gives the worst case's shortfall (the design is
    then not certified); if it fails too, the design is refused.
    """
    checks = []
    cache: dict = {}
    for cluster in clusters_with_tasks(design):
        over = margin_over_time(design, cluster, cache)
        m, when = over.worst, _when(over.span)
        caveat = ""
        if m.margin <= 0 and not m.unbounded and m.formation:
            best = margin_over_time(design, cluster, cache, formation_at_best=True)
            if best.margin > 0:
                members = sorted({a for (_, a) in m.worst if a in m.formation})
                wide = max(r for (_, a), r in m.radius.items() if a in m.formation)
                caveat = (f"agent(s) {members} are bounded only by formation tasks, in disks of "
                          f"radius up to {wide:.3g} m at {when}; at their worst place there "
                          f"phi_{m.binding} falls {-m.margin:.3g} short of rho_max - "
                          f"{1 - MARGIN:g} Gamma_bar, and the check holds only with them at their "
                          "best place inside their disks, not at their worst: tighten their pair "
                          f"bounds or give them goal regions, or relax phi_{m.binding}, to "
                          "certify it")
                over = best
                m, when = over.worst, _when(over.span)
        others = sorted({a for _, a in m.worst})
        grid = (f"{over.cells} cells over [0, {over.end:.3g}] s, each bounded from below over "
                "all its times")
        if m.unbounded:
            detail = (f"phi_{m.binding} reads agent(s) {list(m.unbounded)} through estimates, and "
                      "no funnel bounds where they go: give them a goal region, or drop them "
                      "from the conjunction")
        elif m.margin > 0:
            where = " (formation members at their best place)" if m.at_best else ""
            detail = f"least bound {m.margin:.4g} at {when} (phi_{m.binding}){where}; {grid}"
        elif over.failed_at is None:
            detail = (f"not shown: over {when} the bound is {m.margin:.4g} (phi_{m.binding}, "
                      f"agent(s) {others} at their worst place), and every time tried there "
                      f"holds by itself; {grid}: relax phi_{m.binding}'s bounds, tighten the "
                      "tasks of the agents it estimates, or start it later")
        else:
            if over.failed_at is not None and over.span != (over.failed_at, over.failed_at):
                when = f"t={over.failed_at:.3f} (least bound {m.margin:.4g} over {when})"
            detail = (f"at {when}, for some place of agent(s) {others} "
                      "inside their own funnels, "
                      f"phi_{m.binding} cannot be lifted to rho_max - {1 - MARGIN:g} Gamma_bar: "
                      "relax its bounds, tighten the tasks of the agents it estimates, or "
                      "start it later")
        label = cluster_label(cluster)
        checks.append(Check(STEP_C, label, m.margin, detail, caveat))
    return checks
