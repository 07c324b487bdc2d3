"""The wire protocol of a run: key expressions, who speaks on them, and the messages.

Pure: no zenoh here; ``transport.py`` moves these bytes.

Keys (``keys.Keys``; one run prefix ``swarm/<run>``, so that two runs never hear each
other)::

    swarm/<run>/world/obs/<i>     world -> agent i     Observation  (tick k: x_i, sensed x_j)
    swarm/<run>/agent/<i>/nbr     agent i -> N_i       NeighbourMessage (x_hat^i(k), relay, terms)
    swarm/<run>/agent/<i>/ctrl    agent i -> world     ControlMessage (u_i(k), hold, diagnostics)
                                                       and, at the end, AgentReport
    swarm/<run>/world/ctl         world -> everyone    Stop (horizon, abort, with a reason),
                                                       FaultCommand (an injected fault in force),
                                                       Membership (agents down / back)
    swarm/<run>/world/faults      world -> recorder    FaultEvent (a fault starts or heals)
    swarm/<run>/control/faults    swarm fault -> world FaultCommand (a fault for a running swarm);
                                                       the world re-publishes it on world/ctl
    swarm/<run>/recorder/progress recorder -> world  Recorded (every tick up to k is on disk)
    swarm/<run>/alive/world       liveliness token of the world
    swarm/<run>/alive/agent/<i>/<session>
                                  liveliness token of agent i (declared after its subscriptions),
                                  on a key of its session's own
    swarm/<run>/alive/recorder    liveliness token of the recorder (it subscribes to every key
                                  above)

An agent subscribes only to ``world/obs/<i>``, ``world/ctl`` and ``agent/<j>/nbr`` of its
direct neighbours j. Every lockstep publisher is RELIABLE with congestion control BLOCK:
lockstep traffic is never dropped (Zenoh's default, DROP, drops under load).

Tick semantics: see ``node.py``. One tick costs N observations, sum_i |N_i| neighbour
deliveries and N inputs.

Encoding (``codec.py``): little-endian, a 12-byte header (magic ``SW``, version, type,
sender, tick) then the body; vectors are float64. Every length read from the wire is capped.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from ..errors import ProtocolError
from .codec import HEADER, MAGIC, MAX_TEXT, VERSION, Reader, Writer, finite
from .keys import Keys  # noqa: F401 - protocol.Keys: the keys of the table above

WORLD = 0  # sender id of the world
RECORDER = -1  # sender id of the recorder

(OBSERVATION, NEIGHBOUR, CONTROL, STOP, REPORT, FAULT, COMMAND, MEMBERSHIP,
 RECORDED, WAITING, OUT) = 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11


# --- messages --------------------------------------------------------------------------

class _FromWorld:
    """A message only the world sends: its sender is WORLD, and ``encode`` writes the
    header, then the body (``_body``)."""

    if TYPE_CHECKING:  # what the messages that mix it in provide
        KIND: ClassVar[int]
        tick: int

        def _body(self, w: Writer) -> None: ...

    @property
    def sender(self) -> int:
        return WORLD

    def encode(self) -> bytes:
        w = Writer()
        w.header(self.KIND, WORLD, self.tick)
        self._body(w)
        return w.bytes()


@dataclass(frozen=True)
class Observation(_FromWorld):
    """What the world tells agent ``agent`` at tick ``tick``: its state and sensed neighbours."""

    agent: int
    tick: int
    t: float
    own: np.ndarray
    sensed: dict  # neighbour id -> x_j(k)
    KIND = OBSERVATION

    def _body(self, w: Writer) -> None:
        if not math.isfinite(self.t):
            raise ValueError(f"observation time must be finite, got {self.t}")
        w.pack("<id", self.agent, self.t)
        w.vec(self.own)
        w.vec_map(self.sensed)

    @classmethod
    def _decode(cls, r: Reader, sender: int, tick: int):
        agent, t = r.unpack("<id")
        return cls(agent, tick, finite("t", t), r.vec(), r.vec_map())


@dataclass(frozen=True)
class NeighbourMessage:
    """Tick-k message from ``sender`` to each of its neighbours."""

    sender: int
    tick: int
    estimates: dict   # target id -> x_hat^sender_target(k)
    relayed: dict     # sensed neighbour id -> x_j(k) (empty without relay)
    terms: dict       # cluster mate id -> term of eq. (34) for that mate's input
    KIND = NEIGHBOUR

    def encode(self) -> bytes:
        w = Writer()
        w.header(self.KIND, self.sender, self.tick)
        w.vec_map(self.estimates)
        w.vec_map(self.relayed)
        w.vec_map(self.terms)
        return w.bytes()

    @classmethod
    def _decode(cls, r: Reader, sender: int, tick: int):
        return cls(sender, tick, r.vec_map(), r.vec_map(), r.vec_map())


@dataclass(frozen=True)
class Hold:
    """What the robot needs to re-evaluate its law between t_k and t_{k+1} (onboard hold).

    ``own_start``/``own_end``: its own task's estimates at ticks k and k+1 (ramped);
    ``mate_estimates``: (mate, target) -> the mate's tick-k estimate its task reads;
    ``sampled``: true states its laws read but it does not sense, as relayed at tick k.
    """

    own_start: dict
    own_end: dict
    mate_estimates: dict
    sampled: dict


@dataclass(frozen=True)
class Diagnostics:
    """What an agent computed at tick k, for the run's record (not used by any law)."""

    estimates: dict   # target -> x_hat(k)
    xi: dict          # target -> xi(k), from eq. (10)
    rho_bar: float = math.nan
    Gamma_bar: float = math.nan
    e_task: float = math.nan
    ages: dict = field(default_factory=dict)  # neighbour -> age in ticks of what was used


