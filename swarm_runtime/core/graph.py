"""Graph analysis of the paper: k-hop sets, k-hop induced graphs, M_i^kc, clusters.

Pure functions over networkx graphs; nothing here knows about dynamics or time.

Notation (paper, Sec. "Decentralized State Observer"):

- ``khop_neighbours(G, i, k)`` is N_i^{k-hop} = {j : 2 <= D_ij <= k}.
- The agents that *estimate* agent i are exactly its k-hop neighbours (D is
  symmetric), so the observer of the estimates of x_i is indexed by
  ``estimators(G, i, k, relay)`` and M_i^kc has one row per estimator.
- ``relay=True`` is the Assumption-3 mode: every agent senses its direct
  neighbours and relays their true states. ``relay=False`` is Remark 3: no
  relay, the estimator set is extended with N_i^C and h = 1 for those.
"""

from __future__ import annotations

from dataclasses import dataclass

import networkx as nx
import numpy as np

from .errors import ScenarioError


def communication_graph(agent_ids, edges) -> nx.Graph:
    """Undirected G_C over ``agent_ids`` with ``edges`` (pairs of ids)."""
    graph = nx.Graph()
    graph.add_nodes_from(agent_ids)
    graph.add_edges_from(edges)
    return graph


def khop_neighbours(graph: nx.Graph, i: int, k: int) -> frozenset[int]:
    """N_i^{k-hop}: agents at graph distance 2..k from ``i``.

    By shortest-path distance D_ij, as Lemma 3's proof and Remark 3 use it, not "some
    path of length 2..k" (which, with triangles, would put direct neighbours in too).
    It gives back every 3-hop set the paper publishes for its case study.

    Examples
    --------
    The graph of the paper's Example 1 (agent 1 talks to 2; 2 to 3 and 4; 3 to 5; 4 to
    6): N_1^{3-hop} = {3, 4, 5, 6}.

    >>> g = communication_graph(range(1, 7), [(1, 2), (2, 3), (2, 4), (3, 5), (4, 6)])
    >>> sorted(khop_neighbours(g, 1, 3))
    [3, 4, 5, 6]
    """
    dist = nx.single_source_shortest_path_length(graph, i, cutoff=k)
    return frozenset(j for j, d in dist.items() if 2 <= d <= k)


def estimators(graph: nx.Graph, i: int, k: int, relay: bool = True) -> tuple[int, ...]:
    """Sorted agents that estimate x_i: N_i^{k-hop}, plus N_i^C without relay (Remark 3)."""
    group = set(khop_neighbours(graph, i, k))
    if not relay:
        group |= set(graph.neighbors(i))
    return tuple(sorted(group))


def estimated_by(graph: nx.Graph, j: int, k: int, relay: bool = True) -> tuple[int, ...]:
    """Sorted agents whose state agent ``j`` estimates (the same sets, by symmetry of D)."""
    return estimators(graph, j, k, relay)


@dataclass(frozen=True)
class KhopMatrices:
    """L_i^kc, H_i^kc and M_i^kc = L + H of eq. (9) for target agent ``target``.

    Rows and columns follow ``order`` (the estimators of ``target``).
    """

    target: int
    order: tuple[int, ...]
    L: np.ndarray
    H: np.ndarray

    @property
    def M(self) -> np.ndarray:
        return self.L + self.H

    @property
    def M_inv(self) -> np.ndarray:
        return np.linalg.inv(self.M)

    def min_eigenvalue(self) -> float:
        """lambda_min(M_i); Lemma 5 says it is positive."""
        if not self.order:
            return float("inf")
        return float(np.linalg.eigvalsh(self.M)[0])


def khop_matrices(graph: nx.Graph, i: int, k: int, relay: bool = True) -> KhopMatrices:
    """Build L_i^kc (Laplacian of the induced graph) and H_i^kc for target ``i``.

    With relay, H_jj = |N_j^C cap N_i^C| (the neighbours of j that sense x_i);
    without relay (Remark 3), H_jj = 1 when j is a direct neighbour of i.

    Examples
    --------
    Example 1 of the paper: in the order (3, 4, 5, 6) the induced edges are (3, 5) and
    (4, 6), and L, H and M are the paper's I_2 blocks (here one component per agent).

    >>> g = communication_graph(range(1, 7), [(1, 2), (2, 3), (2, 4), (3, 5), (4, 6)])
    >>> m = khop_matrices(g, 1, 3)
    >>> m.order
    (3, 4, 5, 6)
    >>> m.L.astype(int).tolist()
    [[1, 0, -1, 0], [0, 1, 0, -1], [-1, 0, 1, 0], [0, -1, 0, 1]]
    >>> np.diag(m.H).astype(int).tolist()
    [1, 1, 0, 0]
    >>> m.M.astype(int).tolist()
    [[2, 0, -1, 0], [0, 2, 0, -1], [-1, 0, 1, 0], [0, -1, 0, 1]]
    >>> round(m.min_eigenvalue(), 6) == round((3 - 5 ** 0.5) / 2, 6)  # Lemma 5: > 0
    True
    """
    order = estimators(graph, i, k, relay)
    induced = graph.subgraph(order)
    if order:
        L = nx.laplacian_matrix(induced, nodelist=list(order)).toarray().astype(float)
    else:
        L = np.zeros((0, 0))
    neighbours_i = set(graph.neighbors(i))
    h: list[float]
    if relay:
        h = [len(set(graph.neighbors(j)) & neighbours_i) for j in order]
    else:
        h = [1.0 if j in neighbours_i else 0.0 for j in order]
    return KhopMatrices(target=i, order=order, L=L, H=np.diag(np.asarray(h, dtype=float)))


