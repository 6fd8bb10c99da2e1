"""Named search settings: the one place where planner settings that work are written down.

The CLI, the demo, the benchmarks, the tests and the README all take their settings from here,
by name (``plan.plan(problem, "default")``) or as a base to change
(``dataclasses.replace(plan.SEARCH_PRESETS["default"], device="cuda")``).
"""

from __future__ import annotations

import dataclasses

from muscleplan.errors import InputError
from muscleplan.plan.types import ActionSet, Budgets, Search

SEARCH_PRESETS: dict[str, Search] = {
    # What `muscleplan run`/`demo` use: ±0.02 and ±0.05 per muscle (the paper's ±0.02 alone
    # cannot brake at the bottom of a deep squat), 256 sampled combinations per expansion,
    # weighted A* (w = 10) expanding 4 nodes per simulator call and keeping each node's 32
    # best children, via-goals every 0.44 rad, up to 8 attempts in 16,000 expansions (an attempt
    # that samples its actions badly gets trapped: on the squat of tests/test_plan.py with
    # `paper`'s 12 muscles, 2 of 3 other action seeds complete in 5 attempts, the default seed
    # in its 7th).
    "default": Search(
        actions=ActionSet(steps=(0.02, 0.05), sample=256),
        heuristic_weight=10.0,
        batch=4,
        children_per_expansion=32,
        attempts=8,
        budgets=Budgets(max_expansions=16_000, max_seconds=120.0),
    ),
    # Plain A* (w = 1, every child kept, one node per call, no via-goals, one attempt): the
    # reference the fast settings are compared against on small problems.
    "exact": Search(
        actions=ActionSet(steps=(0.02, 0.05), sample=256),
        heuristic="energy",
        heuristic_weight=1.0,
        batch=1,
        children_per_expansion=None,
        via_spacing=None,
        attempts=1,
    ),
}


def search_preset(name: str, **changes) -> Search:
    """The named preset with some fields changed (``search_preset("default", device="cuda")``)."""
    if name not in SEARCH_PRESETS:
        raise InputError(f"search preset {name!r}: expected one of {', '.join(SEARCH_PRESETS)}")
    return dataclasses.replace(SEARCH_PRESETS[name], **changes)
