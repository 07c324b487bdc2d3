"""Tests of core.scenarios.scenario: the case-study file, and strict loading.

Every malformed scenario must fail at load with a ScenarioError whose message (and
``.field``) names what is wrong: an unknown key, a wrong type, a missing field, an agent
that does not exist, or a graph that breaks an assumption of the paper (Assumptions 2, 4
and 6, Corollary 1). The bad files are built by editing the text of paper16.toml.
"""

from __future__ import annotations

import re

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from swarm_runtime.core.scenarios import scenario
from swarm_runtime.core import stl
from swarm_runtime.core.errors import ScenarioError, StlSyntaxError

from helpers import PAPER16  # noqa: E402 - the shared path
PAPER16_TEXT = PAPER16.read_text(encoding="utf-8")

# The sparsest graph consistent with the paper's published sets (CASE_STUDY.md).
PAPER16_EDGES = (
    (1, 2), (1, 3), (2, 3), (3, 4), (3, 5), (5, 6), (5, 9), (6, 9), (6, 7), (7, 8),
    (9, 10), (9, 12), (10, 11), (11, 12), (11, 13), (12, 13), (13, 14), (14, 15), (14, 16),
    (15, 16),
)

# The bounds of each task's conjuncts, in text order, as the paper prints phi_1..phi_16.
PAPER_BOUNDS = {
    1: [7.05, 26.75, 70.05],
    2: [70.05, 70.05, 70.05],
    3: [7.05],
    4: [26.75],
    **{i: [70.04] for i in (5, 6, 7, 8, 9, 11, 13, 14, 15)},
    10: [70.04, 70.04],
    12: [70.04, 70.04],
    16: [7.05],
}


def edit(pattern: str, replacement: str, text: str = PAPER16_TEXT) -> str:
    """paper16.toml with exactly one match of ``pattern`` (a multi-line regex) replaced."""
    new, count = re.subn(pattern, replacement, text, count=1, flags=re.MULTILINE)
    assert count == 1, f"pattern {pattern!r} not found: the test no longer edits anything"
    return new


def load_error(text: str) -> ScenarioError:
    with pytest.raises(ScenarioError) as info:
        scenario.loads(text)
    return info.value


@pytest.fixture(scope="module")
def paper16():
    return scenario.load(PAPER16)


# --------------------------------------------------------------------------------------
# The case study
# --------------------------------------------------------------------------------------


def test_paper16_loads(paper16):
    assert paper16.name == "paper16"
    assert paper16.agent_ids == tuple(range(1, 17))
    assert all(a.model == "omni" and a.n == 3 for a in paper16.agents)
    assert len(paper16.edges) == 20
    assert {frozenset(e) for e in paper16.edges} == {frozenset(e) for e in PAPER16_EDGES}
    assert len(paper16.tasks) == 16
    assert sorted(t.agent for t in paper16.tasks) == list(range(1, 17))
    assert paper16.k == 3 and paper16.k_value == 3
    assert paper16.relay is True


def test_paper16_formulas_have_the_paper_bounds_and_window(paper16):
    formulas = paper16.formulas()
    assert sorted(formulas) == list(range(1, 17))
    seen = set()
    for agent, phi in formulas.items():
        assert isinstance(phi, stl.Always)
        assert (phi.a, phi.b) == (4.0, 5.0)
        assert stl.window(phi) == (4.0, 5.0)
        preds = stl.predicates_of(phi)
        assert all(isinstance(p, stl.NormPredicate) and p.upper for p in preds)
        assert all(p.agents[0] == agent for p in preds)
        assert [p.bound for p in preds] == PAPER_BOUNDS[agent]
        seen.update(p.bound for p in preds)
    assert seen == {7.05, 26.75, 70.05, 70.04}
    # The individual targets of phi_1, phi_3 and phi_16.
    assert stl.predicates_of(formulas[1])[0].offset == (0.0, 2.0)
    assert stl.predicates_of(formulas[3])[0].offset == (-1.175, -1.618)
    assert stl.predicates_of(formulas[16])[0].offset == (-1.175, -1.618)


def test_paper16_validates_again_unchanged_and_k_auto_is_its_3(paper16):
    scenario.validate(paper16)  # raises on a broken assumption
    auto = paper16.replace(k="auto")
    scenario.validate(auto)
    assert auto.k_value == 3 == paper16.k_value


