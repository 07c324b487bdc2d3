"""Tests of core.graph: k-hop sets, M_i^kc, clusters and the paper's assumptions.

Known answers come from the paper (Example 1, the Case Study's published 3-hop sets,
clusters and cluster edges) and from the case-study notes that complete it; the lemmas (Lemma 3,
Lemma 5, eq. (11), Corollary 1) are checked as hypothesis properties on random connected
graphs, in both the relay mode (Assumption 3) and Remark 3's extended-neighbourhood mode.
"""

from __future__ import annotations

import json
import math
import re

import networkx as nx
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from helpers import FAST  # noqa: E402 - tests/ is on sys.path

from swarm_runtime.core import graph as graphs
from swarm_runtime.core.scenarios import scenario
from swarm_runtime.cli.report import graph_report
from swarm_runtime.core.errors import ScenarioError

from helpers import PAPER16  # noqa: E402 - the shared path


# --------------------------------------------------------------------------------------
# The paper's Case Study, copied from its text
# --------------------------------------------------------------------------------------

# N_i^{3-hop}, as printed in the Case Study section.
PAPER_KHOP3 = {
    1: {4, 5, 6, 9},
    2: {4, 5, 6, 9},
    3: {6, 7, 9, 10, 12},
    4: {1, 2, 5, 6, 9},
    5: {1, 2, 4, 7, 8, 10, 11, 12, 13},
    6: {1, 2, 3, 4, 8, 10, 11, 12, 13},
    7: {3, 5, 9, 10, 12},
    8: {5, 6, 9},
    9: {1, 2, 3, 4, 7, 8, 11, 13, 14},
    10: {3, 5, 6, 7, 12, 13, 14},
    11: {5, 6, 9, 14, 15, 16},
    12: {3, 5, 6, 7, 10, 14, 15, 16},
    13: {5, 6, 9, 10, 15, 16},
    14: {9, 10, 11, 12},
    15: {11, 12, 13},
    16: {11, 12, 13},
}

# V_1 .. V_5 and E' of the cluster-induced graph G', as printed.
PAPER_CLUSTERS = {
    "C1": frozenset({1, 2, 3, 4}),
    "C2": frozenset({6}),
    "C3": frozenset({7, 8}),
    "C4": frozenset({5, 9, 10, 11, 12, 13}),
    "C5": frozenset({14, 15, 16}),
}
PAPER_CLUSTER_EDGES = {("C1", "C2"), ("C1", "C4"), ("C3", "C2"), ("C2", "C4"), ("C4", "C5")}
PAPER_LEAVES = {PAPER_CLUSTERS["C5"]}
PAPER_ROOTS = {PAPER_CLUSTERS["C1"], PAPER_CLUSTERS["C3"]}

# G_T read off phi_1 .. phi_16 (CASE_STUDY.md).
PAPER_TASK_EDGES = {
    (1, 2), (1, 3), (2, 3), (2, 5), (2, 6), (4, 3), (5, 9), (6, 10), (7, 8), (8, 6),
    (9, 10), (10, 11), (10, 14), (11, 13), (12, 11), (12, 13), (13, 16), (14, 15), (15, 16),
}

# Pairs (i, j) with j in N_i^T but not in the extended neighbourhood of i: what i estimates.
PAPER_ESTIMATED_PAIRS = [(2, 5), (2, 6), (6, 10), (8, 6), (10, 14), (13, 16)]


@pytest.fixture(scope="module")
def paper16():
    return scenario.load(PAPER16)


def _paper_edges_of(cluster_list, cgraph):
    """E' as pairs of member sets, so that our cluster numbering does not matter."""
    return {(frozenset(cluster_list[a]), frozenset(cluster_list[b])) for a, b in cgraph.edges}


# --------------------------------------------------------------------------------------
# Case Study: everything from scenarios/paper16.toml alone
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize("agent", sorted(PAPER_KHOP3))
def test_paper16_published_3hop_sets(paper16, agent):
    comm = paper16.comm_graph()
    assert paper16.k_value == 3
    assert graphs.khop_neighbours(comm, agent, 3) == frozenset(PAPER_KHOP3[agent])
    # Relay mode: the agents that estimate x_i are exactly N_i^{3-hop}, sorted.
    assert graphs.estimators(comm, agent, 3, relay=True) == tuple(sorted(PAPER_KHOP3[agent]))


