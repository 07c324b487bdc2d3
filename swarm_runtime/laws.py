"""The laws of the paper as pure functions of what one agent knows.

Observer (Sec. "Decentralized State Observer"):

- ``disagreement``: xi_i^j of eq. (10), from its definition: the estimator's own
  estimate against its peers' estimates and the relayed true state. (Never M x~,
  which no agent can compute.)
- ``normalized``/``transform``/``transform_jacobian``: e = xi / rho, T(e) = ln((1+e)/(1-e)),
  J_T(e) = 2 / (1 - e^2) (eq. 16).
- ``observer_rate``: the continuous update of eq. (18), x_hat' = -rho^-1 J_T(e) T(e).
- ``observer_step``: its sampled-data form (see ``observer_step``).

Controller (Sec. "Distributed Controller Design", Theorem 2):

- ``FunnelBank`` evaluates, for a batch of task instances, e = (rho_bar - rho_max) / Gamma_bar,
  eps = T_psi(e) = ln(-(e+1)/e), J_psi = -1/(e(e+1)) (eq. 33) and the term
  d rho_bar / d x_target * Gamma_bar^-1 J_psi eps of eq. (34). The input of agent l_i
  is u = -g^T(x) times the sum of those terms over the tasks of its cluster that read it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import stl
from .design import Design, TaskFunnel, predicate_kind

KIND_CODE = {"upper": 0, "lower": 1, "linear": 2}


# --- observer -------------------------------------------------------------------------

def disagreement(own: np.ndarray, peer_estimates, relayed_states) -> np.ndarray:
    """xi_i^j of eq. (10) for one estimator j of target i (all state components).

    Parameters
    ----------
    own : ndarray, shape (n,)
        x_hat_i^j, the estimator's own estimate.
    peer_estimates : sequence of ndarray, shape (n,)
        x_hat_i^l of each neighbour l of j that also estimates i (l in N_j cap N_i^k-hop).
    relayed_states : sequence of ndarray, shape (n,)
        x_i as relayed by each neighbour of j that senses i (|N_j cap N_i| copies); in
        Remark 3's mode, the one value x_i heard from i itself when j is its neighbour.
    """
    xi = np.zeros_like(own)
    for other in peer_estimates:
        xi += own - other
    for state in relayed_states:
        xi += own - state
    return xi


def transform(e):
    """T(e) = ln((1 + e) / (1 - e)), eq. (16)."""
    return np.log1p(e) - np.log1p(-e)


def transform_jacobian(e):
    """J_T(e) = 2 / (1 - e^2)."""
    return 2.0 / (1.0 - e * e)


def observer_rate(xi: np.ndarray, rho: float) -> np.ndarray:
    """x_hat' = -rho^-1 J_T(e) T(e), e = xi / rho (eq. 18). Requires |e| < 1."""
    e = xi / rho
    return -transform_jacobian(e) * transform(e) / rho


def observer_step(own: np.ndarray, xi: np.ndarray, degree, rho_next, dt: float
                  ) -> tuple[np.ndarray, np.ndarray]:
    """One sampled-data step of eq. (18): backward Euler in the own estimate, neighbours held.

    With the peers' estimates and the relayed state held at their tick-k values,
    xi is affine in the own estimate with slope ``degree`` = M_jj. Backward Euler
    x_hat+ = x_hat - dt rho+^-1 J_T(e+) T(e+), with e+ = xi+ / rho+, gives per component

        e+ + (dt degree / rho+^2) J_T(e+) T(e+) = xi / rho+,

    whose left side increases strictly from -inf to +inf on (-1, 1): a unique root
    for any right side. In eps = T(e): e = tanh(eps/2), J_T(e) T(e) = (1 + cosh eps) eps.

    Parameters
    ----------
    own, xi : ndarray, shape (m, n) or (n,)
        Own estimates and their disagreements at tick k, one row per target.
    degree, rho_next : float or ndarray, shape (m,)
        M_jj and rho(t_{k+1}) per row.

    Returns
    -------
    new_estimate : ndarray, same shape as ``own``
    e_next : ndarray, same shape
        The normalized disagreement this step predicts with the neighbours held; it is
        always inside (-1, 1). The actual e at tick k+1 also moves with the neighbours.
    """
    rho_next = np.asarray(rho_next, dtype=float)
    degree = np.asarray(degree, dtype=float)
    if np.ndim(own) == 2:
        rho_next, degree = rho_next[:, None], degree[:, None]
    eps = _solve_observer_root(xi / rho_next, dt * degree / (rho_next * rho_next))
    step = (1.0 + np.cosh(eps)) * eps
    return own - (dt / rho_next) * step, np.tanh(0.5 * eps)


