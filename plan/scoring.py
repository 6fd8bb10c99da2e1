"""The search's per-candidate scoring in one Warp kernel: the ``paper`` heuristic and the goal
test of every simulated candidate (issue 15: the CPU keeps a fast path of the search's work as
Warp kernels, not NumPy passes per expansion).

``Scorer(model, device)(goal, weights, q, qd)`` (or ``score(model, goal, weights, q, qd)`` once)
gives, per candidate state, what ``heuristics.paper_estimate`` and ``planner._Search.goal_met``
give (the seat condition aside: the caller checks it where a goal asks for one), from the same
formulas in float64: the chain's forward kinematics with the body Jacobians
(``sim.reference.kinematics``, a translating knee included), the gravity and inertia estimate with
its braking and balance terms, and the angle, segment-COM and velocity tolerances.
``tests/test_scoring.py`` holds it to the NumPy functions within 1e-12 (relative) on random
states of both presets; the search's plans are the same bit for bit.
"""

from __future__ import annotations

import numpy as np
import warp as wp

wp.set_module_options({"enable_backward": False})


@wp.func
def _rot(c: wp.float64, s: wp.float64, fx: wp.float64, fy: wp.float64):
    """(forward, along) in a frame tilted by phi (cos c, sin s) -> world (x, y)."""
    return fx * c + fy * s, -fx * s + fy * c