def test_paper16_task_graph_is_the_published_one(paper16):
    assert set(paper16.task_graph().edges) == PAPER_TASK_EDGES


def test_paper16_clusters(paper16):
    parts = graphs.clusters(paper16.comm_graph(), paper16.task_graph())
    assert len(parts) == 5
    assert {frozenset(c) for c in parts} == set(PAPER_CLUSTERS.values())
    # Each cluster is listed once, sorted, and the clusters partition V.
    assert all(list(c) == sorted(c) for c in parts)
    assert sorted(a for c in parts for a in c) == list(range(1, 17))


def test_paper16_cluster_graph_leaves_and_roots(paper16):
    comm, tasks = paper16.comm_graph(), paper16.task_graph()
    parts = graphs.clusters(comm, tasks)
    cgraph = graphs.cluster_graph(parts, tasks)
    expected = {(PAPER_CLUSTERS[a], PAPER_CLUSTERS[b]) for a, b in PAPER_CLUSTER_EDGES}
    assert cgraph.number_of_edges() == 5
    assert _paper_edges_of(parts, cgraph) == expected
    assert {frozenset(parts[n]) for n in graphs.leaf_clusters(cgraph)} == PAPER_LEAVES
    assert {frozenset(parts[n]) for n in graphs.root_clusters(cgraph)} == PAPER_ROOTS
    # Remark 7: G' is acyclic under Assumption 4.
    assert nx.is_directed_acyclic_graph(cgraph)


def test_paper16_minimal_k_and_estimated_pairs(paper16):
    comm, tasks = paper16.comm_graph(), paper16.task_graph()
    assert graphs.estimated_task_pairs(comm, tasks) == PAPER_ESTIMATED_PAIRS
    assert graphs.minimal_k(comm, tasks) == 3
    # k = 3 lets every agent estimate what its task needs; k = 2 does not (Corollary 1).
    assert all(j in graphs.khop_neighbours(comm, i, 3) for i, j in PAPER_ESTIMATED_PAIRS)
    assert not all(j in graphs.khop_neighbours(comm, i, 2) for i, j in PAPER_ESTIMATED_PAIRS)
    graphs.check_assumptions(comm, tasks)  # Assumptions 2, 4 and 6 hold for the case study


@pytest.mark.parametrize("relay", [True, False])
def test_paper16_lemma3(paper16, relay):
    comm = paper16.comm_graph()
    for i in paper16.agent_ids:
        mats = graphs.khop_matrices(comm, i, 3, relay)
        assert mats.min_eigenvalue() > 0
        assert np.allclose(mats.M_inv @ mats.M, np.eye(len(mats.order)))


def test_graph_report_of_paper16(paper16):
    report = graph_report(paper16)
    for key in ("k", "khop", "clusters", "cluster_edges", "m_min_eigenvalue"):
        assert key in report
    assert report["k"] == 3
    assert report["khop"] == {str(i): sorted(s) for i, s in PAPER_KHOP3.items()}
    clusters = [frozenset(c) for c in report["clusters"]]
    assert set(clusters) == set(PAPER_CLUSTERS.values())
    edges = {(clusters[a], clusters[b]) for a, b in report["cluster_edges"]}
    assert edges == {(PAPER_CLUSTERS[a], PAPER_CLUSTERS[b]) for a, b in PAPER_CLUSTER_EDGES}
    assert set(report["m_min_eigenvalue"]) == {str(i) for i in range(1, 17)}
    comm = paper16.comm_graph()
    for i, value in report["m_min_eigenvalue"].items():
        assert value > 0
        M = graphs.khop_matrices(comm, int(i), 3).M
        assert value == pytest.approx(np.linalg.eigvalsh(M)[0], abs=1e-12)
    # Strict JSON (no NaN or Infinity), and the round trip gives the same report.
    assert json.loads(json.dumps(report, allow_nan=False)) == report


