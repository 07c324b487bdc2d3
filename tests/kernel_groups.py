"""The integrators' argument groups (``kernels.contract``) for plain test plants: robots in
R^3 with their inputs held, the coupling of eq. (3), no disturbance, no task monitored.
Used by tests/core/test_integrators.py and, on a copy of the package, by
tests/core/test_kernel_cache.py (``kernels`` is the package to build them for)."""

from __future__ import annotations

import numpy as np

import swarm_runtime.core.kernels


def groups(N, *, U=None, omni=False, gain=0.0, eps=1.0, substeps=1,
           kernels=swarm_runtime.core.kernels):
    """(law, plant, monitor, state) for N robots: inputs U held (zero-order hold), omni
    robots' first two input rows turned by their heading, coupling gain k and eps (sign -1,
    attractive), and one dummy task instance (the bank ``warmup`` builds) that nothing
    reads."""
    contract = kernels.contract
    U = np.zeros((N, 3)) if U is None else np.asarray(U, float)
    bank = kernels.warmup._tiny_bank()
    none, i1 = np.zeros(N, np.bool_), np.zeros(1, np.int64)
    law = contract.Law(True, U, np.zeros((N + 1, 3)), np.zeros(0, np.int64), np.zeros((0, 3)),
                       np.zeros((0, 3)), none, 1.0, bank, i1, 0.0)
    field = np.zeros((N, 3, 1))
    plant = contract.Plant(np.repeat(np.eye(3)[None], N, axis=0), np.full(N, omni),
                           np.full(N, float(gain)), -1.0, float(eps), field, field.copy(),
                           field.copy())
    monitor = contract.Monitor(bank, np.full(1, np.inf), np.full(1, -np.inf),
                               np.zeros((substeps, 0)), np.full(N, np.inf),
                               np.zeros((N, kernels.plant.SPEED_FIELDS)))
    return law, plant, monitor, contract.initial_state(N, 3)
