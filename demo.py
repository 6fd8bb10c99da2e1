"""The built-in demo: an expert squat the package generates itself (no download)."""

from __future__ import annotations

import dataclasses

import numpy as np
from muscleplan import plan, sim

SQUAT_DEG = np.array([28.0, 100.0, 90.0, 10.0])
"""Deepest pose of the demo squat: dorsiflexion, knee, hip and trunk flexion [deg]. Its whole-body
COM is 1.8 cm in front of the ankle, over the foot as in a real squat (the OpenCap mocap's
bottom, 34.5 / 104 / 103.5 / 28 deg, has it 15 cm in front); at 25 deg of dorsiflexion it was
1.5 cm behind, and holding it took the tibialis anterior (26% of the rise's effort). More
dorsiflexion still (30 deg: 4 cm in front) and the search alone no longer finds the rise in its
budget (``tests/test_plan.py``)."""
STANCE_DEG = np.array([2.0, 0.0, 0.0, 0.0])
"""The demo expert's stance [deg]: upright with the shank 2 deg forward, which puts the whole-body
COM 3.6 cm in front of the ankle, where people stand (3-6 cm, Winter 1995, Gait Posture 3:193),
and the hold is at the model's floor in every muscle but the back extensors (0.021) and the
tibialis anterior (0.020). Upright with every joint at zero the COM is only 0.6 cm in front: gravity
asks almost nothing of the ankle and the tibialis anterior held the calf's passive plantarflexing
moment at 0.12 from start to end (``tests/test_cli_demo.py`` checks the demo's end hold)."""


def expert_squat(duration: float = 3.0, rate: float = 100.0, depth_deg=SQUAT_DEG, stance_deg=STANCE_DEG):
    """A smooth expert squat, standing (``stance_deg``) -> squat (``depth_deg``) -> standing,
    sampled at ``rate`` [Hz].

    Cosine profile in every joint; on the way down and up the hip flexes a little more (0.1 rad at
    mid-depth: the trunk leans forward to keep the whole-body COM in front of the ankle, 1.5-3.6 cm
    from the default stance, where a plain joint-space blend passes 0.3 cm behind it on the way
    down (from an upright stance with every joint at zero: 0.6-1.8 cm, and 1.4 cm behind; the
    tibialis anterior then led the descent, 41% of its effort, 25% with the lean). Returns time [s] (T,),
    q [rad] (T, 4), qd [rad/s].
    """
    t = np.arange(0.0, duration + 1e-9, 1.0 / rate)
    s = 0.5 * (1.0 - np.cos(2.0 * np.pi * t / duration))
    stance, depth = np.radians(np.asarray(stance_deg, float)), np.radians(np.asarray(depth_deg, float))
    q = stance[None] + (depth - stance)[None] * s[:, None]
    q[:, 2] += 0.1 * np.sin(np.pi * s)
    return t, q, np.gradient(q, t, axis=0)


SEATED_DEG = np.array([20.0, 110.0, 90.0, 0.0])
"""Sitting pose of the demo sit-to-stand: feet drawn back (shank 20 deg forward), thigh level,
trunk upright [deg]."""
LEAN_DEG = np.array([20.0, 110.0, 108.0, 35.0])
"""Its pose at seat-off: the trunk leaning forward over still legs (Schenkman et al. 1990,
Phys Ther 70:638: in the flexion-momentum phase the trunk flexes while knees and ankles keep
still until the thighs leave the seat) [deg]. (Until this round the shank tilted 5 deg forward
during the lean, from 15 deg: that carried the hip 2.9 cm forward over the seat, a slide the
seat's static friction does not allow.)"""


