"""Cost-to-go estimates h(S, goal) for the planner, vectorised over candidate states.

``energy_bound`` is admissible for the work cost: it never exceeds the true remaining cost
when the passive joint torques do no work (joints inside their ranges, zero joint damping).
Proof sketch: sum_i |f_i dl_i| >= |sum_i f_i dl_i| = |tau . qd| and sum_j |tau_j qd_j| >=
|tau . qd|, so the torque and muscle terms each integrate to at least |W_muscle| = |dE|;
sum_b |N_b . pdot_b| >= |d/dt (translational kinetic + potential energy)| integrates to at
least |dE_trans|. Hence h = (w_T + w_M) |dE| + w_N |dE_trans| <= g. (Tested on sampled plans.)

``paper_estimate`` is the seed paper's gravity-and-inertia estimate, not admissible: torque
terms |T_j| |dtheta_j| with T_j from gravity at the state and the goal, segment terms
m_b g |dp_b| plus the kinetic-energy change of each segment, and [beyond the paper] a
braking term: a joint whose stopping distance at ``brake_accel`` exceeds the distance left
(or that moves away from the goal) must travel the excess out and back, so the plan that
arrives too fast pays for it before it overshoots (method.md section 6, "Overshoot").

The segment term [beyond] counts each segment COM's distance |dp_b| from the goal's, what the
goal test checks, where the paper counts its height |dy_b| (the potential energy). With the
height alone a pose off horizontally by several tolerances looked nearly arrived: the demo
squat as markers with the paper's cost came back to standing with the knee 3.3 deg bent (the
head 6.2 cm off), scored about 1 J, and all 8 attempts of weighted A* spent their expansions
there (16,000 in all); with the distance the first attempt finds it (1,244 expansions).
"""

from __future__ import annotations

import dataclasses

import numpy as np
from muscleplan import sim
from muscleplan.sim import reference

MIN_TORQUE = 10.0
"""Floor of the per-joint torque scale [N·m] so joints with no gravity load still count."""


@dataclasses.dataclass(frozen=True)
class Goal:
    """A keyframe resolved on the planning body: targets and tolerances (SI)."""

    q: np.ndarray
    qd: np.ndarray | None
    com: np.ndarray
    """(nbody, 2) [m]"""
    angle_tol: float
    com_tol: np.ndarray
    """Per segment [m], (nbody,)."""
    velocity_tol: float
    gravity_torque: np.ndarray
    """|joint torque holding the goal pose| [N·m], (4,)."""
    energy: float
    """Mechanical energy at the goal (q, qd or 0) [J]."""
    energy_trans: float
    """Translational kinetic + potential energy at the goal [J]."""
    seat: str | None = None
    """``Keyframe.seat``: "on" / "off" / None."""


def mechanical_energy(model, q, qd, kin=None):
    """Total and translational (no rotational kinetic) mechanical energy [J], shapes (n,)
    (``kin``: ``sim.kinematics(model, q)`` when the caller has it)."""
    kin = sim.kinematics(model, q) if kin is None else kin
    vel = np.einsum("nbcj,nj->nbc", kin.jacobian, qd)
    trans_kinetic = 0.5 * np.einsum("b,nbc,nbc->n", model.body_mass, vel, vel)
    potential = model.gravity * kin.body_pos[..., 1] @ model.body_mass
    rot = 0.5 * (qd @ reference._S.T)[:, model.body_link] ** 2 @ model.body_inertia
    return trans_kinetic + potential + rot, trans_kinetic + potential


def energy_slack(model, goal_tol_com, goal_tol_vel, q):
    """Largest energy change that stays inside a goal's tolerances [J] (for admissibility
    with respect to the goal set, not only its centre)."""
    top = np.linalg.eigvalsh(sim.mass_matrix(model, q[None]))[0].max()
    # each segment's COM height may differ by its own tolerance
    potential = model.gravity * float(np.sum(model.body_mass * np.broadcast_to(goal_tol_com, model.body_mass.shape)))
    return potential + 0.5 * top * 4 * goal_tol_vel**2