STAR = """
[scenario]
name = "star"
[graph]
edges = [[1, 2], [1, 3], [1, 4]]
[[agents]]
id = 1
model = "single_integrator"
x0 = [0.0, 0.0]
[[agents]]
id = 2
model = "single_integrator"
x0 = [1.0, 0.0]
[[agents]]
id = 3
model = "single_integrator"
x0 = [0.0, 1.0]
[[agents]]
id = 4
model = "single_integrator"
x0 = [-1.0, 0.0]
[[tasks]]
agent = 2
formula = "G[1,2](|p2 - p3|^2 <= 4)"
"""


def test_graph_report_is_strict_json_when_an_agent_has_no_khop_neighbours():
    # The hub of a star has N_1^{2-hop} = {} (nobody estimates x_1, M_1 is 0 x 0).
    # `swarm graph --json` must still print standard JSON, which has no Infinity.
    report = graph_report(scenario.loads(STAR))
    assert report["khop"]["1"] == []
    assert report["khop"]["2"] == [3, 4]
    json.dumps(report, allow_nan=False)


# --------------------------------------------------------------------------------------
# Example 1 of the paper: N_1^3 = {3,4,5,6}, E = {(3,5),(4,6)}, L, H, M in I_2 blocks
# --------------------------------------------------------------------------------------

EXAMPLE1 = graphs.communication_graph(range(1, 7), [(1, 2), (2, 3), (2, 4), (3, 5), (4, 6)])
I2, O2 = np.eye(2), np.zeros((2, 2))


def test_example1_khop_set_and_induced_edges():
    assert graphs.khop_neighbours(EXAMPLE1, 1, 3) == frozenset({3, 4, 5, 6})
    mats = graphs.khop_matrices(EXAMPLE1, 1, 3)
    assert mats.order == (3, 4, 5, 6)
    # The induced edges are the -1 entries of L above the diagonal.
    rows, cols = np.nonzero(np.triu(mats.L, 1))
    induced = {frozenset({mats.order[r], mats.order[c]}) for r, c in zip(rows, cols)}
    assert induced == {frozenset({3, 5}), frozenset({4, 6})}


def test_example1_matrices_as_printed():
    # Order (3, 4, 5, 6): the I_2 blocks are the pairs {3, 4} and {5, 6}.
    mats = graphs.khop_matrices(EXAMPLE1, 1, 3)
    np.testing.assert_array_equal(mats.L, np.block([[I2, -I2], [-I2, I2]]))
    np.testing.assert_array_equal(mats.H, np.block([[I2, O2], [O2, O2]]))
    np.testing.assert_array_equal(mats.M, np.block([[2 * I2, -I2], [-I2, I2]]))
    # [[2, -1], [-1, 1]]^-1 = [[1, 1], [1, 2]]; its eigenvalues are (3 +- sqrt 5) / 2.
    np.testing.assert_allclose(mats.M_inv, np.block([[I2, I2], [I2, 2 * I2]]), atol=1e-12)
    assert mats.min_eigenvalue() == pytest.approx((3 - math.sqrt(5)) / 2, abs=1e-12)


def test_example1_disagreement_sources():
    # xi_1^3 = (x^3_1 - x^5_1) + |N_3 cap N_1| (x^3_1 - x_1), with N_3 cap N_1 = {2}.
    assert graphs.disagreement_sources(EXAMPLE1, 1, 3, 3) == ((5,), 1)
    assert graphs.disagreement_sources(EXAMPLE1, 1, 5, 3) == ((3,), 0)
    assert graphs.disagreement_sources(EXAMPLE1, 1, 4, 3) == ((6,), 1)
    assert graphs.disagreement_sources(EXAMPLE1, 1, 6, 3) == ((4,), 0)


