"""``python -m agent --scenario FILE --id I``: one agent as its own process.

It hears only its own world key, the world's control key and its direct neighbours'
keys, and runs ``swarm_runtime.node.AgentLaws`` unchanged (see ``node.py`` for the
tick semantics). Exit status: 0 when the world ended the run, 2 for bad input,
3 when the world is gone or silent.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections import Counter, defaultdict

from swarm_runtime import design as designs
from swarm_runtime import protocol, scenario
from swarm_runtime.dynamics import SwarmModel
from swarm_runtime.errors import SwarmError
from swarm_runtime.faults import schedule_for
from swarm_runtime.node import AgentLaws, initial_agent_state
from swarm_runtime.sim import LinkLayer
from swarm_runtime.transport import (DEFAULT_PORT, Deadline, Inbox, add_timing_flags,
                                     add_zenoh_flags, timing_overrides,
                                     close_quietly, lockstep_publisher, open_session)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m agent", description=__doc__.splitlines()[0])
    p.add_argument("--scenario", required=True, help="scenario TOML file")
    p.add_argument("--id", type=int, required=True, help="this agent's id in the scenario")
    p.add_argument("--silence", type=float, default=30.0, metavar="S",
                   help="give up when the world is silent this long (default 30 s)")
    add_timing_flags(p)
    add_zenoh_flags(p, default_mode="client")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        s = scenario.load(args.scenario, **timing_overrides(args))
        if args.id not in s.agent_ids:
            raise SwarmError(f"--id {args.id}: the scenario has agents {list(s.agent_ids)}")
        keys = protocol.Keys(args.run)
        connect = args.connect or ([] if args.mode == "router"
                                   else [f"tcp/127.0.0.1:{DEFAULT_PORT}"])
        d = designs.design(s)
        session = open_session(args.mode, connect, args.listen)
    except (SwarmError, ValueError) as exc:
        print(f"agent {args.id}: error: {exc}", file=sys.stderr)
        return 2
    try:
        return AgentProcess(d, args.id, keys, session, args.silence).run()
    except KeyboardInterrupt:
        return 130
    finally:
        close_quietly(session)


class AgentProcess:
    """The network shell around one agent's laws."""

    def __init__(self, d, agent: int, keys: protocol.Keys, session, silence: float):
        self.agent, self.keys, self.silence = agent, keys, silence
        self.laws = AgentLaws(d, agent, SwarmModel.build(d.scenario.agents, d.scenario.coupling))
        self.state = initial_agent_state(d, agent)
        self.neighbours = set(self.laws.neighbours)
        # Link faults act here, on the receiving side, as in the reference (faults.py).
        self.links = LinkLayer(schedule_for(d.scenario))
        self.inbox = Inbox(session)
        # Narrow subscriptions only: my world key, the world's control key, my neighbours.
        self.inbox.subscribe(keys.observation(agent))
        self.inbox.subscribe(keys.world_control)
        for j in sorted(self.neighbours):
            self.inbox.subscribe(keys.neighbour(j))
        self.inbox.watch_liveliness(keys.world_alive)
        self.pub_neighbour = lockstep_publisher(session, keys.neighbour(agent))
        self.pub_control = lockstep_publisher(session, keys.control(agent))
        # Declared last: when the world sees it, my subscriptions are in place.
        self.token = session.liveliness().declare_token(keys.agent_alive(agent))
        self.received: Counter = Counter()
        self.rejected = 0
        self.observations: dict[int, protocol.Observation] = {}
        self.messages: dict[int, dict[int, protocol.NeighbourMessage]] = defaultdict(dict)
        self.stop: protocol.Stop | None = None
        self.timing = dict.fromkeys(protocol.AgentReport.PHASES, 0.0)

    def log(self, text: str) -> None:
        print(f"agent {self.agent}: {text}", file=sys.stderr, flush=True)

    def run(self) -> int:
        tick = 0
        clock = time.perf_counter
        while True:
            t0 = clock()
            obs = self.wait(lambda: self.observations.get(tick))
            if obs is None:
                return self.finish(tick)
            t1 = clock()
            self.pub_neighbour.put(self.laws.publish(self.state, obs).encode())
            t2 = clock()
            complete = self.wait(lambda: self._complete(tick))
            if complete is None:
                return self.finish(tick)
            self.links.sent(complete, tick)
            inbox = self.links.inbox(self.agent, self.laws.neighbours, tick)
            t3 = clock()
            self.state, control = self.laws.update(self.state, obs, inbox)
            self.pub_control.put(control.encode())
            t4 = clock()
            if tick > 0:  # tick 0 waits for the start barrier, not for the network
                self.timing["wait_world"] += t1 - t0
            self.timing["wait_neighbours"] += t3 - t2
            self.timing["compute"] += (t2 - t1) + (t4 - t3)
            del self.observations[tick]
            self.messages.pop(tick, None)
            tick += 1

    def _complete(self, tick: int):
        got = self.messages.get(tick, {})
        return got if len(got) == len(self.neighbours) else None

    def wait(self, ready):
        """Handle incoming messages until ``ready()`` gives a value, or the run ends (None)."""
        deadline = Deadline(self.silence)
        while True:
            value = ready()
            if value is not None:
                return value
            if self.stop is not None:
                return None
            item = self.inbox.get(deadline.left())
            if item is None:
                self.log(f"the world has been silent for {self.silence:g} s; giving up")
                self.stop = protocol.Stop(-1, "world silent", False)
                return None
            kind, key, payload = item
            if kind == "gone":
                self.log("the world is gone; stopping")
                self.stop = protocol.Stop(-1, "world gone", False)
                return None
            if kind == "data":
                self.handle(key, payload)
                deadline = Deadline(self.silence)

    def handle(self, key: str, payload: bytes) -> None:
        try:
            message = protocol.decode(payload)
        except protocol.ProtocolError as exc:
            self.rejected += 1
            self.log(f"dropped a malformed message on {key}: {exc}")
            return
        expected_sender = self.keys.agent_of_key(key) if "/agent/" in key else protocol.WORLD
        if message.sender != expected_sender:
            self.rejected += 1
            self.log(f"dropped a message on {key} claiming sender {message.sender}")
            return
        self.received[message.sender] += 1
        if isinstance(message, protocol.Observation) and message.agent == self.agent:
            self.observations[message.tick] = message
        elif isinstance(message, protocol.NeighbourMessage) and message.sender in self.neighbours:
            self.messages[message.tick][message.sender] = message
        elif isinstance(message, protocol.Stop):
            self.stop = message
        elif isinstance(message, protocol.FaultCommand) and key == self.keys.world_control:
            from swarm_runtime.faults import fault_from_json
            try:
                self.links.schedule.add(fault_from_json(message.record))
            except ValueError as exc:
                self.rejected += 1
                self.log(f"dropped a fault command: {exc}")
        else:
            self.rejected += 1
            self.received[message.sender] -= 1
            self.log(f"dropped an unexpected {type(message).__name__} on {key}")

    def finish(self, tick: int) -> int:
        report = protocol.AgentReport(self.agent, tick, dict(self.received), self.rejected,
                                      self.timing)
        self.pub_control.put(report.encode())
        time.sleep(0.05)  # let the report leave before the session closes
        if self.stop is not None and self.stop.tick >= 0:
            return 0
        return 3
