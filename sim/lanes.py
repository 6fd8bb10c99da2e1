"""CPU rollout kernel: each Warp thread simulates ``lanes`` candidates at once, one per SIMD lane.

Warp's CPU back end runs a launch's threads one after another as scalar code. With one
candidate per thread (``sim.kernels``) the core mostly waits on the step's serial latency:
the Cholesky solve's square roots and divisions, then sin/cos of the next step's angles.
Here every per-candidate quantity is a ``wp.vec`` of ``lanes`` candidates and every operation
is elementwise. Warp writes those as fixed-length C++ loops, which clang turns into AVX or
AVX-512 instructions, so one instruction stream advances ``lanes`` independent candidates.

What changes against the scalar kernel, and nothing else does (same equations, same outputs):
- exp, sin and cos are branch-free polynomial versions (``vexp``, ``vsin``, ``vcos``, native
  C++ loops that vectorise), within 2 float32 ulp of libm on the ranges a rollout meets;
- the scalar kernel's per-candidate branches are per-lane selects (``vwhere``) or exact
  branch-free forms (``force_velocity_lanes``, ``passive_lanes``, ``limit_lanes``);
- a candidate whose state turns non-finite is frozen by a lane mask where the scalar kernel
  breaks out of its loop; its remaining trajectory rows repeat its last finite state.

Tests hold this kernel to the float64 reference (``sim.reference``) and to the scalar kernel.
"""

# No "from __future__ import annotations": the lane funcs are annotated with a closure type.

import functools

import warp as wp
from muscleplan.sim.kernels import (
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
    MAX_MUSCLES,
    PLAIN,
    ModelArrays,
    Variant,
)
from muscleplan.sim.types import FLAG_BALANCE, FLAG_JOINT_LIMIT, FLAG_NONFINITE, SEAT_FRICTION_DAMPING, SEAT_POINTS

_BALANCE = wp.constant(FLAG_BALANCE)
_JOINT_LIMIT = wp.constant(FLAG_JOINT_LIMIT)
_NONFINITE = wp.constant(FLAG_NONFINITE)

LANE_WIDTHS = (8, 16)
"""Lane counts the kernel is built for (16 fills an AVX-512 register, 8 an AVX one)."""


@functools.cache
def default_lanes() -> int:
    """16 where the CPU has AVX-512 (measured fastest there), else 8."""
    try:
        with open("/proc/cpuinfo", encoding="ascii", errors="replace") as cpuinfo:
            flags = next((line for line in cpuinfo if line.startswith("flags")), "")
    except OSError:
        flags = ""
    return 16 if " avx512f" in flags else 8


# --- native lane primitives ----------------------------------------------------------------
# Each is one fixed-length loop of straight-line float code: clang vectorises it (compares
# become masks, ?: becomes a blend). Constants: Cephes expf / sinf / cosf (S. L. Moshier).

_EXP = """
    auto out = x;
    for (unsigned l = 0; l < {n}u; ++l) {{
        const float v = __builtin_fminf(__builtin_fmaxf(x[l], -87.3f), 88.3f);
        const float k = __builtin_rintf(v * 1.44269504088896341f);
        const float r = (v - k * 0.693359375f) + k * 2.12194440e-4f;
        float p = 1.9875691500e-4f;
        p = p * r + 1.3981999507e-3f;
        p = p * r + 8.3334519073e-3f;
        p = p * r + 4.1665795894e-2f;
        p = p * r + 1.6666665459e-1f;
        p = p * r + 5.0000001201e-1f;
        p = p * (r * r) + r + 1.0f;
        const int bits = ((int)k + 127) << 23;
        float scale;
        __builtin_memcpy(&scale, &bits, sizeof(float));
        float e = p * scale;
        e = x[l] > 88.3f ? __builtin_inff() : e;
        e = x[l] < -87.3f ? 0.0f : e;
        out[l] = x[l] == x[l] ? e : x[l];
    }}
    return out;
"""

# sin and cos: reduce by multiples k of pi/2 (three-part Cody-Waite split, exact for |k| < 2^16),
# evaluate both polynomials on [-pi/4, pi/4], then pick and sign by the quadrant k mod 4.
_TRIG = """
    auto out = x;
    for (unsigned l = 0; l < {n}u; ++l) {{
        const float k = __builtin_rintf(x[l] * 0.636619772367581343f);
        const float r = ((x[l] - k * 1.5703125f) - k * 4.837512969970703125e-4f) - k * 7.54978995489188216e-8f;
        const float r2 = r * r;
        const float s = r + r * r2 * (-1.6666654611e-1f + r2 * (8.3321608736e-3f + r2 * -1.9515295891e-4f));
        const float c = 1.0f - 0.5f * r2
            + r2 * r2 * (4.166664568298827e-2f + r2 * (-1.388731625493765e-3f + r2 * 2.443315711809948e-5f));
        const float m = k - 4.0f * __builtin_floorf(k * 0.25f);
        const bool odd = m == 1.0f || m == 3.0f;
        {body}
    }}
    return out;
"""
_SIN = "const float v = odd ? c : s; out[l] = m >= 2.0f ? -v : v;"
_COS = "const float v = odd ? s : c; out[l] = (m == 1.0f || m == 2.0f) ? -v : v;"

