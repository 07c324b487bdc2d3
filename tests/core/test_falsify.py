"""The adversary: the disturbance kinds within their bound (Assumption 1 (iii)), the initial
estimates in the worst direction (Assumption 10), and ``swarm falsify``'s search and its
worst case, which ``swarm sim`` runs again to the same margins."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from swarm_runtime import cli
from swarm_runtime.core import falsify, kernels, sim
from swarm_runtime.core.scenarios import generate, scenario, scenario_toml
from swarm_runtime.core.design import design
from swarm_runtime.core.dynamics import Disturbance
from swarm_runtime.core.errors import ScenarioError
from swarm_runtime.core.scenarios.scenario import DisturbanceSpec, PiecewiseValues
from swarm_runtime.runtime import design_file

from helpers import RING4_PATH as RING4  # noqa: E402 - the shared paths


def ring4(**disturbance) -> scenario.Scenario:
    s = scenario.load(RING4)
    return s.replace(disturbance=dataclasses.replace(s.disturbance, **disturbance))


# --- the kinds within their bound ---------------------------------------------------------

@settings(max_examples=200, deadline=None)
@given(amplitude=st.floats(0.0, 10.0), saturation=st.floats(1e-6, 10.0),
       seed=st.integers(0, 2 ** 32), t=st.floats(0.0, 100.0),
       scale=st.floats(1e-6, 1e6))
def test_adversarial_field_is_bounded_by_the_amplitude(amplitude, saturation, seed, t, scale):
    """|w_ic| <= amplitude for any state and input, so at every right-hand side of any run."""
    rng = np.random.default_rng(seed)
    for kind in ("adversarial", "adversarial-observer"):
        spec = DisturbanceSpec(amplitude=amplitude, kind=kind, saturation=saturation)
        w = Disturbance(spec, seed % 1000, (1, 2, 3), [3, 2, 3], 3, tick=0.01, horizon=5.0)
        U = scale * rng.normal(size=(3, 3))
        G = rng.normal(size=(3, 3, 3))
        out = w(t, U, G)
        assert np.all(np.abs(out) <= amplitude)
        assert np.all(out[1, 2:] == 0.0)  # the padding of a smaller state stays 0


class _Recording:
    """A disturbance that keeps every w it gives."""

    def __init__(self, field):
        self.field, self.feedback, self.seen = field, field.feedback, []

    def __call__(self, t, U=None, G=None):
        w = self.field(t, U, G)
        self.seen.append(w.copy())
        return w


def test_adversarial_kinds_at_every_right_hand_side_of_a_run():
    """Every right-hand side of the continuous loop (whose disturbance is the lockstep
    kernel's, ``kernels.plant.disturbance_field``): within the bound, and at full amplitude
    where the law pushes (adversarial), or everywhere (the observers' drift)."""
    for kind in ("adversarial", "adversarial-observer"):
        d = design(ring4(kind=kind), verify=False)
        loop = sim.ContinuousLoop(d)
        recording = _Recording(loop.world.disturbance)
        loop.world.disturbance = recording
        from scipy import integrate
        y0 = np.concatenate([np.array([a.x0 for a in d.scenario.agents]).ravel(),
                             np.concatenate([d.initial_estimates[p] for p in loop.pairs])])
        integrate.solve_ivp(loop.rhs, (0.0, 0.3), y0, method="BDF", rtol=1e-6, atol=1e-8,
                            jac_sparsity=loop.sparsity())
        w = np.abs(np.array(recording.seen))
        assert len(recording.seen) > 50
        assert np.all(w <= 1.5)
        full = np.mean(w[:, :, :2] > 0.99 * 1.5)
        if kind == "adversarial-observer":
            assert full > 0.999, full


def test_adversarial_pushes_against_the_funnel_law():
    """w = -amplitude tanh(g u / s): opposite to the input's velocity, component by component."""
    spec = DisturbanceSpec(amplitude=1.5, kind="adversarial", saturation=0.01)
    w = Disturbance(spec, 0, (1,), [3], 3)
    G = np.eye(3)[None].copy()
    U = np.array([[0.5, -0.2, 0.0]])
    out = w(0.3, U, G)
    assert out[0, 0] == pytest.approx(-1.5) and out[0, 1] == pytest.approx(1.5)
    assert out[0, 2] == 0.0


def test_piecewise_holds_each_segment_from_the_tick_that_starts_in_it():
    values = ((1.0, -1.0, 0.5), (-1.5, 0.0, 1.5), (0.25, 0.25, -0.25))
    spec = DisturbanceSpec(amplitude=1.5, kind="piecewise", segments=3,
                           values=(PiecewiseValues(2, values),))
    w = Disturbance(spec, 0, (1, 2), [3, 3], 3, tick=0.1, horizon=3.0)
    for t, j in ((0.0, 0), (0.95, 0), (1.0, 1), (1.05, 1), (2.0, 2), (2.99, 2), (9.0, 2)):
        out = w(t)
        assert np.array_equal(out[1], values[j]), t
        assert np.all(out[0] == 0.0)  # a robot not listed
    # a segment that starts inside a tick acts from the next tick
    w = Disturbance(spec, 0, (1, 2), [3, 3], 3, tick=0.3, horizon=3.0)
    assert np.array_equal(w(1.05)[1], values[0]) and np.array_equal(w(1.2)[1], values[1])


def test_piecewise_runs_what_the_file_says():
    """A one-segment piecewise disturbance with the observer adversary's signs is that
    adversary: the two lockstep runs agree to the bit."""
    s = ring4(kind="adversarial-observer")
    d = design(s, verify=False)
    drift = Disturbance(s.disturbance, s.seed, s.agent_ids, [3] * 4, 3)
    values = tuple(PiecewiseValues(a.id, (tuple(float(v) for v in drift.amp[r, :, 0]),))
                   for r, a in enumerate(s.agents))
    text = scenario_toml.dumps(s.replace(disturbance=dataclasses.replace(
        s.disturbance, kind="piecewise", segments=1, values=values)))
    piecewise = scenario.loads(text)
    a = sim.run_lockstep(d)
    b = sim.run_lockstep(dataclasses.replace(d, scenario=d.scenario.replace(
        disturbance=piecewise.disturbance)))
    assert np.array_equal(a.X, b.X) and np.array_equal(a.X_hat, b.X_hat)


def test_a_design_reads_the_bound_not_the_shape():
    """Every kind other than sines gives one design: what lets a search reuse it."""
    a = design(ring4(kind="adversarial"), verify=False)
    b = design(ring4(kind="piecewise", segments=2, values=(
        PiecewiseValues(1, ((1.5, -1.5, 0.0), (-1.5, 1.5, 1.5))),)), verify=False)
    assert a.speed == b.speed and a.scenario.tick == b.scenario.tick
    assert a.tasks == b.tasks and a.bounds == b.bounds


# --- initial estimates in the worst direction -----------------------------------------

def test_worst_initial_estimates_sit_at_the_bound_and_lower_the_readers():
    s = scenario.load(RING4)
    s = s.replace(design=dataclasses.replace(s.design, init_direction="worst",
                                             init_fraction=0.99))
    d = design(s, verify=False)
    from swarm_runtime.core.design.checks import initial_disagreement
    from swarm_runtime.core import stl
    x0 = {a.id: np.array(a.x0) for a in s.agents}
    for target, mats in d.matrices.items():
        xi0 = initial_disagreement(d, target, x0)
        for r, j in enumerate(mats.order):
            rho0 = d.bounds[(j, target)].rho.v0
            assert np.allclose(np.abs(xi0[r]), 0.99 * rho0, rtol=1e-9), (j, target)
    for i, task in d.tasks.items():
        if not task.estimated:
            continue
        psi = stl.non_temporal(task.formula)
        view = dict(x0) | {j: d.initial_estimates[(i, j)] for j in task.estimated}
        assert stl.smooth_robustness(psi, view, d.eta) < stl.smooth_robustness(psi, x0, d.eta)


def test_the_default_draw_is_unchanged():
    s = scenario.load(RING4)
    assert s.design.init_direction == "random" and s.disturbance.kind == "sines"
    a = design(s, verify=False)
    b = design(s.replace(design=dataclasses.replace(s.design, init_direction="random")),
               verify=False)
    assert all(np.array_equal(a.initial_estimates[p], b.initial_estimates[p])
               for p in a.initial_estimates)


# --- bad input --------------------------------------------------------------------------

BAD = [
    ('kind = "worst"', "disturbance.kind"),
    ('kind = "piecewise"\nsegments = 0', "disturbance.segments"),
    ('kind = "adversarial"\nsaturation = 0.0', "disturbance.saturation"),
    ('kind = "piecewise"\nvalues = [{agent = 1, w = [[2.0, 0.0, 0.0]]}]', "disturbance.values"),
    ('kind = "piecewise"\nvalues = [{agent = 9, w = [[1.0, 0.0, 0.0]]}]', "agent 9"),
    ('kind = "piecewise"\nvalues = [{agent = 1, w = [[1.0, 0.0]]}]', "values[0].w[0]"),
    ('kind = "piecewise"\nsegments = 2\nvalues = [{agent = 1, w = [[1.0, 0.0, 0.0]]}]',
     "segments = 2"),
    ('kind = "sines"\nvalues = [{agent = 1, w = [[1.0, 0.0, 0.0]]}]', "piecewise"),
]


@pytest.mark.parametrize("lines, named", BAD)
def test_a_bad_disturbance_is_named(lines, named):
    text = open(RING4).read().replace("max_frequency = 1.0", "max_frequency = 1.0\n" + lines)
    with pytest.raises(ScenarioError, match=named.replace("[", r"\[").replace("]", r"\]")):
        scenario.loads(text)


@pytest.mark.parametrize("lines, named", [
    ('init_direction = "best"', "design.init_direction"),
    ("init_fraction = 1.0", "design.init_fraction"),
])
def test_a_bad_initial_error_is_named(lines, named):
    text = open(RING4).read() + "\n[design]\n" + lines + "\n"
    with pytest.raises(ScenarioError, match=named):
        scenario.loads(text)


def test_falsify_refuses_bad_flags_and_files(capsys, tmp_path):
    with pytest.raises(SystemExit) as exc:
        cli.main(["falsify", RING4, "--budget", "0"])
    assert exc.value.code == 2
    assert "--budget" in capsys.readouterr().err
    assert cli.main(["falsify", str(tmp_path / "missing.toml")]) == 2
    assert "cannot read scenario file" in capsys.readouterr().err
    bad = tmp_path / "bad.toml"
    bad.write_text(open(RING4).read().replace("max_frequency = 1.0",
                                              'max_frequency = 1.0\nkind = "evil"'))
    assert cli.main(["falsify", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "disturbance.kind" in err and "Traceback" not in err
    out = tmp_path / "exists.toml"
    out.write_text("")
    assert cli.main(["falsify", RING4, "--out", str(out)]) == 2
    assert "--force" in capsys.readouterr().err


@pytest.mark.parametrize("path", ["scenarios/paper16.toml", "scenarios/paper16-faults.toml",
                                  "scenarios/grid64.toml", RING4])
def test_a_scenario_file_written_reads_back_equal(path):
    s = scenario.load(path)
    assert scenario.loads(scenario_toml.dumps(s)) == s
    w = s.replace(disturbance=DisturbanceSpec(kind="piecewise", segments=2, values=(
        PiecewiseValues(s.agents[0].id, ((0.1 + 0.2, -1e-17, 1.5), (math.pi / 3, 0.0, -1.5))),
    )))
    assert scenario.loads(scenario_toml.dumps(w)) == w


# --- the search -------------------------------------------------------------------------

def _margins_of(path) -> falsify.Margins:
    s = scenario.load(path)
    d = design_file.design_for(s, None)
    return falsify.margins(sim.run_lockstep(d), d)


@pytest.mark.ci
def test_the_worst_case_file_reproduces_its_margins(capsys, tmp_path):
    """falsify writes the worst case; swarm sim's run of that file gives its margins."""
    out = tmp_path / "worst.toml"
    code = cli.main(["falsify", RING4, "--budget", "6", "--json", "--out", str(out)])
    report = json.loads(capsys.readouterr().out)
    assert code == (1 if report["violation"] else 0)
    found = report["worst"]["margins"]
    again = _margins_of(out)
    for name in ("task_e", "robustness", "xi_over_rho", "error_over_delta", "score"):
        assert abs(getattr(again, name) - found[name]) <= 1e-9, name
    assert cli.main(["sim", str(out), "--json"]) in (0, 1, 4)
    v = json.loads(capsys.readouterr().out)
    assert abs(v["all_pairs_max_xi_over_rho"] - found["xi_over_rho"]) <= 1e-9


def _generated(n: int, seed: int) -> scenario.Scenario:
    """A generated scenario, with its initial errors at 0.99 rho(0) in the worst direction."""
    s = scenario.loads(generate.random_scenario(n, seed=seed, tasks="mix"))
    return s.replace(design=dataclasses.replace(s.design, init_direction="worst",
                                                init_fraction=0.99))


# Certified designs, which hold under the search, and uncertified ones (on a caveat, or
# refused and run anyway) on which it finds a failure.
CERTIFIED = [(4, 0), (4, 5), (4, 6), (4, 9), (4, 11)]
UNCERTIFIED = [(4, 1), (4, 8), (6, 9), (4, 98)]
BUDGET = 8


@pytest.mark.ci
@pytest.mark.parametrize("n, seed", CERTIFIED)
def test_falsify_finds_no_violation_on_a_certified_design(n, seed):
    s = _generated(n, seed)
    search = falsify.falsify(s, lambda c: design_file.design_for(c, None), BUDGET)
    assert all(d.certified for d in search.designs.values())
    assert not search.violations, search.worst.margins
    assert search.worst.margins.score > 0


@pytest.mark.ci
@pytest.mark.parametrize("n, seed", UNCERTIFIED)
def test_falsify_finds_the_failure_of_an_uncertified_design(n, seed):
    s = _generated(n, seed)
    search = falsify.falsify(s, lambda c: design_file.design_for(c, None), BUDGET)
    assert not any(d.certified for d in search.designs.values())
    assert search.violations and search.worst.margins.score <= 0


def test_kernel_codes_are_no_frequency():
    """The codes that mark a kind other than sines are negative: no sine has them."""
    assert kernels.plant.W_PIECEWISE < 0 and kernels.plant.W_AGAINST < 0
