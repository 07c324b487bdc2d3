"""A search for the disturbance and the initial errors that bring a design closest to failing.

Theorem 2 holds for every disturbance with |w_ic| <= amplitude (Assumption 1 (iii)) and
every initial estimate with |xi(0)| < rho(0) (Assumption 10). ``falsify`` looks for the
ones that come nearest to breaking what it promises: a task's funnel (e in (-1, 0)), its
robustness in its window, |xi| < rho (eq. (13)) and |x~| < delta (eq. (12)).

What is searched:

- the initial errors: the scenario's own, and xi(0) at 0.99 rho(0) in the worst
  direction (``[design] init_direction = "worst"``). A design is made from its initial
  estimates (rho_max and the funnels' start), so each initial condition is a design of
  its own, made once;
- the disturbance: with each of those designs, the two adversaries of ``DisturbanceSpec``
  ("adversarial", "adversarial-observer"), then piecewise-constant disturbances, SEGMENTS
  segments per robot and component at +-amplitude (random), then a local search from the
  best one found (a few values changed at a time, the change kept when it lowers the
  margin). A design reads a disturbance other than sines by its bound only
  (``design.tick.start_speed``), so one design serves every candidate.

Why not an off-the-shelf falsifier (psy-taliro): its optimisers take a box of reals and a
robustness to minimise; here the objective is one lockstep run of the whole loop, about a
second, and the worst bounded disturbances are bang-bang (each value at a vertex of the
box), where a random and a coordinate search over signs spend every run on a vertex. The
search is a pure function of the design, the budget and the seed.

Each candidate is one reference lockstep run (``sim.run_lockstep``), and the worst found is
a scenario (``worst_scenario``) that ``swarm sim`` runs to the same margins.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field

import numpy as np

from . import sim
from .records import Design
from .scenarios.scenario import DisturbanceSpec, PiecewiseValues, Scenario
from .verdict import RunStatus

__all__ = ["Margins", "Trial", "Search", "margins", "falsify", "worst_scenario", "SEGMENTS",
           "WORST_FRACTION"]

SEGMENTS = 10          # of a piecewise candidate, over the horizon
WORST_FRACTION = 0.99  # |xi(0)| / rho(0) of the worst-direction initial errors
ADVERSARIES = ("adversarial", "adversarial-observer")


@dataclass(frozen=True)
class Margins:
    """The least margins of one run, each with where it was reached.

    ``task_e``: the least distance of a task's normalized error e to its funnel's edges
    (e must stay in (-1, 0)), over the ticks and the onboard law's substeps; ``robustness``:
    the least true robustness of a task in its window, and ``robustness_share`` that over
    the task's rho_max; ``xi_over_rho`` and ``error_over_delta``: the largest |xi|/rho and
    |x~|/delta of any estimate and component. ``violated``: the run did not hold (the
    verdict's ``ok``: a task failed, a bound or funnel broke, or the loop blew up).
    """

    task_e: float
    task_e_at: str
    robustness: float
    robustness_share: float
    robustness_at: str
    xi_over_rho: float
    xi_at: str
    error_over_delta: float
    error_at: str
    violated: bool
    status: RunStatus = RunStatus.HORIZON
    message: str = ""

    @property
    def score(self) -> float:
        """The one number the search lowers: the least of the four margins, each scaled so
        that 0 is its edge (below 0: broken); a run that blew up scores -1."""
        if self.status != RunStatus.HORIZON:
            return -1.0
        return min(2.0 * self.task_e, self.robustness_share, 1.0 - self.xi_over_rho,
                   1.0 - self.error_over_delta)

    def to_json(self) -> dict:
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)} \
            | {"score": self.score}


def margins(result: sim.RunResult, design: Design) -> Margins:
    """The least margins of ``result`` (a run of ``design``)."""
    v = sim.verdict(result, design)
    times = result.times
    # task e: ticks (the owner's view) and the onboard law's extremes per instance
    e_at, e_least = "", math.inf
    e = result.e_task
    if e.size and not np.all(np.isnan(e)):
        edge = np.minimum(1.0 + e, -e)
        k, c = np.unravel_index(np.nanargmin(edge), edge.shape)
        e_least, e_at = float(edge[k, c]), f"phi_{result.task_agents[c]} at t={times[k]:.4f} s"
    if result.fine_e_min.size:
        from .physics import Plant
        owners = [inst.task.agent for inst in Plant(design).bank.instances]
        onboard = np.minimum(1.0 + result.fine_e_min, -result.fine_e_max)
        q = int(np.argmin(onboard))
        if onboard[q] < e_least:
            e_least, e_at = float(onboard[q]), f"phi_{owners[q]}, onboard between ticks"
    # robustness in the window
    r_least, r_share, r_at = math.inf, math.inf, ""
    for col, t in enumerate(v.tasks):
        if t.least_robustness is None:
            continue
        share = t.least_robustness / max(abs(design.tasks[t.agent].rho_max), 1e-12)
        if share < r_share:
            a0, b0 = t.window
            mask = (times >= a0 - 1e-9) & (times <= b0 + 1e-9)
            tick = int(np.argmin(np.where(mask, result.rho_true[:, col], np.inf)))
            r_least, r_share = t.least_robustness, share
            r_at = f"phi_{t.agent} (least at a tick: t={times[tick]:.4f} s)"
    every = list(range(len(result.pairs)))  # the verdict bounds every estimate, used or not
    with np.errstate(invalid="ignore", divide="ignore"):
        xi, xi_at = _largest(np.abs(result.xi) / result.rho[:, :, None], every, result)
        err, err_at = _largest(np.abs(result.x_tilde) / result.delta[:, :, None], every,
                               result)
    return Margins(e_least, e_at, r_least, r_share, r_at, xi, xi_at, err, err_at,
                   violated=not v.ok, status=result.status, message=result.message)


def _largest(ratio: np.ndarray, used: list[int], result: sim.RunResult) -> tuple[float, str]:
    if not used or not ratio.size:
        return 0.0, ""
    part = ratio[:, used, :]
    with np.errstate(invalid="ignore"):
        k, p, _ = np.unravel_index(np.nanargmax(part), part.shape)
    j, target = result.pairs[used[p]]
    return float(part[k, p].max()), f"estimate of {target} by {j} at t={result.times[k]:.4f} s"


@dataclass(frozen=True)
class Trial:
    """One candidate: the initial condition's name, the disturbance, its margins."""

    initial: str
    disturbance: DisturbanceSpec
    margins: Margins


@dataclass
class Search:
    """What ``falsify`` found: per initial condition its design's standing, every trial's
    margins, the worst trial, and the wall time."""

    designs: dict[str, Design]
    scenarios: dict[str, Scenario]
    trials: list[Trial] = field(default_factory=list)
    wall_time: float = 0.0

    @property
    def worst(self) -> Trial:
        return min(self.trials, key=lambda t: t.margins.score)

    @property
    def violations(self) -> list[Trial]:
        return [t for t in self.trials if t.margins.violated]


def initial_conditions(s: Scenario) -> dict[str, Scenario]:
    """The initial errors searched: the scenario's own, and the worst direction at
    WORST_FRACTION of rho(0) (unless the scenario's are already at least that)."""
    own = f"{s.design.init_direction}, {s.design.init_fraction:g} rho(0)"
    out = {own: s}
    if not (s.design.init_direction == "worst" and s.design.init_fraction >= WORST_FRACTION):
        worst = dataclasses.replace(s.design, init_direction="worst",
                                    init_fraction=WORST_FRACTION)
        out[f"worst, {WORST_FRACTION:g} rho(0)"] = s.replace(design=worst)
    return out


def bound_only(s: Scenario) -> Scenario:
    """``s`` with its disturbance known by its bound only (a kind other than sines): the
    scenario whose design serves every candidate (and the worst case's file)."""
    w = s.disturbance
    kind = w.kind if w.kind != "sines" else "adversarial"
    return s.replace(disturbance=dataclasses.replace(w, kind=kind))


def falsify(s: Scenario, design_for, budget: int, seed: int = 0, progress=None) -> Search:
    """Search ``budget`` runs for the least margins of scenario ``s``'s design.

    Parameters
    ----------
    s : Scenario
        As loaded.
    design_for : callable
        Scenario -> Design (``runtime.design_file.design_for``: from the design cache).
    budget : int
        Runs in all, shared by the initial conditions.
    seed : int
        Of the search's draws.
    progress : callable, optional
        Called with each Trial as it is done.
    """
    started = time.perf_counter()
    conditions = {name: bound_only(c) for name, c in initial_conditions(s).items()}
    designs = {name: design_for(c) for name, c in conditions.items()}
    search = Search(designs, conditions)
    rng = np.random.default_rng([seed, 31337])
    shares = np.diff(np.linspace(0, budget, len(conditions) + 1).round()).astype(int)
    for (name, d), runs in zip(designs.items(), shares):
        base = d.scenario.disturbance
        plan = [dataclasses.replace(base, kind=k, values=(), segments=1) for k in ADVERSARIES]
        n_random = max(0, (runs - len(plan)) // 3)
        for _ in range(n_random):
            plan.append(_random_piecewise(d.scenario, rng))
        for w in plan[:runs]:
            _trial(search, name, d, w, progress)
        for _ in range(max(0, runs - len(plan))):
            best = min((t for t in search.trials if t.initial == name),
                       key=lambda t: t.margins.score)
            start = best.disturbance if best.disturbance.kind == "piecewise" \
                else _random_piecewise(d.scenario, rng)
            _trial(search, name, d, _perturbed(d.scenario, start, rng), progress)
    search.wall_time = time.perf_counter() - started
    return search


def _trial(search: Search, name: str, d: Design, w: DisturbanceSpec, progress) -> None:
    trial = Trial(name, w, _evaluate(d, w))
    search.trials.append(trial)
    if progress:
        progress(trial)


def _evaluate(d: Design, w: DisturbanceSpec) -> Margins:
    trial = dataclasses.replace(d, scenario=d.scenario.replace(disturbance=w))
    return margins(sim.run_lockstep(trial), trial)


def _random_piecewise(s: Scenario, rng) -> DisturbanceSpec:
    """Every value at +-amplitude, signs drawn."""
    a = s.disturbance.amplitude
    values = tuple(PiecewiseValues(agent.id, tuple(
        tuple(float(v) for v in a * rng.choice([-1.0, 1.0], size=agent.n))
        for _ in range(SEGMENTS))) for agent in s.agents)
    return dataclasses.replace(s.disturbance, kind="piecewise", segments=SEGMENTS,
                               values=values)


def _perturbed(s: Scenario, w: DisturbanceSpec, rng) -> DisturbanceSpec:
    """``w`` with one to three values changed: a sign flipped, or (one time in four) a
    value drawn in [-amplitude, amplitude]."""
    a = s.disturbance.amplitude
    table = {entry.agent: [list(row) for row in entry.w] for entry in w.values}
    for _ in range(int(rng.integers(1, 4))):
        agent = s.agents[int(rng.integers(len(s.agents)))]
        rows = table.setdefault(agent.id, [[0.0] * agent.n for _ in range(w.segments)])
        j, c = int(rng.integers(w.segments)), int(rng.integers(agent.n))
        rows[j][c] = float(rng.uniform(-a, a)) if rng.random() < 0.25 else \
            (-rows[j][c] if rows[j][c] != 0.0 else a)
    values = tuple(PiecewiseValues(i, tuple(tuple(row) for row in rows))
                   for i, rows in sorted(table.items()))
    return dataclasses.replace(w, values=values)


def worst_scenario(search: Search) -> Scenario:
    """The worst trial as a scenario: its initial condition's, with its disturbance, named
    and described so. ``swarm sim`` on it designs it as ``falsify`` did (the design reads
    the disturbance's bound only) and runs it to the same margins."""
    worst = search.worst
    s = search.scenarios[worst.initial]
    m = worst.margins
    note = (f"The worst case swarm falsify found for scenario {s.name!r} (initial errors "
            f"{worst.initial}, disturbance {worst.disturbance.kind}): score {m.score:.6g}.")
    return s.replace(name=f"{s.name}-worst", disturbance=worst.disturbance,
                     description=(s.description + "\n" if s.description else "") + note)
