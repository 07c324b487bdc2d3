"""Tests of swarm_runtime.laws: the funnel law of Theorem 2 and its FunnelBank.

The bank's terms are checked against an independent evaluation of eqs. 33-34 through
``stl`` and ``design`` and against finite differences, the law's sign in a small closed
loop. The observer of eqs. (10)-(18) is in test_laws_observer.py.
"""

from __future__ import annotations


import numpy as np
import pytest

from swarm_runtime.core import design as designs
from swarm_runtime.core.scenarios import scenario as scenarios
from swarm_runtime.core import stl
from swarm_runtime.core.dynamics import SwarmModel
from swarm_runtime.core.laws import FunnelBank, TaskInstance, control_input
from swarm_runtime.core.node import AgentLaws, initial_agent_state
from swarm_runtime.core.wire.protocol import Observation

# `paper` (the case study and its design) is the session fixture of conftest.py.


# --------------------------------------------------------------------------------------
# FunnelBank: the terms of eq. (34)
# --------------------------------------------------------------------------------------

BRANCHES = """
[scenario]
name = "branches"
k = "auto"
eta = 3.0
horizon = 3.0
seed = 4

[graph]
edges = [[1, 2], [2, 3], [3, 4]]

# Agent 1 reads 2 (a neighbour) and 3 (two hops: estimated). Its conjuncts cover a linear
# predicate on an estimated non-position component, a negated norm predicate (lower kind)
# on known and on estimated agents, a pair predicate where the owner is the second agent,
# and a negated linear predicate.
[[tasks]]
agent = 1
formula = "G[2,3](x1[0] + 0.5*x3[2] - x2[1] >= -4 & !(|p1 - p2|^2 <= 0.25) & |p3 - p1 - [-1, 0]|^2 <= 9 & !(x1[1] + x3[0] >= 6) & !(|p1 - p3|^2 <= 0.5))"

[[tasks]]
agent = 3
formula = "F[1,2](|p3 - p4|^2 >= 1 & |p3 - [1, 1]|^2 <= 16)"
[tasks.funnel]
t_star = 1.5

[[agents]]
id = 1
model = "single_integrator"
dim = 2
x0 = [0.0, 0.0]

[[agents]]
id = 2
model = "single_integrator"
dim = 2
x0 = [1.0, 0.5]

[[agents]]
id = 3
model = "single_integrator"
dim = 3
x0 = [2.0, 0.0, 0.3]

[[agents]]
id = 4
model = "single_integrator"
dim = 3
x0 = [3.0, 1.0, -0.2]
"""  # noqa: E501 - agent 1's formula: a TOML string is one line


@pytest.fixture(scope="module")
def branches():
    s = scenarios.loads(BRANCHES)
    return s, designs.design(s)


def _task_bank(d, task, n):
    rows = {a: r for r, a in enumerate(task.known + task.estimated)}
    return FunnelBank(d, [TaskInstance(task, a, rows) for a in task.known], n), rows


def _near_initial(d, task, rows, n, rng, scale):
    x0 = designs.initial_states(d.scenario)
    S = np.zeros((len(rows), n))
    for a, r in rows.items():
        base = x0[a] if a in task.known else d.initial_estimates[(task.agent, a)]
        S[r, : base.shape[0]] = base + rng.normal(scale=scale, size=base.shape[0])
    return S


def _states(S, rows, dims):
    return {a: S[r, : dims[a]].copy() for a, r in rows.items()}


def _check_bank_against_stl(d, times, seed, samples, scale):
    """Compare every bank term with the independent evaluation; return (#compared, #total)."""
    s = d.scenario
    dims = {a.id: a.n for a in s.agents}
    n = max(dims.values())
    rng = np.random.default_rng(seed)
    compared = total = 0
    for i, task in d.tasks.items():
        bank, rows = _task_bank(d, task, n)
        psi = stl.non_temporal(task.formula)
        for t in times:
            Gamma_bar = d.Gamma_bar(i, t)
            for _ in range(samples):
                S = _near_initial(d, task, rows, n, rng, scale)
                terms, rho_bar, G_bar, e = bank.evaluate(S, t)
                states = _states(S, rows, dims)
                rho_expected = stl.smooth_robustness(psi, states, d.eta)
                assert rho_bar == pytest.approx(np.full(len(task.known), rho_expected),
                                                rel=1e-12, abs=1e-12)
                assert G_bar == pytest.approx(np.full(len(task.known), Gamma_bar), rel=1e-12)
                e_expected = (rho_expected - task.rho_max) / Gamma_bar
                assert e == pytest.approx(np.full(len(task.known), e_expected), rel=1e-10)
                total += 1
                if not -1.0 < e_expected < 0.0:
                    continue
                compared += 1
                eps = np.log(-(e_expected + 1) / e_expected)        # T_psi, eq. (33)
                J = -1.0 / (e_expected * (e_expected + 1))          # J_psi
                grad = stl.robustness_gradient(psi, states, d.eta)
                for m, inst in enumerate(bank.instances):
                    a = inst.target
                    expected = grad[a] * J * eps / Gamma_bar
                    np.testing.assert_allclose(terms[m, : dims[a]], expected,
                                               rtol=1e-9, atol=1e-12)
                    assert np.all(terms[m, dims[a]:] == 0.0)
    return compared, total


