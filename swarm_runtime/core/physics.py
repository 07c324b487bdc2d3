"""The physics of a lockstep run: integrate [t_k, t_{k+1}) with every agent's tick-k input.

How an input is held over a tick (``Scenario.hold``):

- ``"zoh"``: u_i(t) = u_i(k), a zero-order hold.
- ``"onboard"`` (default): a two-rate scheme. Between ticks each robot re-evaluates
  the same Theorem-2 law that it evaluated at t_k, at the world's integration
  step, with the states it senses onboard (its own and its direct neighbours',
  Assumption 3) taken at t, its own estimates ramped linearly from x_hat(k) to
  x_hat(k+1), and everything that came over the network (cluster mates'
  estimates, relayed states) held at its tick-k value. The network runs at the
  tick; the local loop runs at the substep. The world stands in for the robot
  hardware and runs that onboard loop; the agent process sends it the ``Hold``.
  At t_k the onboard law gives back exactly u_i(k) with relay (Assumption 3): a
  mate's term reads the state the mate relayed. Without relay (Remark 3) a known
  agent of a mate's task that the robot cannot sense is read through the robot's
  own estimate of it (``node.AgentLaws._hold``), so the onboard term differs from
  the mate's by that estimation error, bounded by delta (eq. (12)).

The integrator (``Scenario.integrator``) is adaptive, with error control, its step at most
``Scenario.substep``, chosen by name from ``kernels.INTEGRATORS``: Runge-Kutta-Chebyshev by
default (``kernels.rkc.advance_rkc``), stable where the loop is stiff (a funnel error near
its edge, with real negative eigenvalues), or Dormand-Prince 5(4)
(``kernels.dopri5.advance_dopri5``, which says why a fixed step is not enough). Both keep
the contract of ``kernels.contract``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import records
from .records import Design
from .dynamics import Disturbance, SwarmModel
from . import kernels
from .kernels import contract, plant
from .kernels.contract import Status
from .laws import FunnelBank, TaskInstance
from .node import ControlMessage


@dataclass
class SubstepStats:
    """What the substeps of one tick saw: onboard-law extremes per instance, and the
    true robustness of every task (exact semantics) after each substep."""

    e_min: np.ndarray
    e_max: np.ndarray
    times: np.ndarray
    rho_true: np.ndarray  # (substeps, tasks)
    counters: np.ndarray  # the integrator's, by ``kernels.contract.Counter``
    status: Status        # how the integration ended: not OK, x(k+1) is the last state
    message: str          # the status's (``kernels.contract.message``)


class Plant:
    """Swarm dynamics, disturbance and (for the onboard hold) every robot's local loop."""

    def __init__(self, design: Design, model: SwarmModel | None = None):
        s = design.scenario
        self.design = design
        self.model = model or SwarmModel.build(s.agents, s.coupling)
        self.N, self.n = len(self.model.ids), self.model.n
        self.disturbance = Disturbance(s.disturbance, s.seed, self.model.ids, self.model.dims,
                                       self.n, tick=s.tick, horizon=s.horizon)
        self.tick = s.tick
        self.substeps = max(1, int(round(s.tick / s.substep)))
        self.hold_mode = s.hold
        # The integrator, by the scenario's name for it, and its state carried from tick to
        # tick: the step size controller, RKC's power method's last direction.
        self.integrator = s.integrator
        if self.integrator not in kernels.INTEGRATORS:
            raise ValueError(f"integrator {self.integrator!r}: expected one of "
                             f"{tuple(kernels.INTEGRATORS)}")
        self.advance_tick = kernels.INTEGRATORS[self.integrator]
        self.integrator_state = contract.initial_state(self.N, self.n)
        self.options = contract.Options()
        self.u_max = s.u_max
        # The speed premise of the design's certificates, measured at every right-hand
        # side of the run (kernels.plant.note_speeds): per robot, the speed they assume for
        # it, and the run's record against it.
        self.speed_limit = assumed_speeds(design, self.model.ids)
        self.speed = np.zeros((self.N, plant.SPEED_FIELDS))
        plant.clear_speeds(self.speed)
        self._build_onboard_bank()

    def _build_onboard_bank(self) -> None:
        """One task instance per (robot e, task reading x_e), with its source rows."""
        comm = self.design.scenario.comm_graph()
        rows: dict = {}

        def row(key):
            if key not in rows:
                rows[key] = self.N + len(rows)
            return rows[key]

        instances, evaluator = [], []
        for e in self.model.ids:
            sensed = set(comm.neighbors(e)) | {e}
            for o, task in sorted(self.design.tasks.items()):
                if e not in task.known:
                    continue
                sources = {}
                for a in task.known:
                    sources[a] = self.model.row(a) if a in sensed else row(("sampled", e, a))
                for a in task.estimated:
                    sources[a] = row(("ramp", e, a)) if o == e else row(("mate", e, o, a))
                instances.append(TaskInstance(task, e, sources))
                evaluator.append(self.model.row(e))
        self.rows = rows
        self.bank = FunnelBank(self.design, instances, self.n)
        # The truth: every task on the true states, for monitoring at every substep.
        self.task_agents = sorted(self.design.tasks)
        self.truth = FunnelBank(self.design, [
            TaskInstance(self.design.tasks[o], o,
                         {a: self.model.row(a) for a in self.design.tasks[o].known
                          + self.design.tasks[o].estimated})
            for o in self.task_agents], self.n)
        self.evaluator = np.asarray(evaluator, dtype=np.int64)
        self.ramp_rows = np.array([r for k, r in rows.items() if k[0] == "ramp"], dtype=np.int64)
        self.ramp_keys = [k for k in rows if k[0] == "ramp"]

    # --- the right-hand side -------------------------------------------------------
    def rates(self, t: float, X: np.ndarray, U: np.ndarray, G: np.ndarray | None = None
              ) -> np.ndarray:
        """x' = sign f(x) + g(x) u + w(t), shape (N, n)."""
        if self.disturbance.feedback:  # w reads g(x) u
            G = self.model.input_matrix(X) if G is None else G
            return self.model.rates(X, U, self.disturbance(t, U, G), G)
        return self.model.rates(X, U, self.disturbance(t), G)

    def onboard_inputs(self, t: float, X: np.ndarray, S: np.ndarray):
        """Every robot's input from its onboard loop at time t; also the instances' e and g(x)."""
        S[: self.N] = X
        terms, _, _, e = self.bank.evaluate(S, t)
        G = self.model.input_matrix(X)
        U = np.empty((self.N, self.n))
        plant.inputs_from_terms(G, terms, self.evaluator, self.u_max or 0.0, U)
        return U, e, G

    # --- one tick --------------------------------------------------------------------
    def advance(self, X: np.ndarray, t_k: float, controls: dict[int, ControlMessage],
                silent=()) -> tuple[np.ndarray, SubstepStats]:
        """Integrate from t_k to t_k + tick with the tick-k inputs; return x(k+1).

        ``silent``: robots whose input is zero over this tick (an agent lost, with the
        world's "zero" policy for a missing input). The integration runs in the scenario's
        integrator (``kernels.INTEGRATORS``: adaptive, at most one substep per step); in ZOH
        mode the law is still evaluated after every substep, with the tick-k view held, to
        monitor the funnels between ticks (it does not act). ``stats.status`` is not OK
        when the integrator could not follow the loop (its step underflowed): x(k+1) is
        then the last state it reached, and the run must end there.
        """
        h = self.tick / self.substeps
        mute = np.zeros(self.N, np.bool_)
        mute[[self.model.row(a) for a in silent]] = True
        S, start, slope = self._load_holds(t_k, controls)
        U = np.zeros((self.N, self.n))
        if self.hold_mode == "zoh":
            for agent, msg in controls.items():
                U[self.model.row(agent)] = msg.u
        e_min = np.full(self.bank.n_inst, np.inf)
        e_max = np.full(self.bank.n_inst, -np.inf)
        truth = np.zeros((self.substeps, len(self.task_agents)))
        m, w = self.model, self.disturbance
        law = contract.Law(self.hold_mode == "zoh", U, S, self.ramp_rows, start, slope, mute,
                           float(self.bank.eta), self.bank.kernel_args, self.evaluator,
                           float(self.u_max or 0.0))
        plant_group = contract.Plant(m.C, m.omni, m.gains, float(m.coupling_sign),
                                     float(m.coupling_epsilon), w.amp, w.freq, w.phase)
        monitor = contract.Monitor(self.truth.kernel_args, e_min, e_max, truth,
                                   self.speed_limit, self.speed)
        carried = self.integrator_state
        state = carried._replace(counters=np.zeros_like(carried.counters))  # this tick's
        X, status = self.advance_tick(np.ascontiguousarray(X, dtype=float), float(t_k), h,
                                      self.substeps, law, plant_group, monitor, state,
                                      self.options)
        return X, SubstepStats(e_min, e_max, t_k + h * np.arange(1, self.substeps + 1), truth,
                               state.counters, status, contract.message(status, self.options))

    def _load_holds(self, t_k: float, controls: dict[int, ControlMessage]):
        """The source array of the onboard law, filled from every robot's tick-k hold."""
        S = np.zeros((self.N + len(self.rows), self.n))
        start = np.zeros((len(self.ramp_rows), self.n))
        slope = np.zeros((len(self.ramp_rows), self.n))
        for key, r in self.rows.items():
            kind, e = key[0], key[1]
            hold = controls[e].hold
            if kind == "sampled":
                S[r] = hold.sampled[key[2]]
            elif kind == "mate":
                S[r] = hold.mate_estimates[(key[2], key[3])]
        for n_r, key in enumerate(self.ramp_keys):
            hold = controls[key[1]].hold
            start[n_r] = hold.own_start[key[2]]
            slope[n_r] = (hold.own_end[key[2]] - start[n_r]) / self.tick
        return S, start, slope

    def true_robustness(self, X: np.ndarray) -> np.ndarray:
        """Exact robustness of every task's psi at the true states X, in ``task_agents`` order."""
        return self.truth.exact_robustness(X)


def assumed_speeds(design: Design, ids) -> np.ndarray:
    """The top speed the design's certificates assume for each robot (the tick
    certificate, Step C's disks), shape (N,): ``Design.speed`` for a robot some law
    drives, the drift bound for one no law moves (``records.speed_bound``). NaN for
    a design that assumes none (never exceeded)."""
    driven = records.driven_agents(design)
    return np.array([records.speed_bound(design, a, driven) for a in ids], dtype=float)
