"""Compiled kernels of the laws' hot loops: the observer root, the funnel bank, the physics.

Each kernel is the loop form of a formula that ``laws.py`` and ``dynamics.py`` state and
cite; the reference simulator and every process call the same kernels, so the two stay
bit-equal. They are compiled with numba, and the machine code is cached on disk
(``cache=True``), so a process that starts after the first one loads it instead of
compiling. ``warm()`` compiles all of them once, before a launcher starts its processes.

Why numba and not more numpy: a tick of the 16-robot case study evaluates about 40 task
instances 40 times and solves 90 observer roots; as numpy, each of those is a few dozen
calls on arrays of tens of entries, and the per-call overhead (1-3 us) was the whole cost.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# Every kernel releases the GIL while it runs (nogil): a process's other threads (the
# world's heartbeat, zenoh's callbacks into Python) keep running through a long step, as
# the stiff ticks of a run whose funnels broke take up to a second of CPU each.
compiled = njit(cache=True, nogil=True)


# --- observer (eq. (18), backward Euler; see laws.observer_step) -----------------------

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


# --- the funnel bank (Theorem 2, eqs. (31)-(34); see laws.FunnelBank) ------------------

@compiled
def _predicates(S, is_norm, pa, pb, off, bound, psign, lin_seg, lin_src, lin_comp, lin_coeff,
                lin_const, P, vx, vy):
    """P_p of every predicate at sources S: a norm predicate sign (bound - |v|^2) with
    v = p_a - p_b - off (kept in vx, vy), or a linear one sum coeff x[src, comp] + const."""
    for p in range(is_norm.size):
        if is_norm[p]:
            x = S[pa[p], 0] - off[p, 0]
            y = S[pa[p], 1] - off[p, 1]
            if pb[p] >= 0:
                x -= S[pb[p], 0]
                y -= S[pb[p], 1]
            vx[p] = x
            vy[p] = y
            P[p] = psign[p] * (bound[p] - (x * x + y * y))
        else:
            acc = 0.0
            for m in range(lin_seg[p], lin_seg[p + 1]):
                acc += lin_coeff[m] * S[lin_src[m], lin_comp[m]]
            P[p] = acc + lin_const[p]


@compiled
def funnel_evaluate(S, t, eta, seg, rho_max, kind, r, g0, ginf, gl,
                    dl_seg, dl_w, dl0, dlinf, dll,
                    is_norm, pa, pb, off, bound, psign, a_tgt, b_tgt,
                    lin_seg, lin_src, lin_comp, lin_coeff, lin_tgt, lin_const,
                    terms, rho_bar, Gamma_bar, e):
    """Every instance's summand of eq. (34) at sources ``S`` and time ``t``.

    Instance q owns predicates seg[q]..seg[q+1]-1. Per predicate p, P_p (``_predicates``)
    and Gamma_p(t) = gamma_p(t) - rho^t_p(t), gamma_p = (g0 - ginf) e^{-gl t} + ginf, with
    rho^t from delta_p = sum_m w_m delta_m(t) by the predicate's kind (before eq. 28).
    Then rho_bar and Gamma_bar are the smooth minima (eqs. (32), (31)), e = (rho_bar -
    rho_max) / Gamma_bar, eps = ln(-(e+1)/e), J = -1/(e(e+1)) (eq. 33), and
    terms[q] = d rho_bar / d x_target * J eps / Gamma_bar. e is returned unclipped; the law
    is evaluated at e clipped into (-1, 0), where it saturates.

    Outputs ``terms`` (shape (n_inst, n)), ``rho_bar``, ``Gamma_bar``, ``e`` (n_inst,).
    """
    n_inst = seg.size - 1
    n = terms.shape[1]
    n_pred = is_norm.size
    P = np.empty(n_pred)
    G = np.empty(n_pred)
    vx = np.zeros(n_pred)
    vy = np.zeros(n_pred)
    _predicates(S, is_norm, pa, pb, off, bound, psign, lin_seg, lin_src, lin_comp, lin_coeff,
                lin_const, P, vx, vy)
    for p in range(n_pred):
        delta = 0.0
        for m in range(dl_seg[p], dl_seg[p + 1]):
            delta += dl_w[m] * ((dl0[m] - dlinf[m]) * math.exp(-dll[m] * t) + dlinf[m])
        if kind[p] == 0:
            slack = max(r[p] - delta, 0.0)
            rho_t = r[p] * r[p] - slack * slack
        elif kind[p] == 1:
            rho_t = 2.0 * r[p] * delta + delta * delta
        else:
            rho_t = delta
        G[p] = (g0[p] - ginf[p]) * math.exp(-gl[p] * t) + ginf[p] - rho_t
    for q in range(n_inst):
        lo, hi = seg[q], seg[q + 1]
        pmin = P[lo]
        gmin = G[lo]
        for p in range(lo + 1, hi):
            pmin = min(pmin, P[p])
            gmin = min(gmin, G[p])
        ptot = 0.0
        gtot = 0.0
        for p in range(lo, hi):
            ptot += math.exp(-eta * (P[p] - pmin))
            gtot += math.exp(-eta * (G[p] - gmin))
        rb = pmin - math.log(ptot) / eta
        gb = gmin - math.log(gtot) / eta
        eq = (rb - rho_max[q]) / gb
        ec = min(max(eq, -1.0 + 1e-12), -1e-12)
        coeff = (-1.0 / (ec * (ec + 1.0))) * math.log(-(ec + 1.0) / ec) / gb
        for c in range(n):
            terms[q, c] = 0.0
        for p in range(lo, hi):
            weight = math.exp(-eta * (P[p] - pmin)) / ptot
            if is_norm[p]:
                scale = weight * psign[p] * -2.0
                side = (1.0 if a_tgt[p] else 0.0) - (1.0 if b_tgt[p] else 0.0)
                terms[q, 0] += scale * vx[p] * side
                terms[q, 1] += scale * vy[p] * side
            else:
                for m in range(lin_seg[p], lin_seg[p + 1]):
                    if lin_tgt[m]:
                        terms[q, lin_comp[m]] += weight * lin_coeff[m]
        for c in range(n):
            terms[q, c] *= coeff
        rho_bar[q] = rb
        Gamma_bar[q] = gb
        e[q] = eq


@compiled
def exact_robustness(S, seg, rho_max, kind, r, g0, ginf, gl, dl_seg, dl_w, dl0, dlinf, dll,
                     is_norm, pa, pb, off, bound, psign, a_tgt, b_tgt,
                     lin_seg, lin_src, lin_comp, lin_coeff, lin_tgt, lin_const, out):
    """rho^psi of each instance in the exact semantics: the least predicate value."""
    n_pred = is_norm.size
    P = np.empty(n_pred)
    vx = np.empty(n_pred)
    vy = np.empty(n_pred)
    _predicates(S, is_norm, pa, pb, off, bound, psign, lin_seg, lin_src, lin_comp, lin_coeff,
                lin_const, P, vx, vy)
    for q in range(seg.size - 1):
        least = P[seg[q]]
        for p in range(seg[q] + 1, seg[q + 1]):
            least = min(least, P[p])
        out[q] = least


# --- physics (eq. (3) and the case study's model; see dynamics.SwarmModel) -------------

@compiled
def input_matrices(C, omni, X, G):
    """g_i(x_i) of every agent: C_i with its first two rows rotated by A_i(theta_i)."""
    N, n = C.shape[0], C.shape[1]
    for i in range(N):
        for a in range(n):
            for b in range(n):
                G[i, a, b] = C[i, a, b]
        if omni[i]:
            c = math.cos(X[i, 2])
            s = math.sin(X[i, 2])
            for b in range(n):
                G[i, 0, b] = c * C[i, 0, b] - s * C[i, 1, b]
                G[i, 1, b] = s * C[i, 0, b] + c * C[i, 1, b]


@compiled
def coupling(X, gains, sign, eps, out):
    """sign k_i sum_{j != i} (p_i - p_j) / (|p_i - p_j| + eps) in the position rows.

    Each pair once: its term for j is minus its term for i, exactly (p_j - p_i is
    -(p_i - p_j) in floating point), and every sum still adds its terms in the order
    j = 0, 1, ..., so the result is the all-pairs loop's to the bit, at half the roots."""
    N = X.shape[0]
    out[:] = 0.0
    fx = np.zeros(N)
    fy = np.zeros(N)
    for i in range(N):
        for j in range(i + 1, N):
            dx = X[i, 0] - X[j, 0]
            dy = X[i, 1] - X[j, 1]
            w = 1.0 / (math.sqrt(dx * dx + dy * dy) + eps)
            fx[i] += dx * w
            fy[i] += dy * w
            fx[j] -= dx * w
            fy[j] -= dy * w
    for i in range(N):
        out[i, 0] = sign * gains[i] * fx[i]
        out[i, 1] = sign * gains[i] * fy[i]


