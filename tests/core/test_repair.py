"""Tests of design.choose (the free parameters chosen) and design.repair (the smallest
change to the tasks that certifies a design).

The changes are checked on the formulas they write; the search on generated scenarios:
the ci tier repairs refused or uncertified ones, and runs each repaired scenario in
lockstep and in continuous time, where every task and every observer bound must hold.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from swarm_runtime.core import design as designs, sim, stl
from swarm_runtime.core.design import checks, choose, repair
from swarm_runtime.core.scenarios import generate, scenario, scenario_toml

from helpers import RING4_PATH, ROOT

DATA = ROOT / "tests" / "data"

TWO = """
[scenario]
name = "two"
k = 2
horizon = 6.0
tick = 0.01

[graph]
edges = [[1, 2]]

[[agents]]
id = 1
x0 = [0.0, 0.0, 0.0]

[[agents]]
id = 2
x0 = [2.0, 0.0, 0.0]

[[tasks]]
agent = 1
formula = "G[4,5](|p1 - [1, 1]|^2 <= 4 & |p1 - p2 - [0.5, 0]|^2 <= 1)"

[[tasks]]
agent = 2
formula = "G[3,5](|p2 - [2, 1]|^2 <= 9)"
"""

# phi_1 only ties p1 to p2, and agent 2 has no task: both may drift off together.
UNBOUNDED = TWO.split("[[tasks]]")[0] + """[[tasks]]
agent = 1
formula = "G[4,5](|p1 - p2 - [0.5, 0]|^2 <= 1)"
"""


def _two():
    return scenario.loads(TWO)


def _pred(s, agent, n):
    return stl.predicates_of(stl.non_temporal(s.formulas()[agent]))[n]


def test_a_goal_radius_grows_by_the_share_asked_and_nothing_else_changes():
    s = _two()
    out, before, after = repair.apply(s, repair.Change("goal radius", 1, 1), 0.2)
    goal, pair = _pred(out, 1, 0), _pred(out, 1, 1)
    assert math.sqrt(goal.bound) == pytest.approx(2.0 * 1.2)
    assert pair == _pred(s, 1, 1)
    assert out.formulas()[2] == s.formulas()[2]
    assert before == stl.format_formula(s.formulas()[1])
    assert stl.parse(after) == out.formulas()[1]


def test_a_pair_bound_grows_and_a_read_agents_bound_shrinks():
    s = _two()
    out, _, _ = repair.apply(s, repair.Change("pair bound", 1, 1), 0.5)
    assert math.sqrt(_pred(out, 1, 1).bound) == pytest.approx(1.5)
    assert _pred(out, 1, 0) == _pred(s, 1, 0)
    out, _, _ = repair.apply(s, repair.Change("read agent's goal", 2, 1), 0.25)
    assert math.sqrt(_pred(out, 2, 0).bound) == pytest.approx(3.0 * 0.75)
    assert out.formulas()[1] == s.formulas()[1]


def test_a_window_moved_later_keeps_its_length_and_the_horizon_covers_it():
    s = _two()
    out, _, _ = repair.apply(s, repair.Change("window later", 1, 1), 0.4)
    phi = out.formulas()[1]
    assert (phi.a, phi.b) == pytest.approx((4.0 + 0.4 * 5.0, 5.0 + 0.4 * 5.0))
    assert out.horizon >= phi.b
    assert out.formulas()[2] == s.formulas()[2]


def test_an_added_goal_region_is_centred_on_the_witness_and_bounds_the_task():
    s = _two()
    witness = {1: np.array([0.7, -0.3]), 2: np.array([1.0, 1.0])}
    s = scenario.loads(UNBOUNDED)
    out, _, after = repair.apply(s, repair.Change("goal region added", 1, 1), 1.5, witness)
    goal = _pred(out, 1, 1)
    assert goal.agents == (1,) and goal.offset == (0.7, -0.3) and goal.bound == 2.25
    assert _pred(out, 1, 0) == _pred(s, 1, 0)
    assert repair._applicable("goal region added", s.formulas()[1], 1)
    assert not repair._applicable("goal region added", out.formulas()[1], 1)
    assert designs.design(out).ok  # Assumption 9 (iii) holds now


def test_a_repaired_scenario_reads_back_as_written():
    s = _two()
    out, _, _ = repair.apply(s, repair.Change("goal radius", 1, 1), 0.35)
    assert scenario.loads(scenario_toml.dumps(out)) == out


def test_the_score_orders_certified_before_caveat_before_refused():
    d = designs.design(scenario.load(RING4_PATH))
    assert d.certified
    refused = scenario.loads(UNBOUNDED)
    r = designs.design(refused)
    assert r.status == "refused"
    assert any(c.condition == checks.WELL_POSED for c in r.failures())
    assert choose.score(d) < choose.score(r)
    # A refusal that no parameter changes is not searched.
    assert choose.structural(r) and designs.design(refused, choose=True).chosen_tried == 0


def test_an_unbounded_formation_gets_a_goal_region_added_for_its_owner():
    s = scenario.loads(UNBOUNDED)
    d = designs.design(s)
    kinds = {(c.kind, c.agent) for c in repair.changes_for(d)}
    assert ("goal region added", 1) in kinds


def _holds(s, d) -> list[str]:
    broken = []
    for mode, run in (("lockstep", sim.run_lockstep), ("continuous", sim.run_continuous)):
        v = sim.verdict(run(d), d)
        if not v.ok:
            bad = [f"phi_{t.agent}" for t in v.tasks if not t.satisfied]
            broken.append(f"{mode}: {v.message or 'ran'}; unsatisfied {bad}; max |xi|/rho "
                          f"{v.all_pairs_max_xi_over_rho:.3g}")
    return broken


# Generated scenarios of the 200-scenario sweep whose design as written only holds on a
# caveat: `.ci/repairs.py` found a certified repair for each.
REPAIRED = [("paper", 4, 21), ("paper", 8, 36), ("paper", 4, 84), ("mix", 4, 77),
            ("paper", 8, 99)]


def _repaired_holds(s) -> None:
    d = designs.design(s)
    assert not d.certified, "the case is meant to need a repair"
    r = repair.repair(s, d)
    assert r.changed
    assert r.certified, [(c.condition, c.subject, c.caveat or c.detail)
                         for c in r.design.failures() + r.design.caveats()]
    # The file it writes reads back as the repaired scenario, certified as written.
    written = scenario.loads(scenario_toml.dumps(r.scenario))
    assert written == r.scenario
    again = designs.design(written)
    assert again.certified
    for e in r.edits:
        assert e.relative > 0 or math.isnan(e.relative)
    assert _holds(written, again) == []


@pytest.mark.ci
@pytest.mark.parametrize("kind,n,seed", REPAIRED)
def test_a_repair_of_a_generated_scenario_certifies_and_holds(kind, n, seed):
    _repaired_holds(scenario.loads(generate.random_scenario(n, seed=seed, tasks=kind)))


@pytest.mark.slow
def test_the_repair_of_the_five_robots_that_diverged_certifies_and_holds():
    """A bug report's swarm: its design is refused, and run anyway it once diverged. Its
    repair takes about 200 designs (minutes): the slow tier."""
    _repaired_holds(scenario.load(DATA / "diverges-5-robots.toml"))


def test_a_repair_of_a_short_actuator_proposes_the_least_u_max_and_its_run_holds():
    """One robot far from a small goal, with u_max at half of what the input-authority
    check asks: the design is refused on it, and the repair raises u_max to what the check
    asks (1% above), not further; the saturated law then keeps the funnel."""
    from test_authority import _needed, _one_robot
    need = _needed(next(c for c in designs.design(_one_robot(1000.0)).checks
                        if c.condition == checks.AUTHORITY))
    s = _one_robot(0.5 * need)
    d = designs.design(s)
    assert d.status == "refused"
    assert [c.condition for c in d.failures()] == [checks.AUTHORITY]
    r = repair.repair(s, d)
    assert r.certified and [e.change.kind for e in r.edits] == ["u_max"]
    assert r.scenario.u_max == pytest.approx(1.01 * need, rel=1e-3)
    v = sim.verdict(sim.run_lockstep(r.design), r.design)
    assert v.ok and 0.5 * r.scenario.u_max < v.counters["input_peak"] <= r.scenario.u_max * (
        1 + 1e-9)
    # With the short actuator the law sat at its bound: the verdict counts it.
    short = sim.verdict(sim.run_lockstep(d), d)
    assert short.counters["input_saturated"] > 0 == v.counters["input_saturated"]
    assert short.counters["input_peak"] == pytest.approx(s.u_max)


@pytest.mark.slow
@pytest.mark.parametrize("kind,n,seed", [c for c in __import__("test_soundness").SWEEP
                                          if c[1] <= 16])
def test_a_certified_repair_of_a_sweep_scenario_holds(kind, n, seed):
    """The 200-scenario sweep's scenarios of up to 16 robots whose design is not certified:
    where a repair certifies, the repaired scenario holds in lockstep and continuous time.
    (.ci/repairs.py counts how many get one, and how large the changes are.)"""
    s = scenario.loads(generate.random_scenario(n, seed=seed, tasks=kind))
    d = designs.design(s)
    if d.certified:
        pytest.skip("certified as written")
    r = repair.repair(s, d)
    if not r.certified:
        pytest.skip(f"no certified repair: {r.design.status}, "
                    + "; ".join(sorted({c.condition for c in r.design.failures()
                                        + r.design.caveats()})))
    written = scenario.loads(scenario_toml.dumps(r.scenario))
    assert _holds(written, designs.design(written)) == []


def test_a_lowered_rho_max_is_the_tasks_own_and_leaves_its_formula():
    s = _two()
    d = designs.design(s)
    out, before, after = repair.apply(s, repair.Change("rho_max lowered", 1, 1), 0.25,
                                      design=d)
    task = next(t for t in out.tasks if t.agent == 1)
    assert task.funnel.rho_max == pytest.approx(0.75 * d.tasks[1].rho_max)
    assert task.formula == next(t for t in s.tasks if t.agent == 1).formula
    assert designs.design(out).tasks[1].rho_max == pytest.approx(task.funnel.rho_max)
    assert scenario.loads(scenario_toml.dumps(out)) == out


def test_a_change_made_twice_is_one_row_compounded_and_capped():
    c = repair.Change("pair bound", 1, 1)
    edits = [repair.Edit(c, 1.0, "a", "b", 1.0, ()), repair.Edit(c, 0.5, "b", "c", 0.5, ("x",))]
    (merged,) = repair._merged(edits)
    assert merged.relative == pytest.approx(2.0) and (merged.before, merged.after) == ("a", "c")
    factor = repair._factors(edits)[("pair bound", 1)]
    assert factor == pytest.approx(3.0)
    assert repair._room("pair bound", factor) == pytest.approx((1 + repair.LARGEST) / 3 - 1)
    assert repair._room("goal region added", 1.0) == 0.0
    shrink = repair.Change("read agent's goal", 2, 1)
    factor = repair._factors([repair.Edit(shrink, 0.5, "a", "b", 0.5, ())])[(shrink.kind, 2)]
    assert repair._room(shrink.kind, factor) == pytest.approx(1 - (1 - repair.TIGHTEST) / 0.5)
