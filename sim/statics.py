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


def seat_under(
    model: Model,
    q,
    *,
    tissue: float = 0.08,
    depth: float = 0.7,
    stiffness: float = 5.0e4,
    damping: float = 3.0e3,
    friction: float = 0.6,
) -> Model:
    """``model`` with a seat under its thighs at the sitting pose ``q`` (e.g. a recording's first
    frame): the seat top ``tissue`` below the lower of the thigh's contact points (its axis at
    the hip centre and mid-thigh), its front edge 3 cm behind the knee, ``depth`` deep. At ``q``
    the body then touches the seat without load; it settles by a few millimetres under its weight."""
    q = np.atleast_2d(np.asarray(q, dtype=np.float64))[:1]
    kin = reference.kinematics(model, q)
    knee, hip = kin.joint_pos[0, 1], kin.joint_pos[0, 2]
    lowest = min((knee + share * (hip - knee))[1] for share in SEAT_POINTS)
    height = lowest - tissue
    if height <= 0.05:
        raise InputError(
            f"model {model.name!r}: the thighs at pose {np.degrees(q[0]).round(1).tolist()} deg are "
            f"{lowest:.3f} m above the floor, tissue {tissue} m: not a sitting pose (no room for a seat)"
        )
    seat = np.array([height, knee[0] - 0.03, depth, tissue, stiffness, damping, friction])
    return dataclasses.replace(model, seat=seat)
