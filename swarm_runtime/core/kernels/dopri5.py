"""The world's adaptive Dormand-Prince 5(4) (``integrator = "dopri5"``), with the contract of
``contract``.
"""

from __future__ import annotations

import math

import numpy as np

from .jit import compiled
from .contract import Control, Counter, Status
from .plant import (SPEED_FIELDS, clear_speeds, hold_inputs, keep_speeds, monitor_substep,
                    note_speeds, rhs, work_arrays)


# Dormand-Prince 5(4): nodes, stages, the 5th-order weights (= the last stage row, so
# the last stage is the next step's first) and the error weights (5th minus 4th order).
_DP_C = np.array([0.0, 1 / 5, 3 / 10, 4 / 5, 8 / 9, 1.0, 1.0])
_DP_A = np.array([
    [0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    [1 / 5, 0.0, 0.0, 0.0, 0.0, 0.0],
    [3 / 40, 9 / 40, 0.0, 0.0, 0.0, 0.0],
    [44 / 45, -56 / 15, 32 / 9, 0.0, 0.0, 0.0],
    [19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729, 0.0, 0.0],
    [9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656, 0.0],
    [35 / 384, 0.0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84]])
_DP_E = np.array([71 / 57600, 0.0, -71 / 16695, 71 / 1920, -17253 / 339200, 22 / 525, -1 / 40])
# The step size controller: Gustafsson's PI control as in Hairer and Wanner's DOPRI5
# (Solving ODEs I, II.4; beta 0.04, exponent 1/5 - 0.75 beta), with no growth on the step
# after a rejection. Where the loop is stiff (a funnel error near its edge: gain
# 1/(1 + e)^2) the step is set by the method's stability, not its accuracy, and a plain
# err^(-1/5) controller then grows the step past that limit after every acceptance and is
# rejected on the next one: about half the steps of a 64-robot run were rejected.
PI_BETA = 0.04
PI_EXPONENT = 0.2 - 0.75 * PI_BETA
SAFETY = 0.9


@compiled
def advance_dopri5(X, t_k, h_max, substeps, law, plant, monitor, state, options):
    """Integrate one tick, [t_k, t_k + substeps h_max), and return (x, status).

    Adaptive Dormand-Prince 5(4) with error control (``options.rtol``, ``options.atol``),
    the step at most ``h_max`` (the scenario's substep), each substep interval ending on
    its grid point; the arguments and results are ``contract``'s. A fixed-step method is
    not enough for the onboard law: near a funnel's edge its gain grows as 1/(1 + e)^2
    (J_psi eps of eq. (33)), and a 1 ms RK4 step, stable elsewhere, overshoots the edge
    there and blows up where the continuous loop stays inside.

    Onboard hold (``law.zoh`` False): every stage re-evaluates the onboard law; e_min /
    e_max take the normalized errors at the stages of accepted steps. Zero-order hold: the
    inputs ``law.U_zoh`` are held, and the law is evaluated at each substep's end only to
    monitor the funnels. ``monitor.truth[m]``: every task's exact robustness at the true
    states at the end of substep m. ``monitor.speed``: the run's speed record
    (``plant.note_speeds``) against ``monitor.speed_limit``.
    The controller's state is ``state.control``'s STEP, ERROR and REJECTED slots.
    """
    N, n = X.shape
    rtol, atol, min_step = options
    counters, control = state.counters, state.control
    e_min, e_max, speed_limit, speed = (monitor.e_min, monitor.e_max, monitor.speed_limit,
                                        monitor.speed)
    zoh, omni = law.zoh, plant.omni
    n_inst = law.evaluator.size
    work = work_arrays(N, n, n_inst, plant.C)
    e = work[5]
    stage_e = np.empty((7, n_inst))
    k = np.empty((7, N, n))
    xx = np.empty((N, n))
    step_speed = np.empty((N, SPEED_FIELDS))
    x = X.copy()
    hold_inputs(law, work[0])
    h = min(h_max, control[Control.STEP]) if control[Control.STEP] > 0.0 else h_max
    err_old = control[Control.ERROR] if control[Control.ERROR] > 0.0 else 1e-4
    rejected_last = control[Control.REJECTED] != 0.0
    status = Status.OK
    have_first = False  # k[0] holds f(t, x) (the last stage of the previous step)
    t = t_k
    for m in range(substeps):
        t_end = t_k + (m + 1) * h_max
        while t < t_end and status == Status.OK:
            h = min(h, t_end - t)
            last = t + h >= t_end - 1e-15
            clear_speeds(step_speed)
            for stage in range(7):
                if stage == 0 and have_first:
                    continue
                tt = t + _DP_C[stage] * h
                for i in range(N):
                    for c in range(n):
                        acc = x[i, c]
                        for j in range(stage):
                            acc += h * _DP_A[stage, j] * k[j, i, c]
                        xx[i, c] = acc
                rhs(tt, xx, k[stage], t_k, law, plant, work)
                counters[Counter.RHS] += 1
                note_speeds(k[stage], omni, tt, speed_limit, step_speed)
                if not zoh:
                    stage_e[stage] = e
            # xx is the 5th-order solution (the last stage is evaluated there).
            err = 0.0
            for i in range(N):
                for c in range(n):
                    local = 0.0
                    for j in range(7):
                        local += _DP_E[j] * k[j, i, c]
                    scale = atol + rtol * max(abs(x[i, c]), abs(xx[i, c]))
                    err += (h * local / scale) ** 2
            err = math.sqrt(err / (N * n))
            if err <= 1.0:  # accepted
                t = t_end if last else t + h
                x[:] = xx
                k[0] = k[6]
                have_first = True
                keep_speeds(step_speed, speed)
                if not zoh:
                    for j in range(7):
                        for q in range(n_inst):
                            e_min[q] = min(e_min[q], stage_e[j, q])
                            e_max[q] = max(e_max[q], stage_e[j, q])
                    stage_e[0] = stage_e[6]
                counters[Counter.ACCEPTED] += 1
                grow = 5.0 if err == 0.0 else min(
                    5.0, SAFETY * err_old ** PI_BETA / err ** PI_EXPONENT)
                if rejected_last:
                    grow = min(grow, 1.0)
                err_old = max(err, 1e-4)
                rejected_last = False
                h = min(h_max, h * grow)
            else:  # rejected (a non-finite err rejects too)
                counters[Counter.REJECTED] += 1
                shrink = 0.2 if not err < math.inf else max(0.2, SAFETY * err ** -0.2)
                rejected_last = True
                h = h * shrink
                if h < min_step:
                    status = Status.STEP_UNDERFLOW
        if status != Status.OK:
            break
        monitor_substep(m, t_end, x, t_k, law, plant, work, monitor)
    control[Control.STEP] = h
    control[Control.ERROR] = err_old
    control[Control.REJECTED] = 1.0 if rejected_last else 0.0
    return x, status