@dataclass(frozen=True)
class ControlMessage:
    """Tick-k input of ``sender`` for the world: u_i(k), its hold and diagnostics."""

    sender: int
    tick: int
    u: np.ndarray
    hold: Hold
    diagnostics: Diagnostics | None = None
    KIND = CONTROL

    def encode(self) -> bytes:
        w = Writer()
        w.header(self.KIND, self.sender, self.tick)
        w.vec(self.u)
        w.vec_map(self.hold.own_start)
        w.vec_map(self.hold.own_end)
        w.pair_map(self.hold.mate_estimates)
        w.vec_map(self.hold.sampled)
        d = self.diagnostics or Diagnostics({}, {})
        w.vec_map(d.estimates)
        w.vec_map(d.xi)
        w.pack("<ddd", *(math.nan if v is None else v for v in (d.rho_bar, d.Gamma_bar,
                                                                 d.e_task)))
        w.count(d.ages)
        w.pack(f"<{2 * len(d.ages)}i", *(x for key in sorted(d.ages) for x in (key, d.ages[key])))
        return w.bytes()

    @classmethod
    def _decode(cls, r: Reader, sender: int, tick: int):
        u = r.vec()
        hold = Hold(r.vec_map(), r.vec_map(), r.pair_map(), r.vec_map())
        estimates, xi = r.vec_map(), r.vec_map()
        rho_bar, Gamma_bar, e_task = r.unpack("<ddd")
        n = r.count()
        flat = r.unpack(f"<{2 * n}i")  # neighbour, age; ...
        ages = dict(zip(flat[::2], flat[1::2]))
        if len(ages) != n:
            seen: dict = {}
            for key in flat[::2]:
                r._put(seen, key, 0)  # names the repeated key
        return cls(sender, tick, u, hold,
                   Diagnostics(estimates, xi, rho_bar, Gamma_bar, e_task, ages))


@dataclass(frozen=True)
class Stop(_FromWorld):
    """The world ends the run: ``reason`` is "horizon" or what went wrong."""

    tick: int
    reason: str
    ok: bool
    KIND = STOP

    def _body(self, w: Writer) -> None:
        w.pack("<B", 1 if self.ok else 0)
        w.text(self.reason)

    @classmethod
    def _decode(cls, r: Reader, sender: int, tick: int):
        (ok,) = r.unpack("<B")
        if ok not in (0, 1):
            raise ProtocolError(f"stop flag must be 0 or 1, got {ok}")
        return cls(tick, r.text(), bool(ok))


@dataclass(frozen=True)
class AgentReport:
    """An agent's last word: who it heard from, and what it rejected."""

    sender: int
    tick: int
    received: dict = field(default_factory=dict)  # sender id -> messages received
    rejected: int = 0                             # undecodable or foreign messages dropped
    timing: dict = field(default_factory=dict)    # phase -> seconds spent in it
    KIND = REPORT
    # Wall seconds per phase of the lockstep loop, then CPU seconds over it: the whole
    # process's, its main thread's (the rest is Zenoh's threads and its callbacks), and of
    # the main thread's, the laws' (AgentLaws.publish and .update; the rest is waking,
    # decoding, encoding and putting).
    PHASES = ("wait_world", "wait_neighbours", "compute", "cpu_process", "cpu_main_thread",
              "cpu_laws")

    def encode(self) -> bytes:
        w = Writer()
        w.header(self.KIND, self.sender, self.tick)
        w.count_map(self.received)
        w.pack("<Q", self.rejected)
        w.pack(f"<{len(self.PHASES)}d", *(float(self.timing.get(p, 0.0)) for p in self.PHASES))
        return w.bytes()

    @classmethod
    def _decode(cls, r: Reader, sender: int, tick: int):
        received = r.count_map()
        (rejected,) = r.unpack("<Q")
        timing = dict(zip(cls.PHASES, r.unpack(f"<{len(cls.PHASES)}d")))
        return cls(sender, tick, received, rejected, timing)


@dataclass(frozen=True)
class Waiting:
    """An agent has waited long for some neighbours' tick messages (on its control key).

    It is reachable (this came through) and blocked by them: when the world's deadline
    falls, it loses the agents it has not heard from and not this one, which the
    ``Membership`` that follows releases (it holds their last messages).
    """

    sender: int
    tick: int
    on: dict = field(default_factory=dict)  # neighbour id -> milliseconds waited for it
    KIND = WAITING

    def encode(self) -> bytes:
        w = Writer()
        w.header(self.KIND, self.sender, self.tick)
        w.count_map(self.on)
        return w.bytes()

    @classmethod
    def _decode(cls, r: Reader, sender: int, tick: int):
        return cls(sender, tick, r.count_map())


