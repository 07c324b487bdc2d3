"""The scenario generator: valid, deterministic, jointly feasible scenarios, and
`swarm scenario`."""

from __future__ import annotations

import math
import tomllib

import networkx as nx
import numpy as np
import pytest

from swarm_runtime import cli
from swarm_runtime.core import design, stl
from swarm_runtime.core.design import joint
from swarm_runtime.core.scenarios import generate, scenario
from swarm_runtime.core.errors import ScenarioError

SIZES = (2, 4, 7, 16, 33, 64)
CASES = ([("random", n, kind) for n in SIZES for kind in generate.TASK_KINDS]
         + [(layout, n, "mix") for layout in ("grid", "ring", "line") for n in SIZES])


def drawn(layout, n, kind, seed, k=3):
    made = generate.generate(layout, n, k, seed, kind)
    return made, scenario.loads(made.text)


def norm_bound(pred) -> float | None:
    """The bound of a goal region or an upper distance bound; None for the other predicates."""
    if isinstance(pred, stl.NormPredicate) and pred.upper:
        return pred.bound
    return None


@pytest.mark.parametrize("layout, n, kind", CASES)
def test_generated_scenarios_load_and_hold_at_their_witness(layout, n, kind):
    for seed in range(3):
        made, s = drawn(layout, n, kind, seed)   # loads: the paper's assumptions hold
        assert len(s.agents) == n and s.k == 3 and s.seed == seed
        assert all(a.model == "omni" for a in s.agents)
        comm = s.comm_graph()
        assert nx.is_connected(comm)
        for i, j in s.task_edges():
            assert nx.shortest_path_length(comm, i, j) <= s.k
        assert s.tasks, "every scenario has a task"
        witness = {i: np.array([*p, 0.0]) for i, p in made.witness.items()}
        for i, phi in s.formulas().items():
            preds = stl.predicates_of(phi)
            assert 1 <= len(preds) <= 3
            least = min(b for b in map(norm_bound, preds) if b is not None)
            for pred in preds:
                # Condition (iii) of the design lets rho^t reach half of rho_max <= least.
                assert stl.predicate_value(pred, witness) > 0.5 * least, (seed, i, pred)
            end = stl.window(phi)[1]
            assert end <= s.horizon + 1e-9
        assert s.horizon == pytest.approx(max(stl.window(phi)[1]
                                              for phi in s.formulas().values()))


@pytest.mark.parametrize("layout, kind", [("random", "mix"), ("random", "paper"),
                                          ("random", "goals"), ("grid", "mix")])
def test_same_seed_same_text_other_seed_other_text(layout, kind):
    texts = [generate.generate(layout, 16, 3, seed, kind).text for seed in range(6)]
    assert texts == [generate.generate(layout, 16, 3, seed, kind).text for seed in range(6)]
    assert len(set(texts)) == len(texts)


@pytest.mark.parametrize("k", [2, 4])
def test_task_pairs_stay_within_k_hops(k):
    for seed in range(4):
        made, s = drawn("random", 24, "mix", seed, k=k)
        assert s.k == k
        comm = s.comm_graph()
        hops = [nx.shortest_path_length(comm, i, j) for i, j in s.task_edges()]
        assert max(hops) <= k


def test_the_tasks_have_a_joint_solution():
    """Condition (iii)'s optimisation with no margin: some configuration satisfies every task."""
    for layout, kind, seed in [("random", "mix", 0), ("random", "mix", 1), ("random", "paper", 2),
                               ("grid", "mix", 0), ("ring", "mix", 1)]:
        s = generate.generate(layout, 8, 3, seed, kind)
        loaded = scenario.loads(s.text)
        formulas = loaded.formulas()
        margins = {(i, n): 0.0 for i, phi in formulas.items()
                   for n in range(len(stl.predicates_of(phi)))}
        x0 = {a.id: np.asarray(a.x0) for a in loaded.agents}
        value, _, _ = joint.joint_feasibility(formulas, margins, x0,
                                              {a.id: 3 for a in loaded.agents})
        assert value > 0, (layout, kind, seed)


def kinds_of(s) -> set[str]:
    found = set()
    for phi in s.formulas().values():
        found.add(type(phi).__name__)
        for pred in stl.predicates_of(phi):
            if isinstance(pred, stl.NormPredicate):
                found.add(("goal" if len(pred.agents) == 1 else "pair")
                          + ("<=" if pred.upper else ">="))
            elif isinstance(pred, stl.LinearPredicate):
                found.add("linear-" + str(len({a for a, _, _ in pred.terms})))
            else:
                found.add("not")
        found.add(f"conjuncts-{len(stl.predicates_of(phi))}")
    return found