# --------------------------------------------------------------------------------------
# Strict loading: each bad file fails at load, naming the field or the agents
# --------------------------------------------------------------------------------------

# (id, edited text, expected .field, substrings the message must contain)
BAD_FILES = [
    ("unknown top-level table",
     PAPER16_TEXT + "\n[extras]\nanswer = 42\n", None, ["extras"]),
    ("unknown key in [scenario]",
     edit(r"^seed = 1$", 'seed = 1\ncolour = "red"'), None, ["colour"]),
    ("unknown key in an agent",
     edit(r"^id = 3$", "id = 3\nwheels = 4"), "agents[2]", ["wheels"]),
    ("unknown key in [graph]",
     edit(r"^\[graph\]$", "[graph]\nnodes = 16"), "graph", ["nodes"]),
    ("unknown key in a task funnel",
     edit(r'^formula = "G\[4,5\]\(\|p4 - p3\|\^2 <= 26.75\)"$',
          'formula = "G[4,5](|p4 - p3|^2 <= 26.75)"\n[tasks.funnel]\ngamma = 1.0'),
     "tasks[3].funnel", ["gamma"]),
    ("string where a number is expected",
     edit(r"^eta = 2.0", 'eta = "sharp"'), "eta", ["number", "sharp"]),
    ("string in x0",
     edit(r"^x0 = \[1.35, 4.86, -2.86\]$", 'x0 = [1.35, "4.86", -2.86]'),
     "agents[2].x0[1]", ["number"]),
    ("bool where an integer is expected",
     edit(r"^seed = 1$", "seed = true"), "seed", ["integer", "True"]),
    ("float where an integer is expected",
     edit(r"^seed = 1$", "seed = 1.5"), "seed", ["integer", "1.5"]),
    ("float agent id",
     edit(r"^id = 3$", "id = 3.0"), "agents[2].id", ["integer"]),
    ("bool where a number is expected",
     edit(r"^horizon = 5.0", "horizon = true"), "horizon", ["number"]),
    ("missing x0",
     edit(r"^x0 = \[1.35, 4.86, -2.86\]\n", ""), "agents[2].x0", ["required"]),
    ("missing formula",
     edit(r'^formula = "G\[4,5\]\(\|p4 - p3\|\^2 <= 26.75\)"\n', ""),
     "tasks[3].formula", ["required"]),
    ("missing [scenario] name",
     edit(r'^name = "paper16"\n', ""), "name", ["required"]),
    ("task assigned to a missing agent",
     edit(r"^agent = 4$", "agent = 44"), "tasks[3].agent", ["44"]),
    ("formula naming a missing agent",
     edit(r"\|p4 - p3\|", "|p4 - p33|"), "tasks[3].formula", ["33"]),
    ("edge naming a missing agent",
     edit(r"\[15, 16\],\n\]", "[15, 16], [16, 17],\n]"), "graph.edges[20]", ["17"]),
    ("self-loop edge",
     edit(r"\[15, 16\],\n\]", "[15, 16], [16, 16],\n]"), "graph.edges[20]", ["16"]),
    ("duplicate agent id",
     edit(r"^id = 16$", "id = 15"), "agents[15].id", ["15"]),
    ("two tasks for one agent",
     edit(r"^agent = 4$", "agent = 3"), "tasks[3].agent", ["3"]),
    ("x0 of the wrong length",
     edit(r"^x0 = \[1.35, 4.86, -2.86\]$", "x0 = [1.35, 4.86]"), "agents[2].x0", ["3"]),
    ("negative wheel radius",
     edit(r"^R = 0.094$", "R = -0.094"), "agents[2].R", ["-0.094"]),
    ("negative disturbance amplitude",
     edit(r"^amplitude = 1.5$", "amplitude = -1.5"), "disturbance.amplitude", ["-1.5"]),
    ("k too small for Corollary 1",
     edit(r"^k = 3$", "k = 2"), "k", ["Corollary 1", "3"]),
    ("k = 1",
     edit(r"^k = 3$", "k = 1"), "k", ["3"]),
    ("k = 0",
     edit(r"^k = 3$", "k = 0"), "k", ["0"]),
    ('k = "bogus"',
     edit(r"^k = 3$", 'k = "bogus"'), "k", ["bogus", "auto"]),
    ("k a float",
     edit(r"^k = 3$", "k = 3.0"), "k", ["3.0"]),
    ("negative tick",
     edit(r"^tick = 0.01 ", "tick = -0.01 "), "tick", ["-0.01"]),
    ("zero horizon",
     edit(r"^horizon = 5.0", "horizon = 0.0"), "horizon", ["0.0"]),
    ("infinite horizon",
     edit(r"^horizon = 5.0", "horizon = inf"), "horizon", ["finite"]),
    ("substep longer than the tick",
     edit(r"^substep = 0.001 ", "substep = 0.1 "), "substep", ["0.1", "tick"]),
    ("unknown hold mode",
     edit(r'^hold = "onboard"', 'hold = "foh"'), "hold", ["foh", "onboard", "zoh"]),
    ("unknown integrator",
     edit(r'^hold = "onboard"', 'hold = "onboard"\nintegrator = "euler"'), "integrator",
     ["euler", "dopri5", "rkc"]),
    ("relay not a bool",
     edit(r"^relay = true", 'relay = "yes"'), "relay", ["yes"]),
    ("non-temporal task",
     edit(r'"G\[4,5\]\(\|p4 - p3\|\^2 <= 26.75\)"', '"|p4 - p3|^2 <= 26.75"'),
     "tasks[3].formula", ["temporal"]),
    ("negative reader head",
     PAPER16_TEXT + "\n[design]\nreader_head = -1.0\n", "design.reader_head", ["-1.0", ">= 0"]),
    ("anchor radius zero",
     PAPER16_TEXT + "\n[design]\nanchor_radius = 0.0\n", "design.anchor_radius", ["0.0", "> 0"]),
    ("negative seed",
     edit(r"^seed = 1$", "seed = -1"), "seed", ["-1", "0..2^63-1"]),
    ("a horizon of more ticks than a run keeps",
     edit(r"^horizon = 5.0", "horizon = 1e6"), "horizon", ["ticks", "1,000,000"]),
    ("an overflowing horizon",
     edit(r"^horizon = 5.0", "horizon = 1e308"), "horizon", ["ticks"]),
    ("a million disturbance components",
     edit(r"^components = 4$", "components = 1000000"), "disturbance.components",
     ["1000000", "1..64"]),
    ("a tick longer than the horizon",
     edit(r"^tick = 0.01 ", "tick = 10.0 "), "tick", ["10", "horizon"]),
    ("more integration steps per tick than are taken",
     edit(r"^substep = 0.001 ", "substep = 0.000001 "), "substep", ["10,000", "1,000"]),
    ("a substep that does not divide the tick",
     edit(r"^substep = 0.001 ", "substep = 0.0003 "), "substep", ["whole number"]),
    ("a link listed twice",
     edit(r"\[15, 16\],\n\]", "[15, 16], [16, 15],\n]"), "graph.edges[20]", ["twice"]),
    ("a wheel radius of 1e300 m",
     edit(r"^R = 0.094$", "R = 1e300"), "agents[2].R", ["1e+300", "at most 10 m"]),
    ("a start at 1e308 m",
     edit(r"^x0 = \[1.35, 4.86, -2.86\]$", "x0 = [1e308, 4.86, -2.86]"), "agents[2].x0",
     ["1e+308", "1e+06"]),
    ("a task of 'true' alone",
     edit(r'"G\[4,5\]\(\|p4 - p3\|\^2 <= 26.75\)"', '"G[4,5](true)"'),
     "tasks[3].formula", ["at least one predicate"]),
    ("a squared distance below a negative bound",
     edit(r'"G\[4,5\]\(\|p4 - p3\|\^2 <= 26.75\)"', '"G[4,5](|p4 - [0, 0]|^2 <= -1)"'),
     "tasks[3].formula", ["-1", "never true", "positive"]),
    ("a squared distance above a negative bound",
     edit(r'"G\[4,5\]\(\|p4 - p3\|\^2 <= 26.75\)"', '"G[4,5](|p4 - p3|^2 >= -2)"'),
     "tasks[3].formula", ["-2", "always true"]),
    ("a coupling epsilon of 0 (f_i is 0/0 where two robots meet)",
     edit(r"^epsilon = 1e-4$", "epsilon = 0.0"), "coupling.epsilon", ["0.0", "> 0"]),
    ("a negative coupling epsilon",
     edit(r"^epsilon = 1e-4$", "epsilon = -1e-4"), "coupling.epsilon", ["-0.0001"]),
    ("a coupling gain that is not a number",
     edit(r"^gain = 0.1$", "gain = nan"), "coupling.gain", ["nan", "finite"]),
    ("observer bound for an estimate nobody runs",
     PAPER16_TEXT + "\n[design]\n[[design.observers]]\nestimator = 1\ntarget = 2\n",
     "design.observers[0]", ["1", "2"]),
]


