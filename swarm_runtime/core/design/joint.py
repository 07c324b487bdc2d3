"""The best the agents can do together: condition (iii)'s sup over every agent's state
(``joint_feasibility``), and Step C's inner problem, the best one cluster's states can do
for given places of the agents it estimates (``InnerProblem``)."""

from __future__ import annotations

import itertools
import math

import numpy as np

from .. import stl
from ..laws import FunnelBank, TaskInstance


def _optimize():
    """scipy.optimize, imported on first use: a process that loads a design needs no scipy."""
    from scipy import optimize
    return optimize


SHARP = 20.0          # smooth-min sharpness of the inner search


class InnerProblem:
    """max over the cluster's states of min_i [rho_bar_i - L_i - MARGIN Gamma_bar_i].

    The cluster's tasks are one ``laws.FunnelBank`` (one instance per owner) over a source
    array S: one row per agent the cluster moves (the optimisation variables), then one
    row per estimated slot (owner, agent), whose position is the candidate y.

    With ``vertices`` (slot -> points, shape (V, 2)), there is instead one row per slot and
    point, and one instance per owner and combination of its slots' points: the problem is
    then max over the cluster's states of the least over every owner and combination, for
    states that must serve every place of the estimates at once.
    """

    def __init__(self, design, owners, free, x0, need, movable=None, vertices=None):
        self.owners = owners
        self.n = max(v.shape[0] for v in x0.values())
        self.free = free
        slots = [(i, m) for i in owners for m in design.tasks[i].estimated]
        self.slots = [] if vertices is not None else slots
        row = {a: r for r, a in enumerate(free)}
        points = {slot: vertices[slot] if vertices is not None else None for slot in slots}
        slot_rows: dict = {}
        rows = len(free)
        for slot in slots:
            at = points[slot]
            count = 1 if at is None else len(at)
            slot_rows[slot] = list(range(rows, rows + count))
            rows += count
        self.S0 = np.zeros((rows, self.n))
        for a, r in row.items():
            self.S0[r, : x0[a].shape[0]] = x0[a]
        for (i, m), where in slot_rows.items():
            for k, r in enumerate(where):
                self.S0[r, : x0[m].shape[0]] = x0[m]
                if (at := points[(i, m)]) is not None:
                    self.S0[r, :2] = at[k]
        instances, self.inst_owner = [], []
        for i in owners:
            task = design.tasks[i]
            own = [(a, slot_rows[(i, a)]) for a in task.estimated]
            for combo in itertools.product(*(where for _, where in own)):
                sources = {a: row[a] for a in task.known}
                sources.update({a: r for (a, _), r in zip(own, combo)})
                instances.append(TaskInstance(task, i, sources))
                self.inst_owner.append(i)
        self.need = np.array([need[i] for i in self.inst_owner])
        self.bank = FunnelBank(design, instances, self.n)
        self.mask = np.zeros(self.S0.shape, bool)
        for r, a in enumerate(free):
            self.mask[r, : x0[a].shape[0]] = True
        # Slots placed by the search: y = c + R v / sqrt(1 + |v|^2), v free (inside the disk).
        movable = movable or {}
        self.movable = [(slot_rows[slot][0], np.asarray(c, float), float(R))
                        for slot, (c, R) in movable.items()]
        self.n_state = int(self.mask.sum())
        self.start = None

    def _sources(self, z, y):
        """The source array at cluster state z and estimated places y, and the chain
        rule of each placed formation member's position in its free parameters."""
        S = self.S0.copy()
        S[self.mask] = z[: self.n_state]
        for r, slot in enumerate(self.slots):
            S[len(self.free) + r, :2] = y[slot]
        chains = []
        for m, (row, c, R) in enumerate(self.movable):
            v = z[self.n_state + 2 * m: self.n_state + 2 * m + 2]
            scale = math.sqrt(1.0 + float(v @ v))
            S[row, :2] = c + R * v / scale
            chains.append(R * (np.eye(2) / scale - np.outer(v, v) / scale ** 3))
        return S, chains

    def least(self, z, y) -> float:
        """min_i [rho_bar_i - need_i] at the cluster state z: a lower bound on the inner max."""
        P, _ = self.bank.predicate_values(self._sources(z, y)[0])
        return float((self.bank._smooth_min(P)[0] - self.need).min())

    def _values_and_jac(self, z, y):
        S, chains = self._sources(z, y)
        b = self.bank
        P, v = b.predicate_values(S)
        rho_bar, w = b._smooth_min(P)
        # d rho_bar_i / d S, one (rows, n) block per task: softmin weights times the
        # predicate gradients (norm: -2 sign v at its first agent, +2 sign v at its second).
        G = np.zeros((b.n_inst,) + S.shape)
        if len(b.norm_pred):
            g = (w[b.norm_pred] * b.norm_sign * -2.0)[:, None] * v
            t_norm = b.pred_inst[b.norm_pred]
            has_b = b.norm_has_b
            for c in (0, 1):
                np.add.at(G[:, :, c], (t_norm, b.norm_a), g[:, c])
                np.add.at(G[:, :, c], (t_norm[has_b], b.norm_b[has_b]), -g[has_b, c])
        if len(b.lin_pred):
            np.add.at(G, (b.pred_inst[b.lin_pred], b.lin_src, b.lin_comp),
                      w[b.lin_pred] * b.lin_coeff)
        jac = G[:, self.mask]
        if self.movable:
            extra = [G[:, row, :2] @ chain for (row, _, _), chain in zip(self.movable, chains)]
            jac = np.hstack([jac] + extra)
        return rho_bar - self.need, jac

    def solve(self, y) -> tuple[float, int]:
        """A lower bound on the inner max: the min over tasks at the point that
        maximises their smooth minimum (sharpness SHARP; BFGS, warm-started)."""

        def objective(z):
            vals, jac = self._values_and_jac(z, y)
            low = vals.min()
            w = np.exp(-SHARP * (vals - low))
            total = w.sum()
            return -(low - math.log(total) / SHARP), -(w / total) @ jac

        z0 = self.start if self.start is not None else np.concatenate(
            [self.S0[self.mask], np.zeros(2 * len(self.movable))])
        result = _optimize().minimize(objective, z0, jac=True, method="BFGS",
                                   options={"maxiter": 60, "gtol": 1e-6})
        z = result.x if np.all(np.isfinite(result.x)) else z0
        v, _ = self._values_and_jac(z, y)
        v0, _ = self._values_and_jac(z0, y)
        if not np.all(np.isfinite(v)) or v.min() < v0.min():
            z, v = z0, v0
        self.start = z
        worst = int(np.argmin(v))
        return float(v[worst]), self.inst_owner[worst]


