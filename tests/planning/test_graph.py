"""The graph planner: best-first utility search, neighbour graph, K_exec, union utility, edge checks."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from octosplat.core.types import Viewpoint
from octosplat.planning.graph import GraphPlanner, GraphPlannerConfig, best_first, neighbour_edges
from octosplat.plugins import get_registry


def _vp(q: list[float], gain: float) -> Viewpoint:
    T = np.eye(4)
    T[:3, 3] = q[:3]
    return Viewpoint(T, kind="exploitation", joints=np.array(q, dtype=np.float64), gain=gain)


def _current() -> Viewpoint:
    return Viewpoint(np.eye(4), kind="current", joints=np.zeros(6))


def test_registered_as_graph_planner():
    cls = get_registry().get("planner", "graph")
    assert cls is GraphPlanner
    cfg = cls.Config()
    assert (cfg.n_near, cfg.k_exec, cfg.utility) == (4, 4, "sum")


def test_known_optimum_on_a_constructed_graph():
    #        0 (start)
    #      /   \
    #   A(1)   B(5)        the greedy first step (B) is not on the best path
    #    |       |
    #   C(10)  D(1)
    gains = np.array([0.0, 1.0, 5.0, 10.0, 1.0])
    edges = np.array([[0, 1], [0, 2], [1, 3], [2, 4]])
    res = best_first(gains, edges)
    assert res.path == [0, 1, 3]
    assert res.utility[3] == pytest.approx(11.0)
    assert res.expanded == 5  # every node expanded exactly once


def _tree_optimum(gains: np.ndarray, edges: np.ndarray) -> float:
    nbrs = {i: set() for i in range(len(gains))}
    for a, b in edges:
        nbrs[a].add(b)
        nbrs[b].add(a)
    best, stack = 0.0, [(0, -1, 0.0)]
    while stack:
        node, parent, u = stack.pop()
        best = max(best, u)
        stack.extend((j, node, u + gains[j]) for j in nbrs[node] if j != parent)
    return best


@pytest.mark.parametrize("seed", range(20))
def test_matches_exhaustive_search_on_random_trees(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 15))
    edges = np.array([[int(rng.integers(0, i)), i] for i in range(1, n)])
    gains = np.concatenate([[0.0], rng.uniform(0, 1, n - 1)])
    res = best_first(gains, edges)
    assert res.utility[res.path[-1]] == pytest.approx(_tree_optimum(gains, edges))
    # the path follows edges and visits each node once
    edge_set = {tuple(sorted(e)) for e in edges.tolist()}
    assert all(tuple(sorted(p)) in edge_set for p in itertools.pairwise(res.path))
    assert len(set(res.path)) == len(res.path)


def test_utility_accumulates_along_predecessors_on_a_cyclic_graph():
    rng = np.random.default_rng(7)
    q = rng.uniform(-1, 1, (12, 6))
    edges = neighbour_edges(q, 3)
    gains = np.concatenate([[0.0], rng.uniform(0, 1, 11)])
    res = best_first(gains, edges)
    for j in range(1, 12):
        if res.predecessor[j] >= 0:
            assert res.utility[j] == pytest.approx(res.utility[res.predecessor[j]] + gains[j])
    assert res.utility[res.path[-1]] == pytest.approx(np.max(res.utility[np.isfinite(res.utility)]))


def test_neighbour_edges_join_each_node_to_its_nearest():
    q = np.array([[0.0], [1.0], [3.0], [7.0]])
    edges = neighbour_edges(q, 1)
    assert {tuple(e) for e in edges.tolist()} == {(0, 1), (1, 2), (2, 3)}
    assert len(neighbour_edges(q, 10)) == 6  # complete graph, no duplicates


def test_plan_executes_the_first_k_exec_of_the_best_path():
    # candidates on a line in joint space: with one neighbour each the graph is a chain
    cands = [
        _vp([0.5 * (i + 1), 0, 0, 0, 0, 0], g) for i, g in enumerate([0.2, 0.4, 0.1, 0.9, 0.3, 0.0, 0.0])
    ]
    planner = GraphPlanner(GraphPlannerConfig(n_near=1))
    out = planner.search(cands, _current())
    assert out == cands[:4]
    # the path ends at the last positive gain: trailing zero gains add nothing
    assert [planner.last.nodes[i - 1] for i in planner.last.path[1:]] == [0, 1, 2, 3, 4]


def test_union_utility_does_not_double_count_overlapping_views():
    gains = np.array([0.0, 1.0, 1.0, 1.5])
    edges = np.array([[0, 1], [1, 2], [0, 3]])
    same = np.arange(10)
    voxels = [np.zeros(0, np.int64), same, same.copy(), np.arange(20, 30)]
    assert best_first(gains, edges).path == [0, 1, 2]  # sum: 2 > 1.5
    res = best_first(gains, edges, voxels)
    assert res.path == [0, 3]  # union: the second view of the same voxels adds nothing
    half = [np.zeros(0, np.int64), np.arange(10), np.arange(5, 15), np.arange(20, 30)]
    res = best_first(gains, edges, half)
    assert res.utility[2] == pytest.approx(1.5)  # half of B's voxels are new


def test_planner_union_option_uses_voxel_sets():
    cands = [_vp([1, 0, 0, 0, 0, 0], 1.0), _vp([2, 0, 0, 0, 0, 0], 1.0), _vp([-1.2, 0, 0, 0, 0, 0], 0.8)]
    same = np.arange(10)
    voxels = [same, same, np.arange(50, 60)]
    plain = GraphPlanner(GraphPlannerConfig(n_near=1)).search(cands, _current(), voxels=voxels)
    union_planner = GraphPlanner(GraphPlannerConfig(n_near=1, utility="union"))
    union = union_planner.search(cands, _current(), voxels=voxels)
    # graph: current - A - B and current - C
    assert plain == cands[:2]  # sum: A + B = 2
    assert union == cands[:1]  # union: B repeats A's voxels and adds nothing; A (1.0) beats C (0.8)


def test_edge_check_removes_blocked_motions():
    cands = [_vp([1, 0, 0, 0, 0, 0], 0.1), _vp([2, 0, 0, 0, 0, 0], 1.0)]
    blocked = lambda qa, qb: ~((np.abs(qa[:, 0] - 1) < 1e-9) & (np.abs(qb[:, 0] - 2) < 1e-9))  # noqa: E731
    planner = GraphPlanner(GraphPlannerConfig(n_near=1))
    assert planner.search(cands, _current()) == cands
    assert planner.search(cands, _current(), edge_ok=blocked) == cands[:1]


def test_unusable_candidates_are_left_out():
    good = _vp([1, 0, 0, 0, 0, 0], 0.5)
    no_joints = Viewpoint(np.eye(4), gain=1.0)
    nan_gain = _vp([0.5, 0, 0, 0, 0, 0], float("nan"))
    planner = GraphPlanner()
    assert planner.search([no_joints, nan_gain, good], _current()) == [good]
    assert planner.search([], _current()) == []
