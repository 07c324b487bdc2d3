"""Faults as data: records, pure target choice, and a deterministic link schedule.

A fault is a record (kind, target, start, duration) with a heal at start + duration.
Link faults act in our own link layer, on the receiving side, deterministically under
the seed: the receiver decides, per neighbour message of tick k, whether it is
delivered and how late (``LinkSchedule.delivery``). The in-process reference and the
agent processes consult the same schedule, so a faulted distributed run still equals
the faulted reference tick for tick.

Kinds and their parameters (names after tc netem / Chaos Mesh NetworkChaos):

- ``drop``: link ``source -> target`` (``direction = "both"`` for both ways) delivers nothing;
- ``loss``: each message lost with probability ``loss``; with ``correlation`` > 0, a
  Gilbert-Elliott chain: a bad state entered with probability ``loss`` and left with
  probability ``1 - correlation``, which loses every message;
- ``delay``: messages arrive ``delay`` ticks late (the receiver uses tick k - delay's);
- ``partition``: ``groups`` of agents; links between groups deliver nothing.

Process faults act on an agent's OS process, so they need whoever started it (``swarm
up``; in compose, ``docker kill`` / ``docker pause`` do the same): they are timed by the
world's fault events, applied by the launcher, and are not deterministic under the seed.

- ``kill``: SIGKILL to agent ``agent``; the heal starts it again (a restarted agent);
- ``pause``: SIGSTOP to agent ``agent``; the heal sends SIGCONT.

What the receiving agent does when a message is missing or old: it holds the last
message it got from that neighbour and tracks its age (``node.py``). Holding keeps
xi a sum over the same terms as eq. (10), with a stale value in place of the missing
one; dropping the term instead would change M_i and with it every bound the design
computed from M_i^-1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .errors import ScenarioError

LINK_KINDS = ("drop", "loss", "delay", "partition")
PROCESS_KINDS = ("kill", "pause")
KINDS = LINK_KINDS + PROCESS_KINDS


@dataclass(frozen=True)
class Fault:
    """One fault record. Times in seconds; the heal is at ``start + duration``."""

    kind: str
    start: float
    duration: float
    source: int | None = None       # link faults: the sender
    target: int | None = None       # link faults: the receiver
    direction: str = "to"           # "to" (source -> target only) or "both"
    loss: float = 0.0               # loss probability (kind "loss")
    correlation: float = 0.0        # Gilbert-Elliott stickiness of the bad state
    delay: int = 0                  # ticks (kind "delay")
    groups: tuple[tuple[int, ...], ...] = ()  # kind "partition"
    agent: int | None = None        # process faults: the agent whose process it acts on

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ScenarioError(f"unknown fault kind {self.kind!r}; expected one of {list(KINDS)}",
                                "kind")
        if not (self.start >= 0 and self.duration > 0 and math.isfinite(self.duration)):
            raise ScenarioError(f"need start >= 0 and a finite duration > 0, got start="
                                f"{self.start}, duration={self.duration}", "duration")
        if self.kind in ("drop", "loss", "delay") and (self.source is None or self.target is None):
            raise ScenarioError(f"a {self.kind} fault needs source and target", "source")
        if self.direction not in ("to", "both"):
            raise ScenarioError(f"direction must be 'to' or 'both', got {self.direction!r}",
                                "direction")
        if self.kind == "loss" and not 0 <= self.loss <= 1:
            raise ScenarioError(f"loss must be in [0, 1], got {self.loss}", "loss")
        if not 0 <= self.correlation < 1:
            raise ScenarioError(f"correlation must be in [0, 1), got {self.correlation}",
                                "correlation")
        if self.kind == "delay" and self.delay < 1:
            raise ScenarioError(f"delay must be >= 1 tick, got {self.delay}", "delay")
        if self.kind == "partition" and len(self.groups) < 2:
            raise ScenarioError("a partition needs at least two groups", "groups")
        if self.kind in PROCESS_KINDS and self.agent is None:
            raise ScenarioError(f"a {self.kind} fault needs agent", "agent")

    @property
    def heal(self) -> float:
        return self.start + self.duration

    def links(self, edges) -> set[tuple[int, int]]:
        """The directed links (sender, receiver) this fault acts on."""
        if self.kind in PROCESS_KINDS:
            return set()
        if self.kind == "partition":
            where = {a: n for n, g in enumerate(self.groups) for a in g}
            out = set()
            for i, j in edges:
                if i in where and j in where and where[i] != where[j]:
                    out |= {(i, j), (j, i)}
            return out
        out = {(self.source, self.target)}
        if self.direction == "both":
            out.add((self.target, self.source))
        return out

    def describe(self) -> str:
        if self.kind == "kill":
            return (f"kill of agent {self.agent} at {self.start:g} s, restarted at "
                    f"{self.heal:g} s")
        if self.kind == "pause":
            return f"pause of agent {self.agent} from {self.start:g} s to {self.heal:g} s"
        what = {"drop": "drop", "loss": f"loss {self.loss:g}", "delay": f"delay {self.delay} ticks",
                "partition": "partition"}[self.kind]
        where = (" | ".join(",".join(map(str, g)) for g in self.groups) if self.kind == "partition"
                 else f"{self.source}{'<->' if self.direction == 'both' else '->'}{self.target}")
        return f"{what} on {where} from {self.start:g} s to {self.heal:g} s"


def fault_to_json(f: Fault) -> str:
    import dataclasses
    import json
    return json.dumps({k: v for k, v in dataclasses.asdict(f).items()})


def fault_from_json(text: str) -> Fault:
    """A Fault from its JSON; ScenarioError (a ValueError) naming what is wrong."""
    import json
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ScenarioError(f"fault record is not JSON: {exc}") from None
    if not isinstance(data, dict):
        raise ScenarioError("fault record must be an object")
    data["groups"] = tuple(tuple(g) for g in data.get("groups", ()))
    try:
        return Fault(**data)
    except TypeError as exc:
        raise ScenarioError(f"fault record: {exc}") from None


# --- the schedule ------------------------------------------------------------------------

@dataclass
class LinkSchedule:
    """Deterministic delivery decisions for every directed link and tick."""

    faults: tuple[Fault, ...]
    edges: tuple[tuple[int, int], ...]
    tick: float
    seed: int
    _links: list = field(default_factory=list, init=False)
    _chains: dict = field(default_factory=dict, init=False)

    def __post_init__(self):
        self._links = [f.links(self.edges) for f in self.faults]

    def add(self, fault: Fault) -> None:
        """A fault injected into a running swarm (its start already set to a tick)."""
        self.faults = self.faults + (fault,)
        self._links.append(fault.links(self.edges))

    def _active(self, f: Fault, k: int) -> bool:
        start = int(round(f.start / self.tick))
        stop = int(round(f.heal / self.tick))
        return start <= k < stop

    def _lost(self, n: int, f: Fault, link: tuple[int, int], k: int) -> bool:
        if f.correlation == 0:
            u = np.random.default_rng([self.seed, 4211, n, link[0], link[1], k]).random()
            return bool(u < f.loss)
        key = (n, link)
        chain = self._chains.get(key)
        if chain is None:
            start = int(round(f.start / self.tick))
            steps = int(round(f.heal / self.tick)) - start
            rng = np.random.default_rng([self.seed, 4212, n, link[0], link[1]])
            draws = rng.random(steps)
            bad, states = False, np.zeros(steps, bool)
            for m in range(steps):
                bad = draws[m] < (f.correlation if bad else f.loss)
                states[m] = bad
            chain = (start, states)
            self._chains[key] = chain
        start, states = chain
        return bool(states[k - start])

    def delivery(self, sender: int, receiver: int, k: int) -> int | None:
        """Which tick's message of ``sender`` ``receiver`` gets at tick k: k, k - delay, or None."""
        lag = 0
        for n, f in enumerate(self.faults):
            if (sender, receiver) not in self._links[n] or not self._active(f, k):
                continue
            if f.kind in ("drop", "partition"):
                return None
            if f.kind == "loss" and self._lost(n, f, (sender, receiver), k):
                return None
            if f.kind == "delay":
                lag = max(lag, f.delay)
        return k - lag if k - lag >= 0 else None

    @property
    def max_delay(self) -> int:
        return max([f.delay for f in self.faults if f.kind == "delay"] + [0])

    def events(self) -> list[tuple[int, str, Fault]]:
        """(tick, "start" | "heal", fault), in time order."""
        return sorted((e for f in self.faults for e in fault_events(f, self.tick)),
                      key=event_order)