def test_funnel_bank_terms_match_the_paper_for_every_task_of_paper16(paper):
    _, d = paper
    compared, total = _check_bank_against_stl(d, times=(0.0, 0.1, 0.2, 4.5), seed=3,
                                              samples=4, scale=0.2)
    # Most sampled states lie inside their funnel, so most terms were compared.
    assert compared >= 0.8 * total


def test_funnel_bank_terms_match_the_paper_on_every_predicate_branch(branches):
    s, d = branches
    kinds = {c.kind for t in d.tasks.values() for c in t.conjuncts}
    assert kinds == {"upper", "lower", "linear"}
    preds = stl.predicates_of(stl.non_temporal(d.tasks[1].formula))
    assert any(isinstance(p, stl.Not) and isinstance(p.predicate, stl.NormPredicate)
               for p in preds)
    assert any(isinstance(p, stl.Not) and isinstance(p.predicate, stl.LinearPredicate)
               for p in preds)
    assert d.tasks[1].estimated == (3,)
    compared, total = _check_bank_against_stl(d, times=(0.0, 0.05), seed=5, samples=8,
                                              scale=0.05)
    assert compared >= 0.8 * total


@pytest.mark.parametrize("which", ["paper", "branches"])
def test_funnel_bank_gradient_matches_finite_differences(which, request):
    _, d = request.getfixturevalue(which)
    dims = {a.id: a.n for a in d.scenario.agents}
    n = max(dims.values())
    rng = np.random.default_rng(11)
    h = 1e-5
    for task in d.tasks.values():
        bank, rows = _task_bank(d, task, n)
        psi = stl.non_temporal(task.formula)
        S = _near_initial(d, task, rows, n, rng, 0.3)
        terms, _, G_bar, e = bank.evaluate(S, 0.0)
        grad = stl.robustness_gradient(psi, _states(S, rows, dims), d.eta)
        for m, inst in enumerate(bank.instances):
            a, r = inst.target, rows[inst.target]
            fd = np.zeros(dims[a])
            for comp in range(dims[a]):
                Sp, Sm = S.copy(), S.copy()
                Sp[r, comp] += h
                Sm[r, comp] -= h
                fd[comp] = (bank.evaluate(Sp, 0.0)[1][m] - bank.evaluate(Sm, 0.0)[1][m]) / (2 * h)
            np.testing.assert_allclose(grad[a], fd, rtol=1e-6, atol=1e-6)
            # The bank's own gradient: term / (J eps / Gamma_bar).
            ee = e[m]
            if not -1.0 < ee < 0.0:
                continue
            coeff = -1.0 / (ee * (ee + 1)) * np.log(-(ee + 1) / ee) / G_bar[m]
            if abs(coeff) > 1e-3:
                np.testing.assert_allclose(terms[m, : dims[a]] / coeff, fd, rtol=1e-6, atol=1e-6)


def test_funnel_bank_batches_all_tasks_like_separate_banks(paper):
    """One bank over every task instance of the swarm gives the per-task values."""
    s, d = paper
    n = 3
    rng = np.random.default_rng(8)
    x0 = designs.initial_states(s)
    # Source layout: one row per true state, then one row per (owner, estimated) pair.
    layout = {("x", a): r for r, a in enumerate(s.agent_ids)}
    for i, task in d.tasks.items():
        for a in task.estimated:
            layout[("est", i, a)] = len(layout)
    S = np.zeros((len(layout), n))
    for key, r in layout.items():
        base = x0[key[1]] if key[0] == "x" else d.initial_estimates[(key[1], key[2])]
        S[r] = base + rng.normal(scale=0.2, size=n)
    instances, expected = [], []
    for i, task in d.tasks.items():
        sources = {a: layout[("x", a)] for a in task.known}
        sources |= {a: layout[("est", i, a)] for a in task.estimated}
        own, rows = _task_bank(d, task, n)
        S_own = np.zeros((len(rows), n))
        for a, r in rows.items():
            S_own[r] = S[sources[a]]
        values = own.evaluate(S_own, 0.7)
        for m, a in enumerate(task.known):
            instances.append(TaskInstance(task, a, sources))
            expected.append([v[m] for v in values])
    batch = FunnelBank(d, instances, n).evaluate(S, 0.7)
    for m, exp in enumerate(expected):
        np.testing.assert_allclose(batch[0][m], exp[0], rtol=1e-12, atol=1e-15)
        for q in (1, 2, 3):
            assert batch[q][m] == pytest.approx(exp[q], rel=1e-12)


