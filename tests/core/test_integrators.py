"""The world's integrators (``kernels.INTEGRATORS``) against ODEs with exact solutions.

Each test builds the contract's groups for a plant with the inputs held (zero-order hold)
and no disturbance, so that the right-hand side is the coupling or a held velocity alone:

- two robots under the attractive coupling of eq. (3): their distance d obeys
  d' = -2 k d / (d + eps), whose exact solution is d - d0 + eps ln(d / d0) = -2 k t. With
  eps >> d it is the linear decay d' = -(2k / eps) d; with 2k / eps = 1e5 it is stiff.
- one unicycle driven at a held speed and turn rate: a circle, an oscillator in x and y.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from swarm_runtime.core.kernels import INTEGRATORS
from swarm_runtime.core.kernels.contract import Counter, Options, Status, message

from kernel_groups import groups

METHODS = sorted(INTEGRATORS)
# Error control that never rejects: every step is h_max, so the error shows the order.
FIXED = Options(rtol=1e30, atol=1e30)
DEFAULT = Options()


def integrate(method, X0, T, h_max, options=DEFAULT, ticks=1, **kw):
    """Advance X0 over T in ``ticks`` calls of T / ticks each, at most h_max a step;
    return (x, status, counters)."""
    substeps = round(T / ticks / h_max)
    assert math.isclose(substeps * h_max * ticks, T)
    law, plant_, monitor, state = groups(len(X0), substeps=substeps, **kw)
    x = np.array(X0, float)
    status = Status.OK
    for tick in range(ticks):
        x, status = INTEGRATORS[method](x, tick * T / ticks, h_max, substeps, law, plant_,
                                        monitor, state, options)
        if status != Status.OK:
            break
    return x, Status(status), state.counters


def tolerance(counters, scale, options=DEFAULT, N=1):
    """What the error control promises over a run where errors add and do not grow (a
    contracting flow, or a quadrature): each accepted step's local error is within its RMS
    norm's sqrt(N n) (atol + rtol |x|), so the global error is within that times the steps.
    ``scale`` bounds |x| along the way."""
    return counters[Counter.ACCEPTED] * math.sqrt(3 * N) * (options.atol + options.rtol * scale)


def coupled_distance(d0, k, eps, t):
    """The exact d(t) of d' = -2 k d / (d + eps): the root of d - d0 + eps ln(d/d0) + 2kt,
    by Newton in u = ln(d / d0), where the function is convex and increasing."""
    u = -2.0 * k * t / eps
    for _ in range(100):
        f = d0 * math.exp(u) - d0 + eps * u + 2.0 * k * t
        u_next = u - f / (d0 * math.exp(u) + eps)
        if abs(u_next - u) < 1e-15 * max(1.0, abs(u)):
            break
        u = u_next
    return d0 * math.exp(u)


def pair(d0):
    """Two robots d0 apart on the x axis."""
    return [[0.0, 0.0, 0.0], [d0, 0.0, 0.0]]


@pytest.mark.parametrize("method", METHODS)
def test_linear_decay(method):
    """eps >> d: d' = -2k d / (d + eps) ~ -d, exactly d - d0 + eps ln(d/d0) = -2kt."""
    d0, k, eps, T = 1.0, 500.0, 1000.0, 2.0
    x, status, counters = integrate(method, pair(d0), T, 0.01, ticks=10, gain=k, eps=eps)
    assert status == Status.OK
    d = x[1, 0] - x[0, 0]
    exact = coupled_distance(d0, k, eps, T)
    assert exact == pytest.approx(math.exp(-2 * k * T / (d0 + eps)), rel=2e-3)  # ~ e^-2
    # each robot's error is within the promise, so d's within twice it
    assert abs(d - exact) <= 2 * tolerance(counters, d0, N=2), (d, exact)
    # the midpoint stays put: the coupling is equal and opposite
    assert x[0, 0] + x[1, 0] == pytest.approx(d0, abs=1e-12)


def test_stiff_decay():
    """2k / eps = 1e5: both methods follow the stiff decay to 0 within the tolerance, and
    RKC, whose stability interval grows with its stages, takes fewer steps than
    Dormand-Prince, which its stability holds to |h lambda| < 3.3."""
    d0, k, eps, T, h_max = 1e-3, 5e4, 1.0, 0.1, 1e-3
    exact = coupled_distance(d0, k, eps, 1e-5)  # a hundredth of a tick in: e^-1 of d0
    assert exact == pytest.approx(d0 * math.exp(-1.0), rel=1e-2)
    steps = {}
    for method in METHODS:
        x, status, counters = integrate(method, pair(d0), T, h_max, gain=k, eps=eps)
        assert status == Status.OK, method
        d = x[1, 0] - x[0, 0]
        # exact: d0 e^-10000 = 0; no step overshot or went unstable
        assert abs(d) <= 2 * tolerance(counters, d0, N=2), (method, d)
        steps[method] = counters[Counter.ACCEPTED]
        # and over the first 1e-5 s, against the exact solution
        x, status, counters = integrate(method, pair(d0), 1e-5, 1e-6, gain=k, eps=eps)
        error = abs(x[1, 0] - x[0, 0] - exact)
        assert error <= 2 * tolerance(counters, d0, N=2), (method, error)
    assert steps["dopri5"] * 3.3 / 1e5 >= 0.8 * T  # held by its stability
    assert steps["rkc"] < steps["dopri5"] / 5, steps


