"""``swarm agent --scenario FILE --id I``: one agent as its own process.

It hears only its own world key, the world's control key and its direct neighbours'
keys, and runs ``swarm_runtime.core.node.AgentLaws`` unchanged (see ``node.py`` for the
tick semantics). Exit status: 0 when the world ended the run, 2 for bad input,
3 when the world is gone or silent.

Membership: the world's ``Membership`` messages name the agents it no longer waits
for; this agent stops waiting for those neighbours too and holds their last message.
When the world names this agent itself as down (it was paused past the lease, or
missed a deadline), or when the agent starts with ``--rejoin`` (restarted), it waits
for the tick r from which the world waits for it again, takes fresh estimates from its
neighbours' tick-r messages (``AgentLaws.rejoin_state``), says whether Assumption 10
holds again, and carries on from tick r.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections import Counter, defaultdict

from . import design_file, files
from ..core import kernels
from ..core.wire import protocol
from ..core.scenarios import scenario
from ..core.dynamics import SwarmModel
from ..core.errors import (EXIT_BAD_INPUT, EXIT_CUT_SHORT, EXIT_INTERRUPTED, EXIT_OK,
                           ProtocolError, SwarmError)
from ..core.faults import LinkLayer, fault_from_json, schedule_for
from ..core.node import AgentLaws, initial_agent_state
from .certs import agent_name
from .transport import (add_process_flags, add_zenoh_flags, close_quietly, Connection, Deadline,
                        Inbox, lockstep_publisher, not_connected, share_the_cores, ThrottledLog,
                        timing_overrides)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="swarm agent", description=__doc__.splitlines()[0])
    p.add_argument("--scenario", required=True, help="scenario TOML file")
    p.add_argument("--id", type=int, required=True, help="this agent's id in the scenario")
    p.add_argument("--silence", type=float, default=30.0, metavar="S",
                   help="give up when the world is silent this long once the run is under "
                        "way (default 30 s); before tick 0 a world whose token is up is "
                        "waited for: its start barrier has a limit of its own")
    p.add_argument("--rejoin", action="store_true",
                   help="join a run under way (a restarted agent): wait for the world's "
                        "rejoin tick and re-initialise the estimates there")
    add_process_flags(p)
    add_zenoh_flags(p, default_mode="client")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    files.tolerate_full_disk()  # a log on a full disk must not end the agent
    try:
        share_the_cores(args.scheduling)
        s = scenario.load(args.scenario, **timing_overrides(args))
        if args.id not in s.agent_ids:
            raise SwarmError(f"--id {args.id}: the scenario has agents {list(s.agent_ids)}")
        keys = protocol.Keys(args.run)
        connection = Connection.from_args(args)
        d = design_file.design_for(s, args.design)
        kernels.warm("agent")  # before the liveliness token: tick 0 must not pay for it
        session = connection.open(agent_name(args.id), s)
    except (SwarmError, ValueError) as exc:
        print(f"agent {args.id}: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        return AgentProcess(d, args.id, keys, session, args.silence, args.rejoin).run()
    except KeyboardInterrupt:
        return EXIT_INTERRUPTED
    finally:
        close_quietly(session)


# [s] a vanished world token may come back this soon: a link that outlived its lease (a
# cable pulled for longer) comes back when the link does, once its router reconnects
# (Zenoh retries every 1 s to 4 s); a dead world does not, and its agents then stop
WORLD_GRACE = 10.0
# [s] waiting this long for neighbours' tick messages, an agent tells the world so: a
# deadline that falls then loses the neighbours it waits for, not this agent
WAITING_REPORT = 0.25


class AgentProcess:
    """The network shell around one agent's laws."""

    def __init__(self, d, agent: int, keys: protocol.Keys, session, silence: float,
                 rejoin: bool = False):
        self.agent, self.keys, self.silence = agent, keys, silence
        self.down: set[int] = set()          # as the world said; not waited for
        self.back_at: dict[int, int] = {}    # neighbour -> tick it is waited for again
        self.resume_at: int | None = None    # this agent is down; rejoin at this tick
        self.lost = rejoin                   # waiting for the world to name a rejoin tick
        self.connected = False               # the world's liveliness token has been seen
        self.tick = 0
        self.laws = AgentLaws(d, agent, SwarmModel.build(d.scenario.agents, d.scenario.coupling))
        self.state = initial_agent_state(d, agent)
        self.neighbours = set(self.laws.neighbours)
        self.own_key = keys.observation(agent)
        self.neighbour_keys = {j: keys.neighbour(j) for j in self.neighbours}
        # Who may speak on each key this agent hears (handle checks every message's sender).
        self.sender_of = {self.own_key: protocol.WORLD, keys.world_control: protocol.WORLD,
                          **{key: j for j, key in self.neighbour_keys.items()}}
        # Link faults act here, on the receiving side, as in the reference (faults.py).
        self.links = LinkLayer(schedule_for(d.scenario))
        self.inbox = Inbox(session)
        # Narrow subscriptions only: my world key, the world's control key, my neighbours.
        # The lockstep traffic is hot (read from its channel by this thread); the world's
        # control key and its token are rare, so they come by callback (transport.Inbox).
        self.inbox.subscribe(keys.observation(agent), hot=True)
        self.inbox.subscribe(keys.world_control)
        for j in sorted(self.neighbours):
            self.inbox.subscribe(keys.neighbour(j), hot=True)
        self.inbox.watch_liveliness(keys.world_alive)
        self.pub_neighbour = lockstep_publisher(session, keys.neighbour(agent))
        self.pub_control = lockstep_publisher(session, keys.control(agent))
        # Declared last: when the world sees it, my subscriptions are in place.
        self.token = session.liveliness().declare_token(keys.agent_token(agent,
                                                                          str(session.zid())))
        self.received: Counter = Counter()
        self.rejected = 0
        self.observations: dict[int, protocol.Observation] = {}
        self.messages: dict[int, dict[int, protocol.NeighbourMessage]] = defaultdict(dict)
        self.stop: protocol.Stop | None = None
        self.timing = dict.fromkeys(protocol.AgentReport.PHASES, 0.0)
        self.cpu_start: tuple[float, float] | None = None  # (process, main thread) at tick 0

    def log(self, text: str) -> None:
        print(f"agent {self.agent}: {text}", file=sys.stderr, flush=True)

    def log_dropped(self, text: str) -> None:
        if getattr(self, "_dropped", None) is None:
            self._dropped = ThrottledLog(self.log)
        self._dropped(text)

    def run(self) -> int:
        tick = self.tick = 0
        clock, cpu = time.perf_counter, time.thread_time
        laws_cpu = 0.0  # main-thread CPU seconds in the laws, from tick 1 (as the phases)
        while True:
            rejoining = False
            if self.lost:
                tick = self.tick = self.wait(lambda: self.resume_at, while_lost=True)
                if tick is None:
                    return self.finish(-1)
                self.lost, self.resume_at, rejoining = False, None, True
                for old in [k for k in self.observations if k < tick]:
                    del self.observations[old]
            t0 = clock()
            obs = self.wait(lambda tick=tick: self.observations.get(tick), self.own_key)
            if obs is None:
                if self.stop is None:
                    continue  # lost: wait for the world's rejoin tick
                return self.finish(tick)
            t1 = clock()
            if rejoining:
                # Fresh estimates from the neighbours that are in the loop: one that
                # rejoins at this tick too waits for its own, so neither would ever send.
                complete = self.wait(lambda tick=tick: self._complete(tick, rejoining=True),
                                     lambda tick=tick: self._missing(tick, rejoining=True),
                                     blocked=lambda tick=tick: self.say_waiting(tick))
                if complete is None:
                    if self.stop is None:
                        continue
                    return self.finish(tick)
                state, report = self.laws.rejoin_state(obs, complete, self.state.heard)
                if not report["holds"]:
                    # The observer's precondition cannot be restored (Assumption 10): an
                    # estimate outside its funnel would drive the robot on nothing the
                    # paper covers. Stay out, silent; the world keeps holding this robot.
                    why = (f"cannot rejoin soundly at tick {tick}: Assumption 10 does not "
                           f"hold ({report.get('why', report)})")
                    self.log(f"{why}; staying out of the loop")
                    self.pub_control.put(protocol.StayingOut(self.agent, tick, why).encode())
                    self.lost, self.resume_at = True, None
                    continue
                self.state = state
                self.log(f"rejoined at tick {tick}: Assumption 10 holds again: {report}")
            c0 = cpu()
            message = self.laws.publish(self.state, obs)
            c1 = cpu()
            self.pub_neighbour.put(message.encode())
            t2 = clock()
            complete = self.wait(lambda tick=tick: self._complete(tick),
                                 lambda tick=tick: self._missing(tick),
                                 blocked=lambda tick=tick: self.say_waiting(tick))
            if complete is None:
                if self.stop is None:
                    continue
                return self.finish(tick)
            self.links.sent(complete, tick)
            inbox = self.links.inbox(self.agent, self.laws.neighbours, tick)
            t3 = clock()
            c2 = cpu()
            self.state, control = self.laws.update(self.state, obs, inbox)
            c3 = cpu()
            self.pub_control.put(control.encode())
            t4 = clock()
            if tick > 0:  # tick 0 waits for the start barrier, not for the network
                self.timing["wait_world"] += t1 - t0
                laws_cpu += (c1 - c0) + (c3 - c2)
                self.timing["cpu_laws"] = laws_cpu
            else:
                self.cpu_start = (time.process_time(), time.thread_time())
            self.timing["wait_neighbours"] += t3 - t2
            self.timing["compute"] += (t2 - t1) + (t4 - t3)
            del self.observations[tick]
            for old in [k for k in self.messages if k <= tick]:
                del self.messages[old]
            tick = self.tick = tick + 1

    def _complete(self, tick: int, rejoining: bool = False):
        """The tick's messages once every neighbour the world waits for has sent one."""
        missing = self._missing(tick, rejoining)
        return None if missing is not None else self.messages.get(tick, {})

    def _missing(self, tick: int, rejoining: bool = False) -> str | None:
        """The key of a neighbour whose tick message is still awaited, if any; when this
        agent rejoins at ``tick``, not one that rejoins there too."""
        got = self.messages.get(tick, {})
        for j, key in self.neighbour_keys.items():
            if j in got or j in self.down or tick < self.back_at.get(j, 0):
                continue
            if rejoining and self.back_at.get(j) == tick:
                continue
            return key
        return None

    def say_waiting(self, tick: int) -> None:
        """Tell the world which neighbours' tick messages have not come: this agent is
        reachable and blocked by them, not lost (``protocol.Waiting``)."""
        got = self.messages.get(tick, {})
        on = {j: round(WAITING_REPORT * 1000) for j in self.neighbour_keys
              if j not in got and j not in self.down and tick >= self.back_at.get(j, 0)}
        if on:
            self.pub_control.put(protocol.Waiting(self.agent, tick, on).encode())

    def on_membership(self, m: protocol.Membership) -> None:
        """Who the world waits for; whether it lost this agent, and when to come back."""
        self.down = set(m.down) - {self.agent}
        self.back_at.update({j: r for j, r in m.back.items() if j != self.agent})
        if self.agent in m.down:
            if not self.lost:
                self.log(f"the world lost me at tick {m.down[self.agent]}: {m.reason}")
            self.lost, self.resume_at = True, None
        elif self.agent in m.back and m.back[self.agent] > self.tick:
            self.lost, self.resume_at = True, m.back[self.agent]

    def wait(self, ready, expect=None, while_lost: bool = False, blocked=None):
        """Handle incoming messages until ``ready()`` gives a value; None when the run
        ends (``self.stop`` is set) or, unless ``while_lost``, when the world lost us.

        ``expect``: the hot key (or a function giving it) whose message ``ready`` needs
        next; the inbox blocks on that key's channel. ``blocked()`` is called once if the
        wait lasts ``WAITING_REPORT`` seconds."""
        deadline = Deadline(self.silence)
        gone: Deadline | None = None  # the world's token vanished: is it back within grace?
        report = Deadline(WAITING_REPORT) if blocked is not None else None
        while True:
            value = ready()
            if value is not None:
                return value
            if self.stop is not None or (self.lost and not while_lost):
                return None
            if report is not None and report.passed():
                blocked()
                report = None
            key = expect() if callable(expect) else expect
            item = self.inbox.get(min(deadline.left(), gone.left() if gone else math.inf,
                                      report.left() if report else math.inf), key)
            if gone is not None and gone.passed():
                self.log("the world is gone; stopping")
                self.stop = protocol.Stop(-1, "world gone", False)
                return None
            if item is None:
                if gone is not None or not deadline.passed():
                    continue  # the world's grace, or the time to say it waits, is up
                if not self.connected:
                    self.log(not_connected(self.silence))
                    self.stop = protocol.Stop(-1, "not connected", False)
                    return None
                if not self.observations and self.tick == 0:
                    # The world is up (its token is here) and gathers the others at its
                    # start barrier, which is patient while processes keep declaring
                    # themselves (17 containers each designing on two cores take minutes).
                    # The barrier's limit is the world's to apply; it then sends its Stop.
                    self.log(f"the world is up; waiting for its start ({self.silence:g} s "
                             "more)")
                    deadline = Deadline(self.silence)
                    continue
                self.log(f"the world has been silent for {self.silence:g} s; giving up")
                self.stop = protocol.Stop(-1, "world silent", False)
                return None
            kind, key, payload = item
            if kind == "gone":
                # A dead world, or our own link to it lost (this process was paused past
                # the lease): the session reconnects by itself, so wait a little.
                gone = Deadline(WORLD_GRACE)
            elif kind == "alive":
                gone, self.connected = None, True
            if kind == "data":
                self.handle(key, payload)
                deadline = Deadline(self.silence)

    def handle(self, key: str, payload: bytes) -> None:
        try:
            message = protocol.decode(payload)
        except ProtocolError as exc:
            self.rejected += 1
            self.log_dropped(f"dropped a malformed message on {key}: {exc}")
            return
        expected_sender = self.sender_of.get(key)
        if expected_sender is None:  # a key this agent does not subscribe to
            expected_sender = self.keys.agent_of_key(key) if "/agent/" in key else protocol.WORLD
        if message.sender != expected_sender:
            self.rejected += 1
            self.log_dropped(f"dropped a message on {key} claiming sender {message.sender}")
            return
        self.received[message.sender] += 1
        if isinstance(message, protocol.Observation) and message.agent == self.agent:
            self.observations[message.tick] = message
        elif isinstance(message, protocol.NeighbourMessage) and message.sender in self.neighbours:
            self.messages[message.tick][message.sender] = message
        elif isinstance(message, protocol.Stop):
            self.stop = message
        elif isinstance(message, protocol.Membership):
            self.on_membership(message)
        elif isinstance(message, protocol.FaultCommand) and key == self.keys.world_control:
            try:
                self.links.schedule.add(fault_from_json(message.record))
            except ValueError as exc:
                self.rejected += 1
                self.log_dropped(f"dropped a fault command: {exc}")
        else:
            self.rejected += 1
            self.received[message.sender] -= 1
            self.log_dropped(f"dropped an unexpected {type(message).__name__} on {key}")

    def finish(self, tick: int) -> int:
        if getattr(self, "_dropped", None) is not None:
            self._dropped.flush()
        tick = max(tick, 0)  # lost before its first tick: the header's tick is unsigned
        if self.cpu_start is not None:
            self.timing["cpu_process"] = time.process_time() - self.cpu_start[0]
            self.timing["cpu_main_thread"] = time.thread_time() - self.cpu_start[1]
        report = protocol.AgentReport(self.agent, tick, dict(self.received), self.rejected,
                                      self.timing)
        self.pub_control.put(report.encode())
        time.sleep(0.05)  # let the report leave before the session closes
        if self.stop is not None and self.stop.tick >= 0:
            return EXIT_OK
        return EXIT_CUT_SHORT  # it ended without the world's Stop


if __name__ == "__main__":
    sys.exit(main())
