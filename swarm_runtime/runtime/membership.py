"""Who the world waits for: its decisions on losing an agent, welcoming it back and
leaving it out (``runtime/world.py``'s docstring tells the policy), as the part of
``WorldProcess`` that makes them and tells everyone with a ``protocol.Membership``."""

from __future__ import annotations

import time
from typing import Any

from ..core.faults import PROCESS_KINDS
from ..core.wire import protocol
from .heartbeat import Heartbeat

REJOIN_AHEAD = 5  # ticks between "agent i is back" and the tick everyone waits for it


class Membership:
    """The world's membership decisions, a base of ``runtime.world.WorldProcess``, which
    sets the state below up and calls them from its tick loop and its inbox."""

    args: Any
    counters: dict[str, Any]
    heartbeat: Heartbeat
    pub_ctl: Any
    alive: set[int]
    last: dict[int, protocol.ControlMessage]
    last_reason: str
    down: dict[int, int]       # agent -> tick it went down
    rejoin: dict[int, int]     # agent -> tick everyone waits for it again
    rejoined: dict[int, int]   # agent -> the tick it was last waited for again
    held_out: dict[int, list]  # agent -> the kills and pauses it is under

    def log(self, text: str) -> None:
        raise NotImplementedError

    def frozen(self) -> str:
        return (f"the world itself was frozen for {self.heartbeat.frozen_for():.1f} s "
                f"(longer than the {self.heartbeat.lease:g} s link lease): every link through it "
                "may have timed out and the inputs of that time are lost, so the run ends "
                "here rather than go on with agents that were never lost")

    def lose(self, agents: list[int], k: int, why: str) -> str | None:
        """Agents lost at tick k: end the run (abort), or carry on without them (continue)."""
        if self.heartbeat.frozen_for():
            return self.frozen()
        policy = self.args.on_loss
        missing_input = self.args.missing_input
        if policy == "continue" and any(i not in self.last for i in agents):
            policy, why = "abort", why + ", before its first input"
        decision = "abort" if policy == "abort" else f"continue, {missing_input} input"
        self.counters["decisions"].append(
            {"tick": k, "decision": decision, "missing": agents, "why": why,
             "deadline_s": self.args.deadline, "wall_time": time.time()})
        if policy == "abort":
            return f"agent(s) {agents} lost at tick {k} ({why}); decision: abort"
        for i in agents:
            self.down[i] = k
            self.rejoin.pop(i, None)
        reason = f"agent(s) {agents} lost at tick {k}: {why}"
        self.announce(k, reason)
        self.log(f"{reason}; decision: {decision}")
        return None

    def process_fault(self, fault, phase: str, k: int) -> str | None:
        """A kill or a pause of the schedule: the agent is out from the fault's tick and
        back at its heal, as the supervisor that owns the process makes it so.

        Taken out here, at the tick, rather than when its loss shows: a paused process
        keeps its links for the whole lease (a network outage must not end a session),
        and an input it sent just before its signal landed must not decide the run. Until
        the heal nothing it sends brings it back. A killed agent is back when its restarted
        process declares itself; a paused one from the heal's tick (SIGCONT).
        """
        if fault.kind not in PROCESS_KINDS:
            return None
        agent = fault.agent
        how = "killed (SIGKILL)" if fault.kind == "kill" else "paused (SIGSTOP)"
        if phase == "start":
            self.held_out.setdefault(agent, []).append(fault.kind)
            if agent in self.down:
                if self.rejoin.pop(agent, None) is not None:  # it was coming back: not now
                    self.announce(k, f"agent {agent} {how} by the fault schedule")
                return None
            return self.lose([agent], k, f"{how} by the fault schedule")
        under = self.held_out.get(agent, [])
        if fault.kind in under:
            under.remove(fault.kind)
        if under:  # another fault still holds it out (overlapping faults on one agent)
            return None
        self.held_out.pop(agent, None)
        # Back if its token is up: a paused process kept it (within the lease), a killed
        # one's restart declared it while it was held out; else when the token comes.
        if agent in self.alive:
            self.welcome_back(agent, k, "continued (SIGCONT) by the fault schedule"
                              if fault.kind == "pause" else "its kill healed and its token is up")
        return None

    def announce(self, k: int, reason: str) -> None:
        self.last_reason = reason
        down = {i: since for i, since in self.down.items() if i not in self.rejoin}
        self.pub_ctl.put(protocol.Membership(k, down, dict(self.rejoin), reason).encode())

    def welcome_back(self, agent: int, tick: int, why: str) -> None:
        """A lost agent is back: everyone waits for it again from a few ticks ahead."""
        if (tick < 0 or agent not in self.down or agent in self.rejoin
                or agent in self.held_out):
            return  # not after the run (tick -1), nor while a fault holds it out
        at = max(tick, 0) + REJOIN_AHEAD
        self.rejoin[agent] = at
        reason = f"agent {agent} rejoins at tick {at}: {why}"
        self.announce(tick, reason)
        self.counters["decisions"].append({"tick": tick, "decision": "rejoin", "agent": agent,
                                           "at": at, "why": why, "wall_time": time.time()})
        self.log(reason)

    def stays_out(self, agent: int, tick: int, message: protocol.StayingOut) -> None:
        """A welcomed agent that cannot rejoin soundly at its rejoin tick: nobody waits for
        it any more (it says so at that tick, when it may be waited for again already)."""
        why = message.why
        if tick < 0 or message.tick != self.rejoin.get(agent, self.rejoined.get(agent)):
            return  # after the run, or about a rejoin other than its last
        if agent in self.down and self.rejoin.pop(agent, None) is None:
            return  # out already
        self.down.setdefault(agent, tick)
        reason = f"agent {agent} stays out: {why}"
        self.counters["decisions"].append({"tick": tick, "decision": "out", "agent": agent,
                                           "why": why, "wall_time": time.time()})
        self.announce(tick, reason)
        self.log(reason)

    def substitute(self, agent: int, k: int) -> protocol.ControlMessage:
        """A lost agent's input at tick k: its last message, with its ramp stopped."""
        from dataclasses import replace
        last = self.last[agent]
        return replace(last, tick=k, hold=replace(last.hold, own_start=last.hold.own_end))