def test_example1_without_relay_remark2():
    # Remark 3: the estimator set becomes N_1^3 cup N_1^C = {2,...,6}; h = 1 only for 2.
    mats = graphs.khop_matrices(EXAMPLE1, 1, 3, relay=False)
    assert mats.order == (2, 3, 4, 5, 6)
    np.testing.assert_array_equal(np.diag(mats.H), [1, 0, 0, 0, 0])
    expected_L = nx.laplacian_matrix(
        nx.Graph([(2, 3), (2, 4), (3, 5), (4, 6)]), nodelist=[2, 3, 4, 5, 6]).toarray()
    np.testing.assert_array_equal(mats.L, expected_L)
    assert mats.min_eigenvalue() > 0
    assert graphs.disagreement_sources(EXAMPLE1, 1, 2, 3, relay=False) == ((3, 4), 1)
    assert graphs.disagreement_sources(EXAMPLE1, 1, 3, 3, relay=False) == ((2, 5), 0)


def test_path_of_four_example():
    # The paper's path-graph example (Sec. "Observer-based task satisfaction"):
    # N_1^{3-hop} = {3, 4} and N_1^C = {2}.
    path = nx.path_graph(range(1, 5))
    assert graphs.khop_neighbours(path, 1, 3) == frozenset({3, 4})
    assert set(path.neighbors(1)) == {2}


# --------------------------------------------------------------------------------------
# Random connected graphs
# --------------------------------------------------------------------------------------


@st.composite
def connected_graphs(draw, min_nodes=2, max_nodes=14):
    """A random spanning tree plus random extra edges, on shuffled labels 1..n."""
    n = draw(st.integers(min_nodes, max_nodes))
    labels = draw(st.permutations(range(1, n + 1)))
    edges = [(labels[v], labels[draw(st.integers(0, v - 1))]) for v in range(1, n)]
    pairs = [(labels[a], labels[b]) for a in range(n) for b in range(a + 1, n)]
    if pairs:
        edges += draw(st.lists(st.sampled_from(pairs), max_size=2 * n))
    return graphs.communication_graph(sorted(labels), edges)


def _reach(graph, steps):
    """Boolean matrix: D_ij <= steps, from powers of (I + A), independent of BFS."""
    nodes = sorted(graph.nodes)
    a = nx.to_numpy_array(graph, nodelist=nodes) + np.eye(len(nodes))
    reach = np.eye(len(nodes))
    for _ in range(steps):
        reach = np.minimum(reach @ a, 1.0)
    return nodes, reach > 0


@FAST
@given(graph=connected_graphs(), k=st.integers(2, 4), relay=st.booleans())
def test_lemma3_M_positive_definite(graph, k, relay):
    for i in graph.nodes:
        mats = graphs.khop_matrices(graph, i, k, relay)
        if not mats.order:
            continue
        np.testing.assert_array_equal(mats.M, mats.M.T)
        assert np.linalg.eigvalsh(mats.M)[0] > 1e-9
        assert mats.min_eigenvalue() > 1e-9
        np.testing.assert_allclose(mats.M_inv @ mats.M, np.eye(len(mats.order)), atol=1e-9)


@FAST
@given(graph=connected_graphs(), k=st.integers(2, 4), relay=st.booleans())
def test_lemma1_every_component_of_the_induced_graph_hears_x_i(graph, k, relay):
    # Lemma 3 (ii): each connected component of G_i^{k-hop} has an agent with h > 0.
    for i in graph.nodes:
        mats = graphs.khop_matrices(graph, i, k, relay)
        h = dict(zip(mats.order, np.diag(mats.H)))
        for component in nx.connected_components(graph.subgraph(mats.order)):
            assert any(h[j] > 0 for j in component)


@FAST
@given(graph=connected_graphs(), k=st.integers(2, 4), relay=st.booleans(),
       dim=st.integers(1, 3), seed=st.integers(0, 2**32 - 1))
