"""Shared test helpers (imported by the test modules; pytest puts tests/ on sys.path)."""

from __future__ import annotations

import subprocess
import sys
from contextlib import contextmanager
from pathlib import Path

import networkx as nx
import numpy as np
import pytest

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