# log: x = m 2^e with m in [sqrt(1/2), sqrt(2)), log(m) by Cephes logf's polynomial in m - 1.
_LOG = """
    auto out = x;
    for (unsigned l = 0; l < {n}u; ++l) {{
        const float v = x[l];
        int bits;
        __builtin_memcpy(&bits, &v, sizeof(float));
        int e = ((bits >> 23) & 0xff) - 126;
        const int mbits = (bits & 0x807fffff) | 0x3f000000;  // mantissa in [0.5, 1)
        float m;
        __builtin_memcpy(&m, &mbits, sizeof(float));
        const bool low = m < 0.707106781186547524f;
        e = low ? e - 1 : e;
        m = low ? m + m - 1.0f : m - 1.0f;
        const float z = m * m;
        float p = 7.0376836292e-2f;
        p = p * m - 1.1514610310e-1f;
        p = p * m + 1.1676998740e-1f;
        p = p * m - 1.2420140846e-1f;
        p = p * m + 1.4249322787e-1f;
        p = p * m - 1.6668057665e-1f;
        p = p * m + 2.0000714765e-1f;
        p = p * m - 2.4999993993e-1f;
        p = p * m + 3.3333331174e-1f;
        const float fe = (float)e;
        float r = p * m * z - 2.12194440e-4f * fe - 0.5f * z + m + 0.693359375f * fe;
        r = v > 0.0f ? r : (v == 0.0f ? -__builtin_inff() : __builtin_nanf(""));
        r = v == __builtin_inff() ? v : r;
        out[l] = v == v ? r : v;
    }}
    return out;
"""

_WHERE = """
    auto out = a;
    for (unsigned l = 0; l < {n}u; ++l) out[l] = c[l] > 0.0f ? a[l] : b[l];
    return out;
"""
_SQRT = """
    auto out = x;
    for (unsigned l = 0; l < {n}u; ++l) out[l] = __builtin_sqrtf(x[l]);
    return out;
"""
_FINITE = """
    auto out = x;
    for (unsigned l = 0; l < {n}u; ++l) {{
        const float v = x[l] - x[l];  // 0 when finite, NaN for inf or NaN
        out[l] = v == v ? 1.0f : 0.0f;
    }}
    return out;
"""
_UNBALANCED = """
    auto out = inside;
    for (unsigned l = 0; l < {n}u; ++l) out[l] = (inside[l] >= 0.0f && grf_y[l] >= 0.0f) ? 0.0f : 1.0f;
    return out;
"""
_OUTSIDE = """
    auto out = x;
    for (unsigned l = 0; l < {n}u; ++l) out[l] = (x[l] < lo || x[l] > hi) ? 1.0f : 0.0f;
    return out;
"""
_NAN_TO = """
    auto out = x;
    for (unsigned l = 0; l < {n}u; ++l) out[l] = x[l] == x[l] ? x[l] : value;
    return out;
"""


@functools.cache
def primitives(lanes: int) -> dict:
    """The lane type ``vl`` and native primitives for ``lanes`` lanes (see the module docstring).

    vexp, vsin, vcos, vsqrt(x); vwhere(c, a, b) = c > 0 ? a : b per lane; vfinite(x) = 1 for
    finite lanes else 0; vunbalanced(inside, grf_y) = 0 where both >= 0 else 1 (NaN -> 1);
    voutside(x, lo, hi) = 1 where x < lo or x > hi; vnan_to(x, value) replaces NaN lanes.
    """
    if lanes not in LANE_WIDTHS:
        raise ValueError(f"lanes = {lanes}: expected one of {LANE_WIDTHS}")
    vl = wp.types.vector(length=lanes, dtype=wp.float32)
    # The stubs are decorated in place: Warp takes a native function's return type from its
    # annotation only under a literal ``@wp.func_native(...)``, resolved in this frame. Each
    # width's functions are overloads of one name (their lane types differ).

    @wp.func_native(_EXP.format(n=lanes))
    def vexp(x: vl) -> vl: ...

    @wp.func_native(_TRIG.replace("{body}", _SIN).format(n=lanes))
    def vsin(x: vl) -> vl: ...

    @wp.func_native(_TRIG.replace("{body}", _COS).format(n=lanes))
    def vcos(x: vl) -> vl: ...

    @wp.func_native(_SQRT.format(n=lanes))
    def vsqrt(x: vl) -> vl: ...

    @wp.func_native(_LOG.format(n=lanes))
    def vlog(x: vl) -> vl: ...

    @wp.func_native(_WHERE.format(n=lanes))
    def vwhere(c: vl, a: vl, b: vl) -> vl: ...

    @wp.func_native(_FINITE.format(n=lanes))
    def vfinite(x: vl) -> vl: ...

    @wp.func_native(_UNBALANCED.format(n=lanes))
    def vunbalanced(inside: vl, grf_y: vl) -> vl: ...

    @wp.func_native(_OUTSIDE.format(n=lanes))
    def voutside(x: vl, lo: float, hi: float) -> vl: ...

    @wp.func_native(_NAN_TO.format(n=lanes))
    def vnan_to(x: vl, value: float) -> vl: ...

    return {
        "vl": vl,
        "vexp": vexp,
        "vsin": vsin,
        "vcos": vcos,
        "vsqrt": vsqrt,
        "vlog": vlog,
        "vwhere": vwhere,
        "vfinite": vfinite,
        "vunbalanced": vunbalanced,
        "voutside": voutside,
        "vnan_to": vnan_to,
    }


