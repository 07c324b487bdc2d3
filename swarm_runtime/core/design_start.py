"""Where a design starts: the robots' initial states, the initial estimates drawn inside
the observer's funnels (Assumption 10), and a task's optimal robustness (rho^opt, the top
of the range its funnel may take). Pure: numpy, the stl package and, to find rho^opt,
scipy's optimiser (imported when asked).
"""

from __future__ import annotations

import math

import numpy as np

from . import stl
from .scenario import Scenario


def initial_states(s: Scenario) -> dict[int, np.ndarray]:
    return {a.id: np.asarray(a.x0, dtype=float) for a in s.agents}


def draw_initial_estimates(matrices, rho0: dict[tuple[int, int], float], x0, seed: int,
                           fraction: float) -> dict[tuple[int, int], np.ndarray]:
    """x_hat(0) = x(0) + M_i^-1 xi(0), xi(0) = fraction * rho(0) * U(-1, 1) (Assumption 10).

    Drawn per target from a seed of its own, so that the draw does not depend on
    the order in which targets are visited.
    """
    out = {}
    for target, mats in matrices.items():
        if not mats.order:
            continue
        rng = np.random.default_rng([seed, 7919, target])
        n = x0[target].shape[0]
        scale = np.array([rho0[(j, target)] for j in mats.order])[:, None]
        xi0 = fraction * scale * rng.uniform(-1.0, 1.0, size=(len(mats.order), n))
        err = np.linalg.solve(mats.M, xi0)
        for row, j in enumerate(mats.order):
            out[(j, target)] = x0[target] + err[row]
    return out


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
