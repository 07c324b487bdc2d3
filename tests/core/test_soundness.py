"""A design that passes is a run that holds: measured on generated scenarios.

The property: for every generated scenario whose design passes, the lockstep run at the
tick the design certifies satisfies every task and keeps every observer bound. The
scenarios are seeded, so a failure replays with
``swarm scenario random --agents N --seed S --tasks KIND`` and ``swarm sim``.

Tiers: the ``ci`` tier (``make test-ci``, which ``.ci/run`` runs) holds the 10-scenario
property and the measured mechanisms; the ``slow`` tier the 200-scenario sweep and the
case study over 50 disturbance seeds.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from swarm_runtime import cli
from swarm_runtime.core.errors import EXIT_NOT_CERTIFIED
from swarm_runtime.core import design as designs
from swarm_runtime.core.design import augment, checks, feasibility, reach
from swarm_runtime.core.scenarios import generate, scenario
from swarm_runtime.core import records, sim, stl

from helpers import PAPER16_PATH, ROOT

DATA = ROOT / "tests" / "data"


def _design(kind: str, n: int, seed: int):
    s = scenario.loads(generate.random_scenario(n, seed=seed, tasks=kind))
    return s, designs.design(s)


def _what_broke(v) -> str:
    bad = [f"phi_{t.agent} least {t.least_robustness}" for t in v.tasks if not t.satisfied]
    return (f"{v.message or 'ran to the horizon'}; unsatisfied {bad}; "
            f"max |x~|/delta {v.all_pairs_max_error_over_delta:.3g}, "
            f"max |xi|/rho {v.all_pairs_max_xi_over_rho:.3g}, "
            f"funnel violations {v.counters.get('funnel_violations')}, "
            f"onboard {v.counters.get('onboard_funnel_violations')}")


# 10 scenarios of 6 to 16 robots, both task mixes the generator draws.
PROPERTY_CASES = [("paper", 6, 11), ("goals", 8, 12), ("paper", 10, 13), ("mix", 6, 14),
                  ("goals", 12, 15), ("paper", 8, 16), ("mix", 10, 17), ("goals", 6, 18),
                  ("paper", 16, 19), ("mix", 8, 20)]
_OUTCOMES: dict = {}


@pytest.mark.ci
@pytest.mark.parametrize("kind,n,seed", PROPERTY_CASES)
def test_a_design_that_passes_holds_at_its_tick(kind, n, seed):
    s, d = _design(kind, n, seed)
    if not d.ok:
        failed = d.failures()
        _OUTCOMES[(kind, n, seed)] = "refused"
        # A refusal names the condition, the subject and what to change.
        assert all(c.condition and c.subject and c.detail for c in failed)
        return
    if not d.certified:
        # Designed on a caveat (Step C fails at formation members' worst place and holds
        # only at their best): not a certificate, and the design says so; the property
        # is about certificates.
        _OUTCOMES[(kind, n, seed)] = "caveat"
        assert d.caveats() and not designs.design_to_dict(d)["certified"]
        # Formation members taken at their best place, or an avoidance task (convex).
        assert all("best place" in c.caveat or c.condition.startswith("Assumption 9 (i)")
                   for c in d.caveats())
        return
    assert d.scenario.tick <= d.tick_certified
    v = sim.verdict(sim.run_lockstep(d), d)
    _OUTCOMES[(kind, n, seed)] = "held" if v.ok else "failed"
    assert v.ok, f"{kind} n={n} seed={seed}: {_what_broke(v)}"


# Regular swarms (`swarm scenario grid|ring|line`): chains of pair tasks pulling against a
# few goals, where the onboard law sits near a funnel's lower edge for seconds.
LAYOUT_CASES = [("grid", 25, 0), ("ring", 25, 1), ("line", 25, 0)]
LAYOUTS = {"grid": generate.grid_scenario, "ring": generate.ring_scenario,
           "line": generate.line_scenario}


@pytest.mark.ci
@pytest.mark.parametrize("layout,n,seed", LAYOUT_CASES)
def test_a_regular_swarm_that_is_designed_holds_as_in_continuous_time(layout, n, seed):
    """The mechanism the adaptive world integrator removes. Near e = -1 the onboard law's
    gain grows like 1/(1 + e)^2; a fixed 1 ms RK4 step blew these runs up at 2-4 s, where
    the continuous loop (BDF) keeps every e inside. The lockstep run must hold and reach
    the same least e as the continuous one."""
    s = scenario.loads(LAYOUTS[layout](n, seed=seed))
    d = designs.design(s)
    assert d.ok, [c.condition for c in d.failures()]
    lockstep = sim.run_lockstep(d)
    v = sim.verdict(lockstep, d)
    assert v.ok, f"{layout} n={n} seed={seed}: {_what_broke(v)}"
    continuous = sim.run_continuous(d)
    assert continuous.status == 0, continuous.message
    least = np.nanmin(lockstep.e_task), np.nanmin(continuous.e_task)
    assert least[1] < -0.9  # the loop does go near the edge: the case tests what it says
    assert least[0] == pytest.approx(least[1], abs=0.01)


def test_the_assumed_speed_covers_the_loop_at_its_start():
    """The certificates assume at least START_SPEED_MARGIN x the loop's speed at t = 0,
    and that speed is what a run does over its first tick (measured, not recomputed)."""
    s = scenario.loads(generate.grid_scenario(16, seed=0))
    d = designs.design(s)
    robot, v0 = d.start_speed
    assert d.speed >= max(s.design.speed, designs.START_SPEED_MARGIN * v0)
    run = sim.run_lockstep(d, horizon=4 * d.scenario.tick)
    first = np.linalg.norm(run.X[1, :, :2] - run.X[0, :, :2], axis=1) / d.scenario.tick
    assert first.max() == pytest.approx(v0, rel=0.15)
    assert robot in run.ids and first.max() <= d.speed


@pytest.mark.slow
def test_a_swarm_that_starts_fast_gets_a_tick_for_its_speed():
    """grid 64 seed 1 starts at 6.2 m/s; at the 10 ms certified for 3.5 m/s its observer
    bound broke (|xi|/rho 1.02). With the speed at the start assumed, the design lowers
    the tick and the run holds."""
    s = scenario.loads(generate.grid_scenario(64, seed=1))
    d = designs.design(s)
    assert d.ok and d.speed > s.design.speed and d.scenario.tick < s.tick
    v = sim.verdict(sim.run_lockstep(d), d)
    assert v.ok, _what_broke(v)
    assert v.max_speed <= d.speed


@pytest.mark.ci
def test_most_generated_scenarios_are_designed():
    """Refusing everything would make the property hold vacuously. Four of the ten are
    certified: three are refused by Assumption 9 (iii) (a pair or linear predicate on a
    neighbour with no task of its own, which the law moves and nothing bounds: paper 10
    seed 13, mix 10 seed 17, mix 8 seed 20), and three hold on the caveat that the
    gradient half of Assumption 9 (i) is not shown (a goal with partners); all ten were
    certified while every robot had a speed disk and the gradient went unchecked."""
    missing = [c for c in PROPERTY_CASES if c not in _OUTCOMES]
    for case in missing:
        d = _design(*case)[1]
        _OUTCOMES[case] = "refused" if not d.ok else "designed" if d.certified else "caveat"
    certified = sum(o not in ("refused", "caveat") for o in _OUTCOMES.values())
    assert certified >= 4, _OUTCOMES


@pytest.mark.ci
def test_the_observer_floor_is_the_mechanism_the_tick_removes():
    """At 20 ms, a generated scenario's observer bound breaks (rho(t) falls to about 0.02
    while robot 1 moves further than that in a tick); at the tick the design's box bound
    certifies (3.3 ms), it holds. (At 10 ms it broke too while robot 1 had no task and
    drifted 1.4 cm a tick; the design now anchors robot 1, and at 10 ms max |xi|/rho is
    0.97.)"""
    s = scenario.load(DATA / "observer-floor-6.toml")
    d = designs.design(s, verify=False)
    assert d.requested_tick == pytest.approx(0.01) and d.scenario.tick < 0.01
    assert 0.02 > 4 * d.tick_certified
    coarse = sim.with_timing(d, tick=0.02, substep=0.001)
    v_coarse = sim.verdict(sim.run_lockstep(coarse, horizon=5.0), coarse)
    v_fine = sim.verdict(sim.run_lockstep(d, horizon=5.0), d)
    assert v_coarse.all_pairs_max_xi_over_rho > 1.0
    assert v_fine.all_pairs_max_xi_over_rho < 1.0


STEP_C = """
[scenario]
name = "step-c"
k = 3
seed = 3

