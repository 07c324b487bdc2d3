"""The tick of a design: the top speed its certificates assume, and the largest lockstep
tick at which the sampled observer keeps its bound (the design lowers the scenario's tick
to it). Both are set once the funnels and bounds are designed (``design.design``).
"""

from __future__ import annotations

import math
from fractions import Fraction
from typing import TYPE_CHECKING

import numpy as np

from . import feasibility
from . import graph as graphs
from .scenario import MAX_TICKS

if TYPE_CHECKING:
    from .design_records import Design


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
    from .sim import ContinuousLoop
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

    from .scenario import DisturbanceSpec
    from .sim import ContinuousLoop
    calm = replace(d, scenario=d.scenario.replace(disturbance=DisturbanceSpec(amplitude=0.0)))
    loop = ContinuousLoop(calm)
    rates = loop.rhs(0.0, y0)[: loop.N * loop.n].reshape(loop.N, loop.n)[:, :2]
    return np.linalg.norm(np.abs(rates) + d.scenario.disturbance.amplitude, axis=1)


FLOOR = 1.0        # rho >= FLOOR * degree * speed * tick keeps the sampled observer inside


def speed_reason(d: Design) -> str:
    """Why the certificates assume ``d.speed``, when it is not the scenario's."""
    if not d.start_speed or d.speed <= d.scenario.design.speed:
        return ""
    robot, v0 = d.start_speed
    return (f" ({START_SPEED_MARGIN:g} x robot {robot}'s {v0:.3g} m/s at t = 0, above "
            f"[design] speed {d.scenario.design.speed:g})")


def observer_tick(d: Design) -> tuple[float, tuple | None]:
    """The largest tick at which the sampled observer keeps |xi| < rho (eq. (13)), and
    the (estimator, target, rho_low, deg, speed) that sets it.

    ``laws.observer_step`` keeps e inside (-1, 1) with the neighbours held over the
    tick; by the next tick the relayed state x_i and each peer's estimate of it have
    moved by up to ``speed * tick`` per component, so xi_i^j (eq. (10)) moves by up to
    deg_j * speed * tick with deg_j = |peers| + h (the row of M_i). The step absorbs
    that when rho(t) >= FLOOR * deg_j * speed * tick for all t, i.e. at rho(inf).
    FLOOR = 1 is the edge (a steady lag of e ~ 1); the margin is in the speed, a bound
    on the target's speed (``feasibility.speed_bound``: the assumed ``DesignSpec.speed``
    for a driven robot, which the run checks, typical peaks being 1.5-3 m/s; the sound
    drift bound for a robot no law moves). Measured:
    a generated scenario whose observer bound broke at 10 ms had rho(t) = 0.024 where
    deg * speed * tick = 2 * 1.42 m/s * 10 ms = 0.028.
    """
    s = d.scenario
    comm = s.comm_graph()
    driven = feasibility.driven_agents(d)
    best, binding = math.inf, None
    for target, mats in d.matrices.items():
        speed = feasibility.speed_bound(d, target, driven)
        for j in mats.order:
            peers, h = graphs.disagreement_sources(comm, target, j, d.k, s.relay)
            degree = len(peers) + h
            rho_low = min(d.bounds[(j, target)].rho.vinf, d.bounds[(j, target)].rho.v0)
            tick = rho_low / (FLOOR * degree * speed)
            if tick < best:
                best, binding = tick, (j, target, rho_low, degree, speed)
    return best, binding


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
    time of ``times`` (``times_of_record``) up to the horizon on a tick; the substep keeps
    its count per tick (at least one).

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
    per_tick = max(1, int(round(tick / substep)))
    if tick <= certified or not (math.isfinite(certified) and certified > 0):
        return tick, tick / per_tick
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
    return chosen, chosen / per_tick
