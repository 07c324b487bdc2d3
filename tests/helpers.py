"""Shared test helpers (imported by the test modules; pytest puts tests/ on sys.path)."""

from __future__ import annotations

import networkx as nx
import numpy as np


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
