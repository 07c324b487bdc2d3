"""``swarm world --scenario FILE``: the physics of a run, in lockstep with the agents.

It starts when every agent has declared itself (liveliness, after its subscriptions),
publishes tick k's observations, collects every agent's tick-k input, advances, and
repeats to the horizon. It writes the verdict (and, with ``--out``, the run's arrays).

A lost agent: its liveliness token vanished (a dead process closes its sockets: within
milliseconds), the fault schedule killed or paused it (from the fault's tick), or its
input missed the ``--deadline`` of a tick (a process stopped by someone else, a link
down for longer than that). A link down for less than the deadline and the lease
(``--lease``, 10 s) only stalls the run: every session, token and queued message
survives it, and the run goes on bit for bit as it would have. With
``--on-loss continue`` (the default) the world records the decision, stops waiting for
it, tells everyone with a ``Membership`` on world/ctl (its neighbours then hold its last
message), and drives its robot with ``--missing-input``: ``hold`` (its last hold, the
onboard loop running on frozen estimates) or ``zero`` (no input). When its token comes
back (or, for a pause, at its heal), or a late input shows it working, the world names
a tick ``REJOIN_AHEAD`` ticks ahead from which everyone waits for it again (repeating it
every tick until then); the agent re-initialises its estimates there
(``runtime/agent.py``). With ``--on-loss abort`` the world ends the run at the first loss.
SIGTERM, or a first SIGINT, stops the run early: the world ends the tick it is in (an input
it is waiting for included), publishes its Stop and writes the verdict, marked "stopped
early by SIGTERM". It ignores further SIGTERMs while it writes (so that a container stack
that stops everyone at the first exit still gets the verdict); a second SIGINT stops it at
once. Exit status (``Verdict.exit_status``): 0 when every task and bound held on a certified
design whose premises the run kept, 4 when they held but nothing certifies the run, 1 when
one failed, 2 for bad input, 3 when the run was aborted or stopped early.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import time
from pathlib import Path
from typing import Any

from . import design_file
from ..core import kernels
from ..core.wire import protocol
from ..core.scenarios import scenario
from ..core import sim
from ..core.verdict import RunStatus
from ..core.errors import (EXIT_BAD_INPUT, EXIT_CUT_SHORT, EXIT_INTERRUPTED, ProtocolError,
                           SwarmError)
from .files import Reservation, tolerate_full_disk
from .flags import ENV_PACE, pace_from
from .heartbeat import Heartbeat
from .membership import Membership
from .results import distributed_verdict, reserve_results, write_results
from ..core.faults import (event_order, fault_events, fault_from_json,
                           fault_to_json)
from .transport import (Connection, lease_from, Deadline, Inbox, ThrottledLog, add_process_flags,
                        add_zenoh_flags, close_quietly, lockstep_publisher, share_the_cores,
                        timing_overrides)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="swarm world", description=__doc__.splitlines()[0])
    p.add_argument("--scenario", required=True, help="scenario TOML file")
    p.add_argument("--deadline", type=float, default=10.0, metavar="S",
                   help="seconds to wait for every input of a tick (default 10)")
    p.add_argument("--barrier", type=float, default=60.0, metavar="S",
                   help="seconds to wait for the next agent to declare itself, while not "
                        "all have (default 60)")
    p.add_argument("--out", metavar="DIR", help="write verdict.json and result.npz here")
    p.add_argument("--recorder", action="store_true",
                   help="wait for the recorder to declare itself before tick 0")
    p.add_argument("--on-loss", choices=("continue", "abort"), default="continue",
                   help="what a lost agent does to the run (default continue)")
    p.add_argument("--missing-input", choices=("hold", "zero"), default="hold",
                   help="a lost agent's robot: its last hold, or zero input (default hold)")
    p.add_argument("--pace", default=os.environ.get(ENV_PACE) or None, metavar="X",
                   help="run at most X times real time: tick k goes out no sooner than "
                        f"k * tick / X after tick 0 (1: real time; max: as fast as it "
                        f"goes; default: ${ENV_PACE}, else max)")
    p.add_argument("--progress", type=float, default=1.0, metavar="S",
                   help="print progress every S seconds on stderr (0: never)")
    add_process_flags(p)
    add_zenoh_flags(p, default_mode="router")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    tolerate_full_disk()
    try:
        share_the_cores(args.scheduling)
        s = scenario.load(args.scenario, **timing_overrides(args))
        args.pace = pace_from(args.pace)
        keys = protocol.Keys(args.run)
        connection = Connection.from_args(args, role="world")
        d = design_file.design_for(s, args.design)
        if args.pace and d.scenario.tick / args.pace > SLOWEST_TICK:
            raise SwarmError(f"--pace {args.pace:g}: a tick of {d.scenario.tick * 1e3:g} ms "
                             f"would take {d.scenario.tick / args.pace:.3g} s, more than "
                             f"{SLOWEST_TICK:g} s (the agents give up on a silent world)")
        kernels.warm("world")  # before the start barrier: tick 0 must not pay for it
        reserved = reserve_results(d, args.out) if args.out else None
        session = connection.open("world", s)
    except (SwarmError, ValueError) as exc:
        print(f"world: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        world = WorldProcess(d, keys, session, args, reserved)
        signal.signal(signal.SIGTERM, world.request_stop)
        signal.signal(signal.SIGINT, world.request_stop)
        return world.run()
    except KeyboardInterrupt:
        print("world: stopped at once by a second SIGINT; no verdict", file=sys.stderr)
        return EXIT_INTERRUPTED
    finally:
        if reserved is not None:
            reserved.release()
        close_quietly(session)


SLOWEST_TICK = 10.0  # [s] of wall time a paced tick may take (the agents' silence is 30 s)


BARRIER_REPORT = 5.0  # [s] between the start barrier's progress lines
STALL = 0.5  # [s] a tick whose inputs take longer than this is reported as a stall
# The world publishes tick k only once the recorder has written tick k - RECORDER_WINDOW:
# a recorder that crashes (SIGKILL, out of memory) loses at most this many ticks.
RECORDER_WINDOW = 20


class WorldProcess(Membership):
    def __init__(self, d, keys: protocol.Keys, session, args,
                 reserved: Reservation | None = None):
        self.design, self.keys, self.args = d, keys, args
        self.reserved = reserved  # the results' space, kept free until they are written
        self.world = sim.LockstepLoop(d)
        self.ids = self.world.model.ids
        self.inbox = Inbox(session)
        self.control_keys = {i: keys.control(i) for i in self.ids}
        self.agent_of = {key: i for i, key in self.control_keys.items()}
        for key in self.control_keys.values():  # one exact key per agent (security.py), hot
            self.inbox.subscribe(key, hot=True)
        self.inbox.subscribe(keys.fault_commands)
        self.inbox.watch_liveliness(keys.all_agents_alive)
        if args.recorder:
            self.inbox.watch_liveliness(keys.recorder_alive)
            self.inbox.subscribe(keys.recorder_progress)
        self.recorder_seen = not args.recorder
        self.paced = args.recorder  # waits for the recorder (see RECORDER_WINDOW)
        self.recorded = -1          # the last tick the recorder has written
        self.pub_obs = {i: lockstep_publisher(session, keys.observation(i)) for i in self.ids}
        self.pub_ctl = lockstep_publisher(session, keys.world_control)
        self.pub_faults = lockstep_publisher(session, keys.faults)
        from ..core.faults import schedule_for
        self.fault_events = schedule_for(d.scenario).events()
        self.token = session.liveliness().declare_token(keys.world_alive)
        self.alive: set[int] = set()
        self.tokens: dict[int, set[str]] = {i: set() for i in self.ids}  # agent -> its token keys
        self.down: dict[int, int] = {}       # agent -> tick it went down
        self.rejoin: dict[int, int] = {}     # agent -> tick everyone waits for it again
        self.rejoined: dict[int, int] = {}   # agent -> the tick it was last waited for again
        self.held_out: dict[int, list] = {}  # agent -> the kills and pauses it is under
        self.blocked: dict[int, int] = {}    # agent -> the last tick it waited long for
        #                                      neighbours at (protocol.Waiting)
        self.last_reason = ""
        self.last: dict[int, protocol.ControlMessage] = {}
        self.controls: dict[int, protocol.ControlMessage] = {}
        self.reports: dict[int, protocol.AgentReport] = {}
        self.counters: dict[str, Any] = {"messages_sent": 0, "messages_received": 0,
                                         "rejected": 0, "late": 0, "deadline_misses": 0,
                                         "extra_tokens": 0, "decisions": []}
        self.started = time.perf_counter()
        self._dropped = ThrottledLog(self.log)
        self.heartbeat = Heartbeat(lease_from(getattr(args, "lease", None)))
        self.stop_requested = ""  # set by SIGTERM or a first SIGINT (request_stop)
        self.timing = {"publish": 0.0, "collect": 0.0, "physics": 0.0, "recorder": 0.0,
                       "realtime_wait": 0.0}

    def log(self, text: str) -> None:
        print(f"world: {text}", file=sys.stderr, flush=True)

    def log_dropped(self, text: str) -> None:
        self._dropped(text)

    def request_stop(self, signum, frame) -> None:
        """A signal handler: stop after this tick; a second SIGINT stops at once."""
        if self.stop_requested and signum == signal.SIGINT:
            raise KeyboardInterrupt
        if not self.stop_requested:
            self.stop_requested = f"stopped early by {signal.Signals(signum).name}"
            self.log(f"{self.stop_requested}: ending the run after this tick")

    # --- the run ---
    def run(self) -> int:
        ready = self.barrier()
        if self.stop_requested:
            return self.abort(self.stop_requested + " before tick 0", started=False)
        if not ready:
            missing = [f"agent {i}" for i in sorted(set(self.ids) - self.alive)]
            missing += [] if self.recorder_seen else ["the recorder"]
            # Nobody at all: most likely this world is the one not connected.
            alone = ("; nobody declared itself: is this world connected to the run (same "
                     "--run, and in a secure run a certificate the router grants)?"
                     if not self.alive and not (self.args.recorder and self.recorder_seen)
                     else "")
            themselves = "itself" if len(missing) == 1 else "themselves"
            return self.abort(f"{', '.join(missing)} did not declare {themselves} within "
                              f"{self.args.barrier:g} s of the last that did{alone}",
                              started=False)
        self.log(f"all {len(self.ids)} agents ready; running {self.world.K} ticks of "
                 f"{self.design.scenario.tick * 1e3:g} ms")
        started = paced_from = self.started = time.perf_counter()
        self.counters["tick0_unix"] = time.time()  # start-up ends here (swarm up reports it)
        self.heartbeat.longest = 0.0  # a start-up on a crowded machine is not a freeze
        cpu_start = (time.process_time(), time.thread_time())
        last_progress = started
        physics_cpu = 0.0  # main-thread CPU seconds in LockstepLoop.step
        while True:
            k = self.world.k
            if self.stop_requested:
                return self.abort(self.stop_requested)
            if self.heartbeat.frozen_for():
                return self.abort(self.frozen())
            t0 = time.perf_counter()
            while self.fault_events and self.fault_events[0][0] <= k:
                tick, phase, fault = self.fault_events.pop(0)
                self.pub_faults.put(protocol.FaultEvent(tick, phase, fault.describe(),
                                                        fault_to_json(fault)).encode())
                self.log(f"fault {phase}: {fault.describe()}")
                failure = self.process_fault(fault, phase, k)
                if failure:
                    return self.abort(failure)
            for i in [i for i, r in self.rejoin.items() if r <= k]:
                self.rejoined[i] = self.rejoin.pop(i)
                del self.down[i]
            self.pace(k)
            t0p = time.perf_counter()
            if self.args.pace:  # --pace: tick k no sooner than k ticks of 1/pace after 0;
                due = paced_from + k * self.design.scenario.tick / self.args.pace
                if due < t0p:  # late (a stall): from here on, no burst to catch up
                    paced_from, due = paced_from + t0p - due, t0p
                time.sleep(due - t0p)
            t0r = time.perf_counter()
            if self.rejoin:  # a message lost on a reconnecting link must not strand anyone
                self.announce(k, self.last_reason)
            for i, obs in self.world.observations().items():
                self.pub_obs[i].put(obs.encode())
            self.counters["messages_sent"] += len(self.ids)
            t1 = time.perf_counter()
            failure = self.collect(k)
            t2 = time.perf_counter()
            if failure:
                return self.abort(failure)
            controls, self.controls = self.controls, {}
            self.last.update(controls)
            silent = []
            for i in self.down:
                controls[i] = self.substitute(i, k)
                if self.args.missing_input == "zero":
                    silent.append(i)
            c0 = time.thread_time()
            more = self.world.step(controls, silent)
            physics_cpu += time.thread_time() - c0
            t3 = time.perf_counter()
            self.timing["recorder"] += t0p - t0
            self.timing["realtime_wait"] += t0r - t0p
            self.timing["publish"] += t1 - t0r
            self.timing["collect"] += t2 - t1
            self.timing["physics"] += t3 - t2
            if self.args.progress and t3 - last_progress >= self.args.progress:
                rate = (k + 1) / (t3 - started)
                self.log(f"tick {k + 1}/{self.world.K + 1}, t = {self.world.t:.2f} s, "
                         f"{rate:.0f} ticks/s")
                last_progress = t3
            if not more:
                break
        self.counters["cpu_process_s"] = time.process_time() - cpu_start[0]
        self.counters["cpu_main_thread_s"] = time.thread_time() - cpu_start[1]
        self.counters["cpu_physics_s"] = physics_cpu
        held = self.world.status == RunStatus.HORIZON
        return self.end("horizon" if held else self.world.message, ok=held)

    def barrier(self) -> bool:
        """Wait for every agent (and the recorder) to declare itself.

        Patient while the run makes progress: the ``--barrier`` limit runs from the last
        process that declared itself, not from the start (64 processes importing at once
        on two cores take a while). Reports who is still missing every few seconds.
        """
        deadline = Deadline(self.args.barrier)
        seen, last_report = len(self.alive), time.perf_counter()
        while self.alive != set(self.ids) or not self.recorder_seen:
            if self.stop_requested:
                return False
            item = self.inbox.get(min(deadline.left(), BARRIER_REPORT))
            if item is not None:
                self.handle(*item, tick=0)
            if len(self.alive) > seen:
                seen, deadline = len(self.alive), Deadline(self.args.barrier)
            elif item is None and deadline.passed():
                return False
            if self.args.progress and time.perf_counter() - last_report >= BARRIER_REPORT:
                self.log(f"{len(self.alive)} of {len(self.ids)} agents declared"
                         + ("" if self.recorder_seen else "; waiting for the recorder"))
                last_report = time.perf_counter()
        return True

    def pace(self, k: int) -> None:
        """Before tick k: wait until the recorder has written tick k - RECORDER_WINDOW.

        A recorder that is gone, or that makes no progress within the input deadline,
        is no longer waited for: the run goes on, and says so.
        """
        deadline = Deadline(self.args.deadline)
        while self.paced and k - self.recorded > RECORDER_WINDOW:
            item = self.inbox.get(deadline.left())
            if item is None:
                self.paced = False
                self.log(f"the recorder has written nothing past tick {self.recorded} in "
                         f"{self.args.deadline:g} s; the run goes on without waiting for it")
            else:
                self.handle(*item, tick=k)

    def collect(self, k: int) -> str | None:
        """Wait for every tick-k input of the agents not down; return why the run ends, or None.

        A wait longer than ``STALL`` (a link down for a while, a machine that froze) is
        reported, with the agents still awaited then: the run rode through it."""
        deadline = Deadline(self.args.deadline)
        began, awaited, losses = time.monotonic(), set(), len(self.counters["decisions"])
        while True:
            waiting = set(self.ids) - set(self.controls) - set(self.down)
            if time.monotonic() - began <= STALL:
                awaited = set(waiting)  # who it still waited for when the wait grew long
            gone = sorted(waiting - self.alive)
            if gone:
                failure = self.lose(gone, k, "liveliness lost")
                if failure:
                    return failure
                continue
            if not waiting:
                # What came besides (a down agent's input, a token's change) is this
                # tick's too; at most a bounded batch, so that a flood cannot hold the tick.
                for _ in range(4 * len(self.ids) + 16):
                    item = self.inbox.get(0.0)
                    if item is None:
                        break
                    self.handle(*item, tick=k)
                if time.monotonic() - began > STALL:
                    came = sorted(awaited - set(self.down))
                    self.stalled(k, time.monotonic() - began, came,
                                 lost=len(self.counters["decisions"]) > losses)
                return None
            # Each input in its channel until its turn: the tick needs them all (transport.
            # Inbox.get, others); a late input, a report or a token's change comes at the
            # latest with the drain after the last input, or at the deadline.
            item = self.inbox.get(deadline.left(), self.control_keys[min(waiting)],
                                  others=False)
            if self.stop_requested:
                return self.stop_requested
            if item is None:
                self.counters["deadline_misses"] += 1
                for _ in range(4 * len(self.ids) + 16):  # what came at the last moment first
                    if (late := self.inbox.get(0.0)) is None:
                        break
                    self.handle(*late, tick=k)
                waiting = set(self.ids) - set(self.controls) - set(self.down)
                if not waiting:
                    continue
                # Who said it waits for its neighbours is reachable and blocked by them:
                # lose the others; the Membership that says so releases the blocked ones,
                # who get a deadline of their own. If everyone says so, nobody is cut off
                # from the world and the wait is theirs: they are lost.
                blocked = {i for i in waiting if self.blocked.get(i) == k}
                cut_off = sorted(waiting - blocked) or sorted(waiting)
                failure = self.lose(cut_off, k,
                                    f"no input within the {self.args.deadline:g} s deadline")
                if failure:
                    return failure
                if blocked - set(cut_off):
                    self.log(f"agent(s) {sorted(blocked - set(cut_off))} wait for the "
                             f"messages of agents lost at tick {k}, and are kept")
                    deadline = Deadline(self.args.deadline)
                continue
            self.handle(*item, tick=k)

    def stalled(self, k: int, seconds: float, came: list[int], lost: bool) -> None:
        """Tick k's inputs took ``seconds``; those of ``came`` were awaited when the wait
        grew long, and came (``lost``: the tick lost someone too)."""
        self.counters["stall_threshold_s"] = STALL
        self.counters.setdefault("stalls", []).append(
            {"tick": k, "seconds": round(seconds, 3), "awaited": came, "lost": lost,
             "wall_time": time.time()})
        self.log(f"tick {k} waited {seconds:.1f} s for the inputs of agent(s) {came}"
                 + ("; others were lost, and" if lost else "; every input came, and")
                 + " the run goes on")

    def handle(self, kind: str, key: str, payload: bytes, tick: int) -> None:
        agent = self.agent_of.get(key)
        if agent is not None and kind == "data":  # the lockstep inputs: straight to decoding
            self.handle_input(agent, key, payload, tick)
            return
        agent = self.keys.agent_of_key(key)
        if key == self.keys.recorder_alive:
            self.recorder_seen = self.recorder_seen or kind == "alive"
            if kind == "gone" and self.paced:
                self.paced = False
                self.log(f"the recorder is gone after tick {self.recorded}; "
                         "the run goes on unrecorded")
            return
        if key == self.keys.recorder_progress:
            try:
                message = protocol.decode(payload)
            except ProtocolError as exc:
                message, why = None, str(exc)
            else:
                why = f"a {type(message).__name__}"
            if not isinstance(message, protocol.Recorded):
                self.counters["rejected"] += 1
                self.log_dropped(f"dropped {why} on {key}")
                return
            self.recorded = max(self.recorded, message.tick)
            return
        if key == self.keys.fault_commands:
            self.inject(payload, tick)
            return
        if kind in ("alive", "gone") and agent in self.ids:
            self.token_changed(agent, key, kind == "alive", tick)
            return
        if kind != "data":
            return
        self.handle_input(agent, key, payload, tick)

    def token_changed(self, agent: int, key: str, alive: bool, tick: int) -> None:
        """A liveliness token of ``agent`` appeared or ended. Each session's token has a key
        of its own (``Keys.agent_token``), so a second session's token on the agent's id is
        seen, and the end of either counts the agent lost: a token cannot hide a death
        (an agent that still works is welcomed back by its next input on time)."""
        tokens = self.tokens[agent]
        if alive:
            tokens.add(key)
            if len(tokens) > 1:
                self.counters["extra_tokens"] += 1
                self.log(f"agent {agent} is declared by {len(tokens)} sessions "
                         f"({', '.join(sorted(k.rsplit('/', 1)[-1] for k in tokens))}): "
                         "it is counted lost when any of their tokens ends")
            self.alive.add(agent)
            if agent in self.down:
                self.welcome_back(agent, tick, "liveliness back")
            return
        tokens.discard(key)
        if tokens and agent in self.alive:
            self.log(f"a liveliness token of agent {agent} ended while {len(tokens)} other "
                     f"{'remains' if len(tokens) == 1 else 'remain'}: agent {agent} is "
                     "counted lost")
        self.alive.discard(agent)

    def handle_input(self, agent: int | None, key: str, payload: bytes, tick: int) -> None:
        """A message on an agent's control key: its tick-k input, or its last report."""
        try:
            message = protocol.decode(payload)
        except ProtocolError as exc:
            self.counters["rejected"] += 1
            self.log_dropped(f"dropped a malformed message on {key}: {exc}")
            return
        if message.sender != agent or agent not in self.ids:
            self.counters["rejected"] += 1
            self.log_dropped(f"dropped a message on {key} claiming sender {message.sender}")
            return
        self.counters["messages_received"] += 1
        if isinstance(message, protocol.ControlMessage) and message.tick == tick:
            if agent in self.down:  # on time, but not waited for: it may rejoin
                self.welcome_back(agent, tick, "an input on time shows it working")
            else:
                self.controls[agent] = message
        elif isinstance(message, protocol.AgentReport):
            self.reports[agent] = message
        elif isinstance(message, protocol.Waiting):
            self.blocked[agent] = message.tick
        elif isinstance(message, protocol.StayingOut):
            self.stays_out(agent, tick, message)
        elif isinstance(message, protocol.ControlMessage) and message.tick < tick or tick < 0:
            self.counters["late"] += 1  # an input of a tick already closed (or after the end)
            if agent in self.down and agent in self.alive and tick >= 0:
                self.welcome_back(agent, tick, "a late input shows it working")
        else:
            self.counters["rejected"] += 1
            self.log_dropped(f"dropped a {type(message).__name__} of tick {message.tick} on {key} "
                     f"(expected tick {tick})")

    def inject(self, payload: bytes, tick: int) -> None:
        """A fault sent to the running swarm: in force from tick k + 2 for everyone.

        Two ticks ahead: the world re-publishes the record on world/ctl before the
        observations of tick k + 1, so every agent holds it before it computes tick k + 2.
        """
        from dataclasses import replace

        from ..core.errors import ScenarioError
        try:
            command = protocol.decode(payload)
            if not isinstance(command, protocol.FaultCommand):
                raise ScenarioError(f"expected a FaultCommand, got {type(command).__name__}")
            fault = fault_from_json(command.record)
            scenario.check_fault(self.design.scenario, fault)
        except (ProtocolError, ScenarioError) as exc:
            self.counters["rejected"] += 1
            self.log(f"rejected a fault command: {exc}")
            return
        at = max(tick, 0) + 2
        dt = self.design.scenario.tick
        fault = replace(fault, start=at * dt)
        self.pub_ctl.put(protocol.FaultCommand(at, fault_to_json(fault)).encode())
        self.counters.setdefault("faults_injected", []).append(
            {"tick": at, "fault": fault.describe()})
        self.fault_events = sorted(self.fault_events + fault_events(fault, dt), key=event_order)
        self.log(f"fault injected from tick {at}: {fault.describe()}")

    # --- the end ---
    def abort(self, reason: str, started: bool = True) -> int:
        self.log(f"aborting: {reason}")
        if started:
            self.world.stop(RunStatus.ABORTED, f"aborted: {reason}")
        self.end(reason, ok=False)
        return EXIT_CUT_SHORT

    def end(self, reason: str, ok: bool) -> int:
        self._dropped.flush()
        self.counters["run_seconds"] = time.perf_counter() - self.started
        self.pub_ctl.put(protocol.Stop(self.world.k, reason[:1000], ok).encode())
        deadline = Deadline(2.0)
        # Who was alive at the Stop reports; its token may end before its report is read
        # (they come by different ways: transport.Inbox), so the set is taken now.
        reporting = set(self.alive)
        while reporting - set(self.reports) and not deadline.passed():
            item = self.inbox.get(deadline.left())
            if item is not None:
                self.handle(*item, tick=-1)
        result = self.world.finish()
        verdict = distributed_verdict(self.design, result, reason, self.counters, self.timing,
                                      self.reports)
        if self.reserved is not None:
            self.reserved.release()
        if self.args.out and not write_results(Path(self.args.out), verdict, result, self.log):
            return EXIT_CUT_SHORT
        if result.status == RunStatus.ABORTED:
            return EXIT_CUT_SHORT
        return verdict.exit_status


if __name__ == "__main__":
    sys.exit(main())