def _make_rollout(nmuscle: int, nbody: int, lanes: int, variant: Variant):
    """The lane rollout kernel for ``nmuscle`` muscles and ``nbody`` bodies (compile-time
    counts, unrolled as in ``sim.kernels``). Thread t simulates candidates
    offset + t * lanes + l for l < lanes, those below ``end``."""
    p = primitives(lanes)
    linear, dgf, pennated, shifting, seated = variant  # closure constants (sim.kernels.Variant)
    share0, share1 = float(SEAT_POINTS[0]), float(SEAT_POINTS[1])  # closure constants of the kernel
    friction_slope = -float(SEAT_FRICTION_DAMPING)
    vl, vexp, vsin, vcos, vsqrt, vlog = p["vl"], p["vexp"], p["vsin"], p["vcos"], p["vsqrt"], p["vlog"]
    vwhere, vfinite, vunbalanced, voutside, vnan_to = (
        p["vwhere"], p["vfinite"], p["vunbalanced"], p["voutside"], p["vnan_to"]
    )  # fmt: skip
    mat_joint = wp.types.matrix(shape=(4, lanes), dtype=wp.float32)
    mat_muscle = wp.types.matrix(shape=(MAX_MUSCLES, lanes), dtype=wp.float32)

    @wp.func
    def force_velocity_lanes(v: vl, v_max: vl, v_sh: float, v_shl: float, v_ml: float):
        """The scalar kernel's piecewise F_vce without branches. Lengthening uses v+ = max(v, 0),
        shortening v- = clamp(v, -v_max, 0); each piece is exactly 1 at 0, so their product
        is the piece that applies (and 0 for v <= -v_max)."""
        zero = vl(0.0)
        pos = wp.max(v, zero)
        neg = wp.max(wp.min(v, zero), -v_max)
        c = v_shl * v_sh * v_max
        lengthening = wp.cw_div(c + pos * v_ml, c + pos)
        shortening = wp.cw_div((v_max + neg) * v_sh, v_max * v_sh - neg)
        return wp.cw_mul(lengthening, shortening)

    @wp.func
    def passive_lanes(l_ce: vl, l_opt: float, pe_rate: float, pe_norm: float):
        """(exp(pe_rate max(l_ce - l_opt, 0)) - 1) pe_norm: exactly 0 when not stretched."""
        stretch = wp.max(l_ce - vl(l_opt), vl(0.0))
        return (vexp(stretch * pe_rate) - vl(1.0)) * pe_norm

    @wp.func
    def limit_lanes(q: vl, qd: vl, lo: float, hi: float, k: float, s: float, c: float):
        """The joint-limit torque of ``sim.kernels.limit_torque`` for each lane."""
        zero = vl(0.0)
        over = vexp(wp.max(q - vl(hi), zero) / s) - vl(1.0)
        under = vexp(wp.max(vl(lo) - q, zero) / s) - vl(1.0)
        outside = wp.max(q - vl(hi), vl(lo) - q)
        return (under - over) * k - vwhere(outside, qd * c, zero)

    @wp.func
    def rotate_lanes(cosp: vl, sinp: vl, x: float, y: float):
        """Link-frame (x, y) -> world, per lane (``sim.kernels.rotate``)."""
        return cosp * x + sinp * y, cosp * y - sinp * x

    @wp.func
    def rotate_each(cosp: vl, sinp: vl, x: vl, y: vl):
        """Per-lane link-frame (x, y) -> world."""
        return wp.cw_mul(cosp, x) + wp.cw_mul(sinp, y), wp.cw_mul(cosp, y) - wp.cw_mul(sinp, x)

    @wp.func
    def cubic_lanes(x: vl, c1: float, c2: float, c3: float):
        """c1 x + c2 x^2 + c3 x^3 and its first and second derivatives in x, per lane."""
        value = wp.cw_mul(wp.cw_mul(x * c3 + vl(c2), x) + vl(c1), x)
        slope = wp.cw_mul(x * (3.0 * c3) + vl(2.0 * c2), x) + vl(c1)
        return value, slope, x * (6.0 * c3) + vl(2.0 * c2)

    @wp.func
    def seat_lanes(model: ModelArrays, px: vl, py: vl, vx: vl, vy: vl):
        """``sim.kernels.seat_push`` per lane: the seat's (F_x, F_y) on a thigh point."""
        box, spring = model.seat_box, model.seat_spring
        pen = vl(box[0]) - py
        normal = wp.max(pen * spring[0] - vy * spring[1], vl(0.0))
        normal = vwhere(pen, vwhere(vl(box[1]) - px, vwhere(px - vl(box[2]), normal, vl(0.0)), vl(0.0)), vl(0.0))
        limit = normal * spring[2]
        return wp.min(wp.max(vx * friction_slope, -limit), limit), normal

    @wp.func
    def cross_lanes(ax: vl, ay: vl, bx: vl, by: vl):
        return wp.cw_mul(ax, by) - wp.cw_mul(ay, bx)

    @wp.func
    def horner7_lanes(coef: wp.array2d(dtype=float), i: int, row: int, x: vl):
        """``sim.kernels.horner7`` per lane."""
        g = vl(0.0)
        gd = vl(0.0)
        for k in range(7):
            gd = wp.cw_mul(gd, x) + g
            g = wp.cw_mul(g, x) + vl(coef[i, 7 * row + 6 - k])
        return g, gd

    @wp.func
    def path_lanes(coef: wp.array2d(dtype=float), i: int, two_joints: int, x0: vl, x1: vl):
        """``sim.kernels.path_length`` per lane: (L, dL/dx0, dL/dx1)."""
        length, d1 = horner7_lanes(coef, i, 0, x1)
        d0 = vl(0.0)
        if two_joints != 0:
            power = vl(1.0)
            dpower = vl(0.0)
            for p0 in range(1, 7):
                dpower = wp.cw_mul(dpower, x0) + power
                power = wp.cw_mul(power, x0)
                g, gd = horner7_lanes(coef, i, p0, x1)
                length += wp.cw_mul(power, g)
                d1 += wp.cw_mul(power, gd)
                d0 += wp.cw_mul(dpower, g)
        return length, d0, d1

    @wp.func
    def dgf_bump_lanes(x: vl, b1: float, b2: float, b3: float, b4: float):
        s = x * b4 + vl(b3)
        d = x - vl(b2)
        return vexp(wp.cw_div(wp.cw_mul(d, d), wp.cw_mul(s, s)) * -0.5) * b1

    @wp.func
    def dgf_active_lanes(norm_length: vl, inv_scale: float):
        """``sim.kernels.dgf_active`` per lane."""
        x = (norm_length - vl(1.0)) * inv_scale + vl(1.0)
        return (
            dgf_bump_lanes(x, 0.8150671134243542, 1.055033428970575, 0.162384573599574, 0.063303448465465)
            + dgf_bump_lanes(x, 0.433004984392647, 0.716775413397760, -0.029947116970696, 0.200356847296188)
            + dgf_bump_lanes(x, 0.1, 1.0, 0.353553390593274, 0.0)
        )

    @wp.func
    def dgf_velocity_lanes(norm_velocity: vl):
        """``sim.kernels.dgf_velocity`` per lane (asinh through its odd symmetry)."""
        y = norm_velocity * -8.149 - vl(0.374)
        ay = wp.abs(y)
        magnitude = vlog(ay + vsqrt(wp.cw_mul(ay, ay) + vl(1.0)))
        signed = vwhere(-y, -magnitude, magnitude)
        return signed * -0.3211346127989808 + vl(0.8825327733249912)

    @wp.func
    def pick(k: int, v0: vl, v1: vl, v2: vl, v3: vl):
        """Link k's value (k is the same for all lanes: a body's link)."""
        if k == 0:
            return v0
        if k == 1:
            return v1
        if k == 2:
            return v2
        return v3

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
        end: int,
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
        base = wp.tid() * lanes + offset
        # start states, lanes gathered (the last group's missing lanes repeat candidate end - 1)
        q = mat_joint(0.0)
        qd = mat_joint(0.0)
        act = mat_muscle(0.0)
        excitation = mat_muscle(0.0)
        for lane in range(lanes):
            c = wp.min(base + lane, end - 1)
            for j in range(4):
                q[j, lane] = q_start[c][j]
                qd[j, lane] = qd_start[c][j]
            for i in range(nmuscle):
                act[i, lane] = act_start[c, i]
        per_segment = steps // control.shape[1]
        zero = vl(0.0)
        one = vl(1.0)
        alive = one  # 0 once a lane's state has turned non-finite (frozen from then on)
        lost_balance = zero
        beyond_limit = zero
        nonfinite = zero
        margin = vl(1.0e30)
        torque_work = zero
        segment_work = zero
        muscle_work = zero
        effort_sum = zero
        seat_last = zero
        free = model.joint_free
        g = model.gravity
        for step in range(steps):
            if step % per_segment == 0:
                segment = step // per_segment
                for i in range(nmuscle):
                    row = vl(0.0)
                    for lane in range(lanes):
                        row[lane] = control[wp.min(base + lane, end - 1), segment, i]
                    excitation[i] = wp.min(wp.max(row, zero), one)
            q0, q1, q2, q3 = q[0], q[1], q[2], q[3]
            qd0, qd1, qd2, qd3 = qd[0], qd[1], qd[2], qd[3]
            # 1-3. activations, muscle forces and joint torques
            effort = vl(0.0)
            muscle_power = vl(0.0)
            tq0, tq1, tq2, tq3 = vl(0.0), vl(0.0), vl(0.0), vl(0.0)
            for i in range(nmuscle):
                e = excitation[i]
                a = e
                if activation_dynamics != 0:
                    a = act[i]
                    rising = e - a
                    time_constant = vwhere(rising, vl(model.tau_activation), vl(model.tau_deactivation))
                    updated = a + wp.cw_div(rising, time_constant) * dt
                    updated = wp.min(wp.max(updated, vl(model.activation_min)), one)
                    act[i] = vwhere(alive, updated, a)
                else:
                    act[i] = vwhere(alive, e, act[i])
                effort += wp.cw_mul(a, a)
                prm = model.muscle_rows[i]
                # path: L(q) and r = -dL/dq (sim.kernels, steps 2-3); the joints are uniform
                r0, r1, r2, r3 = vl(0.0), vl(0.0), vl(0.0), vl(0.0)
                along = vl(0.0)  # the fibre's projection on the path, L(q) - l_tendon
                if wp.static(linear):
                    r0, r1, r2, r3 = vl(prm[M_ARM]), vl(prm[M_ARM + 1]), vl(prm[M_ARM + 2]), vl(prm[M_ARM + 3])
                    along = vl(prm[M_L0]) - (
                        q0 * prm[M_ARM] + q1 * prm[M_ARM + 1] + q2 * prm[M_ARM + 2] + q3 * prm[M_ARM + 3]
                    )
                else:
                    info = model.path_info[i]
                    j0 = int(info[0])
                    j1 = int(info[1])
                    length, d0, d1 = path_lanes(
                        model.path_coef, i, int(info[2]), pick(j0, q0, q1, q2, q3), pick(j1, q0, q1, q2, q3)
                    )
                    r0 = -(d0 * wp.where(j0 == 0, 1.0, 0.0) + d1 * wp.where(j1 == 0, 1.0, 0.0))
                    r1 = -(d0 * wp.where(j0 == 1, 1.0, 0.0) + d1 * wp.where(j1 == 1, 1.0, 0.0))
                    r2 = -(d0 * wp.where(j0 == 2, 1.0, 0.0) + d1 * wp.where(j1 == 2, 1.0, 0.0))
                    r3 = -(d0 * wp.where(j0 == 3, 1.0, 0.0) + d1 * wp.where(j1 == 3, 1.0, 0.0))
                    along = length - vl(prm[M_LTENDON])
                rate = -(wp.cw_mul(qd0, r0) + wp.cw_mul(qd1, r1) + wp.cw_mul(qd2, r2) + wp.cw_mul(qd3, r3))
                width = prm[M_PENN_W]
                l_ce = along
                cos_alpha = one
                if wp.static(pennated):
                    if width > 0.0:
                        l_ce = vsqrt(wp.cw_mul(along, along) + vl(width * width))
                        cos_alpha = wp.cw_div(along, l_ce)
                v_ce = wp.cw_mul(rate, cos_alpha)
                f_pe = passive_lanes(l_ce, prm[M_LOPT], prm[M_PE_RATE], prm[M_PE_NORM])
                f = vl(0.0)
                if wp.static(dgf):
                    v_norm = v_ce / prm[M_VVM]
                    f_act = wp.cw_mul(
                        wp.cw_mul(a, dgf_active_lanes(l_ce / prm[M_LOPT], prm[M_FL_SCALE])), dgf_velocity_lanes(v_norm)
                    )
                    f = wp.cw_mul((f_act + f_pe + v_norm * prm[M_DAMPING]) * prm[M_FMAX], cos_alpha)
                else:
                    x = (l_ce - vl(prm[M_LOPT])) * prm[M_INV_WIDTH]
                    f_lce = vexp(-wp.cw_mul(x, x))
                    v_max = (one - (one - wp.cw_mul(a, f_lce)) * prm[M_VER]) * prm[M_VVM]
                    f_vce = force_velocity_lanes(v_ce, v_max, prm[M_VSH], prm[M_VSHL], prm[M_VML])
                    f = wp.cw_mul((wp.cw_mul(wp.cw_mul(a, f_lce), f_vce) + f_pe) * prm[M_FMAX], cos_alpha)
                tq0 += wp.cw_mul(f, r0)
                tq1 += wp.cw_mul(f, r1)
                tq2 += wp.cw_mul(f, r2)
                tq3 += wp.cw_mul(f, r3)
                muscle_power += wp.abs(wp.cw_mul(f, rate))
            k_lim, s_lim, c_lim = model.limit_stiffness, model.limit_angle_scale, model.limit_damping
            lo, hi, damping = model.joint_min, model.joint_max, model.joint_damping
            tau0 = tq0 + limit_lanes(q0, qd0, lo[0], hi[0], k_lim, s_lim, c_lim) - qd0 * damping[0]
            tau1 = tq1 + limit_lanes(q1, qd1, lo[1], hi[1], k_lim, s_lim, c_lim) - qd1 * damping[1]
            tau2 = tq2 + limit_lanes(q2, qd2, lo[2], hi[2], k_lim, s_lim, c_lim) - qd2 * damping[2]
            tau3 = tq3 + limit_lanes(q3, qd3, lo[3], hi[3], k_lim, s_lim, c_lim) - qd3 * damping[3]
            # 4. kinematics: link angles, w_k = R n_k and u_k = R v_k (sim.kernels, step 4)
            phi1 = q0 - q1
            phi2 = phi1 + q2
            phi3 = phi2 + q3
            pd0 = qd0
            pd1 = qd0 - qd1
            pd2 = pd1 + qd2
            pd3 = pd2 + qd3
            c0, c1, c2, c3 = vcos(q0), vcos(phi1), vcos(phi2), vcos(phi3)
            s0, s1, s2, s3 = vsin(q0), vsin(phi1), vsin(phi2), vsin(phi3)
            nxt, mom = model.link_next, model.link_moment
            w0x, w0y = rotate_lanes(c0, s0, nxt[0, 0], nxt[1, 0])
            w1x, w1y = rotate_lanes(c1, s1, nxt[0, 1], nxt[1, 1])
            w2x, w2y = rotate_lanes(c2, s2, nxt[0, 2], nxt[1, 2])
            u0x, u0y = rotate_lanes(c0, s0, mom[0, 0], mom[1, 0])
            u1x, u1y = rotate_lanes(c1, s1, mom[0, 1], mom[1, 1])
            u2x, u2y = rotate_lanes(c2, s2, mom[0, 2], mom[1, 2])
            u3x, u3y = rotate_lanes(c3, s3, mom[0, 3], mom[1, 3])
            # 4b. a translating knee centre (sim.kernels, step 4b): slide D = R d', centre_acc
            m_up = model.mass_above_knee
            slx, sly, cax, cay = zero, zero, zero, zero
            grow = zero  # m_up (|n_0 + d|^2 - |n_0|^2), the change of M_phi[0, 0]
            if wp.static(shifting):
                k1, k2, k3 = model.knee_shift1, model.knee_shift2, model.knee_shift3
                dfx, gfx, hfx = cubic_lanes(q1, k1[0], k2[0], k3[0])
                dfy, gfy, hfy = cubic_lanes(q1, k1[1], k2[1], k3[1])
                sx, sy = rotate_each(c0, s0, dfx, dfy)
                w0x += sx
                w0y += sy
                u0x += sx * m_up
                u0y += sy * m_up
                grow = (
                    dfx * (2.0 * nxt[0, 0]) + dfy * (2.0 * nxt[1, 0]) + wp.cw_mul(dfx, dfx) + wp.cw_mul(dfy, dfy)
                ) * m_up
                slx, sly = rotate_each(c0, s0, gfx, gfy)
                hx, hy = rotate_each(c0, s0, hfx, hfy)
                twice = wp.cw_mul(pd0, qd1) * 2.0
                knee_sq = wp.cw_mul(qd1, qd1)
                cax = wp.cw_mul(sly, twice) + wp.cw_mul(hx, knee_sq)
                cay = -wp.cw_mul(slx, twice) + wp.cw_mul(hy, knee_sq)
            # 4c. the seat's push on the thigh (sim.kernels, step 4c)
            seat_x, seat_y, seat_q0, seat_q1, seat_m = zero, zero, zero, zero, zero
            if wp.static(seated):
                kvx = wp.cw_mul(w0y, pd0) + wp.cw_mul(slx, qd1)
                kvy = -wp.cw_mul(w0x, pd0) + wp.cw_mul(sly, qd1)
                for p in range(2):
                    share = share0
                    if p == 1:
                        share = share1
                    px, py = w0x + w1x * share, vl(model.ankle_height) + w0y + w1y * share
                    fx, fy = seat_lanes(
                        model, px, py, kvx + wp.cw_mul(w1y, pd1) * share, kvy - wp.cw_mul(w1x, pd1) * share
                    )
                    seat_x += fx
                    seat_y += fy
                    seat_m += cross_lanes(px, py, fx, fy)
                    along = wp.cw_mul(fx, slx) + wp.cw_mul(fy, sly)
                    seat_q0 += wp.cw_mul(fx, w0y) - wp.cw_mul(fy, w0x) + along
                    seat_q1 += (wp.cw_mul(fx, w1y) - wp.cw_mul(fy, w1x)) * share - along
            # 5. M_phi phidd = S^-T tau + Q_gravity + Q_centripetal (sim.kernels, step 5)
            diag = model.link_diag
            m00, m11, m22, m33 = vl(diag[0]), vl(diag[1]), vl(diag[2]), vl(diag[3])
            m01 = wp.cw_mul(w0x, u1x) + wp.cw_mul(w0y, u1y)
            m02 = wp.cw_mul(w0x, u2x) + wp.cw_mul(w0y, u2y)
            m03 = wp.cw_mul(w0x, u3x) + wp.cw_mul(w0y, u3y)
            m12 = wp.cw_mul(w1x, u2x) + wp.cw_mul(w1y, u2y)
            m13 = wp.cw_mul(w1x, u3x) + wp.cw_mul(w1y, u3y)
            m23 = wp.cw_mul(w2x, u3x) + wp.cw_mul(w2y, u3y)
            sq0, sq1, sq2, sq3 = wp.cw_mul(pd0, pd0), wp.cw_mul(pd1, pd1), wp.cw_mul(pd2, pd2), wp.cw_mul(pd3, pd3)
            rhs0 = tau0 + tau1 + u0x * g + seat_q0
            rhs0 -= wp.cw_mul(sq1, cross_lanes(w0x, w0y, u1x, u1y))
            rhs0 -= wp.cw_mul(sq2, cross_lanes(w0x, w0y, u2x, u2y))
            rhs0 -= wp.cw_mul(sq3, cross_lanes(w0x, w0y, u3x, u3y))
            rhs1 = -tau1 - tau2 + u1x * g + seat_q1
            rhs1 -= wp.cw_mul(sq2, cross_lanes(w1x, w1y, u2x, u2y))
            rhs1 -= wp.cw_mul(sq3, cross_lanes(w1x, w1y, u3x, u3y))
            rhs1 -= wp.cw_mul(sq0, cross_lanes(u1x, u1y, w0x, w0y))
            rhs2 = tau2 - tau3 + u2x * g
            rhs2 -= wp.cw_mul(sq3, cross_lanes(w2x, w2y, u3x, u3y))
            rhs2 -= wp.cw_mul(sq0, cross_lanes(u2x, u2y, w0x, w0y))
            rhs2 -= wp.cw_mul(sq1, cross_lanes(u2x, u2y, w1x, w1y))
            rhs3 = tau3 + u3x * g
            rhs3 -= wp.cw_mul(sq0, cross_lanes(u3x, u3y, w0x, w0y))
            rhs3 -= wp.cw_mul(sq1, cross_lanes(u3x, u3y, w1x, w1y))
            rhs3 -= wp.cw_mul(sq2, cross_lanes(u3x, u3y, w2x, w2y))
            if wp.static(shifting):
                # the knee-centre terms of sim.kernels step 5; perp(v) . D = v_y D_x - v_x D_y
                m00 += grow
                cc0 = (wp.cw_mul(w0y, slx) - wp.cw_mul(w0x, sly)) * m_up
                cc1 = wp.cw_mul(u1y, slx) - wp.cw_mul(u1x, sly)
                cc2 = wp.cw_mul(u2y, slx) - wp.cw_mul(u2x, sly)
                cc3 = wp.cw_mul(u3y, slx) - wp.cw_mul(u3x, sly)
                pull = (
                    wp.cw_mul(slx, wp.cw_mul(w0x, sq0) - cax) + wp.cw_mul(sly, wp.cw_mul(w0y, sq0) - cay) - sly * g
                ) * m_up
                pull += wp.cw_mul(wp.cw_mul(slx, u1x) + wp.cw_mul(sly, u1y), sq1)
                pull += wp.cw_mul(wp.cw_mul(slx, u2x) + wp.cw_mul(sly, u2y), sq2)
                pull += wp.cw_mul(wp.cw_mul(slx, u3x) + wp.cw_mul(sly, u3y), sq3)
                kappa = (wp.cw_mul(slx, slx) + wp.cw_mul(sly, sly)) * m_up
                m00 += cc0 * 2.0 + kappa
                m11 += kappa - cc1 * 2.0
                m01 += cc1 - cc0 - kappa
                m02 += cc2
                m12 -= cc2
                m03 += cc3
                m13 -= cc3
                rhs0 += pull - (wp.cw_mul(w0y, cax) - wp.cw_mul(w0x, cay)) * m_up
                rhs1 -= pull + wp.cw_mul(u1y, cax) - wp.cw_mul(u1x, cay)
                rhs2 -= wp.cw_mul(u2y, cax) - wp.cw_mul(u2x, cay)
                rhs3 -= wp.cw_mul(u3y, cax) - wp.cw_mul(u3x, cay)
            # locked joints fold the outer link into the one below (sim.kernels.fold_locked)
            if free[3] == 0.0:
                m02 += m03
                m12 += m13
                m22 = m22 + 2.0 * m23 + m33
                m03 = zero
                m13 = zero
                m23 = zero
                m33 = one
                rhs2 += rhs3
                rhs3 = zero
            if free[2] == 0.0:
                m01 += m02
                m13 += m23
                m11 = m11 + 2.0 * m12 + m22
                m02 = zero
                m12 = zero
                m23 = zero
                m22 = one
                rhs1 += rhs2
                rhs2 = zero
            if free[1] == 0.0:
                m02 += m12
                m03 += m13
                m00 = m00 + 2.0 * m01 + m11
                m01 = zero
                m12 = zero
                m13 = zero
                m11 = one
                rhs0 += rhs1
                rhs1 = zero
            # Cholesky with reciprocal diagonals (sim.kernels.solve_spd4)
            d0 = wp.cw_div(one, vsqrt(m00))
            l10 = wp.cw_mul(m01, d0)
            l20 = wp.cw_mul(m02, d0)
            l30 = wp.cw_mul(m03, d0)
            d1 = wp.cw_div(one, vsqrt(m11 - wp.cw_mul(l10, l10)))
            l21 = wp.cw_mul(m12 - wp.cw_mul(l20, l10), d1)
            l31 = wp.cw_mul(m13 - wp.cw_mul(l30, l10), d1)
            d2 = wp.cw_div(one, vsqrt(m22 - wp.cw_mul(l20, l20) - wp.cw_mul(l21, l21)))
            l32 = wp.cw_mul(m23 - wp.cw_mul(l30, l20) - wp.cw_mul(l31, l21), d2)
            d3 = wp.cw_div(one, vsqrt(m33 - wp.cw_mul(l30, l30) - wp.cw_mul(l31, l31) - wp.cw_mul(l32, l32)))
            y0 = wp.cw_mul(rhs0, d0)
            y1 = wp.cw_mul(rhs1 - wp.cw_mul(l10, y0), d1)
            y2 = wp.cw_mul(rhs2 - wp.cw_mul(l20, y0) - wp.cw_mul(l21, y1), d2)
            y3 = wp.cw_mul(rhs3 - wp.cw_mul(l30, y0) - wp.cw_mul(l31, y1) - wp.cw_mul(l32, y2), d3)
            pdd3 = wp.cw_mul(y3, d3)
            pdd2 = wp.cw_mul(y2 - wp.cw_mul(l32, pdd3), d2)
            pdd1 = wp.cw_mul(y1 - wp.cw_mul(l21, pdd2) - wp.cw_mul(l31, pdd3), d1)
            pdd0 = wp.cw_mul(y0 - wp.cw_mul(l10, pdd1) - wp.cw_mul(l20, pdd2) - wp.cw_mul(l30, pdd3), d0)
            if free[1] == 0.0:
                pdd1 = pdd0
            if free[2] == 0.0:
                pdd2 = pdd1
            if free[3] == 0.0:
                pdd3 = pdd2
            # 6. ground reaction and centre of pressure (sim.kernels, step 6)
            grf_x = wp.cw_mul(u0y, pdd0) - wp.cw_mul(u0x, sq0) + wp.cw_mul(u1y, pdd1) - wp.cw_mul(u1x, sq1)
            grf_x += wp.cw_mul(u2y, pdd2) - wp.cw_mul(u2x, sq2) + wp.cw_mul(u3y, pdd3) - wp.cw_mul(u3x, sq3)
            grf_y = vl(model.total_mass * g) - wp.cw_mul(u0x, pdd0) - wp.cw_mul(u0y, sq0)
            grf_y += -wp.cw_mul(u1x, pdd1) - wp.cw_mul(u1y, sq1) - wp.cw_mul(u2x, pdd2) - wp.cw_mul(u2y, sq2)
            grf_y += -wp.cw_mul(u3x, pdd3) - wp.cw_mul(u3y, sq3)
            # the knee centre's own acceleration (zero on a pin): slide * qdd_knee + centre_acc
            move_x = wp.cw_mul(slx, pdd0 - pdd1) + cax
            move_y = wp.cw_mul(sly, pdd0 - pdd1) + cay
            if wp.static(shifting):
                grf_x += move_x * m_up
                grf_y += move_y * m_up
            if wp.static(seated):
                grf_x -= seat_x  # the foot carries what the seat does not
                grf_y -= seat_y
                seat_last = vwhere(alive, seat_y, seat_last)
            moment = vl(model.foot_com[0] * model.foot_mass * g) - grf_x * model.ankle_height - tau0
            grf_y += vl(model.foot_mass * g)
            # joint velocities and accelerations (ankle fixed), then segment powers |N_b . pdot_b|
            j1vx, j1vy = wp.cw_mul(w0y, pd0), -wp.cw_mul(w0x, pd0)
            j1ax = wp.cw_mul(w0y, pdd0) - wp.cw_mul(w0x, sq0)
            j1ay = -wp.cw_mul(w0x, pdd0) - wp.cw_mul(w0y, sq0)
            if wp.static(shifting):
                j1vx += wp.cw_mul(slx, qd1)
                j1vy += wp.cw_mul(sly, qd1)
                j1ax += move_x
                j1ay += move_y
            j2vx, j2vy = j1vx + wp.cw_mul(w1y, pd1), j1vy - wp.cw_mul(w1x, pd1)
            j2ax = j1ax + wp.cw_mul(w1y, pdd1) - wp.cw_mul(w1x, sq1)
            j2ay = j1ay - wp.cw_mul(w1x, pdd1) - wp.cw_mul(w1y, sq1)
            j3vx, j3vy = j2vx + wp.cw_mul(w2y, pd2), j2vy - wp.cw_mul(w2x, pd2)
            j3ax = j2ax + wp.cw_mul(w2y, pdd2) - wp.cw_mul(w2x, sq2)
            j3ay = j2ay - wp.cw_mul(w2x, pdd2) - wp.cw_mul(w2y, sq2)
            segment_power = vl(0.0)
            for b in range(nbody):
                body = model.body_rows[b]
                k = int(body[0])
                cx, cy = rotate_lanes(pick(k, c0, c1, c2, c3), pick(k, s0, s1, s2, s3), body[2], body[3])
                pd, pdd, sq = pick(k, pd0, pd1, pd2, pd3), pick(k, pdd0, pdd1, pdd2, pdd3), pick(k, sq0, sq1, sq2, sq3)
                vx = pick(k, zero, j1vx, j2vx, j3vx) + wp.cw_mul(cy, pd)
                vy = pick(k, zero, j1vy, j2vy, j3vy) - wp.cw_mul(cx, pd)
                ax = pick(k, zero, j1ax, j2ax, j3ax) + wp.cw_mul(cy, pdd) - wp.cw_mul(cx, sq)
                ay = pick(k, zero, j1ay, j2ay, j3ay) - wp.cw_mul(cx, pdd) - wp.cw_mul(cy, sq) + vl(g)
                segment_power += wp.abs(wp.cw_mul(ax, vx) + wp.cw_mul(ay, vy)) * body[1]
            cop = wp.cw_div(moment, grf_y)
            inside = wp.min(cop - vl(model.heel_x), vl(model.toe_x) - cop)
            if wp.static(seated):  # seated: the COP of feet and seat within rear edge..toe
                both = wp.cw_div(moment + seat_m, grf_y + seat_y)
                inside = vwhere(seat_y, wp.min(both - vl(model.seat_box[2]), vl(model.toe_x) - both), inside)
            lost_balance = vwhere(alive, wp.max(lost_balance, vunbalanced(inside, grf_y)), lost_balance)
            margin = vwhere(alive, wp.min(margin, vnan_to(inside, -1.0e30)), margin)
            # 7. cost terms (method.md section 6), each as sum |.| dt
            power = wp.abs(wp.cw_mul(tq0, qd0)) + wp.abs(wp.cw_mul(tq1, qd1))
            power += wp.abs(wp.cw_mul(tq2, qd2)) + wp.abs(wp.cw_mul(tq3, qd3))
            torque_work = vwhere(alive, torque_work + power * dt, torque_work)
            segment_work = vwhere(alive, segment_work + segment_power * dt, segment_work)
            muscle_work = vwhere(alive, muscle_work + muscle_power * dt, muscle_work)
            effort_sum = vwhere(alive, effort_sum + effort * dt, effort_sum)
            # 8. semi-implicit Euler; a lane whose new state is not finite keeps its last state
            qdn0 = (qd0 + pdd0 * dt) * free[0]
            qdn1 = (qd1 + (pdd0 - pdd1) * dt) * free[1]
            qdn2 = (qd2 + (pdd2 - pdd1) * dt) * free[2]
            qdn3 = (qd3 + (pdd3 - pdd2) * dt) * free[3]
            qn0, qn1, qn2, qn3 = q0 + qdn0 * dt, q1 + qdn1 * dt, q2 + qdn2 * dt, q3 + qdn3 * dt
            finite = wp.cw_mul(wp.cw_mul(vfinite(qn0), vfinite(qn1)), wp.cw_mul(vfinite(qn2), vfinite(qn3)))
            finite = wp.cw_mul(finite, wp.cw_mul(wp.cw_mul(vfinite(qdn0), vfinite(qdn1)), vfinite(qdn2)))
            finite = wp.cw_mul(finite, vfinite(qdn3))
            nonfinite = wp.max(nonfinite, alive - finite)
            alive = wp.cw_mul(alive, finite)
            outside = wp.max(wp.max(voutside(qn0, lo[0], hi[0]), voutside(qn1, lo[1], hi[1])),
                             wp.max(voutside(qn2, lo[2], hi[2]), voutside(qn3, lo[3], hi[3])))  # fmt: skip
            beyond_limit = vwhere(alive, wp.max(beyond_limit, outside), beyond_limit)
            q[0] = vwhere(alive, qn0, q0)
            q[1] = vwhere(alive, qn1, q1)
            q[2] = vwhere(alive, qn2, q2)
            q[3] = vwhere(alive, qn3, q3)
            qd[0] = vwhere(alive, qdn0, qd0)
            qd[1] = vwhere(alive, qdn1, qd1)
            qd[2] = vwhere(alive, qdn2, qd2)
            qd[3] = vwhere(alive, qdn3, qd3)
            if record_every > 0:
                if (step + 1) % record_every == 0:
                    row_index = (step + 1) // record_every - 1
                    for lane in range(lanes):
                        c = base + lane
                        if c < end:
                            traj_q[c, row_index] = wp.vec4(q[0, lane], q[1, lane], q[2, lane], q[3, lane])
                            traj_qd[c, row_index] = wp.vec4(qd[0, lane], qd[1, lane], qd[2, lane], qd[3, lane])
                            for i in range(nmuscle):
                                traj_act[c, row_index, i] = act[i, lane]
            if wp.max(alive) == 0.0:
                break
        for lane in range(lanes):
            c = base + lane
            if c < end:
                q_out[c] = wp.vec4(q[0, lane], q[1, lane], q[2, lane], q[3, lane])
                qd_out[c] = wp.vec4(qd[0, lane], qd[1, lane], qd[2, lane], qd[3, lane])
                for i in range(nmuscle):
                    act_out[c, i] = act[i, lane]
                work_out[c] = wp.vec4(torque_work[lane], segment_work[lane], muscle_work[lane], effort_sum[lane])
                margin_out[c] = margin[lane]
                flags = int(0)
                if lost_balance[lane] > 0.0:
                    flags = flags | _BALANCE
                if beyond_limit[lane] > 0.0:
                    flags = flags | _JOINT_LIMIT
                if nonfinite[lane] > 0.0:
                    flags = flags | _NONFINITE
                flags_out[c] = flags
                seat_out[c] = seat_last[lane]

    return _rollout


