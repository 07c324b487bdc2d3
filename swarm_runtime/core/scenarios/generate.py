"""Scenario generator: random and regular swarms that the loader accepts.

Every scenario drawn here is valid (``scenario.loads`` accepts it): the
communication graph is connected (Assumption 2), the task graph is
acyclic (Assumption 4), every task pair inside a cluster of G_CT is a
communication link (Assumption 6), and every task pair lies within k hops
(Corollary 1). The tasks are jointly feasible by construction: the generator
first draws a *witness*, one planar configuration p*_i near the start, and
derives every goal region, distance bound and linear bound from it, so that
p* satisfies every predicate with margin.

The margin is the one the automatic design needs for its condition (iii): a
task's rho_max is below the optimum of its bounded conjuncts (a goal region's
``r2``, a distance bound's ``b``; call the least of them B), and the design lets
rho^t rise to ``estimation_share * rho_max <= B / 2`` in the window. Each
predicate therefore holds at the witness with P(p*) > B / 2.

Pure: the functions return TOML text (or a :class:`GeneratedScenario`) and do
no I/O.

Examples
--------
>>> from swarm_runtime.core.scenarios import generate, scenario
>>> s = scenario.loads(generate.random_scenario(16, k=3, seed=3))
>>> len(s.agents), s.k
(16, 3)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import networkx as nx
import numpy as np

from .. import graph as graphs
from ..errors import ScenarioError
from .generate_toml import number, toml_text

__all__ = [
    "LAYOUTS",
    "TASK_KINDS",
    "GeneratedScenario",
    "generate",
    "random_scenario",
    "grid_scenario",
    "ring_scenario",
    "line_scenario",
]

LAYOUTS = ("random", "grid", "ring", "line")
TASK_KINDS = ("mix", "paper", "goals")

# Drawn ranges, in one place.
WHEEL_RADIUS = (0.05, 0.1)      # R [m]
BODY_RADIUS = (0.15, 0.25)      # L [m]
GRID_SPACING = (2.5, 3.5)       # random swarms: spacing of the jittered grid [m]
GRID_JITTER = 0.25              # of the spacing, per coordinate
REGULAR_SPACING = 3.0           # grid, ring and line swarms [m]
EXTRA_LINKS = (0.15, 0.45)      # extra links per robot over the spanning tree
                                # (mean degree ~2.3-2.9)
LINK_REACH = 1.5                # an extra link joins robots at most this many spacings apart
TASK_SHARE = 0.8                # share of robots with a task (random swarms)
GOAL_DISTANCE = (1.5, 3.5)      # how far a goal-seeking robot's witness lies from its start [m]
GOAL_RADIUS2 = (2.0, 8.0)       # squared radius r2 of a goal region [m^2]
GOAL_OFFSET = 0.4               # |centre - p*|^2 <= this * r2
PAIR_SLACK = (0.25, 0.45)       # distance bound b = |p*_i - p*_j|^2 / u, u in this range
PAIR_FLOOR = 0.6                # ... and b >= this * the squared distance at the start
AVOID_BOUNDS = (0.25, 0.5, 1.0)  # |p_i - p_j|^2 >= one of these
TRANSLATION = (1.5, 3.0)        # regular swarms: the whole swarm's displacement [m]
PAPER_WINDOW = (4.0, 5.0)       # G[4,5], as the case study
# The smooth minimum of z conjuncts sits up to ln(z)/eta below the least one, and the
# designed funnel ends near 0.45 rho_max, with rho_max about half the least bound B of
# the task: B >= BOUND_FLOOR * ln(z) / eta keeps Gamma_bar (eq. (31)) positive.
BOUND_FLOOR = 6.5
ETA = 2.0                       # the loader's default smooth-min sharpness
# A conjunct that reads an estimate (a partner beyond the links) gets the budget
# rho^t <= estimation_share * rho_max, about (B - ln(z)/eta) / 4, and the design turns it
# into the bound the estimate must meet in the window. A loose distance bound b beside a
# tight B asks for |x~| of a few centimetres, which the sampled observer cannot hold under
# the disturbance; such a conjunct is not drawn when the bound would be below this [m].
ESTIMATE_FLOOR = 0.3


@dataclass(frozen=True)
class GeneratedScenario:
    """A generated scenario: its TOML text and the configuration every task holds at.

    Attributes
    ----------
    name : str
        The scenario's name (``[scenario] name``).
    command : str
        The ``swarm scenario`` command line that reproduces it.
    text : str
        The TOML text; ``scenario.loads(text)`` accepts it.
    witness : dict[int, tuple[float, float]]
        p*_i per agent: at this configuration every predicate P of every task has
        ``P > B / 2``, with B the least bound of the task's goal and distance conjuncts.
    """

    name: str
    command: str
    text: str
    witness: dict[int, tuple[float, float]]


@dataclass(frozen=True)
class _Robot:
    id: int
    x0: tuple[float, float, float]
    R: float
    L: float


@dataclass(frozen=True)
class _Task:
    agent: int
    temporal: str          # "G[4, 5]", "F[1, 2]", "F[1, 2] G[0, 1]"
    end: float             # latest time its window can reach: b for G and F, b + d for F G
    predicates: tuple[str, ...]


# --- public entry points --------------------------------------------------------------

def random_scenario(agents: int, k: int = 3, seed: int = 0, tasks: str = "mix") -> str:
    """A random swarm of omnidirectional robots, as TOML text.

    Parameters
    ----------
    agents : int
        Number of robots, >= 2.
    k : int
        Hops of the observer, >= 2 (Corollary 1 never needs less); every task pair
        lies within k hops.
    seed : int
        Seed of the draw, >= 0; also written as the scenario's disturbance seed.
    tasks : {"mix", "paper", "goals"}
        "mix": goal regions, distance bounds (<=), occasional avoidance (>=) and
        linear predicates, conjunctions of 1-3, under G, F and F G with windows from
        1 s on. "paper": G[4,5] over goal regions and distance bounds, as the case
        study. "goals": one goal region per task, under G, F and F G.

    Returns
    -------
    str
        TOML text that ``scenario.loads`` accepts.

    Raises
    ------
    ScenarioError
        For agents < 2, k < 2, seed < 0 or an unknown ``tasks``.
    """
    return generate("random", agents, k, seed, tasks).text


def grid_scenario(agents: int, k: int = 3, seed: int = 0) -> str:
    """Robots on a square grid, linked to their grid neighbours, as TOML text.

    A few robots get goal regions; every other robot keeps a distance bound to a
    neighbour one step closer to a goal-seeking robot (so the task graph is
    acyclic and every task pair is a link). All tasks are G[4,5].

    Parameters and errors as :func:`random_scenario` (without ``tasks``).
    """
    return generate("grid", agents, k, seed).text


def ring_scenario(agents: int, k: int = 3, seed: int = 0) -> str:
    """Robots on a circle, each linked to the next, as TOML text; tasks as :func:`grid_scenario`."""
    return generate("ring", agents, k, seed).text


def line_scenario(agents: int, k: int = 3, seed: int = 0) -> str:
    """Robots on a line, each linked to the next, as TOML text; tasks as :func:`grid_scenario`."""
    return generate("line", agents, k, seed).text


def generate(layout: str, agents: int, k: int = 3, seed: int = 0,
             tasks: str = "mix") -> GeneratedScenario:
    """Draw one scenario: ``layout`` is "random", "grid", "ring" or "line".

    ``tasks`` applies to "random" only (the regular layouts have their own tasks).
    The same arguments give the same text. See :func:`random_scenario` for the
    parameters and errors.

    Returns
    -------
    GeneratedScenario
    """
    _check_arguments(layout, agents, k, seed, tasks)
    rng = np.random.default_rng(seed)
    if layout == "random":
        command = (f"swarm scenario random --agents {agents} --k {k} --seed {seed} "
                   f"--tasks {tasks}")
        name = f"random-{agents}-{tasks}-seed{seed}"
        return _random_swarm(rng, agents, k, seed, tasks, name, command)
    command = f"swarm scenario {layout} --agents {agents} --k {k} --seed {seed}"
    name = f"{layout}-{agents}-seed{seed}"
    return _regular_swarm(rng, layout, agents, k, seed, name, command)


def _check_arguments(layout, agents, k, seed, tasks) -> None:
    if layout not in LAYOUTS:
        raise ScenarioError(f"unknown layout {layout!r}; expected one of {', '.join(LAYOUTS)}",
                            "layout")
    for name, value in (("agents", agents), ("k", k), ("seed", seed)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
            raise ScenarioError(f"expected an integer, got {value!r}", name)
    if agents < 2:
        raise ScenarioError(f"a swarm needs at least 2 robots, got {agents}", "agents")
    if k < 2:
        raise ScenarioError(f"expected k >= 2 (Corollary 1 needs k >= 2: the smallest k with "
                            f"a k-hop set), got {k}", "k")
    if seed < 0:
        raise ScenarioError(f"expected a seed >= 0, got {seed}", "seed")
    if tasks not in TASK_KINDS:
        raise ScenarioError(f"unknown task kind {tasks!r}; expected one of "
                            f"{', '.join(TASK_KINDS)}", "tasks")


# --- random swarms ----------------------------------------------------------------------

def _random_swarm(rng, n, k, seed, kind, name, command) -> GeneratedScenario:
    spacing = float(rng.uniform(*GRID_SPACING))
    positions = _jittered_grid(rng, n, spacing)
    robots = _robots(rng, positions)
    ids = [r.id for r in robots]
    edges = _sparse_links(rng, positions, spacing)
    comm = graphs.communication_graph(ids, edges)
    hops = dict(nx.all_pairs_shortest_path_length(comm, cutoff=k))

    # Task edges i -> j only from later to earlier in one random topological order.
    rank = dict(zip(ids, (int(r) for r in rng.permutation(n))))
    owners = [i for i in ids if rng.random() < TASK_SHARE]
    if not owners:
        owners = [ids[int(rng.integers(n))]]
    partners = {i: [j for j in sorted(hops[i]) if j != i and rank[j] < rank[i]] for i in ids}
    if kind == "goals":
        seekers = set(owners)
    else:
        seekers = {i for i in owners if not partners[i] or rng.random() < 0.4}
    witness = _random_witness(rng, positions, ids, seekers)

    task_edges: list[tuple[int, int]] = []
    tasks = []
    for i in owners:
        temporal, end = _paper_temporal() if kind == "paper" else _random_temporal(rng)
        size = 1 if kind == "goals" else int(rng.choice([1, 2, 3], p=[0.45, 0.35, 0.2]))
        floor = BOUND_FLOOR * math.log(size) / ETA
        bounded: list[tuple[str, float]] = []   # (text, bound) of goal and <= conjuncts
        if i in seekers:
            bounded.append(_goal(rng, i, witness[i], floor))
        plan = []
        for _ in range(size - len(bounded)):
            if kind == "mix" and bounded:
                plan.append(str(rng.choice(["pair", "linear", "avoid"], p=[0.55, 0.35, 0.1])))
            else:
                plan.append("pair")
        unbounded_plan = [p for p in plan if p != "pair"]
        pairs: list[tuple[int, str, float]] = []   # (partner, text, bound)
        for _ in range(plan.count("pair")):
            j = _pick_partner(rng, comm, i, partners[i], {p for p, _, _ in pairs}, task_edges)
            if j is None:
                continue
            pairs.append((j, *_pair_bound(rng, i, j, witness, positions, floor)))
            task_edges.append((i, j))
        loss = math.log(size) / ETA
        while True:
            # Drop the loosest estimated distance bound while it asks too much of its estimate.
            least = min([b for _, b in bounded] + [b for _, _, b in pairs], default=math.inf)
            budget = 0.25 * (least - loss)
            estimated = [(b, j) for j, _, b in pairs if not comm.has_edge(i, j)]
            if not estimated or _estimate_need("upper", max(estimated)[0], budget, 1) \
                    >= ESTIMATE_FLOOR:
                break
            j = max(estimated)[1]
            pairs = [p for p in pairs if p[0] != j]
            task_edges.remove((i, j))
        bounded += [(text, b) for _, text, b in pairs]
        if not bounded:
            # No partner fits: a goal region where the robot will stand.
            bounded.append(_goal(rng, i, witness[i], floor))
        least = min(b for _, b in bounded)
        budget = 0.25 * (least - loss)
        used = {j for j, _, _ in pairs}
        unbounded = []
        for what in unbounded_plan:
            # A partner beyond the links only if the budget leaves its estimate room.
            roomy = _estimate_need("linear" if what == "linear" else "lower",
                                   AVOID_BOUNDS[-1], budget, 1) >= ESTIMATE_FLOOR
            fits = [j for j in partners[i] if roomy or comm.has_edge(i, j)]
            if what == "linear":
                text, j = _linear(rng, i, fits, used, witness, least, comm, task_edges)
            else:
                text, j = _avoidance(rng, i, fits, used, witness, least, comm, task_edges)
            if text is None:
                continue
            if j is not None:
                used.add(j)
                task_edges.append((i, j))
            unbounded.append(text)
        tasks.append(_Task(i, temporal, end, tuple(t for t, _ in bounded) + tuple(unbounded)))

    horizon = max(t.end for t in tasks)
    degree = 2 * len(edges) / n
    notes = [
        f"{n} omnidirectional robots on a jittered {spacing:.2f} m grid; {len(edges)} links "
        f"(mean degree {degree:.2f}),",
        f"a spanning tree of the nearest robots plus short extra links; {len(tasks)} tasks "
        f"({kind}).",
    ]
    description = (f"Random swarm: {n} omni robots, {len(edges)} links, {len(tasks)} "
                   f"{kind} tasks, k = {k}")
    text = toml_text(name, description, command, notes, k, seed, horizon, robots, edges, tasks)
    return GeneratedScenario(name, command, text, witness)


def _jittered_grid(rng, n: int, spacing: float) -> np.ndarray:
    """Positions, shape (n, 2): the first n cells of a square grid, row by row, jittered."""
    cols = math.ceil(math.sqrt(n))
    rows = math.ceil(n / cols)
    cells = np.array([(c, r) for r in range(rows) for c in range(cols)][:n], dtype=float)
    cells -= np.array([(cols - 1) / 2, (rows - 1) / 2])
    jitter = rng.uniform(-GRID_JITTER, GRID_JITTER, size=(n, 2))
    return spacing * (cells + jitter)


def _robots(rng, positions: np.ndarray) -> list[_Robot]:
    out = []
    for n, (x, y) in enumerate(positions):
        theta = float(rng.uniform(-math.pi, math.pi))
        out.append(_Robot(n + 1, (round(float(x), 3), round(float(y), 3), round(theta, 2)),
                          round(float(rng.uniform(*WHEEL_RADIUS)), 3),
                          round(float(rng.uniform(*BODY_RADIUS)), 3)))
    return out


def _sparse_links(rng, positions: np.ndarray, spacing: float) -> list[tuple[int, int]]:
    """The Euclidean minimum spanning tree (Prim) plus a few short extra links."""
    n = len(positions)
    dist = np.linalg.norm(positions[:, None, :] - positions[None, :, :], axis=-1)
    inside = np.zeros(n, dtype=bool)
    inside[0] = True
    best = dist[0].copy()
    parent = np.zeros(n, dtype=int)
    edges = set()
    for _ in range(n - 1):
        candidates = np.where(inside, np.inf, best)
        j = int(np.argmin(candidates))
        edges.add((min(j, parent[j]), max(j, parent[j])))
        inside[j] = True
        closer = dist[j] < best
        best = np.where(closer, dist[j], best)
        parent = np.where(closer, j, parent)
    short = [(a, b) for a in range(n) for b in range(a + 1, n)
             if dist[a, b] <= LINK_REACH * spacing and (a, b) not in edges]
    extra = min(len(short), int(round(n * rng.uniform(*EXTRA_LINKS))))
    for m in rng.choice(len(short), size=extra, replace=False) if extra else ():
        edges.add(short[int(m)])
    return sorted((a + 1, b + 1) for a, b in edges)


def _random_witness(rng, positions, ids, seekers) -> dict[int, tuple[float, float]]:
    """p*_i: goal seekers a few metres from the start, the others close to it.

    A seeker's direction is redrawn (a few times) when it would stand within 1 m
    of another robot's p*, so that avoidance tasks have room.
    """
    witness: dict[int, tuple[float, float]] = {}
    for i in ids:
        p0 = positions[i - 1]
        best = None
        for _ in range(8):
            if i in seekers:
                r, a = rng.uniform(*GOAL_DISTANCE), rng.uniform(-math.pi, math.pi)
            else:
                r, a = rng.uniform(0.0, 0.5), rng.uniform(-math.pi, math.pi)
            p = p0 + r * np.array([math.cos(a), math.sin(a)])
            clear = min((float(np.hypot(*(p - np.array(q)))) for q in witness.values()),
                        default=math.inf)
            if best is None or clear > best[0]:
                best = (clear, p)
            if clear >= 1.0:
                break
        assert best is not None  # the loop ran
        witness[i] = (float(best[1][0]), float(best[1][1]))
    return witness


def _random_temporal(rng) -> tuple[str, float]:
    """G, F or F G with a window from 1 s on; returns (text, end of the window)."""
    a = 1.0 + 0.5 * int(rng.integers(0, 10))
    op = str(rng.choice(["G", "F", "FG"], p=[0.45, 0.3, 0.25]))
    if op == "G":
        b = a + float(rng.choice([1.0, 1.5, 2.0, 3.0]))
        return f"G[{number(a)}, {number(b)}]", b
    if op == "F":
        b = a + float(rng.choice([0.5, 1.0, 1.5, 2.0]))
        return f"F[{number(a)}, {number(b)}]", b
    b = a + float(rng.choice([0.5, 1.0, 1.5]))
    c = float(rng.choice([0.0, 0.5, 1.0]))
    d = c + float(rng.choice([1.0, 1.5, 2.0]))
    return f"F[{number(a)}, {number(b)}] G[{number(c)}, {number(d)}]", b + d


def _paper_temporal() -> tuple[str, float]:
    a, b = PAPER_WINDOW
    return f"G[{number(a)}, {number(b)}]", b


def _goal(rng, i: int, p_star, floor: float = 0.0) -> tuple[str, float]:
    """|p_i - c|^2 <= r2 with p* inside, |c - p*|^2 <= GOAL_OFFSET * r2; returns (text, r2)."""
    r2 = round(float(rng.uniform(max(GOAL_RADIUS2[0], floor), GOAL_RADIUS2[1])), 2)
    offset = math.sqrt(rng.uniform(0.0, GOAL_OFFSET) * r2)
    a = rng.uniform(-math.pi, math.pi)
    cx, cy = p_star[0] + offset * math.cos(a), p_star[1] + offset * math.sin(a)
    return f"|p{i} - [{cx:.3f}, {cy:.3f}]|^2 <= {r2:.2f}", r2


def _pair_bound(rng, i, j, witness, positions, floor: float = 0.0) -> tuple[str, float]:
    """|p_i - p_j|^2 <= b with P(p*) >= (1 - u) b, u in PAIR_SLACK; returns (text, b)."""
    final = _squared_distance(witness[i], witness[j])
    start = float(np.sum((positions[i - 1] - positions[j - 1]) ** 2))
    b = max(final / rng.uniform(*PAIR_SLACK), PAIR_FLOOR * start, 1.0, floor)
    b = math.ceil(b * 100) / 100
    return f"|p{i} - p{j}|^2 <= {b:.2f}", b


def _linear(rng, i, candidates, used, witness, least, comm, task_edges):
    """A half-plane on x_i, or on x_i - x_j; it holds at p* with margin > least / 2."""
    margin = 0.5 * least + float(rng.uniform(0.3, 1.5))
    comp = int(rng.integers(2))
    upper = bool(rng.random() < 0.5)
    j = None
    if candidates and rng.random() < 0.5:
        j = _pick_partner(rng, comm, i, candidates, used, task_edges)
    value = witness[i][comp] - (witness[j][comp] if j is not None else 0.0)
    expr = f"x{i}[{comp}]" + (f" - x{j}[{comp}]" if j is not None else "")
    if upper:
        return f"{expr} <= {value + margin:.2f}", j
    return f"{expr} >= {value - margin:.2f}", j


def _avoidance(rng, i, candidates, used, witness, least, comm, task_edges):
    """|p_i - p_j|^2 >= c with a partner far enough apart at p*; (None, None) if none is."""
    c = float(rng.choice(AVOID_BOUNDS))
    room = [j for j in candidates
            if _squared_distance(witness[i], witness[j]) - c > 0.5 * least + 0.3]
    j = _pick_partner(rng, comm, i, room, used, task_edges)
    if j is None:
        return None, None
    return f"|p{i} - p{j}|^2 >= {number(c)}", j


def _pick_partner(rng, comm, i, candidates, used, task_edges) -> int | None:
    """A partner for agent i's task that keeps Assumption 6; neighbours preferred."""
    free = [j for j in candidates if j not in used]
    if not free:
        return None
    near = [j for j in free if comm.has_edge(i, j)]
    far = [j for j in free if not comm.has_edge(i, j)]
    first, second = (near, far) if rng.random() < 0.6 else (far, near)
    for group in (first, second):
        for m in rng.permutation(len(group)):
            j = group[int(m)]
            if _keeps_assumption6(comm, task_edges + [(i, j)]):
                return j
    return None


