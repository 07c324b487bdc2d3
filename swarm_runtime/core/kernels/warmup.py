"""``warm()``: load (or compile) the kernels a process calls, on tiny inputs.
"""

from __future__ import annotations

import numpy as np

from . import dopri5, funnels, observer, plant, rkc
from .contract import Law, Monitor, Options, Plant, initial_state


def _tiny_bank() -> tuple:
    """A one-instance, one-predicate bank with the argument types ``FunnelBank`` passes."""
    one, i1, b1 = np.ones(1), np.zeros(1, np.int64), np.ones(1, np.bool_)
    seg, empty_seg = np.array([0, 1], np.int64), np.array([0, 0], np.int64)
    return (seg, one, i1, one, one, one, one, empty_seg, one, one, one, one,
            b1, i1, i1 - 1, np.zeros((1, 2)), one, one, b1, ~b1,
            empty_seg, i1, i1, one, b1, one)


# The kernels each process calls, by role; warm(None) loads every kernel.
WARM = {
    "agent": ("observer.observer_tick", "funnels.funnel_evaluate", "plant.robot_input"),
    "world": ("dopri5.advance_dopri5", "rkc.advance_rkc", "funnels.exact_robustness",
              "funnels.funnel_evaluate", "plant.input_matrices", "plant.inputs_from_terms"),
}
OTHERS = ("plant.coupling", "plant.disturbance", "plant.disturbance_field", "plant.rates",
          "observer.observer_root", "observer.observer_step", "observer.disagreements",
          "observer.observer_levels")


def tiny_tick() -> tuple:
    """The integrators' groups for one robot with one task instance, with the argument
    types ``physics.Plant`` passes: (law, plant, monitor, state, options)."""
    one, b1, i1 = np.ones(1), np.ones(1, np.bool_), np.zeros(1, np.int64)
    bank = _tiny_bank()
    X = np.zeros((1, 3))
    law = Law(False, X.copy(), np.zeros((2, 3)), np.zeros(0, np.int64), np.zeros((0, 3)),
              np.zeros((0, 3)), ~b1, 1.0, bank, i1, 0.0)
    plant_ = Plant(np.eye(3)[None].copy(), ~b1, one, -1.0, 1e-4, np.zeros((1, 3, 1)),
                   np.zeros((1, 3, 1)), np.zeros((1, 3, 1)))
    monitor = Monitor(bank, np.full(1, np.inf), np.full(1, -np.inf), np.zeros((1, 1)), one,
                      np.zeros((1, plant.SPEED_FIELDS)))
    return law, plant_, monitor, initial_state(1, 3), Options()


def warm(role: str | None = None) -> None:
    """Load (or, the first time, compile) the kernels a process of ``role`` calls
    ("agent", "world"; None: every kernel), on tiny inputs of the types the laws pass.

    A cached kernel is loaded on its first call, at 0.1-0.3 s of CPU each. A process does
    it before it declares itself ready, so that the first tick does not pay for it: 64
    agents loading at their first tick on two cores missed the world's deadline.
    """
    names = WARM[role] if role else tuple(n for group in WARM.values() for n in group) + OTHERS
    one = np.ones(1)
    bank = _tiny_bank()
    X = np.zeros((1, 3))
    G = np.zeros((1, 3, 3))
    b1, i1 = np.ones(1, np.bool_), np.zeros(1, np.int64)
    calls = {
        "observer.observer_root": lambda: observer.observer_root(one * 0.5, one * 0.1,
                                                                 np.empty(1)),
        "observer.observer_step": lambda: observer.observer_step(
            np.zeros((1, 3)), np.zeros((1, 3)), one, one, 0.01, np.empty((1, 3)),
            np.empty((1, 3))),
        "observer.observer_tick": lambda: observer.observer_tick(
            np.zeros((1, 3)), np.zeros((1, 3)), np.array([0, 1], np.int64), one, 0.01, one,
            np.empty((1, 3)), np.empty((1, 3))),
        "observer.observer_levels": lambda: observer.observer_levels(
            one, one, one, one, one, np.zeros(2, np.int64), np.zeros(0, np.int64), one, one,
            one * 0.5, 0.01, 1, one, one, one, np.array([0, 1], np.int64),
            np.zeros(1, np.int64), one, b1, 1.0, np.empty(6)),
        "observer.disagreements": lambda: observer.disagreements(
            np.zeros((1, 3)), np.zeros((1, 3)), np.array([0, 1], np.int64), np.empty((1, 3))),
        "funnels.funnel_evaluate": lambda: funnels.funnel_evaluate(
            np.zeros((2, 3)), 0.0, 1.0, *bank, np.zeros((1, 3)), np.empty(1), np.empty(1),
            np.empty(1)),
        "funnels.exact_robustness": lambda: funnels.exact_robustness(
            np.zeros((2, 3)), *bank, np.empty(1)),
        "plant.input_matrices": lambda: plant.input_matrices(G, b1, X, G.copy()),
        "plant.inputs_from_terms": lambda: plant.inputs_from_terms(G, X, i1, 0.0, X.copy()),
        "plant.robot_input": lambda: plant.robot_input(G, b1, 0, np.zeros(3), np.zeros(3), 0.0,
                                                       np.empty(3)),
        "plant.coupling": lambda: plant.coupling(X, one, 1.0, 0.1, X.copy()),
        "plant.disturbance": lambda: plant.disturbance(
            np.zeros((1, 3, 1)), np.zeros((1, 3, 1)), np.zeros((1, 3, 1)), 0.0, X.copy()),
        "plant.disturbance_field": lambda: plant.disturbance_field(
            np.zeros((1, 3, 1)), np.zeros((1, 3, 1)), np.zeros((1, 3, 1)), 0.0, 0.0, X, G,
            X.copy(), False, X, one, one, i1),
        "plant.rates": lambda: plant.rates(X, X, G, X, X, X.copy()),
        "dopri5.advance_dopri5": lambda: dopri5.advance_dopri5(X, 0.0, 1e-3, 1, *tiny_tick()),
        "rkc.advance_rkc": lambda: rkc.advance_rkc(X, 0.0, 1e-3, 1, *tiny_tick()),
    }
    for name in names:
        calls[name]()
