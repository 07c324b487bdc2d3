"""Agent dynamics of eq. (3) and of the case study, the coupling term and the disturbance.

Every agent's state is a row of a padded array ``X`` of shape (N, n) where n is the
largest state dimension in the swarm; unused trailing entries of smaller agents
stay zero. Positions are ``X[:, :2]``. Inputs ``U`` have the same padded shape.

Case study (Sec. "Case Study"):  x_i' = -f_i(x) + A_i (B_i^T)^{-1} R_i u_i + w_i(t),
with the sign and gain of the coupling f_i kept as parameters.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from . import kernels
from .scenarios.scenario import AgentSpec, CouplingSpec, DisturbanceSpec


def omni_B(L: float) -> np.ndarray:
    """B_i of the case study for body radius L (wheels at 0, 120, 240 degrees)."""
    c, s = np.cos(np.pi / 6), np.sin(np.pi / 6)
    return np.array([[0.0, c, -c], [-1.0, s, s], [L, L, L]])


def rotation(theta: np.ndarray) -> np.ndarray:
    """A_i(theta) for an array of angles, shape (..., 3, 3)."""
    theta = np.asarray(theta, dtype=float)
    c, s = np.cos(theta), np.sin(theta)
    A = np.zeros(theta.shape + (3, 3))
    A[..., 0, 0], A[..., 0, 1] = c, -s
    A[..., 1, 0], A[..., 1, 1] = s, c
    A[..., 2, 2] = 1.0
    return A


@dataclass(frozen=True)
class SwarmModel:
    """The input matrices g_i and the coupling of a whole swarm, vectorised.

    Attributes
    ----------
    ids : tuple of int
        Agent ids, in row order.
    dims : ndarray of int, shape (N,)
        State dimension of each agent.
    n : int
        Padded state width.
    C : ndarray, shape (N, n, n)
        Constant factor of g_i: (B_i^T)^{-1} R_i for omni robots, I for integrators.
    omni : ndarray of bool, shape (N,)
        Whether g_i is rotated by A_i(theta_i) (omni robots).
    gains : ndarray, shape (N,)
        Coupling gains k_i.
    """

    ids: tuple[int, ...]
    dims: np.ndarray
    n: int
    C: np.ndarray
    omni: np.ndarray
    gains: np.ndarray
    coupling_sign: float
    coupling_epsilon: float

    @classmethod
    def build(cls, agents: tuple[AgentSpec, ...], coupling: CouplingSpec) -> SwarmModel:
        dims = np.array([a.n for a in agents])
        n = int(dims.max())
        C = np.zeros((len(agents), n, n))
        for r, a in enumerate(agents):
            if a.model == "omni":
                C[r, :3, :3] = np.linalg.inv(omni_B(a.L).T) * a.R
            else:
                C[r, : a.n, : a.n] = np.eye(a.n)
        gains = np.array([coupling.gain if a.coupling_gain is None else a.coupling_gain
                          for a in agents])
        return cls(tuple(a.id for a in agents), dims, n, C,
                   np.array([a.model == "omni" for a in agents]), gains,
                   float(coupling.sign), float(coupling.epsilon))

    @cached_property
    def _rows(self) -> dict[int, int]:
        return {a: r for r, a in enumerate(self.ids)}

    def row(self, agent_id: int) -> int:
        return self._rows[agent_id]

    def input_of(self, row: int, x: np.ndarray, terms_sum: np.ndarray,
                 u_max: float | None = None) -> np.ndarray:
        """u = -g_i^T(x_i) terms_sum of the robot in ``row`` (eq. (34)), scaled to
        |u| <= u_max: ``laws.control_input(input_matrix_of(row, x), ...)`` in one call."""
        u = np.empty(self.n)
        kernels.plant.robot_input(self.C, self.omni, row, np.ascontiguousarray(x, dtype=float),
                            np.ascontiguousarray(terms_sum, dtype=float), u_max or 0.0, u)
        return u

    def input_matrix(self, X: np.ndarray) -> np.ndarray:
        """g_i(x_i) for every agent, shape (N, n, n): the rows of C rotated by A_i(theta_i)."""
        G = np.empty_like(self.C)
        kernels.plant.input_matrices(self.C, self.omni, np.ascontiguousarray(X, dtype=float), G)
        return G

    def input_matrix_of(self, row: int, x: np.ndarray) -> np.ndarray:
        """g_i(x_i) of one agent, shape (n, n)."""
        G = np.empty((1,) + self.C.shape[1:])
        kernels.plant.input_matrices(self.C[row: row + 1], self.omni[row: row + 1],
                               np.ascontiguousarray(x, dtype=float)[None], G)
        return G[0]

    def coupling(self, X: np.ndarray) -> np.ndarray:
        """sign * f_i(x) for every agent, shape (N, n); only position rows are non-zero.

        f_i = sum_{j != i} k_i (p_i - p_j) / (||p_i - p_j|| + eps), as printed.
        """
        X = np.ascontiguousarray(X, dtype=float)
        out = np.empty_like(X)
        kernels.plant.coupling(X, self.gains, self.coupling_sign, self.coupling_epsilon, out)
        return out

    def rates(self, X: np.ndarray, U: np.ndarray, w: np.ndarray, G: np.ndarray | None = None
              ) -> np.ndarray:
        """x' = sign f(x) + g(x) u + w of eq. (3), shape (N, n)."""
        X = np.ascontiguousarray(X, dtype=float)
        G = self.input_matrix(X) if G is None else G
        out = np.empty_like(X)
        kernels.plant.rates(X, np.ascontiguousarray(U, dtype=float), G, self.coupling(X), w, out)
        return out