@compiled
def disturbance(amp, freq, phase, t, out):
    """w_i(t) = sum_m a_m sin(2 pi f_m t + phi_m) per component."""
    N, n, M = amp.shape
    for i in range(N):
        for a in range(n):
            acc = 0.0
            for m in range(M):
                acc += amp[i, a, m] * math.sin(2.0 * math.pi * freq[i, a, m] * t + phase[i, a, m])
            out[i, a] = acc


# The disturbance kinds other than sines (``dynamics.Disturbance``) travel in the sines'
# arrays, so that the integrators take every kind with the arguments they have: a negative
# code in freq[0, 0, 0] marks them (a sine's frequency is >= 0), and phase[0, 0, 0] holds
# the kind's one parameter.
W_PIECEWISE = -1.0  # amp[i, c, j]: w_ic on segment j; phase[0, 0, 0]: a segment's length [s]
W_AGAINST = -2.0    # -amp[i, c, 0] tanh(d_ic / s); phase[0, 0, 0]: s


@compiled
def disturbance_field(amp, freq, phase, t, t_k, U, G, w, onboard, terms, e, gb, evaluator):
    """w(t) of any kind into ``w`` (N, n): ``disturbance`` for sines; for the others, held
    over the tick that starts at t_k (piecewise), or against the tasks that move each robot.

    Against the tasks: w_ic = -amp tanh(d_ic / s), smooth in the state (tanh, not sign, so
    that the integrator's error control holds). With the onboard law's instances (``terms``,
    ``e``, ``gb`` of ``funnel_evaluate``, ``evaluator``), d_i is the sum of d rho_bar /
    d x_i over the instances robot i evaluates: each term divided by its J eps / Gamma_bar
    (an instance where that is 0, at the funnel's middle, adds nothing). Without them (the
    zero-order hold, the continuous loop), d_i = (g u)_i: against the input's velocity.
    """
    code = freq[0, 0, 0]
    if code >= 0.0:
        disturbance(amp, freq, phase, t, w)
        return
    N, n, K = amp.shape
    if code == W_PIECEWISE:
        j = min(K - 1, int(t_k / phase[0, 0, 0] + 1e-9))
        for i in range(N):
            for a in range(n):
                w[i, a] = amp[i, a, j]
        return
    scale = phase[0, 0, 0]
    d = np.zeros((N, n))
    if onboard:
        for q in range(evaluator.size):
            ec = min(max(e[q], -1.0 + 1e-12), -1e-12)
            coeff = (-1.0 / (ec * (ec + 1.0))) * math.log(-(ec + 1.0) / ec) / gb[q]
            if coeff != 0.0:
                for a in range(n):
                    d[evaluator[q], a] += terms[q, a] / coeff
    else:
        for i in range(N):
            for a in range(n):
                acc = 0.0
                for b in range(n):
                    acc += G[i, a, b] * U[i, b]
                d[i, a] = acc
    for i in range(N):
        for a in range(n):
            w[i, a] = -amp[i, a, 0] * math.tanh(d[i, a] / scale)