def _solve_observer_root(target: np.ndarray, c) -> np.ndarray:
    """Root of tanh(eps/2) + c (1 + cosh eps) eps = target, vectorised, safeguarded Newton.

    The left side is odd and strictly increasing, so we solve for |eps| on a bracket
    [0, hi] and restore the sign. Upper brackets: 2 c |eps| >= |target|; cosh|eps| >=
    |target| / c once |eps| >= 1; and T(|target|) when |target| < 1.
    """
    mag = np.abs(np.asarray(target, dtype=float))
    c = np.broadcast_to(np.asarray(c, dtype=float), mag.shape)
    with np.errstate(divide="ignore", invalid="ignore"):
        b1 = np.where(c > 0, mag / (2.0 * c), np.inf)
        b2 = np.where(c > 0, np.maximum(1.0, np.arccosh(np.maximum(mag / c, 1.0))), np.inf)
    b3 = np.where(mag < 1.0, transform(np.minimum(mag, 1 - 1e-16)), np.inf)
    hi = np.minimum(np.minimum(b1, b2), b3)
    lo = np.zeros_like(hi)
    x = np.minimum(hi, transform(np.minimum(mag, 0.999999)))  # the c -> 0 root
    for _ in range(100):
        ch = np.cosh(x)
        f = np.tanh(0.5 * x) + c * (1.0 + ch) * x - mag
        np.copyto(lo, x, where=f < 0)
        np.copyto(hi, x, where=f > 0)
        fp = 0.5 / np.cosh(0.5 * x) ** 2 + c * (1.0 + ch + x * np.sinh(x))
        newton = x - f / fp
        x_new = np.where((newton > lo) & (newton < hi), newton, 0.5 * (lo + hi))
        done = np.max(np.abs(x_new - x) - 4e-16 * np.maximum(1.0, np.abs(x))) <= 0
        x = x_new
        if done:
            break
    return np.copysign(x, target)


# --- controller ----------------------------------------------------------------------

@dataclass(frozen=True)
class TaskInstance:
    """One evaluation of a task's funnel law, for the term that enters ``target``'s input.

    ``sources`` maps each agent of the task to the row of the source array the
    evaluator reads it from.
    """

    task: TaskFunnel
    target: int
    sources: dict


