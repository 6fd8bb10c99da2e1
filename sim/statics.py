"""Static poses: the activations that hold a pose at rest (used for start states)."""

from __future__ import annotations

import numpy as np
from muscleplan.sim import reference
from muscleplan.sim.types import Model


def gravity_torque(model: Model, q) -> np.ndarray:
    """Joint torques that hold the chain still at q against gravity and the passive joint
    torques [N·m], shape (nbatch, 4) (zero on locked joints)."""
    q = np.atleast_2d(np.asarray(q, dtype=np.float64))
    qd = np.zeros_like(q)
    qdd, _ = reference.forward_dynamics(model, q, qd, reference.limit_torque(model, q, qd))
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