@compiled
def inputs_from_terms(G, terms, evaluator, u_max, U):
    """u_i = -g_i^T sum_q terms[q] over the instances q that robot i evaluates (eq. 34),
    scaled to |u_i| <= u_max when u_max > 0."""
    N, n = U.shape
    total = np.zeros((N, n))
    for q in range(terms.shape[0]):
        for c in range(n):
            total[evaluator[q], c] += terms[q, c]
    for i in range(N):
        sq = 0.0
        for b in range(n):
            acc = 0.0
            for a in range(n):
                acc += G[i, a, b] * total[i, a]
            U[i, b] = -acc
            sq += acc * acc
        if u_max > 0.0:
            norm = math.sqrt(sq)
            if norm > u_max:
                scale = u_max / norm
                for b in range(n):
                    U[i, b] *= scale


@compiled
def robot_input(C, omni, row, x, terms_sum, u_max, u):
    """One robot's u = -g^T(x) terms_sum (eq. (34)), |u| <= u_max when u_max > 0: row
    ``row`` of ``input_matrices`` then ``inputs_from_terms``, the same arithmetic, in
    one call (an agent's tick)."""
    n = C.shape[1]
    G = np.empty((1, n, n))
    input_matrices(C[row: row + 1], omni[row: row + 1], x.reshape(1, n), G)
    U = np.empty((1, n))
    inputs_from_terms(G, terms_sum.reshape(1, n), np.zeros(1, np.int64), u_max, U)
    u[:] = U[0]


@compiled
def rates(X, U, G, drift, w, out):
    """x' = sign f(x) + g(x) u + w(t), from the coupling ``drift`` and disturbance ``w``."""
    N, n = X.shape
    for i in range(N):
        for a in range(n):
            acc = drift[i, a] + w[i, a]
            for b in range(n):
                acc += G[i, a, b] * U[i, b]
            out[i, a] = acc


# The speed premise (``physics.WorldPhysics.speed``): per robot, [its peak speed, when,
# the first time it went faster than the certificate assumes for it (inf: never), its
# speed then]. Noted at every right-hand side of the steps the integrator accepts (a
# rejected step's stages and the power method's probes are not states of the run).
SPEED_FIELDS = 4


