"""The contract every integrator of the world keeps (``kernels.INTEGRATORS``).

An integrator advances the plant over one tick, [t_k, t_k + substeps h_max), in one call::

    x, status = advance(X, t_k, h_max, substeps, law, plant, monitor, state, options)

with ``X`` (N, n) the state at t_k and ``x`` the state it reached: x(t_k + tick) when
``status`` is ``Status.OK``, else the last state accepted. It is adaptive, with error
control, its step at most ``h_max`` (the scenario's substep) and each substep interval
ending on its grid point. The arguments come in the groups below, one named tuple each,
so that the two methods take the same ones (numba passes a tuple of arrays and scalars
as one argument). Arrays named as updated are updated in place; the others are read.

The groups hold numba's argument types: a group built with an int where a float is
expected compiles a second specialisation of every kernel (``physics.Plant`` builds them).
"""

from __future__ import annotations

from enum import IntEnum
from typing import NamedTuple

import numpy as np


class Law(NamedTuple):
    """Every robot's law over the tick and how its input is held (``physics.py``)."""

    zoh: bool               # True: the inputs U_zoh held (zero-order hold); False: onboard
    U_zoh: np.ndarray       # (N, n) the tick-k inputs, held when zoh
    S: np.ndarray           # (N + rows, n) the onboard law's sources: states, then holds
    ramp_rows: np.ndarray   # (R,) int64 rows of S that ramp (a robot's own estimates)
    start: np.ndarray       # (R, n) their values at t_k
    slope: np.ndarray       # (R, n) their rates over the tick
    mute: np.ndarray        # (N,) bool: robots whose input is 0 over this tick
    eta: float              # the smooth minimum's eta (eq. (31))
    bank: tuple             # the onboard instances (``laws.FunnelBank.kernel_args``)
    evaluator: np.ndarray   # (instances,) int64 the robot that evaluates each instance
    u_max: float            # |u_i| <= u_max when > 0


class Plant(NamedTuple):
    """The plant of eq. (3): g(x) from C, the coupling, the disturbance (``dynamics.py``)."""

    C: np.ndarray           # (N, n, n) input matrices before rotation
    omni: np.ndarray        # (N,) bool: C's first two rows rotate with the heading
    gains: np.ndarray       # (N,) the coupling's k_i
    sign: float             # -1 attractive, +1 repulsive
    eps: float              # the coupling's epsilon [m]
    amp: np.ndarray         # (N, n, M) the disturbance (``plant.disturbance_field``)
    freq: np.ndarray        # (N, n, M)
    phase: np.ndarray       # (N, n, M)


class Monitor(NamedTuple):
    """What the integrator records for the verdict while it steps; updated in place."""

    truth_bank: tuple       # every task on the true states (``FunnelBank.kernel_args``)
    e_min: np.ndarray       # (instances,) the least normalized error of each onboard
    e_max: np.ndarray       # instance, and the largest, at the stages of accepted steps
    truth: np.ndarray       # (substeps, tasks) exact robustness at each substep's end
    speed_limit: np.ndarray  # (N,) the speed the certificates assume for each robot
    speed: np.ndarray       # (N, SPEED_FIELDS) the run's speed record (plant.note_speeds)


class State(NamedTuple):
    """What an integrator carries from tick to tick; zeros before the first tick."""

    counters: np.ndarray    # (len(Counter),) int64, added to (physics.py: per tick)
    control: np.ndarray     # (CONTROL_SIZE,) the step size controller (``Control``)
    vector: np.ndarray      # (N, n) RKC's power method's last direction (unused by dopri5)


class Options(NamedTuple):
    """The local error tolerance per step, relative and absolute [m, rad], and the step
    below which the step is taken as failed (the law blew up) [s]."""

    rtol: float = 1e-6
    atol: float = 1e-8
    min_step: float = 1e-9


class Counter(IntEnum):
    """The slots of ``State.counters``."""

    ACCEPTED = 0   # steps accepted
    REJECTED = 1   # steps rejected by the error control
    RHS = 2        # right-hand sides evaluated, the spectral radius probes too


class Control(IntEnum):
    """The slots of ``State.control``; 0 in a slot means none yet."""

    STEP = 0       # the next step [s]
    ERROR = 1      # the last accepted step's error (PI control)
    REJECTED = 2   # 1 if the last step was rejected
    RADIUS = 3     # RKC: the spectral radius estimate [1/s]
    SINCE = 4      # RKC: accepted steps since it was estimated
    LAST_STEP = 5  # RKC: the last accepted step [s]


CONTROL_SIZE = len(Control)


class Status(IntEnum):
    """How a tick's integration ended."""

    OK = 0
    STEP_UNDERFLOW = 1  # the error control shrank the step below min_step
    TOO_STIFF = 2       # RKC: the stability interval at MAX_STAGES needs a step below it


MESSAGES = {
    Status.OK: "the tick was integrated",
    Status.STEP_UNDERFLOW: "its step fell below min_step = {min_step:g} s: x is not finite "
                           "or the law too stiff to follow",
    Status.TOO_STIFF: "at its most stages it needed a step below min_step = {min_step:g} s: "
                      "the law is too stiff to follow",
}


def message(status: Status, options: Options) -> str:
    """The human message of ``status``, with the options' figures."""
    return MESSAGES[Status(status)].format(min_step=options.min_step)


def initial_state(N: int, n: int) -> State:
    """An integrator's state before its first tick: no counts, no step yet."""
    return State(np.zeros(len(Counter), np.int64), np.zeros(CONTROL_SIZE), np.zeros((N, n)))
