"""The reference simulator reproduces the paper's case study, in both modes.

Each guarantee is measured in a run against the bounds the design computed:
Theorem 2 (every task satisfied over its window), Theorem 1 (every estimation
error inside delta, every disagreement inside rho), and the funnel (every task's
normalized error inside (-1, 0)).
"""

from __future__ import annotations

import numpy as np
import pytest

from swarm_runtime.core.errors import ScenarioError
from swarm_runtime.core import sim, stl



@pytest.fixture(scope="module")
def paper_design(paper):
    return paper[1]  # the session's design cache (conftest)


@pytest.fixture(scope="module")
def lockstep(paper_design):
    return sim.run_lockstep(paper_design)


@pytest.fixture(scope="module")
def continuous(paper_design):
    return sim.run_continuous(paper_design)


def window_masks(result, d):
    for c, agent in enumerate(result.task_agents):
        a, b = d.tasks[agent].window
        yield c, agent, (result.times >= a - 1e-9) & (result.times <= b + 1e-9)


def test_design_of_the_case_study_holds(paper_design):
    assert paper_design.ok, [str(c) for c in paper_design.failures()]


@pytest.mark.parametrize("mode", ["lockstep", "continuous"])
def test_every_task_satisfied_over_its_window(mode, request, paper_design):
    result = request.getfixturevalue(mode)
    assert result.status == 0, result.message
    for c, agent, mask in window_masks(result, paper_design):
        assert mask.sum() >= 100, "the window [4, 5] is sampled at every tick"
        assert np.all(result.rho_true[mask, c] > 0), f"phi_{agent} violated at a tick sample"
    if result.fine_times.size:  # lockstep: also at every world substep
        for c, agent in enumerate(result.task_agents):
            a, b = paper_design.tasks[agent].window
            fine = (result.fine_times >= a - 1e-9) & (result.fine_times <= b + 1e-9)
            assert fine.sum() >= 1000
            assert np.all(result.fine_rho_true[fine, c] > 0), f"phi_{agent} violated at a substep"


@pytest.mark.parametrize("mode", ["lockstep", "continuous"])
def test_true_robustness_recomputed_from_states(mode, request, paper_design):
    """The recorded robustness is the STL robustness of the recorded true states."""
    result = request.getfixturevalue(mode)
    for k in (0, 250, 450, 500):
        states = {a: result.X[k, result.ids.index(a)] for a in result.ids}
        for c, agent in enumerate(result.task_agents):
            psi = stl.non_temporal(paper_design.tasks[agent].formula)
            assert result.rho_true[k, c] == pytest.approx(stl.robustness(psi, states), abs=1e-9)


@pytest.mark.parametrize("mode", ["lockstep", "continuous"])
def test_every_estimation_error_inside_delta(mode, request):
    result = request.getfixturevalue(mode)
    ratio = np.abs(result.x_tilde) / result.delta[:, :, None]
    assert ratio.shape[1] == 90, "all 90 k-hop pairs of the case study are observed"
    assert np.all(ratio < 1.0), f"max |x~|/delta = {ratio.max()}"


@pytest.mark.parametrize("mode", ["lockstep", "continuous"])
def test_no_normalized_error_leaves_its_interval(mode, request):
    result = request.getfixturevalue(mode)
    e_obs = result.xi / result.rho[:, :, None]
    assert np.all(np.abs(e_obs) < 1.0), f"max |xi|/rho = {np.abs(e_obs).max()}"
    assert np.all((result.e_task > -1.0) & (result.e_task < 0.0))
    if result.fine_e_min.size:  # the onboard law at every substep
        assert np.all(result.fine_e_min > -1.0) and np.all(result.fine_e_max < 0.0)