def energy_bound(model, weights, goal: Goal, q, qd, *, slack: float = 0.0, kin=None):
    """(w_T + w_M) |E_goal - E| + w_N |E_trans,goal - E_trans|, minus ``slack`` [J], (n,)."""
    energy, trans = mechanical_energy(model, q, qd, kin)
    bound = (weights.torque + weights.muscle) * np.maximum(np.abs(goal.energy - energy) - slack, 0.0)
    bound += weights.segment * np.maximum(np.abs(goal.energy_trans - trans) - slack, 0.0)
    return bound


def paper_estimate(
    model,
    weights,
    goal: Goal,
    q,
    qd,
    *,
    brake_accel: float = 4.0,
    min_torque: float = MIN_TORQUE,
    balance_margin: float = 0.04,
    balance_gain: float = 2.0,
    kin=None,
):
    """The paper's gravity/inertia estimate plus the braking and balance terms [J], (n,).

    Balance term [beyond]: the capture point x_com + xdot_com sqrt(y_com / g) (where the COM
    would have to be stopped) closer than ``balance_margin`` [m] to the heel or the toe costs
    ``balance_gain`` M g per metre (the band widened to include the goal's own COM): rising
    from a squat then leans forward first, as people do.

    ``kin``: ``sim.kinematics(model, q)`` when the caller has it.
    """
    kin = sim.kinematics(model, q) if kin is None else kin
    # torque that holds q against gravity: -sum_b m_b J_b^T g (no solve needed)
    torque_now = np.abs(np.einsum("b,nbcj,c->nj", model.body_mass, kin.jacobian, [0.0, -model.gravity]))
    torque = np.maximum(0.5 * (torque_now + goal.gravity_torque), min_torque)
    error = goal.q - q
    free = ~model.joint_locked
    h_torque = (torque * np.abs(error))[:, free].sum(1)
    vel = np.einsum("nbcj,nj->nbc", kin.jacobian, qd)
    target_vel = (
        0.0 if goal.qd is None else np.einsum("bcj,j->bc", sim.kinematics(model, goal.q[None]).jacobian[0], goal.qd)
    )
    # m_b g times each segment COM's distance from the goal's: its height alone (the paper's
    # potential-energy change) left a pose off horizontally by several tolerances nearly arrived
    distance = np.linalg.norm(kin.body_pos - goal.com[None], axis=-1)
    h_segment = model.gravity * distance @ model.body_mass
    h_segment += 0.5 * np.einsum("b,nbc->n", model.body_mass, (vel - target_vel) ** 2)
    h_brake = 0.0
    if goal.qd is not None:  # a goal that fixes velocity must be arrived at, not run through
        rel_vel = qd - goal.qd
        stop = rel_vel**2 / (2.0 * brake_accel)
        toward = rel_vel * error > 0
        extra = np.where(toward, np.maximum(stop - np.abs(error), 0.0), stop) * 2.0
        h_brake = (torque * extra)[:, free].sum(1)
    mass = model.body_mass.sum() + model.foot_mass
    com = (np.einsum("b,nbc->nc", model.body_mass, kin.body_pos) + model.foot_mass * model.foot_com) / mass
    com_vel = np.einsum("b,nbc->nc", model.body_mass, vel) / mass
    capture = com[:, 0] + com_vel[:, 0] * np.sqrt(np.maximum(com[:, 1], 1e-3) / model.gravity)
    # the band never excludes the goal's own COM (a keyframe may sit close to the heel)
    goal_x = (model.body_mass @ goal.com[:, 0] + model.foot_mass * model.foot_com[0]) / mass
    lo = min(model.heel_x + balance_margin, goal_x)
    hi = max(model.toe_x - balance_margin, goal_x)
    outside = np.maximum(lo - capture, 0.0) + np.maximum(capture - hi, 0.0)
    h_balance = balance_gain * mass * model.gravity * outside
    return (weights.torque + weights.muscle) * (h_torque + h_brake) + weights.segment * h_segment + h_balance
