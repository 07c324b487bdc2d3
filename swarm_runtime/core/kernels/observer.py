"""The observer's kernels: eq. (18) by backward Euler (``laws.observer_step``), the
disagreement of eq. (10) and the sampled observer's box bound (``design.tick``).
"""

from __future__ import annotations

import math

import numpy as np

from .jit import compiled


@compiled
def _T(m):
    """T(m) = ln((1 + m) / (1 - m)), eq. (16)."""
    return math.log1p(m) - math.log1p(-m)


@compiled
def observer_root(target, c, out):
    """Root eps of tanh(eps/2) + c (1 + cosh eps) eps = target, element by element.

    The left side is odd and strictly increasing, so the root of |target| is bracketed
    on [0, hi] and the sign restored. Upper brackets: 2 c |eps| >= |target|;
    cosh |eps| >= |target| / c once |eps| >= 1; T(|target|) when |target| < 1. Newton,
    falling back to bisection whenever Newton leaves the bracket.

    Parameters
    ----------
    target, c, out : ndarray, shape (m,)
    """
    for i in range(target.size):
        mag = abs(target[i])
        ci = c[i]
        hi = math.inf
        if ci > 0.0:
            hi = min(mag / (2.0 * ci), max(1.0, math.acosh(max(mag / ci, 1.0))))
        if mag < 1.0:
            hi = min(hi, _T(min(mag, 1.0 - 1e-16)))
        lo = 0.0
        x = min(hi, _T(min(mag, 0.999999)))  # the c -> 0 root
        for _ in range(100):
            ch = math.cosh(x)
            f = math.tanh(0.5 * x) + ci * (1.0 + ch) * x - mag
            if f < 0.0:
                lo = x
            elif f > 0.0:
                hi = x
            ch2 = math.cosh(0.5 * x)
            fp = 0.5 / (ch2 * ch2) + ci * (1.0 + ch + x * math.sinh(x))
            newton = x - f / fp
            x_new = newton if lo < newton < hi else 0.5 * (lo + hi)
            done = abs(x_new - x) <= 4e-16 * max(1.0, abs(x))
            x = x_new
            if done:
                break
        out[i] = math.copysign(x, target[i])


@compiled
def observer_step(own, xi, degree, rho_next, dt, new, e_next):
    """Backward Euler of eq. (18) per row (target) and component (``laws.observer_step``).

    eps solves tanh(eps/2) + c (1 + cosh eps) eps = xi / rho+ with c = dt M_jj / rho+^2;
    then x_hat+ = x_hat - (dt / rho+) (1 + cosh eps) eps and e+ = tanh(eps / 2).
    ``own``, ``xi``, ``new``, ``e_next``: shape (m, n); ``degree``, ``rho_next``: (m,).
    """
    m, n = own.shape
    target = np.empty(1)
    c = np.empty(1)
    eps = np.empty(1)
    for r in range(m):
        for a in range(n):
            target[0] = xi[r, a] / rho_next[r]
            c[0] = dt * degree[r] / (rho_next[r] * rho_next[r])
            observer_root(target, c, eps)
            new[r, a] = own[r, a] - (dt / rho_next[r]) * ((1.0 + math.cosh(eps[0])) * eps[0])
            e_next[r, a] = math.tanh(0.5 * eps[0])


@compiled
def disagreements(own, sources, starts, xi):
    """xi of eq. (10) for every target row r: the sum over its sources s in
    ``starts[r]:starts[r+1]`` of (own[r] - sources[s]), added in that order (as
    ``laws.disagreement`` adds them, so the two agree to the bit)."""
    m, n = own.shape
    for r in range(m):
        for a in range(n):
            acc = 0.0
            for s in range(starts[r], starts[r + 1]):
                acc += own[r, a] - sources[s, a]
            xi[r, a] = acc


@compiled
def observer_tick(own, sources, starts, rho_next, dt, slope, new, xi):
    """One estimator's tick (``laws.observer_update``): ``disagreements``, then
    ``observer_step`` with the implicit slope of row r the larger of ``slope[r]`` and the
    number of its sources (M_jj of what was heard), in one call."""
    m, n = own.shape
    disagreements(own, sources, starts, xi)
    degree = np.empty(m)
    for r in range(m):
        degree[r] = max(slope[r], starts[r + 1] - starts[r])
    observer_step(own, xi, degree, rho_next, dt, new, np.empty((m, n)))


@compiled
def _exp_value(v0, vinf, lam, t):
    """(v0 - vinf) e^{-lam t} + vinf, eq. (8)."""
    return (v0 - vinf) * math.exp(-lam * t) + vinf


@compiled
def _error_bounds(inv_ptr, inv_idx, inv_abs, a, rho, X):
    """X_q = sum_r |(M^-1)_{q r}| a_r rho_r >= |x~_q| when |xi_r| <= a_r rho_r (eq. (11))."""
    for q in range(a.size):
        acc = 0.0
        for p in range(inv_ptr[q], inv_ptr[q + 1]):
            acc += inv_abs[p] * a[inv_idx[p]] * rho[inv_idx[p]]
        X[q] = acc