@wp.kernel
def _score(
    q: wp.array2d(dtype=wp.float64),
    qd: wp.array2d(dtype=wp.float64),
    link_next: wp.array2d(dtype=wp.float64),  # (4, 2)
    knee_shift: wp.array2d(dtype=wp.float64),  # (3, 2): c1, c2, c3
    body_link: wp.array(dtype=wp.int32),
    body_com: wp.array2d(dtype=wp.float64),  # (nbody, 2)
    body_mass: wp.array(dtype=wp.float64),
    free: wp.array(dtype=wp.float64),  # (4,) 1 free, 0 locked
    scalars: wp.array(dtype=wp.float64),  # the model's and the goal's numbers (``Scorer._goal_arrays``)
    goal_q: wp.array(dtype=wp.float64),
    goal_qd: wp.array(dtype=wp.float64),
    goal_com: wp.array2d(dtype=wp.float64),  # (nbody, 2)
    com_tol: wp.array(dtype=wp.float64),
    gravity_torque: wp.array(dtype=wp.float64),  # |torque holding the goal pose|, (4,)
    target_vel: wp.array2d(dtype=wp.float64),  # body COM velocities at the goal, (nbody, 2)
    h_out: wp.array(dtype=wp.float64),
    met_out: wp.array(dtype=wp.int32),
):
    n = wp.tid()
    ankle_height, gravity, foot_mass = scalars[0], scalars[1], scalars[2]
    foot_x, foot_y, heel_x, toe_x = scalars[3], scalars[4], scalars[5], scalars[6]
    w_torque_muscle, w_segment = scalars[7], scalars[8]
    brake_accel, min_torque, margin, gain = scalars[9], scalars[10], scalars[11], scalars[12]
    has_qd, angle_tol, velocity_tol = scalars[13], scalars[14], scalars[15]
    nbody = body_link.shape[0]
    zero = wp.float64(0.0)
    half = wp.float64(0.5)
    # link angles phi = S q and the world vector of each link (the shank's lengthened by the
    # translating knee's d(q_knee))
    q0, q1, q2, q3 = q[n, 0], q[n, 1], q[n, 2], q[n, 3]
    phi = wp.vec4d(q0, q0 - q1, q0 - q1 + q2, q0 - q1 + q2 + q3)
    k = q1
    sx = knee_shift[0, 0] * k + knee_shift[1, 0] * k * k + knee_shift[2, 0] * k * k * k
    sy = knee_shift[0, 1] * k + knee_shift[1, 1] * k * k + knee_shift[2, 1] * k * k * k
    dsx = knee_shift[0, 0] + wp.float64(2.0) * knee_shift[1, 0] * k + wp.float64(3.0) * knee_shift[2, 0] * k * k
    dsy = knee_shift[0, 1] + wp.float64(2.0) * knee_shift[1, 1] * k + wp.float64(3.0) * knee_shift[2, 1] * k * k
    segx = wp.vec4d(zero, zero, zero, zero)
    segy = wp.vec4d(zero, zero, zero, zero)
    jx = wp.vec4d(zero, zero, zero, zero)  # joint positions
    jy = wp.vec4d(ankle_height, zero, zero, zero)
    for li in range(4):
        add_x = zero
        add_y = zero
        if li == 0:
            add_x = sx
            add_y = sy
        wx, wy = _rot(wp.cos(phi[li]), wp.sin(phi[li]), link_next[li, 0] + add_x, link_next[li, 1] + add_y)
        segx[li] = wx
        segy[li] = wy
        if li < 3:
            jx[li + 1] = jx[li] + wx
            jy[li + 1] = jy[li] + wy
    slide_x, slide_y = _rot(wp.cos(phi[0]), wp.sin(phi[0]), dsx, dsy)
    # d phi_l / d q_j = S[l, j]: S = [[1,0,0,0],[1,-1,0,0],[1,-1,1,0],[1,-1,1,1]]
    torque_now = wp.vec4d(zero, zero, zero, zero)
    mass = foot_mass
    com_x = foot_mass * foot_x
    com_y = foot_mass * foot_y
    vcom_x = zero
    h_segment = zero
    com_ok = wp.int32(1)
    for b in range(nbody):
        link = body_link[b]
        cx, cy = _rot(wp.cos(phi[link]), wp.sin(phi[link]), body_com[b, 0], body_com[b, 1])
        px = jx[link] + cx
        py = jy[link] + cy
        # d p_b / d phi_l: perp of each link below the body's own, perp of its COM offset on it
        dx = wp.vec4d(zero, zero, zero, zero)  # by link
        dy = wp.vec4d(zero, zero, zero, zero)
        for li in range(4):
            if li < link:
                dx[li] = segy[li]
                dy[li] = -segx[li]
            elif li == link:
                dx[li] = cy
                dy[li] = -cx
        # to joints: column j = sum_l dphi_l S[l, j]
        jac_x = wp.vec4d(dx[0] + dx[1] + dx[2] + dx[3], -(dx[1] + dx[2] + dx[3]), dx[2] + dx[3], dx[3])
        jac_y = wp.vec4d(dy[0] + dy[1] + dy[2] + dy[3], -(dy[1] + dy[2] + dy[3]), dy[2] + dy[3], dy[3])
        if link >= 1:  # above the translating knee
            jac_x[1] = jac_x[1] + slide_x
            jac_y[1] = jac_y[1] + slide_y
        m = body_mass[b]
        vx = zero
        vy = zero
        for j in range(4):
            torque_now[j] = torque_now[j] + m * jac_y[j] * gravity
            vx = vx + jac_x[j] * qd[n, j]
            vy = vy + jac_y[j] * qd[n, j]
        ex = vx - target_vel[b, 0]
        ey = vy - target_vel[b, 1]
        gx = px - goal_com[b, 0]
        gy = py - goal_com[b, 1]
        distance = wp.sqrt(gx * gx + gy * gy)
        h_segment = h_segment + gravity * m * distance + half * m * (ex * ex + ey * ey)
        mass = mass + m
        com_x = com_x + m * px
        com_y = com_y + m * py
        vcom_x = vcom_x + m * vx
        if distance > com_tol[b]:
            com_ok = wp.int32(0)
    h_torque = zero
    h_brake = zero
    worst_angle = zero
    worst_velocity = zero
    for j in range(4):
        torque = wp.max(half * (wp.abs(torque_now[j]) + gravity_torque[j]), min_torque)
        error = goal_q[j] - q[n, j]
        h_torque = h_torque + free[j] * torque * wp.abs(error)
        worst_angle = wp.max(worst_angle, free[j] * wp.abs(error))
        if has_qd > zero:
            rel = qd[n, j] - goal_qd[j]
            worst_velocity = wp.max(worst_velocity, wp.abs(rel))
            stop = rel * rel / (wp.float64(2.0) * brake_accel)
            extra = stop
            if rel * error > zero:  # moving towards the goal: only the overshoot travels out and back
                extra = wp.max(stop - wp.abs(error), zero)
            h_brake = h_brake + free[j] * torque * extra * wp.float64(2.0)
    cxm = com_x / mass
    cym = com_y / mass
    capture = cxm + (vcom_x / mass) * wp.sqrt(wp.max(cym, wp.float64(1e-3)) / gravity)
    goal_x = foot_mass * foot_x
    for b in range(nbody):
        goal_x = goal_x + body_mass[b] * goal_com[b, 0]
    goal_x = goal_x / mass
    lo = wp.min(heel_x + margin, goal_x)
    hi = wp.max(toe_x - margin, goal_x)
    outside = wp.max(lo - capture, zero) + wp.max(capture - hi, zero)
    h_out[n] = w_torque_muscle * (h_torque + h_brake) + w_segment * h_segment + gain * mass * gravity * outside
    met = wp.int32(0)
    if worst_angle <= angle_tol and com_ok == 1 and (has_qd == zero or worst_velocity <= velocity_tol):
        met = wp.int32(1)
    met_out[n] = met