[graph]
edges = [[1, 2], [2, 3], [3, 4]]

[[tasks]]
agent = 1
formula = "G[4,5](|p1 - [0, 0]|^2 <= 4 & |p1 - p4|^2 <= 4)"

[[tasks]]
agent = 4
formula = "G[4,5](|p4 - [5, 0]|^2 <= 4)"

[[agents]]
id = 1
x0 = [0.5, 0.0, 0.0]

[[agents]]
id = 2
x0 = [2.0, 0.0, 0.0]

[[agents]]
id = 3
x0 = [3.5, 0.0, 0.0]

[[agents]]
id = 4
x0 = [4.5, 0.5, 0.0]
"""


def test_step_c_refuses_a_task_that_an_estimated_agent_can_break():
    """phi_1 needs p1 within 2 m of the origin and of p4; phi_4 lets p4 anywhere within
    2 m of (5, 0). Joint condition (iii) holds (p1 = (2, 0), p4 = (3, 0)), but for p4
    near (7, 0) phi_1 is infeasible: the robust check refuses, naming agent 4."""
    d = designs.design(scenario.loads(STEP_C))
    iii = next(c for c in d.checks if c.condition.startswith("(iii)"))
    assert iii.ok
    (step_c,) = [c for c in d.failures() if c.condition == feasibility.STEP_C]
    assert "[4]" in step_c.detail and "phi_1" in step_c.detail
    # The same scenario with phi_1's pair bound wide enough for every place of p4 passes.
    wide = STEP_C.replace("|p1 - p4|^2 <= 4)", "|p1 - p4|^2 <= 144)")
    assert designs.design(scenario.loads(wide)).ok


def test_agent_disks_follow_the_funnels():
    """A goal conjunct bounds its owner by sqrt(r^2 - L(t)); an agent no law moves
    drifts at the disturbance and coupling speed; the speed assumption caps both."""
    d = designs.design(scenario.loads(STEP_C), verify=False)
    t = 4.5
    disks = reach.agent_disks(d, t)
    L, _ = reach.lower_edge(d, 4, t)
    (goal,) = d.tasks[4].conjuncts  # narrowed for phi_1 (next test)
    assert disks[4].centre == goal.predicate.offset
    assert disks[4].radius == pytest.approx(min(np.sqrt(goal.predicate.bound - L),
                                                d.scenario.design.speed * t))
    assert disks[4].absolute
    # Agents 2 and 3 have no task and no law moves them (phi_1 reads 4 by estimate).
    speed = min(records.free_speed(d, 2), d.scenario.design.speed)
    assert disks[2].radius == pytest.approx(speed * t)


def test_the_outer_search_bounds_a_disk_from_below():
    """Step C's worst case over a disk is searched at the vertices of the polygon
    circumscribed about it: a concave function's minimum over the disk is at least its
    least value there. A linear function is concave, and its minimum over the unit disk
    is -|a|; points on the circle miss it, the polygon's vertices do not."""
    rng = np.random.default_rng(3)
    ring = feasibility._polygon(feasibility.BOUNDARY_POINTS)
    assert np.allclose(np.linalg.norm(ring, axis=1),
                       1 / np.cos(np.pi / feasibility.BOUNDARY_POINTS))
    circle = ring / np.linalg.norm(ring, axis=1, keepdims=True)
    missed = 0
    for a in rng.normal(size=(50, 2)):
        assert (ring @ a).min() <= -np.linalg.norm(a) + 1e-12
        missed += (circle @ a).min() > -np.linalg.norm(a) + 1e-9
    assert missed > 40