def test_disagreement_recorded_from_definition_matches_M_x_tilde(lockstep, paper_design):
    """xi from eq. (10) (what the agents computed) equals M_i x~ (eq. 11), at every tick."""
    result = lockstep
    index = {p: n for n, p in enumerate(result.pairs)}
    for target, mats in paper_design.matrices.items():
        rows = [index[(j, target)] for j in mats.order]
        x_tilde = result.x_tilde[:, rows, :]
        predicted = np.einsum("ab,kbn->kan", mats.M, x_tilde)
        assert np.allclose(result.xi[:, rows, :], predicted, atol=1e-12)


def test_verdict_agrees_with_the_arrays(lockstep, paper_design):
    v = sim.verdict(lockstep, paper_design)
    assert v.ok
    for row, (c, agent, mask) in zip(v.tasks, window_masks(lockstep, paper_design)):
        assert row.agent == agent
        assert row.least_robustness <= lockstep.rho_true[mask, c].min() + 1e-12
    used = {(e.estimator, e.target) for e in v.estimates}
    assert used == {(2, 5), (2, 6), (6, 10), (8, 6), (10, 14), (13, 16)}


def test_lockstep_repeats_exactly(paper_design):
    a = sim.run_lockstep(paper_design, horizon=0.3)
    b = sim.run_lockstep(paper_design, horizon=0.3)
    assert np.array_equal(a.X, b.X) and np.array_equal(a.X_hat, b.X_hat)
    assert np.array_equal(a.U, b.U)


def test_the_two_modes_agree_and_lockstep_converges_at_first_order(paper_design):
    """The sampled-data scheme is a consistent discretisation of the paper's loop:
    below the tick the design certifies, its distance to the continuous ground truth
    halves when the tick halves. (At 10 ms, above the certified 7.1 ms, the distance is
    16 times the 5 ms one: not yet the asymptotic regime.)"""
    horizon = 1.5
    truth = sim.run_continuous(paper_design, horizon=horizon)
    errors = []
    tick = paper_design.scenario.tick
    assert tick <= paper_design.tick_certified
    for t in (tick, tick / 2):
        run = sim.run_lockstep(paper_design, horizon=horizon, tick=t, substep=tick / 20)
        idx = np.searchsorted(run.times, truth.times - 1e-9)
        errors.append(np.abs(run.X[idx, :, :2] - truth.X[:, :, :2]).max())
    assert errors[0] < 0.05, "positions within 5 cm of the ground truth at the design's tick"
    assert 1.6 < errors[0] / errors[1] < 2.5, errors


def test_modes_agree_on_the_verdict(lockstep, continuous, paper_design):
    a = sim.verdict(lockstep, paper_design)
    b = sim.verdict(continuous, paper_design)
    assert a.ok and b.ok
    for ta, tb in zip(a.tasks, b.tasks):
        scale = max(1.0, abs(tb.least_robustness))
        assert abs(ta.least_robustness - tb.least_robustness) < 0.1 * scale


def test_onboard_law_at_the_tick_is_the_input_the_agents_sent(paper_design):
    """The two-rate hold re-evaluates the same law: at t_k it gives u_i(k) back."""
    from swarm_runtime.core.dynamics import SwarmModel
    from swarm_runtime.core.node import AgentLaws, initial_agent_state
    from swarm_runtime.core.wire.protocol import Observation
    from swarm_runtime.core.physics import Plant

    s = paper_design.scenario
    model = SwarmModel.build(s.agents, s.coupling)
    world = Plant(paper_design, model)
    comm = s.comm_graph()
    laws = {i: AgentLaws(paper_design, i, model) for i in model.ids}
    states = {i: initial_agent_state(paper_design, i) for i in model.ids}
    X = np.zeros((len(model.ids), model.n))
    for r, a in enumerate(s.agents):
        X[r, : a.n] = a.x0
    for k in range(3):
        t = k * s.tick
        obs = {i: Observation(i, k, t, X[model.row(i)].copy(),
                              {j: X[model.row(j)].copy() for j in comm.neighbors(i)})
               for i in model.ids}
        msgs = {i: laws[i].publish(states[i], obs[i]) for i in model.ids}
        controls = {}
        for i in model.ids:
            states[i], controls[i] = laws[i].update(
                states[i], obs[i], {j: msgs[j] for j in comm.neighbors(i)})
        S, start, _ = world._load_holds(t, controls)
        S[world.ramp_rows] = start
        U, _, _ = world.onboard_inputs(t, X, S)
        sent = np.array([controls[i].u for i in model.ids])
        assert np.allclose(U, sent, rtol=1e-12, atol=1e-12 * np.abs(sent).max())
        X, _ = world.advance(X, t, controls)


