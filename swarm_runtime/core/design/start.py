"""Where a design starts: the robots' initial states, the initial estimates drawn inside
the observer's funnels (Assumption 10), and a task's optimal robustness (rho^opt, the top
of the range its funnel may take). Pure: numpy, the stl package and, to find rho^opt,
scipy's optimiser (imported when asked).
"""

from __future__ import annotations

import math

import numpy as np

from .. import stl
from ..scenarios.scenario import Scenario


def initial_states(s: Scenario) -> dict[int, np.ndarray]:
    return {a.id: np.asarray(a.x0, dtype=float) for a in s.agents}


def draw_initial_estimates(matrices, rho0: dict[tuple[int, int], float], x0, seed: int,
                           fraction: float, signs: dict[int, np.ndarray] | None = None
                           ) -> dict[tuple[int, int], np.ndarray]:
    """x_hat(0) = x(0) + M_i^-1 xi(0), xi(0) = fraction * rho(0) * U(-1, 1) (Assumption 10).

    Drawn per target from a seed of its own, so that the draw does not depend on
    the order in which targets are visited. With ``signs`` (``worst_signs``, shape (n,)
    per target), xi(0) = fraction * rho(0) * signs instead: every component at its bound.
    """
    out = {}
    for target, mats in matrices.items():
        if not mats.order:
            continue
        rng = np.random.default_rng([seed, 7919, target])
        n = x0[target].shape[0]
        scale = np.array([rho0[(j, target)] for j in mats.order])[:, None]
        if signs is not None:
            xi0 = fraction * scale * np.broadcast_to(signs[target], (len(mats.order), n))
        else:
            xi0 = fraction * scale * rng.uniform(-1.0, 1.0, size=(len(mats.order), n))
        err = np.linalg.solve(mats.M, xi0)
        for row, j in enumerate(mats.order):
            out[(j, target)] = x0[target] + err[row]
    return out


def worst_signs(formulas, slots, x0, eta: float) -> dict[int, np.ndarray]:
    """The sign of xi(0) per target and component that lowers its readers' robustness.

    M_i^-1 has no negative entry (M_i is a nonsingular M-matrix, Lemma 5), so a xi(0) of
    one sign per component gives every estimator's error x~(0) = M_i^-1 xi(0) that sign;
    the sign is that of minus the summed gradient, at x(0), of the smooth robustness of
    every task that reads the target through an estimate (+1 where it is 0, or unread).

    Parameters
    ----------
    formulas : dict of int to formula
        The tasks as the design runs them.
    slots : dict of int to (known, estimated)
        Which agents each task reads through an estimate (``task_slots``).
    x0 : dict of int to ndarray, shape (n_i,)

    Returns
    -------
    dict of int to ndarray, shape (n_i,), entries +-1
    """
    total = {i: np.zeros(x.shape[0]) for i, x in x0.items()}
    for i, phi in formulas.items():
        psi = stl.non_temporal(phi)
        states = {a: x0[a] for a in stl.agents_of(psi)}
        grad = stl.robustness_gradient(psi, states, eta)
        for target in slots[i][1]:
            total[target] = total[target] + grad.get(target, 0.0)
    return {i: np.where(g > 0.0, -1.0, 1.0) for i, g in total.items()}


def optimal_robustness(formula, x0: dict[int, np.ndarray], eta: float) -> float:
    """rho^opt_psi = sup of the smooth robustness over the task's agents (local ascent).

    Exact for concave predicates (the paper's Assumption 9); for others it is the
    local optimum reached from x(0).
    """
    psi = stl.non_temporal(formula)
    agents = sorted(stl.agents_of(psi))
    if not agents:
        return math.inf
    sizes = [x0[a].shape[0] for a in agents]
    cuts = np.cumsum(sizes)[:-1]

    def unpack(z):
        return dict(zip(agents, np.split(z, cuts)))

    def objective(z):
        states = unpack(z)
        value = stl.smooth_robustness(psi, states, eta)
        grad = stl.robustness_gradient(psi, states, eta)
        return -value, -np.concatenate([grad[a] for a in agents])

    z0 = np.concatenate([x0[a] for a in agents])
    from scipy import optimize  # deferred: a process that loads a design needs no scipy
    result = optimize.minimize(objective, z0, jac=True, method="BFGS",
                               options={"gtol": 1e-10, "maxiter": 2000})
    value = -float(result.fun)
    return value if value < 1e12 else math.inf