@compiled
def observer_levels(v0, vinf, lam, degree, slope, peer_ptr, peer_idx, h, speed, a0, dt, ticks,
                    dv0, dvinf, dlam, inv_ptr, inv_idx, inv_abs, read, stop, out):
    """The box bound of the sampled observer, tick by tick (``design.tick.observer_levels``).

    Row q is one component of one estimate (estimator j, target i); its peers (the
    other estimators of i that j hears, the -1 entries of row j of M_i) are rows
    ``peer_idx[peer_ptr[q]:peer_ptr[q + 1]]``. With |xi_q(k)| <= a_q rho_q(k) for every
    row, the backward-Euler step (``observer_step``, implicit slope D = ``slope``, at
    least M_jj = ``degree``) solves g + c J_T(g) T(g) = x with x = a rho(k) / rho(k+1)
    and c = dt D / rho(k+1)^2, and moves the estimate by exactly rho(k+1) (x - g) / D at
    most. xi_q(k+1) is xi_q(k) less M_jj times the own move, less the peers' moves and h
    times the target's move (|.| <= speed * dt), so

        a_q(k+1) = (1 - M_jj / D) x_q + (M_jj / D) g_q
                   + (sum_peers rho_p(k+1) (x_p - g_p) / D_p + h_q speed_q dt) / rho_q(k+1)

    bounds |xi_q(k+1)| / rho_q(k+1): eq. (13) at the ticks. Between ticks the robot uses
    its estimate ramped from tick k to k+1 while the target moves: with
    X_q(k) = sum_r |(M_i^-1)_{q r}| a_r(k) rho_r(k) >= |x~_q(k)| (eq. (12)'s argument),
    |x~_q(t)| <= max(X(k), X(k+1), (X(k) + X(k+1)) / 2 + speed dt) (the target is at
    most 2 speed dt min(s, 1 - s) off the chord), against the least delta_q on the tick.
    The rows of |M_i^-1| are ``inv_idx``/``inv_abs`` over ``inv_ptr``; delta is
    ``dv0``, ``dvinf``, ``dlam``; only rows with ``read`` (estimates a task reads) are
    checked between ticks. The walk stops at the first tick where a bound exceeds ``stop``
    (the caller asks whether the bound holds: the rest cannot change that).

    ``out`` (size 6): the largest |xi|/rho bound at a tick, the tick and row where it is
    reached, the largest |x~|/delta bound between ticks, its tick and row. ``a0`` is
    overwritten with the levels at the last tick.
    """
    R = a0.size
    a = a0
    g = np.empty(R)
    x = np.empty(R)
    c = np.empty(R)
    move = np.empty(R)
    rho_k = np.empty(R)
    rho_next = np.empty(R)
    X = np.zeros(R)
    X_next = np.zeros(R)
    out[0] = -1.0
    out[3] = -1.0
    for q in range(R):
        rho_k[q] = _exp_value(v0[q], vinf[q], lam[q], 0.0)
        if a[q] > out[0]:
            out[0], out[1], out[2] = a[q], 0.0, q
    _error_bounds(inv_ptr, inv_idx, inv_abs, a, rho_k, X)
    room_k = np.empty(R)  # delta on the tick k, then k + 1: each computed once, as rho
    for q in range(R):
        room_k[q] = _exp_value(dv0[q], dvinf[q], dlam[q], 0.0)
    for k in range(ticks):
        for q in range(R):
            if k > 0:  # the value at k * dt, computed last tick as (k' + 1) * dt
                rho_k[q] = rho_next[q]
            rho_next[q] = _exp_value(v0[q], vinf[q], lam[q], (k + 1) * dt)
            x[q] = a[q] * rho_k[q] / rho_next[q]
            c[q] = dt * slope[q] / (rho_next[q] * rho_next[q])
        observer_root(x, c, g)
        for q in range(R):
            g[q] = math.tanh(0.5 * g[q])  # the root in e = tanh(eps / 2)
            move[q] = rho_next[q] * (x[q] - g[q]) / slope[q]
        for q in range(R):
            acc = h[q] * speed[q] * dt
            for p in range(peer_ptr[q], peer_ptr[q + 1]):
                acc += move[peer_idx[p]]
            share = degree[q] / slope[q]
            level = (1.0 - share) * x[q] + share * g[q] + acc / rho_next[q]
            if level > out[0]:
                out[0], out[1], out[2] = level, k + 1.0, q
            x[q] = level  # x is free until the next tick: the new levels
        for q in range(R):
            a[q] = x[q]
        _error_bounds(inv_ptr, inv_idx, inv_abs, a, rho_next, X_next)
        for q in range(R):
            if not read[q]:
                continue
            reach = max(max(X[q], X_next[q]), 0.5 * (X[q] + X_next[q]) + speed[q] * dt)
            room_next = _exp_value(dv0[q], dvinf[q], dlam[q], (k + 1) * dt)
            room = min(room_k[q], room_next)
            room_k[q] = room_next
            if reach / room > out[3]:
                out[3], out[4], out[5] = reach / room, k + 0.5, q
        for q in range(R):
            X[q] = X_next[q]
        if out[0] > stop or out[3] > stop:
            return