def fault_events(f: Fault, tick: float) -> list[tuple[int, str, Fault]]:
    """A fault's start and heal as (tick, phase, fault)."""
    return [(int(round(f.start / tick)), "start", f), (int(round(f.heal / tick)), "heal", f)]


def event_order(event: tuple[int, str, Fault]):
    """Events in tick order; at one tick, heals before starts."""
    return event[0], event[1] != "heal"


def schedule_for(s) -> LinkSchedule:
    return LinkSchedule(tuple(s.faults), tuple(s.edges), s.tick, s.seed)


def process_faults(faults) -> list[Fault]:
    return [f for f in faults if f.kind in PROCESS_KINDS]


class LinkLayer:
    """The receiving side's link layer: which neighbour messages an agent gets at tick k.

    The same decisions in the reference and in every agent process (the schedule above);
    keeps the last ``max_delay`` ticks of messages for delayed links.
    """

    def __init__(self, schedule) -> None:
        self.schedule = schedule
        self.history: dict[int, dict[int, object]] = {}  # tick -> sender -> message
        self.drops = 0

    def sent(self, messages: dict, k: int) -> None:
        self.history.setdefault(k, {}).update(messages)
        for old in [t for t in self.history if t < k - self.schedule.max_delay]:
            del self.history[old]

    def inbox(self, receiver: int, neighbours, k: int) -> dict:
        out = {}
        for j in neighbours:
            tick = self.schedule.delivery(j, receiver, k)
            message = self.history.get(tick, {}).get(j) if tick is not None else None
            if message is None:
                self.drops += 1
            else:
                out[j] = message
        return out
