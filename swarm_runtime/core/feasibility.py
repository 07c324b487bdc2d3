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

import math
from dataclasses import dataclass, field

import numpy as np

from . import graph as graphs
from . import stl
from .design_records import Check
from .laws import FunnelBank, TaskInstance


def _optimize():
    """scipy.optimize, imported on first use: a process that loads a design needs no scipy."""
    from scipy import optimize
    return optimize


MARGIN = 0.1          # share of Gamma_bar(t) kept between the reachable level and L(t)
BOUNDARY_POINTS = 16  # vertices per estimate of the polygon circumscribed about its disk
SHARP = 20.0          # smooth-min sharpness of the inner search
SWEEPS = 3            # coordinate sweeps of the outer search (it stops when one finds nothing)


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


def free_speed(design, agent: int) -> float:
    """Bound on |p_dot| of a robot with no input: disturbance and coupling."""
    s = design.scenario
    gain = s.agent(agent).coupling_gain
    k = s.coupling.gain if gain is None else gain
    return math.sqrt(2.0) * s.disturbance.amplitude + abs(k) * (len(s.agents) - 1)


def driven_agents(design) -> set[int]:
    """Agents whose input some task's law sets: every known agent of a task (eq. (34))."""
    return {a for task in design.tasks.values() for a in task.known}


def speed_bound(design, agent: int, driven: set[int] | None = None) -> float:
    """The top speed the certificate takes for ``agent``: ``DesignSpec.speed`` for a
    robot some law drives, the (sound) drift bound ``free_speed`` for one no law moves."""
    driven = driven_agents(design) if driven is None else driven
    if agent in driven:
        return design.speed
    return free_speed(design, agent)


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