def circle(X0, v, omega, t):
    """The exact unicycle state after t at speed v, turn rate omega."""
    x0, y0, th0 = X0
    th = th0 + omega * t
    return np.array([x0 + v / omega * (math.sin(th) - math.sin(th0)),
                     y0 - v / omega * (math.cos(th) - math.cos(th0)), th])


UNICYCLE = {"U": [[2.0, 0.0, 3.0]], "omni": True}  # body speed 2 m/s, 3 rad/s
START = [0.5, -1.0, 0.3]


@pytest.mark.parametrize("method", METHODS)
def test_oscillator(method):
    """A held speed and turn rate: x and y oscillate; three turns and a bit, at 1e-6."""
    T = 7.0
    x, status, counters = integrate(method, [START], T, 0.01, ticks=70, **UNICYCLE)
    assert status == Status.OK
    # theta' is constant, so theta is exact and x, y are quadratures: errors add
    scale = 1.0 + 2 * 2.0 / 3.0  # |x|, |y| <= |x0| + 2 v / omega
    error = np.abs(x[0] - circle(START, 2.0, 3.0, T)).max()
    assert error <= tolerance(counters, scale), error


@pytest.mark.parametrize("method,order", [("dopri5", 5), ("rkc", 2)])
def test_order_of_convergence(method, order):
    """At fixed steps (error control off), halving the step divides the error by 2^order."""
    T = 1.0
    exact = circle(START, 2.0, 3.0, T)
    errors = []
    for h in (0.1, 0.05, 0.025):
        x, status, counters = integrate(method, [START], T, h, options=FIXED, **UNICYCLE)
        assert status == Status.OK and counters[Counter.REJECTED] == 0
        assert counters[Counter.ACCEPTED] == round(T / h)  # the steps were h
        errors.append(np.linalg.norm(x[0] - exact))
    observed = [math.log2(a / b) for a, b in zip(errors, errors[1:])]
    assert all(abs(p - order) < 0.4 for p in observed), (errors, observed)


@pytest.mark.parametrize("method", METHODS)
def test_rejects_and_recovers(method):
    """A first step far too long for the tolerance is rejected and shrunk, and the tick
    still lands on the exact solution; the controller keeps its step for the next tick."""
    T = 0.5
    options = Options(rtol=1e-10, atol=1e-12)
    law, plant_, monitor, state = groups(1, substeps=1, **UNICYCLE)
    x, status = INTEGRATORS[method](np.array([START]), 0.0, T, 1, law, plant_, monitor,
                                    state, options)
    assert status == Status.OK
    assert state.counters[Counter.REJECTED] >= 1
    assert state.counters[Counter.ACCEPTED] > 1
    error = np.abs(x[0] - circle(START, 2.0, 3.0, T)).max()
    assert error <= tolerance(state.counters, 1.0 + 2 * 2.0 / 3.0, options), error
    assert 0.0 < state.control[0] < T  # Control.STEP: the step it settled on


@pytest.mark.parametrize("method", METHODS)
def test_a_law_that_blew_up_is_a_status(method):
    """A held input that is not a number: every step is rejected until the step falls
    below min_step; the status says so, and x is the last state accepted (the tick's
    start), finite."""
    X0 = [[1.0, 2.0, 0.0]]
    x, status, counters = integrate(method, X0, 0.01, 0.01, U=[[math.nan, 0.0, 0.0]])
    assert status == Status.STEP_UNDERFLOW
    assert "min_step = 1e-09 s" in message(status, Options())
    assert counters[Counter.ACCEPTED] == 0 and counters[Counter.REJECTED] > 0
    np.testing.assert_array_equal(x, X0)


@pytest.mark.parametrize("method,expected", [("dopri5", Status.STEP_UNDERFLOW),
                                             ("rkc", Status.TOO_STIFF)])
def test_too_stiff_to_follow_is_a_status(method, expected):
    """lambda = 2k / eps = 2e15: Dormand-Prince's stability needs steps of 1e-15 s, RKC's
    200 stages 1e-11 s, both below min_step; each says which limit it met."""
    x, status, counters = integrate(method, pair(1e-6), 0.01, 0.01, gain=1e12, eps=1e-3)
    assert status == expected
    assert counters[Counter.ACCEPTED] < 10
    assert np.isfinite(x).all()
