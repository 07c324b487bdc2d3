"""The tick of a design: the top speed its certificates assume, and the largest lockstep
tick at which the sampled observer keeps its bound (the design lowers the scenario's tick
to it). Both are set once the funnels and bounds are designed (``design.design``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from fractions import Fraction
from typing import TYPE_CHECKING

import numpy as np

from .. import kernels
from ..laws import observer_slope
from ..scenarios.scenario import MAX_TICKS

from .. import records
from ..records import Exponential

if TYPE_CHECKING:
    from ..records import Design


START_SPEED_MARGIN = 1.25  # the assumed top speed is at least this times the speed at t = 0


def start_speed(d: Design) -> tuple[int, float] | tuple[()]:
    """The fastest robot of the closed loop at t = 0, and its speed |p_i'(0)|.

    The designed law at x(0) and the initial estimates, with the coupling and the
    disturbance at t = 0 (``sim.ContinuousLoop``, the same terms as the runtime's).
    The tick certificate and Step C's reach assume a top speed; the funnels ask for the
    most travel at the start (they contract exponentially from t = 0), and a chain of
    pair tasks adds its members' terms, so a swarm can start far faster than
    ``DesignSpec.speed``. Measured: on ``swarm scenario grid --agents 64 --seed 1``,
    6.2 m/s at t = 0 and a peak of 6.37 m/s at 0.16 s, against 3.5 m/s assumed; its
    observer bound broke (|xi|/rho 1.02) at the 10 ms tick certified for 3.5 m/s. The
    certificates therefore assume max(DesignSpec.speed, START_SPEED_MARGIN * that speed).
    That the loop never goes faster later is not proved; the run reports its top speed
    against the assumed one.
    """
    from ..sim import ContinuousLoop
    if any((i, m) not in d.bounds for i, t in d.tasks.items() for m in t.estimated) or \
            any(i not in t.known for i, t in d.tasks.items()):
        return ()  # outside Theorem 2 (an unestimated agent, or no owner): refused anyway
    loop = ContinuousLoop(d)
    X0 = np.zeros((loop.N, loop.n))
    for r, a in enumerate(d.scenario.agents):
        X0[r, : a.n] = a.x0
    E0 = np.zeros((len(loop.pairs), loop.n))
    for r, p in enumerate(loop.pairs):
        E0[r, : len(d.initial_estimates[p])] = d.initial_estimates[p]
    rates = loop.rhs(0.0, np.concatenate([X0.ravel(), E0.ravel()]))[: loop.N * loop.n]
    speeds = np.linalg.norm(rates.reshape(loop.N, loop.n)[:, :2], axis=1)
    w = d.scenario.disturbance
    if w.kind != "sines":  # known by its bound only: the fastest w(0) within it
        speeds = _speeds_at_worst_disturbance(d, np.concatenate([X0.ravel(), E0.ravel()]))
    fastest = int(np.argmax(speeds))
    return loop.model.ids[fastest], float(speeds[fastest])


def _speeds_at_worst_disturbance(d: Design, y0: np.ndarray) -> np.ndarray:
    """|p_i'(0)| with |w_ic(0)| = amplitude along each component of the rest of the rates,
    for a disturbance whose shape the design does not know (``DisturbanceSpec.kind``): the
    design is then one for every disturbance of that bound, and the same for all of them."""
    from dataclasses import replace

    from ..scenarios.scenario import DisturbanceSpec
    from ..sim import ContinuousLoop
    calm = replace(d, scenario=d.scenario.replace(disturbance=DisturbanceSpec(amplitude=0.0)))
    loop = ContinuousLoop(calm)
    rates = loop.rhs(0.0, y0)[: loop.N * loop.n].reshape(loop.N, loop.n)[:, :2]
    return np.linalg.norm(np.abs(rates) + d.scenario.disturbance.amplitude, axis=1)


def speed_reason(d: Design) -> str:
    """Why the certificates assume ``d.speed``, when it is not the scenario's."""
    if d.scenario.u_max is not None and d.speed == input_speed(d):
        return (f" (derived from u_max = {d.scenario.u_max:g}: the saturated law, the "
                f"disturbance and the coupling)")
    if not d.start_speed or d.speed <= d.scenario.design.speed:
        return ""
    robot, v0 = d.start_speed
    return (f" ({START_SPEED_MARGIN:g} x robot {robot}'s {v0:.3g} m/s at t = 0, above "
            f"[design] speed {d.scenario.design.speed:g})")


def input_speed(d: Design) -> float:
    """A proven bound on every robot's |p'| when the input is saturated at ``u_max``.

    |p_i'| <= |g_i,p| |u_i| + |w_i,p| + |f_i| (eq. (3) with the case study's coupling):
    the saturated law keeps |u_i| <= u_max (``laws.control_input``); the position rows of
    g_i have largest singular value R sqrt(2/3) for the omni robot (g g^T's position block
    is (2 R^2 / 3) I) and 1 for an integrator; |w_i,p| <= sqrt(2) amplitude (Assumption
    1 (iii), per component); the coupling adds at most |k| per other robot.
    """
    s = d.scenario
    if s.u_max is None:
        return math.inf
    gains = [math.sqrt(2.0 / 3.0) * a.R if a.model == "omni" else 1.0 for a in s.agents]
    return max(gains) * s.u_max + max(records.free_speed(d, a.id) for a in s.agents)


# --- the tick certificate of the sampled observer --------------------------------------

LEVEL_CAP = 1.0 - 1e-6  # the certified level: |xi| / rho below this at every tick
SEARCH_TICKS = 200_000  # the least tick searched is horizon / this (refused below it)


@dataclass(frozen=True)
class ObserverRows:
    """Every component of every estimate, as the rows ``kernels.observer.observer_levels`` walks.

    Row q is component ``component[q]`` of the estimate of ``target[q]`` by
    ``estimator[q]``: its rho(t) (``v0``, ``vinf``, ``lam``) and delta(t) (``dv0``,
    ``dvinf``, ``dlam``), M_jj (``degree``), the weight h of the relayed true state (the
    row sum of M_i), the rows of its peers (the same component of the other estimators
    of the target that it hears), its row of |M_i^-1| (``inv_*``, over the same rows),
    the bound on the target's rate in that component (``speed``), its level at t = 0
    (``a0``), and whether a task reads it (``read``: the robot's law uses it between the
    ticks, ramped, so eq. (12) is checked there too).
    """

    estimator: np.ndarray
    target: np.ndarray
    component: np.ndarray
    v0: np.ndarray
    vinf: np.ndarray
    lam: np.ndarray
    degree: np.ndarray
    slope: np.ndarray         # the implicit slope of the step (laws.observer_slope)
    h: np.ndarray
    peer_ptr: np.ndarray
    peer_idx: np.ndarray
    speed: np.ndarray
    a0: np.ndarray
    dv0: np.ndarray
    dvinf: np.ndarray
    dlam: np.ndarray
    inv_ptr: np.ndarray
    inv_idx: np.ndarray
    inv_abs: np.ndarray
    read: np.ndarray          # bool: a task reads this estimate (checked between ticks)


def component_speeds(d: Design, target: int, driven: set[int]) -> np.ndarray:
    """Bounds on |x_target,c'| per state component c.

    Positions (and every component of an integrator): ``records.speed_bound``, the
    assumed speed for a robot a law drives (a premise the run checks), the proven drift
    bound for one no law moves. An omni robot's heading: the disturbance amplitude, since
    the law never turns it (g g^T is block diagonal, and every task reads positions).
    """
    a = d.scenario.agent(target)
    v = np.full(a.n, records.speed_bound(d, target, driven))
    if a.model == "omni":
        v[2] = d.scenario.disturbance.amplitude
    return v


def observer_rows(d: Design) -> ObserverRows:
    """The rows of the certificate: every component of every estimate of ``d``, each
    target stepped with the slope the design chose for it (``d.observer_slopes``)."""
    return group_rows([replace(g, slope=d.observer_slopes.get(g.target, 0.0))
                       for g in estimator_groups(d)])


def estimator_groups(d: Design) -> list[EstimatorGroup]:
    """Every target's estimators as an ``EstimatorGroup``, stepped with their own M_jj.

    A row starts at the level ``init_fraction`` (the design draws |xi(0)| within it), or
    at the drawn initial estimates' own level if that is higher.
    """
    driven = records.driven_agents(d)
    fraction = d.scenario.design.init_fraction
    groups = []
    for target, mats in d.matrices.items():
        if not mats.order:
            continue
        x0 = np.asarray(d.scenario.agent(target).x0, dtype=float)
        bounds = [d.bounds[(j, target)] for j in mats.order]
        a0 = np.full((len(mats.order), x0.size), fraction)
        if all((j, target) in d.initial_estimates for j in mats.order):
            # xi(0) = M_i x~(0) (eq. (11)) of the initial estimates the design drew.
            xi0 = mats.M @ np.array([d.initial_estimates[(j, target)] - x0 for j in mats.order])
            a0 = np.maximum(a0, np.abs(xi0) / np.array([b.rho.v0 for b in bounds])[:, None])
        groups.append(EstimatorGroup(target, mats.order, mats.M, tuple(b.rho for b in bounds),
                                     tuple(b.delta for b in bounds),
                                     component_speeds(d, target, driven), a0,
                                     tuple(bool(b.used_by) for b in bounds)))
    return groups


def certificate_horizon(d: Design) -> float:
    """The time the tick certificate covers: the run's horizon, or the end of the latest
    task window if that is later. A run cut short (``--horizon``) keeps the tick of the
    whole scenario's tasks, so its ticks are those of the full run, up to the grid."""
    return max([d.scenario.horizon] + [t.window[1] for t in d.tasks.values()])


def observer_slopes(d: Design) -> dict[int, float]:
    """Per target, the implicit slope of its estimators' step that certifies the larger
    tick: each its own M_jj, or the common ``laws.observer_slope`` (near the funnel's edge
    the common slope holds where the own one breaks; in a steady drift it lags more).

    The targets' groups are independent in the box bound (a row's peers estimate the same
    target), so the choice is made per target, and the certified tick is the least of
    the targets' ticks at their choices. Only a common slope is recorded.
    """
    return slopes_and_ticks(d)[0]


def slopes_and_ticks(d: Design) -> tuple[dict[int, float], dict[int, float]]:
    """``observer_slopes``, and per target a tick at which its bound was seen to hold at
    the slope chosen (what ``largest_observer_tick`` then need not walk again)."""
    horizon = certificate_horizon(d)
    slopes, held = {}, {}
    # Targets whose estimators have the same numbers (a grid's interior robots) have the
    # same bound: searched once. The key is every array the walk reads.
    searched: dict[tuple, float] = {}
    checked: dict[tuple, bool] = {}
    for g in estimator_groups(d):
        common = observer_slope(g.M)
        if common <= float(np.min(np.diag(g.M))):
            continue  # every row has that degree: the two are one
        # The common slope's tick first (near the edge the own slope's is far smaller, and
        # its walk far longer): the own slope is kept only if it holds at a longer tick.
        rows = group_rows([replace(g, slope=common)])
        key = _walk_key(rows)
        if key not in searched:
            searched[key] = largest_tick(rows, horizon)[0]
        shared = searched[key]
        longer = shared * 1.002 if shared > 0 else horizon / SEARCH_TICKS
        own = group_rows([g])
        if (own_key := (_walk_key(own), longer)) not in checked:
            checked[own_key] = observer_levels(own, longer, horizon, stop=LEVEL_CAP).holds
        if not checked[own_key]:
            slopes[g.target] = common
            if shared > 0:
                held[g.target] = shared
        else:
            held[g.target] = longer
    return slopes, held


@dataclass(frozen=True)
class EstimatorGroup:
    """The estimators of one target: M_i (eq. (9)) over ``order``, each one's rho and
    delta, the bound on the target's rate per component, and the levels at t = 0
    (shape (len(order), n))."""

    target: int
    order: tuple[int, ...]
    M: np.ndarray
    rho: tuple[Exponential, ...]
    delta: tuple[Exponential, ...]
    speeds: np.ndarray
    a0: np.ndarray
    read: tuple[bool, ...] = ()
    slope: float = 0.0        # the common implicit slope (0: each row its own M_jj)


def group_rows(groups: list[EstimatorGroup]) -> ObserverRows:
    """``ObserverRows`` of estimator groups: one row per estimator and state component."""
    cols: dict[str, list] = {k: [] for k in (
        "estimator", "target", "component", "v0", "vinf", "lam", "degree", "slope", "h", "speed",
        "a0", "dv0", "dvinf", "dlam", "read")}
    peers: list[list[int]] = []
    inverse: list[list[tuple[int, float]]] = []
    for grp in groups:
        M, m, n = grp.M, len(grp.order), grp.speeds.size
        M_inv = np.abs(np.linalg.inv(M))
        base = len(cols["estimator"])
        for r, j in enumerate(grp.order):
            rho, delta = grp.rho[r], grp.delta[r]
            for c in range(n):
                values = (j, grp.target, c, rho.v0, rho.vinf, rho.l, M[r, r],
                          max(grp.slope, M[r, r]), M[r].sum(), grp.speeds[c], grp.a0[r, c],
                          delta.v0, delta.vinf, delta.l, grp.read[r] if grp.read else True)
                for key, value in zip(cols, values):  # M 1 = H 1 (L 1 = 0): h is a row sum
                    cols[key].append(value)
                peers.append([base + s * n + c for s in range(m) if s != r and M[r, s] != 0.0])
                inverse.append([(base + s * n + c, float(M_inv[r, s])) for s in range(m)])

    def csr(lists):
        ptr = np.zeros(len(lists) + 1, np.int64)
        ptr[1:] = np.cumsum([len(p) for p in lists])
        return ptr

    ints = ("estimator", "target", "component")
    arrays = {k: np.array(v, np.int64 if k in ints else bool if k == "read" else float)
              for k, v in cols.items()}
    return ObserverRows(peer_ptr=csr(peers), peer_idx=np.array([q for p in peers for q in p],
                                                               np.int64),
                        inv_ptr=csr(inverse),
                        inv_idx=np.array([q for p in inverse for q, _ in p], np.int64),
                        inv_abs=np.array([w for p in inverse for _, w in p], float), **arrays)


@dataclass(frozen=True)
class ObserverLevels:
    """The box bound at one tick length: the largest |xi| / rho it allows at the ticks
    (eq. (13)), and the largest |x~| / delta between them (eq. (12), ramped estimates)."""

    tick: float
    level: float          # max over ticks and rows of the bound on |xi| / rho at a tick
    time: float           # where ``level`` is reached [s]
    row: int              # and in which row (``ObserverRows``)
    between: float        # max over the ticks' intervals of the bound on |x~| / delta
    between_time: float
    between_row: int

    @property
    def holds(self) -> bool:
        return self.level < LEVEL_CAP and self.between < LEVEL_CAP

    @property
    def worst(self) -> float:
        return max(self.level, self.between)


def observer_levels(rows: ObserverRows, tick: float, horizon: float,
                    stop: float = math.inf) -> ObserverLevels:
    """The sampled observer's box bound over [0, horizon] at ``tick`` (docs/tick.md).

    If |xi_q(0)| <= a0_q rho_q(0) for every row, ``kernels.observer.observer_levels`` bounds
    |xi_q(k)| / rho_q(t_k) by a_q(k) at every tick: each step of the bound is the worst
    case of one backward-Euler step of eq. (18) with every estimator's own and peers'
    moves exact and the target's move at most speed * tick. The step is monotone in the
    levels, so the bound holds by induction; ``holds`` says it stays below 1 (eq. (13)),
    and that |x~| stays below delta between the ticks too (eq. (12)). With ``stop``, the
    walk ends at the first tick where a bound passes it (the figures are then partial).
    """
    if rows.a0.size == 0:
        return ObserverLevels(tick, -math.inf, 0.0, -1, -math.inf, 0.0, -1)
    ticks = max(1, math.ceil(horizon / tick - 1e-9))
    out = np.empty(6)
    kernels.observer.observer_levels(rows.v0, rows.vinf, rows.lam, rows.degree, rows.slope,
                            rows.peer_ptr,
                            rows.peer_idx, rows.h, rows.speed, rows.a0.copy(), float(tick),
                            ticks, rows.dv0, rows.dvinf, rows.dlam, rows.inv_ptr,
                            rows.inv_idx, rows.inv_abs, rows.read, float(stop), out)
    return ObserverLevels(tick, float(out[0]), float(out[1]) * tick, int(out[2]),
                          float(out[3]), float(out[4]) * tick, int(out[5]))


_WALKED = ("v0", "vinf", "lam", "degree", "slope", "peer_ptr", "peer_idx", "h", "speed", "a0",
           "dv0", "dvinf", "dlam", "inv_ptr", "inv_idx", "inv_abs", "read")


def _walk_key(rows: ObserverRows) -> tuple[bytes, ...]:
    """The bytes of every array ``observer_levels`` reads: two groups with one key have one
    walk, to the last bit."""
    return tuple(np.ascontiguousarray(getattr(rows, name)).tobytes() for name in _WALKED)


def largest_observer_tick(d: Design, held: dict[int, float] | None = None
                  ) -> tuple[float, tuple | None]:
    """The largest tick at which the sampled observer provably keeps |xi| < rho (eq. (13))
    over ``certificate_horizon``, and (estimator, target, component, time, level) where the
    bound is tightest there (``largest_tick``). ``held``: per target, a tick at which its
    bound is known to hold at its slope (``slopes_and_ticks``): not walked again."""
    groups = [replace(g, slope=d.observer_slopes.get(g.target, 0.0))
              for g in estimator_groups(d)]
    return largest_tick(group_rows(groups), certificate_horizon(d),
                        [group_rows([g]) for g in groups],
                        [(held or {}).get(g.target, 0.0) for g in groups])


def largest_tick(rows: ObserverRows, horizon: float,
                 parts: list[ObserverRows] | None = None,
                 known: list[float] | None = None) -> tuple[float, tuple | None]:
    """The largest tick at which ``observer_levels`` holds over [0, horizon].

    The box bound is not a closed form in the tick; it grows with it (a longer tick lets
    the target move farther between two exchanges), so the largest certified tick is
    found by bisection, to a relative 1e-3, from the steady-drift estimate of
    docs/tick.md. ``design.py`` runs at a tick of the scenario's grid at or below it and
    checks that tick itself (``design.checks.tick_check``).

    ``parts``: the same rows, one ``ObserverRows`` per target's estimators. The bound never
    mixes two targets' rows, so it holds for ``rows`` at a tick exactly when it holds for
    every part, and each part's bound grows with the tick as the whole's does: a part
    that held at a tick holds below it, one that failed fails above it. The search then
    walks only the parts it does not know yet, the last one to fail first; it asks the
    same questions and gets the same answers as with ``rows`` whole, at a fraction of
    the walks (most targets are far from binding, and are walked a few times at most).
    ``known``: per part, a tick it is known to hold at (0: none).
    """
    if rows.a0.size == 0:
        return math.inf, None
    # Steady drift at speed v lags by about rho v / 4 and moves xi by deg v tick (docs/tick.md).
    lag = rows.vinf * rows.speed / 4.0
    guess = float(np.min(np.maximum(1.0 - lag, 0.05) * rows.vinf
                         / (rows.degree * np.maximum(rows.speed, 1e-12))))
    floor = horizon / MAX_TICKS
    guess = max(guess, floor)

    held = list(known or [0.0] * len(parts or ()))  # part -> the longest tick it held at
    failed = [math.inf] * len(parts or ())   # part -> the shortest tick it failed at
    order = list(range(len(parts or ())))    # the last part to fail, first

    def holds(tick: float) -> bool:
        if parts is None:
            return observer_levels(rows, tick, horizon, stop=LEVEL_CAP).holds
        for n in order:
            if tick <= held[n]:
                continue
            if tick >= failed[n] or not observer_levels(parts[n], tick, horizon,
                                                        stop=LEVEL_CAP).holds:
                failed[n] = min(failed[n], tick)
                order.remove(n)
                order.insert(0, n)
                return False
            held[n] = tick
        return True

    if float(rows.a0.max()) >= LEVEL_CAP:  # a start at the edge: no tick keeps it inside
        return 0.0, _binding(rows, observer_levels(rows, guess, guess))
    # A tick below horizon / SEARCH_TICKS is not searched: the walk's cost is in its ticks.
    floor = max(floor, horizon / SEARCH_TICKS)
    lo, hi = guess, guess
    if holds(guess):
        while hi < horizon and holds(hi * 2.0):
            hi *= 2.0
        lo, hi = hi, hi * 2.0
    else:
        while lo > floor and not holds(lo / 2.0):
            lo /= 2.0
        lo, hi = lo / 2.0, lo
        if not holds(lo):  # where the bound first fails, at the least tick searched
            return 0.0, _binding(rows, observer_levels(rows, lo, horizon, stop=LEVEL_CAP))
    while hi - lo > 1e-3 * lo:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if holds(mid) else (lo, mid)
    return lo, _binding(rows, observer_levels(rows, lo, horizon))


def _binding(rows: ObserverRows, levels: ObserverLevels) -> tuple | None:
    """(estimator, target, component, time, level) of the tightest row."""
    if levels.row < 0:
        return None
    q = levels.row
    return (int(rows.estimator[q]), int(rows.target[q]), int(rows.component[q]),
            levels.time, levels.level)


def times_of_record(d: Design) -> list[float]:
    """The times a run must sample exactly: the horizon, every task window's ends (a
    narrowed window can be a single instant) and every fault's start and end."""
    s = d.scenario
    times = [s.horizon]
    for task in d.tasks.values():
        times += list(task.window)
    for f in s.faults:
        times += [f.start, f.start + f.duration]
    return times


def certified_timing(tick: float, substep: float, certified: float, times: list[float],
                     horizon: float) -> tuple[float, float]:
    """The scenario's tick if certified, else the largest certified tick that puts every
    time of ``times`` (``times_of_record``) up to the horizon on a tick; the substep is
    kept, as the largest step of at most the written one that divides the chosen tick (the
    world's integration error is set by the step, not by how many steps make a tick).

    The times on the scenario's tick grid, in ticks, have a greatest common divisor G:
    every tick g / n with g = G * tick samples them all, and the largest certified one
    is taken. A tick nearer the certificate is fewer ticks per simulated second, so
    faster than real time at the same cost per tick: the case study asks 10 ms, its
    times (windows [4, 5], the 5 s horizon) are whole seconds, it certifies 1/140 s and
    runs 140 ticks a second, where the earlier rule (tick / n for a few n) ran 200.

    No tick below horizon / MAX_TICKS is chosen, and a certificate that is not a
    positive number (a hand-set rho of 0) lowers nothing: the tick check then refuses
    the design, naming the certified tick.
    """
    if tick <= certified or not (math.isfinite(certified) and certified > 0):
        return tick, substep
    # Times up to the horizon that lie on the scenario's grid, in its ticks (the verdict
    # finds a window's instant within 1e-9 s, so that is the grid's tolerance too).
    counts = [c for x in times if 0 < x <= horizon + 1e-9
              if (c := round(x / tick)) > 0 and abs(x - c * tick) <= 1e-9]
    # In exact arithmetic, from the tick as written (0.01 is 1/100, not its binary
    # value) times G / n, rounded once: grids of one ratio give one tick to the bit,
    # 1 s / 140 and 0.05 s / 7 alike, so adding a fault on the grid changes nothing.
    grid = Fraction(tick).limit_denominator(10**9) * (math.gcd(*counts) if counts else 1)
    n = max(1, math.floor(float(grid) / certified))
    while float(grid / n) > certified:
        n += 1
    n = min(n, max(1, math.floor(float(grid) * MAX_TICKS / horizon)))
    chosen = float(grid / n)
    return chosen, chosen / max(1, math.ceil(chosen / substep - 1e-9))
