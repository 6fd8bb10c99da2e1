"""Warp kernels of the batched simulator: scalar physics as ``@wp.func``, one rollout kernel.

One thread simulates one candidate for all its steps (the step loop is inside the kernel).
This is the CUDA kernel (and ``Simulator(lanes=1)`` on the CPU); the CPU's default kernel,
``sim.lanes``, runs the same equations on 8 or 16 candidates per thread in SIMD lanes.
Equations: method.md sections 4-5; the float64 oracle is ``sim.reference``.
"""

from __future__ import annotations

from typing import NamedTuple

import warp as wp
from muscleplan.sim.types import FLAG_BALANCE, FLAG_JOINT_LIMIT, FLAG_NONFINITE, SEAT_FRICTION_DAMPING, SEAT_POINTS

# Rollouts are never differentiated: skip adjoint code (smaller, faster to compile).
wp.set_module_options({"enable_backward": False})

_BALANCE = wp.constant(FLAG_BALANCE)
_JOINT_LIMIT = wp.constant(FLAG_JOINT_LIMIT)
_NONFINITE = wp.constant(FLAG_NONFINITE)
_SEAT_SHARE0 = wp.constant(SEAT_POINTS[0])
_SEAT_SHARE1 = wp.constant(SEAT_POINTS[1])
_SEAT_FRICTION = wp.constant(SEAT_FRICTION_DAMPING)


mat24 = wp.types.matrix(shape=(2, 4), dtype=wp.float32)
MAX_MUSCLES = 16
"""Muscles per model the kernel holds: activations and controls live in per-thread locals,
so the step loop reads no strided global memory (``Simulator`` checks the limit)."""
vec_muscles = wp.types.vector(length=MAX_MUSCLES, dtype=wp.float32)


MAX_BODIES = 8
"""Bodies per model the kernel holds (``Simulator`` checks the limit)."""

# Columns of ModelArrays.muscle_par: one row per muscle (units: sim.types.Model).
M_PENN_W = wp.constant(0)  # fibre width l_opt sin(alpha_0) [m] (0: no pennation)
M_FL_SCALE = wp.constant(1)  # DeGroote-Fregly: 1 / active force-length width scale
M_DAMPING = wp.constant(2)  # DeGroote-Fregly: fibre damping
M_L0 = wp.constant(3)  # linear paths: L(0) - l_tendon [m], then the fibre's projection is M_L0 - r . q
M_LTENDON = wp.constant(4)  # rigid tendon length [m]: the fibre's projection is L(q) - l_tendon
M_LOPT = wp.constant(5)
M_INV_WIDTH = wp.constant(6)  # 1 / l_cesh [1/m]
M_FMAX = wp.constant(7)
M_VSH = wp.constant(8)
M_VSHL = wp.constant(9)
M_VML = wp.constant(10)
M_VVM = wp.constant(11)
M_VER = wp.constant(12)
M_PE_RATE = wp.constant(13)  # k_pe / (eps0 l_opt) [1/m]
M_PE_NORM = wp.constant(14)  # 1 / (exp(k_pe) - 1)
M_ARM = wp.constant(16)  # linear paths: the constant moment arms r_i0..r_i3 [m], columns 16..19
MUSCLE_COLUMNS = 20
vec_muscle_row = wp.types.vector(length=MUSCLE_COLUMNS, dtype=wp.float32)
mat_muscles = wp.types.matrix(shape=(MAX_MUSCLES, MUSCLE_COLUMNS), dtype=wp.float32)
# Columns of a body row: link index (as a float), mass [kg], COM x, y in the link frame [m].
mat_bodies = wp.types.matrix(shape=(MAX_BODIES, 4), dtype=wp.float32)