def test_the_disk_of_two_disks_holds_their_intersection():
    """An agent in two disks at once is in the disk ``lens_disk`` gives: sampled points
    of the intersection all lie in it, and it is no larger than either disk. Two unit
    disks 1.2 apart meet in a lens whose chord is 1.6 long: the disk on it has radius 0.8."""
    Disk = reach.Disk
    lens = reach.lens_disk(Disk((0.0, 0.0), 1.0, False), Disk((1.2, 0.0), 1.0, True))
    assert lens.centre == pytest.approx((0.6, 0.0)) and lens.radius == pytest.approx(0.8)
    assert lens.absolute
    rng = np.random.default_rng(5)
    for _ in range(300):
        a = Disk(tuple(rng.normal(size=2)), float(rng.uniform(0.1, 2.0)))
        b = Disk(tuple(rng.normal(size=2)), float(rng.uniform(0.1, 2.0)))
        lens = reach.lens_disk(a, b)
        assert lens.radius <= min(a.radius, b.radius) + 1e-12
        points = rng.uniform(-4.0, 4.0, size=(4000, 2))
        both = ((np.linalg.norm(points - a.centre, axis=1) <= a.radius)
                & (np.linalg.norm(points - b.centre, axis=1) <= b.radius))
        assert np.all(np.linalg.norm(points[both] - lens.centre, axis=1) <= lens.radius + 1e-9)


