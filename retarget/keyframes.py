"""Keyframe identification in the expert motion (method.md section 6, "Identification")."""

from __future__ import annotations

import numpy as np
from muscleplan import sim
from muscleplan.errors import InputError
from muscleplan.retarget.types import Target
from muscleplan.sim import whole_body_com

REP_PROMINENCE = 0.05
"""[m] Least drop of the whole-body COM that counts as a repetition (also at least a quarter
of the recording's whole range of COM height)."""
REP_STANDING_BAND = 0.02
"""[m] A repetition starts and ends where the COM is within this of its standing height..."""
REP_REST_SPEED = 0.03
"""[m/s] ... and moving up or down slower than this (standing nearly still)..."""
REP_REST_JOINT_SPEED = 0.1
"""[rad/s] ... with every joint (low-passed as ``smoothed_velocity``) slower than this: near
standing the COM hardly moves up or down while the knees already bend at 60 deg/s (the COM
height changes with the cosine of the angles), so the COM alone would cut a repetition that
begins and ends in motion. Where no frame is that still (repetitions done without a pause), the
one with the slowest joints."""

SEATED_THIGH_DEG = 30.0
"""[deg] A seated frame has the thigh within this of horizontal..."""
SEATED_BEHIND = 0.05
"""[m] ... the whole-body COM this far behind the heel (a pose the feet alone cannot hold;
sitting puts it 15-25 cm behind, a squat's bottom within a few cm of the heel, and a body
estimated from keypoints can be off by that much)..."""
SEATED_STILL_SPEED = 0.06
"""[m/s] ... and the COM (low-passed as ``lowpass``) slower than this: still (twice
``REP_REST_SPEED``: keypoint noise of a few millimetres alone moves it by up to 5 cm/s)..."""
SEATED_MIN_S = 0.2
"""[s] ... for at least this long: the seat carries the body."""
SEATED_CALM_SPEED = 0.005
"""[m/s] The seated keyframe is the last frame sitting with the COM no faster than this (or than
1.5 times the seated stretch's median speed, its noise, where that is more): where the lean has
not yet begun, so the plan starts at rest. (With ``REP_REST_SPEED``, 0.03 m/s, the built-in rise
started 0.04 s into its lean, already accelerating: the plan's first 20 ms jumped to rectus
femoris 0.44 and asked the feet for friction 0.63 at 0.01 s.)"""
SEAT_OFF_RISE = 0.01
"""[m] Seat-off: the first frame after sitting with the hip this far above its lowest since."""


VELOCITY_CUTOFF_HZ = 2.5
"""[Hz] Keyframe velocities, and the stillness that cuts repetitions, come from the motion
low-passed here (refinement tracks it low-passed at ``plan.Refine.smoothing_hz``)."""
VELOCITY_TOL = 0.3
"""[rad/s] Least velocity tolerance of a keyframe passed through."""


def lowpass(time, x, cutoff_hz: float = VELOCITY_CUTOFF_HZ) -> np.ndarray:
    """``x`` (T, ...) low-passed at ``cutoff_hz`` (4th-order Butterworth, both directions); as it
    is when the recording is too short or too coarse to filter."""
    import scipy.signal

    time, x = np.asarray(time, dtype=np.float64), np.asarray(x, dtype=np.float64)
    rate = 1.0 / float(np.median(np.diff(time)))
    if cutoff_hz >= 0.45 * rate or len(time) < 30:
        return x
    return scipy.signal.sosfiltfilt(scipy.signal.butter(4, cutoff_hz, fs=rate, output="sos"), x, axis=0)


def smoothed_velocity(time, q, cutoff_hz: float = VELOCITY_CUTOFF_HZ):
    """Joint velocities of the motion low-passed at ``cutoff_hz`` (4th-order Butterworth, both
    directions) [rad/s], (T, 4), and the recording's velocity noise: the RMS over frames of the
    difference to the raw central differences, per joint's worst [rad/s]. A recording too short
    or too coarse to filter gives the raw differences and zero noise."""
    time, q = np.asarray(time, dtype=np.float64), np.asarray(q, dtype=np.float64)
    raw = np.gradient(q, time, axis=0)
    rate = 1.0 / float(np.median(np.diff(time)))
    if cutoff_hz >= 0.45 * rate or len(time) < 30:
        return raw, 0.0
    smooth = np.gradient(lowpass(time, q, cutoff_hz), time, axis=0)
    return smooth, float(np.sqrt(np.mean((raw - smooth) ** 2, axis=0)).max())


