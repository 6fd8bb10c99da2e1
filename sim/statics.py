"""Static poses: the activations that hold a pose at rest (used for start states)."""

from __future__ import annotations

import dataclasses

import numpy as np
from muscleplan.errors import InputError
from muscleplan.sim import reference
from muscleplan.sim.types import SEAT_POINTS, Model


def gravity_torque(model: Model, q) -> np.ndarray:
    """Joint torques that hold the chain still at q against gravity and the passive joint
    torques (and a seat's push, with its sinkage at q) [N·m], shape (nbatch, 4) (zero on
    locked joints)."""
    q = np.atleast_2d(np.asarray(q, dtype=np.float64))
    qd = np.zeros_like(q)
    held = reference.limit_torque(model, q, qd) + reference.seat_reaction(model, q, qd).generalised
    qdd, _ = reference.forward_dynamics(model, q, qd, held)
    need = -(reference.mass_matrix(model, q) @ qdd[..., None])[..., 0]
    need[:, model.joint_locked] = 0.0
    return need


def hold_activations(model: Model, q, *, preference: float = 0.05, weight: float = 1e-3):
    """Activations in [0, 1] whose muscle torques hold pose q at rest (qdd = 0).

    Bounded least squares on tau(a) = sum_i r_ij (a_i F_lce F_max + F_pe) = gravity torque,
    with a weak pull (``weight``) towards ``preference`` that picks a mild co-contraction
    among the many solutions. Returns (activations (nmuscle,), residual torque [N·m] (4,)).
    """
    import scipy.optimize

    q = np.atleast_2d(np.asarray(q, dtype=np.float64))
    if q.shape != (1, 4):
        raise ValueError(f"hold_activations: q has shape {q.shape}, expected (4,) or (1, 4)")
    qd = np.zeros_like(q)
    need = gravity_torque(model, q)[0]
    zero = reference.muscle_force(model, q, qd, np.zeros((1, model.nmuscle)))[0]
    unit = reference.muscle_force(model, q, qd, np.ones((1, model.nmuscle)))[0] - zero
    free = ~model.joint_locked
    _, arm = reference.muscle_geometry(model, q)
    gain = (arm[0] * unit[:, None]).T[free]  # torque per unit activation at this pose
    target = (need - zero @ arm[0])[free]
    lhs = np.vstack([gain, weight * np.eye(model.nmuscle)])
    rhs = np.concatenate([target, np.full(model.nmuscle, weight * preference)])
    act = scipy.optimize.lsq_linear(lhs, rhs, bounds=(0.0, 1.0), tol=1e-12).x
    residual = np.zeros(4)
    residual[free] = gain @ act - target
    return act, residual


def whole_body_com(model: Model, q) -> np.ndarray:
    """Whole-body COM (foot included) [m], shape (T, 2)."""
    kin = reference.kinematics(model, np.atleast_2d(np.asarray(q, dtype=np.float64)))
    moving = np.einsum("b,tbc->tc", model.body_mass, kin.body_pos)
    return (moving + model.foot_mass * model.foot_com) / model.total_mass


def rebalance_pose(model: Model, q, free, lo_x: float, hi_x: float) -> np.ndarray:
    """The pose nearest q (least squares in the ``free`` joints, within the joint ranges) whose
    whole-body COM lies over lo_x..hi_x [m]. Raises ``ValueError`` if none is found."""
    import scipy.optimize

    q0 = np.asarray(q, dtype=np.float64)
    idx = np.flatnonzero(free)

    def full(x):
        out = q0.copy()
        out[idx] = x
        return out

    def com_x(x):
        return whole_body_com(model, full(x))[0, 0]

    if lo_x <= com_x(q0[idx]) <= hi_x or idx.size == 0:
        return q0.copy()
    constraints = [
        {"type": "ineq", "fun": lambda x: com_x(x) - lo_x},
        {"type": "ineq", "fun": lambda x: hi_x - com_x(x)},
    ]
    bounds = list(zip(model.joint_min[idx], model.joint_max[idx]))
    result = scipy.optimize.minimize(
        lambda x: np.sum((x - q0[idx]) ** 2),
        q0[idx],
        method="SLSQP",
        bounds=bounds,
        constraints=constraints,
        options={"ftol": 1e-12, "maxiter": 200},
    )
    if not lo_x - 1e-6 <= com_x(result.x) <= hi_x + 1e-6:
        raise ValueError(
            f"cannot bring the whole-body COM over the foot (x in {lo_x:+.3f}..{hi_x:+.3f} m) "
            f"from pose {np.degrees(q0).round(1).tolist()} deg within the joint ranges "
            f"(closest: x = {com_x(result.x):+.3f} m)"
        )
    return full(result.x)


