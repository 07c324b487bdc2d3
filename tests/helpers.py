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

from swarm_runtime import protocol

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