def find_repetitions(time, height, qd=None) -> list[tuple[int, int, int]]:
    """Repetitions (start, lowest, end frame) of a motion from its whole-body COM height [m]
    and, when given, its low-passed joint velocities ``qd`` (T, 4) [rad/s]: each prominent
    minimum (``REP_PROMINENCE``) is one, from the last frame standing still before it to the
    first after it -- within ``REP_STANDING_BAND`` of the standing height, the COM slower than
    ``REP_REST_SPEED`` and the joints slower than ``REP_REST_JOINT_SPEED``; where none is, the
    band's frame with the slowest joints (the highest frame without ``qd``). Standing stretches
    between repetitions belong to neither. Empty when the COM never drops that much."""
    import scipy.signal

    height = np.asarray(height, dtype=np.float64)
    speed = np.abs(np.gradient(height, np.asarray(time, dtype=np.float64)))
    joints = None if qd is None else _joint_speed(qd)
    still = speed < REP_REST_SPEED
    if joints is not None:
        still &= joints < REP_REST_JOINT_SPEED
    prominence = max(REP_PROMINENCE, 0.25 * float(np.ptp(height)))
    bottoms, _ = scipy.signal.find_peaks(-height, prominence=prominence)
    reps = []
    for i, b in enumerate(bottoms):
        lo = bottoms[i - 1] if i > 0 else 0
        hi = bottoms[i + 1] if i + 1 < len(bottoms) else len(height) - 1
        left = lo + int(np.argmax(height[lo : b + 1]))
        right = b + int(np.argmax(height[b : hi + 1]))
        start = _standing_frame(height, still, joints, lo, b, left, last=True)
        end = _standing_frame(height, still, joints, b, hi, right, last=False)
        if start < b < end:
            reps.append((start, int(b), end))
    return reps


def _joint_speed(qd) -> np.ndarray:
    """The fastest joint's speed per frame [rad/s], (T,)."""
    return np.abs(np.asarray(qd, dtype=np.float64)).max(axis=1)


def _standing_frame(height, still, joints, first, end, top, *, last: bool) -> int:
    """The frame in [first, end] where standing begins or ends: within ``REP_STANDING_BAND``
    of ``height[top]`` and ``still``, the last such frame (``last``) or the first; where none is
    still, the band's frame with the slowest ``joints`` (``top`` itself without them)."""
    window = slice(first, end + 1)
    band = height[window] >= height[top] - REP_STANDING_BAND
    near = np.flatnonzero(band & still[window])
    if near.size:
        return first + int(near[-1] if last else near[0])
    if joints is None or not band.any():
        return top
    calm = np.flatnonzero(band)
    return first + int(calm[np.argmin(joints[window][calm])])


def _runs(mask) -> list[tuple[int, int]]:
    """(first, last) frame of each stretch where ``mask`` holds."""
    edges = np.diff(np.concatenate([[0], np.asarray(mask, np.int8), [0]]))
    return list(zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1, strict=True))