def _keeps_assumption6(comm, task_edges) -> bool:
    """Every task pair inside one cluster of G_CT is a communication link (Assumption 6)."""
    tasks = graphs.task_graph(comm.nodes, task_edges)
    where = {a: n for n, members in enumerate(graphs.clusters(comm, tasks)) for a in members}
    return all(comm.has_edge(i, j) or where[i] != where[j] for i, j in task_edges)


def _estimate_need(kind: str, bound: float, budget: float, estimated: int) -> float:
    """The bound on each estimate's error that keeps rho^t within ``budget`` [m].

    As the design computes it: ``kind`` "upper" (|v|^2 <= bound), "lower" (>=) or
    "linear" (unit coefficients), ``estimated`` agents read through estimates, each
    position error counted sqrt(2) times its per-component bound for norm predicates.
    """
    if budget <= 0:
        return 0.0
    if kind == "linear":
        return budget / estimated
    r = math.sqrt(bound)
    if kind == "upper":
        need = r - math.sqrt(max(r * r - budget, 0.0))
    else:
        need = -r + math.sqrt(r * r + budget)
    return need / (math.sqrt(2.0) * estimated)


def _squared_distance(p, q) -> float:
    return (p[0] - q[0]) ** 2 + (p[1] - q[1]) ** 2