class Scorer:
    """``score`` for one model on one device, keeping the model's arrays and each goal's (the
    search scores thousands of batches against a handful of goals)."""

    def __init__(self, model, device: str = "cpu"):
        self.model, self.device = model, device
        f64 = wp.float64
        self._model = [
            wp.array(np.asarray(model.link_next, np.float64), dtype=f64, device=device),
            wp.array(np.asarray(model.knee_shift, np.float64).reshape(3, 2), dtype=f64, device=device),
            wp.array(np.asarray(model.body_link, np.int32), dtype=wp.int32, device=device),
            wp.array(np.asarray(model.body_com, np.float64), dtype=f64, device=device),
            wp.array(np.asarray(model.body_mass, np.float64), dtype=f64, device=device),
            wp.array((~np.asarray(model.joint_locked)).astype(np.float64), dtype=f64, device=device),
        ]
        self._goals: dict = {}  # id -> (goal, weights, arrays): the goal kept so its id stays its own

    def _goal_arrays(self, goal, weights, settings):
        entry = self._goals.get(id(goal))
        if entry is not None and entry[0] is goal and entry[1] == (weights, settings):
            return entry[2]
        from muscleplan import sim

        model, device, f64 = self.model, self.device, wp.float64
        brake_accel, min_torque, balance_margin, balance_gain = settings
        target_vel = np.zeros((model.nbody, 2))
        if goal.qd is not None:
            target_vel = np.einsum("bcj,j->bc", sim.kinematics(model, goal.q[None]).jacobian[0], goal.qd)
        scalars = np.array(
            [
                model.ankle_height, model.gravity, model.foot_mass, model.foot_com[0], model.foot_com[1],
                model.heel_x, model.toe_x, weights.torque + weights.muscle, weights.segment,
                brake_accel, min_torque, balance_margin, balance_gain,
                0.0 if goal.qd is None else 1.0, goal.angle_tol, goal.velocity_tol,
            ],
            dtype=np.float64,
        )  # fmt: skip
        com_tol = np.broadcast_to(np.asarray(goal.com_tol, np.float64), (model.nbody,))
        arrays = [
            wp.array(scalars, dtype=f64, device=device),
            wp.array(np.asarray(goal.q, np.float64), dtype=f64, device=device),
            wp.array(np.zeros(4) if goal.qd is None else np.asarray(goal.qd, np.float64), dtype=f64, device=device),
            wp.array(np.asarray(goal.com, np.float64), dtype=f64, device=device),
            wp.array(np.ascontiguousarray(com_tol), dtype=f64, device=device),
            wp.array(np.asarray(goal.gravity_torque, np.float64), dtype=f64, device=device),
            wp.array(target_vel, dtype=f64, device=device),
        ]
        if len(self._goals) > 64:
            self._goals.clear()
        self._goals[id(goal)] = (goal, (weights, settings), arrays)
        return arrays

    def __call__(self, goal, weights, q, qd, *, brake_accel=4.0, min_torque=None, balance_margin=0.04,
                 balance_gain=2.0):  # fmt: skip
        """(h (n,), met (n,) bool) of candidate states q, qd (n, 4): ``heuristics.paper_estimate``
        with these settings and ``planner._Search.goal_met`` without its seat condition."""
        from muscleplan.plan import heuristics

        min_torque = heuristics.MIN_TORQUE if min_torque is None else min_torque
        n = len(q)
        if n == 0:
            return np.zeros(0), np.zeros(0, bool)
        f64, device = wp.float64, self.device
        goal_arrays = self._goal_arrays(goal, weights, (brake_accel, min_torque, balance_margin, balance_gain))
        h = wp.empty(n, dtype=f64, device=device)
        met = wp.empty(n, dtype=wp.int32, device=device)
        wp.launch(
            _score,
            dim=n,
            inputs=[
                wp.array(np.ascontiguousarray(q, dtype=np.float64), dtype=f64, device=device),
                wp.array(np.ascontiguousarray(qd, dtype=np.float64), dtype=f64, device=device),
                *self._model[:6], goal_arrays[0], *goal_arrays[1:],
            ],
            outputs=[h, met],
            device=device,
        )  # fmt: skip
        return h.numpy(), met.numpy().astype(bool)


def score(model, goal, weights, q, qd, *, device: str = "cpu", **settings):
    """``Scorer(model, device)(goal, weights, q, qd, **settings)`` once."""
    return Scorer(model, device)(goal, weights, q, qd, **settings)
