"""Sagittal angles from a keypoint model's 3D points, whatever the camera's view of the subject.

A 2D keypoint's image is the sagittal projection only when the camera looks along the body's
medio-lateral axis; filmed obliquely, a squat's knee flexion shrinks by up to the cosine of the
view angle (26° RMS on the OpenCap phone clip). BlazePose also gives 3D *world* landmarks
(metres, origin between the hips, the camera's axes). From them, per frame:

- the medio-lateral axis ``m``: left minus right hip plus left minus right shoulder, low-passed
  at 1 Hz (the body turns slowly; keypoints jitter fast);
- the view angle: between ``m`` and the camera's optical axis, 0° filmed from the side, 90° from
  the front (``view_angles``);
- the sagittal plane: normal ``m``, "up" the camera's up direction made orthogonal to ``m`` (a
  level camera), "forward" the way the toes point;
- angles: the knee as the 3D angle between thigh and shank (a hinge flexes in the plane of its
  two segments, whatever its orientation); the shank's tilt and the trunk-thigh angle in the
  sagittal plane (the hip is not a hinge: its flexion is the projection on the body's sagittal
  plane, as OpenSim's flexion-first coordinates measure it); the foot flat on the floor.

Monocular 3D points are compressed in depth: filmed obliquely, much of a squat's forward lean
happens along the optical axis, and the world landmarks shrink it (the OpenCap phone clip, 60°
from the side: trunk lean 39° at the bottom against 54° from mocap, 10.9° RMS). The image keeps
what the depth loses: with a level camera, a segment of length L tilted by θ from the vertical
spans L·cos θ of image height whatever the camera's yaw. So where the image points are given,
each segment's tilt (shank, thigh, trunk) is the inverse-variance mean of two estimates
(``fuse_tilt``):

- from the image, θ = arccos(h / h_up), with h its image height and h_up its height when
  upright (the clip's 98th percentile, used only where the 3D points show the segment within
  ``UPRIGHT_DEG`` of vertical there); its error is about ``HEIGHT_SIGMA`` / sin θ, large near
  the vertical and small where the segment leans;
- from the 3D points, with an error of about ``TILT_SIGMA_DEG`` at any tilt.

The knee is then the difference of the shank's and the thigh's tilts. On the OpenCap clip this
takes the trunk lean from 10.9° to 6.2° RMS, the trunk–thigh angle from 16.7° to 6.8°, the
knee from 6.7° to 5.5° and the ankle from 8.7° to 6.9° (for ``HEIGHT_SIGMA`` 0.01..0.04 and
``TILT_SIGMA_DEG`` 5..12 the figures move by under 1.5°; every one stays better than the 3D
points' alone). Perspective is neglected (the subject moves in place).

``sagittal_points`` rebuilds a sagittal chain (ankle, knee, hip, shoulder, heel, toe, ear) with
those angles and the median 3D segment lengths, the ankle held still (world points are
hip-centred, so only movements done in place, the foot on the floor, can be placed), for the
same ``kinematics_from_points`` that marker input goes through.
"""

from __future__ import annotations

import numpy as np
from muscleplan.capture.kinematics import lowpass

_LEG = ("hip", "knee", "ankle", "heel", "foot_index")

HEIGHT_SIGMA = 0.02
"""Relative error of a segment's image height (keypoint jitter, the subject's small moves in
depth): the image tilt's error is this over sin θ [rad]."""
TILT_SIGMA_DEG = 8.0
"""Error of a segment's sagittal tilt from monocular 3D points [deg] (depth compression)."""
UPRIGHT_DEG = 20.0
"""A segment's upright image height is trusted only if the 3D points show it within this of the
vertical [deg] at the frames where its image height is greatest."""


def needed_names(side: str) -> list[str]:
    """The 3D points ``sagittal_points`` needs (the ears are used when present)."""
    return ["left_hip", "right_hip", "left_shoulder", "right_shoulder", *(f"{side}_{k}" for k in _LEG)]


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def _interpolate(world: np.ndarray) -> np.ndarray:
    """Frames where a point is missing, filled linearly from its neighbours (the caller keeps
    only stretches whose gaps are short); a point missing in every frame stays missing."""
    out = world.copy()
    frames = np.arange(len(world))
    flat = out.reshape(len(world), -1)
    for column in range(flat.shape[1]):
        good = np.isfinite(flat[:, column])
        if good.any() and not good.all():
            flat[:, column] = np.interp(frames, frames[good], flat[good, column])
    return out


