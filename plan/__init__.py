"""plan: A* over muscle-activation changes that carries a body through keyframes.

Public face: build a ``Problem`` (the task: model, start, keyframes, cost weights, dt, control
interval) and call ``plan(problem, search)`` with search settings (``Search``: actions,
heuristic, budgets, device), by default the ``"default"`` preset of ``SEARCH_PRESETS``.
``astar`` is the generic search, tested on its own.
"""

from muscleplan.plan.astar import SearchNode, SearchResult, astar
from muscleplan.plan.heuristics import energy_bound, mechanical_energy, paper_estimate
from muscleplan.plan.planner import action_matrix, com_tolerance, plan, standing_start
from muscleplan.plan.presets import SEARCH_PRESETS, search_preset
from muscleplan.plan.types import (
    ActionSet,
    Budgets,
    CostWeights,
    Keyframe,
    KeyframeResult,
    Plan,
    PlanState,
    Problem,
    Search,
)

__all__ = [
    "ActionSet",
    "Budgets",
    "CostWeights",
    "Keyframe",
    "KeyframeResult",
    "Plan",
    "PlanState",
    "Problem",
    "SEARCH_PRESETS",
    "Search",
    "SearchNode",
    "SearchResult",
    "action_matrix",
    "astar",
    "com_tolerance",
    "energy_bound",
    "mechanical_energy",
    "paper_estimate",
    "plan",
    "search_preset",
    "standing_start",
]
