"""The simulator's step, written once: named stages over a value type T (``sim.ops``).

``stages(lanes, ...)`` builds every stage for T = ``float`` (``lanes = 1``: the CUDA kernel and
``Simulator(lanes=1)``, ``sim.kernels``) or for T = a vector of 8 or 16 lanes (the CPU kernel,
``sim.lanes``). Both kernels only gather their candidates' start states, call ``advance`` once
per step and scatter the results. One step (method.md sections 4-6):

    muscle_torques   activation -> muscle geometry L(q), r(q) -> muscle force -> joint torque
    joint_passive    joint-limit springs and joint damping
    chain_kinematics link angles, the rotated link vectors w_k, u_k, a translating knee centre
    seat_reaction    the seat's push on the thigh
    link_accelerations  M_phi phidd = S^-T tau + Q_gravity + Q_centripetal, Cholesky
    ground_reaction  the floor's reaction and its moment, then support_margin (COP)
    segment_power    |N_b . pdot_b| for the segment-work cost
    advance          cost terms, semi-implicit Euler, the candidate's flags

The counts and ``Variant`` options are compile-time constants (closure values), so the muscle
and body loops unroll and a model pays only for the options it uses. Each stage is tested alone
against ``sim.reference`` (the float64 NumPy oracle, an independent derivation) in
``tests/test_step.py``. Conventions of the value types: a product or quotient of two T values
is ``vmul``/``vdiv`` (a T times a float is ``*``), branches that depend on a candidate's state
are ``vwhere`` selects (so a vector of candidates takes both), and constants are ``T(x)``.
"""

# No "from __future__ import annotations": the funcs are annotated with closure types.

import functools
from types import SimpleNamespace

import warp as wp
from muscleplan.sim.arrays import (
    M_ARM,
    M_DAMPING,
    M_FL_SCALE,
    M_FMAX,
    M_INV_WIDTH,
    M_L0,
    M_LOPT,
    M_LTENDON,
    M_PE_NORM,
    M_PE_RATE,
    M_PENN_W,
    M_VER,
    M_VML,
    M_VSH,
    M_VSHL,
    M_VVM,
    PLAIN,
    ModelArrays,
    Variant,
    mat_muscles,
    vec_muscle_row,
)
from muscleplan.sim.ops import ops
from muscleplan.sim.types import SEAT_POINTS, SEAT_STICK_TIME

# DeGroote et al. (2016) curve constants, as OpenSim's DeGrooteFregly2016Muscle (sim.reference).
_DGF_B = (
    (0.8150671134243542, 1.055033428970575, 0.162384573599574, 0.063303448465465),
    (0.433004984392647, 0.716775413397760, -0.029947116970696, 0.200356847296188),
    (0.1, 1.0, 0.353553390593274, 0.0),
)