@dataclass(frozen=True)
class StayingOut:
    """An agent that cannot rejoin soundly at ``tick`` (Assumption 10 cannot be restored
    from what its neighbours sent) stays out of the loop, and says why (on its control
    key): the world stops waiting for it at once rather than at its deadline."""

    sender: int
    tick: int
    why: str = ""
    KIND = OUT

    def encode(self) -> bytes:
        w = Writer()
        w.header(self.KIND, self.sender, self.tick)
        w.text(self.why[:MAX_TEXT // 4])
        return w.bytes()

    @classmethod
    def _decode(cls, r: Reader, sender: int, tick: int):
        return cls(sender, tick, r.text())


class _WorldText(_FromWorld):
    """A message from the world whose body is its text fields, in order."""

    if TYPE_CHECKING:  # its subclasses are dataclasses
        __dataclass_fields__: ClassVar[dict[str, Any]]

    def _body(self, w: Writer) -> None:
        for f in fields(self)[1:]:
            w.text(getattr(self, f.name))


@dataclass(frozen=True)
class FaultEvent(_WorldText):
    """The world marks a fault's start or heal at tick ``tick``, beside the traffic."""

    tick: int
    phase: str        # "start" or "heal"
    description: str
    record: str = "{}"  # the fault as JSON (faults.fault_to_json): what the launcher applies
    KIND = FAULT

    @classmethod
    def _decode(cls, r: Reader, sender: int, tick: int):
        phase = r.text()
        if phase not in ("start", "heal"):
            raise ProtocolError(f"fault phase must be 'start' or 'heal', got {phase!r}")
        return cls(tick, phase, r.text(), r.text())


@dataclass(frozen=True)
class FaultCommand(_WorldText):
    """A fault record sent to a running swarm (``swarm fault``), as JSON of faults.Fault.

    The operator sends it with ``tick`` 0 on the control key; the world answers by
    re-publishing it on ``world/ctl`` with the tick it takes effect, and with its start
    set to that tick, so that every agent applies it from the same tick.
    """

    tick: int
    record: str
    KIND = COMMAND

    @classmethod
    def _decode(cls, r: Reader, sender: int, tick: int):
        return cls(tick, r.text())


@dataclass(frozen=True)
class Membership(_FromWorld):
    """The world's view of who is in the run, sent on ``world/ctl`` when it changes.

    ``down`` maps each agent the world no longer waits for to the tick it went down;
    its neighbours stop waiting for it too and hold its last message. ``back`` maps
    each agent coming back to the tick from which everyone waits for it again.
    ``reason`` says what changed last ("agent 7 lost at tick 150: liveliness lost", ...).
    The world repeats it every tick while someone is coming back.
    """

    tick: int
    down: dict
    back: dict
    reason: str
    KIND = MEMBERSHIP

    def _body(self, w: Writer) -> None:
        w.count_map(self.down)
        w.count_map(self.back)
        w.text(self.reason)

    @classmethod
    def _decode(cls, r: Reader, sender: int, tick: int):
        return cls(tick, r.count_map(), r.count_map(), r.text())


@dataclass(frozen=True)
class Recorded:
    """The recorder has written (and flushed) every tick up to ``tick``.

    The world reads it to stay at most ``runtime.world.RECORDER_WINDOW`` ticks ahead of the
    recording, so that a recorder that crashes loses at most that many ticks.
    """

    tick: int
    KIND = RECORDED

    @property
    def sender(self) -> int:
        return RECORDER

    def encode(self) -> bytes:
        w = Writer()
        w.header(self.KIND, RECORDER, self.tick)
        return w.bytes()

    @classmethod
    def _decode(cls, r: Reader, sender: int, tick: int):
        if sender != RECORDER:
            raise ProtocolError(f"Recorded must come from the recorder, header says {sender}")
        return cls(tick)


MESSAGE_TYPES = (Observation, NeighbourMessage, ControlMessage, Stop, AgentReport, FaultEvent,
                 FaultCommand, Membership, Recorded, Waiting, StayingOut)
_KINDS = {c.KIND: c for c in MESSAGE_TYPES}


def decode(data: bytes):
    """Decode any message of this protocol; raise ProtocolError on anything else."""
    r = Reader(bytes(data))
    magic, version, kind, sender, tick = r.unpack(HEADER.format)
    if magic != MAGIC:
        raise ProtocolError(f"not a swarm message (magic {bytes(magic)!r})")
    if version != VERSION:
        raise ProtocolError(f"protocol version {version}, this build speaks {VERSION}")
    cls = _KINDS.get(kind)
    if cls is None:
        raise ProtocolError(f"unknown message type {kind}")
    message = cls._decode(r, sender, tick)
    r.end()
    if issubclass(cls, _FromWorld) and sender != WORLD:
        raise ProtocolError(f"{cls.__name__} must come from the world, header says {sender}")
    return message