def joint_feasibility(formulas, margins, x0, agent_dims) -> tuple[float, tuple[int, int], dict]:
    """Condition (iii): sup_x min_{i,j} [P_ij(x) - max_window rho^t_ij], and the binding conjunct.

    Solved as the epigraph problem max s s.t. P_ij(x) - c_ij >= s (SLSQP); a global
    optimum for concave predicates. The third value is the maximiser, per agent: the
    witness that the anchors (``augment.anchor_tasks``) are centred on.
    """
    agents = sorted(x0)
    sizes = [agent_dims[a] for a in agents]
    offsets = dict(zip(agents, np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(int)))
    nz = int(sum(sizes))
    items = [(i, j, pred, margins[(i, j)])
             for i, phi in formulas.items()
             for j, pred in enumerate(stl.predicates_of(stl.non_temporal(phi)))]
    if not items:
        return math.inf, (0, 0), {a: np.asarray(x0[a], float) for a in agents}

    def states(z):
        return {a: z[offsets[a]: offsets[a] + agent_dims[a]] for a in agents}

    def values(z):
        st = states(z[:nz])
        return np.array([stl.predicate_value(p, st) - c for _, _, p, c in items])

    def constraint(z):
        return values(z) - z[nz]

    def constraint_jac(z):
        st = states(z[:nz])
        jac = np.zeros((len(items), nz + 1))
        for row, (_, _, p, _) in enumerate(items):
            for a, g in stl.predicate_gradient(p, st).items():
                jac[row, offsets[a]: offsets[a] + agent_dims[a]] = g
        jac[:, nz] = -1.0
        return jac

    z0 = np.concatenate([x0[a] for a in agents] + [[values(np.concatenate(
        [x0[a] for a in agents] + [[0.0]])).min()]])
    result = _optimize().minimize(
        lambda z: -z[nz], z0, jac=lambda z: np.r_[np.zeros(nz), -1.0], method="SLSQP",
        constraints=[{"type": "ineq", "fun": constraint, "jac": constraint_jac}],
        options={"maxiter": 500, "ftol": 1e-10})
    v = values(result.x)
    worst = int(np.argmin(v))
    return float(v[worst]), (items[worst][0], items[worst][1]), states(result.x[:nz])


# Step C over time: [0, end of the cluster's last window] in cells, each bounded from
# below by ``cluster_margin`` over the cell. The first partition cuts at the windows' ends
# and keeps cells at most end / INITIAL_CELLS wide; then the least cell is halved until it