@wp.struct
class ModelArrays:
    """The model on the device (float32), see ``sim.types.Model`` for units. Muscle and body
    counts are not here: they are compile-time constants of the kernel (``rollout_kernel``)."""

    gravity: float
    ankle_height: float
    heel_x: float
    toe_x: float
    foot_mass: float
    foot_com: wp.vec2
    joint_min: wp.vec4
    joint_max: wp.vec4
    joint_free: wp.vec4
    joint_damping: wp.vec4
    limit_stiffness: float
    limit_angle_scale: float
    limit_damping: float
    link_next: mat24
    """Next-joint vectors n_k of links 0..2 as columns [m] (column 3 zero), link frames."""
    link_moment: mat24
    """v_k = sum_{b on k} m_b com_b + (mass above link k) n_k as columns [kg·m], link frames."""
    link_diag: wp.vec4
    """M_phi[k, k] = sum_{b on k} (m_b |com_b|^2 + I_b) + (mass above k) |n_k|^2 [kg·m^2]."""
    total_mass: float
    """Mass of all moving bodies [kg]."""
    muscle_par: mat_muscles
    """One row per muscle, columns M_*, by value: on the GPU the kernel's parameters sit in
    constant memory, so the step loop reads no global memory for them (1.2x measured)."""
    body_par: mat_bodies
    muscle_rows: wp.array(dtype=vec_muscle_row)
    """The same rows in an array, for the CPU: reading a row of a by-value matrix copies the
    whole matrix in Warp's C++, which clang takes minutes to optimise away."""
    body_rows: wp.array(dtype=wp.vec4)
    tau_activation: float
    tau_deactivation: float
    activation_min: float
    path_coef: wp.array2d(dtype=float)
    """Each muscle's length polynomial, 7 x 7 square layout (``sim.paths.square``), one row per muscle."""
    path_info: wp.array(dtype=wp.vec3)
    """Per muscle: joint of x0, joint of x1, 1 if the path depends on two joints (as floats)."""
    knee_shift1: wp.vec2
    """Knee centre translation d(q) = c1 q + c2 q^2 + c3 q^3 in the shank frame [m/rad^k]
    (``sim.types.Model.knee_shift``); read only by kernels built with ``shifting``."""
    knee_shift2: wp.vec2
    knee_shift3: wp.vec2
    mass_above_knee: float
    """Mass of the bodies on the thigh and above [kg] (they ride on the moving knee centre)."""
    seat_box: wp.vec3
    """The seat (``sim.types.Model.seat``; kernels built with ``seated``): contact level
    (height + tissue), front edge x and back edge x [m]."""
    seat_spring: wp.vec3
    """Seat stiffness [N/m], damping [N·s/m] and friction coefficient [-]."""


# --- muscle curves (method.md section 4) ---------------------------------------------------


@wp.func
def force_length(l_ce: float, l_opt: float, inv_width: float):
    """F_lce = exp(-((l_ce - l_ce0) / l_cesh)^2), given inv_width = 1 / l_cesh."""
    x = (l_ce - l_opt) * inv_width
    return wp.exp(-x * x)


@wp.func
def max_velocity(a: float, f_lce: float, v_vm: float, v_er: float):
    """v_max = V_vm (1 - V_er (1 - a F_lce)) [m/s]."""
    return v_vm * (1.0 - v_er * (1.0 - a * f_lce))


@wp.func
def force_velocity(v: float, v_max: float, v_sh: float, v_shl: float, v_ml: float):
    """Hill-Stroeve F_vce; v > 0 is lengthening [m/s]."""
    if v <= -v_max:
        return 0.0
    if v > 0.0:
        c = v_sh * v_shl * v_max
        return (c + v_ml * v) / (c + v)
    return v_sh * (v_max + v) / (v_sh * v_max - v)


@wp.func
def passive_force(l_ce: float, l_opt: float, pe_rate: float, pe_norm: float):
    """Parallel-elastic force / F_max, (exp(k_pe eps / eps0) - 1) / (exp(k_pe) - 1), eps > 0;
    pe_rate = k_pe / (eps0 l_opt), pe_norm = 1 / (exp(k_pe) - 1)."""
    stretch = l_ce - l_opt
    if stretch <= 0.0:
        return 0.0
    return (wp.exp(pe_rate * stretch) - 1.0) * pe_norm


@wp.func
def limit_torque(q: float, qd: float, lo: float, hi: float, k: float, s: float, c: float):
    """Passive joint-limit torque: stiff exponential spring and damper past the range [N·m]."""
    if q > hi:
        return -k * (wp.exp((q - hi) / s) - 1.0) - c * qd
    if q < lo:
        return k * (wp.exp((lo - q) / s) - 1.0) - c * qd
    return 0.0


@wp.func
def horner7(coef: wp.array2d(dtype=float), i: int, row: int, x: float):
    """sum_k coef[i, 7 row + k] x^k and its derivative in x (Horner's rule, unrolled)."""
    g = float(0.0)
    gd = float(0.0)
    for k in range(7):
        gd = gd * x + g
        g = g * x + coef[i, 7 * row + 6 - k]
    return g, gd


@wp.func
def path_length(coef: wp.array2d(dtype=float), i: int, two_joints: int, x0: float, x1: float):
    """Muscle i's length polynomial L(x0, x1) and its partials: returns (L, dL/dx0, dL/dx1).

    ``coef`` holds each polynomial in a square 7 x 7 layout (row p0, column p1, zero-padded:
    ``sim.paths.square``), so every loop has a constant length and unrolls. One-joint paths
    (``two_joints`` = 0, the same for every thread) need row 0 only."""
    length, d1 = horner7(coef, i, 0, x1)
    d0 = float(0.0)
    if two_joints != 0:
        power = float(1.0)  # x0^p0
        dpower = float(0.0)  # d(x0^p0)/dx0
        for p0 in range(1, 7):
            dpower = dpower * x0 + power
            power = power * x0
            g, gd = horner7(coef, i, p0, x1)
            length += power * g
            d1 += power * gd
            d0 += dpower * g
    return wp.vec3(length, d0, d1)


