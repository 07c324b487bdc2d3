"""The reference simulator: the whole closed loop in one process, with the same laws.

- ``run_lockstep``: the sampled-data scheme of the distributed runtime (``node.py``
  for the agents' tick, ``physics.py`` for the physics), agent by agent, tick by tick.
- ``run_continuous``: the continuous-time closed loop of the paper (observer eqs. 18-19,
  controller eq. 34) integrated by a stiff solver (scipy BDF with a sparse Jacobian
  pattern): the ground truth.

Both return a ``RunResult`` with the time series and counters; ``verdict`` turns one
into the per-task and per-estimate table, a ``verdict.Verdict``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from . import graph as graphs
from . import stl
from .records import Design, task_view
from .dynamics import SwarmModel
from .faults import LinkLayer, schedule_for
from .laws import FunnelBank, TaskInstance, transform, transform_jacobian
from .node import AgentLaws, AgentState, initial_agent_state
from .wire.protocol import Observation
from .verdict import Certificate, EstimateVerdict, RunStatus, RunTiming, TaskVerdict, Verdict
from .kernels import plant
from .kernels.contract import Counter, Status
from .physics import Plant


@dataclass
class RunResult:
    """Time series and counters of one run.

    Shapes: K+1 samples (ticks 0..K), N agents, P (estimator, target) pairs,
    n padded state width, T tasks (in ``task_agents`` order).
    """

    mode: str
    times: np.ndarray                 # (K+1,)
    ids: tuple[int, ...]
    X: np.ndarray                     # (K+1, N, n) true states
    pairs: list[tuple[int, int]]      # (estimator, target)
    X_hat: np.ndarray                 # (K+1, P, n) estimates
    xi: np.ndarray                    # (K+1, P, n) disagreement, from eq. (10)
    rho: np.ndarray                   # (K+1, P)
    delta: np.ndarray                 # (K+1, P)
    U: np.ndarray                     # (K, N, n) inputs at the ticks
    task_agents: list[int]
    rho_hat: np.ndarray               # (K+1, T) agent's smooth robustness from its view
    rho_true: np.ndarray              # (K+1, T) exact robustness of the true states
    Gamma_bar: np.ndarray             # (K+1, T)
    e_task: np.ndarray                # (K+1, T)
    rho_max: np.ndarray               # (T,)
    fine_times: np.ndarray = field(default_factory=lambda: np.zeros(0))
    fine_rho_true: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    fine_e_min: np.ndarray = field(default_factory=lambda: np.zeros(0))  # per onboard instance
    fine_e_max: np.ndarray = field(default_factory=lambda: np.zeros(0))
    # per robot: [peak speed, its time, the first time above speed_limit, the speed then]
    # over every right-hand side of the run (kernels.plant.note_speeds), shape (N, 4)
    speed: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    speed_limit: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (N,) [m/s]
    wall_time: float = 0.0
    counters: dict = field(default_factory=dict)
    status: RunStatus = RunStatus.HORIZON
    message: str = ""

    @property
    def x_tilde(self) -> np.ndarray:
        """Estimation errors x_hat - x per pair, shape (K+1, P, n)."""
        rows = [self.ids.index(t) for _, t in self.pairs]
        return self.X_hat - self.X[:, rows, :]


# --- lockstep ----------------------------------------------------------------------

def run_lockstep(design: Design, horizon: float | None = None, tick: float | None = None,
                 substep: float | None = None, hold: str | None = None,
                 integrator: str | None = None) -> RunResult:
    """Run the sampled-data lockstep scheme in one process; optional timing overrides.

    The world side is ``LockstepLoop`` and the agents are ``node.AgentLaws``: the same
    objects the world and agent processes run, with the network replaced by dicts.
    """
    design = with_timing(design, horizon=horizon, tick=tick, substep=substep, hold=hold,
                         integrator=integrator)
    world = LockstepLoop(design)
    ids = world.model.ids
    laws = {i: AgentLaws(design, i, world.model) for i in ids}
    states: dict[int, AgentState] = {i: initial_agent_state(design, i) for i in ids}
    links = LinkLayer(schedule_for(design.scenario))
    while True:
        obs = world.observations()
        links.sent({i: laws[i].publish(states[i], obs[i]) for i in ids}, world.k)
        controls = {}
        for i in ids:
            inbox = links.inbox(i, world.neighbours[i], world.k)
            states[i], controls[i] = laws[i].update(states[i], obs[i], inbox)
        if not world.step(controls):
            break
    result = world.finish()
    result.counters["link_drops"] = links.drops
    return result


def with_timing(design: Design, **changes) -> Design:
    """The design with some of the scenario's timing (horizon, tick, substep, hold,
    integrator) changed."""
    changes = {k: v for k, v in changes.items() if v is not None}
    if not changes:
        return design
    from dataclasses import replace
    return replace(design, scenario=design.scenario.replace(**changes))


class LockstepLoop:
    """The world's side of a lockstep run: observations out, inputs in, physics, record.

    Used as it is by the in-process reference (``run_lockstep``) and by the world process.
    ``observations()`` gives tick k's messages to the agents; ``step(controls)`` takes their
    tick-k inputs, records the tick and advances to k+1 (False when the run is over).
    """

    def __init__(self, design: Design):
        s = design.scenario
        self.design = design
        self.started = time.perf_counter()
        self.model = SwarmModel.build(s.agents, s.coupling)
        self.physics = Plant(design, self.model)
        comm = s.comm_graph()
        self.neighbours = {i: tuple(sorted(comm.neighbors(i))) for i in self.model.ids}
        self.K = int(round(s.horizon / s.tick))
        self.times = np.arange(self.K + 1) * s.tick
        self.X = np.zeros((len(self.model.ids), self.model.n))
        for r, a in enumerate(s.agents):
            self.X[r, : a.n] = a.x0
        self.pairs = sorted(design.bounds)
        self.pair_index = {p: n for n, p in enumerate(self.pairs)}
        self.task_agents = sorted(design.tasks)
        self.rec = _Recorder(self.K, len(self.model.ids), len(self.pairs), self.model.n,
                             len(self.task_agents))
        self.rec.X[0] = self.X
        self.fine_times: list[np.ndarray] = []
        self.fine_rho: list[np.ndarray] = []
        self.e_min = np.full(self.physics.bank.n_inst, np.inf)
        # the world integrator's counters over the run (kernels.contract.Counter)
        self.steps = np.zeros(len(Counter), np.int64)
        self.e_max = np.full(self.physics.bank.n_inst, -np.inf)
        self.k = 0
        self.status, self.message = RunStatus.HORIZON, ""

    @property
    def t(self) -> float:
        return float(self.times[self.k])

    def observations(self) -> dict:
        """Tick k's Observation for every agent: its state and its neighbours' (sensing).

        Rows of one copy of x(t_k), taken for this tick: nobody writes to it (the physics
        makes a new state), so each row is as good as a copy of its own."""
        row, X = self.model.row, self.X.copy()
        k, t = self.k, self.t
        return {i: Observation(i, k, t, X[row(i)], {j: X[row(j)] for j in self.neighbours[i]})
                for i in self.model.ids}

    def step(self, controls: dict, silent=()) -> bool:
        """Record tick k from the agents' inputs and diagnostics, then advance to k+1.

        ``silent``: agents whose robot gets zero input this tick (``physics.Plant.advance``).
        """
        k, rec = self.k, self.rec
        for i, ctrl in controls.items():
            d = ctrl.diagnostics
            rec.record_diagnostics(k, i, d, self.pair_index, self.task_agents)
            for target, estimate in d.estimates.items():
                rec.X_hat[k, self.pair_index[(i, target)]] = estimate
            if k < self.K:
                rec.U[k, self.model.row(i)] = 0.0 if i in silent else ctrl.u
        rec.rho_true[k] = self.physics.true_robustness(self.X)
        rec.record_bounds(k, self.t, self.design, self.pairs)
        if k == self.K:
            return False
        self.X, stats = self.physics.advance(self.X, self.t, controls, silent)
        self.fine_times.append(stats.times)
        self.fine_rho.append(stats.rho_true)
        np.minimum(self.e_min, stats.e_min, out=self.e_min)
        np.maximum(self.e_max, stats.e_max, out=self.e_max)
        self.steps += stats.counters
        if stats.status != Status.OK:
            self.stop(RunStatus.BLEW_UP, f"the world's integrator could not follow the loop in "
                                         f"the tick from t={self.t:.4f} s ({stats.message}): the "
                                         "closed loop blew up")
            return False
        self.k = k + 1
        rec.X[self.k] = self.X
        if not (np.all(np.isfinite(self.X)) and np.abs(self.X[:, :2]).max() < DIVERGED):
            self.stop(RunStatus.BLEW_UP, f"diverged at t={self.t:.4f} s (|p| >= {DIVERGED:g} m)")
            return False
        return True

    def stop(self, status: RunStatus, message: str) -> None:
        """End the run early: keep the ticks whose samples are all recorded."""
        self.status, self.message = status, message
        self.rec.truncate(self.k)
        self.times = self.times[: self.k]

    def finish(self) -> RunResult:
        result = self.rec.result("lockstep", self.times, self.model.ids, self.pairs,
                                 self.task_agents, self.design)
        result.status, result.message = self.status, self.message
        result.fine_e_min, result.fine_e_max = self.e_min, self.e_max
        if self.fine_times:
            result.fine_times = np.concatenate(self.fine_times)
            result.fine_rho_true = np.vstack(self.fine_rho)
        result.speed = self.physics.speed.copy()
        result.speed_limit = self.physics.speed_limit
        result.wall_time = time.perf_counter() - self.started
        result.counters["integrator_steps"] = int(self.steps[Counter.ACCEPTED])
        result.counters["integrator_rejected"] = int(self.steps[Counter.REJECTED])
        result.counters["integrator_rhs"] = int(self.steps[Counter.RHS])
        _count(result, self.design)
        return result


def _true_robustness(design: Design, task_agents, X, model) -> np.ndarray:
    states = {a: X[model.row(a), : model.dims[model.row(a)]] for a in model.ids}
    return np.array([stl.robustness(stl.non_temporal(design.tasks[a].formula), states)
                     for a in task_agents])


DIVERGED = 1e6  # [m]: a position this far out means the closed loop has blown up


class _Recorder:
    _bounds: np.ndarray | None  # rho and delta parameters of every pair, stacked once

    def truncate(self, last: int) -> None:
        """Keep samples 0..last-1, and the inputs of ticks 0..last-2 (a run that stopped early)."""
        for name, value in vars(self).items():
            if isinstance(value, np.ndarray) and not name.startswith("_"):
                setattr(self, name, value[: last if name != "U" else max(last - 1, 0)])

    def record_diagnostics(self, k, agent, diag, pair_index, task_agents) -> None:
        """What agent ``agent`` reported for tick k (its xi, from eq. 10, and its funnel)."""
        for target, xi in diag.xi.items():
            self.xi[k, pair_index[(agent, target)]] = xi
        if agent in task_agents:
            c = task_agents.index(agent)
            self.rho_hat[k, c] = diag.rho_bar
            self.Gamma_bar[k, c] = diag.Gamma_bar
            self.e_task[k, c] = diag.e_task

    def record_bounds(self, k, t, design, pairs) -> None:
        """rho(t) and delta(t) of every pair (eq. (8)), from parameters stacked once."""
        if self._bounds is None:
            stack = [(b.rho.v0, b.rho.vinf, b.rho.l, b.delta.v0, b.delta.vinf, b.delta.l)
                     for b in (design.bounds[pair] for pair in pairs)]
            self._bounds = np.array(stack, dtype=float).reshape(-1, 6).T
        r0, rinf, rl, d0, dinf, dl = self._bounds
        self.rho[k] = (r0 - rinf) * np.exp(-rl * t) + rinf
        self.delta[k] = (d0 - dinf) * np.exp(-dl * t) + dinf

    def __init__(self, K: int, N: int, P: int, n: int, T: int) -> None:
        self.X = np.zeros((K + 1, N, n))
        self.X_hat = np.zeros((K + 1, P, n))
        self.xi = np.zeros((K + 1, P, n))
        self.rho = np.zeros((K + 1, P))
        self.delta = np.zeros((K + 1, P))
        self.U = np.zeros((K, N, n))
        self.rho_hat = np.full((K + 1, T), np.nan)
        self.rho_true = np.zeros((K + 1, T))
        self.Gamma_bar = np.full((K + 1, T), np.nan)
        self.e_task = np.full((K + 1, T), np.nan)
        self._bounds = None

    def result(self, mode, times, ids, pairs, task_agents, design) -> RunResult:
        return RunResult(mode, times, ids, self.X, pairs, self.X_hat, self.xi, self.rho,
                         self.delta, self.U, task_agents, self.rho_hat, self.rho_true,
                         self.Gamma_bar, self.e_task,
                         np.array([design.tasks[a].rho_max for a in task_agents]))


# --- continuous time -----------------------------------------------------------------

class ContinuousLoop:
    """The paper's closed loop as one ODE over [x; x_hat], vectorised over the swarm.

    The disagreement is eq. (10) written for all pairs at once,
    xi_p = deg_p x_hat_p - sum_{q in peers(p)} x_hat_q - h_p x_target(p),
    which is the per-agent ``laws.disagreement`` stacked (a test checks it).
    """

    def __init__(self, design: Design):
        s = design.scenario
        self.design = design
        self.model = SwarmModel.build(s.agents, s.coupling)
        self.world = Plant(design, self.model)
        self.N, self.n = len(self.model.ids), self.model.n
        comm = s.comm_graph()
        self.pairs = sorted(design.bounds)
        index = {p: n for n, p in enumerate(self.pairs)}
        P = len(self.pairs)
        rows, cols = [], []
        self.degree = np.zeros(P)
        self.h = np.zeros(P)
        self.target_row = np.zeros(P, dtype=int)
        for n, (j, target) in enumerate(self.pairs):
            peers, h = graphs.disagreement_sources(comm, target, j, design.k, s.relay)
            for q in peers:
                rows.append(n)
                cols.append(index[(q, target)])
            self.degree[n] = len(peers) + h
            self.h[n] = h
            self.target_row[n] = self.model.row(target)
        from scipy import sparse
        self.peer_sum = sparse.csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(P, P))
        self.rho_fns = [design.bounds[p].rho for p in self.pairs]
        self.rho_v0 = np.array([f.v0 for f in self.rho_fns])
        self.rho_vinf = np.array([f.vinf for f in self.rho_fns])
        self.rho_l = np.array([f.l for f in self.rho_fns])
        # Controller: every task, one instance per known agent, reading true states and
        # the owner's current estimates.
        instances = []
        est_rows: list[int] = []
        for o, task in sorted(design.tasks.items()):
            sources = {a: self.model.row(a) for a in task.known}
            for a in task.estimated:
                sources[a] = self.N + len(est_rows)
                est_rows.append(index[(o, a)])
            for a in task.known:
                instances.append(TaskInstance(task, a, sources))
        self.est_rows = np.asarray(est_rows, dtype=int)
        self.bank = FunnelBank(design, instances, self.n)
        self.inst_target = np.array([self.model.row(inst.target) for inst in instances], dtype=int)
        self.size = self.N * self.n + P * self.n
        self.clipped = 0         # rhs evaluations with an observer e outside (-1, 1)
        self.funnel_clipped = 0  # rhs evaluations with a task e outside (-1, 0)

    def rho(self, t):
        return (self.rho_v0 - self.rho_vinf) * np.exp(-self.rho_l * t) + self.rho_vinf

    def split(self, y):
        X = y[: self.N * self.n].reshape(self.N, self.n)
        E = y[self.N * self.n:].reshape(-1, self.n)
        return X, E

    def disagreement(self, X, E):
        return self.degree[:, None] * E - self.peer_sum @ E - self.h[:, None] * X[self.target_row]

    def rhs(self, t, y):
        X, E = self.split(y)
        rho = self.rho(t)
        e = self.disagreement(X, E) / rho[:, None]
        if np.any(np.abs(e) >= 1.0):
            self.clipped += 1
            e = np.clip(e, -1 + 1e-12, 1 - 1e-12)
        E_dot = -transform_jacobian(e) * transform(e) / rho[:, None]
        S = np.vstack([X, E[self.est_rows]])
        terms, _, _, e_task = self.bank.evaluate(S, t)
        if not np.all((e_task > -1.0) & (e_task < 0.0)):
            self.funnel_clipped += 1
        total = np.zeros((self.N, self.n))
        for comp in range(self.n):
            total[:, comp] = np.bincount(self.inst_target, terms[:, comp], minlength=self.N)
        U = -np.einsum("kba,kb->ka", self.model.input_matrix(X), total)
        X_dot = self.world.rates(t, X, U)
        # Every evaluation the solver makes, its Newton iterates and Jacobian probes too.
        plant.note_speeds(X_dot, self.model.omni, float(t), self.world.speed_limit,
                            self.world.speed)
        return np.concatenate([X_dot.ravel(), E_dot.ravel()])

    def sparsity(self):
        """Jacobian pattern: physics is dense (all-to-all coupling); observers are local."""
        Nn, n, P = self.N * self.n, self.n, len(self.pairs)
        from scipy import sparse
        pattern = sparse.lil_matrix((self.size, self.size), dtype=bool)
        pattern[:Nn, :Nn] = True
        for r in self.est_rows:  # tasks read these estimates
            pattern[:Nn, Nn + r * n: Nn + (r + 1) * n] = True
        A = self.peer_sum.tolil()
        for p in range(P):
            for c in range(n):
                row = Nn + p * n + c
                pattern[row, Nn + p * n + c] = True
                for q in A.rows[p]:
                    pattern[row, Nn + q * n + c] = True
                pattern[row, self.target_row[p] * n + c] = True
        return pattern.tocsr()


def run_continuous(design: Design, horizon: float | None = None, rtol: float = 1e-8,
                   atol: float = 1e-9, method: str = "BDF") -> RunResult:
    """Integrate the continuous-time closed loop with a stiff solver; sample at the ticks."""
    design = with_timing(design, horizon=horizon)
    s = design.scenario
    started = time.perf_counter()
    loop = ContinuousLoop(design)
    model = loop.model
    X0 = np.zeros((loop.N, loop.n))
    for r, agent in enumerate(s.agents):
        X0[r, : agent.n] = agent.x0
    E0 = np.zeros((len(loop.pairs), loop.n))  # padded: agents of smaller state dimension
    for r, p in enumerate(loop.pairs):
        E0[r, : len(design.initial_estimates[p])] = design.initial_estimates[p]
    y0 = np.concatenate([X0.ravel(), E0.ravel()])
    K = int(round(s.horizon / s.tick))
    times = np.arange(K + 1) * s.tick
    options = {"jac_sparsity": loop.sparsity()} if method in ("BDF", "Radau") else {}
    from scipy import integrate  # deferred: the lockstep runtime never needs it
    # To the last sample: K * tick can round a hair past the horizon (a tick of 1/140 s).
    sol = integrate.solve_ivp(loop.rhs, (0.0, max(s.horizon, times[-1])), y0, method=method,
                              t_eval=times,
                              rtol=rtol, atol=atol, **options)
    pairs = loop.pairs
    task_agents = sorted(design.tasks)
    rec = _Recorder(K, loop.N, len(pairs), loop.n, len(task_agents))
    Kdone = sol.y.shape[1]
    for k in range(Kdone):
        X, E = loop.split(sol.y[:, k])
        t = times[k]
        rec.X[k], rec.X_hat[k] = X, E
        rec.xi[k] = loop.disagreement(X, E)
        rec.rho[k] = loop.rho(t)
        rec.delta[k] = [float(design.bounds[p].delta(t)) for p in pairs]
        rec.rho_true[k] = _true_robustness(design, task_agents, X, model)
        estimates = {p: E[n] for n, p in enumerate(pairs)}
        states = {a: X[model.row(a)] for a in model.ids}
        for c, a in enumerate(task_agents):
            task = design.tasks[a]
            view = task_view(task, states, estimates)
            rb = stl.smooth_robustness(stl.non_temporal(task.formula), view, design.eta)
            gb = design.Gamma_bar(a, t)
            rec.rho_hat[k, c], rec.Gamma_bar[k, c] = rb, gb
            rec.e_task[k, c] = (rb - task.rho_max) / gb
        if k < K:
            S = np.vstack([X, E[loop.est_rows]])
            terms, *_ = loop.bank.evaluate(S, t)
            total = np.zeros((loop.N, loop.n))
            for comp in range(loop.n):
                total[:, comp] = np.bincount(loop.inst_target, terms[:, comp], minlength=loop.N)
            rec.U[k] = -np.einsum("kba,kb->ka", model.input_matrix(X), total)
    result = rec.result("continuous", times, model.ids, pairs, task_agents, design)
    result.speed, result.speed_limit = loop.world.speed.copy(), loop.world.speed_limit
    result.wall_time = time.perf_counter() - started
    result.counters["nfev"] = int(sol.nfev)
    result.counters["njev"] = int(sol.njev)
    result.counters["solver_observer_clipped"] = loop.clipped
    result.counters["solver_funnel_clipped"] = loop.funnel_clipped
    if not sol.success or Kdone < K + 1:
        result.status = RunStatus.SOLVER_STOPPED
        result.message = f"solver stopped at t={sol.t[-1] if len(sol.t) else 0:.4f}: {sol.message}"
    _count(result, design)
    return result


# --- verdict -----------------------------------------------------------------------

def _bound_ratios(result: RunResult) -> tuple[np.ndarray, np.ndarray]:
    """|x~| / delta and |xi| / rho per tick, pair and component (NaN where a run aborted
    before tick 0 left a bound unrecorded)."""
    with np.errstate(invalid="ignore", divide="ignore"):
        return (np.abs(result.x_tilde) / result.delta[:, :, None],
                np.abs(result.xi) / result.rho[:, :, None])


def _count(result: RunResult, design: Design) -> None:
    ratio, e_obs = _bound_ratios(result)
    c = result.counters
    c["ticks"] = len(result.times) - 1
    c["observer_bound_violations"] = int(np.sum(e_obs >= 1.0))
    c["estimate_bound_violations"] = int(np.sum(ratio >= 1.0))
    e = result.e_task
    c["funnel_violations"] = int(np.sum(~((e > -1.0) & (e < 0.0))))
    if result.fine_e_min.size:
        c["onboard_funnel_violations"] = int(np.sum(result.fine_e_min <= -1.0)
                                             + np.sum(result.fine_e_max >= 0.0))


def verdict(result: RunResult, design: Design) -> Verdict:
    """Per task: least true robustness over its window; per used estimate: max |x~|/delta."""
    tasks = []
    for c, a in enumerate(result.task_agents):
        task = design.tasks[a]
        a0, b0 = task.window
        mask = (result.times >= a0 - 1e-9) & (result.times <= b0 + 1e-9)
        least = float(np.min(result.rho_true[mask, c])) if mask.any() else float("nan")
        if result.fine_times.size:
            fine = (result.fine_times >= a0 - 1e-9) & (result.fine_times <= b0 + 1e-9)
            if fine.any():
                least = min(least, float(np.min(result.fine_rho_true[fine, c])))
        origin = design.task_origin(a)
        tasks.append(TaskVerdict(
            agent=a, formula=stl.format_formula(task.formula),
            added_by_design=origin["added_by_design"], narrowed_from=origin["narrowed_from"],
            # None (null in JSON) while the window has not been reached
            window=(a0, b0), least_robustness=least if mask.any() else None,
            satisfied=bool(mask.any() and least > 0), evaluated=bool(mask.any())))
    ratio, e_obs = _bound_ratios(result)
    estimates = []
    for p, (j, target) in enumerate(result.pairs):
        b = design.bounds[(j, target)]
        if not b.used_by:
            continue
        # A run that ended before its first sample (an abort at tick 0) has nothing to bound.
        worst = float(ratio[:, p].max()) if ratio.size else float("nan")
        estimates.append(EstimateVerdict(
            estimator=j, target=target, used_by=tuple(b.used_by), max_error_over_delta=worst,
            max_xi_over_rho=float(e_obs[:, p].max()) if e_obs.size else float("nan"),
            held=bool(ratio.size) and worst < 1.0))
    all_ratio = float(ratio.max()) if ratio.size else 0.0
    all_e = float(e_obs.max()) if e_obs.size else 0.0
    e = result.e_task
    counters = dict(result.counters) | input_counters(result, design)
    within = counters.get("input_peak", 0.0) <= (design.scenario.u_max or math.inf) * (1 + 1e-9)
    held = (within and all(t.satisfied for t in tasks) and all_ratio < 1.0 and all_e < 1.0
            and result.counters.get("funnel_violations", 0) == 0
            and result.counters.get("onboard_funnel_violations", 0) == 0
            and result.status == RunStatus.HORIZON)
    # The design's tick certificate assumes robots no faster than DesignSpec.speed.
    steps = np.diff(result.X[:, :, :2], axis=0) if len(result.X) > 1 else np.zeros((0, 0, 2))
    with np.errstate(invalid="ignore"):
        top = float(np.nanmax(np.linalg.norm(steps, axis=2))) / design.scenario.tick \
            if steps.size else 0.0
    return Verdict(
        mode=result.mode, scenario=design.scenario.name, ok=bool(held),
        max_speed=top if np.isfinite(top) else None, speed_assumed=design.speed,
        timing=RunTiming(tick=design.scenario.tick, substep=design.scenario.substep,
                         hold=design.scenario.hold, integrator=design.scenario.integrator),
        tasks=tuple(tasks), estimates=tuple(estimates),
        all_pairs_max_error_over_delta=all_ratio, all_pairs_max_xi_over_rho=all_e,
        # (ints when there is no sample: the JSON has always said [0, 0] then)
        task_e_range=(float(np.nanmin(e)), float(np.nanmax(e)))
        if e.size and not np.all(np.isnan(e)) else (0, 0),  # no sample, or none reported
        counters=counters, wall_time_s=result.wall_time,
        status=result.status, message=result.message, design_ok=design.ok,
        design_status=design.status, certificate=certificate(result, design))


def input_counters(result: RunResult, design: Design) -> dict:
    """With u_max set: the largest |u_i| of the run at any tick (``input_peak``) and how many
    robot-ticks the saturated law held at the bound (``input_saturated``, of
    ``input_samples``). |u_i| <= u_max is the actuator's bound, which the law keeps
    (``laws.control_input``): a run above it did not run the saturated law."""
    u_max = design.scenario.u_max
    if u_max is None or result.U.size == 0:
        return {}
    norms = np.linalg.norm(result.U, axis=2)
    finite = norms[np.isfinite(norms)]
    return {"input_peak": float(finite.max()) if finite.size else 0.0,
            "input_saturated": int(np.sum(finite >= u_max * (1 - 1e-6))),
            "input_samples": int(finite.size)}


def certificate(result: RunResult, design: Design) -> Certificate:
    """The speed premise of the design's certificates, as the run kept it or broke it:
    the fastest robot at any right-hand side, and the first time a robot went faster
    than the certificates assume for it (``physics.assumed_speeds``)."""
    def number(x) -> float | None:
        return float(x) if np.isfinite(x) else None

    record, ids = result.speed, result.ids
    if not len(record):  # a result made by hand, or of an older run
        return Certificate(speed_assumed=number(design.speed))
    top = int(np.argmax(record[:, 0]))
    void = int(np.argmin(record[:, 2]))
    broken = bool(np.isfinite(record[void, 2]))
    return Certificate(
        speed_assumed=number(design.speed), peak_speed=number(record[top, 0]),
        peak_robot=ids[top], peak_time_s=number(record[top, 1]),
        void_from_s=float(record[void, 2]) if broken else None,
        void_robot=ids[void] if broken else None,
        void_speed=number(record[void, 3]) if broken else None,
        void_speed_assumed=number(result.speed_limit[void]) if broken else None)