# --- the world's two integrators ---------------------------------------------------------

AGREE = 1e-4  # [m] a tenth of a millimetre: 500 times below the lockstep's 5 cm to the
              # continuous loop (test_the_two_modes_agree...), so the choice is not the model


def test_the_two_integrators_agree_on_the_case_study(paper_design):
    """Runge-Kutta-Chebyshev (the default) and Dormand-Prince follow the same loop: both
    hold, their states a tenth of a millimetre apart at most over the whole run, and so
    their least robustness (quadratic in the positions: about 2 |p - c| times that, a few
    metres) within 1e-3."""
    designs = {m: sim.with_timing(paper_design, integrator=m) for m in ("rkc", "dopri5")}
    runs = {m: sim.run_lockstep(d) for m, d in designs.items()}
    verdicts = {m: sim.verdict(r, designs[m]) for m, r in runs.items()}
    assert all(v.ok for v in verdicts.values())
    assert {v.timing.integrator for v in verdicts.values()} == {"rkc", "dopri5"}
    for a, b in zip(verdicts["rkc"].tasks, verdicts["dopri5"].tasks):
        assert abs(a.least_robustness - b.least_robustness) < 10 * AGREE
    assert np.abs(runs["rkc"].X - runs["dopri5"].X).max() < AGREE


@pytest.mark.ci  # 64 robots to their horizon, twice
def test_on_a_stiff_swarm_rkc_holds_with_a_fraction_of_the_evaluations():
    """The generated 64-robot grid sits near its funnels' edges for seconds: the onboard
    loop's Jacobian has real eigenvalues down to about -1e5 1/s, where Dormand-Prince is
    held by its stability. Both integrators hold the verdict and agree on the states;
    RKC needs at most a fifth of the right-hand sides (measured: 71,761 against 692,450)."""
    from swarm_runtime.core import design as designs
    from swarm_runtime.core.scenarios import generate, scenario
    d = designs.design(scenario.loads(generate.grid_scenario(64)))
    assert d.ok
    runs = {m: sim.run_lockstep(d, integrator=m) for m in ("rkc", "dopri5")}
    for m, r in runs.items():
        v = sim.verdict(r, d)
        assert v.ok, (m, v.message)
        assert r.counters["onboard_funnel_violations"] == 0
    assert np.abs(runs["rkc"].X - runs["dopri5"].X).max() < 10 * AGREE
    rhs = {m: r.counters["integrator_rhs"] for m, r in runs.items()}
    assert 5 * rhs["rkc"] < rhs["dopri5"], rhs


