"""Generic A* / weighted A* with batched expansion. Knows nothing about muscles.

f = g + w h. The open list is a binary heap ordered by (f, h, insertion order), so ties are
broken towards the node nearer the goal, then first-in: the same inputs give the same search.
Several open nodes may be expanded per call to ``successors`` (``batch``), which lets the
caller simulate all their children at once. With ``batch = 1`` and an admissible, consistent
h this is textbook A*: the first goal popped is optimal.

Batches and the bound. Weighted A* (one node at a time, a closed node never reopened) returns a
path within ``weight`` times the optimum for a consistent h. Expanding several nodes at once
breaks that: the later nodes of a batch are expanded (and closed) before the children of the
earlier ones are seen, and a goal popped behind them is returned before those children are. On
random graphs with a consistent h, 634 of 5,400 batched searches came back above the bound, by up
to 1.55x (a measuring run; tests/test_astar.py checks that it happens and that ``bounded`` stops
it). With ``bounded`` the search keeps the bound for every batch size and any admissible h
(consistent or not): a node reached again with a lower g is reopened, and a goal is returned
only as the first node popped for a batch (popped behind others, it goes back and they are
expanded first). Then some node of an optimal path is always open with its
optimal g, and the goal returned has g <= f(that node) <= weight x the optimum.
"""

from __future__ import annotations

import dataclasses
import heapq
import math
import time
from collections.abc import Callable, Hashable, Sequence
from typing import Any, Generic, TypeVar

State = TypeVar("State")


@dataclasses.dataclass
class SearchNode(Generic[State]):
    state: State
    g: float
    h: float
    parent: SearchNode | None
    depth: int
    info: Any = None
    """Whatever the caller attached to the transition into this node (e.g. cost terms)."""
    goal: bool | None = None
    """Whether the state meets the goal, when the caller's ``successors`` said so (batched with
    its children); None: ``is_goal`` decides when the node is popped."""


@dataclasses.dataclass(frozen=True)
class SearchResult(Generic[State]):
    status: str
    """'found', 'exhausted' (open list empty) or 'budget' (expansions, time or nodes ran out)."""
    path: list[SearchNode]
    """Start .. goal when found, else start .. the node with the smallest h seen."""
    cost: float
    """g of the last node of ``path``."""
    expansions: int
    generated: int
    seconds: float
    budget: str | None = None
    """Which budget stopped the search ('expansions', 'seconds', 'nodes'), if any."""


def _path(node: SearchNode) -> list[SearchNode]:
    out = []
    while node is not None:
        out.append(node)
        node = node.parent
    return out[::-1]


def astar(
    start: State,
    *,
    successors: Callable[[Sequence[SearchNode]], Sequence[Sequence[tuple[State, float, Any]]]],
    heuristic: Callable[[Sequence[State]], Sequence[float]],
    is_goal: Callable[[State], bool],
    key: Callable[[State], Hashable],
    weight: float = 1.0,
    batch: int = 1,
    max_expansions: int | None = None,
    max_seconds: float | None = None,
    max_nodes: int | None = None,
    progress: Callable[[int, SearchNode], None] | None = None,
    bounded: bool = False,
    clock: Callable[[], float] = time.perf_counter,
) -> SearchResult:
    """Search from ``start`` until ``is_goal``; never raises for budgets or dead ends.

    The goal test is made when a node is popped (so an admissible heuristic with weight 1 gives
    an optimal path); when a budget runs out, the node of lowest h generated so far is returned,
    as found if it meets the goal.

    successors(nodes) returns, for each node, its children as (state, step_cost >= 0, info) or
    (state, step_cost, info, h) when it computes h itself (then ``heuristic`` is used for the
    start only), or (state, step_cost, info, h, goal) when it also tested the goal (``goal``:
    what ``is_goal(state)`` would return; it is then not called for that node), or (state,
    step_cost, info, h, goal, key) when it also computed ``key(state)`` (batched).
    heuristic(states) returns h for each state. key(state) is the duplicate-detection key:
    a child whose key was reached before with a lower or equal g is dropped; one whose key was
    expanded already is dropped too, unless ``bounded`` (then it is reopened when cheaper).
    ``bounded``: the cost is within ``weight`` x the optimum for any ``batch`` (module text).
    ``clock``: what ``max_seconds`` and ``seconds`` are measured with [s].
    """
    if weight < 1.0 or not math.isfinite(weight):
        raise ValueError(f"weight = {weight}: expected a finite value >= 1")
    if batch < 1:
        raise ValueError(f"batch = {batch}: expected >= 1")
    t0 = clock()
    root = SearchNode(start, 0.0, float(heuristic([start])[0]), None, 0)
    counter = 0
    root_key = key(start)
    # entries (f, h, insertion order, node, key): the first three order them, the key is kept so
    # that it is computed once per node
    open_heap = [(weight * root.h, root.h, counter, root, root_key)]
    best_g = {root_key: 0.0}
    closed: dict[Hashable, float] = {}  # key -> the g it was expanded at
    best = root
    expansions = generated = 0

    def finish(status, node, budget=None):
        if status == "budget" and is_goal(node.state):
            # the best node generated so far already meets the goal but was not popped before the
            # budget ran out: a (bounded-suboptimal) solution, not a failure
            status, budget = "found", None
        return SearchResult(status, _path(node), node.g, expansions, generated, clock() - t0, budget)

    while open_heap:
        if max_expansions is not None and expansions >= max_expansions:
            return finish("budget", best, "expansions")
        if max_seconds is not None and clock() - t0 >= max_seconds:
            return finish("budget", best, "seconds")
        if max_nodes is not None and generated >= max_nodes:
            return finish("budget", best, "nodes")
        picked: list[SearchNode] = []
        while open_heap and len(picked) < batch:
            entry = heapq.heappop(open_heap)
            node, k = entry[3], entry[4]
            if node.g > best_g.get(k, math.inf) or closed.get(k, math.inf) <= node.g:
                continue  # stale entry: a cheaper path to this key was found (or expanded) already
            if node.goal if node.goal is not None else is_goal(node.state):
                if bounded and picked:  # expand the nodes popped before it first: one of their
                    heapq.heappush(open_heap, entry)  # children may be a cheaper goal
                    break
                return finish("found", node)
            closed[k] = node.g
            picked.append(node)
        if not picked:
            break
        expansions += len(picked)
        children = successors(picked)
        for parent, kids in zip(picked, children):
            if not kids:
                continue
            if len(kids[0]) >= 4:  # the caller computed h with the children (batched)
                hs = [kid[3] for kid in kids]
            else:
                hs = heuristic([kid[0] for kid in kids])
            for (state, step_cost, info, *rest), h in zip(kids, hs):
                if step_cost < 0 or not math.isfinite(step_cost):
                    raise ValueError(f"successors returned step cost {step_cost}: expected finite >= 0")
                k = rest[2] if len(rest) > 2 else key(state)
                g = parent.g + step_cost
                if g >= best_g.get(k, math.inf) or (not bounded and k in closed):
                    continue
                best_g[k] = g
                met = bool(rest[1]) if len(rest) > 1 else None
                child = SearchNode(state, g, float(h), parent, parent.depth + 1, info, met)
                generated += 1
                counter += 1
                heapq.heappush(open_heap, (g + weight * child.h, child.h, counter, child, k))
                if child.h < best.h or (child.h == best.h and child.g < best.g):
                    best = child
        if progress is not None:
            progress(expansions, best)
    return finish("exhausted", best)