def expert_sit_to_stand(
    rate: float = 100.0,
    *,
    sit_s: float = 0.5,
    lean_s: float = 0.8,
    rise_s: float = 1.4,
    overlap_s: float = 0.35,
    lag_s: float = 0.15,
    seated_deg=SEATED_DEG,
    lean_deg=LEAN_DEG,
):
    """A smooth expert sit-to-stand sampled at ``rate`` [Hz]: seated still for ``sit_s``, the trunk
    leans forward over ``lean_s``, the body rises to standing over ``rise_s`` from ``overlap_s``
    before the lean ends (the trunk's forward momentum carries the body off the seat; hip and
    trunk ``lag_s`` behind the knee), then stands still (``STANCE_DEG``) for 0.8 s. Minimum-jerk
    profiles; ``seated_deg`` and ``lean_deg`` the sitting and seat-off poses [deg]. Returns time
    [s] (T,), q [rad] (T, 4), qd [rad/s]."""
    t = np.arange(0.0, sit_s + lean_s - overlap_s + rise_s + 0.9 + 1e-9, 1.0 / rate)

    def smooth(x):
        x = np.clip(x, 0.0, 1.0)
        return x**3 * (10.0 - 15.0 * x + 6.0 * x * x)

    seated, lean = np.radians(seated_deg), np.radians(lean_deg)
    leaning = smooth((t - sit_s) / lean_s)[:, None]
    rising = smooth((t[:, None] - sit_s - lean_s + overlap_s - np.array([0.0, 0.0, lag_s, lag_s])) / rise_s)
    q = seated + (lean - seated) * leaning + (np.radians(STANCE_DEG) - lean) * rising
    return t, q, np.gradient(q, t, axis=0)


def squat_keyframes(t, q, qd):
    """The deepest frame (by knee flexion) and the last frame, as planner keyframes."""
    deepest = int(np.argmax(q[:, 1]))
    from muscleplan.pipeline import END_VELOCITY_TOL, START_VELOCITY_TOL

    return (
        plan.Keyframe(
            q=q[deepest], qd=qd[deepest], velocity_tol=START_VELOCITY_TOL, time=float(t[deepest]), name="squat"
        ),
        plan.Keyframe(q=q[-1], qd=np.zeros(4), velocity_tol=END_VELOCITY_TOL, time=float(t[-1]), name="stand"),
    )


def user_keyframes(user: sim.Model, expert_body: sim.Model, t, q):
    """The expert's squat identified on the expert's body, adapted to ``user`` (retarget)."""
    from muscleplan import pipeline, retarget

    # adapted with the start, so that the squat is judged as a keyframe passed on the way; the
    # start itself is then dropped: the plan starts from the user's own stance
    adapted = retarget.adapt(retarget.identify_keyframes(t, q, expert_body), user)
    start, *targets = adapted.targets
    names = {"deepest": "squat", "end": "stand"}
    keyframes = []
    for i, target in enumerate(targets):
        kf = pipeline.keyframe_from_target(target, last=i == len(targets) - 1)
        keyframes.append(dataclasses.replace(kf, name=names.get(target.name, target.name)))
    return tuple(keyframes), tuple(c for c in adapted.changes if c.target != start.name)


def demo_problem(model: sim.Model, *, expert_body=None, stance_deg=STANCE_DEG):
    """Standing (``stance_deg``) -> the expert's squat -> standing on ``model`` (plan it with the
    ``"default"`` search preset).

    With ``expert_body`` (the body the expert motion was recorded on) the keyframes are
    retargeted to ``model``; returns (problem, (t, q) of the expert, changes made)."""
    t, q, qd = expert_squat(stance_deg=stance_deg)
    changes = ()
    keyframes = squat_keyframes(t, q, qd)
    if expert_body is not None:
        keyframes, changes = user_keyframes(model, expert_body, t, q)
    from muscleplan.pipeline import expert_reference

    start = plan.standing_start(model, np.radians(np.asarray(stance_deg, float)))
    reference = expert_reference(t, q, 0.0, [(0.0, start.q), *((k.time, k.q) for k in keyframes)])
    problem = plan.Problem(model=model, start=start, keyframes=keyframes, reference=reference)
    return problem, (t, q), changes