def find_rises(time, q, model: sim.Model, qd=None, *, behind: float = SEATED_BEHIND) -> list[tuple[int, int, int]]:
    """Rises from a seat (seated, seat-off, standing frame) in a motion (time (T,) [s], q (T, 4)
    [rad]) on ``model``'s body; ``qd``: its low-passed joint velocities (``smoothed_velocity``,
    computed here when not given); ``behind``: how far behind the heel [m] a seated COM must lie
    (``SEATED_BEHIND``; 0 where the recording is known to sit: ``--seat on``).

    Seated: held still (the COM, low-passed as ``lowpass``, slower than ``SEATED_STILL_SPEED``)
    for ``SEATED_MIN_S`` or longer with the thigh within ``SEATED_THIGH_DEG`` of horizontal and
    the whole-body COM ``SEATED_BEHIND`` behind the heel, which the feet alone cannot do. The
    seated keyframe is the last frame there no faster than ``SEATED_CALM_SPEED`` or 1.5 times the
    stretch's median speed (its noise), whichever is more. Seat-off: the first frame after it
    with the hip ``SEAT_OFF_RISE`` above the lowest it has been since. Standing: the first frame
    after seat-off within ``REP_STANDING_BAND`` of the highest COM before the next sitting, that
    slow and with the joints slower than ``REP_REST_JOINT_SPEED`` (the band's frame with the
    slowest joints if none is). Empty when the body never sits, or never stands
    up after sitting."""
    time, q = np.asarray(time, dtype=np.float64), np.asarray(q, dtype=np.float64)
    kin = sim.kinematics(model, q)
    knee, hip = kin.joint_pos[:, 1], kin.joint_pos[:, 2]
    thigh = np.degrees(np.arctan2(np.abs(hip[:, 1] - knee[:, 1]), np.abs(hip[:, 0] - knee[:, 0])))
    com = whole_body_com(model, q)
    speed = np.linalg.norm(np.gradient(lowpass(time, com), time, axis=0), axis=1)
    joints = _joint_speed(smoothed_velocity(time, q)[0] if qd is None else qd)
    standing_still = (speed < REP_REST_SPEED) & (joints < REP_REST_JOINT_SPEED)
    # held still with the COM behind the heel: only a seat can do that (a squat passes through)
    back = com[:, 0] < model.heel_x - behind
    seated = (thigh <= SEATED_THIGH_DEG) & back & (speed < SEATED_STILL_SPEED)
    runs = [(a, b) for a, b in _runs(seated) if time[b] - time[a] >= SEATED_MIN_S]
    rises = []
    for i, (first, last) in enumerate(runs):
        # the last frame sitting still: where the COM is no faster than while sitting (its noise)
        calm = max(SEATED_CALM_SPEED, 1.5 * float(np.median(speed[first : last + 1])))
        sit = first + int(np.flatnonzero(speed[first : last + 1] <= calm)[-1])
        stop = runs[i + 1][0] if i + 1 < len(runs) else len(time) - 1
        height = hip[sit : stop + 1, 1]
        up = np.flatnonzero(height > np.minimum.accumulate(height) + SEAT_OFF_RISE)
        if not up.size:
            continue
        off = sit + int(up[0])
        top = off + int(np.argmax(com[off : stop + 1, 1]))
        stand = _standing_frame(com[:, 1], standing_still, joints, off, stop, top, last=False)
        if sit < off < stand and com[stand, 1] - com[sit, 1] > REP_PROMINENCE:
            rises.append((sit, off, stand))
    return rises


MOVEMENT_EDGE_S = 0.2
"""[s] A recording whose lowest whole-body COM lies this close to its first or last frame shows
less than a whole movement (``movement_in_view``)."""


def movement_in_view(time, q, model: sim.Model) -> str | None:
    """None when the recording holds a whole movement, else what is missing, in words. A whole
    movement: a repetition (``find_repetitions``) or a rise from a seat (``find_rises``) in
    view, or a motion whose lowest whole-body COM lies inside the recording. A recording that
    drops by a repetition's depth (``REP_PROMINENCE``) and starts or ends at its lowest point
    (within ``MOVEMENT_EDGE_S``) was cut mid-movement: its keyframes would be a fragment."""
    time, q = np.asarray(time, dtype=np.float64), np.asarray(q, dtype=np.float64)
    height = whole_body_com(model, q)[:, 1]
    qd = smoothed_velocity(time, q)[0]
    if find_rises(time, q, model, qd) or find_repetitions(time, height, qd):
        return None
    if np.ptp(height) < REP_PROMINENCE:
        return None  # a small movement (a reach, a sway): whatever is in view is planned
    lowest = int(np.argmin(height))
    drop = 100 * float(np.ptp(height))
    if time[lowest] - time[0] <= MOVEMENT_EDGE_S:
        return (
            f"less than a whole movement is in view: the recording starts at its lowest point "
            f"({drop:.0f} cm below its highest) and never comes back down; film the whole movement, "
            "from standing (or sitting) still to still again"
        )
    if time[-1] - time[lowest] <= MOVEMENT_EDGE_S:
        return (
            f"less than a whole movement is in view: the recording ends at its lowest point "
            f"({drop:.0f} cm below its highest, at {time[lowest]:.2f} s); film the whole movement, "
            "from standing (or sitting) still to still again"
        )
    return None