def test_disagreement_equals_M_times_error(graph, k, relay, dim, seed):
    # eq. (11): stacking xi_i^{N_j} of eq. (10) gives M_i x~_i (per state component).
    rng = np.random.default_rng(seed)
    for target in graph.nodes:
        mats = graphs.khop_matrices(graph, target, k, relay)
        if not mats.order:
            continue
        x_target = rng.normal(size=dim)
        estimate = {j: rng.normal(size=dim) * 3 for j in mats.order}
        xi = []
        for j in mats.order:
            peers, h = graphs.disagreement_sources(graph, target, j, k, relay)
            assert set(peers) <= set(mats.order) and j not in peers
            xi.append(sum((estimate[j] - estimate[l] for l in peers), np.zeros(dim))
                      + h * (estimate[j] - x_target))
        error = np.array([estimate[j] - x_target for j in mats.order])
        np.testing.assert_allclose(np.array(xi), mats.M @ error, rtol=0, atol=1e-12)


@FAST
@given(graph=connected_graphs(), k=st.integers(2, 4), relay=st.booleans())
def test_estimation_is_symmetric(graph, k, relay):
    # j estimates x_i iff i estimates x_j (D_ij = D_ji; N_i^C likewise).
    for i in graph.nodes:
        est_i = graphs.estimators(graph, i, k, relay)
        assert i not in est_i
        assert graphs.estimated_by(graph, i, k, relay) == est_i
        for j in graph.nodes:
            assert (j in est_i) == (i in graphs.estimators(graph, j, k, relay))
        assert all(i in graphs.khop_neighbours(graph, j, k)
                   for j in graphs.khop_neighbours(graph, i, k))


@FAST
@given(graph=connected_graphs(), k=st.integers(2, 4))
def test_khop_sets_are_distances_2_to_k(graph, k):
    nodes, within_k = _reach(graph, k)
    _, within_1 = _reach(graph, 1)
    for r, i in enumerate(nodes):
        expected = {nodes[c] for c in range(len(nodes)) if within_k[r, c] and not within_1[r, c]}
        assert graphs.khop_neighbours(graph, i, k) == frozenset(expected)
        mats = graphs.khop_matrices(graph, i, k, relay=True)
        assert mats.order == tuple(sorted(expected))
        # Relay mode: H_jj = |N_j^C cap N_i^C|, counted from the adjacency matrix.
        adjacency = nx.to_numpy_array(graph, nodelist=nodes)
        common = {nodes[c]: int(adjacency[r] @ adjacency[c]) for c in range(len(nodes))}
        np.testing.assert_array_equal(np.diag(mats.H), [common[j] for j in mats.order])


@FAST
@given(graph=connected_graphs(), k=st.integers(2, 4))
def test_remark2_extended_neighbourhood(graph, k):
    for i in graph.nodes:
        neighbours = set(graph.neighbors(i))
        expected = graphs.khop_neighbours(graph, i, k) | neighbours
        mats = graphs.khop_matrices(graph, i, k, relay=False)
        assert mats.order == tuple(sorted(expected))
        assert graphs.estimators(graph, i, k, relay=False) == mats.order
        np.testing.assert_array_equal(np.diag(mats.H),
                                      [1.0 if j in neighbours else 0.0 for j in mats.order])
        # L is the Laplacian of the graph induced by the extended set.
        induced = graph.subgraph(mats.order)
        for r, j in enumerate(mats.order):
            assert mats.L[r, r] == induced.degree(j)
            for c, l in enumerate(mats.order):
                if r != c:
                    assert mats.L[r, c] == (-1.0 if induced.has_edge(j, l) else 0.0)


@FAST
@given(graph=connected_graphs(min_nodes=3), data=st.data())
def test_corollary1_minimal_k(graph, data):
    nodes = sorted(graph.nodes)
    pairs = [(i, j) for i in nodes for j in nodes if i < j]
    task_edges = data.draw(st.lists(st.sampled_from(pairs), max_size=8))
    tasks = graphs.task_graph(nodes, task_edges)  # i < j: acyclic by construction
    k = graphs.minimal_k(graph, tasks)
    needed = graphs.estimated_task_pairs(graph, tasks)
    assert all(not graph.has_edge(i, j) for i, j in needed)
    assert all(j in graphs.khop_neighbours(graph, i, k) for i, j in needed)
    if k > 2:  # k - 1 leaves some task pair unestimated: k is the least
        assert not all(j in graphs.khop_neighbours(graph, i, k - 1) for i, j in needed)


