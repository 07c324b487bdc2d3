"""``swarm record --scenario FILE --run ID --out FILE.mcap``: record a run.

It subscribes to every key of the run (one exact subscription per key), writes every
message to MCAP as it arrives, and derives per tick, per agent, the funnels, the bounds
delta and rho and the estimated and true robustness (see ``recording.py`` for the
layout). It declares itself with a liveliness token; the world waits for it when told to
(``--recorder``), so that no tick goes unrecorded, and it reports every few ticks what
is on disk (``Recorded``): the world keeps at most ``runtime.world.RECORDER_WINDOW`` ticks
ahead of the recording, so a recorder killed mid-run loses no more. It stops at the
world's Stop, or when the world's token vanishes, and writes what it counted.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
from collections import Counter, defaultdict
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..runtime import design_file
from ..runtime.files import RESERVED_SUFFIX, Reservation, oserror_text, tolerate_full_disk
from ..core import jsonio
from ..core.wire import protocol
from ..core.scenarios import scenario
from ..core import stl
from ..core.errors import (EXIT_BAD_INPUT, EXIT_CUT_SHORT, EXIT_INTERRUPTED, EXIT_OK,
                           ProtocolError, SwarmError)
from ..runtime.transport import (add_process_flags, add_zenoh_flags, close_quietly, Connection,
                                 Deadline, Inbox, lockstep_publisher, not_connected,
                                 share_the_cores, ThrottledLog, timing_overrides)
from .recording import RecordingWriter, message_schema_name
from ..core.faults import fault_from_json
from .scene import Scene

if TYPE_CHECKING:
    from .foxglove_live import Tee


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="swarm record",
                                description=__doc__.splitlines()[0])
    p.add_argument("--scenario", required=True, help="scenario TOML file")
    p.add_argument("--out", required=True, metavar="FILE.mcap", help="the recording to write")
    p.add_argument("--silence", type=float, default=60.0, metavar="S",
                   help="stop when nothing arrives for this long (default 60 s)")
    from .foxglove_live import DEFAULT_PORT
    from .live import add_rerun_flags
    add_rerun_flags(p, connect="--rerun-connect")  # also to Rerun; --connect is Zenoh's
    p.add_argument("--foxglove", type=int, nargs="?", const=DEFAULT_PORT, metavar="PORT",
                   help="also serve the run live to Foxglove (WebSocket) on this port "
                        f"(default {DEFAULT_PORT})")
    add_process_flags(p)
    add_zenoh_flags(p, default_mode="client")
    return p


class _BoundTable:
    """Every estimate's rho(t) and delta(t) (eq. (8)) at one time, in one array operation
    each: the recorder writes one record per estimate per tick."""

    def __init__(self, bounds: dict) -> None:
        self.index = {pair: n for n, pair in enumerate(bounds)}
        params = lambda f: np.array([[f(b).v0, f(b).vinf, f(b).l]  # noqa: E731
                                     for b in bounds.values()]).reshape(-1, 3).T
        self.rho, self.delta = params(lambda b: b.rho), params(lambda b: b.delta)

    def at(self, t: float) -> tuple[list[float], list[float]]:
        def value(p):
            v0, vinf, l = p
            return ((v0 - vinf) * np.exp(-l * t) + vinf).tolist()
        return value(self.rho), value(self.delta)


def _max_abs(v: np.ndarray) -> float:
    """max |v_k| of a short vector (a state's 2 to 6 components), without numpy's
    reduction machinery, which costs more than the arithmetic at this size."""
    return max(map(abs, v.tolist()))


def message_json(message) -> dict:
    """A decoded protocol message as plain data, with its type."""
    out = {"type": type(message).__name__}
    for name in message.__dataclass_fields__:
        value = getattr(message, name)
        if hasattr(value, "__dataclass_fields__"):
            value = {n: getattr(value, n) for n in value.__dataclass_fields__}
        if isinstance(value, dict):
            value = {(f"{k[0]},{k[1]}" if isinstance(k, tuple) else str(k)):
                     (v if not isinstance(v, dict) else
                      {(f"{a[0]},{a[1]}" if isinstance(a, tuple) else str(a)): b
                       for a, b in v.items()})
                     for k, v in value.items()}
        out[name] = value
    if hasattr(message, "sender") and "sender" not in out:
        out["sender"] = message.sender
    return out


SIGNAL_CHECK = 0.2  # [s] the longest the loop waits before it looks at a SIGTERM
ACK_EVERY = 5      # [ticks] between the Recorded messages that pace the world
DRAIN_QUIET = 0.5  # [s] after the Stop: quiet this long means nothing is in flight
DRAIN_MAX = 5.0    # [s] after the Stop: record late messages for at most this long
RESERVE = 64 * 1024  # [B] kept free for the recorder's log once its disk is full


class Recorder:
    def __init__(self, d, text: str, keys: protocol.Keys, session, out: Path, silence: float,
                 rerun: tuple | None = None, foxglove: int | None = None,
                 command: list[str] | None = None):
        self.design = d
        # The design may lower the tick (design.certified_timing): use its scenario.
        s = self.design.scenario
        self.s, self.keys, self.silence = s, keys, silence
        self.live = None
        self.scene = Scene(d)
        if rerun:
            from .live import RerunSink
            self.live = RerunSink(self.design, rerun[0], rerun[1], run=keys.run)
            if self.live.url:
                print(f"recorder: Rerun serves the run at {self.live.url} (open it with "
                      f"`rerun --connect {self.live.url}`)", file=sys.stderr, flush=True)
        self.out = out
        self.writer: RecordingWriter | Tee = RecordingWriter(out, command=command)
        # The space for the last words of a recorder whose disk fills: its log line.
        self.reserved: Reservation | None = Reservation(
            out.with_name(f".{out.name}{RESERVED_SUFFIX}"), RESERVE)
        if foxglove is not None:  # every message it writes, served live too
            from .foxglove_live import FoxgloveSink, Tee
            sink = FoxgloveSink(foxglove, keys.run)
            print(f"recorder: serving the run to Foxglove on ws://127.0.0.1:{sink.port}",
                  file=sys.stderr, flush=True)
            self.writer = Tee(self.writer, sink)
        self.writer.metadata("scenario", {"toml": text, "name": s.name, "run": keys.run,
                                          "overrides": json.dumps({
                                              "tick": s.tick, "substep": s.substep,
                                              "horizon": s.horizon, "hold": s.hold,
                                              "integrator": s.integrator})})
        from ..core.design import design_to_dict
        self.writer.metadata("design", {"json": jsonio.dumps(design_to_dict(self.design),
                                                             indent=None)})
        self.writer.flush()
        self.inbox = Inbox(session)
        for key in keys.recorded(s.agent_ids):  # exact keys: see runtime/security.py
            self.inbox.subscribe(key)
        self.inbox.watch_liveliness(keys.world_alive)
        self.terminated = False  # set by SIGTERM (main)
        self.progress = lockstep_publisher(session, keys.recorder_progress)
        self.acked = -1
        self.flushing: int | None = None  # the tick whose chunk is being flushed
        self.token = session.liveliness().declare_token(keys.recorder_alive)
        self.ids = s.agent_ids
        self.states: dict[int, dict[int, np.ndarray]] = defaultdict(dict)   # tick -> agent -> x
        self.diagnostics: dict[int, dict[int, protocol.Diagnostics]] = defaultdict(dict)
        self.received: Counter = Counter()
        self.rejected = 0
        self.last_tick = -1
        self.down: set[int] = set()       # agents the world does not wait for (Membership)
        self.back: dict[int, int] = {}    # agent -> tick from which it is waited for again
        self.last_diagnostics: dict[int, protocol.Diagnostics] = {}
        self.dims = {a.id: a.n for a in s.agents}
        self.bounds = _BoundTable(d.bounds)
        self.robot_topics = {a: f"/robots/{a}" for a in self.ids}
        self.log_dropped = ThrottledLog(lambda text: print(text, file=sys.stderr, flush=True))

    def run(self) -> int:
        """Record until the world's Stop (then drain), its loss, or silence. The file is
        closed with its summary whatever ends the loop, a SIGTERM included; a write the
        disk refuses (full, read-only, failing) ends the recording where it is, readable up
        to the last tick it flushed, and the run goes on unrecorded."""
        self.connected = False
        self.ended = "the recorder stopped"  # what ended the recording, in its status
        try:
            self._loop()
        except OSError as exc:
            return self.refused(exc)
        finally:
            self.log_dropped.flush()
            if self.reserved is not None:
                self.reserved.release()
                self.reserved = None
        try:
            self.writer.write("/recorder/status", "swarm.RecorderStatus",
                              {"received": dict(self.received), "rejected": self.rejected,
                               "last_tick": self.last_tick, "ended": self.ended},
                              int(max(self.last_tick, 0) * self.s.tick * 1e9))
            self.writer.close()
        except OSError as exc:
            return self.refused(exc)
        finally:
            if self.live is not None:
                self.live.close()
        return EXIT_OK if self.connected else EXIT_CUT_SHORT

    def refused(self, exc: OSError) -> int:
        """The disk refused a write: say which file, why, and what is kept. The file is left
        as it is (a summary written after a half-written chunk would hide the break): the
        reader takes it up to its last whole chunk."""
        if self.reserved is not None:  # room for the words that follow
            self.reserved.release()
            self.reserved = None
        self.writer.abandon()  # what its buffer held may fit in the room just freed
        if self.flushing is not None and self.writer.flushed_whole():
            self.acked = self.flushing  # its chunk is whole; its message indexes are not
        kept = (f"readable up to tick {self.acked} (t = {self.acked * self.s.tick:.3f} s)"
                if self.acked >= 0 else "holds no tick")
        print(f"recorder: could not write {self.out}: {oserror_text(exc)}; the recording is "
              f"{kept}, and the rest of the run is not recorded", file=sys.stderr, flush=True)
        if self.live is not None:  # the live view ends with the recording
            self.live.close()
            self.live = None
        return EXIT_CUT_SHORT

    def _loop(self) -> None:
        deadline = Deadline(self.silence)
        stopped = connected = False
        while not stopped:
            item = self.inbox.get(min(deadline.left(), SIGNAL_CHECK))
            if self.terminated:
                print("recorder: stopped by SIGTERM; closing the recording", file=sys.stderr)
                self.ended = "the recorder was stopped by SIGTERM"
                break
            if item is None and not deadline.passed():
                continue
            if item is None and connected and self.last_tick < 0:
                # The world is up (its token is here) and gathers the agents at its start
                # barrier, which is patient while they keep declaring themselves (67
                # containers importing on two cores take minutes); its Stop ends it.
                print(f"recorder: the world is up; waiting for its start ({self.silence:g} s "
                      "more)", file=sys.stderr, flush=True)
                deadline = Deadline(self.silence)
                continue
            if item is None:
                self.ended = (not_connected(self.silence) if not connected else
                              f"nothing arrived for {self.silence:g} s")
                print(f"recorder: {self.ended}", file=sys.stderr)
                print("recorder: closing the recording", file=sys.stderr)
                break
            kind, key, payload = item
            if kind == "gone":
                # Its token and its last messages take different paths: the Stop may
                # still be on its way. Record what comes until the run is quiet.
                print("recorder: the world is gone; recording what is still in flight, then "
                      "closing the recording", file=sys.stderr)
                self.drain()
                self.ended = (f"the world's liveliness token ended after tick {self.last_tick} "
                              "with no Stop: the world was killed, froze for longer than its "
                              "lease, or lost its network")
                break
            connected = self.connected = connected or kind == "alive"
            if kind != "data":
                continue
            deadline = Deadline(self.silence)
            stopped = self.record(key, payload)
        if stopped:
            self.ended = "the world's Stop"
            self.drain()

    def drain(self) -> None:
        """Record what was still in flight when the Stop came.

        The Stop can overtake messages: an agent's last input reaches the world (the
        router) and, on another path through the same router, the recorder. The world
        may publish its Stop before the router has forwarded that input, so the recorder
        keeps recording until the run has been quiet for DRAIN_QUIET (at most DRAIN_MAX).
        The agents' final reports arrive here too.
        """
        cap = Deadline(DRAIN_MAX)
        while not cap.passed() and not self.terminated:
            item = self.inbox.get(min(DRAIN_QUIET, cap.left()))
            if item is None or item[0] == "gone":
                return
            if item[0] == "data":
                self.record(item[1], item[2])

    def topic(self, key: str) -> str:
        """A key's topic in the recording: the key without ``swarm/<run>`` ("/world/obs/3"),
        the same in every run, so that a viewer's layout carries over (the run id is in the
        ``scenario`` metadata)."""
        return key[len(self.keys.prefix):]

    def record(self, key: str, payload: bytes) -> bool:
        try:
            message = protocol.decode(payload)
        except ProtocolError as exc:
            self.rejected += 1
            self.log_dropped(f"recorder: dropped a malformed message on {key}: {exc}")
            return False
        topic = self.topic(key)
        self.received[topic] += 1
        t = message.t if isinstance(message, protocol.Observation) else message.tick * self.s.tick
        self.writer.write(topic, message_schema_name(message), message_json(message),
                          int(round(t * 1e9)))
        if isinstance(message, protocol.Observation):
            self.states[message.tick][message.agent] = message.own
        elif isinstance(message, protocol.ControlMessage):
            assert message.diagnostics is not None  # a decoded message always carries them
            self.diagnostics[message.tick][message.sender] = message.diagnostics
            self.last_diagnostics[message.sender] = message.diagnostics
        elif isinstance(message, protocol.Membership):
            # Lost agents send nothing: their derived channels hold their last diagnostics,
            # until the tick from which the world waits for them again.
            self.down, self.back = set(message.down), dict(message.back)
            for tick in sorted(self.states):
                self._derive(tick)
        elif isinstance(message, protocol.FaultCommand) and key == self.keys.world_control:
            try:  # the scene draws the links the way the agents' link layers decide them
                self.scene.add_fault(fault_from_json(message.record))
            except ValueError as exc:
                self.log_dropped(f"recorder: a fault command the scene cannot draw: {exc}")
        if isinstance(message, (protocol.Observation, protocol.ControlMessage)):
            self._derive(message.tick)
        if isinstance(message, protocol.Stop):
            self.writer.flush()
            return True
        return False

    def _derive(self, tick: int) -> None:
        """Once tick k's states and diagnostics are all in, write the derived channels."""
        diags = self.diagnostics[tick]
        silent = self.down | {a for a, r in self.back.items() if tick < r}
        if len(self.states[tick]) < len(self.ids) or any(
                a not in diags and (a not in silent or a not in self.last_diagnostics)
                for a in self.ids):
            return
        x = {a: v[: self.dims[a]] for a, v in self.states.pop(tick).items()}
        diags = {a: diags.get(a) or self.last_diagnostics[a] for a in self.ids}
        del self.diagnostics[tick]
        t = tick * self.s.tick
        ns = int(round(t * 1e9))
        stamp = self.writer.log_time(ns)  # the Foxglove messages' own time: the log time
        scene, write = self.scene, self.writer.write
        write("/world/poses", "foxglove.PosesInFrame", scene.poses(stamp, x), ns)
        write("/tf", "foxglove.FrameTransforms", scene.transforms(stamp, x), ns)
        for a in self.ids:
            write(self.robot_topics[a], "foxglove.PointCloud", scene.robot_point(stamp, a, x[a]),
                  ns)
        write("/world/scene", "foxglove.SceneUpdate", scene.update(
            stamp, t, x, {a: dg.estimates for a, dg in diags.items()}, tick=tick,
            down=silent), ns)
        for agent, task in self.design.tasks.items():
            d = diags[agent]
            true = stl.robustness(stl.non_temporal(task.formula), x)
            self.writer.write(f"/derived/task/{agent}", "swarm.TaskFunnel", {
                "t": t, "tick": tick, "rho_hat": d.rho_bar, "rho_true": true,
                "rho_max": task.rho_max, "funnel_lower": task.rho_max - d.Gamma_bar,
                "Gamma_bar": d.Gamma_bar, "e": d.e_task}, ns)
        rho, delta = self.bounds.at(t)
        at = self.bounds.index
        for agent, d in diags.items():
            for target, xi in d.xi.items():
                n = at[(agent, target)]
                err = d.estimates[target] - x[target]
                self.writer.write(f"/derived/estimate/{agent}/{target}", "swarm.EstimateBound", {
                    "t": t, "tick": tick, "xi": xi, "rho": rho[n], "error": err,
                    "delta": delta[n], "max_xi_over_rho": _max_abs(xi) / rho[n],
                    "max_error_over_delta": _max_abs(err) / delta[n]}, ns)
        self.last_tick = tick
        if tick - self.acked >= ACK_EVERY:  # on disk: the world may run further ahead
            self.flushing = tick
            self.writer.flush()  # a chunk of ACK_EVERY ticks, compressed together
            self.flushing = None
            self.progress.put(protocol.Recorded(tick).encode())
            self.acked = tick
        if self.live is not None:
            self.live.tick(tick, t, x, {a: {"estimates": dg.estimates, "xi": dg.xi,
                                            "rho_bar": dg.rho_bar, "Gamma_bar": dg.Gamma_bar}
                                        for a, dg in diags.items()},
                           links=self.scene.link_states(tick))


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    # The recording says how it was made: this command, also when forked (sys.argv is not it).
    command = [*parser.prog.split(), *(sys.argv[1:] if argv is None else argv)]
    tolerate_full_disk()
    try:
        share_the_cores(args.scheduling)
        rerun = None
        if args.rerun:
            from .live import parse_rerun_flag
            rerun = parse_rerun_flag(args.rerun)
        s = scenario.load(args.scenario, **timing_overrides(args))  # names a bad file
        text = Path(args.scenario).read_text(encoding="utf-8")
        keys = protocol.Keys(args.run)
        connection = Connection.from_args(args, "recorder")
        d = design_file.design_for(s, args.design)
        session = connection.open("recorder", s)
    except (SwarmError, ValueError, OSError) as exc:
        print(f"recorder: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        recorder = Recorder(d, text, keys, session, Path(args.out), args.silence, rerun,
                            args.foxglove, command)
    except SwarmError as exc:  # a missing extra
        print(f"recorder: error: {exc}", file=sys.stderr)
        close_quietly(session)
        return EXIT_BAD_INPUT
    except OSError as exc:
        print(f"recorder: error: cannot write {args.out}: {oserror_text(exc)}", file=sys.stderr)
        close_quietly(session)
        return EXIT_BAD_INPUT
    def terminated(signum, frame):
        # Not an exception: one raised inside the MCAP writer would leave half a record
        # in the file (its data CRC then says so). The loop ends at the next message.
        recorder.terminated = True

    signal.signal(signal.SIGTERM, terminated)
    try:
        return recorder.run()
    except KeyboardInterrupt:
        print("recorder: stopped by a signal; the recording is closed", file=sys.stderr)
        return EXIT_INTERRUPTED
    finally:
        close_quietly(session)


if __name__ == "__main__":
    sys.exit(main())
