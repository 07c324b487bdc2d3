"""Shared test helpers (imported by the test modules; pytest puts tests/ on sys.path)."""

from __future__ import annotations

import json
import math
import struct
import subprocess
import sys
from contextlib import contextmanager
from pathlib import Path

from types import SimpleNamespace

import networkx as nx
import numpy as np
import pytest
from hypothesis import settings
from hypothesis import strategies as st

from swarm_runtime.core.wire import codec, protocol
from swarm_runtime.core.wire.protocol import (AgentReport, ControlMessage, Diagnostics,
                                              FaultCommand, FaultEvent, Hold, Membership,
                                              NeighbourMessage, Observation, Recorded,
                                              StayingOut, Stop, Waiting)
from swarm_runtime.core.stl import LinearPredicate, NormPredicate, Not

ROOT = Path(__file__).resolve().parents[1]
# The case study's scenario, for every test module: as a Path, and as a str for argv lists.
PAPER16 = ROOT / "scenarios" / "paper16.toml"
PAPER16_PATH = str(PAPER16)
# The small swarm of the reader tests (windows [1.5, 2] s): for what the case study's
# 16 robots would only make slower.
RING4_PATH = str(ROOT / "tests" / "data" / "ring4.toml")
# The golden run: ring4.toml run once as processes, with the recorder, by
# tests/data/golden/make.py; its files are committed, and read by the tests that only read a
# run (a recording made by an earlier version, not only today's round trip).
GOLDEN = ROOT / "tests" / "data" / "golden"


def as_run(path, **overrides):
    """The scenario of ``path`` (with ``overrides``, as a command's flags give them) at the
    timing its design runs (the design lowers a tick it does not certify, onto a grid that
    holds the horizon); designed once per session, in the session's design cache."""
    from swarm_runtime.core.scenarios import scenario
    from swarm_runtime.runtime import design_file
    return design_file.design_for(scenario.load(str(path), **overrides), None).scenario


@contextmanager
def tmpfs(where: Path, size: str):
    """A tmpfs of ``size`` ("64k", "700k") mounted at ``where`` (as root): a full disk of a
    real run, without filling this one; the test is skipped where it cannot be mounted."""
    import os
    where.mkdir(parents=True, exist_ok=True)
    if os.geteuid() != 0 or subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}",
                                            "tmpfs", str(where)],
                                           capture_output=True).returncode:
        pytest.skip("a tmpfs needs root and mount")
    try:
        yield where
    finally:
        subprocess.run(["umount", "-l", str(where)], check=False)


def remount_read_only(where: Path) -> None:
    subprocess.run(["mount", "-o", "remount,ro", str(where)], check=True)


def random_connected_graph(rng: np.random.Generator, n: int, extra: float) -> nx.Graph:
    """A random spanning tree on 1..n plus each other pair with probability ``extra``."""
    g = nx.Graph()
    g.add_nodes_from(range(1, n + 1))
    order = rng.permutation(np.arange(1, n + 1))
    for pos in range(1, n):
        g.add_edge(int(order[pos]), int(order[rng.integers(pos)]))
    for i in range(1, n + 1):
        for j in range(i + 1, n + 1):
            if rng.random() < extra:
                g.add_edge(i, j)
    return g


@contextmanager
def running_swarm(scenario, out, *flags, until_tick: int, pace: float = 0.5, cwd=ROOT):
    """``swarm up SCENARIO --out OUT FLAGS`` as a subprocess, handed over once the world
    reports tick ``until_tick``; killed on the way out if it is still running. With
    ``out=None`` the run writes where ``swarm up`` does by default, ``cwd``/runs/<id>.

    The run is held to at most ``pace`` times real time (``--pace``, unless FLAGS give
    their own), so what a test does after tick ``until_tick`` (a kill, a rogue session, a
    fault) lands while the run still goes, however fast the machine is.
    """
    if "--pace" not in flags:
        flags = (*flags, "--pace", str(pace))
    where = () if out is None else ("--out", str(out))
    proc = subprocess.Popen([sys.executable, "-m", "swarm_runtime.cli", "up", str(scenario),
                             *where, *flags], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, cwd=cwd)
    assert proc.stderr is not None  # stderr=PIPE
    try:
        for line in proc.stderr:
            if line.startswith("world: tick") and int(line.split()[2].split("/")[0]) >= until_tick:
                break
        else:
            pytest.fail("the run never got going")
        yield proc
    finally:
        if proc.poll() is None:
            proc.kill()