@wp.func
def unit(j: int, k: int):
    """1 where joint index j is k, else 0 (moment arms without indexing a vector by a variable,
    which would put it in local memory on the GPU)."""
    return wp.where(j == k, 1.0, 0.0)


# DeGroote et al. (2016) curve constants, as OpenSim's DeGrooteFregly2016Muscle (sim.reference).
@wp.func
def dgf_bump(x: float, b1: float, b2: float, b3: float, b4: float):
    s = b3 + b4 * x
    d = x - b2
    return b1 * wp.exp(-0.5 * d * d / (s * s))


@wp.func
def dgf_active(norm_length: float, inv_scale: float):
    """Active force-length multiplier, widened about its peak by 1 / inv_scale."""
    x = (norm_length - 1.0) * inv_scale + 1.0
    return (
        dgf_bump(x, 0.8150671134243542, 1.055033428970575, 0.162384573599574, 0.063303448465465)
        + dgf_bump(x, 0.433004984392647, 0.716775413397760, -0.029947116970696, 0.200356847296188)
        + dgf_bump(x, 0.1, 1.0, 0.353553390593274, 0.0)
    )


@wp.func
def dgf_velocity(norm_velocity: float):
    """Force-velocity multiplier d1 asinh(d2 v + d3) + d4 (asinh by its odd symmetry, so that
    float32 keeps its precision for large negative arguments)."""
    y = -8.149 * norm_velocity - 0.374
    ay = wp.abs(y)
    magnitude = wp.log(ay + wp.sqrt(ay * ay + 1.0))
    if y < 0.0:
        magnitude = -magnitude
    return -0.3211346127989808 * magnitude + 0.8825327733249912


# --- rigid chain ---------------------------------------------------------------------------


@wp.func
def rotate(phi_cos: float, phi_sin: float, v: wp.vec2):
    """(forward, along) in a frame tilted by phi -> world (x, y)."""
    return wp.vec2(v[0] * phi_cos + v[1] * phi_sin, -v[0] * phi_sin + v[1] * phi_cos)


@wp.func
def solve_spd4(m: wp.mat44, b: wp.vec4):
    """Solve m x = b for a symmetric positive-definite 4x4 m by Cholesky (m = L L^T).

    Works with the reciprocal diagonal d_k = 1 / L_kk (one reciprocal square root each), so
    the serial chain has no divisions: it is the kernel's critical path on the GPU."""
    d0 = 1.0 / wp.sqrt(m[0, 0])
    l10 = m[1, 0] * d0
    l20 = m[2, 0] * d0
    l30 = m[3, 0] * d0
    d1 = 1.0 / wp.sqrt(m[1, 1] - l10 * l10)
    l21 = (m[2, 1] - l20 * l10) * d1
    l31 = (m[3, 1] - l30 * l10) * d1
    d2 = 1.0 / wp.sqrt(m[2, 2] - l20 * l20 - l21 * l21)
    l32 = (m[3, 2] - l30 * l20 - l31 * l21) * d2
    d3 = 1.0 / wp.sqrt(m[3, 3] - l30 * l30 - l31 * l31 - l32 * l32)
    y0 = b[0] * d0
    y1 = (b[1] - l10 * y0) * d1
    y2 = (b[2] - l20 * y0 - l21 * y1) * d2
    y3 = (b[3] - l30 * y0 - l31 * y1 - l32 * y2) * d3
    x3 = y3 * d3
    x2 = (y2 - l32 * x3) * d2
    x1 = (y1 - l21 * x2 - l31 * x3) * d1
    x0 = (y0 - l10 * x1 - l20 * x2 - l30 * x3) * d0
    return wp.vec4(x0, x1, x2, x3)


@wp.func
def perp(v: wp.vec2):
    """d R(phi) v / d phi = (v_y, -v_x) for our forward-tilt angle phi."""
    return wp.vec2(v[1], -v[0])


@wp.func
def cross(a: wp.vec2, b: wp.vec2):
    return a[0] * b[1] - a[1] * b[0]


@wp.func
def rotate_columns(cosp: wp.vec4, sinp: wp.vec4, local: mat24):
    """Column k of ``local`` (a link-frame vector of link k) rotated into the world."""
    out = mat24(0.0)
    for k in range(4):
        out[0, k] = local[0, k] * cosp[k] + local[1, k] * sinp[k]
        out[1, k] = -local[0, k] * sinp[k] + local[1, k] * cosp[k]
    return out


