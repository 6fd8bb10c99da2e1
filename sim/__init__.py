"""sim: batched planar musculoskeletal simulator (Hill-Stroeve muscles) in NVIDIA Warp.

Public face: load a model (``preset``, ``load_model``, ``build_model``), then simulate many
candidate futures at once with ``Simulator.rollout``. ``sim.reference`` is the float64 NumPy
oracle of the same equations; ``evaluate`` gives every derived quantity at given states.
"""

from muscleplan.sim.model_io import (
    PRESETS,
    BodySpec,
    build_model,
    load_model,
    model_from_dict,
    preset,
    read_toml,
    validate,
)
from muscleplan.sim.reference import Dynamics, energy, kinematics, mass_matrix
from muscleplan.sim.reference import dynamics as evaluate
from muscleplan.sim.simulator import PROFILE_FIELDS, SharedSimulator, Simulator
from muscleplan.sim.statics import (
    gravity_torque,
    hold_activations,
    perched,
    rebalance_pose,
    seat_sink,
    seat_under,
    settle_on_seat,
    whole_body_com,
)
from muscleplan.sim.types import (
    FLAG_BALANCE,
    FLAG_JOINT_LIMIT,
    FLAG_NONFINITE,
    JOINT_NAMES,
    JOINT_SIGN,
    LINK_NAMES,
    NJOINT,
    Model,
    RolloutResult,
    Trajectory,
)

__all__ = [
    "FLAG_BALANCE",
    "FLAG_JOINT_LIMIT",
    "FLAG_NONFINITE",
    "JOINT_NAMES",
    "JOINT_SIGN",
    "LINK_NAMES",
    "NJOINT",
    "PRESETS",
    "BodySpec",
    "Dynamics",
    "Model",
    "RolloutResult",
    "PROFILE_FIELDS",
    "SharedSimulator",
    "Simulator",
    "Trajectory",
    "build_model",
    "seat_under",
    "seat_sink",
    "perched",
    "settle_on_seat",
    "energy",
    "evaluate",
    "gravity_torque",
    "hold_activations",
    "kinematics",
    "rebalance_pose",
    "whole_body_com",
    "load_model",
    "mass_matrix",
    "model_from_dict",
    "preset",
    "read_toml",
    "validate",
]
