"""The plant's kernels (eq. (3) and the case study's model; ``dynamics.SwarmModel``): the
input matrices, the coupling, the disturbance, the inputs of eq. (34), the speed record,
and the right-hand side that the integrators step (``physics.Plant``).
"""

from __future__ import annotations

import math

import numpy as np

from .jit import compiled
from .funnels import exact_robustness, funnel_evaluate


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


# The speed premise (``physics.Plant.speed``): per robot, [its peak speed, when,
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
def keep_speeds(step, record):
    """Fold an accepted step's record into the run's."""
    for i in range(record.shape[0]):
        if step[i, 0] > record[i, 0]:
            record[i, 0] = step[i, 0]
            record[i, 1] = step[i, 1]
        if step[i, 2] < record[i, 2]:
            record[i, 2] = step[i, 2]
            record[i, 3] = step[i, 3]


# --- the right-hand side of one tick (physics.Plant.advance) ---------------------------
#
# ``law`` and ``plant`` are the integrators' groups (``contract.Law``, ``contract.Plant``);
# ``work`` holds the right-hand side's scratch arrays (``work_arrays``), U among them: the
# held inputs in ZOH mode, the onboard law's otherwise.

@compiled
def work_arrays(N, n, n_inst, C):
    """Scratch for ``rhs``: (U, G, terms, rho_bar, Gamma_bar, e, drift, w)."""
    return (np.empty((N, n)), np.empty_like(C), np.empty((n_inst, n)), np.empty(n_inst),
            np.empty(n_inst), np.empty(n_inst), np.empty((N, n)), np.empty((N, n)))


@compiled
def hold_inputs(law, U):
    """Start a tick: in ZOH mode, U the held inputs (0 for ``mute`` robots) and the ramped
    rows of S at their tick-k values."""
    if law.zoh:
        N, n = U.shape
        for i in range(N):
            for c in range(n):
                U[i, c] = 0.0 if law.mute[i] else law.U_zoh[i, c]
        for q in range(law.ramp_rows.size):
            law.S[law.ramp_rows[q]] = law.start[q]


@compiled
def onboard_inputs(tt, xx, t_k, law, ramp_rows, plant, work):
    """Every robot's onboard law at time tt (``physics.py``): own state and sensed
    neighbours at tt, own estimates (``ramp_rows`` of S) ramped, the rest held; inputs of
    ``mute`` robots 0. Leaves the instances' normalized errors in ``e``."""
    U, G, terms, rb, gb, e, _, _ = work
    S, start, slope = law.S, law.start, law.slope
    N = xx.shape[0]
    S[:N] = xx
    for q in range(ramp_rows.size):
        for c in range(S.shape[1]):
            S[ramp_rows[q], c] = start[q, c] + slope[q, c] * (tt - t_k)
    funnel_evaluate(S, tt, law.eta, *law.bank, terms, rb, gb, e)
    input_matrices(plant.C, plant.omni, xx, G)
    inputs_from_terms(G, terms, law.evaluator, law.u_max, U)
    for i in range(N):
        if law.mute[i]:
            U[i] = 0.0


@compiled
def rhs(tt, xx, out, t_k, law, plant, work):
    """x' at (tt, xx) into ``out``: the onboard law's inputs (or the held ones, ZOH, with
    g(x) at xx), the coupling, the disturbance; the instances' e are left in ``work``."""
    U, G, terms, _, gb, e, drift, w = work
    if law.zoh:
        input_matrices(plant.C, plant.omni, xx, G)
    else:
        onboard_inputs(tt, xx, t_k, law, law.ramp_rows, plant, work)
    coupling(xx, plant.gains, plant.sign, plant.eps, drift)
    disturbance_field(plant.amp, plant.freq, plant.phase, tt, t_k, U, G, w, not law.zoh, terms,
                      e, gb, law.evaluator)
    rates(xx, U, G, drift, w, out)


@compiled
def monitor_substep(m, t_end, x, t_k, law, plant, work, monitor):
    """At the end of substep m: every task's exact robustness at x, and in ZOH mode the
    onboard law's funnels (evaluated with the tick-k view held, to monitor; U is kept)."""
    if monitor.truth.shape[1] > 0:
        exact_robustness(x, *monitor.truth_bank, monitor.truth[m])
    if law.zoh:
        U, e = work[0], work[5]
        U_save = U.copy()
        onboard_inputs(t_end, x, t_k, law, law.ramp_rows[:0], plant, work)
        for q in range(e.size):
            monitor.e_min[q] = min(monitor.e_min[q], e[q])
            monitor.e_max[q] = max(monitor.e_max[q], e[q])
        U[:] = U_save
