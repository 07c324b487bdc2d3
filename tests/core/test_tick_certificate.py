"""The tick certificate of the sampled observer is a theorem: the box bound of
``design.tick.observer_levels`` dominates every run of the real observer step, and at the
tick it certifies no run leaves |xi| < rho (eq. (13)).

The observer here is the laws' own (``laws.observer_step``, backward Euler of eq. (18)),
every estimator of a target stepping from tick-k data, as in the lockstep runtime. The
counterexamples of the earlier certificate (rho >= deg * speed * tick) are kept: they
break it and not the new one.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import math

import numpy as np
import pytest

from swarm_runtime.core import design as designs
from swarm_runtime.core.design import tick as T
from swarm_runtime.core import laws, sim
from swarm_runtime.core.scenarios import scenario as scenarios
from swarm_runtime.core.records import Exponential

DATA = Path(__file__).resolve().parents[1] / "data"

SPEED = 3.5  # [m/s] the default assumed top speed


def run_group(M, rho: Exponential, tick: float, ticks: int, xi0: np.ndarray,
              velocity, slope: float = 0.0) -> np.ndarray:
    """|xi| / rho at every tick of one target's estimators under the real observer step.

    ``xi0`` has shape (m, n); ``velocity(k)`` is the target's displacement over tick k
    divided by the tick, shape (n,); ``slope`` the common implicit slope (0: each row its
    own M_jj, as ``node.AgentLaws`` steps a target the design keeps so). Returns shape
    (ticks + 1, m, n).
    """
    m, n = xi0.shape
    x = np.zeros(n)
    est = x + np.linalg.solve(M, xi0)            # x_hat(0) = x(0) + M^-1 xi(0)
    degree = np.maximum(np.diag(M), slope)
    ratios = np.empty((ticks + 1, m, n))
    for k in range(ticks + 1):
        xi = M @ (est - x)                        # eq. (11): xi = M x~
        ratios[k] = np.abs(xi) / rho(k * tick)
        if k == ticks:
            break
        est, _ = laws.observer_step(est, xi, degree, np.full(m, float(rho((k + 1) * tick))),
                                    tick)
        x = x + tick * np.asarray(velocity(k))
    return ratios


def rows_of(M, rho: Exponential, a0: float, speed: float = SPEED, n: int = 1,
            slope: float = 0.0):
    m = M.shape[0]
    delta = rho.scaled(float(np.abs(np.linalg.inv(M)).sum(axis=1).max()))
    return T.group_rows([T.EstimatorGroup(0, tuple(range(1, m + 1)), np.asarray(M, float),
                                          (rho,) * m, (delta,) * m, np.full(n, speed),
                                          np.full((m, n), a0), slope=slope)])


def steady(v):
    return lambda k: np.array([v])


@pytest.mark.parametrize("degree", [1, 2, 3, 4])
def test_a_steady_drift_breaks_the_old_floor_and_not_the_certified_tick(degree):
    # One estimator hearing the target through `degree` relays (h = deg), rho = 0.1.
    M = np.array([[float(degree)]])
    rho = Exponential(0.1, 0.1, 0.5)
    old_tick = 0.1 / (degree * SPEED)              # the earlier rule, on its edge
    ticks = 400
    old = run_group(M, rho, old_tick, ticks, np.zeros((1, 1)), steady(SPEED))
    assert old.max() > 1.05                        # the lag rho v / 4 on top: about 1.087
    rows = rows_of(M, rho, 0.0)
    tick, _ = T.largest_tick(rows, ticks * old_tick)
    assert 0.25 * old_tick < tick < old_tick
    new = run_group(M, rho, tick, ticks, np.zeros((1, 1)), steady(SPEED))
    bound = T.observer_levels(rows, tick, ticks * tick)
    assert new.max() < 1.0
    assert new.max() <= bound.level + 1e-9          # the bound dominates the run
    assert new.max() > 0.9 * bound.level            # and is tight on a steady drift


def chain():
    """Target i - n - j1 - j2 - j3 (a path), k = 4: j1 hears x_i through n (h = 1); j2 and
    j3 only through their peers (h = 0). Degrees 2, 2, 1."""
    return np.array([[2.0, -1.0, 0.0], [-1.0, 2.0, -1.0], [0.0, -1.0, 1.0]])


def test_random_starts_and_motions_on_a_chain_stay_inside_at_the_certified_tick():
    M = chain()
    rho = Exponential(0.4, 0.1, 0.5)
    fraction, horizon = 0.9, 0.5
    rows = rows_of(M, rho, fraction)
    tick, _ = T.largest_tick(rows, horizon)
    ticks = int(horizon / tick)
    bound = T.observer_levels(rows, tick, ticks * tick)
    assert bound.holds
    rng = np.random.default_rng(1)
    worst = 0.0
    for trial in range(1500):
        xi0 = rho(0.0) * fraction * rng.uniform(-1.0, 1.0, size=(3, 1))
        if trial % 3 == 0:                          # corners: every row at the edge
            xi0 = rho(0.0) * fraction * rng.choice([-1.0, 1.0], size=(3, 1))
        moves = SPEED * rng.choice([-1.0, 1.0], size=ticks) if trial % 2 else \
            SPEED * rng.uniform(-1.0, 1.0, size=ticks)
        ratios = run_group(M, rho, tick, ticks, xi0, lambda k, m=moves: np.array([m[k]]))
        worst = max(worst, float(ratios.max()))
    assert worst < 1.0
    assert worst <= bound.level + 1e-9


def test_the_full_range_of_assumption_10_is_not_certified_where_it_fails():
    # Near the funnel's edge the law is stiff (J_T T grows like 1 / (1 - e)^2), and a row
    # in the middle of the chain is pushed out by both peers' implicit steps more than its
    # own step pulls it in: one step from xi(0) = 0.99 rho(0) in every row leaves the
    # funnel at a 1 ms tick, where a start at 0.9 rho(0) holds at ten times that.
    M = chain()
    rho = Exponential(0.4, 0.1, 0.5)
    ratios = run_group(M, rho, 1e-3, 1, np.full((3, 1), 0.99 * rho(0.0)), steady(0.0))
    assert ratios[1].max() > 1.02
    assert not T.observer_levels(rows_of(M, rho, 0.99), 1e-3, 1e-3).holds
    tick, _ = T.largest_tick(rows_of(M, rho, 0.9), 0.5)
    assert tick > 1e-2
    assert T.largest_tick(rows_of(M, rho, 0.99), 0.5)[0] < 1e-4


def test_a_common_slope_holds_a_start_near_the_edge_at_a_hundred_times_the_tick():
    # Every estimator of the target steps with D = max M_jj (laws.observer_slope): their
    # steps damp alike and cancel in xi as the continuous rates do.
    M = chain()
    rho = Exponential(0.4, 0.1, 0.5)
    common = laws.observer_slope(M)
    assert common == 2.0
    own_tick = T.largest_tick(rows_of(M, rho, 0.99), 0.5)[0]
    rows = rows_of(M, rho, 0.99, slope=common)
    tick, _ = T.largest_tick(rows, 0.5)
    assert tick > 100 * own_tick
    ticks = int(0.5 / tick)
    bound = T.observer_levels(rows, tick, ticks * tick)
    rng = np.random.default_rng(2)
    worst = 0.0
    for _ in range(300):
        xi0 = 0.99 * rho(0.0) * rng.choice([-1.0, 1.0], size=(3, 1))
        moves = SPEED * rng.choice([-1.0, 1.0], size=ticks)
        ratios = run_group(M, rho, tick, ticks, xi0, lambda k, m=moves: np.array([m[k]]),
                           slope=common)
        worst = max(worst, float(ratios.max()))
    assert worst < 1.0 and worst <= bound.level + 1e-9
    # stepped with their own M_jj at that tick, the same starts leave the funnel
    assert run_group(M, rho, tick, 1, np.full((3, 1), 0.99 * rho(0.0)), steady(0.0)).max() > 1.0


def test_the_designed_case_study_tick_is_certified_and_dominates_a_worst_drift(paper):
    _, d = paper
    rows = T.observer_rows(d)
    tick, horizon = d.scenario.tick, d.scenario.horizon
    bound = T.observer_levels(rows, tick, horizon)
    assert bound.holds and tick <= d.tick_certified
    ticks = int(round(horizon / tick))
    worst = 0.0
    for target, mats in d.matrices.items():
        if not mats.order:
            continue
        m, rho = len(mats.order), d.bounds[(mats.order[0], target)].rho
        assert all(d.bounds[(j, target)].rho == rho for j in mats.order)  # common rho
        speed = T.component_speeds(d, target, T.records.driven_agents(d))[0]
        xi0 = np.full((m, 1), d.scenario.design.init_fraction * rho(0.0))
        slope = d.observer_slopes.get(target, 0.0)
        worst = max(worst, float(run_group(mats.M, rho, tick, ticks, xi0, steady(speed),
                                           slope=slope).max()))
    assert worst <= bound.level + 1e-9


def test_a_design_started_at_the_edge_in_the_worst_direction_holds_its_bound_in_a_run():
    """observer-floor-6 with every initial disagreement at 0.99 rho(0), signed against its
    readers: the design steps the targets it must with the common slope, certifies the
    same tick as at 0.5 rho(0), and the reference run stays under the certified bound."""
    s = scenarios.load(DATA / "observer-floor-6.toml")
    s = s.replace(design=dataclasses.replace(s.design, init_fraction=0.99,
                                             init_direction="worst"))
    d = designs.design(s, verify=False)
    assert d.observer_slopes  # some targets step with the common slope
    bound = T.observer_levels(T.observer_rows(d), d.scenario.tick, d.scenario.horizon)
    assert bound.holds
    v = sim.verdict(sim.run_lockstep(d), d)
    assert 0.98 < v.all_pairs_max_xi_over_rho <= bound.level + 1e-9


@pytest.mark.parametrize("n, seed", [(8, 0), pytest.param(16, 3, marks=pytest.mark.ci)])
def test_the_search_by_target_finds_the_tick_the_whole_search_finds(n, seed):
    """largest_tick over every target's rows at once, and by target with what each part
    is known to do (held below a tick that held, failed above one that failed): the same
    tick to the last bit, and the same binding row, on generated swarms."""
    from dataclasses import replace

    from swarm_runtime.core import design as designs
    from swarm_runtime.core.scenarios import generate, scenario
    d = designs.design(scenario.loads(generate.random_scenario(n, seed=seed)), verify=False)
    groups = [replace(g, slope=d.observer_slopes.get(g.target, 0.0))
              for g in T.estimator_groups(d)]
    rows, horizon = T.group_rows(groups), T.certificate_horizon(d)
    whole = T.largest_tick(rows, horizon)
    by_target = T.largest_tick(rows, horizon, [T.group_rows([g]) for g in groups])
    assert len(groups) > 1 and 0 < whole[0] < math.inf
    assert by_target == whole


def test_what_the_slope_choice_saw_hold_changes_nothing_in_the_tick():
    """largest_observer_tick given the ticks at which slopes_and_ticks saw each target hold (not
    walked again) finds the tick and the binding row it finds on its own."""
    from swarm_runtime.core.scenarios import generate, scenario
    d = designs.design(scenario.loads(generate.random_scenario(8, seed=0)), verify=False)
    slopes, held = T.slopes_and_ticks(d)
    assert slopes == d.observer_slopes and held
    assert T.largest_observer_tick(d, held) == T.largest_observer_tick(d)


def test_targets_with_the_same_numbers_are_searched_once_and_the_choice_is_the_same(
        monkeypatch):
    """A grid's interior robots have estimators with the same numbers: slopes_and_ticks
    searches such a bound once. With every target searched for itself (no two keys
    equal), the slopes and the ticks seen to hold are the same."""
    from swarm_runtime.core.scenarios import generate, scenario
    d = designs.design(scenario.loads(generate.grid_scenario(16)), verify=False)
    walks = []
    real = T.largest_tick
    monkeypatch.setattr(T, "largest_tick", lambda *a, **k: walks.append(1) or real(*a, **k))
    shared = T.slopes_and_ticks(d)
    searched_shared = len(walks)
    walks.clear()
    monkeypatch.setattr(T, "_walk_key", lambda rows: object())
    alone = T.slopes_and_ticks(d)
    assert shared == alone
    assert searched_shared < len(walks)  # some targets shared a search