@wp.func
def chain_mass_matrix(w: mat24, u: mat24, diag: wp.vec4):
    """M_phi of the planar chain: M_lm = w_l . u_m for l < m, constant diagonal.

    Turning link l moves every body above it like a point on link l's far joint, so the
    coupling with link m > l is w_l . sum_{b above m-1} m_b d_mb = w_l . u_m.
    """
    mass = wp.mat44(0.0)
    for l in range(4):
        mass[l, l] = diag[l]
        for m in range(l + 1, 4):
            value = w[0, l] * u[0, m] + w[1, l] * u[1, m]
            mass[l, m] = value
            mass[m, l] = value
    return mass


@wp.func
def chain_gravity_force(u: mat24, gravity: float):
    """Q_l = sum_b m_b g_vec . perp(d_lb) = g (u_l)_x: gravity's moment about joint l."""
    return gravity * wp.vec4(u[0, 0], u[0, 1], u[0, 2], u[0, 3])


@wp.func
def chain_centripetal_force(w: mat24, u: mat24, phid: wp.vec4):
    """Q_l = -sum_{m>l} phid_m^2 (w_l x u_m) - sum_{m<l} phid_m^2 (u_l x w_m)."""
    out = wp.vec4(0.0)
    for l in range(4):
        total = float(0.0)
        for m in range(4):
            sq = phid[m] * phid[m]
            if m > l:
                total -= sq * cross(wp.vec2(w[0, l], w[1, l]), wp.vec2(u[0, m], u[1, m]))
            elif m < l:
                total -= sq * cross(wp.vec2(u[0, l], u[1, l]), wp.vec2(w[0, m], w[1, m]))
        out[l] = total
    return out


@wp.func
def knee_centre(model: ModelArrays, x: float):
    """The knee centre's shift d(x), d'(x) and d''(x) in the shank frame at knee angle x."""
    c1, c2, c3 = model.knee_shift1, model.knee_shift2, model.knee_shift3
    return (c1 + (c2 + c3 * x) * x) * x, c1 + (2.0 * c2 + 3.0 * c3 * x) * x, 2.0 * c2 + 6.0 * c3 * x


@wp.func
def seat_push(model: ModelArrays, point: wp.vec2, vel: wp.vec2):
    """The seat's force on a thigh point (zero off the seat): N = max(k pen - c v_y, 0) where the
    point is sunk pen > 0 below the contact level over the seat, friction -c_f v_x within mu N."""
    pen = model.seat_box[0] - point[1]
    normal = float(0.0)
    if pen > 0.0 and point[0] <= model.seat_box[1] and point[0] >= model.seat_box[2]:
        normal = wp.max(model.seat_spring[0] * pen - model.seat_spring[1] * vel[1], 0.0)
    limit = model.seat_spring[2] * normal
    return wp.vec2(wp.clamp(-_SEAT_FRICTION * vel[0], -limit, limit), normal)


@wp.func
def fold_locked(mass: wp.mat44, rhs: wp.vec4, free: wp.vec4):
    """Merge each locked joint's outer link into the link below (distal to proximal order
    reversed, so chains of locked joints fold correctly); the outer link gets an identity row."""
    for jj in range(3):
        j = 3 - jj
        if free[j] == 0.0:
            for i in range(4):
                mass[j - 1, i] = mass[j - 1, i] + mass[j, i]
            for i in range(4):
                mass[i, j - 1] = mass[i, j - 1] + mass[i, j]
            rhs[j - 1] = rhs[j - 1] + rhs[j]
            for i in range(4):
                mass[j, i] = 0.0
                mass[i, j] = 0.0
            mass[j, j] = 1.0
            rhs[j] = 0.0
    return mass, rhs


@wp.func
def muscle_param_by_value(model: ModelArrays, i: int, column: int):
    """Muscle i's parameter ``column`` from the by-value matrix (CUDA: constant memory).

    Read at each use, not a row at a time: a row read keeps all of a muscle's parameters live
    in registers (138 per thread against 128 for sm_90, measured in the compiled cubin), which
    costs a quarter of the warps per SM at 128 threads per block."""
    return model.muscle_par[i, column]


@wp.func
def muscle_param_array(model: ModelArrays, i: int, column: int):
    """The same from the array (CPU): clang takes minutes over the by-value form's copies."""
    return model.muscle_rows[i][column]


@wp.func
def body_param_by_value(model: ModelArrays, b: int, column: int):
    return model.body_par[b, column]


@wp.func
def body_param_array(model: ModelArrays, b: int, column: int):
    return model.body_rows[b][column]


class Variant(NamedTuple):
    """The compile-time options a rollout kernel is specialised for (``model_variant``); each is
    a ``wp.static`` branch, so a model pays only for what it uses (registers on the GPU)."""

    linear: bool = False
    dgf: bool = False
    pennated: bool = False
    shifting: bool = False
    seated: bool = False


PLAIN = Variant()
"""Every option off (the default kernel)."""


