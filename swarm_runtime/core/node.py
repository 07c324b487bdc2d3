"""One agent's tick: what it publishes to its neighbours and how it updates.

The tick semantics (the same in the reference simulator and in the runtime):

1. At t_k the world gives agent i an ``Observation``: x_i(k) and, by onboard
   sensing (Assumption 3), x_j(k) of its direct neighbours.
2. Agent i publishes one ``NeighbourMessage`` of tick k: its estimates
   x_hat^i(k), the states it senses (the relay of Assumption 3), and, for each
   cluster mate whose state its task reads, its term of eq. (34) evaluated at
   tick-k data.
3. When it holds the tick-k messages of all its neighbours, it updates:
   - the observer, from tick-k data only: x_hat^i(k+1) = observer_step(...);
   - the input of tick k, u_i(k) = -g_i^T(x_i(k)) (own term + the mates' terms),
     and the ``Hold`` that lets the robot re-evaluate the same law between
     t_k and t_{k+1} (see ``physics.py``).
4. The world integrates [t_k, t_{k+1}) with every agent's tick-k input, then tick k+1.

An update at tick k reads tick-k values only; nothing reads tick k+1 before it exists.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import graph as graphs
from .records import Design
from .dynamics import SwarmModel
from .laws import FunnelBank, TaskInstance, disagreement, observer_update
from .wire.protocol import ControlMessage, Diagnostics, Hold, NeighbourMessage, Observation


@dataclass
class AgentState:
    """The one explicit state object of an agent: its estimates, its tick, and the last
    message it got from each neighbour (held when a newer one is missing)."""

    agent: int
    tick: int
    estimates: dict  # target id -> x_hat^agent_target (current tick)
    heard: dict = field(default_factory=dict)  # neighbour -> last NeighbourMessage delivered


@dataclass(frozen=True)
class _TargetPlan:
    target: int
    peers: tuple[int, ...]
    relays: tuple[int, ...]  # neighbours that relay x_target (or the target itself, Remark 3)
    degree: int


class AgentLaws:
    """The static plan of one agent (from the scenario and its design) and its tick functions."""

    def __init__(self, design: Design, agent: int, model: SwarmModel):
        s = design.scenario
        self.design = design
        self.agent = agent
        self.model = model
        self.row = model.row(agent)
        self.n = model.n
        self.dt = s.tick
        comm = s.comm_graph()
        self.neighbours = tuple(sorted(comm.neighbors(agent)))
        self.relay = s.relay
        plans = []
        for target in graphs.estimated_by(comm, agent, design.k, s.relay):
            peers, h = graphs.disagreement_sources(comm, target, agent, design.k, s.relay)
            if s.relay:
                relays = tuple(sorted(set(self.neighbours) & set(comm.neighbors(target))))
            else:
                relays = (target,) if h else ()
            plans.append(_TargetPlan(target, peers, relays, len(peers) + len(relays)))
        self.targets = tuple(plans)
        self._rho = {p.target: design.bounds[(agent, p.target)].rho for p in plans}
        # The implicit slope of each target's step (design data; 0: this row's own M_jj).
        self._slopes = np.array([design.observer_slopes.get(p.target, 0.0) for p in plans],
                                dtype=float)
        # rho_j(t) of every target, eq. (8), as stacked parameters (v0, vinf, l).
        self._rho_params = np.array([[r.v0, r.vinf, r.l] for r in self._rho.values()],
                                    dtype=float).reshape(-1, 3).T
        self._own_memo: tuple | None = None
        self._plans: dict[frozenset, tuple[list, np.ndarray]] = {}
        self.task = design.tasks.get(agent)
        # The own task's instances, one per known agent: their terms go to those agents.
        if self.task is not None:
            rows = {a: r for r, a in enumerate(self.task.known + self.task.estimated)}
            self.own_bank: FunnelBank | None = FunnelBank(
                design, [TaskInstance(self.task, a, rows) for a in self.task.known], self.n)
            self.own_rows = rows
        else:
            self.own_bank = None
        # The own task's instance whose term enters this agent's input (if it reads x_agent).
        self._n_self = next((n for n, inst in enumerate(self.own_bank.instances)
                             if inst.target == agent), -1) if self.own_bank is not None else -1
        # Cluster mates whose tasks read x_agent (their terms arrive in their messages).
        # Theorem 2 sums over the agent's cluster; a task reads a true state only through a
        # link, and a task edge on a link lies inside one cluster (clusters are the
        # components of G_CT), so "tasks that read my true state" is that same set.
        self.mates = tuple(sorted(o for o, t in design.tasks.items()
                                  if o != agent and agent in t.known))

    # --- step 2 ---
    def publish(self, state: AgentState, obs: Observation) -> NeighbourMessage:
        terms = {}
        if self.own_bank is not None:
            values, *_ = self._own_evaluation(state, obs)
            terms = {inst.target: values[n] for n, inst in enumerate(self.own_bank.instances)
                     if inst.target != self.agent}
        relayed = dict(obs.sensed) if self.relay else {}
        return NeighbourMessage(self.agent, obs.tick, dict(state.estimates), relayed, terms)

    def _own_evaluation(self, state, obs):
        """The own task's bank at tick-k data; publish and update ask for the same one,
        so the last evaluation is kept and reused for the same state and observation.

        The memo holds both objects, so neither id can be reused while it is kept, and
        neither is changed once made (an update makes a new state)."""
        memo = self._own_memo
        if memo is not None and memo[0] is state and memo[1] is obs:
            return memo[2]
        assert self.own_bank is not None  # asked for only when there is an own task
        result = self.own_bank.evaluate(self._own_sources(state, obs, state.estimates), obs.t)
        self._own_memo = (state, obs, result)
        return result

    def _own_sources(self, state, obs, estimates) -> np.ndarray:
        assert self.task is not None  # only an agent with a task has an own bank
        S = np.zeros((len(self.own_rows), self.n))
        for a, r in self.own_rows.items():
            if a == self.agent:
                S[r] = obs.own
            elif a in self.task.known:
                S[r] = obs.sensed[a]
            else:
                S[r] = estimates[a]
        return S

    # --- step 3 ---
    def update(self, state: AgentState, obs: Observation, inbox: dict[int, NeighbourMessage]
               ) -> tuple[AgentState, ControlMessage]:
        """Observer step and tick-k input from tick-k data (``inbox``: sender -> message).

        A neighbour missing from ``inbox`` (a link fault) is stood in for by the last
        message it delivered, held, whose age the diagnostics report (see ``faults.py``).
        """
        t_next = obs.t + self.dt
        heard = dict(state.heard)
        heard.update(inbox)
        inbox = heard
        ages = {j: obs.tick - inbox[j].tick if j in inbox else -1 for j in self.neighbours}
        xis = {}
        if self.targets:
            own = np.array([state.estimates[p.target] for p in self.targets])
            # Eq. (10) for every target at once: its sources stacked in the order
            # ``_sources`` gives them, and the rows' bounds (M_jj of what was heard).
            plan, starts = self._gather_plan(frozenset(inbox))
            sources = [inbox[j].estimates[t] if kind == 0 else
                       inbox[j].relayed[t] if kind == 1 else obs.sensed[t]
                       for kind, j, t in plan]
            v0, vinf, l = self._rho_params
            rho_next = (v0 - vinf) * np.exp(-l * t_next) + vinf
            stepped, xi = observer_update(own, sources, starts, rho_next, self.dt,
                                          self._slopes)
            new_estimates = {p.target: stepped[r] for r, p in enumerate(self.targets)}
            xis = {p.target: xi[r] for r, p in enumerate(self.targets)}
        else:
            new_estimates = {}

        total = np.zeros(self.n)
        rho_bar = Gamma_bar = e_task = float("nan")
        if self.own_bank is not None and self.task is not None and self.agent in self.task.known:
            values, rb, gb, et = self._own_evaluation(state, obs)
            total += values[self._n_self]
            rho_bar, Gamma_bar, e_task = float(rb[0]), float(gb[0]), float(et[0])
        elif self.own_bank is not None:
            _, rb, gb, et = self._own_evaluation(state, obs)
            rho_bar, Gamma_bar, e_task = float(rb[0]), float(gb[0]), float(et[0])
        for mate in self.mates:
            if mate in inbox:
                total += inbox[mate].terms[self.agent]
        u = self.model.input_of(self.row, obs.own, total, self.design.scenario.u_max)

        hold = self._hold(state, new_estimates, obs, inbox)
        new_state = AgentState(self.agent, obs.tick + 1, new_estimates, heard)
        diagnostics = Diagnostics(dict(state.estimates), xis, rho_bar, Gamma_bar, e_task, ages)
        return new_state, ControlMessage(self.agent, obs.tick, u, hold, diagnostics)

    # --- a restarted agent rejoins ---
    def rejoin_state(self, obs: Observation, inbox: dict[int, NeighbourMessage],
                     held: dict | None = None) -> tuple[AgentState, dict]:
        """Fresh estimates at tick k from the neighbours' tick-k messages, and whether
        Assumption 10 holds again with them.

        ``held``: the last message heard from each neighbour before (a neighbour that
        rejoins at the same tick sends none at k); held as for a lost neighbour. A task
        mate with no message at all leaves its term unknown: no rejoin.

        Each estimate is the mean of what eq. (10) compares it with: the neighbours'
        estimates of the target and the true states relayed for it. That makes this
        agent's disagreement xi_j(t_k) zero, so |xi_j(t_k)| < rho_j(t_k) (Assumption 10)
        holds for its own estimates whatever the funnels' time. The funnels are not
        restarted. What can still fail is the task's funnel (e must lie in (-1, 0)) and
        the neighbours' side: their estimates are only as good as they are now.
        """
        estimates, ratio = {}, 0.0
        for p in self.targets:
            peers, relayed = self._sources(p, obs, inbox)
            if not peers + relayed:
                return initial_agent_state(self.design, self.agent), {
                    "holds": False, "why": f"no neighbour told it anything of agent {p.target}"}
            estimates[p.target] = np.mean(peers + relayed, axis=0)
            xi = disagreement(estimates[p.target], peers, relayed)
            ratio = max(ratio, float(np.max(np.abs(xi)) / self._rho[p.target](obs.t)))
        heard = {**(held or {}), **inbox}
        unheard = [m for m in self.mates if m not in heard]
        if unheard:
            return initial_agent_state(self.design, self.agent), {
                "holds": False, "why": f"no message yet from task mate(s) {unheard}"}
        state = AgentState(self.agent, obs.tick, estimates, heard)
        report = {"holds": ratio < 1.0, "max_xi_over_rho": ratio}
        if self.own_bank is not None:
            S = self._own_sources(state, obs, estimates)
            _, _, _, e = self.own_bank.evaluate(S, obs.t)
            report["e_task"] = float(e[0])
            report["holds"] = report["holds"] and -1.0 < float(e[0]) < 0.0
        return state, report

    def _gather_plan(self, heard: frozenset) -> tuple[list, np.ndarray]:
        """What ``_sources`` reads for every target, in its order, when the neighbours in
        ``heard`` have delivered: (kind, sender, target) with kind 0 a peer's estimate,
        1 a relayed state, 2 the target's own state sensed (Remark 3); and the rows'
        bounds. It changes only when a link fault changes who was heard, so it is kept."""
        cached = self._plans.get(heard)
        if cached is None:
            plan: list = []
            starts = [0]
            for p in self.targets:
                plan += [(0, j, p.target) for j in p.peers if j in heard]
                plan += [(1 if self.relay else 2, j, p.target) for j in p.relays
                         if j in heard or not self.relay]
                starts.append(len(plan))
            cached = self._plans[heard] = (plan, np.array(starts, dtype=np.int64))
        return cached

    def _sources(self, p: _TargetPlan, obs: Observation, inbox) -> tuple[list, list]:
        """What eq. (10) compares x_hat_target with: the neighbours' estimates of the target
        (those heard) and its true state, relayed or (Remark 3) sent by the target itself."""
        peers = [inbox[l].estimates[p.target] for l in p.peers if l in inbox]
        relayed = [self._true_state_from(l, p.target, obs, inbox) for l in p.relays
                   if l in inbox or not self.relay]
        return peers, relayed

    def _true_state_from(self, sender: int, target: int, obs: Observation, inbox) -> np.ndarray:
        if self.relay:
            return inbox[sender].relayed[target]
        return obs.sensed[target]  # Remark 3: the target is a neighbour and sends its own state

    def _hold(self, state, new_estimates, obs, inbox) -> Hold:
        sensed = set(self.neighbours) | {self.agent}
        own_start, own_end, mate_est, sampled = {}, {}, {}, {}
        if self.task is not None:
            for a in self.task.estimated:
                own_start[a] = state.estimates[a]
                own_end[a] = new_estimates[a]
        for mate in self.mates:
            task = self.design.tasks[mate]
            for a in task.estimated:
                mate_est[(mate, a)] = inbox[mate].estimates[a]
            for a in task.known:
                if a not in sensed:
                    # Without relay the robot cannot hear x_a: it uses its own estimate.
                    sampled[a] = inbox[mate].relayed[a] if self.relay else state.estimates[a]
        return Hold(own_start, own_end, mate_est, sampled)


def initial_agent_state(design: Design, agent: int) -> AgentState:
    comm = design.scenario.comm_graph()
    targets = graphs.estimated_by(comm, agent, design.k, design.scenario.relay)
    return AgentState(agent, 0, {j: design.initial_estimates[(agent, j)].copy() for j in targets})
