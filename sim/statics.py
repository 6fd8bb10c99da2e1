"""Static poses: the activations that hold a pose at rest (used for start states)."""

from __future__ import annotations

import numpy as np

from sim import reference
from sim.types import Model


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
    gain = (model.moment_arm * unit[:, None]).T[free]  # torque per unit activation
    target = (need - zero @ model.moment_arm)[free]
    lhs = np.vstack([gain, weight * np.eye(model.nmuscle)])
    rhs = np.concatenate([target, np.full(model.nmuscle, weight * preference)])
    act = scipy.optimize.lsq_linear(lhs, rhs, bounds=(0.0, 1.0), tol=1e-12).x
    residual = np.zeros(4)
    residual[free] = gain @ act - target
    return act, residual
