"""The world's integrator for stiff ticks: Runge-Kutta-Chebyshev (``integrator = "rkc"``,
the default), with the contract of ``contract``.
"""

from __future__ import annotations

import math

import numpy as np

from .jit import compiled
from .contract import Control, Counter, Status
from .plant import (SPEED_FIELDS, clear_speeds, hold_inputs, keep_speeds, monitor_substep,
                    note_speeds, rhs, work_arrays)

# Where a task's funnel error nears its edge, the onboard law's gain grows as 1/(1 + e)^2
# and the loop gets stiff: on the generated 64-robot grid, the Jacobian of the onboard
# right-hand side has eigenvalues down to -1.07e5 1/s, all of them real (a finite-difference
# Jacobian at the costliest ticks: no imaginary part on any |lambda| > 1000). Dormand-Prince
# (``dopri5.advance_dopri5``) is then held by its stability: hundreds of right-hand sides a
# tick. A Chebyshev method's stability interval on the negative real axis grows as
# the square of its stage count s (about 0.65 s^2), so it steps at the substep with s near
# 10 there, and at s = 2 where the loop is not stiff.
#
# The method is RKC, second order, damping 2/13, with its embedded error estimate and
# step-size rule, after B. P. Sommeijer, L. F. Shampine and J. G. Verwer, "RKC: an explicit
# solver for parabolic PDEs", J. Comput. Appl. Math. 88 (1998) 315-326 (their RKC.f). The
# spectral radius that sets s is estimated by their nonlinear power method, warm-started
# from the last tick's vector, again after a rejected step and every ``REESTIMATE`` steps.
#
# Same contract as ``advance_dopri5`` (``contract``): one tick in one call, steps ending on
# the substep grid, the funnels monitored at every right-hand side of an accepted step
# (onboard hold) and the exact robustness after every substep.

DAMPING = 2.0 / 13.0   # w0 = 1 + DAMPING / s^2 (RKC.f)
MAX_STAGES = 200       # above this the step is shortened instead
REESTIMATE = 25        # accepted steps between two spectral radius estimates (RKC.f)
POWER_ITERATIONS = 50  # of the nonlinear power method, at most


@compiled
def _norm(a):
    acc = 0.0
    for i in range(a.shape[0]):
        for c in range(a.shape[1]):
            acc += a[i, c] * a[i, c]
    return math.sqrt(acc)