def test_mix_draws_every_operator_and_predicate_kind():
    found = set()
    for seed in range(12):
        _, s = drawn("random", 16, "mix", seed)
        found |= kinds_of(s)
        for phi in s.formulas().values():
            assert phi.a >= 1.0   # windows start from 1 s on
    assert {"Always", "Eventually", "EventuallyAlways", "goal<=", "pair<=", "pair>=",
            "linear-1", "linear-2", "conjuncts-1", "conjuncts-2", "conjuncts-3"} <= found


def test_paper_and_goals_draw_only_their_kinds():
    for seed in range(6):
        _, s = drawn("random", 16, "paper", seed)
        for phi in s.formulas().values():
            assert isinstance(phi, stl.Always) and (phi.a, phi.b) == (4.0, 5.0)
        assert kinds_of(s) - {"Always", "conjuncts-1", "conjuncts-2", "conjuncts-3"} <= {
            "goal<=", "pair<="}
        assert s.horizon == 5.0
        _, s = drawn("random", 16, "goals", seed)
        assert not s.task_edges()
        assert kinds_of(s) & {"goal<=", "pair<=", "pair>=", "linear-1", "linear-2"} == {"goal<="}
        assert "conjuncts-2" not in kinds_of(s) and "conjuncts-3" not in kinds_of(s)


def test_random_swarms_are_sparse_heterogeneous_and_spread():
    for seed in range(8):
        made, s = drawn("random", 36, "mix", seed)
        degree = 2 * len(s.edges) / len(s.agents)
        assert 2.0 <= degree <= 3.0
        assert all(0.05 <= a.R <= 0.1 and 0.15 <= a.L <= 0.25 for a in s.agents)
        assert len({a.R for a in s.agents}) > 10
        p = np.array([a.x0[:2] for a in s.agents])
        nearest = np.sort(np.linalg.norm(p[:, None] - p[None], axis=-1), axis=1)[:, 1]
        assert 1.0 < np.median(nearest) < 4.0   # neighbours a few metres apart
        links = [np.linalg.norm(p[i - 1] - p[j - 1]) for i, j in s.edges]
        assert max(links) < 6.0                 # nearby robots communicate
        assert 0.6 * len(s.agents) <= len(s.tasks) <= len(s.agents)
        for i, phi in s.formulas().items():     # goals a few metres from the start
            for pred in stl.predicates_of(phi):
                if isinstance(pred, stl.NormPredicate) and len(pred.agents) == 1:
                    assert 2.0 <= pred.bound <= 8.0
                    assert np.linalg.norm(np.array(pred.offset) - p[i - 1]) < 6.0


@pytest.mark.parametrize("layout", ["grid", "ring", "line"])
def test_regular_swarms_link_neighbours_and_follow_a_few_leaders(layout):
    n = 12
    _, s = drawn(layout, n, "mix", 5)
    expected = {"grid": 17, "ring": 12, "line": 11}[layout]   # 4 x 3 grid: 9 + 8 links
    assert len(s.edges) == expected
    p = {a.id: np.array(a.x0[:2]) for a in s.agents}
    for i, j in s.edges:
        assert np.linalg.norm(p[i] - p[j]) == pytest.approx(
            3.0 if layout != "ring" else 2 * (n * 3 / (2 * math.pi)) * math.sin(math.pi / n),
            abs=2e-3)
    assert len(s.tasks) == n
    comm = s.comm_graph()
    leaders = [i for i, phi in s.formulas().items() if not stl.agents_of(phi) - {i}]
    assert 1 <= len(leaders) <= n // 3
    for i, j in s.task_edges():
        assert comm.has_edge(i, j)
    for phi in s.formulas().values():
        assert isinstance(phi, stl.Always) and (phi.a, phi.b) == (4.0, 5.0)


def test_the_file_says_how_it_was_generated():
    text = generate.random_scenario(10, k=4, seed=7, tasks="paper")
    assert text.startswith("# Generated by `swarm scenario random --agents 10 --k 4 --seed 7 "
                           "--tasks paper`")
    data = tomllib.loads(text)
    assert data["scenario"]["name"] == "random-10-paper-seed7"
    assert data["scenario"]["seed"] == 7 and data["scenario"]["k"] == 4
    assert {"tick", "substep", "hold", "integrator"}.isdisjoint(data["scenario"])
    assert data["coupling"] == {"gain": 0.1, "sign": -1.0, "epsilon": 1e-4}
    assert data["disturbance"] == {"amplitude": 1.5, "components": 4, "min_frequency": 0.05,
                                   "max_frequency": 1.0}


def test_generated_scenarios_design():
    """The design runs on generated swarms, and its condition (iii) holds: what the
    generator promises (the other conditions are the design's to judge)."""
    for layout, kind in [("random", "paper"), ("random", "mix"), ("grid", "mix")]:
        s = scenario.loads(generate.generate(layout, 6, 3, 1, kind).text)
        d = design.design(s)
        (iii,) = [c for c in d.checks if c.condition.startswith("(iii)")]
        assert iii.ok, iii