@pytest.mark.parametrize("text, field, words", [c[1:] for c in BAD_FILES],
                         ids=[c[0] for c in BAD_FILES])
def test_bad_file_fails_at_load_naming_the_field(text, field, words):
    error = load_error(text)
    if field is not None:
        assert error.field == field
        assert str(error).startswith(f"{field}: ")
    for word in words:
        assert word in str(error)


def test_a_file_that_is_not_utf8_is_named(tmp_path):
    bad = tmp_path / "latin1.toml"
    bad.write_bytes(PAPER16_TEXT.replace("paper16", "caf\u00e9").encode("latin-1"))
    with pytest.raises(ScenarioError, match="latin1.toml: not UTF-8 text"):
        scenario.load(bad)


def test_disconnected_graph_fails_naming_the_components():
    # Without the link 13-14 the cluster {14, 15, 16} is cut off (Assumption 2).
    error = load_error(edit(r"\[13, 14\], ", ""))
    assert error.field is not None and error.field.endswith("edges")
    assert "Assumption 2" in str(error)
    assert "[14, 15, 16]" in str(error)
    assert "[1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13]" in str(error)


def test_cyclic_task_graph_fails_naming_the_cycle():
    # phi_9 made to depend on p5 while phi_5 depends on p9: the cycle 5 -> 9 -> 5.
    error = load_error(edit(r"\|p9 - p10\|", "|p9 - p5|"))
    assert error.field == "tasks"
    assert "Assumption 4" in str(error)
    cycle = str(error).split("cycle", 1)[1].split("(")[0]
    assert {int(n) for n in re.findall(r"\d+", cycle)} == {5, 9}


