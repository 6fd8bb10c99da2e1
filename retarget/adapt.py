"""Adaptation: the expert's keyframes made reachable and balanced on the user's body."""

from __future__ import annotations

import math

import numpy as np

import sim
from sim import whole_body_com
from retarget.types import Change, Retargeted, Target


def adapt(targets, user: sim.Model, *, balance_margin: float = 0.02) -> Retargeted:
    """Carry the expert's joint angles over to ``user`` and repair what the body cannot do.

    1. Angles outside the user's ranges are set to the nearest limit (and held there).
    2. If the whole-body COM is then not over the foot (heel + margin .. toe - margin), the
       other joints move as little as possible (least squares in angle) to bring it back.
    Segment COMs are recomputed on the user's body. Every change is recorded with its reason.
    """
    out, changes = [], []
    lo_x, hi_x = user.heel_x + balance_margin, user.toe_x - balance_margin
    for target in targets:
        q = target.q.copy()
        clamped = np.zeros(4, bool)
        for j, name in enumerate(sim.JOINT_NAMES):
            limited = min(max(q[j], user.joint_min[j]), user.joint_max[j])
            if limited != q[j]:
                changes.append(Change(target.name, name, float(q[j]), float(limited),
                                      f"outside the user's range {math.degrees(user.joint_min[j]):.0f}.."
                                      f"{math.degrees(user.joint_max[j]):.0f} deg"))
                q[j], clamped[j] = limited, True
        com_x = whole_body_com(user, q[None])[0, 0]
        if not lo_x <= com_x <= hi_x:
            fixed = q.copy()
            q = sim.rebalance_pose(user, q, ~clamped & ~user.joint_locked, lo_x, hi_x)
            new_x = whole_body_com(user, q[None])[0, 0]
            for j, name in enumerate(sim.JOINT_NAMES):
                if abs(q[j] - fixed[j]) > 1e-9:
                    changes.append(Change(target.name, name, float(fixed[j]), float(q[j]),
                                          f"balance: whole-body COM at x = {com_x:+.3f} m was not over the foot "
                                          f"({lo_x:+.3f}..{hi_x:+.3f} m); now {new_x:+.3f} m"))
        qd = target.qd.copy()
        qd[clamped] = 0.0
        com = sim.kinematics(user, q[None]).body_pos[0]
        out.append(Target(target.name, target.time, target.frame, q, qd, com))
    return Retargeted(tuple(out), tuple(changes))


def retarget(targets, user: sim.Model, **options) -> Retargeted:
    """Identification's targets (on the expert's body) -> adapted targets on ``user``."""
    return adapt(targets, user, **options)
