"""Passive joint moments: the model's (muscles at zero activation) against published ones.

Riener & Edrich (1999), "Identification of passive elastic joint moments in the lower
extremities", J Biomech 32:539-544, fitted double-exponential functions of the hip, knee and
ankle angles to passive moments measured in healthy subjects (one leg; angles in degrees,
hip and knee flexion and ankle dorsiflexion positive, moments positive in the flexing /
dorsiflexing direction, as our convention). ``riener_edrich`` evaluates them; ``band`` is the
range we accept for a model that lumps ``legs`` legs: legs x the curve, +-(15 N·m + 50 %), which
covers the spread between the paper's subjects; ``PASSIVE_GRID`` is where we check it (inside
the ranges the curves were measured over).
"""

from __future__ import annotations

import itertools

import numpy as np
from muscleplan.sim import reference
from muscleplan.sim.types import Model

PASSIVE_GRID = np.radians(
    [
        [a, k, h, 0.0]
        for a, k, h in itertools.product(
            (-20.0, -5.0, 10.0, 20.0), (0.0, 5.0, 15.0, 45.0, 75.0, 105.0, 120.0), (-10.0, 20.0, 50.0, 80.0, 110.0)
        )
        if not (k < 45.0 and h >= 80.0)
    ]
)
"""Poses [rad] (ankle, knee, hip, lumbar) at which the passive band is checked: 116 poses over
the ranges of a deep squat and standing, without a hip flexed 80 deg or more on a straight knee
(the end of the straight-leg raise the hamstrings allow). The knee's last 15 deg of extension,
where the curves' knee term exp(2.220 - 0.25 k) is the joint capsule's, are in the grid since the
model has that term (``Model.joint_capsule``); without it 3 of the poses fall outside."""

BAND_ABSOLUTE = 15.0
"""[N·m] Half-width of the band, absolute part."""
BAND_RELATIVE = 0.5
"""Half-width of the band, relative part (of the lumped curve)."""


def riener_edrich(q) -> np.ndarray:
    """Passive moments of one leg [N·m], (n, 3) as (ankle, knee, hip), at joint angles q [rad] (n, >= 3)."""
    q = np.degrees(np.atleast_2d(np.asarray(q, dtype=np.float64)))
    a, k, h = q[:, 0], q[:, 1], q[:, 2]
    hip = np.exp(1.4655 - 0.0034 * k - 0.0750 * h) - np.exp(1.3403 - 0.0226 * k + 0.0305 * h) + 8.072
    knee = (
        np.exp(1.800 + 0.0460 * a - 0.0352 * k + 0.0217 * h)
        - np.exp(-3.971 + 0.0004 * a + 0.0495 * k - 0.0128 * h)
        - 4.820
        + np.exp(2.220 - 0.2500 * k)
    )
    ankle = np.exp(-7.9763 - 0.1949 * a + 0.0008 * k) - np.exp(2.1016 + 0.0843 * a - 0.0176 * k) + 1.792
    return np.stack([ankle, knee, hip], -1)


def band(q, legs: int = 2):
    """(low, high) accepted passive moments [N·m], each (n, 3), for a body of ``legs`` lumped legs."""
    centre = legs * riener_edrich(q)
    half = BAND_ABSOLUTE + BAND_RELATIVE * np.abs(centre)
    return centre - half, centre + half


def muscle_passive_torque(model: Model, q) -> np.ndarray:
    """Each muscle's joint torques at zero activation, at rest [N·m], (n, nmuscle, 4)."""
    q = np.atleast_2d(np.asarray(q, dtype=np.float64))
    zero = np.zeros((len(q), model.nmuscle))
    force = reference.muscle_force(model, q, np.zeros_like(q), zero)
    _, arm = reference.muscle_geometry(model, q)
    return force[:, :, None] * arm


def passive_moments(model: Model, q) -> np.ndarray:
    """The model's passive joint moments at rest (muscles at zero activation plus the joint-limit
    torques) [N·m], (n, 3) as (ankle, knee, hip)."""
    q = np.atleast_2d(np.asarray(q, dtype=np.float64))
    total = muscle_passive_torque(model, q).sum(1) + reference.limit_torque(model, q, np.zeros_like(q))
    return total[:, :3]


def band_check(model: Model, q=PASSIVE_GRID, legs: int = 2):
    """(poses within the model's ranges, the model's passive moments, low, high), (n, 3) each."""
    q = np.clip(np.atleast_2d(q), model.joint_min, model.joint_max)
    low, high = band(q, legs)
    return q, passive_moments(model, q), low, high