def identify_keyframes(
    time,
    q,
    model: sim.Model,
    *,
    times=None,
    extrema: bool = False,
    rep=1,
    seats: bool = True,
    seat_behind: float = SEATED_BEHIND,
) -> list[Target]:
    """Keyframes of an expert motion (time (T,) [s], q (T, 4) [rad]) on ``model``'s body.

    Automatic (``times`` None): a motion that rises from a seat (``find_rises``) gives, for
    ``rep`` = N, that rise's seated, seat-off and standing frames (targets with ``seat`` "on"
    and "off"), for ``rep`` = "all" those of every rise in order (not with ``seats`` False;
    ``seat_behind``: ``find_rises``'s ``behind``).
    Otherwise repetitions are found from the whole-body COM height (``find_repetitions``);
    ``rep`` = N (1-based) gives that repetition's start, lowest point and end, ``rep`` = "all"
    the start of the first, then each repetition's lowest point and end. A motion without a
    prominent drop (or ``rep`` None): the start, the lowest point of the COM and
    the end; with ``extrema`` also every other local extremum of COM height that stands out by
    more than 2 cm. Given ``times`` [s]: the nearest frame to each. Velocities from the motion
    low-passed at ``VELOCITY_CUTOFF_HZ``, with a tolerance of ``VELOCITY_TOL`` plus twice the
    recording's velocity noise (``smoothed_velocity``).
    """
    time = np.asarray(time, dtype=np.float64)
    q = np.asarray(q, dtype=np.float64)
    if time.ndim != 1 or q.shape != (len(time), 4) or len(time) < 3:
        raise InputError(f"expert motion: time {time.shape} and q {q.shape}: expected (T,) and (T, 4) with T >= 3")
    if not (np.all(np.isfinite(q)) and np.all(np.diff(time) > 0)):
        raise InputError("expert motion: angles must be finite and time strictly increasing")
    qd, noise = smoothed_velocity(time, q)
    velocity_tol = VELOCITY_TOL + 2.0 * noise
    height = whole_body_com(model, q)[:, 1]
    if times is not None:
        frames = []
        for t in times:
            if not time[0] <= t <= time[-1]:
                raise InputError(f"keyframe time {t} s is outside the motion ({time[0]:.3f}..{time[-1]:.3f} s)")
            frames.append(int(np.argmin(np.abs(time - t))))
        names = [f"t={time[f]:.2f}s" for f in frames]
    else:
        rises = find_rises(time, q, model, qd, behind=seat_behind) if rep is not None and seats else []
        reps = rises or (find_repetitions(time, height, qd) if rep is not None else [])
        kinds = ("seated", "seat-off", "standing") if rises else ("start", "deepest", "end")
        what = "rise(s) from a seat" if rises else "repetition(s)"
        if reps and rep != "all":
            if not (isinstance(rep, int) and 1 <= rep <= len(reps)):
                raise InputError(
                    f"--rep {rep}: the recording has {len(reps)} {what} "
                    f"({kinds[1]} at {', '.join(f'{time[b]:.2f}' for _, b, _ in reps)} s); "
                    f"expected 1..{len(reps)} or 'all'"
                )
            frames, names = list(reps[rep - 1]), list(kinds)
            if len(reps) > 1:
                names[1] = f"{kinds[1]} (rep {rep} of {len(reps)})"
        elif rises:
            frames, names = [], []
            for i, (s, b, e) in enumerate(rises, 1):
                frames += [s, b, e]
                names += [f"seated {i}", f"seat-off {i}", f"standing {i}" if i < len(rises) else "end"]
        elif reps:
            frames, names = [reps[0][0]], ["start"]
            for i, (_, b, e) in enumerate(reps, 1):
                frames += [b, e]
                names += [f"deepest {i}", f"up {i}" if i < len(reps) else "end"]
        else:
            frames = [0, int(np.argmin(height)), len(time) - 1]
            names = ["start", "deepest", "end"]
        if extrema and not reps:
            for f in range(1, len(time) - 1):
                local = (height[f] - height[f - 1]) * (height[f + 1] - height[f]) < 0
                prominent = abs(height[f] - height[frames[1]]) > 0.02 and abs(height[f] - height[0]) > 0.02
                if local and prominent and f not in frames:
                    frames.append(f)
                    names.append(f"extremum {time[f]:.2f}s")
        order = np.argsort(frames, kind="stable")
        frames, names = [frames[i] for i in order], [names[i] for i in order]
    com = sim.kinematics(model, q[frames]).body_pos
    seat = {}
    if times is None and rises:
        seat = {f: "on" for f, *_ in rises} | {f: "off" for _, f, _ in rises}
    return [
        Target(name, float(time[f]), f, q[f].copy(), qd[f].copy(), com[i], velocity_tol, seat.get(f))
        for i, (f, name) in enumerate(zip(frames, names))
    ]
