"""The model as the kernels see it: ``ModelArrays`` (float32, on the device), the column layout
of its per-muscle parameter rows, and ``Variant``, the compile-time options a kernel is built for.
``put_model`` fills it from a ``sim.types.Model``."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import warp as wp
from muscleplan.sim import paths, reference
from muscleplan.sim.types import NJOINT, Model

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
    capsule_moment: wp.vec4
    """``Model.joint_capsule``'s moments A [N·m] (zero: none) ..."""
    capsule_rate: wp.vec4
    """... and 1 / s [1/rad]: tau = A exp(-q / s)."""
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


def model_variant(model) -> Variant:
    """The compile-time options a model's kernel is specialised for: ``linear`` (every path of
    order 1), ``dgf`` (DeGroote-Fregly muscles), ``pennated`` (some pennation angle > 0),
    ``shifting`` (the knee centre translates) and ``seated`` (a seat)."""
    return Variant(
        linear=bool(np.all(model.path_order == 1)),
        dgf=model.muscle_model == "degroote-fregly",
        pennated=bool(np.any(model.pennation > 0)),
        shifting=model.knee_translates,
        seated=model.has_seat,
    )


def composite_links(model: Model):
    """Per-link constants of the composite-link equations (link frames, float64).

    Returns n (4, 2): next-joint vectors (zero for the last link) [m]; v (4, 2): first
    moment of link k's own bodies about its joint plus the mass above times n_k [kg·m];
    diag (4,): own bodies' m |com|^2 + I plus the mass above times |n_k|^2 [kg·m^2].
    """
    nxt = model.link_next.copy()
    nxt[NJOINT - 1] = 0.0
    moment, diag = np.zeros((NJOINT, 2)), np.zeros(NJOINT)
    for k in range(NJOINT):
        own = model.body_link == k
        above = model.body_mass[model.body_link > k].sum()
        moment[k] = model.body_mass[own] @ model.body_com[own] + above * nxt[k]
        diag[k] = (
            model.body_mass[own] @ (model.body_com[own] ** 2).sum(1)
            + model.body_inertia[own].sum()
            + above * nxt[k] @ nxt[k]
        )
    return nxt, moment, diag


def put_model(model: Model, device) -> ModelArrays:
    """The model on ``device`` as the kernels read it (float32; the host -> device boundary of
    ``Simulator``). Muscle and body parameters are in both the by-value matrices (CUDA) and the
    arrays (CPU); a model whose every path is of order 1 gets its constant moment arms."""
    arr = ModelArrays()
    linear = model_variant(model).linear
    arr.gravity, arr.ankle_height = model.gravity, model.ankle_height
    arr.heel_x, arr.toe_x, arr.foot_mass = model.heel_x, model.toe_x, model.foot_mass
    arr.foot_com = wp.vec2(*model.foot_com)
    arr.joint_min, arr.joint_max = wp.vec4(*model.joint_min), wp.vec4(*model.joint_max)
    arr.joint_free = wp.vec4(*(~model.joint_locked).astype(float))
    arr.joint_damping = wp.vec4(*model.joint_damping)
    arr.capsule_moment = wp.vec4(*model.joint_capsule[:, 0])
    arr.capsule_rate = wp.vec4(*(1.0 / model.joint_capsule[:, 1]))
    arr.limit_stiffness = model.limit_stiffness
    arr.limit_angle_scale = model.limit_angle_scale
    arr.limit_damping = model.limit_damping
    nxt, moment, diag = composite_links(model)
    arr.link_next = mat24(*nxt.T.ravel())
    arr.link_moment = mat24(*moment.T.ravel())
    arr.link_diag = wp.vec4(*diag)
    arr.total_mass = float(model.body_mass.sum())
    arr.knee_shift1, arr.knee_shift2, arr.knee_shift3 = (wp.vec2(*row) for row in model.knee_shift)
    arr.mass_above_knee = float(model.body_mass[model.body_link >= 1].sum())
    height, front, depth, tissue, stiffness, damping, friction = model.seat
    arr.seat_box = wp.vec3(height + tissue, front, front - depth)
    arr.seat_spring = wp.vec3(stiffness, damping, friction)
    bodies = np.zeros((MAX_BODIES, 4))
    bodies[: model.nbody, 0] = model.body_link
    bodies[: model.nbody, 1] = model.body_mass
    bodies[: model.nbody, 2:4] = model.body_com
    arr.body_par = mat_bodies(*bodies.astype(np.float32).ravel())
    arr.body_rows = wp.array(bodies[: model.nbody].astype(np.float32), dtype=wp.vec4, device=device)
    par = np.zeros((MAX_MUSCLES, MUSCLE_COLUMNS))
    if linear:
        length, arm = reference.muscle_geometry(model, np.zeros((1, 4)))
        par[: model.nmuscle, M_L0] = length[0] - model.l_tendon
        par[: model.nmuscle, M_ARM : M_ARM + 4] = arm[0]
    n = model.nmuscle
    par[:n, M_PENN_W] = model.l_opt * np.sin(model.pennation)
    par[:n, M_FL_SCALE] = 1.0 / model.fl_width_scale
    par[:n, M_DAMPING] = model.fiber_damping
    par[:n, M_LTENDON] = model.l_tendon
    par[:n, M_LOPT] = model.l_opt
    par[:n, M_INV_WIDTH] = 1.0 / model.fl_width
    par[:n, M_FMAX] = model.f_max
    par[:n, M_VSH], par[:n, M_VSHL], par[:n, M_VML] = model.v_sh, model.v_shl, model.v_ml
    par[:n, M_VVM], par[:n, M_VER] = model.v_vm, model.v_er
    par[:n, M_PE_RATE] = model.pe_shape / (model.pe_strain * model.l_opt)
    par[:n, M_PE_NORM] = 1.0 / np.expm1(model.pe_shape) if model.passive_fibres else 0.0
    arr.muscle_par = mat_muscles(*par.astype(np.float32).ravel())
    arr.muscle_rows = wp.array(par[:n].astype(np.float32), dtype=vec_muscle_row, device=device)
    arr.tau_activation, arr.tau_deactivation = model.tau_activation, model.tau_deactivation
    arr.activation_min = model.activation_min
    arr.path_coef = wp.array(paths.square(model.path_coef).astype(np.float32), dtype=wp.float32, device=device)
    info = np.column_stack([model.path_joints, model.path_joints[:, 0] != model.path_joints[:, 1]])
    info = info.astype(np.float32)
    arr.path_info = wp.array(info, dtype=wp.vec3, device=device)
    return arr
