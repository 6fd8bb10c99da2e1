"""The built-in demo: an expert squat the package generates itself (no download)."""

from __future__ import annotations

import numpy as np

from muscleplan import plan
from muscleplan import sim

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
    return (
        plan.Keyframe(q=q[deepest], qd=qd[deepest], velocity_tol=0.3, time=float(t[deepest]), name="squat"),
        plan.Keyframe(q=q[-1], qd=np.zeros(4), velocity_tol=0.1, time=float(t[-1]), name="stand"),
    )


def user_keyframes(user: sim.Model, expert_body: sim.Model, t, q):
    """The expert's squat identified on the expert's body, adapted to ``user`` (retarget)."""
    from muscleplan import retarget

    targets = retarget.identify_keyframes(t, q, expert_body)[1:]  # the start is the user's own stance
    adapted = retarget.adapt(targets, user)
    names = {"deepest": "squat", "end": "stand"}
    keyframes = []
    for target in adapted.targets:
        end = target.name == "end"
        keyframes.append(
            plan.Keyframe(
                q=target.q,
                qd=np.zeros(4) if end else target.qd,
                com=target.com,
                time=target.time,
                name=names.get(target.name, target.name),
                velocity_tol=0.1 if end else 0.3,
            )
        )
    return tuple(keyframes), adapted.changes


def planning_problem(model: sim.Model, start, keyframes, *, device: str = "cpu", max_seconds: float = 120.0):
    """A planning problem with the settings the demo and ``muscleplan run`` use."""
    return plan.Problem(
        model=model,
        start=start,
        keyframes=tuple(keyframes),
        actions=plan.ActionSet(steps=(0.02, 0.05), sample=256),
        heuristic_weight=10.0,
        batch=4,
        children_per_expansion=32,
        device=device,
        attempts=5,
        budgets=plan.Budgets(max_expansions=10000, max_seconds=max_seconds),
    )


def demo_problem(model: sim.Model, *, device: str = "cpu", max_seconds: float = 120.0, expert_body=None):
    """Standing -> the expert's squat -> standing on ``model``, with the demo's search settings.

    With ``expert_body`` (the body the expert motion was recorded on) the keyframes are
    retargeted to ``model``; returns (problem, (t, q) of the expert, changes made)."""
    t, q, qd = expert_squat()
    changes = ()
    keyframes = squat_keyframes(t, q, qd)
    if expert_body is not None:
        keyframes, changes = user_keyframes(model, expert_body, t, q)
    problem = planning_problem(model, plan.standing_start(model), keyframes, device=device, max_seconds=max_seconds)
    return problem, (t, q), changes