@compiled
def advance_rkc(X, t_k, h_max, substeps, law, plant, monitor, state, options):
    """Integrate one tick, [t_k, t_k + substeps h_max), and return (x, status).

    The arguments and results are ``contract``'s, as ``advance_dopri5``'s. The controller's
    state is every slot of ``state.control``, and ``state.vector`` is the power method's
    last direction.
    """
    N, n = X.shape
    rtol, atol, min_step = options
    counters, control, vector = state
    e_min, e_max, speed_limit, speed = (monitor.e_min, monitor.e_max, monitor.speed_limit,
                                        monitor.speed)
    zoh, omni = law.zoh, plant.omni
    n_inst = law.evaluator.size
    work = work_arrays(N, n, n_inst, plant.C)
    e = work[5]
    fn = np.empty((N, n))
    fn1 = np.empty((N, n))
    F = np.empty((N, n))
    y = np.empty((N, n))
    yjm1 = np.empty((N, n))
    yjm2 = np.empty((N, n))
    v = np.empty((N, n))
    step_min = np.empty(n_inst)
    step_max = np.empty(n_inst)
    step_speed = np.empty((N, SPEED_FIELDS))
    x = X.copy()
    hold_inputs(law, work[0])
    h = min(h_max, control[Control.STEP]) if control[Control.STEP] > 0.0 else h_max
    err_old = control[Control.ERROR]
    rejected_last = control[Control.REJECTED] != 0.0
    sprad = control[Control.RADIUS]
    since = int(control[Control.SINCE])
    h_old = control[Control.LAST_STEP]
    status = Status.OK
    t = t_k
    # f at the step's start, and the funnels there (an accepted state: the tick's start)
    rhs(t, x, fn, t_k, law, plant, work)
    counters[Counter.RHS] += 1
    note_speeds(fn, omni, t, speed_limit, speed)
    if not zoh:
        for q in range(n_inst):
            e_min[q] = min(e_min[q], e[q])
            e_max[q] = max(e_max[q], e[q])
    estimate = sprad <= 0.0  # then after a rejection, and every REESTIMATE steps
    for m in range(substeps):
        t_end = t_k + (m + 1) * h_max
        while t < t_end and status == Status.OK:
            if estimate or since >= REESTIMATE:
                sprad = _spectral_radius(t, x, fn, v, vector, y, sprad, t_k, law, plant, work,
                                         counters, min_step)
                estimate, since = False, 0
            h = min(h, h_max, t_end - t)
            last = t + h >= t_end - 1e-15
            s = 1 + int(math.sqrt(1.0 + 1.54 * h * sprad))
            if s > MAX_STAGES:
                s = MAX_STAGES
                h = (s * s - 1.0) / (1.54 * sprad)
                last = False
                if h < min_step:  # too stiff to follow (as a step that underflows)
                    status = Status.TOO_STIFF
                    break
            s = max(s, 2)
            # One RKC step of s stages (RKC.f, subroutine step).
            w0 = 1.0 + DAMPING / (s * s)
            temp1 = w0 * w0 - 1.0
            temp2 = math.sqrt(temp1)
            arg = s * math.log(w0 + temp2)
            w1 = math.sinh(arg) * temp1 / (math.cosh(arg) * s * temp2 - w0 * math.sinh(arg))
            bjm1 = 1.0 / (2.0 * w0) ** 2
            bjm2 = bjm1
            mus = w1 * bjm1
            for i in range(N):
                for c in range(n):
                    yjm2[i, c] = x[i, c]
                    yjm1[i, c] = x[i, c] + h * mus * fn[i, c]
            thjm2, thjm1 = 0.0, mus
            zjm1, zjm2, dzjm1, dzjm2, d2zjm1, d2zjm2 = w0, 1.0, 1.0, 0.0, 0.0, 0.0
            for q in range(n_inst):
                step_min[q] = np.inf
                step_max[q] = -np.inf
            clear_speeds(step_speed)
            for _j in range(2, s + 1):  # stages 2..s (stage 1 is above)
                zj = 2.0 * w0 * zjm1 - zjm2
                dzj = 2.0 * w0 * dzjm1 - dzjm2 + 2.0 * zjm1
                d2zj = 2.0 * w0 * d2zjm1 - d2zjm2 + 4.0 * dzjm1
                bj = d2zj / (dzj * dzj)
                ajm1 = 1.0 - zjm1 * bjm1
                mu = 2.0 * w0 * bj / bjm1
                nu = -bj / bjm2
                mus = mu * w1 / w0
                rhs(t + h * thjm1, yjm1, F, t_k, law, plant, work)
                counters[Counter.RHS] += 1
                note_speeds(F, omni, t + h * thjm1, speed_limit, step_speed)
                if not zoh:
                    for q in range(n_inst):
                        step_min[q] = min(step_min[q], e[q])
                        step_max[q] = max(step_max[q], e[q])
                for i in range(N):
                    for c in range(n):
                        y[i, c] = (mu * yjm1[i, c] + nu * yjm2[i, c] + (1.0 - mu - nu) * x[i, c]
                                   + h * mus * (F[i, c] - ajm1 * fn[i, c]))
                thj = mu * thjm1 + nu * thjm2 + mus * (1.0 - ajm1)
                yjm2[:] = yjm1
                yjm1[:] = y
                thjm2, thjm1 = thjm1, thj
                bjm2, bjm1 = bjm1, bj
                zjm2, zjm1 = zjm1, zj
                dzjm2, dzjm1 = dzjm1, dzj
                d2zjm2, d2zjm1 = d2zjm1, d2zj
            # The embedded error estimate (RKC.f): 0.8 (y_n - y_{n+1}) + 0.4 h (f_n + f_{n+1}).
            rhs(t + h, y, fn1, t_k, law, plant, work)
            counters[Counter.RHS] += 1
            note_speeds(fn1, omni, t + h, speed_limit, step_speed)
            err = 0.0
            for i in range(N):
                for c in range(n):
                    est = 0.8 * (x[i, c] - y[i, c]) + 0.4 * h * (fn[i, c] + fn1[i, c])
                    scale = atol + rtol * max(abs(x[i, c]), abs(y[i, c]))
                    err += (est / scale) ** 2
            err = math.sqrt(err / (N * n))
            if err <= 1.0:  # accepted
                if not zoh:
                    for q in range(n_inst):
                        e_min[q] = min(e_min[q], step_min[q], e[q])
                        e_max[q] = max(e_max[q], step_max[q], e[q])
                keep_speeds(step_speed, speed)
                t = t_end if last else t + h
                x[:] = y
                fn[:] = fn1
                counters[Counter.ACCEPTED] += 1
                since += 1
                # RKC.f's step-size rule (its error-per-step control with the last error).
                fac = 10.0
                if err_old <= 0.0 or h_old <= 0.0:
                    e3 = err ** (1.0 / 3.0)
                    if 0.8 < fac * e3:
                        fac = 0.8 / e3
                else:
                    a = 0.8 * h * err_old ** (1.0 / 3.0)
                    b = h_old * err ** (2.0 / 3.0)
                    if a < fac * b:
                        fac = a / b
                grow = max(0.1, fac)
                if rejected_last:
                    grow = min(grow, 1.0)
                err_old, h_old = err, h
                rejected_last = False
                h = min(h_max, h * grow)
            else:  # rejected (a non-finite err rejects too)
                counters[Counter.REJECTED] += 1
                shrink = 0.1 if not err < math.inf else max(0.1, 0.8 / err ** (1.0 / 3.0))
                rejected_last = True
                estimate = True
                h = h * shrink
                if h < min_step:
                    status = Status.STEP_UNDERFLOW
        if status != Status.OK:
            break
        monitor_substep(m, t_end, x, t_k, law, plant, work, monitor)
    control[Control.STEP] = h
    control[Control.ERROR] = err_old
    control[Control.REJECTED] = 1.0 if rejected_last else 0.0
    control[Control.RADIUS] = sprad
    control[Control.SINCE] = since
    control[Control.LAST_STEP] = h_old
    return x, status