@pytest.mark.parametrize("args, field", [
    (("random", 1), "agents"), (("random", 0), "agents"), (("grid", True), "agents"),
    (("ring", 2.5), "agents"), (("random", 8, 1), "k"), (("line", 8, 0), "k"),
    (("random", 8, 3, -1), "seed"), (("random", 8, 3, 0, "all"), "tasks"),
    (("hexagon", 8), "layout"),
])
def test_bad_arguments_are_refused_by_name(args, field):
    with pytest.raises(ScenarioError) as exc:
        generate.generate(*args)
    assert exc.value.field == field


def test_bad_arguments_of_the_text_functions():
    with pytest.raises(ScenarioError, match="at least 2 robots"):
        generate.random_scenario(1)
    with pytest.raises(ScenarioError, match="unknown task kind 'everything'"):
        generate.random_scenario(8, tasks="everything")
    with pytest.raises(ScenarioError, match="k >= 2"):
        generate.grid_scenario(8, k=0)


# --- swarm scenario ----------------------------------------------------------------------

def run(capsys, *argv):
    code = cli.main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_cli_writes_a_loadable_file_and_refuses_to_overwrite_it(capsys, tmp_path):
    out = tmp_path / "random16.toml"
    code, stdout, err = run(capsys, "scenario", "random", "--agents", "16", "--seed", "3",
                            "--out", str(out))
    assert code == 0 and stdout == "" and "wrote" in err
    s = scenario.load(out)
    assert len(s.agents) == 16 and s.seed == 3 and s.k == 3  # k: the command's default
    assert out.read_text().startswith("# Generated by `swarm scenario random --agents 16 "
                                      "--k 3 --seed 3 ")
    first = out.read_bytes()
    code, _, err = run(capsys, "scenario", "random", "--agents", "16", "--seed", "4",
                       "--out", str(out))
    assert code == 2 and "exists" in err and "--force" in err
    assert out.read_bytes() == first  # refused: not a byte changed
    code, _, _ = run(capsys, "scenario", "random", "--agents", "16", "--seed", "4",
                     "--out", str(out), "--force")
    assert code == 0 and scenario.load(out).seed == 4 and out.read_bytes() != first


def test_cli_prints_to_stdout(capsys):
    """What it prints is the scenario asked for: a ring of six with k = 2 (each robot
    linked to the two beside it, one cycle), five robots with goal tasks (each its own
    point to reach or stay near: one robot per formula, no pair)."""
    code, stdout, _ = run(capsys, "scenario", "ring", "--agents", "6", "--k", "2")
    assert code == 0
    ring = scenario.loads(stdout)
    assert len(ring.agents) == 6 and ring.k == 2
    assert nx.is_isomorphic(ring.comm_graph(), nx.cycle_graph(6))
    code, stdout, _ = run(capsys, "scenario", "random", "--agents", "5", "--tasks", "goals")
    assert code == 0
    goals = scenario.loads(stdout)
    assert len(goals.agents) == 5 and len(goals.tasks) == 5
    assert goals.task_edges() == []  # no task names a second robot


@pytest.mark.parametrize("argv, message", [
    (("random", "--agents", "1"), "--agents: a swarm needs at least 2 robots, got 1"),
    (("grid", "--agents", "9", "--k", "1"), "--k: expected k >= 2"),
    (("line", "--agents", "9", "--seed", "-3"), "--seed: expected a seed >= 0"),
])
def test_cli_refuses_bad_numbers(capsys, argv, message):
    code, stdout, err = run(capsys, "scenario", *argv)
    assert code == 2 and stdout == ""
    assert message in err and "Traceback" not in err


@pytest.mark.parametrize("argv", [("random", "--agents", "many"), ("random",),
                                  ("random", "--agents", "8", "--tasks", "all"),
                                  ("grid", "--agents", "8", "--tasks", "mix")])
def test_cli_refuses_bad_flags(capsys, argv):
    with pytest.raises(SystemExit) as exc:
        cli.main(["scenario", *argv])
    assert exc.value.code == 2
    assert "error" in capsys.readouterr().err


def test_cli_says_when_it_cannot_write(capsys, tmp_path):
    code, _, err = run(capsys, "scenario", "line", "--agents", "4", "--out",
                       str(tmp_path / "missing" / "x.toml"))
    assert code == 2 and "cannot write" in err and "No such file" in err
    code, _, err = run(capsys, "scenario", "line", "--agents", "4", "--out", str(tmp_path),
                       "--force")
    assert code == 2 and "is a directory" in err
