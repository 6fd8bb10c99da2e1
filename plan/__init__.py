"""plan: A* over muscle-activation changes that carries a body through keyframes.

Public face: build a ``Problem`` (the task: model, start, keyframes, cost weights, dt, control
interval) and call ``plan(problem, search)`` with search settings (``Search``: actions,
heuristic, budgets, device), by default the ``"default"`` preset of ``SEARCH_PRESETS``.
``astar`` is the generic search, tested on its own; ``refine`` tracks the found motion (or the
expert's, ``Problem.reference``) with minimum-effort activations.
"""

from muscleplan.plan.astar import SearchNode, SearchResult, astar
from muscleplan.plan.heuristics import energy_bound, mechanical_energy, paper_estimate
from muscleplan.plan.planner import action_matrix, com_tolerance, plan, plan_many, standing_start
from muscleplan.plan.presets import SEARCH_PRESETS, search_preset
from muscleplan.plan.refine import Refine, minimum_effort_hold
from muscleplan.plan.types import (
    COST_PRESETS,
    ActionSet,
    Budgets,
    CostPreset,
    CostWeights,
    Keyframe,
    KeyframeResult,
    Plan,
    PlanState,
    Problem,
    Reference,
    Search,
)

__all__ = [
    "COST_PRESETS",
    "ActionSet",
    "Budgets",
    "CostPreset",
    "CostWeights",
    "Keyframe",
    "KeyframeResult",
    "Plan",
    "PlanState",
    "Problem",
    "Reference",
    "Refine",
    "SEARCH_PRESETS",
    "Search",
    "SearchNode",
    "SearchResult",
    "action_matrix",
    "astar",
    "com_tolerance",
    "energy_bound",
    "mechanical_energy",
    "minimum_effort_hold",
    "paper_estimate",
    "plan",
    "plan_many",
    "search_preset",
    "standing_start",
]