def test_intra_cluster_task_without_link_fails_naming_the_agents():
    # phi_1 also on p4: 1 and 4 are both in V_1 = {1, 2, 3, 4} but share no link.
    error = load_error(edit(r"\|p1 - p3\|\^2 <= 70.05\)",
                            "|p1 - p3|^2 <= 70.05 & |p1 - p4|^2 <= 26.75)"))
    assert error.field == "tasks"
    assert "Assumption 6" in str(error)
    assert "agent 1" in str(error) and "agent 4" in str(error)
    assert "[1, 2, 3, 4]" in str(error)


def test_key_of_another_table_in_scenario_is_rejected():
    # [scenario] holds name, k, relay, eta, horizon, tick, substep, hold, seed and
    # description; the edges live in [graph]. A second `edges` in [scenario] must not be
    # accepted and then silently overridden by [graph].edges.
    error = load_error(edit(r"^seed = 1$", "seed = 1\nedges = [[1, 2]]"))
    assert "edges" in str(error)


@pytest.mark.parametrize("formula, column", [
    ("G[4,5](|p4 - p3|^2 = 26.75)", 20),   # '=' is not a comparison
    ("G[4,5](|p4 - p3|^2 <= 26.75", 28),   # ')' missing at the end of input
    ("G[4,5](|p4 - q3|^2 <= 26.75)", 14),  # unknown identifier
    ("G[5,4](|p4 - p3|^2 <= 26.75)", 2),   # a > b
])
def test_stl_syntax_error_names_the_formula_and_column(formula, column):
    text = edit(r'"G\[4,5\]\(\|p4 - p3\|\^2 <= 26.75\)"', f'"{formula}"')
    with pytest.raises(StlSyntaxError) as info:
        scenario.loads(text)
    assert info.value.field == "tasks[3].formula"
    assert info.value.column == column
    assert info.value.text == formula
    assert f"column {column}" in str(info.value)


def test_invalid_toml():
    error = load_error(edit(r"^\[graph\]$", "[graph"))
    assert "TOML" in str(error)
    assert error.field == "<string>"


def test_invalid_toml_from_a_file_names_the_file(tmp_path):
    path = tmp_path / "broken.toml"
    path.write_text(PAPER16_TEXT.replace("[graph]", "[graph", 1), encoding="utf-8")
    with pytest.raises(ScenarioError, match="TOML") as info:
        scenario.load(path)
    assert info.value.field == str(path)