# --------------------------------------------------------------------------------------
# Theorem 2: the sign of the law
# --------------------------------------------------------------------------------------

ASCENT = """
[scenario]
name = "ascent"
eta = 2.0
horizon = 3.0
seed = 2

[graph]
edges = [[1, 2]]

[[tasks]]
agent = 1
formula = "G[2,3](|p1 - [2, 1]|^2 <= 1)"

[[tasks]]
agent = 2
formula = "G[2,3](|p2 - [-2, 0]|^2 <= 2)"

[[agents]]
id = 1
model = "omni"
R = 0.08
L = 0.2
x0 = [-1.0, -1.5, 0.7]

[[agents]]
id = 2
model = "omni"
R = 0.06
L = 0.18
x0 = [0.5, 0.5, -2.0]
"""


def test_control_input_ascends_the_robustness_of_a_point_task():
    """u = -g^T d rho/dx Gamma^-1 J eps: d rho/dt = -(J eps / Gamma) |g^T grad|^2 (no drift, no w).

    eps = T_psi(e) < 0 for e < -1/2 (far below rho_max): the law climbs; eps > 0 for
    e in (-1/2, 0) (close to rho_max): it backs off, keeping rho below rho_max.
    """
    s = scenarios.loads(ASCENT)
    d = designs.design(s)
    assert d.ok, d.failures()
    model = SwarmModel.build(s.agents, s.coupling)
    task = d.tasks[1]
    assert task.known == (1,) and task.estimated == ()
    bank, rows = _task_bank(d, task, model.n)
    psi = stl.non_temporal(task.formula)
    laws = AgentLaws(d, 1, model)
    state = initial_agent_state(d, 1)
    x0 = designs.initial_states(s)
    rng = np.random.default_rng(1)
    climbs = backs_off = 0
    for _ in range(40):
        x = x0[1] + np.array([*rng.normal(scale=1.5, size=2), rng.uniform(-np.pi, np.pi)])
        t = float(rng.uniform(0.0, 1.0))
        terms, rho_bar, G_bar, e = bank.evaluate(x[None, :], t)
        if not -1.0 < e[0] < 0.0:
            continue
        g = model.input_matrix_of(model.row(1), x)
        u = control_input(g, terms[0])
        # The agent's own tick computes the same input (agent 1 has no cluster mates).
        obs = Observation(1, 0, t, x, {2: x0[2]})
        other = AgentLaws(d, 2, model)
        msg = other.publish(initial_agent_state(d, 2), Observation(2, 0, t, x0[2], {1: x}))
        _, control = laws.update(state, obs, {2: msg})
        np.testing.assert_allclose(control.u, u, rtol=1e-12, atol=1e-15)
        h = 1e-6 / max(1.0, float(np.linalg.norm(g @ u)))
        step = stl.smooth_robustness(psi, {1: x + h * (g @ u)}, d.eta) - rho_bar[0]
        grad = stl.robustness_gradient(psi, {1: x}, d.eta)[1]
        eps = np.log(-(e[0] + 1) / e[0])
        J = -1.0 / (e[0] * (e[0] + 1))
        rate = -(J * eps / G_bar[0]) * float(np.sum((g.T @ grad) ** 2))
        assert step / h == pytest.approx(rate, rel=1e-3, abs=1e-9)
        if e[0] < -0.5:
            assert step > 0
            climbs += 1
        elif e[0] > -0.5:
            assert step < 0
            backs_off += 1
    assert climbs >= 5 and backs_off >= 1


def test_saturation_scales_each_input_to_the_bound_and_keeps_its_direction():
    # With g = I the law gives u = -terms; the bound scales it down and keeps its direction.
    u = np.array([[3.0, 4.0, 0.0], [0.3, 0.4, 0.0], [0.0, 0.0, 0.0]])
    out = np.array([control_input(np.eye(3), -row, 1.0) for row in u])
    assert np.allclose(np.linalg.norm(out, axis=1), [1.0, 0.5, 0.0])
    assert np.allclose(out[0], u[0] / 5.0) and np.array_equal(out[1], u[1])
    assert np.array_equal(control_input(np.eye(3), -u[0], None), u[0])


def test_a_bad_actuator_bound_fails_at_load():
    from swarm_runtime.core.scenarios import scenario
    from swarm_runtime.core.errors import ScenarioError
    from helpers import PAPER16  # the shared path
    text = PAPER16.read_text()
    with pytest.raises(ScenarioError) as info:
        scenario.loads(text.replace("seed = 1\n", "seed = 1\nu_max = -2.0\n", 1))
    assert info.value.field == "scenario.u_max" and "u_max must be" in str(info.value)
