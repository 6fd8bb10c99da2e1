"""The one-candidate-per-thread rollout kernel: the CUDA kernel, and ``Simulator(lanes=1)`` on the CPU.

One thread simulates one candidate for all its steps (the step loop is inside the kernel); the
step itself is ``sim.step``'s, built for T = ``float``. The CPU's default kernel, ``sim.lanes``,
runs the same step on 8 or 16 candidates per thread in SIMD lanes.
"""

# No "from __future__ import annotations": the kernel is annotated with closure types.

import warp as wp
from muscleplan.sim.arrays import PLAIN, ModelArrays, Variant, vec_muscles
from muscleplan.sim.step import stages
from muscleplan.sim.types import FLAG_BALANCE, FLAG_JOINT_LIMIT, FLAG_NONFINITE

# Rollouts are never differentiated: skip adjoint code (smaller, faster to compile).
wp.set_module_options({"enable_backward": False})

_BALANCE = wp.constant(FLAG_BALANCE)
_JOINT_LIMIT = wp.constant(FLAG_JOINT_LIMIT)
_NONFINITE = wp.constant(FLAG_NONFINITE)


def _make_rollout(nmuscle: int, nbody: int, by_value: bool, variant: Variant, shared: bool = False):
    """The rollout kernel function for a model with ``nmuscle`` muscles and ``nbody`` bodies
    (compile-time counts: the muscle and body loops unroll, and per-thread activations live in
    registers rather than local memory on the GPU). ``by_value``: muscle and body parameters
    from the by-value matrices (CUDA) or the arrays (CPU); ``variant``: ``sim.arrays.Variant``.
    ``shared``: each candidate's model is ``models[model_of[candidate]]`` (candidates of several
    models of the same counts and variant in one launch: ``sim.SharedSimulator``), else
    ``model`` for all (the unused arguments may be empty). Both forms run the same per-candidate
    function, so a candidate's result depends neither on the form nor on the launch's others."""
    advance = stages(1, nmuscle, nbody, by_value, variant).advance

    @wp.func(module="unique", inline=True)
    def simulate(
        model: ModelArrays,
        tid: int,
        q_start: wp.array(dtype=wp.vec4),
        qd_start: wp.array(dtype=wp.vec4),
        act_start: wp.array2d(dtype=float),
        control: wp.array3d(dtype=float),
        steps: int,
        dt: float,
        activation_dynamics: int,
        record_every: int,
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
        """Candidate ``tid``: the step loop from its start state, then its results written."""
        q = q_start[tid]
        qd = qd_start[tid]
        act = vec_muscles(0.0)
        excitation = vec_muscles(0.0)
        for i in range(nmuscle):
            act[i] = act_start[tid, i]
        per_segment = steps // control.shape[1]
        work = wp.vec4(0.0)
        status = wp.vec4(1.0, 0.0, 0.0, 0.0)  # alive, lost balance, beyond a limit, non-finite
        track = wp.vec4(1.0e30, 0.0, 0.0, 0.0)  # least support margin, the seat's last force
        for step in range(steps):
            if step % per_segment == 0:
                segment = step // per_segment
                for i in range(nmuscle):
                    excitation[i] = wp.clamp(control[tid, segment, i], 0.0, 1.0)
            q, qd, act, work, status, track = advance(
                model, q, qd, act, excitation, work, status, track, activation_dynamics, dt
            )
            if status[0] == 0.0:
                break  # not finite: the candidate keeps its last state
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
        margin_out[tid] = track[0]
        flags = int(0)
        if status[1] > 0.0:
            flags = flags | _BALANCE
        if status[2] > 0.0:
            flags = flags | _JOINT_LIMIT
        if status[3] > 0.0:
            flags = flags | _NONFINITE
        flags_out[tid] = flags
        seat_out[tid] = track[1]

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
        if wp.static(shared):  # the candidate's own model (sim.SharedSimulator)
            simulate(
                models[model_of[tid]], tid, q_start, qd_start, act_start, control, steps, dt, activation_dynamics,
                record_every, q_out, qd_out, act_out, work_out, margin_out, flags_out, seat_out, traj_q, traj_qd,
                traj_act,
            )  # fmt: skip
        else:  # one model for all (by value on CUDA: constant memory)
            simulate(
                model, tid, q_start, qd_start, act_start, control, steps, dt, activation_dynamics, record_every, q_out,
                qd_out, act_out, work_out, margin_out, flags_out, seat_out, traj_q, traj_qd, traj_act,
            )  # fmt: skip

    return _rollout


_VARIANTS: dict = {}


def rollout_kernel(
    nmuscle: int,
    nbody: int,
    *,
    fast_math: bool = False,
    max_registers: int | None = None,
    by_value: bool = False,
    variant: Variant = PLAIN,
    shared: bool = False,
):
    """The rollout kernel specialised to a model's muscle and body counts and ``variant`` (cached).

    ``fast_math`` (CUDA only): approximate exp/sin/cos and division. On the CPU, clang's fast
    math assumes finite values and would drop the checks that raise FLAG_NONFINITE.
    ``max_registers`` caps registers per thread on CUDA. ``by_value``: see ``_make_rollout``
    (the simulator sets it on CUDA). ``shared``: the form for several models (``_make_rollout``).
    """
    key = (nmuscle, nbody, fast_math, max_registers, by_value, variant, shared)
    if key not in _VARIANTS:
        # CPU: let clang fuse multiply-adds across Warp's one-operation statements (FMA is
        # exact-rounding per operation pair, so the NaN checks stay): 1.15x measured on a Xeon.
        options = {
            "enable_backward": False,
            "fast_math": fast_math,
            "cpu_compiler_flags": "-march=native -ffp-contract=fast",
        }
        _VARIANTS[key] = wp.kernel(
            _make_rollout(nmuscle, nbody, by_value, variant, shared),
            module="unique",
            cuda_max_registers=max_registers,
            module_options=options,
        )
    return _VARIANTS[key]
