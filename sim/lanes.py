"""CPU rollout kernel: each Warp thread simulates ``lanes`` candidates at once, one per SIMD lane.

Warp's CPU back end runs a launch's threads one after another as scalar code. With one
candidate per thread (``sim.kernels``) the core mostly waits on the step's serial latency:
the Cholesky solve's square roots and divisions, then sin/cos of the next step's angles.
Here the step (``sim.step``) is built for T = a ``wp.vec`` of ``lanes`` candidates, and every
operation is elementwise: Warp writes those as fixed-length C++ loops, which clang turns into
AVX or AVX-512 instructions, so one instruction stream advances ``lanes`` independent
candidates. The values differ from the scalar kernel's only by float32 round-off (``sim.ops``'
exp/sin/cos/log are within 2 ulp of libm). A candidate whose state turns non-finite is frozen
by its lane's ``alive`` mask where the scalar kernel leaves its loop; its remaining trajectory
rows repeat its last finite state.
"""

# No "from __future__ import annotations": the kernel is annotated with closure types.

import functools

import warp as wp
from muscleplan.sim.arrays import PLAIN, ModelArrays, Variant
from muscleplan.sim.ops import LANE_WIDTHS, ops
from muscleplan.sim.step import stages
from muscleplan.sim.types import FLAG_BALANCE, FLAG_JOINT_LIMIT, FLAG_NONFINITE

__all__ = ["LANE_WIDTHS", "default_lanes", "rollout_kernel"]

_BALANCE = wp.constant(FLAG_BALANCE)
_JOINT_LIMIT = wp.constant(FLAG_JOINT_LIMIT)
_NONFINITE = wp.constant(FLAG_NONFINITE)


@functools.cache
def default_lanes() -> int:
    """16 where the CPU has AVX-512 (measured fastest there), else 8."""
    try:
        with open("/proc/cpuinfo", encoding="ascii", errors="replace") as cpuinfo:
            flags = next((line for line in cpuinfo if line.startswith("flags")), "")
    except OSError:
        flags = ""
    return 16 if " avx512f" in flags else 8


def _make_rollout(nmuscle: int, nbody: int, lanes: int, variant: Variant, shared: bool = False):
    """The lane rollout kernel for ``nmuscle`` muscles and ``nbody`` bodies (compile-time
    counts, as in ``sim.kernels``). Thread t simulates candidates offset + t * lanes + l for
    l < lanes, those below ``end``; the last group's missing lanes repeat candidate end - 1.
    ``shared``: the form for several models, as in ``sim.kernels``; a thread's lanes take the
    model of its first candidate, so each group of ``lanes`` candidates must be of one model
    (``sim.SharedSimulator`` pads each model's rows to whole groups)."""
    o = ops(lanes)
    vl, joints, muscles, dead = o.T, o.joints, o.muscles, o.dead
    advance = stages(lanes, nmuscle, nbody, False, variant).advance

    @wp.func(module="unique", inline=True)
    def simulate(
        model: ModelArrays,
        base: int,
        q_start: wp.array(dtype=wp.vec4),
        qd_start: wp.array(dtype=wp.vec4),
        act_start: wp.array2d(dtype=float),
        control: wp.array3d(dtype=float),
        steps: int,
        dt: float,
        activation_dynamics: int,
        record_every: int,
        end: int,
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
        """The candidates base .. base + lanes - 1 (those below ``end``): the step loop, then their results."""
        q = joints(0.0)
        qd = joints(0.0)
        act = muscles(0.0)
        excitation = muscles(0.0)
        for lane in range(lanes):
            c = wp.min(base + lane, end - 1)
            for j in range(4):
                q[j, lane] = q_start[c][j]
                qd[j, lane] = qd_start[c][j]
            for i in range(nmuscle):
                act[i, lane] = act_start[c, i]
        per_segment = steps // control.shape[1]
        work = joints(0.0)
        status = joints(0.0)  # alive, lost balance, beyond a limit, non-finite (sim.step.advance)
        status[0] = vl(1.0)
        track = joints(0.0)  # least support margin, the seat's last force
        track[0] = vl(1.0e30)
        for step in range(steps):
            if step % per_segment == 0:
                segment = step // per_segment
                for i in range(nmuscle):
                    row = vl(0.0)
                    for lane in range(lanes):
                        row[lane] = control[wp.min(base + lane, end - 1), segment, i]
                    excitation[i] = wp.min(wp.max(row, vl(0.0)), vl(1.0))
            q, qd, act, work, status, track = advance(
                model, q, qd, act, excitation, work, status, track, activation_dynamics, dt
            )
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
            if dead(status[0]):
                break
        for lane in range(lanes):
            c = base + lane
            if c < end:
                q_out[c] = wp.vec4(q[0, lane], q[1, lane], q[2, lane], q[3, lane])
                qd_out[c] = wp.vec4(qd[0, lane], qd[1, lane], qd[2, lane], qd[3, lane])
                for i in range(nmuscle):
                    act_out[c, i] = act[i, lane]
                work_out[c] = wp.vec4(work[0, lane], work[1, lane], work[2, lane], work[3, lane])
                margin_out[c] = track[0, lane]
                flags = int(0)
                if status[1, lane] > 0.0:
                    flags = flags | _BALANCE
                if status[2, lane] > 0.0:
                    flags = flags | _JOINT_LIMIT
                if status[3, lane] > 0.0:
                    flags = flags | _NONFINITE
                flags_out[c] = flags
                seat_out[c] = track[1, lane]

    def _rollout(
        model: ModelArrays,
        models: wp.array(dtype=ModelArrays),
        model_of: wp.array(dtype=int),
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
        if wp.static(shared):  # the model of the group's first candidate (sim.SharedSimulator)
            simulate(
                models[model_of[base]], base, q_start, qd_start, act_start, control, steps, dt, activation_dynamics,
                record_every, end, q_out, qd_out, act_out, work_out, margin_out, flags_out, seat_out, traj_q, traj_qd,
                traj_act,
            )  # fmt: skip
        else:
            simulate(
                model, base, q_start, qd_start, act_start, control, steps, dt, activation_dynamics, record_every, end,
                q_out, qd_out, act_out, work_out, margin_out, flags_out, seat_out, traj_q, traj_qd, traj_act,
            )  # fmt: skip

    return _rollout


_VARIANTS: dict = {}


def rollout_kernel(nmuscle: int, nbody: int, lanes: int, variant: Variant = PLAIN, shared: bool = False):
    """The lane rollout kernel for a model's muscle and body counts and ``variant``
    (``sim.arrays.Variant``; cached, CPU only); ``shared``: the form for several models."""
    key = (nmuscle, nbody, lanes, variant, shared)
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
            _make_rollout(nmuscle, nbody, lanes, variant, shared),
            module="unique",
            module_options=options,
        )
    return _VARIANTS[key]
