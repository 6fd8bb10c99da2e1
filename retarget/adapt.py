"""Adaptation: the expert's keyframes made reachable and balanced on the user's body."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from muscleplan import sim
from muscleplan.errors import InputError
from muscleplan.retarget.keyframes import lowpass
from muscleplan.retarget.types import Change, Retargeted
from muscleplan.sim import whole_body_com


def adapt(
    targets,
    user: sim.Model,
    *,
    balance_margin: float = 0.04,
    energy_ratio: bool = False,
    expert: sim.Model | None = None,
    motion=None,
    com_hz: float | None = None,
) -> Retargeted:
    """Carry the expert's joint angles over to ``user`` and repair what the body cannot do.

    1. Angles outside the user's ranges are set to the nearest limit (and held there).
    2. With ``energy_ratio`` (the paper's adaptation step, method.md section 6; needs the
       ``expert`` body): where step 1 changed a keyframe, the other joints move as little as
       possible so that the user's change of potential energy from standing, relative to
       standing (COM height drop / standing COM height), equals the expert's.
    3. If the whole-body COM, extrapolated for its speed at the target (``com_lead``; the COM
       itself at the first and the last target, where the plan is at rest), is then not over
       the foot (heel + margin .. toe - margin), the other joints move as little as possible
       (least squares in angle) to bring it back, a keyframe passed moving ``REBALANCE_INSIDE_M``
       inside that band (not for a seated target, ``seat`` "on": the seat carries it; at
       seat-off, ``seat`` "off", the hip and lumbar alone where they can, so that the thighs
       stay where they sat).
       The 4 cm default margin leaves room to arrive at the pose: a keyframe at rest right at
       the heel is reachable in statics but hardly in dynamics (planning failed far more often).
       With the expert's ``motion`` (time [s] (T,), q [rad] (T, 4), the frames the targets'
       ``frame`` counts), a keyframe passed between the first and the last is also judged by
       the COP that the recorded motion needs there, the COM less (y / g) x'' with x its
       horizontal path low-passed at ``com_hz`` [Hz] (the plan's ``BALANCE_COM_HZ``: the
       motion the plan follows is smoothed so) on the user's body (``cop_leads``): a squat's
       bottom, where the COM turns back, needs the COP ahead of it. Both must be over the foot.
       (OpenCap's IK squat with the chain summed from its recorded ankle: COM 0.185 m, its
       speed's extrapolation 0.170 m, inside the band, but the COP 0.225 m, past the toe at
       0.21 m; every plan from that pose lost its balance on the rise, and the search ran out.)
    Segment COMs are recomputed on the user's body. Every change is recorded with its reason.
    """
    if energy_ratio and expert is None:
        raise InputError("adapt: energy_ratio needs the expert's body (expert=...)")
    if motion is not None and com_hz is None:
        raise InputError("adapt: judging keyframes by the motion's COP needs its smoothing (com_hz=...)")
    out, changes = [], []
    lo_x, hi_x = user.heel_x + balance_margin, user.toe_x - balance_margin
    accelerating = None if motion is None else cop_leads(user, *motion, com_hz)
    for index, target in enumerate(targets):
        q = target.q.copy()
        clamped = np.zeros(4, bool)
        for j, name in enumerate(sim.JOINT_NAMES):
            limited = min(max(q[j], user.joint_min[j]), user.joint_max[j])
            if limited != q[j]:
                changes.append(
                    Change(
                        target.name,
                        name,
                        float(q[j]),
                        float(limited),
                        f"outside the user's range {math.degrees(user.joint_min[j]):.0f}.."
                        f"{math.degrees(user.joint_max[j]):.0f} deg",
                    )
                )
                q[j], clamped[j] = limited, True
        qd = target.qd.copy()
        qd[clamped] = 0.0
        # the plan starts and ends at rest: only the keyframes between are passed moving
        passed = 0 < index < len(targets) - 1
        lead = com_lead(user, q, qd) if passed else 0.0
        cop_lead = float(accelerating[target.frame]) if passed and accelerating is not None else None
        if energy_ratio and clamped.any():
            before = q.copy()
            free = ~clamped & ~user.joint_locked
            q = _match_energy_ratio(user, expert, target.q, q, free, lo_x - lead, hi_x - lead)
            ratio = _drop_ratio(expert, target.q)
            record(
                changes,
                target.name,
                before,
                q,
                f"energy ratio: COM height drop matched to the expert's {100 * ratio:.1f}% of standing COM height",
            )
        if target.seat != "on":  # a seat carries a seated pose
            # passed moving (but leaving a seat, its trunk's momentum carrying it): well inside
            inside = REBALANCE_INSIDE_M if passed and target.seat != "off" else 0.0
            q, moved = over_the_foot(user, target.name, q, lead, ~clamped, seat_off=target.seat == "off",
                                     balance_margin=balance_margin, cop_lead=cop_lead, inside=inside)  # fmt: skip
            changes += moved
        com = sim.kinematics(user, q[None]).body_pos[0]
        out.append(dataclasses.replace(target, q=q, qd=qd, com=com))
    return Retargeted(tuple(out), tuple(changes))


TRUNK_JOINTS = np.array([False, False, True, True])
"""Hip and lumbar: the joints that lean the trunk over the thighs."""

REBALANCE_INSIDE_M = 0.03
"""[m] A keyframe passed moving that must be moved to balance is brought this much further inside
the band than its edge (or to the band's middle, if narrower): on the edge its COP is left no room
for the plan's own dynamics. (OpenCap's five squats, ``tests/data/opencap-squats1``, with the
chain summed from the recorded ankle: repetition 5's bottom, moved onto the edge, was planned only
by the search, in 6.64 s against the expert's 1.67; moved 3 cm inside, its motion was followed, in
1.94 s, and the four others at 8-10% less effort.) Not seat-off, which the trunk's momentum
carries on (3 cm further, the synthetic rise's seat-off came 0.24 s early: its trunk leant
further), nor the start and the end, held at rest (Moco's squat pose, the start of its rise on
``moco-squat``, would turn 3 deg more)."""


BALANCE_REASON = "balance"
"""How the reason of a change that ``over_the_foot`` made begins (``Change.reason``): the pose
moved so that the body is balanced over the foot (``pipeline.rebalanced_velocity_free``)."""


def over_the_foot(
    user: sim.Model,
    name: str,
    q,
    lead: float,
    free,
    *,
    seat_off: bool = False,
    balance_margin: float = 0.04,
    cop_lead: float | None = None,
    inside: float = 0.0,
) -> tuple[np.ndarray, list]:
    """Pose q (target ``name``) with its whole-body COM, extrapolated by ``lead`` [m]
    (``com_lead``), over the foot (heel + margin .. toe - margin), and the COP its motion needs
    there, ``cop_lead`` [m] ahead of the COM (``cop_leads``; None: not judged), too. If it is
    not, the ``free`` joints move as little as possible (``sim.rebalance_pose``) to bring both
    ``inside`` [m] inside that band (at most to its middle; ``adapt`` asks ``REBALANCE_INSIDE_M``
    of a keyframe passed moving); with ``seat_off`` (a pose leaving a seat) the hip and lumbar
    alone where they can, so that the thighs stay where they sat. Returns the pose and
    the changes (none when it already is)."""
    lo_x, hi_x = user.heel_x + balance_margin, user.toe_x - balance_margin
    ahead = (lead,) if cop_lead is None else (lead, cop_lead)
    # the COM's own interval: both extrapolations over the foot (the middle if none can be)
    lo_com, hi_com = lo_x - min(ahead), hi_x - max(ahead)
    if lo_com > hi_com:
        lo_com = hi_com = 0.5 * (lo_com + hi_com)
    com_x = whole_body_com(user, q[None])[0, 0]
    if lo_com <= com_x <= hi_com:
        return q, []
    free = np.asarray(free, bool) & ~user.joint_locked
    inside = min(inside, 0.5 * (hi_com - lo_com))
    lo_com, hi_com = lo_com + inside, hi_com - inside
    if seat_off:
        try:
            after = sim.rebalance_pose(user, q, free & TRUNK_JOINTS, lo_com, hi_com)
        except ValueError:  # the trunk alone cannot: the legs too
            after = sim.rebalance_pose(user, q, free, lo_com, hi_com)
    else:
        after = sim.rebalance_pose(user, q, free, lo_com, hi_com)
    new_x = whole_body_com(user, after[None])[0, 0]
    worst = max(ahead, key=lambda d: max(lo_x - (com_x + d), (com_x + d) - hi_x))
    if cop_lead is not None and worst == cop_lead and cop_lead != lead:
        what = f"the COP its recorded motion needs there (the COM {com_x:+.3f} m, accelerating)"
    else:
        what = "whole-body COM" + (f" (extrapolated by {lead:+.3f} m for its speed)" if abs(lead) > 1e-4 else "")
    changes = []
    record(
        changes,
        name,
        q,
        after,
        f"{BALANCE_REASON}: {what} at x = {com_x + worst:+.3f} m was not over the foot "
        f"({lo_x:+.3f}..{hi_x:+.3f} m); now {new_x + worst:+.3f} m",
    )
    return after, changes


def cop_leads(model: sim.Model, time, q, com_hz: float) -> np.ndarray:
    """Per frame of the motion (time [s] (T,), q [rad] (T, 4)) on ``model``: how far ahead of
    the whole-body COM the COP it needs lies [m], -(y / g) x'' (inverted pendulum), with x the
    COM's horizontal path low-passed at ``com_hz`` and y its height."""
    time = np.asarray(time, dtype=np.float64)
    com = whole_body_com(model, np.asarray(q, dtype=np.float64))
    x = lowpass(time, com[:, 0], com_hz)
    return -com[:, 1] / model.gravity * np.gradient(np.gradient(x, time), time)


