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

from dataclasses import dataclass

import numpy as np

from . import kernels, stl
from .records import Design, TaskFunnel, predicate_kind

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

    Examples
    --------
    Example 1 of the paper: agent 3 estimates agent 1; its neighbour 5 estimates 1 too,
    and its neighbour 2 senses 1 (``graph.disagreement_sources`` gives ``((5,), 1)``), so
    xi_1^3 = (x_hat^3_1 - x_hat^5_1) + (x_hat^3_1 - x_1).

    >>> x1 = np.array([0.0, 0.0, 0.0])
    >>> disagreement(np.array([1.0, 2.0, 0.0]), [np.array([0.5, 1.0, 0.0])], [x1])
    array([1.5, 3. , 0. ])
    """
    xi = np.zeros(own.shape)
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

    Examples
    --------
    Agent 3 of Example 1 (M_33 = 2): a disagreement ten times its funnel is pulled
    back inside it in one step, and the estimate moves against the disagreement.

    >>> new, e = observer_step(np.array([1.0]), np.array([1.0]), 2.0, 0.1, 0.01)
    >>> bool(abs(e[0]) < 1.0 and new[0] < 1.0)
    True
    """
    own = np.asarray(own, dtype=float)
    rows = np.ascontiguousarray(own.reshape(-1, own.shape[-1]))
    m = rows.shape[0]
    new, e_next = np.empty(rows.shape), np.empty(rows.shape)
    kernels.observer.observer_step(rows, np.ascontiguousarray(xi, dtype=float).reshape(rows.shape),
                          _per_row(degree, m), _per_row(rho_next, m), float(dt), new, e_next)
    return new.reshape(own.shape), e_next.reshape(own.shape)


def observer_slope(M: np.ndarray) -> float:
    """The common implicit slope D_i of the backward-Euler step for every estimator of one
    target: the largest M_jj of M_i (eq. (9)).

    With neighbours held, xi_j is affine in the own estimate with slope M_jj. Stepped with
    a common D_i >= M_jj instead, all of a target's estimators damp their steps alike, and
    their steps cancel in xi as the continuous law's rates do: near the funnel's edge, a
    row that hears the target only through its peers (h = 0) sees them move as far as it
    moves itself. Stepped each with its own M_jj, a row of smaller degree damps less and
    jumps further, and its neighbours' xi leave the funnel: a chain started at 0.99 rho(0)
    breaks at a 1 ms tick with M_jj and holds at 10 ms with D_i (docs/tick.md). In a
    steady drift the common slope lags more, so the design picks, per target, the slope
    whose tick certificate is the larger (``design.tick.observer_slopes``).
    """
    return float(np.max(np.diag(M))) if M.size else 0.0


def _per_row(value, m: int) -> np.ndarray:
    """A float or an (m,) array as a contiguous float (m,) array (the kernels' layout)."""
    a = np.asarray(value, dtype=float)
    return np.full(m, float(a)) if a.ndim == 0 else np.ascontiguousarray(a.reshape(m))


