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

- ``reach.agent_disks``: a disk that holds each agent's position at time t while every
  funnel downstream is kept (``reach.py`` says how each is bounded).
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
  sweeps (up to three, until one finds nothing lower), which finds a worst place but
  proves nothing of the others; where it finds the margin positive, a branch and bound
  over the combinations of vertices (``_proven_least``) proves a bound, and that bound is
  the margin. Where it proves less than zero and the search found no place that fails,
  the check holds on a caveat, not certified. (On the 200-scenario sweep, the 8 points
  on the circle and one sweep that stood here before missed a worst case by 0.52 to
  1.03: 16 robots, seed 30, a design that had been certified.)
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

The inner problem (the best the cluster's own states can do for given places of the
estimates) and condition (iii) (``joint_feasibility``, whose maximiser is the witness that
anchors are placed around) are in ``joint.py``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .. import graph as graphs
from ..records import Check
from .reach import Disk, Gamma_bar_range, agent_disks, delta_max
from .joint import InnerProblem


MARGIN = 0.1          # share of Gamma_bar(t) kept between the reachable level and L(t)
BOUNDARY_POINTS = 16  # vertices per estimate of the polygon circumscribed about its disk
SWEEPS = 3            # coordinate sweeps of the outer search (it stops when one finds nothing)
POOL = 16             # cluster states kept to rule vertices out without a solve
PROOF_SOLVES = 96     # inner problems a proof over several estimates may solve per call
PROOF_INSTANCES = 600  # task instances one of its problems may hold (combinations of points)
PROOF_SLACK = 0.05    # a proof stops once its bound is within this share of the search's least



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
    # The search's least over the places it visited, where ``margin`` is a proof's bound
    # below it (several estimates: ``_proven_least``); None where they are the same.
    found: float | None = None

    @property
    def searched(self) -> float:
        """The least value the search met at an actual place of the estimates."""
        return self.margin if self.found is None else self.found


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
        screen = InnerProblem(design, owners, free, x0, need, vertices=vertices)
        v, binding = screen.solve({})
        if pool is not None:
            pool.append(screen.start)
        return ClusterMargin(v, binding, places, (), formation, False, radius, 1)
    problem = InnerProblem(design, owners, free, x0, need, movable)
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
    found = None
    if best > 0 and len(searched) >= 2 and not movable:
        # The sweeps' least is a value at one place, not a bound over all: prove one.
        proven, more, place = _proven_least(problem_for=lambda vertices: InnerProblem(
            design, owners, free, x0, need, vertices=vertices),
            vertices={slot: centre[slot] + radius[slot] * ring for slot in slots},
            owners={slot[0] for slot in slots}, start=pool[-1] if pool else None,
            target=(1.0 - PROOF_SLACK) * best)
        solves += more
        found = best if place is None else min(best, place)  # its last box: one place
        best = min(best, proven)
    return ClusterMargin(best, binding, {k: tuple(map(float, v)) for k, v in y.items()}, (),
                         formation, formation_at_best, radius, solves, found)


def _proven_least(problem_for, vertices: dict, owners: set, start, target: float
                  ) -> tuple[float, int, float | None]:
    """A lower bound on the least over every combination of the estimates' polygon
    vertices of the inner max (so on the outer min over the polygons, the inner max being
    concave in the estimates), and the problems solved.

    Branch and bound on the combinations: a box (a set of each slot's vertices) is bounded
    from below by one cluster state that serves all its combinations at once (``problem_for``
    with those vertices: the max-min is at most the min-max), and a box's bound is at least
    its parent's (fewer combinations to serve). The lowest box is split at its slot with
    the most vertices, until the lowest bound reaches ``target`` (> 0: every box is then
    above it, proven), a box of single vertices is the lowest (the bound there is the
    solver's value at one place: nothing is left to split), or ``PROOF_SOLVES`` problems
    were solved. What is returned is the lowest bound of the boxes left (a bound on every
    combination), the problems solved, and, where that box is a single combination, the
    solver's value there: a place the search may have missed (the case study's bounded
    variant under its worst push: the sweeps' least 13.2, one combination -0.08).
    """
    import heapq
    solves = 0

    def bound(box, parent: float, guess) -> tuple[float, object]:
        nonlocal solves
        combos = {o: math.prod(len(ix) for (i, _), ix in box.items() if i == o) for o in owners}
        if sum(combos.values()) > PROOF_INSTANCES:
            return parent, guess  # too many combinations to serve at once: split it first
        problem = problem_for({slot: vertices[slot][list(ix)] for slot, ix in box.items()})
        problem.start = guess
        solves += 1
        value, _ = problem.solve({})
        return max(value, parent), problem.start

    root = {slot: tuple(range(len(points))) for slot, points in vertices.items()}
    value, guess = bound(root, -math.inf, start)
    heap = [(value, 0, root, guess)]
    made = 1
    while True:
        value, _, box, guess = heap[0]
        widest = max(box, key=lambda slot: len(box[slot]))
        if len(box[widest]) == 1:
            return value, solves, value
        if value >= target or solves >= PROOF_SOLVES:
            return value, solves, None
        heapq.heappop(heap)
        ix = box[widest]
        for part in (ix[: len(ix) // 2], ix[len(ix) // 2:]):
            child = {**box, widest: part}
            v, g = bound(child, value, guess)
            heapq.heappush(heap, (v, made, child, g))
            made += 1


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
            if point.searched <= 0:  # a place of the estimates where it fails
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
        caveat, short = "", 0.0
        if m.margin <= 0 and m.searched > 0 and over.failed_at is None:
            # Every place the search met holds; the bound over all places does not prove
            # it (several estimates: ``_proven_least`` ran out of problems to solve).
            read = sorted({a for _, a in m.worst})
            checks.append(Check(
                STEP_C, cluster_label(cluster), m.searched,
                f"least found {m.searched:.4g} at {when} (phi_{m.binding}), proven "
                f"{m.margin:.4g}; {over.cells} cells over [0, {over.end:.3g}] s",
                f"at {when} the least found at the places searched is {m.searched:.4g}, but "
                f"the bound over every place of agent(s) {read} proves only {m.margin:.4g}: "
                "the search's least is not a proof, so the check holds on this caveat",
                -m.margin / max(abs(design.tasks[m.binding].rho_max), 1e-9)))
            continue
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
                short = -m.margin / max(abs(design.tasks[m.binding].rho_max), 1e-9)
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
        checks.append(Check(STEP_C, label, m.margin, detail, caveat, short))
    return checks