@compiled
def note_speeds(rates, omni, t, limit, record):
    """Fold the robots' speeds at one right-hand side ``rates`` (N, n), time t, into
    ``record`` (N, SPEED_FIELDS). A robot's speed is max(|p_i'|, |x_ic'| for c >= 2),
    but an omni robot's heading: no law turns it (g g^T is block diagonal, so its rate
    is the disturbance's third component alone)."""
    N, n = rates.shape
    for i in range(N):
        v = math.sqrt(rates[i, 0] * rates[i, 0] + rates[i, 1] * rates[i, 1])
        for c in range(2, n):
            if not (omni[i] and c == 2):
                v = max(v, abs(rates[i, c]))
        if v > record[i, 0]:
            record[i, 0] = v
            record[i, 1] = t
        if v > limit[i] and t < record[i, 2]:
            record[i, 2] = t
            record[i, 3] = v


@compiled
def clear_speeds(record):
    """A record of no right-hand side yet (``note_speeds``)."""
    for i in range(record.shape[0]):
        record[i, 0] = 0.0
        record[i, 1] = math.nan
        record[i, 2] = math.inf
        record[i, 3] = math.nan


@compiled
def _keep_speeds(step, record):
    """Fold an accepted step's record into the run's."""
    for i in range(record.shape[0]):
        if step[i, 0] > record[i, 0]:
            record[i, 0] = step[i, 0]
            record[i, 1] = step[i, 1]
        if step[i, 2] < record[i, 2]:
            record[i, 2] = step[i, 2]
            record[i, 3] = step[i, 3]


# --- one tick of the world (physics.WorldPhysics.advance) -------------------------------

@compiled
def _onboard_inputs(tt, xx, t_k, S, ramp_rows, start, slope, mute, eta, bank, evaluator, u_max,
                    C, omni, terms, rb, gb, e, G, U):
    """Every robot's onboard law at time tt (``physics.py``): own state and sensed
    neighbours at tt, own estimates ramped, the rest held; inputs of ``mute`` robots 0.
    Leaves the instances' normalized errors in ``e``."""
    N = xx.shape[0]
    S[:N] = xx
    for q in range(ramp_rows.size):
        for c in range(S.shape[1]):
            S[ramp_rows[q], c] = start[q, c] + slope[q, c] * (tt - t_k)
    funnel_evaluate(S, tt, eta, *bank, terms, rb, gb, e)  # type: ignore[call-arg]
    input_matrices(C, omni, xx, G)
    inputs_from_terms(G, terms, evaluator, u_max, U)
    for i in range(N):
        if mute[i]:
            U[i] = 0.0


@compiled
def _rhs(tt, xx, out, zoh, t_k, U, G, S, ramp_rows, start, slope, mute, eta, bank,
         evaluator, u_max, C, omni, gains, sign, eps, amp, freq, phase, terms, rb, gb, e,
         drift, w):
    """x' at (tt, xx) into ``out``: the onboard law's inputs (or the held ones, ZOH, with
    g(x) at xx), the coupling, the disturbance; the instances' e are left in ``e``."""
    if zoh:
        input_matrices(C, omni, xx, G)
    else:
        _onboard_inputs(tt, xx, t_k, S, ramp_rows, start, slope, mute, eta, bank, evaluator,
                        u_max, C, omni, terms, rb, gb, e, G, U)
    coupling(xx, gains, sign, eps, drift)
    disturbance_field(amp, freq, phase, tt, t_k, U, G, w, not zoh, terms, e, gb, evaluator)
    rates(xx, U, G, drift, w, out)