def com_lead(model: sim.Model, q, qd) -> float:
    """How far ahead of the whole-body COM its extrapolated position lies, v / omega_0 with
    omega_0 = sqrt(g / COM height) [m] (Hof et al. 2005, J Biomech 38:1): a body passing through a
    pose with the COM moving forward is balanced with the COM further back."""
    kin = sim.kinematics(model, np.asarray(q)[None])
    velocity = np.einsum("b,bj,j->", model.body_mass, kin.jacobian[0, :, 0], np.asarray(qd)) / model.total_mass
    height = whole_body_com(model, np.asarray(q)[None])[0, 1]
    return float(velocity / np.sqrt(model.gravity / max(height, 0.1)))


def record(changes, name, before, after, reason):
    """Append to ``changes`` one Change per joint that moved between ``before`` and ``after``."""
    for j, joint in enumerate(sim.JOINT_NAMES):
        if abs(after[j] - before[j]) > 1e-9:
            changes.append(Change(name, joint, float(before[j]), float(after[j]), reason))


def _drop_ratio(model: sim.Model, q) -> float:
    """(standing COM height - COM height at q) / standing COM height."""
    standing = whole_body_com(model, np.zeros((1, 4)))[0, 1]
    return float((standing - whole_body_com(model, np.asarray(q)[None])[0, 1]) / standing)


