"""plan: A* over muscle-activation changes that carries a body through keyframes.

Public face: build a ``Problem`` (model, start, keyframes, action set, costs, heuristic,
budgets, device) and call ``plan``. ``astar`` is the generic search, tested on its own.
"""

from muscleplan.plan.astar import SearchNode, SearchResult, astar
from muscleplan.plan.heuristics import energy_bound, mechanical_energy, paper_estimate
from muscleplan.plan.planner import action_matrix, plan, standing_start
from muscleplan.plan.types import ActionSet, Budgets, CostWeights, Keyframe, KeyframeResult, Plan, PlanState, Problem

__all__ = [
    "ActionSet",
    "Budgets",
    "CostWeights",
    "Keyframe",
    "KeyframeResult",
    "Plan",
    "PlanState",
    "Problem",
    "SearchNode",
    "SearchResult",
    "action_matrix",
    "astar",
    "energy_bound",
    "mechanical_energy",
    "paper_estimate",
    "plan",
    "standing_start",
]