@functools.cache
def stages(lanes: int, nmuscle: int, nbody: int, by_value: bool = False, variant: Variant = PLAIN):
    """Every stage of the step for ``lanes`` candidates per value (1: ``float``), a model of
    ``nmuscle`` muscles and ``nbody`` bodies, and ``variant`` (``sim.arrays.Variant``).
    ``by_value``: muscle and body parameters from the by-value matrices (CUDA: constant memory)
    rather than the arrays (CPU). Returns a namespace of the ``wp.func`` stages (cached)."""
    o = ops(lanes)
    T, J, M = o.T, o.joints, o.muscles
    vmul, vdiv, vexp, vsin, vcos, vsqrt, vlog = o.vmul, o.vdiv, o.vexp, o.vsin, o.vcos, o.vsqrt, o.vlog
    vwhere, vfinite, vunbalanced, voutside, vnan_to = o.vwhere, o.vfinite, o.vunbalanced, o.voutside, o.vnan_to
    linear, dgf, pennated, shifting, seated = variant
    share0, share1 = float(SEAT_POINTS[0]), float(SEAT_POINTS[1])
    stick_rate = 1.0 / float(SEAT_STICK_TIME)
    FRICTION_PROBE = 100.0  # N: large enough that the difference of two solves keeps float32's digits
    (b10, b11, b12, b13), (b20, b21, b22, b23), (b30, b31, b32, b33) = _DGF_B
    # Each build's functions are its own (module "unique"): variants never overwrite each other.
    # The per-muscle stages and small helpers are forced inline: called 9-16 times a step, clang
    # otherwise keeps them out of line (the lane kernel ran 2x slower). The stages called once a
    # step are left to clang: forcing those inline too ran 1.2x faster again but compiled 3x
    # longer (moco-squat, 16 lanes: 145 s against 48 s on a 2-core Xeon).
    func = functools.partial(wp.func, module="unique")
    inlined = functools.partial(wp.func, module="unique", inline=True)

    # --- parameters --------------------------------------------------------------------------

    # Muscle parameters come from the by-value matrix (CUDA: kernel parameters sit in constant
    # memory, so the step loop reads no global memory for them) or the array (CPU: a by-value
    # matrix is copied wherever it is passed, which costs clang minutes to optimise away). The
    # per-muscle stages get only this source, not the whole model.
    Params = mat_muscles if by_value else wp.array(dtype=vec_muscle_row)

    if by_value:

        @inlined
        def par(prm: Params, i: int, column: int):
            """Muscle i's parameter ``column`` (``sim.arrays``), read at each use: a row read
            keeps all of a muscle's parameters live in registers on the GPU."""
            return prm[i, column]

        @inlined
        def body_par(model: ModelArrays, b: int, column: int):
            return model.body_par[b, column]

    else:

        @inlined
        def par(prm: Params, i: int, column: int):
            return prm[i][column]

        @inlined
        def body_par(model: ModelArrays, b: int, column: int):
            return model.body_rows[b][column]

    # --- small helpers ------------------------------------------------------------------------

    @inlined
    def pack(v0: T, v1: T, v2: T, v3: T):
        """Four T values as one per-joint container."""
        out = J(0.0)
        out[0] = v0
        out[1] = v1
        out[2] = v2
        out[3] = v3
        return out

    @inlined
    def pick(k: int, v: J):
        """Entry k of v (k is the same for every candidate: a body's link, a muscle's joint)."""
        if k == 0:
            return v[0]
        if k == 1:
            return v[1]
        if k == 2:
            return v[2]
        return v[3]

    @inlined
    def unit(j: int, k: int):
        """1 where joint index j is k, else 0."""
        return wp.where(j == k, 1.0, 0.0)

    @inlined
    def rotate(c: T, s: T, x: float, y: float):
        """(forward, along) in a frame tilted by phi (c = cos phi, s = sin phi) -> world (x, y)."""
        return c * x + s * y, c * y - s * x

    @inlined
    def rotate_each(c: T, s: T, x: T, y: T):
        return vmul(c, x) + vmul(s, y), vmul(c, y) - vmul(s, x)

    @inlined
    def cross(ax: T, ay: T, bx: T, by: T):
        return vmul(ax, by) - vmul(ay, bx)

    @inlined
    def dot(ax: T, ay: T, bx: T, by: T):
        return vmul(ax, bx) + vmul(ay, by)

    @inlined
    def cubic(x: T, c1: float, c2: float, c3: float):
        """c1 x + c2 x^2 + c3 x^3 and its first and second derivatives in x."""
        value = vmul(vmul(x * c3 + T(c2), x) + T(c1), x)
        slope = vmul(x * (3.0 * c3) + T(2.0 * c2), x) + T(c1)
        return value, slope, x * (6.0 * c3) + T(2.0 * c2)

    # --- muscle curves (method.md section 4; DeGroote et al. 2016) ---------------------------

    @inlined
    def force_length(l_ce: T, l_opt: float, inv_width: float):
        """F_lce = exp(-((l_ce - l_ce0) / l_cesh)^2), given inv_width = 1 / l_cesh."""
        x = (l_ce - T(l_opt)) * inv_width
        return vexp(-vmul(x, x))

    @inlined
    def max_velocity(a: T, f_lce: T, v_vm: float, v_er: float):
        """v_max = V_vm (1 - V_er (1 - a F_lce)) [m/s]."""
        return (T(1.0) - (T(1.0) - vmul(a, f_lce)) * v_er) * v_vm

    @inlined
    def force_velocity(v: T, v_max: T, v_sh: float, v_shl: float, v_ml: float):
        """Hill-Stroeve F_vce, v > 0 lengthening [m/s]: (c + V_ml v) / (c + v) with c = V_sh V_shl
        v_max when lengthening, V_sh (v_max + v) / (V_sh v_max - v) when shortening, 0 for
        v <= -v_max. Branch-free: each piece is exactly 1 at v = 0, so with v+ = max(v, 0) and
        v- = clamp(v, -v_max, 0) their product is the piece that applies."""
        zero = T(0.0)
        pos = wp.max(v, zero)
        neg = wp.max(wp.min(v, zero), -v_max)
        c = v_max * (v_shl * v_sh)
        lengthening = vdiv(c + pos * v_ml, c + pos)
        shortening = vdiv((v_max + neg) * v_sh, v_max * v_sh - neg)
        return vmul(lengthening, shortening)

    @inlined
    def passive_force(l_ce: T, l_opt: float, pe_rate: float, pe_norm: float):
        """Parallel-elastic force / F_max, (exp(k_pe eps / eps0) - 1) / (exp(k_pe) - 1) for a
        stretch eps > 0, exactly 0 otherwise; pe_rate = k_pe / (eps0 l_opt), pe_norm = 1 / (exp(k_pe) - 1)."""
        stretch = wp.max(l_ce - T(l_opt), T(0.0))
        return (vexp(stretch * pe_rate) - T(1.0)) * pe_norm

    @inlined
    def dgf_bump(x: T, b1: float, b2: float, b3: float, b4: float):
        s = x * b4 + T(b3)
        d = x - T(b2)
        return vexp(vdiv(vmul(d, d), vmul(s, s)) * -0.5) * b1

    @inlined
    def dgf_active(norm_length: T, inv_scale: float):
        """Active force-length multiplier, widened about its peak by 1 / inv_scale."""
        x = (norm_length - T(1.0)) * inv_scale + T(1.0)
        return dgf_bump(x, b10, b11, b12, b13) + dgf_bump(x, b20, b21, b22, b23) + dgf_bump(x, b30, b31, b32, b33)

    @inlined
    def dgf_velocity(norm_velocity: T):
        """Force-velocity multiplier d1 asinh(d2 v + d3) + d4 (asinh by its odd symmetry, so that
        float32 keeps its precision for large negative arguments)."""
        y = norm_velocity * -8.149 - T(0.374)
        ay = wp.abs(y)
        magnitude = vlog(ay + vsqrt(vmul(ay, ay) + T(1.0)))
        return vwhere(-y, -magnitude, magnitude) * -0.3211346127989808 + T(0.8825327733249912)

    @inlined
    def limit_torque(q: T, qd: T, lo: float, hi: float, k: float, s: float, c: float):
        """Passive joint-limit torque [N·m]: k (exp(overshoot / s) - 1) back into the range and a
        damper c past it; exactly 0 inside."""
        zero = T(0.0)
        over = vexp(wp.max(q - T(hi), zero) / s) - T(1.0)
        under = vexp(wp.max(T(lo) - q, zero) / s) - T(1.0)
        outside = wp.max(q - T(hi), T(lo) - q)
        return (under - over) * k - vwhere(outside, qd * c, zero)

    # --- 1-3. muscles ---------------------------------------------------------------------------

    @inlined
    def horner7(coef: wp.array2d(dtype=float), i: int, row: int, x: T):
        """sum_k coef[i, 7 row + k] x^k and its derivative in x (Horner's rule, unrolled)."""
        g = T(0.0)
        gd = T(0.0)
        for k in range(7):
            gd = vmul(gd, x) + g
            g = vmul(g, x) + T(coef[i, 7 * row + 6 - k])
        return g, gd

    @inlined
    def path_length(coef: wp.array2d(dtype=float), i: int, two_joints: int, x0: T, x1: T):
        """Muscle i's length polynomial L(x0, x1) [m] and its partials (L, dL/dx0, dL/dx1). ``coef``
        holds it in a square 7 x 7 layout (row p0, column p1, zero-padded: ``sim.paths.square``),
        so every loop has a constant length; one-joint paths (``two_joints`` = 0) need row 0 only."""
        length, d1 = horner7(coef, i, 0, x1)
        d0 = T(0.0)
        if two_joints != 0:
            power = T(1.0)  # x0^p0
            dpower = T(0.0)  # d(x0^p0)/dx0
            for p0 in range(1, 7):
                dpower = vmul(dpower, x0) + power
                power = vmul(power, x0)
                g, gd = horner7(coef, i, p0, x1)
                length += vmul(power, g)
                d1 += vmul(power, gd)
                d0 += vmul(dpower, g)
        return length, d0, d1

    @inlined
    def activation(excitation: T, a: T, tau_up: float, tau_down: float, floor: float, dynamics: int, dt: float):
        """The activation a step uses and the next step's: with ``dynamics``, da/dt = (u - a) / tau
        (tau_up rising, tau_down falling), clamped to [floor, 1];
        without, both are the excitation u."""
        if dynamics != 0:
            rising = excitation - a
            time_constant = vwhere(rising, T(tau_up), T(tau_down))
            updated = wp.min(wp.max(a + vdiv(rising, time_constant) * dt, T(floor)), T(1.0))
            return a, updated
        return excitation, excitation

    @inlined
    def muscle_geometry(prm: Params, coef: wp.array2d(dtype=float), info: wp.vec3, i: int, q: J):
        """Muscle i's fibre projection on its path, L(q) - l_tendon [m], and its moment arms
        r = -dL/dq [m] (per joint): the path polynomial (``coef``, ``info``: ``ModelArrays.path_coef``
        and ``path_info[i]``), or with ``linear`` L(0) - r . q."""
        r = J(0.0)
        along = T(0.0)
        if wp.static(linear):
            for j in range(4):
                r[j] = T(par(prm, i, M_ARM + j))
            along = T(par(prm, i, M_L0)) - (
                q[0] * par(prm, i, M_ARM)
                + q[1] * par(prm, i, M_ARM + 1)
                + q[2] * par(prm, i, M_ARM + 2)
                + q[3] * par(prm, i, M_ARM + 3)
            )
        else:
            j0 = int(info[0])
            j1 = int(info[1])
            length, d0, d1 = path_length(coef, i, int(info[2]), pick(j0, q), pick(j1, q))
            for j in range(4):
                r[j] = -(d0 * unit(j0, j) + d1 * unit(j1, j))
            along = length - T(par(prm, i, M_LTENDON))
        return along, r

    @inlined
    def muscle_force(prm: Params, i: int, a: T, along: T, rate: T):
        """Muscle i's force along its path [N] at activation a, fibre projection ``along`` [m] and
        path lengthening rate [m/s]. Rigid tendon: the fibre keeps its width l_opt sin(alpha_0)
        (``pennated``). Hill-Stroeve, or with ``dgf`` DeGroote-Fregly with fibre damping."""
        width = par(prm, i, M_PENN_W)
        l_ce = along
        cos_alpha = T(1.0)
        if wp.static(pennated):
            if width > 0.0:
                l_ce = vsqrt(vmul(along, along) + T(width * width))
                cos_alpha = vdiv(along, l_ce)
        v_ce = vmul(rate, cos_alpha)
        l_opt = par(prm, i, M_LOPT)
        f_pe = passive_force(l_ce, l_opt, par(prm, i, M_PE_RATE), par(prm, i, M_PE_NORM))
        f = T(0.0)
        if wp.static(dgf):
            v_norm = v_ce / par(prm, i, M_VVM)
            f_act = vmul(vmul(a, dgf_active(l_ce / l_opt, par(prm, i, M_FL_SCALE))), dgf_velocity(v_norm))
            f = vmul((f_act + f_pe + v_norm * par(prm, i, M_DAMPING)) * par(prm, i, M_FMAX), cos_alpha)
        else:
            f_lce = force_length(l_ce, l_opt, par(prm, i, M_INV_WIDTH))
            v_max = max_velocity(a, f_lce, par(prm, i, M_VVM), par(prm, i, M_VER))
            f_vce = force_velocity(v_ce, v_max, par(prm, i, M_VSH), par(prm, i, M_VSHL), par(prm, i, M_VML))
            f = vmul((vmul(vmul(a, f_lce), f_vce) + f_pe) * par(prm, i, M_FMAX), cos_alpha)
        return f

    @func
    def muscle_torques(model: ModelArrays, q: J, qd: J, excitation: M, act: M, dynamics: int, dt: float):
        """Joint torques of all muscles [N·m] (per joint), the next activations, and this step's
        effort sum a^2 [-] and muscle power sum |F dL/dt| [W]."""
        torque = J(0.0)
        updated = M(0.0)
        effort = T(0.0)
        power = T(0.0)
        if wp.static(by_value):
            prm = model.muscle_par
        else:
            prm = model.muscle_rows
        up, down, floor = model.tau_activation, model.tau_deactivation, model.activation_min
        for i in range(nmuscle):
            a, after = activation(excitation[i], act[i], up, down, floor, dynamics, dt)
            updated[i] = after
            effort += vmul(a, a)
            along, r = muscle_geometry(prm, model.path_coef, model.path_info[i], i, q)
            rate = -(vmul(qd[0], r[0]) + vmul(qd[1], r[1]) + vmul(qd[2], r[2]) + vmul(qd[3], r[3]))
            f = muscle_force(prm, i, a, along, rate)
            for j in range(4):
                torque[j] = torque[j] + vmul(f, r[j])
            power += wp.abs(vmul(f, rate))
        return torque, updated, effort, power

    @func
    def joint_passive(model: ModelArrays, q: J, qd: J):
        """Joint-limit torques minus joint damping, plus the capsule moments [N·m], per joint."""
        out = J(0.0)
        k, s, c = model.limit_stiffness, model.limit_angle_scale, model.limit_damping
        for j in range(4):
            out[j] = limit_torque(q[j], qd[j], model.joint_min[j], model.joint_max[j], k, s, c)
            out[j] = out[j] - qd[j] * model.joint_damping[j]
            if model.capsule_moment[j] != 0.0:
                out[j] = out[j] + vexp(q[j] * -model.capsule_rate[j]) * model.capsule_moment[j]
        return out

    # --- 4. kinematics ---------------------------------------------------------------------------

    @func
    def chain_kinematics(model: ModelArrays, q: J, qd: J):
        """Link angles (as cos and sin), link angular velocities phid [rad/s], the rotated next-joint
        vectors w_k = R n_k [m] and moment vectors u_k = R v_k [kg·m] (x and y per link), and with
        ``shifting`` the knee centre's motion: ``shift`` = (D_x, D_y, a_x, a_y) with the slide
        D = R d'(q_knee) [m/rad] and centre_acc = 2 phid_0 qd_knee perp(D) + R d'' qd_knee^2
        [m/s^2] (its acceleration at qdd = 0), and ``grow`` = m_up (|n_0 + d|^2 - |n_0|^2), the
        change of M_phi[0, 0] [kg·m^2]."""
        phi1 = q[0] - q[1]
        phi2 = phi1 + q[2]
        pd1 = qd[0] - qd[1]
        pd2 = pd1 + qd[2]
        phid = pack(qd[0], pd1, pd2, pd2 + qd[3])
        cosp = pack(vcos(q[0]), vcos(phi1), vcos(phi2), vcos(phi2 + q[3]))
        sinp = pack(vsin(q[0]), vsin(phi1), vsin(phi2), vsin(phi2 + q[3]))
        nxt, mom = model.link_next, model.link_moment
        wx, wy, ux, uy = J(0.0), J(0.0), J(0.0), J(0.0)
        for k in range(4):
            if k < 3:  # the top link has no next joint
                x, y = rotate(cosp[k], sinp[k], nxt[0, k], nxt[1, k])
                wx[k] = x
                wy[k] = y
            mx, my = rotate(cosp[k], sinp[k], mom[0, k], mom[1, k])
            ux[k] = mx
            uy[k] = my
        shift = J(0.0)
        grow = T(0.0)
        if wp.static(shifting):
            m_up = model.mass_above_knee
            k1, k2, k3 = model.knee_shift1, model.knee_shift2, model.knee_shift3
            dfx, gfx, hfx = cubic(q[1], k1[0], k2[0], k3[0])
            dfy, gfy, hfy = cubic(q[1], k1[1], k2[1], k3[1])
            sx, sy = rotate_each(cosp[0], sinp[0], dfx, dfy)
            wx[0] = wx[0] + sx
            wy[0] = wy[0] + sy
            ux[0] = ux[0] + sx * m_up
            uy[0] = uy[0] + sy * m_up
            grow = (dfx * (2.0 * nxt[0, 0]) + dfy * (2.0 * nxt[1, 0]) + vmul(dfx, dfx) + vmul(dfy, dfy)) * m_up
            slx, sly = rotate_each(cosp[0], sinp[0], gfx, gfy)
            hx, hy = rotate_each(cosp[0], sinp[0], hfx, hfy)
            twice = vmul(qd[0], qd[1]) * 2.0
            knee_sq = vmul(qd[1], qd[1])
            shift = pack(slx, sly, vmul(sly, twice) + vmul(hx, knee_sq), vmul(hy, knee_sq) - vmul(slx, twice))
        return cosp, sinp, phid, wx, wy, ux, uy, shift, grow

    # --- 4c. seat ----------------------------------------------------------------------------------

    @func
    def seat_push(model: ModelArrays, px: T, py: T, vy: T):
        """The seat's normal force [N] on a thigh point at (px, py) moving up at vy: N =
        max(k pen - c v_y, 0) where the point is sunk pen > 0 below the contact level over the
        seat."""
        box, spring = model.seat_box, model.seat_spring
        zero = T(0.0)
        pen = T(box[0]) - py
        normal = wp.max(pen * spring[0] - vy * spring[1], zero)
        return vwhere(pen, vwhere(T(box[1]) - px, vwhere(px - T(box[2]), normal, zero), zero), zero)

    @func
    def seat_reaction(model: ModelArrays, qd: J, phid: J, wx: J, wy: J, shift: J):
        """With ``seated``, the seat's normal push on two points of the thigh's axis: ``total`` =
        (F_x, F_y [N], moment about the floor under the ankle [N·m], 0) and the link-angle forces
        J^T F (links 0 and 1) [N·m], with dp/dphi_0 = perp(w_0), dp/dphi_1 = share perp(w_1) and
        the knee's slide D along e_0 - e_1; and what its friction needs (``seat_friction``):
        ``row``, the link-angle force of a unit friction force at the points' centre of pressure;
        ``friction`` = (mu sum N [N], slip / SEAT_STICK_TIME + its acceleration at phidd = 0
        [m/s^2], the centre of pressure's height [m], 0)."""
        total = J(0.0)
        generalised = J(0.0)
        row = J(0.0)
        friction = J(0.0)
        if wp.static(seated):
            slx, sly = shift[0], shift[1]
            kvx = vmul(wy[0], phid[0]) + vmul(slx, qd[1])
            kvy = vmul(sly, qd[1]) - vmul(wx[0], phid[0])
            fy_sum, moment, gen0, gen1 = T(0.0), T(0.0), T(0.0), T(0.0)
            share_sum, height_sum = T(0.0), T(0.0)
            for p in range(2):
                share = share0
                if p == 1:
                    share = share1
                px = wx[0] + wx[1] * share
                py = T(model.ankle_height) + wy[0] + wy[1] * share
                vy = kvy - vmul(wx[1], phid[1]) * share
                fy = seat_push(model, px, py, vy)
                fy_sum += fy
                moment += vmul(px, fy)
                along = vmul(fy, sly)
                gen0 += vmul(fy, wx[0]) * (-1.0) + along
                gen1 += vmul(fy, wx[1]) * (-share) - along
                share_sum += fy * share
                height_sum += vmul(fy, py)
            total = pack(T(0.0), fy_sum, moment, T(0.0))
            generalised = pack(gen0, gen1, T(0.0), T(0.0))
            # the friction acts at the normal forces' centre: share s along the thigh, height h
            s = vwhere(fy_sum, vdiv(share_sum, fy_sum), T(0.0))
            h = vwhere(fy_sum, vdiv(height_sum, fy_sum), T(0.0))
            r0, r1 = wy[0] + slx, vmul(s, wy[1]) - slx
            slip = kvx + vmul(vmul(wy[1], phid[1]), s)
            # its acceleration at phidd = 0: each link vector turning (-phid^2 w_x), the knee centre's own
            bias = vmul(wx[0], vmul(phid[0], phid[0])) * (-1.0) + shift[2]
            bias -= vmul(s, vmul(wx[1], vmul(phid[1], phid[1])))
            on = vwhere(fy_sum, T(1.0), T(0.0))
            row = pack(vmul(on, r0), vmul(on, r1), T(0.0), T(0.0))
            friction = pack(fy_sum * model.seat_spring[2], vmul(on, slip * stick_rate + bias), h, T(0.0))
        return total, generalised, row, friction

    @func
    def seat_friction(friction: J, row: J, pdd: J, response: J):
        """The seat's static friction force [N] (``sim.reference.seat_friction``): the F within
        mu N under which the slip decays as -slip / SEAT_STICK_TIME, given the link accelerations
        pdd under every other force and response = M^-1 row (per newton)."""
        limit = friction[0]
        mobility = vmul(row[0], response[0]) + vmul(row[1], response[1])
        want = friction[1] + vmul(row[0], pdd[0]) + vmul(row[1], pdd[1])
        force = vwhere(limit, vdiv(want, vwhere(limit, mobility, T(1.0))) * (-1.0), T(0.0))
        return wp.min(wp.max(force, T(0.0) - limit), limit)

    # --- 5. chain dynamics ----------------------------------------------------------------------

    @func
    def solve_spd4(m00: T, m01: T, m02: T, m03: T, m11: T, m12: T, m13: T, m22: T, m23: T, m33: T, b: J):
        """x of m x = b for a symmetric positive-definite 4x4 m (upper triangle given) by Cholesky,
        with reciprocal diagonals d_k = 1 / L_kk so the serial chain has no divisions."""
        one = T(1.0)
        d0 = vdiv(one, vsqrt(m00))
        l10 = vmul(m01, d0)
        l20 = vmul(m02, d0)
        l30 = vmul(m03, d0)
        d1 = vdiv(one, vsqrt(m11 - vmul(l10, l10)))
        l21 = vmul(m12 - vmul(l20, l10), d1)
        l31 = vmul(m13 - vmul(l30, l10), d1)
        d2 = vdiv(one, vsqrt(m22 - vmul(l20, l20) - vmul(l21, l21)))
        l32 = vmul(m23 - vmul(l30, l20) - vmul(l31, l21), d2)
        d3 = vdiv(one, vsqrt(m33 - vmul(l30, l30) - vmul(l31, l31) - vmul(l32, l32)))
        y0 = vmul(b[0], d0)
        y1 = vmul(b[1] - vmul(l10, y0), d1)
        y2 = vmul(b[2] - vmul(l20, y0) - vmul(l21, y1), d2)
        y3 = vmul(b[3] - vmul(l30, y0) - vmul(l31, y1) - vmul(l32, y2), d3)
        x3 = vmul(y3, d3)
        x2 = vmul(y2 - vmul(l32, x3), d2)
        x1 = vmul(y1 - vmul(l21, x2) - vmul(l31, x3), d1)
        x0 = vmul(y0 - vmul(l10, x1) - vmul(l20, x2) - vmul(l30, x3), d0)
        return pack(x0, x1, x2, x3)

    @func
    def link_accelerations(
        model: ModelArrays, tau: J, phid: J, wx: J, wy: J, ux: J, uy: J, shift: J, grow: T, seat_force: J
    ):
        """Link angular accelerations phidd [rad/s^2] from M_phi phidd = S^-T tau + Q_gravity +
        Q_centripetal (+ the seat's link-angle forces): composite links, M_lm = w_l . u_m for
        l < m. A translating knee adds D (e_0 - e_1) to the Jacobian of every body above it.
        Locked joints fold the outer link into the one below."""
        g = model.gravity
        diag = model.link_diag
        m00, m11, m22, m33 = T(diag[0]), T(diag[1]), T(diag[2]), T(diag[3])
        m01 = dot(wx[0], wy[0], ux[1], uy[1])
        m02 = dot(wx[0], wy[0], ux[2], uy[2])
        m03 = dot(wx[0], wy[0], ux[3], uy[3])
        m12 = dot(wx[1], wy[1], ux[2], uy[2])
        m13 = dot(wx[1], wy[1], ux[3], uy[3])
        m23 = dot(wx[2], wy[2], ux[3], uy[3])
        sq0, sq1 = vmul(phid[0], phid[0]), vmul(phid[1], phid[1])
        sq2, sq3 = vmul(phid[2], phid[2]), vmul(phid[3], phid[3])
        rhs0 = tau[0] + tau[1] + ux[0] * g + seat_force[0]
        rhs0 -= vmul(sq1, cross(wx[0], wy[0], ux[1], uy[1]))
        rhs0 -= vmul(sq2, cross(wx[0], wy[0], ux[2], uy[2]))
        rhs0 -= vmul(sq3, cross(wx[0], wy[0], ux[3], uy[3]))
        rhs1 = ux[1] * g - tau[1] - tau[2] + seat_force[1]
        rhs1 -= vmul(sq2, cross(wx[1], wy[1], ux[2], uy[2]))
        rhs1 -= vmul(sq3, cross(wx[1], wy[1], ux[3], uy[3]))
        rhs1 -= vmul(sq0, cross(ux[1], uy[1], wx[0], wy[0]))
        rhs2 = tau[2] - tau[3] + ux[2] * g
        rhs2 -= vmul(sq3, cross(wx[2], wy[2], ux[3], uy[3]))
        rhs2 -= vmul(sq0, cross(ux[2], uy[2], wx[0], wy[0]))
        rhs2 -= vmul(sq1, cross(ux[2], uy[2], wx[1], wy[1]))
        rhs3 = tau[3] + ux[3] * g
        rhs3 -= vmul(sq0, cross(ux[3], uy[3], wx[0], wy[0]))
        rhs3 -= vmul(sq1, cross(ux[3], uy[3], wx[1], wy[1]))
        rhs3 -= vmul(sq2, cross(ux[3], uy[3], wx[2], wy[2]))
        if wp.static(shifting):
            # M += c e^T + e c^T + m_up |D|^2 e e^T with c_l = sum_b m_b dp_b/dphi_l . D; Q gains
            # -J_rigid^T m centre_acc and e D . sum_b m_b (g - bias_b); perp(v) . D = v_y D_x - v_x D_y
            m_up = model.mass_above_knee
            slx, sly, cax, cay = shift[0], shift[1], shift[2], shift[3]
            m00 += grow
            cc0 = cross(slx, sly, wx[0], wy[0]) * m_up
            cc1 = cross(slx, sly, ux[1], uy[1])
            cc2 = cross(slx, sly, ux[2], uy[2])
            cc3 = cross(slx, sly, ux[3], uy[3])
            pull = (vmul(slx, vmul(wx[0], sq0) - cax) + vmul(sly, vmul(wy[0], sq0) - cay) - sly * g) * m_up
            pull += vmul(dot(slx, sly, ux[1], uy[1]), sq1)
            pull += vmul(dot(slx, sly, ux[2], uy[2]), sq2)
            pull += vmul(dot(slx, sly, ux[3], uy[3]), sq3)
            kappa = dot(slx, sly, slx, sly) * m_up
            m00 += cc0 * 2.0 + kappa
            m11 += kappa - cc1 * 2.0
            m01 += cc1 - cc0 - kappa
            m02 += cc2
            m12 -= cc2
            m03 += cc3
            m13 -= cc3
            rhs0 += pull - cross(cax, cay, wx[0], wy[0]) * m_up
            rhs1 -= pull + cross(cax, cay, ux[1], uy[1])
            rhs2 -= cross(cax, cay, ux[2], uy[2])
            rhs3 -= cross(cax, cay, ux[3], uy[3])
        free = model.joint_free
        zero, one = T(0.0), T(1.0)
        if free[3] == 0.0:
            m02 += m03
            m12 += m13
            m22 = m22 + m23 * 2.0 + m33
            m03 = zero
            m13 = zero
            m23 = zero
            m33 = one
            rhs2 += rhs3
            rhs3 = zero
        if free[2] == 0.0:
            m01 += m02
            m13 += m23
            m11 = m11 + m12 * 2.0 + m22
            m02 = zero
            m12 = zero
            m23 = zero
            m22 = one
            rhs1 += rhs2
            rhs2 = zero
        if free[1] == 0.0:
            m02 += m12
            m03 += m13
            m00 = m00 + m01 * 2.0 + m11
            m01 = zero
            m12 = zero
            m13 = zero
            m11 = one
            rhs0 += rhs1
            rhs1 = zero
        pdd = solve_spd4(m00, m01, m02, m03, m11, m12, m13, m22, m23, m33, pack(rhs0, rhs1, rhs2, rhs3))
        for k in range(1, 4):
            if free[k] == 0.0:
                pdd[k] = pdd[k - 1]
        return pdd

    @func
    def seat_held(
        model: ModelArrays,
        tau: J,
        phid: J,
        wx: J,
        wy: J,
        ux: J,
        uy: J,
        shift: J,
        grow: T,
        seat: J,
        seat_force: J,
        row: J,
        need: J,
        pdd: J,
    ):
        """With ``seated``, the link accelerations pdd (under every force but the seat's friction)
        and the seat's ``total`` with its static friction (``seat_friction``). The accelerations
        are linear in the friction force: a second solve with FRICTION_PROBE newtons more gives
        M^-1 row. Without a seat, pdd and seat as they came."""
        out_pdd, out_seat = pdd, seat
        if wp.static(seated):
            pushed = seat_force + row * FRICTION_PROBE
            probed = link_accelerations(model, tau, phid, wx, wy, ux, uy, shift, grow, pushed)
            response = (probed - pdd) * (1.0 / FRICTION_PROBE)
            force = seat_friction(need, row, pdd, response)
            out_pdd = J(0.0)
            for j in range(4):
                out_pdd[j] = pdd[j] + vmul(response[j], force)
            out_seat = pack(force, seat[1], seat[2] - vmul(need[2], force), T(0.0))
        return out_pdd, out_seat

    # --- 6. ground reaction and balance -----------------------------------------------------------

    @func
    def knee_centre_acceleration(shift: J, pdd: J):
        """The knee centre's own acceleration (x, y) [m/s^2]: D qdd_knee + centre_acc (0 on a pin)."""
        return vmul(shift[0], pdd[0] - pdd[1]) + shift[2], vmul(shift[1], pdd[0] - pdd[1]) + shift[3]

    @func
    def ground_reaction(model: ModelArrays, tau: J, phid: J, pdd: J, ux: J, uy: J, shift: J, seat: J):
        """The floor's reaction on the foot (x, y) [N] and its moment about the floor under the ankle
        [N·m]: R = sum_b m_b (pddot_b - g) + the foot's weight - the seat's share, with sum_b m_b
        (p_b - ankle) = sum_k u_k; the moment from the foot's balance about the ankle."""
        g = model.gravity
        grf_x = T(0.0)
        grf_y = T(model.total_mass * g)
        for k in range(4):
            sq = vmul(phid[k], phid[k])
            grf_x += vmul(uy[k], pdd[k]) - vmul(ux[k], sq)
            grf_y -= vmul(ux[k], pdd[k]) + vmul(uy[k], sq)
        if wp.static(shifting):
            move_x, move_y = knee_centre_acceleration(shift, pdd)
            grf_x += move_x * model.mass_above_knee
            grf_y += move_y * model.mass_above_knee
        if wp.static(seated):
            grf_x -= seat[0]  # the foot carries what the seat does not
            grf_y -= seat[1]
        moment = T(model.foot_com[0] * model.foot_mass * g) - grf_x * model.ankle_height - tau[0]
        return grf_x, grf_y + T(model.foot_mass * g), moment

    @func
    def support_margin(model: ModelArrays, moment: T, grf_y: T, seat: J):
        """Distance of the centre of pressure inside the foot, min(cop - heel, toe - cop) [m];
        seated, that of the feet and seat together within the seat's rear edge..toe."""
        cop = vdiv(moment, grf_y)
        inside = wp.min(cop - T(model.heel_x), T(model.toe_x) - cop)
        if wp.static(seated):
            both = vdiv(moment + seat[2], grf_y + seat[1])
            inside = vwhere(seat[1], wp.min(both - T(model.seat_box[2]), T(model.toe_x) - both), inside)
        return inside

    # --- 7. segment power for the cost ----------------------------------------------------------

    @func
    def segment_power(model: ModelArrays, cosp: J, sinp: J, phid: J, pdd: J, wx: J, wy: J, shift: J, qd_knee: T):
        """sum_b |N_b . pdot_b| [W] with N_b = m_b (pddot_b - g): joint velocities and accelerations
        outward from the fixed ankle, then each body's centre."""
        jvx, jvy, jax, jay = J(0.0), J(0.0), J(0.0), J(0.0)
        vx, vy, ax, ay = T(0.0), T(0.0), T(0.0), T(0.0)
        for k in range(3):
            sq = vmul(phid[k], phid[k])
            vx += vmul(wy[k], phid[k])
            vy -= vmul(wx[k], phid[k])
            ax += vmul(wy[k], pdd[k]) - vmul(wx[k], sq)
            ay -= vmul(wx[k], pdd[k]) + vmul(wy[k], sq)
            if wp.static(shifting):
                if k == 0:
                    move_x, move_y = knee_centre_acceleration(shift, pdd)
                    vx += vmul(shift[0], qd_knee)
                    vy += vmul(shift[1], qd_knee)
                    ax += move_x
                    ay += move_y
            jvx[k + 1] = vx
            jvy[k + 1] = vy
            jax[k + 1] = ax
            jay[k + 1] = ay
        power = T(0.0)
        g = model.gravity
        for b in range(nbody):
            k = int(body_par(model, b, 0))
            cx, cy = rotate(pick(k, cosp), pick(k, sinp), body_par(model, b, 2), body_par(model, b, 3))
            pd, pa = pick(k, phid), pick(k, pdd)
            sq = vmul(pd, pd)
            bvx = pick(k, jvx) + vmul(cy, pd)
            bvy = pick(k, jvy) - vmul(cx, pd)
            bax = pick(k, jax) + vmul(cy, pa) - vmul(cx, sq)
            bay = pick(k, jay) - vmul(cx, pa) - vmul(cy, sq) + T(g)
            power += wp.abs(dot(bax, bay, bvx, bvy)) * body_par(model, b, 1)
        return power

    # --- the step -----------------------------------------------------------------------------

    @func
    def advance(
        model: ModelArrays,
        q: J,
        qd: J,
        act: M,
        excitation: M,
        work: J,
        status: J,
        track: J,
        dynamics: int,
        dt: float,
    ):
        """One step of dt [s] for candidates under excitation [0..1] (per muscle).

        State: joint angles q [rad] and velocities qd [rad/s]; act, the activations; work, the
        cost sums (torque work [J], segment work [J], muscle work [J], effort [s]), each sum |.| dt
        (method.md section 6); status = (alive, lost balance, beyond a joint limit, non-finite), 1
        or 0; track = (least support margin [m], the seat's last vertical force [N], 0, 0). A
        candidate whose new state is not finite keeps its last state and stops counting
        (alive = 0). Returns the next (q, qd, act, work, status, track)."""
        alive = status[0]
        torque, act_next, effort, muscle_power = muscle_torques(model, q, qd, excitation, act, dynamics, dt)
        tau = torque + joint_passive(model, q, qd)
        cosp, sinp, phid, wx, wy, ux, uy, shift, grow = chain_kinematics(model, q, qd)
        seat, seat_force, seat_row, seat_need = seat_reaction(model, qd, phid, wx, wy, shift)
        pdd = link_accelerations(model, tau, phid, wx, wy, ux, uy, shift, grow, seat_force)
        pdd, seat = seat_held(model, tau, phid, wx, wy, ux, uy, shift, grow, seat, seat_force, seat_row, seat_need, pdd)
        grf_x, grf_y, moment = ground_reaction(model, tau, phid, pdd, ux, uy, shift, seat)
        inside = support_margin(model, moment, grf_y, seat)
        power = wp.abs(vmul(torque[0], qd[0])) + wp.abs(vmul(torque[1], qd[1]))
        power += wp.abs(vmul(torque[2], qd[2])) + wp.abs(vmul(torque[3], qd[3]))
        costs = pack(power, segment_power(model, cosp, sinp, phid, pdd, wx, wy, shift, qd[1]), muscle_power, effort)
        # semi-implicit Euler in joint angles (qdd from the link accelerations)
        free = model.joint_free
        qd_next = pack(
            (qd[0] + pdd[0] * dt) * free[0],
            (qd[1] + (pdd[0] - pdd[1]) * dt) * free[1],
            (qd[2] + (pdd[2] - pdd[1]) * dt) * free[2],
            (qd[3] + (pdd[3] - pdd[2]) * dt) * free[3],
        )
        q_next = q + qd_next * dt
        finite = T(1.0)
        outside = T(0.0)
        for j in range(4):
            finite = vmul(finite, vmul(vfinite(q_next[j]), vfinite(qd_next[j])))
            outside = wp.max(outside, voutside(q_next[j], model.joint_min[j], model.joint_max[j]))
        still = vmul(alive, finite)
        out_status = pack(
            still,
            vwhere(alive, wp.max(status[1], vunbalanced(inside, grf_y)), status[1]),
            vwhere(still, wp.max(status[2], outside), status[2]),
            wp.max(status[3], alive - finite),
        )
        out_track = pack(
            vwhere(alive, wp.min(track[0], vnan_to(inside, -1.0e30)), track[0]),
            vwhere(alive, seat[1], track[1]),
            T(0.0),
            T(0.0),
        )
        out_q, out_qd, out_work = J(0.0), J(0.0), J(0.0)
        for j in range(4):
            out_q[j] = vwhere(still, q_next[j], q[j])
            out_qd[j] = vwhere(still, qd_next[j], qd[j])
            out_work[j] = vwhere(alive, work[j] + costs[j] * dt, work[j])
        out_act = M(0.0)
        for i in range(nmuscle):
            out_act[i] = vwhere(alive, act_next[i], act[i])
        return out_q, out_qd, out_act, out_work, out_status, out_track

    return SimpleNamespace(**{name: value for name, value in locals().items() if isinstance(value, wp.Function)})