@pytest.mark.ci  # 64 robots for 2.6 s, and a 192-column Jacobian
def test_rkc_estimates_the_spectral_radius_of_the_stiff_loop():
    """The stage count comes from the spectral radius of df/dx, which RKC's power method
    estimates. Known answer: the eigenvalues of a finite-difference Jacobian of the same
    right-hand side (physics.py's onboard inputs and rates, in numpy), at a tick of the
    64-robot grid where the loop is stiff (|lambda| about 6.6e4 1/s)."""
    from swarm_runtime.core import design as designs
    from swarm_runtime.core.kernels import contract, plant, rkc
    from swarm_runtime.core.scenarios import generate, scenario
    from swarm_runtime.core.physics import Plant
    d = designs.design(scenario.loads(generate.grid_scenario(64)))
    seen = []
    advance = Plant.advance

    def keep(self, X, t_k, controls, silent=()):
        seen[:] = [(self, X.copy(), t_k, controls)]
        return advance(self, X, t_k, controls, silent)

    Plant.advance = keep
    try:
        sim.run_lockstep(d, horizon=2.5)
    finally:
        Plant.advance = advance
    ph, X, t_k, controls = seen[0]
    S, start, slope = ph._load_holds(t_k, controls)
    S[ph.ramp_rows] = start

    def f(x):
        U, _, G = ph.onboard_inputs(t_k, x.reshape(X.shape), S.copy())
        return ph.rates(t_k, x.reshape(X.shape), U, G).ravel()

    x0, f0 = X.ravel(), f(X.ravel())
    J = np.empty((x0.size, x0.size))
    for j in range(x0.size):
        dx = 1e-7 * max(1.0, abs(x0[j]))
        J[:, j] = (f(x0 + dx * np.eye(x0.size)[j]) - f0) / dx
    radius = np.abs(np.linalg.eigvals(J)).max()
    assert radius > 1e4, "the tick is stiff"
    # The kernel's estimate at the same point (1.2 times the radius, RKC.f's margin).
    m, w, bank = ph.model, ph.disturbance, ph.bank
    N, n, q = ph.N, ph.n, bank.n_inst
    fn = f0.reshape(X.shape).copy()
    law = contract.Law(False, np.empty((N, n)), S.copy(), ph.ramp_rows, start, slope,
                       np.zeros(N, np.bool_), float(bank.eta), bank.kernel_args, ph.evaluator,
                       float(ph.u_max or 0.0))
    plant_group = contract.Plant(m.C, m.omni, m.gains, float(m.coupling_sign),
                                 float(m.coupling_epsilon), w.amp, w.freq, w.phase)
    estimate = rkc._spectral_radius(
        t_k, X.copy(), fn, np.empty((N, n)), np.zeros((N, n)), np.empty((N, n)), 0.0, t_k,
        law, plant_group, plant.work_arrays(N, n, q, m.C), np.zeros(len(contract.Counter),
                                                                    np.int64),
        contract.Options().min_step)
    assert estimate == pytest.approx(1.2 * radius, rel=0.05)


def test_an_integrator_the_world_does_not_have_is_refused(paper_design):
    with pytest.raises(ScenarioError, match="integrator: expected one of .*got 'RKC'"):
        sim.run_lockstep(paper_design, integrator="RKC", horizon=0.1)


def test_a_robot_s_speed_is_its_position_rate_and_its_other_rates_but_an_omni_heading():
    """kernels.plant.note_speeds, which the world calls at every right-hand side: an omni
    robot's heading rate (9 rad/s here) is not a speed (no law turns it), a third state
    component of a single integrator is; the first time above the limit is kept."""
    from swarm_runtime.core import kernels
    rates = np.array([[3.0, 4.0, 9.0], [1.0, 0.0, 7.0]])  # an omni robot, a 3-d integrator
    omni = np.array([True, False])
    limit = np.array([6.0, 6.0])
    record = np.empty((2, kernels.plant.SPEED_FIELDS))
    kernels.plant.clear_speeds(record)
    kernels.plant.note_speeds(rates, omni, 0.5, limit, record)
    assert record[:, 0].tolist() == [5.0, 7.0] and record[:, 1].tolist() == [0.5, 0.5]
    assert record[0, 2] == np.inf and record[1, 2:].tolist() == [0.5, 7.0]
    kernels.plant.note_speeds(2 * rates, omni, 0.75, limit, record)
    assert record[0].tolist() == [10.0, 0.75, 0.75, 10.0]
    assert record[1].tolist() == [14.0, 0.75, 0.5, 7.0]  # void from the first time