def test_missing_file(tmp_path):
    with pytest.raises(ScenarioError) as info:
        scenario.load(tmp_path / "absent.toml")
    assert info.value.field == str(tmp_path / "absent.toml")


def test_missing_scenario_table():
    error = load_error(edit(r"^\[scenario\]$", "[scenarios]"))
    assert error.field == "scenario"


def test_scenario_error_is_a_value_error():
    with pytest.raises(ValueError):
        scenario.loads(edit(r"^k = 3$", "k = 2"))


# --------------------------------------------------------------------------------------
# A small single-integrator scenario; k = "auto" is Corollary 1's value
# --------------------------------------------------------------------------------------


def path_scenario(n: int, task_pairs, k: str = '"auto"') -> str:
    """n single integrators on the path 1 - 2 - ... - n, with one task per listed pair."""
    lines = ["[scenario]", 'name = "path"', f"k = {k}", "horizon = 2.0", "",
             "[graph]", f"edges = {[[i, i + 1] for i in range(1, n)]}", ""]
    for i in range(1, n + 1):
        lines += ["[[agents]]", f"id = {i}", 'model = "single_integrator"',
                  f"x0 = [{float(i)}, 0.0]", ""]
    for i, j in task_pairs:
        lines += ["[[tasks]]", f"agent = {i}", f'formula = "G[1,2](|p{i} - p{j}|^2 <= 9)"', ""]
    return "\n".join(lines)


def test_four_agent_single_integrator_scenario_with_auto_k():
    s = scenario.loads(path_scenario(4, [(1, 4), (2, 3)]))
    assert s.agent_ids == (1, 2, 3, 4)
    assert all(a.model == "single_integrator" and a.n == 2 for a in s.agents)
    assert s.agent(4).x0 == (4.0, 0.0)
    assert s.k == "auto"
    assert s.k_value == 3  # D_14 = 3 on the path
    assert set(s.task_graph().edges) == {(1, 4), (2, 3)}
    # The defaults of the schema hold.
    assert (s.relay, s.tick, s.substep, s.hold) == (True, 0.01, 0.001, "onboard")


def test_auto_k_is_two_when_no_task_needs_more():
    assert scenario.loads(path_scenario(4, [(1, 3), (2, 3)])).k_value == 2
    assert scenario.loads(path_scenario(4, [(2, 3)])).k_value == 2


def test_explicit_k_below_corollary1_fails_and_above_loads():
    error = load_error(path_scenario(4, [(1, 4)], k="2"))
    assert error.field == "k" and "3" in str(error)
    assert scenario.loads(path_scenario(4, [(1, 4)], k="5")).k_value == 5


@settings(max_examples=25, deadline=None)
@given(n=st.integers(2, 9), data=st.data())
def test_auto_k_is_the_longest_estimated_distance_on_a_path(n, data):
    pairs = [(i, j) for i in range(1, n + 1) for j in range(1, n + 1) if i < j]
    chosen = data.draw(st.lists(st.sampled_from(pairs), min_size=1, max_size=4,
                                       unique_by=lambda p: p[0]))
    s = scenario.loads(path_scenario(n, chosen))
    assert s.k_value == max([2, *(j - i for i, j in chosen if j - i > 1)])


def test_single_integrator_x0_must_match_dim():
    text = path_scenario(4, [(2, 3)]).replace("x0 = [3.0, 0.0]", "x0 = [3.0, 0.0, 1.0]", 1)
    error = load_error(text)
    assert error.field == "agents[2].x0"


# --------------------------------------------------------------------------------------
# validate() on a scenario changed in code
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize("changes, field", [
    ({"tick": -1}, "tick"),
    ({"tick": 0.0}, "tick"),
    ({"substep": 0.5}, "substep"),
    ({"horizon": -5.0}, "horizon"),
    ({"hold": "sample"}, "hold"),
    ({"integrator": "RK4"}, "integrator"),
    ({"k": 2}, "k"),
    ({"k": "three"}, "k"),
    ({"edges": ((1, 2), (2, 3))}, "graph.edges"),
])
def test_validate_after_replace(paper16, changes, field):
    changed = paper16.replace(**changes)
    with pytest.raises(ScenarioError) as info:
        scenario.validate(changed)
    assert info.value.field == field
    scenario.validate(paper16)  # the original is untouched (frozen dataclasses)