def test_a_worst_case_between_the_points_on_the_circle_is_found():
    """paper 16 robots, seed 30: phi_11 reads agents 8 and 14 (goal regions, disks of
    0.67 m and 1.44 m at t = 5). At 8 points on each circle and one sweep, the search
    that stood before found +0.096 at t = 5, and the design was certified; over the
    16-gons' vertices the worst case is -0.73, and Step C refuses the design with rho_max
    at 0.9 of the way to rho_opt (``verify=False`` gives those numbers; the full design
    then lowers it: ``test_where_step_c_alone_refuses_the_design_lowers_rho_max``)."""
    s = scenario.loads(generate.random_scenario(16, seed=30, tasks="paper"))
    d = designs.design(s, verify=False)
    assert not d.lowered
    disks = reach.agent_disks(d, 5.0)
    assert disks[8].absolute and disks[14].absolute
    m = feasibility.cluster_margin(d, (7, 11), 5.0, disks)
    assert m.margin < -0.5 and m.binding == 11
    step_c = [c for c in feasibility.robust_checks(d) if c.subject == "cluster {7, 11}"]
    assert not step_c[0].ok and "[8, 14]" in step_c[0].detail


def _well_posed_seed30() -> str:
    """paper 16 robots seed 30, with a goal region for phi_16 (see below)."""
    text = generate.random_scenario(16, seed=30, tasks="paper")
    old = 'formula = "G[4, 5](|p16 - p15|^2 <= 22.72)"'
    assert old in text
    return text.replace(old, 'formula = "G[4, 5](|p16 - p15|^2 <= 22.72 & '
                             '|p16 - [3.953, 4.072]|^2 <= 9)"')