@compiled
def _monitor_substep(m, t_end, x, zoh, t_k, S, ramp_rows, start, slope, mute, eta, bank,
                     evaluator, u_max, C, omni, terms, rb, gb, e, G, U, truth_bank, truth,
                     e_min, e_max):
    """At the end of substep m: every task's exact robustness at x, and in ZOH mode the
    onboard law's funnels (evaluated with the tick-k view held, to monitor; U is kept)."""
    if truth.shape[1] > 0:
        exact_robustness(x, *truth_bank, truth[m])  # type: ignore[call-arg]
    if zoh:
        U_save = U.copy()
        _onboard_inputs(t_end, x, t_k, S, ramp_rows[:0], start, slope, mute, eta, bank,
                        evaluator, u_max, C, omni, terms, rb, gb, e, G, U)
        for q in range(e.size):
            e_min[q] = min(e_min[q], e[q])
            e_max[q] = max(e_max[q], e[q])
        U[:] = U_save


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
RTOL, ATOL = 1e-6, 1e-8     # the world's local error tolerance per step, relative / [m, rad]
MIN_STEP = 1e-9             # [s] below this the step is taken as failed (the law blew up)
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
def advance(X, t_k, h_max, substeps, zoh, U_zoh, S, ramp_rows, start, slope, mute, eta, bank,
            evaluator, u_max, C, omni, gains, sign, eps, amp, freq, phase, truth_bank,
            e_min, e_max, truth, steps, control, speed_limit, speed):
    """Integrate one tick, [t_k, t_k + substeps h_max), and return x(t_k + tick).

    Adaptive Dormand-Prince 5(4) with error control (RTOL, ATOL), the step at most
    ``h_max`` (the scenario's substep), each substep interval ending on its grid point.
    A fixed-step method is not enough for the onboard law: near a funnel's edge its gain
    grows as 1/(1 + e)^2 (J_psi eps of eq. (33)), and a 1 ms RK4 step, stable elsewhere,
    overshoots the edge there and blows up where the continuous loop stays inside.

    Onboard hold (``zoh`` False): every stage re-evaluates the onboard law; e_min / e_max
    take the normalized errors at the stages of accepted steps. Zero-order hold: the
    inputs ``U_zoh`` are held, and the law is evaluated at each substep's end only to
    monitor the funnels. ``truth[m]``: every task's exact robustness at the true states
    at the end of substep m. ``steps``: [accepted, rejected, failed (1 if the step fell
    below MIN_STEP: x is then not finite or the law too stiff to follow), right-hand
    sides evaluated].
    ``control``: the step size controller's state, carried from tick to tick and updated
    in place: [the next step, the last accepted error (PI control), 1 if the last step was
    rejected]; [h_max, 1e-4, 0] before the first tick.
    ``speed``: the run's speed record (``note_speeds``) against ``speed_limit`` (N,), the
    speed the certificate assumes for each robot; updated in place.
    """
    N, n = X.shape
    n_inst = evaluator.size
    terms = np.empty((n_inst, n))
    rb = np.empty(n_inst)
    gb = np.empty(n_inst)
    e = np.empty(n_inst)
    stage_e = np.empty((7, n_inst))
    G = np.empty_like(C)
    U = np.empty((N, n))
    drift = np.empty((N, n))
    w = np.empty((N, n))
    k = np.empty((7, N, n))
    xx = np.empty((N, n))
    step_speed = np.empty((N, SPEED_FIELDS))
    x = X.copy()
    if zoh:
        for i in range(N):
            for c in range(n):
                U[i, c] = 0.0 if mute[i] else U_zoh[i, c]
        for q in range(ramp_rows.size):
            S[ramp_rows[q]] = start[q]
    h = min(h_max, control[0])
    err_old = control[1]
    rejected_last = control[2] != 0.0
    have_first = False  # k[0] holds f(t, x) (the last stage of the previous step)
    t = t_k
    for m in range(substeps):
        t_end = t_k + (m + 1) * h_max
        while t < t_end and steps[2] == 0:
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
                _rhs(tt, xx, k[stage], zoh, t_k, U, G, S, ramp_rows, start, slope, mute, eta,
                     bank, evaluator, u_max, C, omni, gains, sign, eps, amp, freq, phase, terms,
                     rb, gb, e, drift, w)
                steps[3] += 1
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
                    scale = ATOL + RTOL * max(abs(x[i, c]), abs(xx[i, c]))
                    err += (h * local / scale) ** 2
            err = math.sqrt(err / (N * n))
            if err <= 1.0:  # accepted
                t = t_end if last else t + h
                x[:] = xx
                k[0] = k[6]
                have_first = True
                _keep_speeds(step_speed, speed)
                if not zoh:
                    for j in range(7):
                        for q in range(n_inst):
                            e_min[q] = min(e_min[q], stage_e[j, q])
                            e_max[q] = max(e_max[q], stage_e[j, q])
                    stage_e[0] = stage_e[6]
                steps[0] += 1
                grow = 5.0 if err == 0.0 else min(
                    5.0, SAFETY * err_old ** PI_BETA / err ** PI_EXPONENT)
                if rejected_last:
                    grow = min(grow, 1.0)
                err_old = max(err, 1e-4)
                rejected_last = False
                h = min(h_max, h * grow)
            else:  # rejected (a non-finite err rejects too)
                steps[1] += 1
                shrink = 0.2 if not err < math.inf else max(0.2, SAFETY * err ** -0.2)
                rejected_last = True
                h = h * shrink
                if h < MIN_STEP:
                    steps[2] = 1
        if steps[2] != 0:
            break
        _monitor_substep(m, t_end, x, zoh, t_k, S, ramp_rows, start, slope, mute, eta, bank,
                         evaluator, u_max, C, omni, terms, rb, gb, e, G, U, truth_bank, truth,
                         e_min, e_max)
    control[0], control[1], control[2] = h, err_old, 1.0 if rejected_last else 0.0
    return x


