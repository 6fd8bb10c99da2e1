"""The value types the step is written over, and their primitives (``sim.step``).

The step's physics is one source, written over a value type T: ``float`` (one candidate per
thread: the CUDA kernel, and ``Simulator(lanes=1)`` on the CPU) or a ``wp.vec`` of 8 or 16 float32
lanes (the CPU kernel, one candidate per SIMD lane; ``sim.lanes``). ``ops(lanes)`` gives T, the
per-joint and per-muscle containers of T, and the operations whose spelling differs between
the two: the elementwise product and quotient of two T values, exp/sin/cos/sqrt/log, and the
selects that stand in for branches. For floats these are Warp's builtins. For lanes they are
native C++ loops that clang vectorises (compares become masks, ?: becomes a blend), with
branch-free polynomial exp/sin/cos/log within 2 float32 ulp of libm on the ranges a rollout
meets (Cephes expf / sinf / cosf / logf constants, S. L. Moshier).
"""

# No "from __future__ import annotations": the funcs are annotated with closure types.

import functools
from typing import NamedTuple

import warp as wp
from muscleplan.sim.arrays import MAX_MUSCLES, vec_muscles

LANE_WIDTHS = (8, 16)
"""Lane counts the CPU kernel is built for (16 fills an AVX-512 register, 8 an AVX one)."""


class Ops(NamedTuple):
    """A value type and its primitives (see the module docstring)."""

    lanes: int
    """1 for ``float``, else the number of lanes of T."""
    T: type
    joints: type
    """Four T values, one per joint or link (``wp.vec4``, or a 4 x lanes matrix whose rows are T)."""
    muscles: type
    """``MAX_MUSCLES`` T values."""
    vmul: object
    """vmul(a, b): a b for two T values (elementwise)."""
    vdiv: object
    vexp: object
    vsin: object
    vcos: object
    vsqrt: object
    vlog: object
    vwhere: object
    """vwhere(c, a, b) = a where c > 0, else b."""
    vfinite: object
    """1 where x is finite, else 0."""
    vunbalanced: object
    """vunbalanced(inside, grf_y) = 0 where both >= 0, else 1 (NaN: 1)."""
    voutside: object
    """voutside(x, lo, hi) = 1 where x < lo or x > hi, else 0 (NaN: 0)."""
    vnan_to: object
    """vnan_to(x, value): x with NaN replaced by value."""
    dead: object
    """dead(alive): True when no candidate of this T is alive (alive = 0 for all of them)."""


# --- native lane primitives: each one fixed-length loop of straight-line float code ----------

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
def ops(lanes: int) -> Ops:
    """The value type of ``lanes`` candidates (1: ``float``) and its primitives (cached)."""
    if lanes == 1:
        return _scalar_ops()
    if lanes not in LANE_WIDTHS:
        raise ValueError(f"lanes = {lanes}: expected 1 or one of {LANE_WIDTHS}")
    return _lane_ops(lanes)


def _scalar_ops() -> Ops:
    @wp.func
    def vmul(a: float, b: float):
        return a * b

    @wp.func
    def vdiv(a: float, b: float):
        return a / b

    @wp.func
    def vexp(x: float):
        return wp.exp(x)

    @wp.func
    def vsin(x: float):
        return wp.sin(x)

    @wp.func
    def vcos(x: float):
        return wp.cos(x)

    @wp.func
    def vsqrt(x: float):
        return wp.sqrt(x)

    @wp.func
    def vlog(x: float):
        return wp.log(x)

    @wp.func
    def vwhere(c: float, a: float, b: float):
        return wp.where(c > 0.0, a, b)

    @wp.func
    def vfinite(x: float):
        return wp.where(wp.isfinite(x), 1.0, 0.0)

    @wp.func
    def vunbalanced(inside: float, grf_y: float):
        if inside >= 0.0 and grf_y >= 0.0:
            return 0.0
        return 1.0

    @wp.func
    def voutside(x: float, lo: float, hi: float):
        if x < lo or x > hi:
            return 1.0
        return 0.0

    @wp.func
    def vnan_to(x: float, value: float):
        return wp.where(wp.isnan(x), value, x)

    @wp.func
    def dead(alive: float):
        return alive == 0.0

    return Ops(1, float, wp.vec4, vec_muscles, vmul, vdiv, vexp, vsin, vcos, vsqrt, vlog, vwhere, vfinite,
               vunbalanced, voutside, vnan_to, dead)  # fmt: skip


def _lane_ops(lanes: int) -> Ops:
    vl = wp.types.vector(length=lanes, dtype=wp.float32)
    # The stubs are decorated in place: Warp takes a native function's return type from its
    # annotation only under a literal ``@wp.func_native(...)``, resolved in this frame. Each
    # width's functions are overloads of one name (their lane types differ).

    @wp.func
    def vmul(a: vl, b: vl):
        return wp.cw_mul(a, b)

    @wp.func
    def vdiv(a: vl, b: vl):
        return wp.cw_div(a, b)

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

    @wp.func
    def dead(alive: vl):
        return wp.max(alive) == 0.0

    joints = wp.types.matrix(shape=(4, lanes), dtype=wp.float32)
    muscles = wp.types.matrix(shape=(MAX_MUSCLES, lanes), dtype=wp.float32)
    return Ops(lanes, vl, joints, muscles, vmul, vdiv, vexp, vsin, vcos, vsqrt, vlog, vwhere, vfinite,
               vunbalanced, voutside, vnan_to, dead)  # fmt: skip
