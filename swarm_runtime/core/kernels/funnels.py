"""The funnel bank's kernels (Theorem 2, eqs. (31)-(34); ``laws.FunnelBank``): every
instance's summand of the control law, and the exact robustness.
"""

from __future__ import annotations

import math

import numpy as np

from .jit import compiled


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