@pytest.mark.ci
def test_where_step_c_alone_refuses_the_design_lowers_rho_max(tmp_path, capsys):
    """The same scenario, designed in full: Step C asks phi_7 and phi_11 for rho_max - 0.9
    Gamma_bar at the worst place of agents 8 and 14, a level that falls with rho_max. At
    0.6 of the way to rho_opt their cluster holds at the worst case, every other condition
    still holds, the design is certified, and the lockstep run at its tick keeps every
    task and every observer bound. (As generated, phi_16 = |p16 - p15|^2 <= 22.72 ties
    robot 16 only to robot 15, which has no task: both may drift off, and Assumption 9
    (iii) refuses it before Step C; here phi_16 also keeps a goal region around p16(0).
    The design holds on the caveat that the gradient half of Assumption 9 (i) is not
    shown for phi_2, 10, 11 and 16, each with a partner.)"""
    text = _well_posed_seed30()
    s = scenario.loads(text)
    d = designs.design(s)
    first = designs.LOWER_POSITIONS[0]
    assert d.lowered == {7: first, 11: first} and d.ok
    assert {c.condition for c in d.caveats()} == {checks.STATIONARY}
    (c,) = [c for c in d.checks if c.subject == "cluster {7, 11}"]
    assert c.ok and not c.caveat
    base = designs.design(s, verify=False)
    for i in (7, 11):
        t, b = d.tasks[i], base.tasks[i]
        floor = max(t.rho_init, 0.0)
        assert t.rho_max == pytest.approx(floor + first * (t.rho_opt - floor))
        assert t.rho_max < b.rho_max
    assert all(d.tasks[i].rho_max == base.tasks[i].rho_max for i in d.tasks if i not in (7, 11))
    tasks = {t["agent"]: t for t in designs.design_to_dict(d)["tasks"]}
    assert tasks[7]["rho_max_lowered_to"] == first and tasks[2]["rho_max_lowered_to"] is None
    # swarm design says which tasks, how far, and why.
    path = tmp_path / "paper16-seed30.toml"
    path.write_text(text)
    assert cli.main(["design", str(path)]) == EXIT_NOT_CERTIFIED  # on the gradient caveat
    out = capsys.readouterr().out
    assert f"rho_max lowered by the design to {first:g} of the way" in out
    assert "for phi_7, phi_11: at 0.9, the worst-case Step C check refused" in out
    assert "verdict: not certified: 4 condition(s) hold only on a caveat" in out
    v = sim.verdict(sim.run_lockstep(d), d)
    assert v.ok, _what_broke(v)


def test_a_refusal_says_how_low_the_design_tried_rho_max():
    """mix 4 robots, seed 98: phi_2 needs x2[1] - x3[1] >= -6.15 to rise as far as its goal
    conjunct, and agent 3 may sit at the top of its goal region; Step C refuses. A lower
    rho_max lowers the level Step C asks, but at 0.15 of the way Gamma_bar (eq. (31)) is
    no longer positive: the design goes no lower, and the refusal says so."""
    s = scenario.loads(generate.random_scenario(4, seed=98, tasks="mix"))
    d = designs.design(s)
    assert not d.ok and not d.lowered
    (c,) = d.failures()
    assert c.condition == feasibility.STEP_C and c.subject == "cluster {2}"
    assert (f"rho_max lowered to {designs.LOWER_POSITIONS[-1]:g} of the way to rho_opt (phi_2)"
            in c.detail)
    assert "(i) Gamma_bar > 0 (eq. 31) for phi_2" in c.detail