# --------------------------------------------------------------------------------------
# minimal_k on small hand-made cases
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize("n, task_edges, expected", [
    (5, [], 2),                         # no task: the smallest k with a k-hop set
    (5, [(1, 2)], 2),                   # a neighbour: no estimate needed
    (5, [(1, 3)], 2),
    (5, [(1, 4)], 3),
    (5, [(1, 5)], 4),
    (5, [(5, 1)], 4),
    (5, [(2, 4), (1, 2), (3, 5)], 2),
    (6, [(1, 3), (2, 6), (4, 5)], 4),
    (8, [(1, 8)], 7),
])
def test_minimal_k_on_paths(n, task_edges, expected):
    path = nx.path_graph(range(1, n + 1))
    assert graphs.minimal_k(path, graphs.task_graph(range(1, n + 1), task_edges)) == expected


def test_minimal_k_uses_the_shortest_path():
    # On a 6-cycle agent 4 is 3 hops from 1 and agent 5 only 2 (the other way round).
    ring = nx.cycle_graph(range(1, 7))
    assert graphs.minimal_k(ring, graphs.task_graph(range(1, 7), [(1, 4)])) == 3
    assert graphs.minimal_k(ring, graphs.task_graph(range(1, 7), [(1, 5)])) == 2


# --------------------------------------------------------------------------------------
# check_assumptions: Assumptions 2, 4 and 6, with the agents named
# --------------------------------------------------------------------------------------


def _numbers(text):
    return {int(n) for n in re.findall(r"\d+", text)}


def test_disconnected_graph_names_the_components():
    comm = graphs.communication_graph([1, 2, 3, 4, 5], [(1, 2), (3, 4), (4, 5)])
    with pytest.raises(ScenarioError, match="Assumption 2") as info:
        graphs.check_assumptions(comm, graphs.task_graph([1, 2, 3, 4, 5], []))
    assert "[1, 2]" in str(info.value) and "[3, 4, 5]" in str(info.value)


def test_cyclic_task_graph_names_the_cycle():
    comm = nx.path_graph(range(1, 6))
    tasks = graphs.task_graph(range(1, 6), [(1, 2), (2, 3), (3, 4), (4, 2), (4, 5)])
    with pytest.raises(ScenarioError, match="Assumption 4") as info:
        graphs.check_assumptions(comm, tasks)
    cycle = str(info.value).split("cycle", 1)[1].split("(")[0]
    assert _numbers(cycle) == {2, 3, 4}


def test_self_loops_are_not_cycles():
    # Assumption 4 excludes self-loops from the cycles: phi_i may depend on x_i.
    comm = nx.path_graph(range(1, 4))
    tasks = graphs.task_graph(range(1, 4), [(1, 1), (1, 2), (2, 2), (2, 3)])
    assert not any(tasks.has_edge(i, i) for i in tasks.nodes)
    graphs.check_assumptions(comm, tasks)


def test_intra_cluster_task_without_link_names_the_agents():
    # Cluster {1, 2, 3} via the linked pairs 1-2 and 2-3; the task pair 1->3 has no link.
    comm = graphs.communication_graph([1, 2, 3, 4], [(1, 2), (2, 3), (3, 4)])
    tasks = graphs.task_graph([1, 2, 3, 4], [(1, 2), (2, 3), (1, 3)])
    assert {frozenset(c) for c in graphs.clusters(comm, tasks)} == {
        frozenset({1, 2, 3}), frozenset({4})}
    with pytest.raises(ScenarioError, match="Assumption 6") as info:
        graphs.check_assumptions(comm, tasks)
    message = str(info.value)
    assert "agent 1" in message and "agent 3" in message


def test_cross_cluster_task_without_link_is_allowed():
    # The same pair 1->3 across two clusters is what the observer is for.
    comm = graphs.communication_graph([1, 2, 3], [(1, 2), (2, 3)])
    tasks = graphs.task_graph([1, 2, 3], [(1, 3)])
    graphs.check_assumptions(comm, tasks)
    assert graphs.estimated_task_pairs(comm, tasks) == [(1, 3)]
    assert len(graphs.clusters(comm, tasks)) == 3