@compiled
def _spectral_radius(t, x, fn, v, vector, fv, previous, t_k, law, plant, work, counters,
                     min_step):
    """1.2 times the spectral radius of df/dx at (t, x), by the nonlinear power method
    (RKC.f, subroutine rkcrho), from the direction ``vector`` (updated in place).

    A right-hand side that is not finite at the probe (a state outside a funnel) keeps
    the ``previous`` estimate; the step's error control rejects what that gets wrong.
    Where x is 0 the probe starts from ``vector`` scaled to the perturbation, as RKC.f.
    Each evaluation is counted in ``counters[Counter.RHS]``; the right-hand side is
    ``plant.rhs`` with the integrator's ``law``, ``plant`` and ``work``.
    """
    uround = 2.2e-16
    sqrt_u = math.sqrt(uround)
    ynrm = _norm(x)
    vnrm = _norm(vector)
    if ynrm != 0.0 and vnrm != 0.0:
        dynrm = ynrm * sqrt_u
        for i in range(x.shape[0]):
            for c in range(x.shape[1]):
                v[i, c] = x[i, c] + vector[i, c] * (dynrm / vnrm)
    elif ynrm != 0.0:
        dynrm = ynrm * sqrt_u
        for i in range(x.shape[0]):
            for c in range(x.shape[1]):
                v[i, c] = x[i, c] * (1.0 + sqrt_u)
    else:
        dynrm = uround
        for i in range(x.shape[0]):
            for c in range(x.shape[1]):
                v[i, c] = x[i, c] + (vector[i, c] * (dynrm / vnrm) if vnrm != 0.0 else dynrm)
    sigma = largest = 0.0
    converged = False
    for it in range(POWER_ITERATIONS):
        rhs(t, v, fv, t_k, law, plant, work)
        counters[Counter.RHS] += 1
        dfnrm = 0.0
        for i in range(x.shape[0]):
            for c in range(x.shape[1]):
                dfnrm += (fv[i, c] - fn[i, c]) ** 2
        dfnrm = math.sqrt(dfnrm)
        if not dfnrm < math.inf:
            return previous if previous > 0.0 else 1.0 / min_step
        sigma_last = sigma
        sigma = dfnrm / dynrm
        if not sigma < math.inf:  # dynrm below the normal range
            return previous if previous > 0.0 else 1.0 / min_step
        largest = max(largest, sigma)
        if it >= 1 and abs(sigma - sigma_last) <= max(sigma, 1e-10) * 0.01:
            converged = True
            break
        if dfnrm != 0.0:
            for i in range(x.shape[0]):
                for c in range(x.shape[1]):
                    v[i, c] = x[i, c] + (fv[i, c] - fn[i, c]) * (dynrm / dfnrm)
        else:  # no response along v: perturb one component and go on
            i, c = divmod(it % x.size, x.shape[1])
            v[i, c] = x[i, c] + dynrm
    for i in range(x.shape[0]):
        for c in range(x.shape[1]):
            vector[i, c] = v[i, c] - x[i, c]
    # Not converged (RKC.f gives up there): the largest estimate seen, since too few
    # stages is what makes a step unstable.
    return 1.2 * (sigma if converged else largest)