def test_step_c_searches_formation_members_over_their_disks():
    """paper 4 robots, seed 84: phi_2 = G[4,5](|p2 - p3|^2 <= 53.5) reads agent 3 by
    estimate, and 3 is bounded only through its pair task with agent 4 (a 6.9 m disk at
    t = 5, not absolute). Step C searches 3 over that disk like any estimated agent;
    phi_2 can follow it anywhere there, so the worst case holds and the design is
    certified (when formation members were taken at their best place, it was on a
    caveat). Where the worst case fails and only the best place holds, the design is
    on a caveat that gives the shortfall (``test_a_caveat_is_not_a_certificate``)."""
    s, d = _design("paper", 4, 84)
    disk = reach.agent_disks(d, 5.0)[3]
    assert not disk.absolute and disk.radius > 5
    (c,) = [c for c in d.checks if c.subject == "cluster {2}"]
    assert c.ok and not c.caveat
    # Step C rests on no caveat; what keeps the design from a certificate is the gradient
    # half of Assumption 9 (i), not shown for a task with a goal and a partner.
    assert d.ok and all(c.condition == checks.STATIONARY for c in d.caveats())
    m = feasibility.cluster_margin(d, (2,), 5.0, reach.agent_disks(d, 5.0))
    assert m.formation == (3,) and not m.at_best


def test_avoidance_and_ownerless_tasks_are_outside_theorem_2():
    """A '>=' conjunct (avoidance) is convex: Theorem 2 says nothing of its task. The
    design runs it on a caveat that says so, and is not certified; a task that does not
    read its owner's state fails the rank condition and is refused."""
    avoid = STEP_C.replace("|p4 - [5, 0]|^2 <= 4)", "|p4 - [5, 0]|^2 <= 4 & |p4 - p3|^2 >= 0.25)")
    d = designs.design(scenario.loads(avoid))
    (c,) = [c for c in d.caveats()
            if c.condition.startswith("Assumption 9 (i): every predicate concave")]
    assert c.subject == "phi_4" and "conjunct(s) [2]" in c.caveat
    assert "Theorem 2 says nothing of phi_4" in c.caveat
    assert not d.certified and not designs.design_to_dict(d)["certified"]
    # A generated 8-robot mix with an avoidance task (phi_8): that caveat stands. Its
    # phi_6 = F[5.5,7](|p6 - p3|^2 <= 15.51), with agent 3 a neighbour that has no task,
    # lets both drift off together: Assumption 9 (iii) refuses it (it was designed).
    _, mix = _design("mix", 8, 71)
    assert not mix.certified and c.condition in {k.condition for k in mix.caveats()}
    assert [(k.condition, k.subject) for k in mix.failures()] == [
        (checks.WELL_POSED, "phi_6")]
    plain = designs.design(scenario.loads(STEP_C))
    assert not [c for c in plain.caveats()
                if c.condition.startswith("Assumption 9 (i): every predicate concave")]
    ownerless = STEP_C.replace('formula = "G[4,5](|p4 - [5, 0]|^2 <= 4)"',
                               'formula = "G[4,5](|p3 - [7, 0]|^2 <= 4)"')
    d = designs.design(scenario.loads(ownerless))
    assert any(c.condition.startswith("Theorem 2 rank") and c.subject == "phi_4"
               for c in d.failures())


def test_condition_i_is_checked_after_the_horizon():
    """A hand-set gamma_inf below rho^t(inf) makes Gamma negative only once t is well
    past the horizon; the check still finds it."""
    d = designs.design(scenario.loads(STEP_C), verify=False)
    task = d.tasks[1]
    pair = task.conjuncts[1]
    rt_inf = designs.rho_t_value(pair.kind, pair.r, pair.delta_pred(d.bounds, 1, 1e6))
    low = STEP_C.replace('formula = "G[4,5](|p1 - [0, 0]|^2 <= 4 & |p1 - p4|^2 <= 4)"',
                         'formula = "G[4,5](|p1 - [0, 0]|^2 <= 4 & |p1 - p4|^2 <= 4)"\n'
                         f'funnel = {{ gamma_inf = [{0.5 * float(rt_inf):.6g}], l = [0.05] }}')
    d_low = designs.design(scenario.loads(low), verify=False)
    G = d_low.Gamma(1, np.array([d_low.scenario.horizon, 1e4]))
    assert np.all(G[:, 0] > 0) and np.any(G[:, 1] < 0)
    assert any(c.condition == "(i) Gamma > 0" and not c.ok for c in d_low.checks)


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(1, 51))
def test_paper16_holds_for_disturbance_seeds(seed):
    s = scenario.load(PAPER16_PATH).replace(seed=seed)
    d = designs.design(s)
    assert d.ok
    v = sim.verdict(sim.run_lockstep(d), d)
    assert v.ok, f"seed {seed}: {_what_broke(v)}"