# --- regular swarms ---------------------------------------------------------------------

def _regular_swarm(rng, layout, n, k, seed, name, command) -> GeneratedScenario:
    s = REGULAR_SPACING
    if layout == "grid":
        cols = math.ceil(math.sqrt(n))
        rows = math.ceil(n / cols)
        cells = [(c, r) for r in range(rows) for c in range(cols)][:n]
        positions = s * (np.array(cells, dtype=float)
                         - np.array([(cols - 1) / 2, (rows - 1) / 2]))
        where = {cell: m + 1 for m, cell in enumerate(cells)}
        edges = sorted({(where[(c, r)], where[(c + dc, r + dr)])
                        for (c, r) in cells for dc, dr in ((1, 0), (0, 1))
                        if (c + dc, r + dr) in where})
        shape = f"a {cols} x {rows} grid"
    elif layout == "ring":
        radius = n * s / (2 * math.pi) if n > 2 else s / 2
        angle = 2 * math.pi * np.arange(n) / n
        positions = radius * np.stack([np.cos(angle), np.sin(angle)], axis=1)
        edges = sorted({(min(m, (m + 1) % n) + 1, max(m, (m + 1) % n) + 1) for m in range(n)})
        shape = f"a circle of radius {radius:.2f} m"
    else:
        positions = s * np.stack([np.arange(n) - (n - 1) / 2, np.zeros(n)], axis=1)
        edges = [(m, m + 1) for m in range(1, n)]
        shape = "a line"
    robots = _robots(rng, positions)
    ids = [r.id for r in robots]
    comm = graphs.communication_graph(ids, edges)

    leaders = sorted(int(v) + 1 for v in rng.choice(n, size=max(1, round(n / 6)), replace=False))
    steps = nx.multi_source_dijkstra_path_length(comm, leaders)  # unit weights: hops to a leader

    move = rng.uniform(*TRANSLATION)
    heading = rng.uniform(-math.pi, math.pi)
    shift = move * np.array([math.cos(heading), math.sin(heading)])
    witness = {}
    for i in ids:
        p = positions[i - 1] + shift + rng.uniform(-0.2, 0.2, size=2)
        witness[i] = (float(p[0]), float(p[1]))

    temporal, horizon = _paper_temporal()
    tasks = []
    for i in ids:
        if i in leaders:
            text, _ = _goal(rng, i, witness[i])
        else:
            closer = [j for j in sorted(comm.neighbors(i)) if steps[j] == steps[i] - 1]
            j = closer[int(rng.integers(len(closer)))]
            text, _ = _pair_bound(rng, i, j, witness, positions)
        tasks.append(_Task(i, temporal, horizon, (text,)))

    notes = [
        f"{n} omnidirectional robots {REGULAR_SPACING:g} m apart on {shape}, linked to their "
        f"neighbours ({len(edges)} links).",
        f"Robots {', '.join(map(str, leaders))} seek goal regions; every other robot keeps a "
        "distance bound to a",
        "neighbour one step closer to one of them. The whole swarm moves "
        f"{move:.1f} m to satisfy them.",
    ]
    description = f"{layout.capitalize()} swarm: {n} omni robots, {len(leaders)} leaders, k = {k}"
    text = toml_text(name, description, command, notes, k, seed, horizon, robots, edges, tasks)
    return GeneratedScenario(name, command, text, witness)
