"""Generic A* alone: optimal cost equals Dijkstra's for an admissible h; budgets; determinism."""

import numpy as np
import pytest
import scipy.sparse
import scipy.sparse.csgraph
from muscleplan.plan import astar


def random_graph(seed, n=60, degree=4):
    rng = np.random.default_rng(seed)
    edges = {}
    for u in range(n):
        for v in rng.choice(n, size=degree, replace=False):
            if v != u:
                edges[(u, int(v))] = float(rng.uniform(0.1, 5.0))
    return n, edges


def solve(n, edges, start, goal, *, h=None, weight=1.0, **kw):
    out = {}
    for (u, v), w in edges.items():
        out.setdefault(u, []).append((v, w))
    h = h or (lambda states: [0.0] * len(states))
    return astar(
        start,
        successors=lambda nodes: [[(v, w, None) for v, w in out.get(nd.state, [])] for nd in nodes],
        heuristic=h,
        is_goal=lambda s: s == goal,
        key=lambda s: s,
        weight=weight,
        **kw,
    )


def dijkstra(n, edges, start):
    rows, cols, vals = zip(*[(u, v, w) for (u, v), w in edges.items()])
    graph = scipy.sparse.csr_matrix((vals, (rows, cols)), shape=(n, n))
    return scipy.sparse.csgraph.dijkstra(graph, indices=start)


@pytest.mark.parametrize("seed", range(6))
def test_optimal_cost_matches_dijkstra(seed):
    n, edges = random_graph(seed)
    dist_from_start = dijkstra(n, edges, 0)
    goal = int(np.nanargmax(np.where(np.isfinite(dist_from_start), dist_from_start, -1)))
    # admissible, consistent h: 0.7 x the true distance to the goal (Dijkstra on reversed edges)
    to_goal = dijkstra(n, {(v, u): w for (u, v), w in edges.items()}, goal)
    for h in (None, lambda states: [0.7 * to_goal[s] for s in states]):
        result = solve(n, edges, 0, goal, h=h)
        assert result.status == "found"
        assert result.cost == pytest.approx(dist_from_start[goal], rel=1e-12)
        path_cost = sum(edges[(a.state, b.state)] for a, b in zip(result.path, result.path[1:]))
        assert path_cost == pytest.approx(result.cost)
    # the informed search expands no more nodes than uniform cost search
    assert (
        solve(n, edges, 0, goal, h=lambda s: [0.7 * to_goal[x] for x in s]).expansions
        <= solve(n, edges, 0, goal).expansions
    )


def test_weighted_astar_bounded_suboptimal():
    n, edges = random_graph(11)
    dist = dijkstra(n, edges, 0)
    goal = int(np.nanargmax(np.where(np.isfinite(dist), dist, -1)))
    to_goal = dijkstra(n, {(v, u): w for (u, v), w in edges.items()}, goal)
    result = solve(n, edges, 0, goal, h=lambda s: [to_goal[x] for x in s], weight=3.0)
    assert dist[goal] <= result.cost <= 3.0 * dist[goal] + 1e-9


def test_budgets_and_dead_ends():
    n, edges = random_graph(3)
    dist = dijkstra(n, edges, 0)
    goal = int(np.nanargmax(np.where(np.isfinite(dist), dist, -1)))
    few = solve(n, edges, 0, goal, max_expansions=3)
    assert few.status == "budget" and few.budget == "expansions" and few.expansions == 3
    assert few.path[0].state == 0
    nodes = solve(n, edges, 0, goal, max_nodes=5)
    assert nodes.status == "budget" and nodes.budget == "nodes"
    timed = solve(n, edges, 0, goal, max_seconds=0.0)
    assert timed.status == "budget" and timed.budget == "seconds"
    lonely = solve(2, {(0, 0): 1.0}, 0, 1)
    assert lonely.status == "exhausted" and lonely.path[-1].state == 0
    with pytest.raises(ValueError, match="weight"):
        solve(n, edges, 0, goal, weight=0.5)


def test_batched_expansion_finds_goal_and_is_deterministic():
    n, edges = random_graph(5)
    dist = dijkstra(n, edges, 0)
    goal = int(np.nanargmax(np.where(np.isfinite(dist), dist, -1)))
    first = solve(n, edges, 0, goal, batch=4)
    second = solve(n, edges, 0, goal, batch=4)
    assert first.status == "found" and first.cost >= dist[goal] - 1e-12
    assert [nd.state for nd in first.path] == [nd.state for nd in second.path]
