"""Shared test helpers (imported by the test modules; pytest puts tests/ on sys.path)."""

from __future__ import annotations

import subprocess
import sys
from contextlib import contextmanager
from pathlib import Path

from types import SimpleNamespace

import networkx as nx
import numpy as np
import pytest
from hypothesis import HealthCheck, settings
from hypothesis import strategies as st

from swarm_runtime import protocol
from swarm_runtime.stl import LinearPredicate, NormPredicate, Not

ROOT = Path(__file__).resolve().parents[1]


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
def running_swarm(scenario, out, *flags, until_tick: int):
    """``swarm up SCENARIO --out OUT FLAGS`` as a subprocess, handed over once the world
    reports tick ``until_tick``; killed on the way out if it is still running."""
    proc = subprocess.Popen([sys.executable, "-m", "swarm_runtime.cli", "up", str(scenario),
                             "--out", str(out), *flags], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, cwd=ROOT)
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


def rogue_payloads(run: str) -> list[tuple[str, bytes]]:
    """Malformed and foreign messages, each on a key someone of the run hears."""
    keys = protocol.Keys(run)
    rng = np.random.default_rng(7)
    valid = protocol.NeighbourMessage(5, 3, {1: np.zeros(3)}, {}, {}).encode()
    payloads = [bytes(rng.integers(0, 256, size=int(n), dtype=np.uint8))
                for n in rng.integers(0, 200, size=10)]
    payloads += [valid[:n] for n in (0, 5, len(valid) // 2, len(valid) - 1)]  # truncated
    payloads += [valid[:2] + bytes([protocol.VERSION + 1]) + valid[3:]]          # a future version
    payloads += [protocol.Stop(3, "not from the world", False).encode()[:3] + b"\x07"]
    out = []
    for p in payloads:
        out += [(keys.neighbour(5), p), (keys.observation(2), p), (keys.control(4), p)]
    # Well formed, but claiming the wrong sender for the key it is on.
    out.append((keys.neighbour(5), protocol.NeighbourMessage(3, 3, {}, {}, {}).encode()))
    out.append((keys.control(4), protocol.ControlMessage(
        9, 3, np.zeros(3), protocol.Hold({}, {}, {}, {})).encode()))
    return out


class FakeSession:
    """Enough of a zenoh session to build a process without a network; it keeps every
    key expression declared on it, by kind."""

    def __init__(self):
        self.declared = {"subscriber": [], "publisher": [], "token": [], "watch": []}

    def declare_subscriber(self, key, callback):
        self.declared["subscriber"].append(key)
        return key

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


# --- stl: what several of the test_stl*.py modules share -----------------------------

FAST = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])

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