# --- the world's integrator for stiff ticks: Runge-Kutta-Chebyshev (integrator = "rkc") ---
#
# Where a task's funnel error nears its edge, the onboard law's gain grows as 1/(1 + e)^2
# and the loop gets stiff: on the generated 64-robot grid, the Jacobian of the onboard
# right-hand side has eigenvalues down to -1.07e5 1/s, all of them real (a finite-difference
# Jacobian at the costliest ticks: no imaginary part on any |lambda| > 1000). Dormand-Prince
# (``advance``) is then held by its stability, about 50 us a step, 700 right-hand
# sides a tick. A Chebyshev method's stability interval on the negative real axis grows as
# the square of its stage count s (about 0.65 s^2), so it steps at the substep with s near
# 10 there, and at s = 2 where the loop is not stiff.
#
# The method is RKC, second order, damping 2/13, with its embedded error estimate and
# step-size rule, after B. P. Sommeijer, L. F. Shampine and J. G. Verwer, "RKC: an explicit
# solver for parabolic PDEs", J. Comput. Appl. Math. 88 (1998) 315-326 (their RKC.f). The
# spectral radius that sets s is estimated by their nonlinear power method, warm-started
# from the last tick's vector, again after a rejected step and every ``REESTIMATE`` steps.
#
# Same contract as ``advance``: one tick in one call, steps ending on the substep grid, the
# funnels monitored at every right-hand side of an accepted step (onboard hold) and the
# exact robustness after every substep. It lives in this file because numba's on-disk cache
# sees a change to its own file only, not to a kernel it calls from another one.

DAMPING = 2.0 / 13.0   # w0 = 1 + DAMPING / s^2 (RKC.f)
MAX_STAGES = 200       # above this the step is shortened instead
REESTIMATE = 25        # accepted steps between two spectral radius estimates (RKC.f)
POWER_ITERATIONS = 50  # of the nonlinear power method, at most
# control: [next step, last accepted error, 1 if the last step was rejected, spectral
# radius (0: none yet), accepted steps since it was estimated, last accepted step]
RKC_CONTROL_SIZE = 6


@compiled
def _norm(a):
    acc = 0.0
    for i in range(a.shape[0]):
        for c in range(a.shape[1]):
            acc += a[i, c] * a[i, c]
    return math.sqrt(acc)


@compiled
def advance_rkc(X, t_k, h_max, substeps, zoh, U_zoh, S, ramp_rows, start, slope, mute, eta,
                bank, evaluator, u_max, C, omni, gains, sign, eps, amp, freq, phase,
                truth_bank, e_min, e_max, truth, steps, control, vector, speed_limit, speed):
    """Integrate one tick, [t_k, t_k + substeps h_max), and return x(t_k + tick).

    ``control`` (RKC_CONTROL_SIZE) and ``vector`` (the power method's last direction, shape
    of X) carry from tick to tick and are updated in place; zeros before the first tick.
    The other arguments are ``advance``'s.
    """
    N, n = X.shape
    n_inst = evaluator.size
    terms = np.empty((n_inst, n))
    rb = np.empty(n_inst)
    gb = np.empty(n_inst)
    e = np.empty(n_inst)
    G = np.empty_like(C)
    U = np.empty((N, n))
    drift = np.empty((N, n))
    w = np.empty((N, n))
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
    if zoh:
        for i in range(N):
            for c in range(n):
                U[i, c] = 0.0 if mute[i] else U_zoh[i, c]
        for q in range(ramp_rows.size):
            S[ramp_rows[q]] = start[q]
    h = min(h_max, control[0]) if control[0] > 0.0 else h_max
    err_old = control[1]
    rejected_last = control[2] != 0.0
    sprad = control[3]
    since = int(control[4])
    h_old = control[5]
    t = t_k
    # f at the step's start, and the funnels there (an accepted state: the tick's start)
    _rhs(t, x, fn, zoh, t_k, U, G, S, ramp_rows, start, slope, mute, eta, bank, evaluator,
         u_max, C, omni, gains, sign, eps, amp, freq, phase, terms, rb, gb, e, drift, w)
    steps[3] += 1
    note_speeds(fn, omni, t, speed_limit, speed)
    if not zoh:
        for q in range(n_inst):
            e_min[q] = min(e_min[q], e[q])
            e_max[q] = max(e_max[q], e[q])
    estimate = sprad <= 0.0  # then after a rejection, and every REESTIMATE steps
    for m in range(substeps):
        t_end = t_k + (m + 1) * h_max
        while t < t_end and steps[2] == 0:
            if estimate or since >= REESTIMATE:
                sprad = _spectral_radius(t, x, fn, v, vector, y, sprad, zoh, t_k, U, G, S,
                                         ramp_rows, start, slope, mute, eta, bank, evaluator,
                                         u_max, C, omni, gains, sign, eps, amp, freq, phase,
                                         terms, rb, gb, e, drift, w, steps)
                estimate, since = False, 0
            h = min(h, h_max, t_end - t)
            last = t + h >= t_end - 1e-15
            s = 1 + int(math.sqrt(1.0 + 1.54 * h * sprad))
            if s > MAX_STAGES:
                s = MAX_STAGES
                h = (s * s - 1.0) / (1.54 * sprad)
                last = False
                if h < MIN_STEP:  # too stiff to follow (as a step that underflows)
                    steps[2] = 1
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
                _rhs(t + h * thjm1, yjm1, F, zoh, t_k, U, G, S, ramp_rows, start, slope,
                     mute, eta, bank, evaluator, u_max, C, omni, gains, sign, eps, amp, freq,
                     phase, terms, rb, gb, e, drift, w)
                steps[3] += 1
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
            _rhs(t + h, y, fn1, zoh, t_k, U, G, S, ramp_rows, start, slope, mute, eta, bank,
                 evaluator, u_max, C, omni, gains, sign, eps, amp, freq, phase, terms, rb, gb,
                 e, drift, w)
            steps[3] += 1
            note_speeds(fn1, omni, t + h, speed_limit, step_speed)
            err = 0.0
            for i in range(N):
                for c in range(n):
                    est = 0.8 * (x[i, c] - y[i, c]) + 0.4 * h * (fn[i, c] + fn1[i, c])
                    scale = ATOL + RTOL * max(abs(x[i, c]), abs(y[i, c]))
                    err += (est / scale) ** 2
            err = math.sqrt(err / (N * n))
            if err <= 1.0:  # accepted
                if not zoh:
                    for q in range(n_inst):
                        e_min[q] = min(e_min[q], step_min[q], e[q])
                        e_max[q] = max(e_max[q], step_max[q], e[q])
                _keep_speeds(step_speed, speed)
                t = t_end if last else t + h
                x[:] = y
                fn[:] = fn1
                steps[0] += 1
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
                steps[1] += 1
                shrink = 0.1 if not err < math.inf else max(0.1, 0.8 / err ** (1.0 / 3.0))
                rejected_last = True
                estimate = True
                h = h * shrink
                if h < MIN_STEP:
                    steps[2] = 1
        if steps[2] != 0:
            break
        _monitor_substep(m, t_end, x, zoh, t_k, S, ramp_rows, start, slope, mute, eta, bank,
                         evaluator, u_max, C, omni, terms, rb, gb, e, G, U, truth_bank, truth,
                         e_min, e_max)
    control[0], control[1], control[2] = h, err_old, 1.0 if rejected_last else 0.0
    control[3], control[4], control[5] = sprad, since, h_old
    return x