def _match_energy_ratio(user, expert, q_expert, q, free, lo_x, hi_x):
    """Least change of the free joints giving the expert's relative COM drop, COM over the foot."""
    import scipy.optimize

    idx = np.flatnonzero(free)
    if idx.size == 0:
        return q
    goal = _drop_ratio(expert, q_expert)

    def full(x):
        out = q.copy()
        out[idx] = x
        return out

    constraints = [
        {"type": "eq", "fun": lambda x: _drop_ratio(user, full(x)) - goal},
        {"type": "ineq", "fun": lambda x: whole_body_com(user, full(x)[None])[0, 0] - lo_x},
        {"type": "ineq", "fun": lambda x: hi_x - whole_body_com(user, full(x)[None])[0, 0]},
    ]
    result = scipy.optimize.minimize(
        lambda x: np.sum((x - q[idx]) ** 2),
        q[idx],
        method="SLSQP",
        bounds=list(zip(user.joint_min[idx], user.joint_max[idx])),
        constraints=constraints,
        options={"ftol": 1e-12, "maxiter": 300},
    )
    candidate = full(result.x)
    if abs(_drop_ratio(user, candidate) - goal) > 1e-4:
        raise InputError(
            f"energy ratio: cannot drop the COM by {100 * goal:.1f}% of standing height within the "
            f"user's ranges from {np.degrees(q).round(1).tolist()} deg"
        )
    return candidate


def retarget(targets, user: sim.Model, **options) -> Retargeted:
    """Identification's targets (on the expert's body) -> adapted targets on ``user``."""
    return adapt(targets, user, **options)