class Disturbance:
    """w_i(t), bounded by ``amplitude`` in every component, of the spec's kind.

    "sines": per component, amplitude * sum_m a_m sin(2 pi f_m t + phi_m), sum_m a_m = 1;
    smooth, and a pure function of (seed, agent id, t): a run repeats exactly under the
    same seed. The other kinds (``DisturbanceSpec``) are laid out in the same arrays for
    ``kernels.plant.disturbance_field``; "adversarial" reads the robots' g(x) u, so it is a
    function of the closed loop's state that the world computes at every right-hand side:
    there against the gradient of the tasks that move each robot
    (``kernels.plant.disturbance_field``),
    here (the continuous loop, which has no onboard instances) against g(x) u.
    ``horizon`` sets the piecewise segments' length, and ``tick`` the tick that holds them
    in a continuous run (both are the run's).
    """

    def __init__(self, spec: DisturbanceSpec, seed: int, ids, dims, n: int,
                 tick: float = 0.01, horizon: float = 5.0):
        N, m = len(ids), spec.components
        self.kind = spec.kind
        self.tick = tick
        self.bound = spec.amplitude
        if spec.kind != "sines":
            self._lay_out(spec, seed, ids, dims, n, horizon)
            return
        self.amp = np.zeros((N, n, m))
        self.freq = np.zeros((N, n, m))
        self.phase = np.zeros((N, n, m))
        for r, (i, d) in enumerate(zip(ids, dims)):
            rng = np.random.default_rng([seed, i])
            weights = rng.uniform(0.2, 1.0, size=(d, m))
            self.amp[r, :d] = spec.amplitude * weights / weights.sum(axis=1, keepdims=True)
            self.freq[r, :d] = rng.uniform(spec.min_frequency, spec.max_frequency, size=(d, m))
            self.phase[r, :d] = rng.uniform(-np.pi, np.pi, size=(d, m))

    def _lay_out(self, spec: DisturbanceSpec, seed: int, ids, dims, n: int,
                 horizon: float) -> None:
        N = len(ids)
        K = spec.segments if spec.kind == "piecewise" else 1
        self.amp = np.zeros((N, n, K))
        self.freq = np.zeros((N, n, K))
        self.phase = np.zeros((N, n, K))
        if spec.kind == "piecewise":
            self.freq[0, 0, 0], self.phase[0, 0, 0] = kernels.plant.W_PIECEWISE, horizon / K
            rows = {a: r for r, a in enumerate(ids)}
            for entry in spec.values:
                r = rows[entry.agent]
                values = np.asarray(entry.w, dtype=float).reshape(K, -1)
                self.amp[r, : values.shape[1]] = values.T
        elif spec.kind == "adversarial":
            self.freq[0, 0, 0], self.phase[0, 0, 0] = kernels.plant.W_AGAINST, spec.saturation
            for r, d in enumerate(dims):
                self.amp[r, :d, 0] = spec.amplitude
        else:  # adversarial-observer: one segment, a steady drift at full amplitude
            self.freq[0, 0, 0], self.phase[0, 0, 0] = kernels.plant.W_PIECEWISE, horizon
            for r, (i, d) in enumerate(zip(ids, dims)):
                signs = np.random.default_rng([seed, 104729, i]).choice([-1.0, 1.0], size=d)
                self.amp[r, :d, 0] = spec.amplitude * signs

    @property
    def feedback(self) -> bool:
        """Whether w reads the robots' inputs (the kind "adversarial")."""
        return self.kind == "adversarial"

    def __call__(self, t: float, U: np.ndarray | None = None, G: np.ndarray | None = None
                 ) -> np.ndarray:
        """w(t), shape (N, n); the adversarial kind needs the inputs U (N, n) and g(x)
        (N, n, n), and takes none (w = 0) without them. Outside a tick's integration (a
        continuous run) the held kinds take the tick that contains t."""
        out = np.empty(self.amp.shape[:2])
        if self.kind == "sines":
            kernels.plant.disturbance(self.amp, self.freq, self.phase, float(t), out)
            return out
        N, n = out.shape
        U = np.zeros((N, n)) if U is None else np.ascontiguousarray(U, dtype=float)
        G = np.zeros((N, n, n)) if G is None else np.ascontiguousarray(G, dtype=float)
        t_k = self.tick * math.floor(t / self.tick + 1e-9)
        kernels.plant.disturbance_field(self.amp, self.freq, self.phase, float(t), t_k, U, G, out,
                                  False, np.zeros((0, n)), np.zeros(0), np.zeros(0),
                                  np.zeros(0, np.int64))
        return out