_VARIANTS: dict = {}


def rollout_kernel(nmuscle: int, nbody: int, lanes: int, variant: Variant = PLAIN):
    """The lane rollout kernel for a model's muscle and body counts and ``variant``
    (``sim.kernels.Variant``; cached, CPU only)."""
    key = (nmuscle, nbody, lanes, variant)
    if key not in _VARIANTS:
        # -ffp-contract=fast: FMA across Warp's one-operation statements, as in sim.kernels.
        # -fno-unroll-loops: clang otherwise unrolls each fixed-length lane loop of Warp's vector
        # operations and then vectorises only part of the unrolled code; kept as loops, each
        # becomes one vector instruction. 512-bit registers for 16 lanes (clang prefers 256).
        # Measured on an AVX-512 Xeon, ns per candidate-step: 16 lanes 204 -> 82, 8 lanes 203 -> 124.
        flags = "-march=native -ffp-contract=fast -fno-unroll-loops"
        if lanes == 16:
            flags += " -mprefer-vector-width=512"
        options = {"enable_backward": False, "cpu_compiler_flags": flags}
        _VARIANTS[key] = wp.kernel(
            _make_rollout(nmuscle, nbody, lanes, variant),
            module="unique",
            module_options=options,
        )
    return _VARIANTS[key]