def disagreement_sources(graph: nx.Graph, target: int, estimator: int, k: int,
                         relay: bool = True) -> tuple[tuple[int, ...], int]:
    """Who feeds the disagreement xi_target^estimator of eq. (10).

    Returns ``(peers, h)``: the neighbours of ``estimator`` that also estimate
    ``target`` (their estimates enter the sum), and the weight h of the true
    state x_target (relayed by the common neighbours, or heard directly in
    Remark 3's mode).
    """
    group = set(estimators(graph, target, k, relay))
    neighbours_j = set(graph.neighbors(estimator))
    peers = tuple(sorted(neighbours_j & group))
    if relay:
        h = len(neighbours_j & set(graph.neighbors(target)))
    else:
        h = 1 if target in neighbours_j else 0
    return peers, h


# --- Task graph, clusters, cluster-induced graph (Sec. "Cluster-induced graph") ---

def task_graph(agent_ids, task_edges) -> nx.DiGraph:
    """G_T: edge (i, j) when the robustness of phi_i depends on x_j, j != i."""
    graph = nx.DiGraph()
    graph.add_nodes_from(agent_ids)
    graph.add_edges_from((i, j) for i, j in task_edges if i != j)
    return graph


def ct_graph(comm: nx.Graph, tasks: nx.DiGraph) -> nx.Graph:
    """G_CT = G_C cap G_T (Definition 2), as an undirected graph over all agents."""
    graph = nx.Graph()
    graph.add_nodes_from(comm.nodes)
    graph.add_edges_from((i, j) for i, j in tasks.edges if comm.has_edge(i, j))
    return graph


def clusters(comm: nx.Graph, tasks: nx.DiGraph) -> list[tuple[int, ...]]:
    """Connected components of G_CT, each sorted, ordered by smallest member."""
    parts = [tuple(sorted(c)) for c in nx.connected_components(ct_graph(comm, tasks))]
    return sorted(parts, key=lambda c: c[0])


def cluster_graph(cluster_list, tasks: nx.DiGraph) -> nx.DiGraph:
    """G' (Definition 3): an edge between cluster indices when a task crosses them."""
    where = {a: n for n, members in enumerate(cluster_list) for a in members}
    graph = nx.DiGraph()
    graph.add_nodes_from(range(len(cluster_list)))
    for i, j in tasks.edges:
        if where[i] != where[j]:
            graph.add_edge(where[i], where[j])
    return graph


def leaf_clusters(cgraph: nx.DiGraph) -> list[int]:
    """Clusters with no outgoing edge in G'."""
    return sorted(n for n in cgraph.nodes if cgraph.out_degree(n) == 0)


def root_clusters(cgraph: nx.DiGraph) -> list[int]:
    """Clusters with no incoming edge in G'."""
    return sorted(n for n in cgraph.nodes if cgraph.in_degree(n) == 0)


def estimated_task_pairs(comm: nx.Graph, tasks: nx.DiGraph) -> list[tuple[int, int]]:
    """Pairs (i, j) with j in N_i^T minus the extended neighbourhood of i: what i must estimate."""
    return sorted((i, j) for i, j in tasks.edges if not comm.has_edge(i, j))


def minimal_k(comm: nx.Graph, tasks: nx.DiGraph) -> int:
    """Smallest k allowed by Corollary 1: max D_ij over the estimated task pairs.

    Returns 2 when no task needs an estimate (the smallest k with a k-hop set).
    """
    distances = [nx.shortest_path_length(comm, i, j) for i, j in estimated_task_pairs(comm, tasks)]
    return max([2, *distances])


def check_assumptions(comm: nx.Graph, tasks: nx.DiGraph) -> None:
    """Raise ScenarioError naming the agents when Assumptions 2, 4 or 6 fail."""
    if comm.number_of_nodes() and not nx.is_connected(comm):
        parts = sorted((sorted(c) for c in nx.connected_components(comm)), key=lambda c: c[0])
        raise ScenarioError(
            f"communication graph is disconnected (Assumption 2): components {parts}",
            "graph.edges")
    if not nx.is_directed_acyclic_graph(tasks):
        cycle = [u for u, _ in nx.find_cycle(tasks)]
        raise ScenarioError(
            f"task graph has a cycle {' -> '.join(map(str, cycle + cycle[:1]))} (Assumption 4)",
            "tasks")
    for members in clusters(comm, tasks):
        inside = set(members)
        for i in members:
            for j in tasks.successors(i):
                if j in inside and not comm.has_edge(i, j):
                    raise ScenarioError(
                        f"task of agent {i} depends on agent {j} in the same cluster "
                        f"{sorted(inside)} but they share no link (Assumption 6)", "tasks")
