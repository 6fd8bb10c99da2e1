"""From sagittal points (markers or keypoints) to joint angles and segment COMs.

Steps: fill short gaps (linear), zero-lag Butterworth low-pass, detect the facing direction
and flip so x points forward, put the origin on the floor under the mean ankle, then
segment angles from the joint-to-joint vectors and joint angles as their differences (signs:
README "Conventions"). Segment COMs use de Leva (1996) COM fractions (male table; the
fractions differ little between the sexes).
"""

from __future__ import annotations

import dataclasses
import math
import numbers

import numpy as np
from muscleplan.capture.types import Kinematics
from muscleplan.errors import InputError

# de Leva (1996) COM location from the proximal end, as a fraction of the segment, and mass
# fraction (male): for the segments a sagittal marker set can see.
_COM = {
    "shank": ("knee", "ankle", 0.4459, 2 * 0.0433),
    "thigh": ("hip", "knee", 0.4095, 2 * 0.1416),
    "trunk": ("shoulder", "hip", 0.5514, 0.4346 + 0.0694 + 2 * 0.0494),
}
"""trunk: C7..hip COM of trunk + head + arms ~ 0.55 of the way from the shoulder (de Leva
trunk COM 0.4486 from C7 weighted with head and arms above it: our approximation)."""


def fill_gaps(values: np.ndarray, max_gap: int):
    """Linear interpolation across NaN runs of at most ``max_gap`` frames (per column).

    Returns (filled, interpolated mask (T,)); longer gaps stay NaN.
    """
    out = np.array(values, dtype=np.float64, copy=True)
    mask = np.zeros(len(out), bool)
    bad = np.isnan(out).any(axis=1)
    if not bad.any():
        return out, mask
    good = np.flatnonzero(~bad)
    if good.size < 2:
        return out, mask
    runs = np.split(np.flatnonzero(bad), np.flatnonzero(np.diff(np.flatnonzero(bad)) > 1) + 1)
    for run in runs:
        if run.size > max_gap or run[0] == 0 or run[-1] == len(out) - 1:
            continue
        lo, hi = run[0] - 1, run[-1] + 1
        w = (run - lo) / (hi - lo)
        out[run] = (1 - w)[:, None] * out[lo] + w[:, None] * out[hi]
        mask[run] = True
    return out, mask


def lowpass(values: np.ndarray, rate_hz: float, cutoff_hz: float | None):
    """Zero-lag 4th-order Butterworth (2nd order, forward and backward) per column.

    The ends are padded by odd reflection (9 samples) and each pass starts from the filter's
    steady state at the first padded sample, so a constant passes unchanged.
    Written out here (one biquad) rather than taken from ``scipy.signal``, whose import alone
    costs the video stage 1.2 s of a fresh process; ``tests/test_capture.py`` checks it against
    ``scipy.signal.filtfilt``.
    """
    if cutoff_hz is None or cutoff_hz >= 0.5 * rate_hz or len(values) < 16:
        return values
    b, a = _butter2(cutoff_hz / rate_hz)
    x = np.asarray(values, dtype=float)
    pad = 9  # scipy's default for a biquad: 3 * (order + 1)
    padded = np.concatenate([2 * x[0] - x[pad:0:-1], x, 2 * x[-1] - x[-2 : -pad - 2 : -1]])
    # The state (direct form II transposed) that a constant input holds at rest, per unit input.
    zi = np.linalg.solve(np.array([[1 + a[1], -1.0], [a[2], 1.0]]), b[1:] - a[1:] * b[0])
    forward = _biquad(b, a, padded, zi)
    backward = _biquad(b, a, forward[::-1], zi)[::-1]
    return backward[pad:-pad]


