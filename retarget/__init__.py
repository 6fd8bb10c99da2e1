"""retarget: the expert's motion made into targets for this user's own body.

Public face: ``load_profile`` / ``profile_from_dict`` (validated TOML), ``build_user_model``
(de Leva 1996 segments on a preset's muscles), ``identify_keyframes`` and ``adapt``.
"""

from muscleplan.retarget.adapt import adapt, retarget
from muscleplan.retarget.anthropometry import body_segments
from muscleplan.retarget.body import build_user_model, expert_profile, force_scale, segment_lengths_from_points
from muscleplan.retarget.keyframes import find_repetitions, find_rises, identify_keyframes, movement_in_view
from muscleplan.retarget.profile import MUSCLE_GROUPS, UserProfile, load_profile, profile_from_dict, profile_to_dict
from muscleplan.retarget.types import Change, Retargeted, Target
from muscleplan.sim import whole_body_com

__all__ = [
    "MUSCLE_GROUPS",
    "Change",
    "Retargeted",
    "Target",
    "UserProfile",
    "adapt",
    "body_segments",
    "build_user_model",
    "expert_profile",
    "force_scale",
    "find_repetitions",
    "find_rises",
    "movement_in_view",
    "identify_keyframes",
    "load_profile",
    "profile_from_dict",
    "profile_to_dict",
    "retarget",
    "segment_lengths_from_points",
    "whole_body_com",
]
