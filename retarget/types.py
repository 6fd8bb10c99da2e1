"""What retarget hands to the planner: targets on the user's body and the record of changes."""

from __future__ import annotations

import dataclasses

import numpy as np


@dataclasses.dataclass(frozen=True)
class Target:
    """A keyframe of the expert motion, expressed for one body."""

    name: str
    time: float
    """Time in the expert motion [s]."""
    frame: int
    """Index of the expert frame it came from."""
    q: np.ndarray
    """Joint angles [rad], (4,)."""
    qd: np.ndarray
    """Joint velocities [rad/s], (4,)."""
    com: np.ndarray
    """Segment COMs on this target's body [m], (nbody, 2)."""
    velocity_tol: float | None = None
    """How far a plan's joint velocities may be from ``qd`` [rad/s], from the recording's noise
    (``retarget.keyframes.smoothed_velocity``); None: the planner's default."""
    seat: str | None = None
    """"on": the expert sat here (a seat carries the body); "off": the expert had just left the
    seat (seat-off); None: on the feet alone."""


@dataclasses.dataclass(frozen=True)
class Change:
    """One adaptation made to a target, for the report."""

    target: str
    joint: str
    before: float
    """[rad]"""
    after: float
    """[rad]"""
    reason: str


@dataclasses.dataclass(frozen=True)
class Retargeted:
    targets: tuple[Target, ...]
    changes: tuple[Change, ...]