@compiled
def _spectral_radius(t, x, fn, v, vector, fv, previous, zoh, t_k, U, G, S, ramp_rows, start,
                     slope, mute, eta, bank, evaluator, u_max, C, omni, gains, sign, eps, amp,
                     freq, phase, terms, rb, gb, e, drift, w, steps):
    """1.2 times the spectral radius of df/dx at (t, x), by the nonlinear power method
    (RKC.f, subroutine rkcrho), from the direction ``vector`` (updated in place).

    A right-hand side that is not finite at the probe (a state outside a funnel) keeps
    the ``previous`` estimate; the step's error control rejects what that gets wrong.
    Where x is 0 the probe starts from ``vector`` scaled to the perturbation, as RKC.f.
    Each evaluation is counted in ``steps[3]``.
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
        _rhs(t, v, fv, zoh, t_k, U, G, S, ramp_rows, start, slope, mute, eta, bank,
             evaluator, u_max, C, omni, gains, sign, eps, amp, freq, phase, terms, rb, gb, e,
             drift, w)
        steps[3] += 1
        dfnrm = 0.0
        for i in range(x.shape[0]):
            for c in range(x.shape[1]):
                dfnrm += (fv[i, c] - fn[i, c]) ** 2
        dfnrm = math.sqrt(dfnrm)
        if not dfnrm < math.inf:
            return previous if previous > 0.0 else 1.0 / MIN_STEP
        sigma_last = sigma
        sigma = dfnrm / dynrm
        if not sigma < math.inf:  # dynrm below the normal range
            return previous if previous > 0.0 else 1.0 / MIN_STEP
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


def _tiny_bank() -> tuple:
    """A one-instance, one-predicate bank with the argument types ``FunnelBank`` passes."""
    one, i1, b1 = np.ones(1), np.zeros(1, np.int64), np.ones(1, np.bool_)
    seg, empty_seg = np.array([0, 1], np.int64), np.array([0, 0], np.int64)
    return (seg, one, i1, one, one, one, one, empty_seg, one, one, one, one,
            b1, i1, i1 - 1, np.zeros((1, 2)), one, one, b1, ~b1,
            empty_seg, i1, i1, one, b1, one)


WARM = {
    "agent": ("observer_tick", "funnel_evaluate", "robot_input"),
    "world": ("advance", "advance_rkc", "exact_robustness", "funnel_evaluate", "input_matrices",
              "inputs_from_terms"),
}


def warm(role: str | None = None) -> None:
    """Load (or, the first time, compile) the kernels a process of ``role`` calls
    ("agent", "world"; None: every kernel), on tiny inputs of the types the laws pass.

    A cached kernel is loaded on its first call, at 0.1-0.3 s of CPU each. A process does
    it before it declares itself ready, so that the first tick does not pay for it: 64
    agents loading at their first tick on two cores missed the world's deadline.
    """
    names = WARM[role] if role else tuple(n for group in WARM.values() for n in group) \
        + ("coupling", "disturbance", "disturbance_field", "rates", "observer_root",
           "observer_step", "disagreements", "observer_levels")
    one = np.ones(1)
    bank = _tiny_bank()
    X = np.zeros((1, 3))
    G = np.zeros((1, 3, 3))
    b1, i1 = np.ones(1, np.bool_), np.zeros(1, np.int64)
    # The ignores: mypy gives a *-spread of unknown length (the bank) every parameter left.
    calls = {
        "observer_root": lambda: observer_root(one * 0.5, one * 0.1, np.empty(1)),
        "observer_step": lambda: observer_step(np.zeros((1, 3)), np.zeros((1, 3)), one, one,
                                               0.01, np.empty((1, 3)), np.empty((1, 3))),
        "observer_tick": lambda: observer_tick(np.zeros((1, 3)), np.zeros((1, 3)),
                                               np.array([0, 1], np.int64), one, 0.01, one,
                                               np.empty((1, 3)), np.empty((1, 3))),
        "observer_levels": lambda: observer_levels(
            one, one, one, one, one, np.zeros(2, np.int64), np.zeros(0, np.int64), one, one,
            one * 0.5, 0.01, 1, one, one, one, np.array([0, 1], np.int64),
            np.zeros(1, np.int64), one, b1, 1.0, np.empty(6)),
        "disagreements": lambda: disagreements(np.zeros((1, 3)), np.zeros((1, 3)),
                                               np.array([0, 1], np.int64), np.empty((1, 3))),
        "funnel_evaluate": lambda: funnel_evaluate(  # type: ignore[call-arg]
            np.zeros((2, 3)), 0.0, 1.0, *bank, np.zeros((1, 3)), np.empty(1), np.empty(1),
            np.empty(1)),
        "exact_robustness": lambda: exact_robustness(  # type: ignore[call-arg]
            np.zeros((2, 3)), *bank, np.empty(1)),
        "input_matrices": lambda: input_matrices(G, b1, X, G.copy()),
        "inputs_from_terms": lambda: inputs_from_terms(G, X, i1, 0.0, X.copy()),
        "robot_input": lambda: robot_input(G, b1, 0, np.zeros(3), np.zeros(3), 0.0,
                                           np.empty(3)),
        "coupling": lambda: coupling(X, one, 1.0, 0.1, X.copy()),
        "disturbance": lambda: disturbance(np.zeros((1, 3, 1)), np.zeros((1, 3, 1)),
                                           np.zeros((1, 3, 1)), 0.0, X.copy()),
        "disturbance_field": lambda: disturbance_field(np.zeros((1, 3, 1)), np.zeros((1, 3, 1)),
                                                       np.zeros((1, 3, 1)), 0.0, 0.0, X, G,
                                                       X.copy(), False, X, one, one, i1),
        "rates": lambda: rates(X, X, G, X, X, X.copy()),
        "advance": lambda: advance(X, 0.0, 1e-3, 1, False, X.copy(), np.zeros((2, 3)),
                                   np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 3)),
                                   ~b1, 1.0, bank, i1, 0.0, np.eye(3)[None].copy(), ~b1, one,
                                   -1.0, 1e-4, np.zeros((1, 3, 1)), np.zeros((1, 3, 1)),
                                   np.zeros((1, 3, 1)), bank, np.full(1, np.inf),
                                   np.full(1, -np.inf), np.zeros((1, 1)),
                                   np.zeros(4, np.int64), np.array([1e-3, 1e-4, 0.0]),
                                   one, np.zeros((1, SPEED_FIELDS))),
        "advance_rkc": lambda: advance_rkc(X, 0.0, 1e-3, 1, False, X.copy(), np.zeros((2, 3)),
                                           np.zeros(0, np.int64), np.zeros((0, 3)),
                                           np.zeros((0, 3)), ~b1, 1.0, bank, i1, 0.0,
                                           np.eye(3)[None].copy(), ~b1, one, -1.0, 1e-4,
                                           np.zeros((1, 3, 1)), np.zeros((1, 3, 1)),
                                           np.zeros((1, 3, 1)), bank, np.full(1, np.inf),
                                           np.full(1, -np.inf), np.zeros((1, 1)),
                                           np.zeros(4, np.int64), np.zeros(RKC_CONTROL_SIZE),
                                           np.zeros((1, 3)), one,
                                           np.zeros((1, SPEED_FIELDS))),
    }
    for name in names:
        calls[name]()