def wait_until(predicate, seconds: float = 10.0, every: float = 0.01) -> bool:
    """Whether ``predicate()`` holds within ``seconds``: returns as soon as it does (a wait
    on a condition with a deadline, where a fixed sleep would guess how long it takes)."""
    import time
    end = time.monotonic() + seconds
    while not predicate():
        if time.monotonic() >= end:
            return False
        time.sleep(every)
    return True


def rogue_payloads(run: str) -> list[tuple[str, bytes]]:
    """Malformed and foreign messages, each on a key someone of the run hears."""
    keys = protocol.Keys(run)
    rng = np.random.default_rng(7)
    valid = protocol.NeighbourMessage(5, 3, {1: np.zeros(3)}, {}, {}).encode()
    payloads = [bytes(rng.integers(0, 256, size=int(n), dtype=np.uint8))
                for n in rng.integers(0, 200, size=10)]
    payloads += [valid[:n] for n in (0, 5, len(valid) // 2, len(valid) - 1)]  # truncated
    payloads += [valid[:2] + bytes([codec.VERSION + 1]) + valid[3:]]          # a future version
    payloads += [protocol.Stop(3, "not from the world", False).encode()[:3] + b"\x07"]
    out = []
    for p in payloads:
        out += [(keys.neighbour(5), p), (keys.observation(2), p), (keys.control(4), p)]
    # Well formed, but claiming the wrong sender for the key it is on.
    out.append((keys.neighbour(5), protocol.NeighbourMessage(3, 3, {}, {}, {}).encode()))
    out.append((keys.control(4), protocol.ControlMessage(
        9, 3, np.zeros(3), protocol.Hold({}, {}, {}, {})).encode()))
    return out


def key_matches(pattern: str, key: str) -> bool:
    """Zenoh matching for the single-chunk wildcard ``*``, the only one these keys use."""
    p, k = pattern.split("/"), key.split("/")
    return len(p) == len(k) and all(a == "*" or a == b for a, b in zip(p, k))


class FakeSession:
    """Enough of a zenoh session to build a process without a network; it keeps every
    key expression declared on it, by kind."""

    def __init__(self):
        self.declared = {"subscriber": [], "publisher": [], "token": [], "watch": []}

    def zid(self) -> str:
        return "fa4e"

    def declare_subscriber(self, key, handler):
        """A subscriber whose channel (for a hot key) never holds anything."""
        self.declared["subscriber"].append(key)
        return SimpleNamespace(key=key, try_recv=lambda: None)

    def declare_publisher(self, key, **options):
        self.declared["publisher"].append(key)
        return SimpleNamespace(put=lambda payload: None)

    def liveliness(self):
        def token(key):
            self.declared["token"].append(key)
            return key

        def watch(key, callback, history=True):
            self.declared["watch"].append(key)
            return key
        return SimpleNamespace(declare_token=token, declare_subscriber=watch)


def world_up_then_stop(inbox, keys, after: float):
    """A world that is up (its token on ``inbox``) and gathers the others at its start
    barrier, then gives up after ``after`` seconds with its Stop: the started timer (cancel
    it) and the Stop."""
    import threading
    inbox.queue.put(("alive", keys.world_alive, b""))
    stop = Stop(0, "agent 9 did not declare itself", False)
    late = threading.Timer(after, inbox.queue.put, [("data", keys.world_control, stop.encode())])
    late.start()
    return late, stop


# --- stl: what several of the test_stl*.py modules share -----------------------------

FAST = settings(max_examples=60)  # the conftest's profile, with 60 examples

# The paper's case study (section "Case Study"): phi_1 .. phi_16
CASE_STUDY = {
    1: "G[4,5](|p1 - [0,2]|^2 <= 7.05 & |p1 - p2|^2 <= 26.75 & |p1 - p3|^2 <= 70.05)",
    2: "G[4,5](|p2 - p3|^2 <= 70.05 & |p2 - p5|^2 <= 70.05 & |p2 - p6|^2 <= 70.05)",
    3: "G[4,5](|p3 - [-1.175, -1.618]|^2 <= 7.05)",
    4: "G[4,5](|p4 - p3|^2 <= 26.75)",
    5: "G[4,5](|p5 - p9|^2 <= 70.04)",
    6: "G[4,5](|p6 - p10|^2 <= 70.04)",
    7: "G[4,5](|p7 - p8|^2 <= 70.04)",
    8: "G[4,5](|p8 - p6|^2 <= 70.04)",
    9: "G[4,5](|p9 - p10|^2 <= 70.04)",
    10: "G[4,5](|p10 - p11|^2 <= 70.04 & |p10 - p14|^2 <= 70.04)",
    11: "G[4,5](|p11 - p13|^2 <= 70.04)",
    12: "G[4,5](|p12 - p11|^2 <= 70.04 & |p12 - p13|^2 <= 70.04)",
    13: "G[4,5](|p13 - p16|^2 <= 70.04)",
    14: "G[4,5](|p14 - p15|^2 <= 70.04)",
    15: "G[4,5](|p15 - p16|^2 <= 70.04)",
    16: "G[4,5](|p16 - [-1.175, -1.618]|^2 <= 7.05)",
}

# Local predicates (on heterogeneous states) for the gradient and trace tests.
STATE_SIZES = {1: 2, 2: 3, 3: 3}  # heterogeneous: a 2-D point robot and two omni-robots
small = st.floats(min_value=-3.0, max_value=3.0)


@st.composite
def local_predicates(draw):
    kind = draw(st.sampled_from(["point", "pair", "pair-offset", "linear"]))
    if kind == "linear":
        terms = draw(
            st.lists(
                st.sampled_from([(a, k) for a, n in STATE_SIZES.items() for k in range(n)]).flatmap(
                    lambda key: small.map(lambda c: (key[0], key[1], c))
                ),
                min_size=1,
                max_size=4,
            )
        )
        pred = LinearPredicate(tuple(terms), draw(small))
    elif kind == "point":
        pred = NormPredicate(
            (draw(st.sampled_from(list(STATE_SIZES))),),
            (draw(small), draw(small)),
            draw(st.floats(min_value=0.0, max_value=10.0)),
            draw(st.booleans()),
        )
    else:
        agents = tuple(draw(st.permutations(list(STATE_SIZES)))[:2])
        offset = (draw(small), draw(small)) if kind == "pair-offset" else (0.0, 0.0)
        pred = NormPredicate(agents, offset, draw(st.floats(0.0, 10.0)), draw(st.booleans()))
    return Not(pred) if draw(st.booleans()) else pred


# --- protocol: what several of the test_protocol*.py modules share ------------------

INT32_MIN, INT32_MAX = -2**31, 2**31 - 1
UINT32_MAX = 2**32 - 1
UINT64_MAX = 2**64 - 1


def bits_of(x: float) -> int:
    return struct.unpack("<Q", struct.pack("<d", x))[0]


def float_of(bits: int) -> float:
    return struct.unpack("<d", struct.pack("<Q", bits))[0]


# --- strategies --------------------------------------------------------------------

SPECIAL_BITS = [
    bits_of(0.0), bits_of(-0.0), bits_of(math.inf), bits_of(-math.inf),
    0x7FF8000000000000,        # the quiet NaN
    0xFFF8000000000000,        # negative quiet NaN
    0x7FF8000000000123,        # quiet NaN with a payload
    0x7FF0000000000001,        # signalling NaN
    0x0000000000000001,        # smallest subnormal
    0x800FFFFFFFFFFFFF,        # largest negative subnormal
    bits_of(2.2250738585072014e-308),  # smallest normal
    bits_of(1.7976931348623157e308),
]
float_bits = st.one_of(
    st.sampled_from(SPECIAL_BITS),
    st.integers(0, UINT64_MAX),
    st.floats(width=64).map(bits_of),
)
# Arrays are built from raw bits so that NaN payloads are exactly what we chose.
vectors = st.lists(float_bits, max_size=8).map(
    lambda bits: np.array(bits, dtype=np.uint64).view(np.float64))
scalars = float_bits.map(float_of)
finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
ids = st.integers(INT32_MIN, INT32_MAX)
ticks = st.integers(0, UINT32_MAX)
u64 = st.integers(0, UINT64_MAX)
vec_maps = st.dictionaries(ids, vectors, max_size=6)
pair_maps = st.dictionaries(st.tuples(ids, ids), vectors, max_size=6)
# Unicode text (hypothesis never draws lone surrogates, which UTF-8 cannot carry);
# 64 code points are at most 256 bytes, well under MAX_TEXT.
reasons = st.text(max_size=64)

observations = st.builds(Observation, agent=ids, tick=ticks, t=finite, own=vectors,
                         sensed=vec_maps)
neighbour_messages = st.builds(NeighbourMessage, sender=ids, tick=ticks, estimates=vec_maps,
                               relayed=vec_maps, terms=vec_maps)
holds = st.builds(Hold, own_start=vec_maps, own_end=vec_maps, mate_estimates=pair_maps,
                  sampled=vec_maps)
diagnostics = st.builds(Diagnostics, estimates=vec_maps, xi=vec_maps, rho_bar=scalars,
                        Gamma_bar=scalars, e_task=scalars,
                        ages=st.dictionaries(ids, st.integers(-2**31, 2**31 - 1), max_size=4))
control_messages = st.builds(ControlMessage, sender=ids, tick=ticks, u=vectors, hold=holds,
                             diagnostics=diagnostics)
stops = st.builds(Stop, tick=ticks, reason=reasons, ok=st.booleans())
reports = st.builds(AgentReport, sender=ids, tick=ticks,
                    received=st.dictionaries(ids, u64, max_size=6), rejected=u64,
                    timing=st.fixed_dictionaries({p: scalars for p in AgentReport.PHASES}))

STRATEGIES = {
    "Observation": observations,
    "NeighbourMessage": neighbour_messages,
    "ControlMessage": control_messages,
    "Stop": stops,
    "AgentReport": reports,
    "FaultEvent": st.builds(FaultEvent, tick=ticks, phase=st.sampled_from(["start", "heal"]),
                            description=reasons, record=reasons),
    "Membership": st.builds(Membership, tick=ticks,
                            down=st.dictionaries(ids, st.integers(0, 2**64 - 1), max_size=16),
                            back=st.dictionaries(ids, st.integers(0, 2**64 - 1), max_size=16),
                            reason=reasons),
    "FaultCommand": st.builds(FaultCommand, tick=ticks, record=reasons),
    "Waiting": st.builds(Waiting, sender=ids, tick=ticks,
                         on=st.dictionaries(ids, u64, max_size=8)),
    "StayingOut": st.builds(StayingOut, sender=ids, tick=ticks, why=reasons),
}
any_message = st.one_of(*STRATEGIES.values())
KNOWN_TYPES = (Observation, NeighbourMessage, ControlMessage, Stop, AgentReport, FaultEvent,
               FaultCommand, Membership, Recorded, Waiting, StayingOut)


def vec(*values) -> np.ndarray:
    return np.array(values, dtype=np.float64)


# One hand-written message of each type, small enough to flip every bit of.
EXAMPLES = {
    "Observation": Observation(3, 17, 0.25, vec(1.0, -0.0), {2: vec(0.5, 1.5), 7: vec()}),
    "NeighbourMessage": NeighbourMessage(
        -5, 4_000_000_000, {1: vec(1.0), 9: vec(math.nan, math.inf)}, {2: vec(2.0)},
        {4: vec(-1.0, 5e-324)}),
    "ControlMessage": ControlMessage(
        2, 9, vec(0.1, -0.2),
        Hold({1: vec(1.0)}, {1: vec(2.0)}, {(3, 1): vec(0.5), (2, 1): vec()}, {6: vec(3.0)}),
        Diagnostics({1: vec(1.1)}, {1: vec(-0.3)}, 0.5, 1.25, -2.0, {3: 0, 4: -1})),
    "Stop": Stop(120, "horizon — done ✓", True),
    "AgentReport": AgentReport(8, 120, {0: 121, 3: 120}, 2,
                               {"wait_world": 0.5, "wait_neighbours": 0.25, "compute": 1e-3,
                                "cpu_process": 2.5, "cpu_main_thread": 1.5, "cpu_laws": 0.75}),
    "FaultEvent": FaultEvent(250, "start", "drop on 5<->9 from 2.5 s to 3.5 s", '{"kind": "drop"}'),
    "Membership": Membership(230, {7: 229}, {12: 232}, "agent 12 rejoins at tick 232"),
    "FaultCommand": FaultCommand(62, '{"kind": "drop", "source": 5, "target": 9}'),
    "Recorded": Recorded(415),
    "Waiting": Waiting(9, 118, {5: 250, 12: 250}),
    "StayingOut": StayingOut(10, 356, "cannot rejoin soundly at tick 356: no neighbour ..."),
}
EXAMPLE_IDS = list(EXAMPLES)


def strict_json(text: str):
    """json.loads that refuses NaN and Infinity, as RFC 8259 and most parsers do."""
    def refuse(constant):
        raise ValueError(f"not JSON: {constant}")
    return json.loads(text, parse_constant=refuse)