def observer_update(own: np.ndarray, sources: list, starts, rho_next: np.ndarray,
                    dt: float, slope=None) -> tuple[np.ndarray, np.ndarray]:
    """One estimator's tick for all its targets: eq. (10), then ``observer_step``.

    The same as ``disagreement`` per row followed by ``observer_step``, to the bit, in one
    compiled call instead of a Python loop over targets (this is every agent's tick).
    The implicit slope of row r is the larger of ``slope[r]`` (``observer_slope``: the
    largest M_jj among the target's estimators) and its number of sources.

    Parameters
    ----------
    own : ndarray, shape (m, n)
        x_hat of each target, one row per target.
    sources : list of ndarray, shape (n,)
        For row r, ``sources[starts[r]:starts[r + 1]]``: what ``disagreement`` compares
        it with (the peers' estimates, then the relayed states), in that order.
    starts : list of int or int64 ndarray, length m + 1
    rho_next : ndarray, shape (m,)
        rho(t_{k+1}) per row.

    Returns
    -------
    new_estimate, xi : ndarray, shape (m, n)
    """
    own = np.ascontiguousarray(own, dtype=float)
    m, n = own.shape
    new, xi = np.empty((m, n)), np.empty((m, n))
    kernels.observer.observer_tick(own, np.array(sources, dtype=float).reshape(-1, n),
                          np.asarray(starts, dtype=np.int64), _per_row(rho_next, m), float(dt),
                          _per_row(0.0 if slope is None else slope, m), new, xi)
    return new, xi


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
        self.kernel_args = self._pack()

    def _pack(self) -> tuple:
        """The bank as per-predicate arrays, segmented, for ``kernels.funnels.funnel_evaluate``."""
        p = self.n_pred
        is_norm = np.zeros(p, np.bool_)
        is_norm[self.norm_pred] = True
        pa = np.zeros(p, np.int64)
        pb = np.full(p, -1, np.int64)
        off = np.zeros((p, 2))
        bound = np.zeros(p)
        psign = np.zeros(p)
        a_tgt = np.zeros(p, np.bool_)
        b_tgt = np.zeros(p, np.bool_)
        pa[self.norm_pred], pb[self.norm_pred] = self.norm_a, self.norm_b
        off[self.norm_pred], bound[self.norm_pred] = self.norm_off, self.norm_bound
        psign[self.norm_pred] = self.norm_sign
        a_tgt[self.norm_pred], b_tgt[self.norm_pred] = self.norm_a_is_target, self.norm_b_is_target

        def segments(owner):  # entries are laid out predicate by predicate
            return np.concatenate(
                [[0], np.cumsum(np.bincount(owner, minlength=p))]).astype(np.int64)

        dl_pred, dl_w, dl0, dlinf, dll = self.dl
        f = np.ascontiguousarray
        return (f(np.append(self.starts, p), np.int64), f(self.rho_max), f(self.kind, np.int64),
                f(self.r), *(f(a) for a in self.gam),
                segments(dl_pred), f(dl_w), f(dl0), f(dlinf), f(dll),
                is_norm, pa, pb, off, bound, psign, a_tgt, b_tgt,
                segments(self.lin_pred), f(self.lin_src, np.int64), f(self.lin_comp, np.int64),
                f(self.lin_coeff), f(self.lin_is_target, np.bool_), f(self.lin_const))

    def _smooth_min(self, values: np.ndarray):
        """Segment-wise smooth min and its weights: of the robustness (eq. 32) or of Gamma
        (eq. 31)."""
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
        out = np.empty(self.n_inst)
        # The ignore: mypy gives a *-spread of unknown length every parameter left.
        kernels.funnels.exact_robustness(
            np.ascontiguousarray(S, dtype=float), *self.kernel_args, out)
        return out

    def evaluate(self, S: np.ndarray, t: float):
        """Evaluate every instance at sources ``S`` (shape (R, n)) and time ``t``.

        The loops are ``kernels.funnels.funnel_evaluate`` (the tests hold it to ``stl``'s smooth
        robustness, to ``Design.Gamma_bar`` and to finite differences);
        ``predicate_values`` and ``_smooth_min`` are its first two steps as array
        expressions, for the design's searches.

        Returns
        -------
        terms : ndarray, shape (n_inst, n)
            d rho_bar / d x_target * Gamma_bar^-1 J_psi eps per instance.
        rho_bar, Gamma_bar, e : ndarray, shape (n_inst,)
            Smooth robustness, smooth funnel and normalized error (before clipping).
            Outside (-1, 0) the funnel is broken and T_psi undefined: the law saturates
            there, and callers count e (returned unclipped) as a violation.
        """
        terms = np.empty((self.n_inst, self.n))
        rho_bar, Gamma_bar, e = np.empty(self.n_inst), np.empty(self.n_inst), np.empty(self.n_inst)
        if self.n_inst:
            # The ignore: as in exact_robustness.
            kernels.funnels.funnel_evaluate(
                np.ascontiguousarray(S, dtype=float), float(t), float(self.eta),
                *self.kernel_args, terms, rho_bar, Gamma_bar, e)
        return terms, rho_bar, Gamma_bar, e


def control_input(g: np.ndarray, terms_sum: np.ndarray, u_max: float | None = None
                  ) -> np.ndarray:
    """u_{l_i} = -g^T(x_{l_i}) sum_{l_j} (d rho_bar_{l_j} / d x_{l_i}) Gamma^-1 J eps, eq. (34).

    With an actuator bound (``u_max``), u is scaled down to |u| <= u_max, keeping its
    direction. That is not part of the paper's law, which is unbounded and, near a
    funnel's boundary, huge (J = -1/(e(e+1)) grows without limit); with a fault that
    breaks a funnel, the bound keeps the robots physical while the violation is
    recorded. The world's onboard loop computes the same kernel for every robot at once.
    """
    g = np.ascontiguousarray(g, dtype=float)
    u = np.empty((1, g.shape[1]))
    kernels.plant.inputs_from_terms(g[None], np.ascontiguousarray(terms_sum, dtype=float)[None],
                              np.zeros(1, np.int64), u_max or 0.0, u)
    return u[0]