class FunnelBank:
    """Vectorised funnel law (Theorem 2) over a batch of task instances.

    Every instance reads its agents' states from rows of a source array S of shape
    (R, n) laid out by the caller. ``terms(S, t)`` returns, per instance, the vector
    d rho_bar / d x_target * Gamma_bar^-1 J_psi eps (shape (n,)), i.e. the summand of eq. (34).
    """

    def __init__(self, design: Design, instances: list[TaskInstance], n: int):
        self.eta = design.eta
        self.n = n
        self.instances = list(instances)
        norm_a, norm_b, norm_off, norm_bound, norm_sign, norm_pred = [], [], [], [], [], []
        lin_pred, lin_src, lin_comp, lin_coeff = [], [], [], []
        lin_const = []
        pred_inst, kinds, radii = [], [], []
        gam_v0, gam_vinf, gam_l = [], [], []
        dl_pred, dl_w, dl_v0, dl_vinf, dl_l = [], [], [], [], []
        rho_max, target_row = [], []
        starts = []
        p = 0
        for n_inst, inst in enumerate(self.instances):
            task = inst.task
            rho_max.append(task.rho_max)
            target_row.append(inst.sources[inst.target])
            starts.append(p)
            for conj in task.conjuncts:
                kind, base = predicate_kind(conj.predicate)
                negated = isinstance(conj.predicate, stl.Not)
                pred_inst.append(n_inst)
                kinds.append(KIND_CODE[conj.kind])
                radii.append(conj.r)
                gam_v0.append(conj.gamma.v0)
                gam_vinf.append(conj.gamma.vinf)
                gam_l.append(conj.gamma.l)
                for agent, weight in conj.estimated:
                    delta = design.bounds[(task.agent, agent)].delta
                    dl_pred.append(p)
                    dl_w.append(weight)
                    dl_v0.append(delta.v0)
                    dl_vinf.append(delta.vinf)
                    dl_l.append(delta.l)
                sign = -1.0 if negated else 1.0
                if isinstance(base, stl.NormPredicate):
                    norm_pred.append(p)
                    norm_a.append(inst.sources[base.agents[0]])
                    norm_b.append(inst.sources[base.agents[1]] if len(base.agents) > 1 else -1)
                    norm_off.append(base.offset)
                    norm_bound.append(base.bound)
                    norm_sign.append(sign if base.upper else -sign)
                    lin_const.append(0.0)
                else:
                    for agent, comp, coeff in base.terms:
                        lin_pred.append(p)
                        lin_src.append(inst.sources[agent])
                        lin_comp.append(comp)
                        lin_coeff.append(sign * coeff)
                    lin_const.append(sign * base.const)
                p += 1
        self.n_pred = p
        self.n_inst = len(self.instances)
        ia = np.asarray
        self.starts = ia(starts, dtype=int)
        self.pred_inst = ia(pred_inst, dtype=int)
        self.kind = ia(kinds, dtype=int)
        self.r = ia(radii, dtype=float)
        self.gam = (ia(gam_v0, dtype=float), ia(gam_vinf, dtype=float), ia(gam_l, dtype=float))
        self.dl = (ia(dl_pred, dtype=int), ia(dl_w, dtype=float), ia(dl_v0, dtype=float),
                   ia(dl_vinf, dtype=float), ia(dl_l, dtype=float))
        self.norm_pred = ia(norm_pred, dtype=int)
        self.norm_a = ia(norm_a, dtype=int)
        self.norm_b = ia(norm_b, dtype=int)
        self.norm_off = ia(norm_off, dtype=float).reshape(-1, 2)
        self.norm_bound = ia(norm_bound, dtype=float)
        self.norm_sign = ia(norm_sign, dtype=float)
        self.norm_has_b = self.norm_b >= 0
        self.lin_pred = ia(lin_pred, dtype=int)
        self.lin_src = ia(lin_src, dtype=int)
        self.lin_comp = ia(lin_comp, dtype=int)
        self.lin_coeff = ia(lin_coeff, dtype=float)
        self.lin_const = ia(lin_const, dtype=float)
        self.lin_mask = np.ones(p, bool)
        self.lin_mask[self.norm_pred] = False
        self.rho_max = ia(rho_max, dtype=float)
        self.target_row = ia(target_row, dtype=int)
        # Which predicate endpoints are the instance's target (their gradient is the term).
        self.norm_a_is_target = self.norm_a == self.target_row[self.pred_inst[self.norm_pred]] \
            if p else np.zeros(0, bool)
        self.norm_b_is_target = self.norm_b == self.target_row[self.pred_inst[self.norm_pred]] \
            if p else np.zeros(0, bool)
        self.lin_is_target = self.lin_src == self.target_row[self.pred_inst[self.lin_pred]] \
            if len(lin_pred) else np.zeros(0, bool)
        self._gamma_cache: tuple[float, np.ndarray] | None = None

    def Gamma(self, t: float) -> np.ndarray:
        """Gamma_{i,j}(t) = gamma - rho^t of every predicate (defined before eq. 28)."""
        if self._gamma_cache is not None and self._gamma_cache[0] == t:
            return self._gamma_cache[1]
        v0, vinf, lg = self.gam
        gamma = (v0 - vinf) * np.exp(-lg * t) + vinf
        pred, w, d0, dinf, dl = self.dl
        delta = np.bincount(pred, w * ((d0 - dinf) * np.exp(-dl * t) + dinf),
                            minlength=self.n_pred)
        rho_t = np.where(self.kind == 0, self.r ** 2 - np.maximum(self.r - delta, 0.0) ** 2,
                         np.where(self.kind == 1, 2 * self.r * delta + delta ** 2, delta))
        G = gamma - rho_t
        self._gamma_cache = (t, G)
        return G

    def _smooth_min(self, values: np.ndarray):
        """Segment-wise smooth min and its weights: of the robustness (eq. 32) or of Gamma (eq. 31)."""
        m = np.minimum.reduceat(values, self.starts)
        ex = np.exp(-self.eta * (values - m[self.pred_inst]))
        total = np.add.reduceat(ex, self.starts)
        return m - np.log(total) / self.eta, ex / total[self.pred_inst]

    def predicate_values(self, S: np.ndarray):
        """P of every predicate at sources ``S``; also the norm predicates' vectors v."""
        P = np.empty(self.n_pred)
        v = None
        if len(self.norm_pred):
            v = S[self.norm_a, :2] - self.norm_off
            v[self.norm_has_b] -= S[self.norm_b[self.norm_has_b], :2]
            P[self.norm_pred] = self.norm_sign * (self.norm_bound - np.einsum("ij,ij->i", v, v))
        if self.lin_mask.any():
            lin = np.bincount(self.lin_pred, self.lin_coeff * S[self.lin_src, self.lin_comp],
                              minlength=self.n_pred) + self.lin_const
            P[self.lin_mask] = lin[self.lin_mask]
        return P, v

    def exact_robustness(self, S: np.ndarray) -> np.ndarray:
        """rho^psi of each instance in the exact (min) semantics, shape (n_inst,)."""
        P, _ = self.predicate_values(S)
        return np.minimum.reduceat(P, self.starts)

    def evaluate(self, S: np.ndarray, t: float):
        """Evaluate every instance at sources ``S`` (shape (R, n)) and time ``t``.

        Returns
        -------
        terms : ndarray, shape (n_inst, n)
            d rho_bar / d x_target * Gamma_bar^-1 J_psi eps per instance.
        rho_bar, Gamma_bar, e : ndarray, shape (n_inst,)
            Smooth robustness, smooth funnel and normalized error (before clipping).
        """
        P, v = self.predicate_values(S)
        rho_bar, weight = self._smooth_min(P)
        Gamma_bar, _ = self._smooth_min(self.Gamma(t))
        e = (rho_bar - self.rho_max) / Gamma_bar
        # Outside (-1, 0) the funnel is broken and T_psi undefined: the law saturates there,
        # and callers count e (returned unclipped) as a violation.
        ec = np.clip(e, -1.0 + 1e-12, -1e-12)
        eps = np.log(-(ec + 1.0) / ec)
        J = -1.0 / (ec * (ec + 1.0))
        coeff = J * eps / Gamma_bar
        # d rho_bar / d x_target: softmin weight times each predicate's gradient there.
        terms = np.zeros((self.n_inst, self.n))
        if len(self.norm_pred):
            scale = (weight[self.norm_pred] * self.norm_sign * -2.0)[:, None] * v
            inst = self.pred_inst[self.norm_pred]
            for comp in (0, 1):
                terms[:, comp] += np.bincount(inst, scale[:, comp] * self.norm_a_is_target,
                                              minlength=self.n_inst)
                terms[:, comp] -= np.bincount(inst, scale[:, comp] * self.norm_b_is_target,
                                              minlength=self.n_inst)
        if len(self.lin_pred):
            inst = self.pred_inst[self.lin_pred]
            contrib = weight[self.lin_pred] * self.lin_coeff * self.lin_is_target
            for comp in range(self.n):
                mask = self.lin_comp == comp
                terms[:, comp] += np.bincount(inst[mask], contrib[mask], minlength=self.n_inst)
        return terms * coeff[:, None], rho_bar, Gamma_bar, e


def control_input(g: np.ndarray, terms_sum: np.ndarray, u_max: float | None = None
                  ) -> np.ndarray:
    """u_{l_i} = -g^T(x_{l_i}) sum_{l_j} (d rho_bar_{l_j} / d x_{l_i}) Gamma^-1 J eps, eq. (34),
    saturated to |u| <= u_max when the scenario bounds the actuators."""
    return saturate(-g.T @ terms_sum, u_max)


def saturate(u: np.ndarray, u_max: float | None) -> np.ndarray:
    """Scale each input (last axis) down to Euclidean norm u_max; None leaves it unbounded.

    Not part of the paper's law, which is unbounded and, near a funnel's boundary, huge
    (J = -1/(e(e+1)) grows without limit). With a fault that breaks a funnel, a bound
    keeps the robots physical while the violation is recorded.
    """
    if u_max is None:
        return u
    norm = np.linalg.norm(u, axis=-1, keepdims=True)
    return u * np.minimum(1.0, u_max / np.maximum(norm, 1e-300))
