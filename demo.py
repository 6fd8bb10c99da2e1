"""The built-in demo: an expert squat the package generates itself (no download)."""

from __future__ import annotations

import dataclasses

import numpy as np
from muscleplan import plan, sim

SQUAT_DEG = np.array([25.0, 100.0, 90.0, 10.0])
"""Deepest pose of the demo squat: dorsiflexion, knee, hip and trunk flexion [deg]."""


def expert_squat(duration: float = 3.0, rate: float = 100.0, depth_deg=SQUAT_DEG):
    """A smooth expert squat, standing -> squat -> standing, sampled at ``rate`` [Hz].

    Cosine profile in every joint; on the way up the hip flexes a little more (the trunk leans
    forward to keep the COM over the feet). Returns time [s] (T,), q [rad] (T, 4), qd [rad/s].
    """
    t = np.arange(0.0, duration + 1e-9, 1.0 / rate)
    s = 0.5 * (1.0 - np.cos(2.0 * np.pi * t / duration))
    q = np.radians(np.asarray(depth_deg, float))[None] * s[:, None]
    q[:, 2] += np.where(t > duration / 2, 0.1 * np.sin(np.pi * s), 0.0)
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

    targets = retarget.identify_keyframes(t, q, expert_body)[1:]  # the start is the user's own stance
    adapted = retarget.adapt(targets, user)
    names = {"deepest": "squat", "end": "stand"}
    keyframes = []
    for i, target in enumerate(adapted.targets):
        kf = pipeline.keyframe_from_target(target, last=i == len(adapted.targets) - 1)
        keyframes.append(dataclasses.replace(kf, name=names.get(target.name, target.name)))
    return tuple(keyframes), adapted.changes


def demo_problem(model: sim.Model, *, expert_body=None):
    """Standing -> the expert's squat -> standing on ``model`` (plan it with the ``"default"``
    search preset).

    With ``expert_body`` (the body the expert motion was recorded on) the keyframes are
    retargeted to ``model``; returns (problem, (t, q) of the expert, changes made)."""
    t, q, qd = expert_squat()
    changes = ()
    keyframes = squat_keyframes(t, q, qd)
    if expert_body is not None:
        keyframes, changes = user_keyframes(model, expert_body, t, q)
    from muscleplan.pipeline import expert_reference

    start = plan.standing_start(model)
    reference = expert_reference(t, q, 0.0, [(0.0, start.q), *((k.time, k.q) for k in keyframes)])
    problem = plan.Problem(model=model, start=start, keyframes=keyframes, reference=reference)
    return problem, (t, q), changes