SWEEP = [(kind, n, seed) for seed in range(200)
         for kind, n in [(("paper", "goals", "mix")[seed % 3],
                          (4, 8, 16, 24, 32, 48, 64)[seed % 7])]]


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["lockstep", "continuous"])
@pytest.mark.parametrize("kind,n,seed", SWEEP)
def test_sweep_designs_that_pass_hold(kind, n, seed, mode):
    s, d = _design(kind, n, seed)
    if not d.ok:
        pytest.skip("refused: " + "; ".join(sorted({c.condition for c in d.failures()})))
    if not d.certified:
        pytest.skip("designed on a caveat, not certified: " + d.caveats()[0].caveat)
    run = sim.run_lockstep(d) if mode == "lockstep" else sim.run_continuous(d)
    v = sim.verdict(run, d)
    assert v.ok, f"{mode} {kind} n={n} seed={seed}: {_what_broke(v)}"


def _adversarial(s: scenario.Scenario) -> scenario.Scenario:
    """``s`` under the adversary of Theorem 2's premises: the disturbance at full amplitude
    against every robot's task gradient, and every initial disagreement at 0.99 rho(0),
    signed against its readers (Assumption 10's edge)."""
    return s.replace(disturbance=dataclasses.replace(s.disturbance, kind="adversarial"),
                     design=dataclasses.replace(s.design, init_fraction=0.99,
                                                init_direction="worst"))


@pytest.mark.slow
@pytest.mark.parametrize("kind,n,seed", SWEEP)
def test_sweep_certified_designs_hold_under_the_adversary(kind, n, seed):
    s = _adversarial(scenario.loads(generate.random_scenario(n, seed=seed, tasks=kind)))
    d = designs.design(s)
    if not d.certified:
        pytest.skip("not certified: " + "; ".join(sorted(
            {c.condition for c in d.failures() + d.caveats()})))
    v = sim.verdict(sim.run_lockstep(d), d)
    assert v.ok, f"adversarial {kind} n={n} seed={seed}: {_what_broke(v)}"


DRIFT = STEP_C.replace('[[tasks]]\nagent = 4\nformula = "G[4,5](|p4 - [5, 0]|^2 <= 4)"\n\n', "")


def test_a_taskless_agent_that_an_estimate_reads_is_anchored():
    """Agent 4 has no task, and phi_1 reads it through an estimate: no law would move it,
    so it would drift. The design adds psi^Bound (Remark 9) as its task: it starts with
    the window that reads it, keeps the anchor radius, and its centre is off the start
    (Assumption 10) and within the reach the speed assumption allows."""
    assert DRIFT != STEP_C
    d = designs.design(scenario.loads(DRIFT))
    (anchor,) = d.anchors.values()
    assert anchor.agent == 4 and anchor.readers == (1,)
    task = d.tasks[4]
    assert task.window == (4.0, d.scenario.horizon)
    (c,) = task.conjuncts
    radius = d.scenario.design.anchor_radius
    assert c.r == pytest.approx(radius)
    gap = np.linalg.norm(np.array(c.predicate.offset) - np.array(d.scenario.agent(4).x0[:2]))
    assert 0.5 * radius - 1e-9 <= gap <= (augment.ANCHOR_SPEED_SHARE * d.scenario.design.speed
                                          * 4.0 + 1e-6)
    assert 4 in records.driven_agents(d)
    # Its disk is the anchor's now, not the drift's, and Step C holds for phi_1.
    L, _ = reach.lower_edge(d, 4, 4.5)
    assert reach.agent_disks(d, 4.5)[4].radius == pytest.approx(np.sqrt(radius ** 2 - L))
    assert d.ok, d.failures()
    # The user's tasks are untouched; the case study needs no anchor.
    assert d.tasks[1].formula == scenario.loads(DRIFT).formulas()[1]
    assert not designs.design(scenario.load(PAPER16_PATH), verify=False).anchors