SEAT_MAX_SINK = 0.03
"""[m] Deepest a settled seat (``settle_on_seat``) lets the thighs sink into it."""


SEAT_COP_MARGIN = 0.02
"""[m] How far inside the foot a settled seat keeps the feet's COP at the sitting pose."""
SEAT_FOOT_SHARE = 0.1
"""Least share of the body weight a settled seat leaves on the feet (sitting with the feet on the
floor: measured shares are 15-25 %)."""


PERCHED_FRONT = 0.5
"""Where a perched seat's front edge lies (``seat_under(perched=True)``), as a share of the way
from the hip centre to the thigh's front contact point (mid-thigh)."""


def seat_under(
    model: Model,
    q,
    *,
    tissue: float = 0.08,
    depth: float = 0.7,
    stiffness: float = 5.0e4,
    damping: float = 3.0e3,
    friction: float = 0.6,
    perched: bool = False,
) -> Model:
    """``model`` with a seat under its thighs at the sitting pose ``q`` (e.g. a recording's first
    frame): the seat top ``tissue`` below the lower of the thigh's contact points (its axis at
    the hip centre and mid-thigh), its front edge 3 cm behind the knee, ``depth`` deep. At ``q``
    the body then touches the seat without load; it settles by a few millimetres under its weight
    (``settle_on_seat`` finds where). ``perched``: the body sits on the front of the seat, on its
    buttocks alone: the seat top ``tissue`` below the hip centre and its front edge
    ``PERCHED_FRONT`` of the way to mid-thigh, so the thighs reach out over the edge (a thigh
    that slopes down to the knee, on a high seat or with the feet forward, cannot rest on a
    flat seat at both points)."""
    q = np.atleast_2d(np.asarray(q, dtype=np.float64))[:1]
    points, knee = _seat_points(model, q)
    hip = points[SEAT_POINTS.index(1.0)]
    if perched:
        front = max(points, key=lambda p: p[0])  # the contact point nearest the knee
        lowest, edge = hip[1], hip[0] + PERCHED_FRONT * (front[0] - hip[0])
    else:
        lowest, edge = min(p[1] for p in points), knee[0] - 0.03
    height = lowest - tissue
    if height <= 0.05:
        raise InputError(
            f"model {model.name!r}: the thighs at pose {np.degrees(q[0]).round(1).tolist()} deg are "
            f"{lowest:.3f} m above the floor, tissue {tissue} m: not a sitting pose (no room for a seat)"
        )
    seat = np.array([height, edge, depth, tissue, stiffness, damping, friction])
    return dataclasses.replace(model, seat=seat)


def _seat_points(model: Model, q) -> tuple[list[np.ndarray], np.ndarray]:
    """The thigh's seat contact points (``SEAT_POINTS``) at pose ``q`` [m], as (x, y), and the
    knee centre's."""
    kin = reference.kinematics(model, np.atleast_2d(np.asarray(q, dtype=np.float64))[:1])
    knee, hip = kin.joint_pos[0, 1], kin.joint_pos[0, 2]
    return [knee + share * (hip - knee) for share in SEAT_POINTS], knee


def _over_seat(model: Model, q) -> list[tuple[np.ndarray, bool]]:
    """Each contact point at pose ``q`` (``_seat_points``) and whether it lies over ``model``'s
    seat (between its rear and front edges)."""
    front, depth = model.seat[1], model.seat[2]
    return [(p, bool(front - depth <= p[0] <= front)) for p in _seat_points(model, q)[0]]


def seat_sink(model: Model, q) -> float:
    """How deep [m] the deepest of the thigh's contact points over ``model``'s seat lies in it
    at pose ``q`` (0 when none is: the seat carries nothing)."""
    height, tissue = model.seat[0], model.seat[3]
    return max([0.0, *(height + tissue - p[1] for p, over in _over_seat(model, q) if over)])