def _make_rollout(nmuscle: int, nbody: int, by_value: bool, variant: Variant):
    """The rollout kernel function for a model with ``nmuscle`` muscles and ``nbody`` bodies;
    ``by_value``: read muscle and body rows from the by-value matrices (CUDA) or the arrays (CPU).
    ``variant`` (``Variant``): ``linear``: every path is of order 1 (constant moment arms, the paper's pulleys), read as
    L(q) = L(0) - r . q from the muscle rows instead of evaluating the polynomials. ``dgf``: the
    DeGroote-Fregly curves instead of Hill-Stroeve's. ``pennated``: some muscle has a pennation
    angle (otherwise the fibre is the path minus the tendon). ``shifting``: the knee centre
    translates with the knee angle (``sim.types.Model.knee_shift``; the extra terms are derived in
    ``sim.reference.kinematics``). ``seated``: the model has a seat (``sim.reference.seat_reaction``).

    The counts are compile-time constants (closure values), so the muscle and body loops are
    unrolled: the independent per-muscle chains then overlap, and per-thread activations live
    in registers rather than local memory on the GPU.
    """

    linear, dgf, pennated, shifting, seated = variant  # closure constants of the kernel
    par = muscle_param_by_value if by_value else muscle_param_array
    body_value = body_param_by_value if by_value else body_param_array

    def _rollout(
        model: ModelArrays,
        q_start: wp.array(dtype=wp.vec4),
        qd_start: wp.array(dtype=wp.vec4),
        act_start: wp.array2d(dtype=float),
        control: wp.array3d(dtype=float),
        steps: int,
        dt: float,
        activation_dynamics: int,
        record_every: int,
        offset: int,
        # outputs
        q_out: wp.array(dtype=wp.vec4),
        qd_out: wp.array(dtype=wp.vec4),
        act_out: wp.array2d(dtype=float),
        work_out: wp.array(dtype=wp.vec4),
        margin_out: wp.array(dtype=float),
        flags_out: wp.array(dtype=int),
        seat_out: wp.array(dtype=float),
        traj_q: wp.array2d(dtype=wp.vec4),
        traj_qd: wp.array2d(dtype=wp.vec4),
        traj_act: wp.array3d(dtype=float),
    ):
        tid = wp.tid() + offset
        q = q_start[tid]
        qd = qd_start[tid]
        act = vec_muscles(0.0)
        excitation = vec_muscles(0.0)
        for i in range(nmuscle):
            act[i] = act_start[tid, i]
        per_segment = steps // control.shape[1]
        gravity = wp.vec2(0.0, -model.gravity)
        work = wp.vec4(0.0)
        margin = float(1.0e30)
        flags = int(0)
        seat_last = float(0.0)
        for step in range(steps):
            segment = step // per_segment
            # 1. activations used this step (excitation -> activation when switched on)
            effort = float(0.0)
            # 2-3. muscle lengths, forces and joint torques
            torque = wp.vec4(0.0)
            muscle_power = float(0.0)
            if step % per_segment == 0:
                for i in range(nmuscle):
                    excitation[i] = wp.clamp(control[tid, segment, i], 0.0, 1.0)
            for i in range(nmuscle):
                a = excitation[i]
                if activation_dynamics != 0:
                    a = act[i]
                    time_constant = model.tau_deactivation
                    if excitation[i] > a:
                        time_constant = model.tau_activation
                    act[i] = wp.clamp(a + dt * (excitation[i] - a) / time_constant, model.activation_min, 1.0)
                else:
                    act[i] = a
                effort += a * a
                # path: length L(q) and moment arms r = -dL/dq from the polynomial
                r = wp.vec4(0.0)
                along = float(0.0)  # the fibre's projection on the path, L(q) - l_tendon
                if wp.static(linear):
                    r = wp.vec4(
                        par(model, i, M_ARM),
                        par(model, i, M_ARM + 1),
                        par(model, i, M_ARM + 2),
                        par(model, i, M_ARM + 3),
                    )
                    along = par(model, i, M_L0) - wp.dot(r, q)
                else:
                    info = model.path_info[i]
                    j0 = int(info[0])
                    j1 = int(info[1])
                    x0 = q[0] * unit(j0, 0) + q[1] * unit(j0, 1) + q[2] * unit(j0, 2) + q[3] * unit(j0, 3)
                    x1 = q[0] * unit(j1, 0) + q[1] * unit(j1, 1) + q[2] * unit(j1, 2) + q[3] * unit(j1, 3)
                    geometry = path_length(model.path_coef, i, int(info[2]), x0, x1)
                    d0 = geometry[1]
                    d1 = geometry[2]
                    r = -wp.vec4(
                        d0 * unit(j0, 0) + d1 * unit(j1, 0),
                        d0 * unit(j0, 1) + d1 * unit(j1, 1),
                        d0 * unit(j0, 2) + d1 * unit(j1, 2),
                        d0 * unit(j0, 3) + d1 * unit(j1, 3),
                    )
                    along = geometry[0] - par(model, i, M_LTENDON)
                rate = -wp.dot(r, qd)
                # rigid tendon: the fibre keeps its width l_opt sin(alpha_0) (parameters read
                # where they are used, see muscle_param_by_value)
                width = par(model, i, M_PENN_W)
                l_ce = along
                cos_alpha = float(1.0)
                if wp.static(pennated):
                    if width > 0.0:
                        l_ce = wp.sqrt(along * along + width * width)
                        cos_alpha = along / l_ce
                v_ce = rate * cos_alpha
                f_pe = passive_force(l_ce, par(model, i, M_LOPT), par(model, i, M_PE_RATE), par(model, i, M_PE_NORM))
                f = float(0.0)
                if wp.static(dgf):
                    v_norm = v_ce / par(model, i, M_VVM)
                    f_act = (
                        a * dgf_active(l_ce / par(model, i, M_LOPT), par(model, i, M_FL_SCALE)) * dgf_velocity(v_norm)
                    )
                    f = par(model, i, M_FMAX) * (f_act + f_pe + par(model, i, M_DAMPING) * v_norm) * cos_alpha
                else:
                    f_lce = force_length(l_ce, par(model, i, M_LOPT), par(model, i, M_INV_WIDTH))
                    v_max = max_velocity(a, f_lce, par(model, i, M_VVM), par(model, i, M_VER))
                    f_vce = force_velocity(
                        v_ce, v_max, par(model, i, M_VSH), par(model, i, M_VSHL), par(model, i, M_VML)
                    )
                    f = par(model, i, M_FMAX) * (a * f_lce * f_vce + f_pe) * cos_alpha
                torque += r * f
                muscle_power += wp.abs(f * rate)
            passive = wp.vec4(0.0)
            for j in range(4):
                passive[j] = (
                    limit_torque(
                        q[j],
                        qd[j],
                        model.joint_min[j],
                        model.joint_max[j],
                        model.limit_stiffness,
                        model.limit_angle_scale,
                        model.limit_damping,
                    )
                    - model.joint_damping[j] * qd[j]
                )
            # 4. kinematics: link orientations, rotated link vectors w_k and moments u_k = R v_k
            phi = wp.vec4(q[0], q[0] - q[1], q[0] - q[1] + q[2], q[0] - q[1] + q[2] + q[3])
            phid = wp.vec4(qd[0], qd[0] - qd[1], qd[0] - qd[1] + qd[2], qd[0] - qd[1] + qd[2] + qd[3])
            cosp = wp.vec4(wp.cos(phi[0]), wp.cos(phi[1]), wp.cos(phi[2]), wp.cos(phi[3]))
            sinp = wp.vec4(wp.sin(phi[0]), wp.sin(phi[1]), wp.sin(phi[2]), wp.sin(phi[3]))
            w = rotate_columns(cosp, sinp, model.link_next)
            u = rotate_columns(cosp, sinp, model.link_moment)
            diag = model.link_diag
            # 4b. a translating knee centre: the shank's link vector is n_0 + d(q_knee), and the
            #     bodies above also move along D = R d' with the knee angle, with acceleration
            #     centre_acc = 2 phid_0 qd_knee perp(D) + R d'' qd_knee^2 at qdd = 0.
            slide = wp.vec2(0.0)
            centre_acc = wp.vec2(0.0)
            m_up = model.mass_above_knee
            if wp.static(shifting):
                shift, dshift, ddshift = knee_centre(model, q[1])
                shift_w = rotate(cosp[0], sinp[0], shift)
                slide = rotate(cosp[0], sinp[0], dshift)
                centre_acc = perp(slide) * (2.0 * phid[0] * qd[1]) + rotate(cosp[0], sinp[0], ddshift) * (qd[1] * qd[1])
                n0 = wp.vec2(model.link_next[0, 0], model.link_next[1, 0])
                w[0, 0] = w[0, 0] + shift_w[0]
                w[1, 0] = w[1, 0] + shift_w[1]
                u[0, 0] = u[0, 0] + m_up * shift_w[0]
                u[1, 0] = u[1, 0] + m_up * shift_w[1]
                diag[0] = diag[0] + m_up * (2.0 * wp.dot(n0, shift) + wp.dot(shift, shift))
            # 4c. the seat's push on two points of the thigh's axis, as link-angle forces J^T F:
            #     dp/dphi_0 = perp(w_0), dp/dphi_1 = share perp(w_1), and D along e_0 - e_1
            seat = wp.vec2(0.0)
            seat_phi = wp.vec4(0.0)
            seat_moment = float(0.0)  # about the floor under the ankle
            if wp.static(seated):
                w0 = wp.vec2(w[0, 0], w[1, 0])
                w1 = wp.vec2(w[0, 1], w[1, 1])
                knee_pos = wp.vec2(0.0, model.ankle_height) + w0
                knee_vel = perp(w0) * phid[0] + slide * qd[1]
                for p in range(2):
                    share = _SEAT_SHARE0
                    if p == 1:
                        share = _SEAT_SHARE1
                    point = knee_pos + w1 * share
                    push = seat_push(model, point, knee_vel + perp(w1) * (phid[1] * share))
                    seat += push
                    seat_moment += point[0] * push[1] - point[1] * push[0]
                    along = wp.dot(push, slide)
                    seat_phi[0] = seat_phi[0] + wp.dot(push, perp(w0)) + along
                    seat_phi[1] = seat_phi[1] + share * wp.dot(push, perp(w1)) - along
            # 5. equations of motion in link angles (composite links, see chain_mass_matrix):
            #    M_phi phidd = S^-T tau + Q_gravity + Q_centripetal (+ the seat)
            tau = torque + passive
            rhs = wp.vec4(tau[0] + tau[1], -tau[1] - tau[2], tau[2] - tau[3], tau[3]) + seat_phi
            rhs += chain_gravity_force(u, model.gravity) + chain_centripetal_force(w, u, phid)
            mass = chain_mass_matrix(w, u, diag)
            if wp.static(shifting):
                # J_b gains D (e_0 - e_1)^T for every body above the knee (phi_knee = phi_0 - phi_1):
                # M += c e^T + e c^T + m_up |D|^2 e e^T with c_l (``couple``) = sum_b m_b dp_b/dphi_l . D, and
                # Q gains -J_rigid^T m centre_acc plus e D . sum_b m_b (g - bias_b).
                w0 = wp.vec2(w[0, 0], w[1, 0])
                couple = wp.vec4(m_up * wp.dot(perp(w0), slide), 0.0, 0.0, 0.0)
                push = wp.vec4(m_up * wp.dot(perp(w0), centre_acc), 0.0, 0.0, 0.0)
                pull = m_up * (wp.dot(slide, gravity + w0 * (phid[0] * phid[0]) - centre_acc))
                for k in range(1, 4):
                    uk = wp.vec2(u[0, k], u[1, k])
                    couple[k] = wp.dot(perp(uk), slide)
                    push[k] = wp.dot(perp(uk), centre_acc)
                    pull += wp.dot(slide, uk) * (phid[k] * phid[k])
                kappa = m_up * wp.dot(slide, slide)
                mass[0, 0] = mass[0, 0] + 2.0 * couple[0] + kappa
                mass[1, 1] = mass[1, 1] - 2.0 * couple[1] + kappa
                mass[0, 1] = mass[0, 1] + couple[1] - couple[0] - kappa
                mass[1, 0] = mass[0, 1]
                for k in range(2, 4):
                    mass[0, k] = mass[0, k] + couple[k]
                    mass[k, 0] = mass[0, k]
                    mass[1, k] = mass[1, k] - couple[k]
                    mass[k, 1] = mass[1, k]
                rhs -= push
                rhs[0] = rhs[0] + pull
                rhs[1] = rhs[1] - pull
            free = model.joint_free
            mass, rhs = fold_locked(mass, rhs, free)
            phidd = solve_spd4(mass, rhs)
            for k in range(1, 4):
                if free[k] == 0.0:
                    phidd[k] = phidd[k - 1]
            qdd = wp.vec4(phidd[0], phidd[0] - phidd[1], phidd[2] - phidd[1], phidd[3] - phidd[2])
            # 6. ground reaction: R = sum_b m_b (pddot_b - g) + foot weight, with
            #    sum_b m_b (p_b - ankle) = sum_k u_k; centre of pressure from the foot's moment
            #    balance about the ankle: x_cop R_y = -h R_body_x - tau_ankle + foot weight moment.
            grf = -model.total_mass * gravity
            for k in range(4):
                uk = wp.vec2(u[0, k], u[1, k])
                grf += perp(uk) * phidd[k] - uk * (phid[k] * phid[k])
            centre_move = slide * qdd[1] + centre_acc  # the knee centre's own acceleration (0 on a pin)
            if wp.static(shifting):
                grf += m_up * centre_move
            grf = grf - seat  # the foot carries what the seat does not
            seat_last = seat[1]
            moment = -model.ankle_height * grf[0] - tau[0] + model.foot_com[0] * model.foot_mass * model.gravity
            grf = grf + wp.vec2(0.0, model.foot_mass * model.gravity)
            # segment forces N_b = m_b (pddot_b - g) and powers |N_b . pdot_b|, joint by joint
            joint_vel = mat24(0.0)
            joint_acc = mat24(0.0)
            for k in range(3):
                wk = wp.vec2(w[0, k], w[1, k])
                vel = wp.vec2(joint_vel[0, k], joint_vel[1, k]) + perp(wk) * phid[k]
                acc = wp.vec2(joint_acc[0, k], joint_acc[1, k]) + perp(wk) * phidd[k] - wk * (phid[k] * phid[k])
                if wp.static(shifting):
                    if k == 0:
                        vel += slide * qd[1]
                        acc += centre_move
                joint_vel[0, k + 1] = vel[0]
                joint_vel[1, k + 1] = vel[1]
                joint_acc[0, k + 1] = acc[0]
                joint_acc[1, k + 1] = acc[1]
            segment_power = float(0.0)
            for b in range(nbody):
                k = int(body_value(model, b, 0))
                c = rotate(cosp[k], sinp[k], wp.vec2(body_value(model, b, 2), body_value(model, b, 3)))
                vel = wp.vec2(joint_vel[0, k], joint_vel[1, k]) + perp(c) * phid[k]
                acc = wp.vec2(joint_acc[0, k], joint_acc[1, k]) + perp(c) * phidd[k] - c * (phid[k] * phid[k])
                segment_power += wp.abs(body_value(model, b, 1) * wp.dot(acc - gravity, vel))
            cop = moment / grf[1]
            inside = wp.min(cop - model.heel_x, model.toe_x - cop)
            if wp.static(seated):
                if seat[1] > 0.0:  # seated: the COP of feet and seat within rear edge..toe
                    both = (moment + seat_moment) / (grf[1] + seat[1])
                    inside = wp.min(both - model.seat_box[2], model.toe_x - both)
            if not (inside >= 0.0 and grf[1] >= 0.0):
                flags = flags | _BALANCE
            if wp.isnan(inside):
                inside = -1.0e30
            margin = wp.min(margin, inside)
            # 7. cost terms (method.md section 6), each as sum |.| dt
            work += dt * wp.vec4(
                wp.abs(torque[0] * qd[0])
                + wp.abs(torque[1] * qd[1])
                + wp.abs(torque[2] * qd[2])
                + wp.abs(torque[3] * qd[3]),
                segment_power,
                muscle_power,
                effort,
            )
            # 8. semi-implicit Euler
            qd_new = wp.cw_mul(qd + qdd * dt, free)
            q_new = q + qd_new * dt
            finite = wp.isfinite(q_new) and wp.isfinite(qd_new)
            if not finite:
                flags = flags | _NONFINITE
                break
            for j in range(4):
                if q_new[j] < model.joint_min[j] or q_new[j] > model.joint_max[j]:
                    flags = flags | _JOINT_LIMIT
            q = q_new
            qd = qd_new
            if record_every > 0:
                if (step + 1) % record_every == 0:
                    row = (step + 1) // record_every - 1
                    traj_q[tid, row] = q
                    traj_qd[tid, row] = qd
                    for i in range(nmuscle):
                        traj_act[tid, row, i] = act[i]
        q_out[tid] = q
        qd_out[tid] = qd
        for i in range(nmuscle):
            act_out[tid, i] = act[i]
        work_out[tid] = work
        margin_out[tid] = margin
        flags_out[tid] = flags
        seat_out[tid] = seat_last

    return _rollout