def _point(world, names, name):
    return world[:, names.index(name)]


def body_axes(world: np.ndarray, names, fps: float) -> tuple[np.ndarray, np.ndarray]:
    """(m, up): the medio-lateral (towards the subject's left) and up axes per frame, (T, 3)
    each, in the camera's axes."""
    names = list(names)
    lateral = (_point(world, names, "left_hip") - _point(world, names, "right_hip")) + (
        _point(world, names, "left_shoulder") - _point(world, names, "right_shoulder")
    )
    m = _unit(lowpass(_unit(lateral), fps, 1.0))
    camera_up = np.array([0.0, -1.0, 0.0])  # image y points down
    up = _unit(camera_up - (m @ camera_up)[:, None] * m)
    return m, up


def view_angles(m: np.ndarray) -> np.ndarray:
    """Per frame: the angle [deg] between the medio-lateral axis and the camera's optical axis
    (0 filmed from the side, 90 from the front)."""
    return np.degrees(np.arccos(np.clip(np.abs(m[:, 2]), 0.0, 1.0)))


def _hinge(a: np.ndarray, joint: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Flexion [rad] at ``joint`` between segments to ``a`` and ``b``: pi - the angle between them."""
    u, v = _unit(a - joint), _unit(b - joint)
    return np.pi - np.arccos(np.clip(np.einsum("ij,ij->i", u, v), -1.0, 1.0))


def image_tilt(top: np.ndarray, bottom: np.ndarray, tilt_3d: np.ndarray) -> np.ndarray | None:
    """A segment's tilt from the vertical [rad, >= 0] from its image end points (T, 2) [px, y
    down]: arccos of its image height over its upright height (the 98th percentile over the
    clip). None where the 3D tilt ``tilt_3d`` [rad] at the frames of greatest image height is
    not within ``UPRIGHT_DEG`` of vertical (the clip never shows the segment upright)."""
    height = bottom[:, 1] - top[:, 1]
    upright = float(np.percentile(height, 98))
    tallest = height >= np.percentile(height, 95)
    if not upright > 0 or np.degrees(np.median(np.abs(tilt_3d[tallest]))) > UPRIGHT_DEG:
        return None
    return np.arccos(np.clip(height / upright, -1.0, 1.0))


def fuse_tilt(tilt_3d: np.ndarray, tilt_image: np.ndarray | None) -> np.ndarray:
    """Inverse-variance mean of a segment's sagittal tilt [rad] from the 3D points (signed) and
    from the image (magnitude, ``image_tilt``); the sign is the 3D one. The image's weight,
    sin²θ / ``HEIGHT_SIGMA``², is taken at the 3D tilt, so it vanishes (and the mean stays
    continuous) where the segment passes through the vertical."""
    if tilt_image is None:
        return tilt_3d
    w_image = np.sin(tilt_3d) ** 2 / HEIGHT_SIGMA**2
    w_3d = 1.0 / np.radians(TILT_SIGMA_DEG) ** 2
    return np.sign(tilt_3d) * (w_image * tilt_image + w_3d * np.abs(tilt_3d)) / (w_image + w_3d)


def sagittal_points(
    world: np.ndarray, names, side: str, fps: float, *, cutoff_hz: float | None = 6.0, image: np.ndarray | None = None
) -> tuple[dict, np.ndarray]:
    """Sagittal points [m] (x forward, y up, the ankle at its mean place) of one body side from
    3D points ``world`` (T, K, 3) with ``names``, low-passed at ``cutoff_hz`` (zero lag); and
    the view angle per frame [deg]. ``image`` (T, K, 2) [px, y down]: the same points in the
    image; where given, each segment's tilt also uses its image height (``fuse_tilt``)."""
    names = list(names)
    world = _interpolate(np.asarray(world, np.float64))
    if cutoff_hz is not None:
        world = lowpass(world, fps, cutoff_hz)
    if image is not None:
        image = _interpolate(np.asarray(image, np.float64))
        if cutoff_hz is not None:
            image = lowpass(image, fps, cutoff_hz)
    m, up = body_axes(world, names, fps)
    forward = np.cross(up, m)  # forward or backward: the toes decide below
    p = {k: _point(world, names, f"{side}_{k}") for k in _LEG}
    mid_shoulder = 0.5 * (_point(world, names, "left_shoulder") + _point(world, names, "right_shoulder"))
    ears = [_point(world, names, n) for n in ("left_ear", "right_ear") if n in names]
    ear = 0.5 * (ears[0] + ears[1]) if len(ears) == 2 and np.isfinite(ears[0] + ears[1]).all() else None

    def plane(v):  # (T, 3) vectors -> (T, 2) sagittal (forward, up)
        return np.stack([np.einsum("ij,ij->i", v, forward), np.einsum("ij,ij->i", v, up)], -1)

    foot = plane(p["foot_index"] - p["heel"])
    if np.median(foot[:, 0]) < 0:  # the toes point forward: fix the sign of "forward"
        forward = -forward
        foot[:, 0] = -foot[:, 0]

    def tilt(a, b):  # the segment a -> b from the vertical in the sagittal plane, forward +
        d = plane(b - a)
        return np.arctan2(d[:, 0], d[:, 1])

    shank = tilt(p["ankle"], p["knee"])
    knee = _hinge(p["hip"], p["knee"], p["ankle"])
    trunk_thigh = tilt(p["hip"], mid_shoulder) - tilt(p["knee"], p["hip"])
    thigh = shank - knee
    trunk = thigh + trunk_thigh
    if image is not None:
        px = {k: _point(image, names, f"{side}_{k}") for k in ("hip", "knee", "ankle")}
        px["shoulder"] = 0.5 * (_point(image, names, "left_shoulder") + _point(image, names, "right_shoulder"))
        # thigh tilt is knee -> hip (the hip behind the knee in a squat: negative)
        shank = fuse_tilt(shank, image_tilt(px["knee"], px["ankle"], shank))
        thigh = fuse_tilt(thigh, image_tilt(px["hip"], px["knee"], thigh))
        trunk = fuse_tilt(trunk, image_tilt(px["shoulder"], px["hip"], trunk))
    length = {
        "shank": np.median(np.linalg.norm(p["knee"] - p["ankle"], axis=1)),
        "thigh": np.median(np.linalg.norm(p["hip"] - p["knee"], axis=1)),
        "trunk": np.median(np.linalg.norm(mid_shoulder - p["hip"], axis=1)),
    }

    def ray(angle, size):
        return size * np.stack([np.sin(angle), np.cos(angle)], -1)

    ankle = np.zeros((len(world), 2))
    knee_xy = ankle + ray(shank, length["shank"])
    hip_xy = knee_xy + ray(thigh, length["thigh"])
    shoulder_xy = hip_xy + ray(trunk, length["trunk"])
    points = {
        "ankle": ankle,
        "knee": knee_xy,
        "hip": hip_xy,
        "shoulder": shoulder_xy,
        # the foot flat on the floor, as the planner has it: the 3D foot points are the model's
        # least certain (their pitch made the ankle angle 17-25 deg RMS off on the OpenCap clip)
        "heel": np.broadcast_to(np.median(plane(p["heel"] - p["ankle"]), axis=0), ankle.shape).copy(),
        "toe": np.broadcast_to(np.median(plane(p["foot_index"] - p["ankle"]), axis=0), ankle.shape).copy(),
    }
    if ear is not None:
        points["ear"] = shoulder_xy + plane(ear - mid_shoulder)
    return points, view_angles(m)


def segment_length_spread(world: np.ndarray, names, side: str) -> float:
    """Coefficient of variation of the side's thigh and shank 3D lengths over the clip (a leg the
    model resolves well keeps its lengths)."""
    names = list(names)
    p = {k: _point(world, names, f"{side}_{k}") for k in ("hip", "knee", "ankle")}
    spreads = []
    for a, b in (("hip", "knee"), ("knee", "ankle")):
        length = np.linalg.norm(p[a] - p[b], axis=1)
        spreads.append(float(np.nanstd(length) / max(np.nanmean(length), 1e-9)))
    return float(np.mean(spreads))