def _butter2(fraction: float) -> tuple[np.ndarray, np.ndarray]:
    """Digital 2nd-order Butterworth low-pass (bilinear transform, pre-warped) for a cutoff of
    ``fraction`` of the sample rate: numerator ``b`` and denominator ``a`` (``a[0]`` = 1)."""
    k = math.tan(math.pi * fraction)
    norm = 1 + math.sqrt(2) * k + k * k
    b = np.array([1.0, 2.0, 1.0]) * k * k / norm
    a = np.array([1.0, 2 * (k * k - 1) / norm, (1 - math.sqrt(2) * k + k * k) / norm])
    return b, a


def _biquad(b: np.ndarray, a: np.ndarray, x: np.ndarray, zi: np.ndarray) -> np.ndarray:
    """One pass of the biquad along axis 0, started from the steady state ``zi`` * ``x[0]``."""
    y = np.empty_like(x)
    z1, z2 = zi[0] * x[0], zi[1] * x[0]
    for i in range(len(x)):
        y[i] = b[0] * x[i] + z1
        z1 = b[1] * x[i] - a[1] * y[i] + z2
        z2 = b[2] * x[i] - a[2] * y[i]
    return y


ASIS_PSIS_DEG = math.degrees(math.atan2(0.0180816 - 0.035, 0.00953047 + 0.155))
"""[deg] The ASIS-PSIS line's angle in OpenSim's pelvis frame (x forward, y up), from the RASI and
RPSI markers of Rajagopal2016.osim (the base of OpenCap's LaiUhlrich2022): -5.9, the ASIS lower.
With ASIS and PSIS markers the pelvis's forward lean is this less the line's angle in the world,
so that hip and lumbar flexion are OpenSim's (femur and torso relative to that pelvis frame)."""
PELVIS_SHARE = 0.20 / 0.85
"""Where the lumbar joint is placed on the pelvis's axis when only ASIS and PSIS mark the pelvis:
this share of the hip-shoulder distance above the hip (the paper's trunk: 0.20 m of pelvis below
0.65 m of chest)."""


def _tilt(lower, upper):
    """Angle of the vector lower -> upper from vertical, positive leaning forward (+x) [rad]."""
    d = upper - lower
    return np.arctan2(d[:, 0], d[:, 1])