def perched(model: Model, q) -> bool:
    """True when at pose ``q`` only the hip centre's contact point lies over ``model``'s seat:
    the body sits on the front of the seat, its thighs out over the edge (``seat_under``)."""
    over = [o for _, o in _over_seat(model, q)]
    return bool(model.has_seat and over[SEAT_POINTS.index(1.0)] and not all(over))


SEAT_REST_SHORTFALL = 1e4 * 0.002**2
"""The most the thighs' best rest on the seat may miss its feet conditions by, in the cost of
``settle_on_seat`` (the feet's COP 2 mm outside its band), before perching is tried."""

SEAT_TILT = np.radians(6.0)
"""[rad] Most a settled sitting pose tilts the thighs from the recorded one (``settle_on_seat``)."""


def settle_on_seat(model: Model, q, **seat) -> tuple[Model, np.ndarray]:
    """A seat for sitting at ``q`` and the pose the body rests in on it: ``(model with the seat,
    q (4,))``. The thighs may tilt about the knee by up to ``SEAT_TILT`` (the trunk keeps its
    orientation) and sink up to ``SEAT_MAX_SINK`` into a seat placed by ``seat_under``, so that
    the muscles hold the pose at rest with the least effort (``hold_activations``), with the
    feet carrying at least ``SEAT_FOOT_SHARE`` of the weight and their COP ``SEAT_COP_MARGIN``
    inside the foot. (A level thigh loads both contact points alike, so an upright trunk over
    the hips needs the thighs to tip back a little, as a body settles into a chair.) Where no
    such rest exists with the thighs on the seat (thighs that slope down to the knee put the
    seat under mid-thigh alone, and the trunk tips back over it), the body perches on the front
    of the seat (``seat_under(perched=True)``) in the recorded pose, if that rests better."""
    import scipy.optimize

    q = np.asarray(q, dtype=np.float64).reshape(4)
    lo, hi = model.heel_x + SEAT_COP_MARGIN, model.toe_x - SEAT_COP_MARGIN
    weight = model.total_mass * model.gravity
    tilt = np.array([0.0, 1.0, -1.0, 0.0])

    def seated(x, perched):
        pose = np.clip(q + x[0] * tilt, model.joint_min, model.joint_max)
        touching = seat_under(model, pose, perched=perched, **seat)
        return dataclasses.replace(touching, seat=touching.seat + [x[1], 0, 0, 0, 0, 0, 0]), pose

    def terms(x, perched):
        """(effort and tilt, the rest's shortfall: feet COP outside, feet too light)."""
        chair, pose = seated(x, perched)
        act, residual = hold_activations(chair, pose)
        dyn = reference.dynamics(chair, pose[None], np.zeros((1, 4)), act[None])
        outside = max(lo - dyn.cop[0], dyn.cop[0] - hi, 0.0)
        light = max(SEAT_FOOT_SHARE - dyn.grf[0, 1] / weight, 0.0)  # the feet pressed down, not lifted
        return float(act @ act + 1e2 * residual @ residual + 0.1 * x[0] ** 2), 1e4 * (outside**2 + light**2)

    def cost(x):
        if abs(x[0]) > SEAT_TILT or not 0.0 <= x[1] <= SEAT_MAX_SINK:
            return 1e9
        return sum(terms(x, False))

    # the cost has several minima: a grid, then a local search from its best point
    grid = [(t, s) for t in np.linspace(-SEAT_TILT, SEAT_TILT, 7) for s in np.linspace(0.0, SEAT_MAX_SINK, 11)]
    start = min(grid, key=lambda x: cost(np.array(x)))
    best = scipy.optimize.minimize(
        cost,
        np.array(start),
        method="Nelder-Mead",
        options={
            "xatol": 1e-4,
            "fatol": 1e-7,
            "initial_simplex": [start, (start[0] + 0.01, start[1]), (start[0], start[1] + 0.001)],
        },
    )
    back = terms(best.x, False)
    if back[1] > SEAT_REST_SHORTFALL:
        # perched on the buttocks alone the seat meets the body where it sits: the recorded
        # pose, only the sink to find
        sink = scipy.optimize.minimize_scalar(
            lambda s: sum(terms((0.0, s), True)), bounds=(0.0, SEAT_MAX_SINK), method="bounded", options={"xatol": 1e-5}
        )
        if sink.fun < sum(back):
            return seated((0.0, sink.x), True)
    return seated(best.x, False)
