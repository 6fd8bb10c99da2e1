"""Keyframe identification in the expert motion (method.md section 6, "Identification")."""

from __future__ import annotations

import numpy as np
from muscleplan import sim
from muscleplan.errors import InputError
from muscleplan.retarget.types import Target
from muscleplan.sim import whole_body_com


def identify_keyframes(time, q, model: sim.Model, *, times=None, extrema: bool = False) -> list[Target]:
    """Keyframes of an expert motion (time (T,) [s], q (T, 4) [rad]) on ``model``'s body.

    Automatic (``times`` None): the start, the lowest point of the whole-body COM and the end;
    with ``extrema`` also every other local extremum of COM height that stands out by more
    than 2 cm. Given ``times`` [s]: the nearest frame to each. Velocities by central
    differences.
    """
    time = np.asarray(time, dtype=np.float64)
    q = np.asarray(q, dtype=np.float64)
    if time.ndim != 1 or q.shape != (len(time), 4) or len(time) < 3:
        raise InputError(f"expert motion: time {time.shape} and q {q.shape}: expected (T,) and (T, 4) with T >= 3")
    if not (np.all(np.isfinite(q)) and np.all(np.diff(time) > 0)):
        raise InputError("expert motion: angles must be finite and time strictly increasing")
    qd = np.gradient(q, time, axis=0)
    height = whole_body_com(model, q)[:, 1]
    if times is not None:
        frames = []
        for t in times:
            if not time[0] <= t <= time[-1]:
                raise InputError(f"keyframe time {t} s is outside the motion ({time[0]:.3f}..{time[-1]:.3f} s)")
            frames.append(int(np.argmin(np.abs(time - t))))
        names = [f"t={time[f]:.2f}s" for f in frames]
    else:
        frames = [0, int(np.argmin(height)), len(time) - 1]
        names = ["start", "deepest", "end"]
        if extrema:
            for f in range(1, len(time) - 1):
                local = (height[f] - height[f - 1]) * (height[f + 1] - height[f]) < 0
                prominent = abs(height[f] - height[frames[1]]) > 0.02 and abs(height[f] - height[0]) > 0.02
                if local and prominent and f not in frames:
                    frames.append(f)
                    names.append(f"extremum {time[f]:.2f}s")
        order = np.argsort(frames, kind="stable")
        frames, names = [frames[i] for i in order], [names[i] for i in order]
    com = sim.kinematics(model, q[frames]).body_pos
    return [
        Target(name, float(time[f]), f, q[f].copy(), qd[f].copy(), com[i])
        for i, (f, name) in enumerate(zip(frames, names))
    ]