def facing_sign(points) -> float:
    """+1 if the subject faces +x, -1 if -x: from the toes ahead of the heel when given, else
    the knee ahead of the ankle-hip line (knees flex forward)."""
    if "toe" in points and "heel" in points:
        d = np.nanmedian(points["toe"][:, 0] - points["heel"][:, 0])
        if abs(d) > 1e-3:
            return float(np.sign(d))
    mid = 0.5 * (points["ankle"] + points["hip"])
    d = points["knee"][:, 0] - mid[:, 0]
    deep = np.argsort(-np.abs(np.nan_to_num(d)))[: max(1, len(d) // 5)]
    return float(np.sign(np.nanmean(d[deep])) or 1.0)


MIN_FRAMES = 10
"""A recording shorter than this has no movement to plan."""
MIN_SECONDS = 0.2

LUMBAR_SHARE = 0.25
"""Without a lumbar marker, the share of the trunk-thigh flexion (trunk relative to thigh) that
is lumbar flexion (chest relative to pelvis); the rest is hip flexion (pelvis relative to
thigh, as OpenSim's ``hip_flexion``). 0.25 is the lumbo-pelvic rhythm of Tully, Fotoohabadi &
Galea 2005 (Gait Posture 22:338; 47 adults, sit-to-stand): lumbar and hip flexion concurrent,
1:3, as the trunk leans forward. No study found gives both angles for the squat; McKean et al.
2010 (J Strength Cond Res 24:2731) measured 13-26 deg of lumbar flexion in a back squat's
descent, which at a squat's 100-130 deg of trunk-thigh flexion is a share of 0.1-0.25."""

SQUAT_LUMBAR_DEG = 19.3
"""Lumbar flexion at the deepest point of a squat [deg], for splitting a squat's trunk-thigh
flexion (``split_as_squats``): McKean, Dunn & Burkett 2010 (J Strength Cond Res 24:2731; 30
trained adults, back squats with half their body weight, narrow and wide stance) measured lumbar
flexion ranges in the descent of 12.9 and 12.6 deg (women) and 26.3 and 25.4 deg (men); 19.3 is
the mean of the four. Tully et al.'s 1:3 comes from sit-to-stand, where the trunk leans far less
(its share at a squat's 100-130 deg of trunk-thigh flexion would be 25-33 deg of lumbar flexion)."""

PLAUSIBLE_DEG = {"ankle": (-70.0, 70.0), "knee": (-30.0, 170.0), "hip": (-60.0, 170.0), "lumbar": (-80.0, 120.0)}
"""Joint angles a human body reaches (generous bands around the anatomical ranges) [deg]."""


def check_frames(origin, time) -> None:
    """Enough frames and duration for a movement (``InputError`` otherwise)."""
    if len(time) < MIN_FRAMES or time[-1] - time[0] < MIN_SECONDS:
        raise InputError(
            f"{origin}: {len(time)} frame(s) over {time[-1] - time[0] if len(time) else 0:.3f} s: too short to "
            f"hold a movement (need at least {MIN_FRAMES} frames and {MIN_SECONDS} s)"
        )


def plausible_frames(q) -> np.ndarray:
    """Per frame: every angle finite and within its plausible band (``PLAUSIBLE_DEG``), (T,)."""
    deg = np.degrees(np.asarray(q, dtype=np.float64))
    lo = np.array([PLAUSIBLE_DEG[n][0] for n in ("ankle", "knee", "hip", "lumbar")])
    hi = np.array([PLAUSIBLE_DEG[n][1] for n in ("ankle", "knee", "hip", "lumbar")])
    return np.all(np.isfinite(deg) & (deg >= lo) & (deg <= hi), axis=1)


def check_angles(origin, time, q) -> None:
    """Every angle finite and within its plausible band (``InputError`` naming joint, time and value)."""
    names = ("ankle", "knee", "hip", "lumbar")
    for j, name in enumerate(names):
        values = np.degrees(q[:, j])
        lo, hi = PLAUSIBLE_DEG[name]
        bad = np.flatnonzero(~np.isfinite(values) | (values < lo) | (values > hi))
        if bad.size:
            i = int(bad[np.argmax(np.abs(values[bad]))]) if np.isfinite(values[bad]).all() else int(bad[0])
            raise InputError(
                f"{origin}: {name} angle {values[i]:.1f} deg at t = {time[i]:.3f} s (and {bad.size - 1} other "
                f"frame(s)) is outside what a body does ({lo:.0f}..{hi:.0f} deg): check the markers, units and "
                "axes (x forward, y up)"
            )


def trunk_note(lumbar_share: float, rhythm: str | None = None) -> str:
    """How the trunk-thigh angle is split without a lumbar marker (capture quality ``trunk``);
    ``rhythm``: where the share came from (default: Tully's rhythm for ``LUMBAR_SHARE``, else the
    option)."""
    if lumbar_share == 0:
        return "trunk taken as one segment, lumbar flexion 0 (--lumbar-share 0)"
    hip = round((1.0 - lumbar_share) / lumbar_share, 2)
    if rhythm is None:
        rhythm = "Tully et al. 2005 lumbo-pelvic rhythm" if lumbar_share == LUMBAR_SHARE else "--lumbar-share"
    return f"trunk-thigh flexion split lumbar:hip 1:{hip:g} ({lumbar_share:.3g} lumbar, {rhythm})"


def _no_lumbar_note(trunk: str) -> str:
    """The note ``kinematics_from_points`` leaves where no lumbar point split the trunk."""
    return f"no lumbar marker: {trunk}"


def split_by_default(kin: Kinematics) -> bool:
    """Whether ``kin``'s trunk-thigh flexion was split by ``LUMBAR_SHARE`` as it was read (markers
    or video without a lumbar point, no share given): what ``split_as_squats`` may re-split."""
    return _no_lumbar_note(trunk_note(LUMBAR_SHARE)) in kin.notes


def split_as_squats(kin: Kinematics) -> Kinematics:
    """``kin`` (``split_by_default``) with its trunk-thigh flexion split as squats': lumbar
    flexion ``SQUAT_LUMBAR_DEG`` at the clip's deepest trunk-thigh flexion and in proportion
    before it, a share of at most ``LUMBAR_SHARE``; the sum, and every other angle, unchanged. The
    note and the video's capture quality say so. ``kin`` itself where nothing changes."""
    trunk_thigh = kin.q[:, 2] + kin.q[:, 3]
    deepest = float(np.max(trunk_thigh))
    share = min(LUMBAR_SHARE, math.radians(SQUAT_LUMBAR_DEG) / deepest) if deepest > 0 else LUMBAR_SHARE
    if not split_by_default(kin) or share == LUMBAR_SHARE:
        return kin
    q = kin.q.copy()
    q[:, 2], q[:, 3] = (1.0 - share) * trunk_thigh, share * trunk_thigh
    note = trunk_note(
        share,
        f"squats: {SQUAT_LUMBAR_DEG:g} deg of lumbar flexion at the deepest trunk-thigh flexion, "
        f"{math.degrees(deepest):.0f} deg (McKean et al. 2010)",
    )
    before = _no_lumbar_note(trunk_note(LUMBAR_SHARE))
    notes = tuple(_no_lumbar_note(note) if n == before else n for n in kin.notes)
    video = kin.video
    if video is not None and "quality" in video:
        video = {**video, "quality": {**video["quality"], "trunk": note}}
    return dataclasses.replace(kin, q=q, notes=notes, video=video)


def kinematics_from_points(
    time,
    points: dict,
    *,
    cutoff_hz: float | None = 6.0,
    max_gap_s: float = 0.25,
    ankle_height: float | None = None,
    source: str = "",
    notes=(),
    check: bool = True,
    lumbar_share: float = LUMBAR_SHARE,
) -> Kinematics:
    """Joint angles and COMs from sagittal points [m] (y up), any facing direction; with
    ``check`` False, angles outside their plausible bands are left for the caller
    (``plausible_frames``) instead of raising. Without a ``lumbar`` point, ``lumbar_share`` of
    the trunk-thigh angle is lumbar flexion and the rest hip flexion (0: one rigid trunk)."""
    time = np.asarray(time, dtype=np.float64)
    origin_name = source or "markers"
    check_frames(origin_name, time)
    if not (isinstance(lumbar_share, numbers.Real) and 0.0 <= lumbar_share < 1.0):
        raise InputError(f"{origin_name}: lumbar share {lumbar_share!r}: expected a number in 0..1 (0.25 by default)")
    rate = 1.0 / np.median(np.diff(time))
    notes = list(notes)
    if cutoff_hz is not None and not (math.isfinite(cutoff_hz) and 0 < cutoff_hz < rate / 2):
        raise InputError(
            f"{origin_name}: low-pass cutoff {cutoff_hz} Hz: expected 0 < cutoff < {rate / 2:.1f} Hz "
            f"(half the {rate:.1f} Hz frame rate)"
        )
    filled, confidence = {}, np.ones(len(time))
    for name, xy in points.items():
        values, interpolated = fill_gaps(xy, int(round(max_gap_s * rate)))
        if interpolated.any():
            notes.append(f"{name}: filled {int(interpolated.sum())} missing frame(s)")
        confidence[interpolated] = 0.0
        if np.isnan(values).any():
            frames = int(np.isnan(values).any(axis=1).sum())
            raise InputError(
                f"{source or 'markers'}: marker {name!r} has {frames} frame(s) missing in a gap longer "
                f"than {max_gap_s} s (or at the start/end); trim the recording or fill the gaps"
            )
        filled[name] = lowpass(values, rate, cutoff_hz)
    up = np.nanmean(filled["shoulder"][:, 1] - filled["ankle"][:, 1])
    if not up > 0:
        raise InputError(
            f"{origin_name}: the shoulder is below the ankle (mean {up:+.2f} in the file's units): y must point up. "
            "Flip the y axis (y up, as OpenSim and most mocap exports have it)"
        )
    sign = facing_sign(filled)
    if sign < 0:
        notes.append("subject faces -x: flipped so x points forward")
    for name in filled:
        filled[name] = filled[name] * np.array([sign, 1.0])
    # origin: on the floor under the mean ankle
    if "heel" in filled or "toe" in filled:
        floor = min(np.min(filled[k][:, 1]) for k in ("heel", "toe") if k in filled)
    else:
        floor = np.min(filled["ankle"][:, 1]) - (ankle_height if ankle_height is not None else 0.08)
        notes.append("no heel/toe markers: floor placed below the lowest ankle position")
    origin = np.array([np.mean(filled["ankle"][:, 0]), floor])
    travel = float(np.ptp(filled["ankle"][:, 0]))
    if travel > IN_PLACE_TRAVEL_M:
        notes.append(
            f"the ankle travels {travel:.2f} m along the floor: muscleplan plans movements done in place "
            "(the foot stays on the floor), so keyframes far from the mean foot position will be adapted"
        )
    pts = {k: v - origin for k, v in filled.items()}
    if "lumbar" not in pts and "asis" in pts and "psis" in pts:
        # the pelvis marked: its lean from the ASIS-PSIS line, the lumbar joint on its axis
        line = pts["asis"] - pts["psis"]
        lean = np.radians(ASIS_PSIS_DEG) - np.arctan2(line[:, 1], line[:, 0])
        reach = PELVIS_SHARE * float(np.median(np.linalg.norm(pts["shoulder"] - pts["hip"], axis=1)))
        pts["lumbar"] = pts["hip"] + reach * np.column_stack([np.sin(lean), np.cos(lean)])
        notes.append(
            "pelvis from its ASIS and PSIS markers (their line at "
            f"{ASIS_PSIS_DEG:.1f} deg in OpenSim's pelvis frame), the lumbar joint on its axis"
        )
    shank = _tilt(pts["ankle"], pts["knee"])
    thigh = _tilt(pts["knee"], pts["hip"])
    if "lumbar" in pts:
        pelvis, chest = _tilt(pts["hip"], pts["lumbar"]), _tilt(pts["lumbar"], pts["shoulder"])
    else:
        chest = _tilt(pts["hip"], pts["shoulder"])
        pelvis = thigh + (1.0 - lumbar_share) * (chest - thigh) if lumbar_share else chest
        notes.append(_no_lumbar_note(trunk_note(lumbar_share)))
    ankle = shank.copy()
    if "toe" in pts and "heel" in pts:
        pitch = np.unwrap(np.arctan2(pts["toe"][:, 1] - pts["heel"][:, 1], pts["toe"][:, 0] - pts["heel"][:, 0]))
        ankle = shank + (pitch - pitch[0])  # toes up (foot pitch above the first frame's) dorsiflexes
    q = np.column_stack([ankle, shank - thigh, pelvis - thigh, chest - pelvis])
    if check:
        check_angles(origin_name, time, q)
    coms, masses = {}, []
    for name, (proximal, distal, frac, mass) in _COM.items():
        coms[name] = pts[proximal] + frac * (pts[distal] - pts[proximal])
        masses.append(mass)
    body = sum(m * coms[n] for n, m in zip(_COM, masses)) / sum(masses)
    return Kinematics(
        time, q, pts, coms, body, confidence, source, tuple(notes), sign, (float(origin[0]), float(origin[1]))
    )


def kinematics_from_angles(time, q, model, *, source: str = "", notes=()) -> Kinematics:
    """Kinematics of joint-angle input (.mot): points and COMs by forward kinematics on ``model``."""
    from muscleplan import sim

    origin = source or "joint angles"
    time = np.asarray(time, dtype=np.float64)
    check_frames(origin, time)
    check_angles(origin, time, np.asarray(q, dtype=np.float64))
    kin = sim.kinematics(model, np.asarray(q, dtype=np.float64))
    joints = kin.joint_pos
    points = {"ankle": joints[:, 0], "knee": joints[:, 1], "hip": joints[:, 2], "lumbar": joints[:, 3]}
    coms = {name: kin.body_pos[:, b] for b, name in enumerate(model.body_names)}
    body = sim.whole_body_com(model, q)
    return Kinematics(
        np.asarray(time, float), np.asarray(q, float), points, coms, body, np.ones(len(time)), source, tuple(notes)
    )


QUIET_STANDING_COM_M = 0.045
"""[m] Where a person standing still holds the whole-body COM: 3-6 cm in front of the ankle
(Winter 1995, Gait Posture 3:193); the middle of that range."""
QUIET_STANDING_SIGMA_M = 0.03
"""[m] How far from ``QUIET_STANDING_COM_M`` a person may stand (twice Winter's half-range: a
lean held on purpose, a body unlike the average)."""
IN_PLACE_TRAVEL_M = 0.3
"""[m] An ankle that travels further than this along the floor is not a movement done in place
(walking, stepping): the capture says so, and the balance prior is not applied (the COM passes
from foot to foot)."""
ON_FEET_FADE_M = 0.03
"""[m] The prior holds fully where the captured COM lies in front of the heel point (with the
thighs near horizontal, ``SEATED_THIGH_DEG``: in front of the ankle) and fades out linearly this
far behind it: a COM behind the heel, or a body sitting back on its thighs with the COM behind
the ankle, is held by a seat (a sit-to-stand before seat-off), not a capture error to lean
away. (Ahead of the toes nothing holds a body: there it is the capture's lean.)"""
SEATED_THIGH_DEG = (30.0, 45.0)
"""[deg] Thighs within the first of horizontal: possibly seated; beyond the second: not (linear
between)."""
HEEL_M = -0.06
"""[m] The heel ahead of the ankle when the recording has no heel point (the ``paper`` body's)."""
BALANCE_HZ = 2.0
"""[Hz] The prior's weight is low-passed here, so the lean fades in and out smoothly."""


def balance_lean(
    kin: Kinematics, lean_sigma_deg: float, *, travel_m: float | None = None
) -> tuple[np.ndarray, dict | None]:
    """The lean about the ankle [rad] (T,) that brings a recording's whole-body COM toward where
    people hold it over the foot (``QUIET_STANDING_COM_M``), for a capture whose lean of the whole
    body about the ankle is known only to ``lean_sigma_deg``: per frame, the inverse-variance mean
    of the captured lean and that prior.

    A camera's lean of the whole body is its least certain angle (a pitched or rolled phone; the
    image height of a near-vertical segment hardly changes with its tilt), while a person on their
    feet keeps the COM over the mid-foot: standing still 3-6 cm in front of the ankle (Winter
    1995), and squatting too (OpenCap's five squats ``tests/data/opencap-squats1``, under OpenSim
    with their own model, arms included: 4.9 +- 1.4 cm throughout, 0.9-7.4 cm;
    ``tools/opencap_com.py``). (Moving, it is the COP that must stay over the foot, but the
    captured COM's own acceleration is mostly the capture's noise: on the OpenCap phone clip
    (y / g) x'' of its COM low-passed at 2 Hz is 4.8 cm in the median frame, more than the whole
    range the mocap's squats keep the COM in; so one spread for every frame.) Where the captured
    COM is behind the heel, or behind the ankle with the thighs near horizontal (sitting:
    ``ON_FEET_FADE_M``, ``SEATED_THIGH_DEG``), the prior fades out; where the ankle travels along
    the floor (``IN_PLACE_TRAVEL_M``: walking; ``travel_m`` where ``kin`` holds the ankle still, as
    the 3D method does: how far it travels in the image), it is not applied. Returns the lean and
    what it did (None: no frame on its feet, or feet that travel)."""
    rate = 1.0 / float(np.median(np.diff(kin.time)))
    ankle = kin.points["ankle"]
    travel = float(np.ptp(ankle[:, 0])) if travel_m is None else travel_m
    if travel > IN_PLACE_TRAVEL_M:
        return np.zeros(len(kin.time)), None
    d = kin.body_com - ankle
    reach = np.hypot(d[:, 0], d[:, 1])
    heel = float(np.median(kin.points["heel"][:, 0] - ankle[:, 0])) if "heel" in kin.points else HEEL_M
    thigh = kin.points["hip"] - kin.points["knee"]
    tilt = np.degrees(np.arctan2(np.abs(thigh[:, 1]), np.abs(thigh[:, 0])))
    low, high = SEATED_THIGH_DEG
    sitting_back = np.clip((high - tilt) / (high - low), 0.0, 1.0)  # 1: thighs near horizontal
    behind = (heel * (1.0 - sitting_back) - d[:, 0]).clip(min=0.0)
    on_feet = np.clip(lowpass(np.clip(1.0 - behind / ON_FEET_FADE_M, 0.0, 1.0), rate, BALANCE_HZ), 0.0, 1.0)
    held = on_feet > 0.5
    if not held.any():
        return np.zeros(len(kin.time)), None
    # the lean that puts the COM at the prior's place, and how sure each estimate is
    needed = np.arcsin(np.clip(QUIET_STANDING_COM_M / reach, -1.0, 1.0)) - np.arctan2(d[:, 0], d[:, 1])
    prior_var = (QUIET_STANDING_SIGMA_M / reach) ** 2
    measured_var = math.radians(lean_sigma_deg) ** 2
    lean = on_feet * measured_var / (measured_var + prior_var) * needed
    after = d[:, 0] * np.cos(lean) + d[:, 1] * np.sin(lean)
    info = {
        "on_feet_s": round(float(held.sum() / rate), 2),
        "com_before_m": round(float(np.median(d[held, 0])), 3),
        "com_after_m": round(float(np.median(after[held])), 3),
        "lean_deg": round(float(np.degrees(np.median(lean[held]))), 1),
        "largest_lean_deg": round(float(np.degrees(lean[np.argmax(np.abs(lean))])), 1),
        "why": (
            f"on their feet, people hold the COM over the mid-foot, {100 * QUIET_STANDING_COM_M:.1f} cm in front of "
            f"the ankle (Winter 1995: 3-6 cm standing still); the capture's lean about the ankle is known to about "
            f"{lean_sigma_deg:g} deg"
        ),
    }
    return lean, info


def leaned_about_ankle(kin: Kinematics, lean: np.ndarray) -> Kinematics:
    """``kin`` with everything above the ankle turned forward by ``lean`` [rad] (T,) about it:
    the ankle angle grows by ``lean``, the other joints' angles are unchanged, the foot stays."""
    ankle = kin.points["ankle"]
    c, s = np.cos(lean)[:, None], np.sin(lean)[:, None]

    def turn(p):
        d = p - ankle
        return ankle + np.concatenate([c * d[:, :1] + s * d[:, 1:], -s * d[:, :1] + c * d[:, 1:]], axis=1)

    points = {k: v if k in ("ankle", "heel", "toe") else turn(v) for k, v in kin.points.items()}
    q = kin.q.copy()
    q[:, 0] += lean
    segment_com = {k: v if k == "foot" else turn(v) for k, v in kin.segment_com.items()}
    return dataclasses.replace(kin, q=q, points=points, segment_com=segment_com, body_com=turn(kin.body_com))