_VARIANTS: dict = {}


def model_variant(model) -> Variant:
    """The compile-time options a model's kernel is specialised for: ``linear`` (every path of
    order 1), ``dgf`` (DeGroote-Fregly muscles), ``pennated`` (some pennation angle > 0),
    ``shifting`` (the knee centre translates) and ``seated`` (a seat)."""
    import numpy as np

    return Variant(
        linear=bool(np.all(model.path_order == 1)),
        dgf=model.muscle_model == "degroote-fregly",
        pennated=bool(np.any(model.pennation > 0)),
        shifting=model.knee_translates,
        seated=model.has_seat,
    )


def rollout_kernel(
    nmuscle: int,
    nbody: int,
    *,
    fast_math: bool = False,
    max_registers: int | None = None,
    by_value: bool = False,
    variant: Variant = PLAIN,
):
    """The rollout kernel specialised to a model's muscle and body counts and ``variant`` (cached).

    ``fast_math`` (CUDA only): approximate exp/sin/cos and division. On the CPU, clang's fast
    math assumes finite values and would drop the checks that raise FLAG_NONFINITE.
    ``max_registers`` caps registers per thread on CUDA. ``by_value``: see ``_make_rollout``
    (the simulator sets it on CUDA).
    """
    key = (nmuscle, nbody, fast_math, max_registers, by_value, variant)
    if key not in _VARIANTS:
        # CPU: let clang fuse multiply-adds across Warp's one-operation statements (FMA is
        # exact-rounding per operation pair, so the NaN checks stay): 1.15x measured on a Xeon.
        options = {
            "enable_backward": False,
            "fast_math": fast_math,
            "cpu_compiler_flags": "-march=native -ffp-contract=fast",
        }
        _VARIANTS[key] = wp.kernel(
            _make_rollout(nmuscle, nbody, by_value, variant),
            module="unique",
            cuda_max_registers=max_registers,
            module_options=options,
        )
    return _VARIANTS[key]