def test_an_anchored_run_keeps_the_anchor_and_the_task_that_reads_it():
    """Measured: the lockstep run at the certified tick keeps every task, the anchor too
    (agent 4 inside its disk over [4, 5]), and the estimate phi_1 reads."""
    d = designs.design(scenario.loads(DRIFT))
    v = sim.verdict(sim.run_lockstep(d), d)
    assert v.ok, _what_broke(v)
    added = {t.agent: t.added_by_design for t in v.tasks}
    assert added == {1: False, 4: True}
    assert all(t.least_robustness > 0 for t in v.tasks)


def test_a_goal_that_a_reader_cannot_cover_is_narrowed_towards_it():
    """phi_1 (goal radius 2 at the origin, within 2 m of p4) reads agent 4 by estimate,
    and 4's goal region has radius 2 around (5, 0). The reader covers D + r_m <= 0.8 *
    (2 + 2) = 3.2, but D + r_m = 7: the design narrows 4's region towards the reader to
    the largest disk inside it that would fit, r' = (3.2 - 5 + 2) / 2 = 0.1, held at
    the floor 0.5 m, touching the original from inside. The new task implies the user's."""
    d = designs.design(scenario.loads(STEP_C), verify=False)
    t = d.tightened[4]
    assert t.readers == (1,) and t.before == "G[4, 5](|p4 - [5, 0]|^2 <= 4)"
    (goal,) = d.tasks[4].conjuncts
    assert goal.predicate.offset == pytest.approx((3.5, 0.0))
    assert goal.predicate.bound == pytest.approx(augment.GOAL_FLOOR ** 2)
    assert t.after == stl.format_formula(d.tasks[4].formula)
    # Inside the user's disk: every place the new task allows, the user's allows.
    inside = np.linalg.norm(np.array(goal.predicate.offset) - [5.0, 0.0]) + goal.r
    assert inside <= 2.0 + 1e-9
    # A reader that covers the worst case leaves the goal alone; so does the case study.
    wide = STEP_C.replace("|p1 - p4|^2 <= 4)", "|p1 - p4|^2 <= 144)")
    assert not designs.design(scenario.loads(wide), verify=False).tightened
    assert not designs.design(scenario.load(PAPER16_PATH), verify=False).tightened


@pytest.mark.ci
def test_a_caveat_is_not_a_certificate():
    """Why a design on a caveat is not called certified. 24 robots, seed 59: phi_20 =
    G[3,6](|p20 - c|^2 <= 5.54 & x23[1] - x20[1] >= 2.76) reads agent 23, whose own task
    bounds it only relative to agents 16 and 21 (distances of 12 m). Step C searches 23
    over its disk (12 m at t = 6): at its worst place phi_20 falls 10.8 short, and the
    caveat says so; with 23 at its best place the check holds, so the design is not
    refused, only not certified. In the run, 23's own law takes it 4 m south, phi_20 has
    to follow it out of its goal region, rho_hat sits on the funnel's lower edge from 1.5 s,
    robot 20's input grows past 290, and the closed loop blows up at 2.83 s."""
    s, d = _design("mix", 24, 59)
    assert d.ok and not d.certified
    (c,) = [c for c in d.caveats() if c.subject == "cluster {20}"]
    assert "[23]" in c.caveat and "short" in c.caveat and "best place" in c.caveat
    run = sim.run_lockstep(d)
    v = sim.verdict(run, d)
    assert not v.ok and "blew up" in v.message
    k = list(run.task_agents).index(20)
    e = np.asarray(run.e_task)[:, k]
    assert np.nanmin(e) < -0.999  # on the lower edge of its funnel, not above it