def agent_disks(design, t: float) -> dict[int, Disk]:
    """A disk holding each agent's position at time t while every funnel is kept."""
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
            L, _ = lower_edge(design, j, t)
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
                    a, b = pred.agents
                    other = b if j == a else a
                    sign = 1.0 if j == a else -1.0
                    widen = reach
                    if other in task.estimated:
                        widen += math.sqrt(2.0) * float(design.bounds[(j, other)].delta(t))
                    base = disk(other)
                    found.append(base.moved((sign * pred.offset[0], sign * pred.offset[1]),
                                            widen))
        if not found:
            found.append(Disk((x0[j][0], x0[j][1]),
                              math.inf if j in driven else free_speed(design, j) * t))
        # The speed the certificate assumes bounds every robot from its start; a
        # formation member stays one (its place is still taken relative to partners).
        found.append(Disk((x0[j][0], x0[j][1]), speed_bound(design, j, driven) * t,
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


def _polygon(sides: int) -> np.ndarray:
    """Vertices of the regular polygon circumscribed about the unit circle, shape (sides, 2).

    A concave function's minimum over a convex polygon sits at a vertex, and the polygon
    holds the disk: the least value over its vertices bounds the disk's from below."""
    angles = np.linspace(0.0, 2 * np.pi, sides, endpoint=False)
    return np.stack([np.cos(angles), np.sin(angles)], axis=1) / math.cos(math.pi / sides)


def cluster_margin(design, cluster, t: float, disks: dict[int, Disk],
                   formation_at_best: bool = False) -> ClusterMargin:
    """Worst case over estimated positions of the cluster's best joint funnel margin.

    Every estimated agent is searched over its disk, formation members too (their disks
    come through their partners' and are wide: that is where their own funnels let them
    go). ``formation_at_best`` instead lets the inner problem place formation members
    anywhere inside their disks (the best place, as condition (iii) lets every agent do):
    not a proof, only what ``robust_checks`` falls back on to tell a design it cannot
    certify from one it must refuse.
    """
    owners = [i for i in cluster if i in design.tasks]
    levels, widths = {}, {}
    for i in owners:
        L, G = lower_edge(design, i, t)
        levels[i], widths[i] = L, G
    slots = [(i, m) for i in owners for m in design.tasks[i].estimated]
    unbounded = tuple(sorted({m for _, m in slots if not disks[m].bounded}))
    if unbounded:
        return ClusterMargin(-math.inf, owners[0], {}, unbounded)
    free = sorted({a for i in owners for a in design.tasks[i].known})
    x0 = {a.id: np.asarray(a.x0, dtype=float) for a in design.scenario.agents}
    owners = sorted(owners)
    radius = {(i, m): disks[m].radius + math.sqrt(2.0) * float(design.bounds[(i, m)].delta(t))
              for i, m in slots}
    centre = {(i, m): np.asarray(disks[m].centre) for i, m in slots}
    formation = tuple(sorted({m for _, m in slots if not disks[m].absolute}))
    if formation_at_best:
        searched = [slot for slot in slots if disks[slot[1]].absolute]
        movable = {slot: (centre[slot], radius[slot]) for slot in slots
                   if not disks[slot[1]].absolute}
    else:
        searched, movable = slots, {}
    value = _InnerProblem(design, owners, free, x0, levels, widths, movable).solve
    y = {slot: centre[slot] for slot in slots}
    best, binding = value(y)
    ring = _polygon(BOUNDARY_POINTS)
    for _ in range(SWEEPS if searched else 0):
        improved = False
        for slot in searched:
            for point in centre[slot] + radius[slot] * ring:
                trial = dict(y)
                trial[slot] = point
                v, b = value(trial)
                if v < best - 1e-9:
                    best, binding, y, improved = v, b, trial, True
        if not improved:
            break
    return ClusterMargin(best, binding, {k: tuple(map(float, v)) for k, v in y.items()}, (),
                         formation, formation_at_best, radius)


class _InnerProblem:
    """max over the cluster's states of min_i [rho_bar_i - L_i - MARGIN Gamma_bar_i].

    The cluster's tasks are one ``laws.FunnelBank`` (one instance per owner) over a source
    array S: one row per agent the cluster moves (the optimisation variables), then one
    row per estimated slot (owner, agent), whose position is the candidate y.
    """

    def __init__(self, design, owners, free, x0, levels, widths, movable=None):
        self.owners = owners
        self.need = np.array([levels[i] + MARGIN * widths[i] for i in owners])
        self.n = max(v.shape[0] for v in x0.values())
        self.free = free
        self.slots = [(i, m) for i in owners for m in design.tasks[i].estimated]
        row = {a: r for r, a in enumerate(free)}
        slot_row = {slot: len(free) + r for r, slot in enumerate(self.slots)}
        self.S0 = np.zeros((len(free) + len(self.slots), self.n))
        for a, r in row.items():
            self.S0[r, : x0[a].shape[0]] = x0[a]
        for (_, m), r in slot_row.items():
            self.S0[r, : x0[m].shape[0]] = x0[m]
        instances = []
        for i in owners:
            task = design.tasks[i]
            sources = {a: row[a] for a in task.known}
            sources.update({a: slot_row[(i, a)] for a in task.estimated})
            instances.append(TaskInstance(task, i, sources))
        self.bank = FunnelBank(design, instances, self.n)
        self.mask = np.zeros(self.S0.shape, bool)
        for r, a in enumerate(free):
            self.mask[r, : x0[a].shape[0]] = True
        # Slots placed by the search: y = c + R v / sqrt(1 + |v|^2), v free (inside the disk).
        movable = movable or {}
        self.movable = [(slot_row[slot], np.asarray(c, float), float(R))
                        for slot, (c, R) in movable.items()]
        self.n_state = int(self.mask.sum())
        self.start = None

    def _values_and_jac(self, z, y):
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
        return float(v[worst]), self.owners[worst]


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


def check_times(design, cluster) -> list[float]:
    """Where the cluster's margin is checked: each window's ends, and a quarter, half and
    three quarters of the way to the first window start (the lower edges rise fastest
    early). At t = 0 every robot is at x(0), where Assumption 10 already holds."""
    owners = [i for i in cluster if i in design.tasks]
    ends = sorted({w for i in owners for w in design.tasks[i].window})
    first = ends[0] if ends else 0.0
    times = {*ends, *(first * f for f in (0.25, 0.5, 0.75))}
    return sorted(times)


def _worst_over_times(design, cluster, cache, formation_at_best=False):
    """(t, ClusterMargin) at the check time where the cluster's margin is least."""
    worst = None
    for t in check_times(design, cluster):
        if t not in cache:
            cache[t] = agent_disks(design, t)
        m = cluster_margin(design, cluster, t, cache[t], formation_at_best)
        if worst is None or m.margin < worst[1].margin:
            worst = (t, m)
    assert worst is not None  # check_times gives three times at least
    return worst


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
    """Per cluster: the worst margin over ``check_times`` (a ``design_checks.Check`` each).

    The check is the worst case over every estimated agent's disk. Where it fails only
    because of formation members (agents bounded only through pair conjuncts), the
    check is run again with them at their best place inside their disks: if that holds,
    the check holds on a caveat that gives the worst case's shortfall (the design is
    then not certified); if it fails too, the design is refused.
    """
    checks = []
    cache: dict[float, dict[int, Disk]] = {}
    for cluster in clusters_with_tasks(design):
        t, m = _worst_over_times(design, cluster, cache)
        caveat = ""
        if m.margin <= 0 and not m.unbounded and m.formation:
            t_best, best = _worst_over_times(design, cluster, cache, formation_at_best=True)
            if best.margin > 0:
                members = sorted({a for (_, a) in m.worst if a in m.formation})
                wide = max(r for (_, a), r in m.radius.items() if a in m.formation)
                caveat = (f"agent(s) {members} are bounded only by formation tasks, in disks of "
                          f"radius up to {wide:.3g} m at t={t:.3f}; at their worst place there "
                          f"phi_{m.binding} falls {-m.margin:.3g} short of rho_max - "
                          f"{1 - MARGIN:g} Gamma_bar, and the check holds only with them at their "
                          "best place inside their disks, not at their worst: tighten their pair "
                          f"bounds or give them goal regions, or relax phi_{m.binding}, to "
                          "certify it")
                t, m = t_best, best
        others = sorted({a for _, a in m.worst})
        if m.unbounded:
            detail = (f"phi_{m.binding} reads agent(s) {list(m.unbounded)} through estimates, and "
                      "no funnel bounds where they go: give them a goal region, or drop them "
                      "from the conjunction")
        elif m.margin > 0:
            where = " (formation members at their best place)" if m.at_best else ""
            detail = f"least margin at t={t:.3f} (phi_{m.binding}){where}"
        else:
            detail = (f"at t={t:.3f}, for some place of agent(s) {others} "
                      "inside their own funnels, "
                      f"phi_{m.binding} cannot be lifted to rho_max - {1 - MARGIN:g} Gamma_bar: "
                      "relax its bounds, tighten the tasks of the agents it estimates, or "
                      "start it later")
        label = cluster_label(cluster)
        checks.append(Check(STEP_C, label, m.margin, detail, caveat))
    return checks
