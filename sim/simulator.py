"""The batched rollout: host -> device boundary and the launcher of ``rollout_kernel``."""

from __future__ import annotations

import os
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np
from muscleplan.sim.types import NJOINT, Model, RolloutResult, Trajectory

_F32 = np.float32
_CHUNKS_PER_THREAD = 4
_MIN_CHUNK = 512  # candidates


_INITIALISED = False
PROFILE_FIELDS = ("to_device_s", "simulate_s", "to_host_s", "calls", "candidates")


def _warp(device: str = "cpu"):
    """Warp, initialised once. Its start-up banner and module-load lines stay off the user's
    terminal; so does its "no CUDA driver" warning (printed by its C library on stderr) when
    only the CPU was asked for. Asking for ``cuda`` shows it, since it then explains a failure."""
    global _INITIALISED
    import warp as wp

    if _INITIALISED:
        return wp
    wp.config.quiet = True
    wp.config.log_level = max(wp.config.log_level, wp.LOG_WARNING)
    if str(device).startswith("cuda"):
        wp.init()
    else:
        import sys

        sys.stderr.flush()
        saved = os.dup(2)
        try:
            with open(os.devnull, "w") as null:
                os.dup2(null.fileno(), 2)
                wp.init()
        finally:
            os.dup2(saved, 2)
            os.close(saved)
    _INITIALISED = True
    return wp


def device_for(device: str, dt: float):
    """The Warp device ``device`` (``ValueError`` naming the ones there are) after checking the
    time step ``dt`` [s]; Warp initialised (``_warp``)."""
    if not (np.isfinite(dt) and 0.0 < dt <= 0.01):
        raise ValueError(f"dt = {dt}: expected 0 < dt <= 0.01 s")
    wp = _warp(device)
    try:
        return wp.get_device(device)
    except (RuntimeError, ValueError) as exc:
        names = ", ".join(str(d) for d in wp.get_devices())
        raise ValueError(f"device {device!r} is not available ({exc}); available: {names}") from None


def check_rollout(nm: int, q, qd, activation, control, steps, record_every):
    """``Simulator.rollout``'s inputs checked (``ValueError`` naming the argument) and as float32
    arrays (q, qd, activation, control of shape (B, S, nm))."""
    q = np.asarray(q, dtype=_F32)
    nbatch = q.shape[0] if q.ndim == 2 else -1
    expected = {
        "q": (q, (nbatch, NJOINT)),
        "qd": (np.asarray(qd, dtype=_F32), (nbatch, NJOINT)),
        "activation": (np.asarray(activation, dtype=_F32), (nbatch, nm)),
    }
    for name, (value, shape) in expected.items():
        if nbatch < 1 or value.shape != shape:
            raise ValueError(f"rollout: {name} has shape {value.shape}, expected {shape} (B, {shape[1]}) with B >= 1")
        if not np.all(np.isfinite(value)):
            raise ValueError(f"rollout: {name} contains NaN or inf")
    ctrl = np.asarray(control, dtype=_F32)
    if ctrl.ndim == 2:
        ctrl = ctrl[:, None, :]
    if ctrl.ndim != 3 or ctrl.shape[0] != nbatch or ctrl.shape[2] != nm:
        raise ValueError(
            f"rollout: control has shape {np.shape(control)}, expected ({nbatch}, {nm}) or ({nbatch}, S, {nm})"
        )
    if not isinstance(steps, (int, np.integer)) or steps < 1 or steps % ctrl.shape[1]:
        raise ValueError(
            f"rollout: steps = {steps}: expected a positive multiple of the {ctrl.shape[1]} control segments"
        )
    if record_every < 0 or (record_every and steps % record_every):
        raise ValueError(f"rollout: record_every = {record_every}: expected 0 or a divisor of steps = {steps}")
    if not np.all(np.isfinite(ctrl)):
        raise ValueError("rollout: control contains NaN or inf")
    return q, expected["qd"][0], expected["activation"][0], np.ascontiguousarray(ctrl)


class Simulator:
    """Runs B candidate futures of one model in one kernel launch (``cpu`` or ``cuda``).

    Semi-implicit Euler at ``dt`` [s]. Device arrays are allocated once per batch size and
    reused. On the CPU, where Warp runs one launch on one thread, a batch of at least 1,024
    candidates is split into up to 4 chunks per thread, launched from a pool of ``threads``
    threads (the launch releases the GIL).

    On the CPU each Warp thread simulates ``lanes`` candidates in SIMD lanes (``sim.lanes``;
    default 16 with AVX-512, else 8); ``lanes=1`` runs the one-candidate-per-thread kernel of
    ``sim.kernels``, which is the CUDA kernel.

    Options for measurement and tests: ``block_dim`` (CUDA threads per block), ``fast_math``
    (default on CUDA only), ``max_registers`` (CUDA), ``by_value`` (default on CUDA: the kernel
    reads muscle and body parameters from by-value matrices in its arguments, i.e. constant
    memory, instead of device arrays; on the CPU the arrays compile faster and run as fast).
    On CUDA each (buffers, steps) pair's launch is recorded once and replayed.
    """

    def __init__(
        self,
        model: Model,
        *,
        device: str = "cpu",
        dt: float = 1e-3,
        activation_dynamics: bool = False,
        threads: int | None = None,
        block_dim: int = 128,
        fast_math: bool | None = None,
        max_registers: int | None = None,
        by_value: bool | None = None,
        lanes: int | None = None,
        _shared: bool = False,
    ):
        self._device = device_for(device, dt)
        wp = _warp(device)
        from muscleplan.sim import arrays, kernels
        from muscleplan.sim import lanes as lane_kernels

        if model.nmuscle > arrays.MAX_MUSCLES:
            raise ValueError(
                f"model {model.name!r} has {model.nmuscle} muscles; the kernel holds at most {arrays.MAX_MUSCLES}"
            )
        if model.nbody > arrays.MAX_BODIES:
            raise ValueError(
                f"model {model.name!r} has {model.nbody} bodies; the kernel holds at most {arrays.MAX_BODIES}"
            )
        self._wp = wp
        self.block_dim = int(block_dim)
        # fast math by default on CUDA (measured faster, results within float32 tolerance of the
        # CPU); never on the CPU (see kernels.rollout_kernel)
        self.fast_math = self._device.is_cuda if fast_math is None else bool(fast_math)
        if self.fast_math and not self._device.is_cuda:
            raise ValueError("fast_math is for CUDA devices only (on the CPU it would drop NaN checks)")
        if lanes is None:
            lanes = 1 if self._device.is_cuda else lane_kernels.default_lanes()
        if lanes != 1 and (self._device.is_cuda or lanes not in lane_kernels.LANE_WIDTHS):
            widths = ", ".join(map(str, lane_kernels.LANE_WIDTHS))
            raise ValueError(f"lanes = {lanes}: expected 1, or on the CPU one of {widths}")
        if lanes != 1 and (by_value or max_registers is not None):
            raise ValueError(
                f"by_value = {by_value}, max_registers = {max_registers}: options of the lanes=1 kernel, "
                f"not of lanes = {lanes}"
            )
        self.lanes = int(lanes)
        if by_value is None:
            by_value = self._device.is_cuda and not _shared
        if _shared and by_value:
            raise ValueError("by_value: not with several models (their parameters are read from an array of models)")
        # pulley models (every path of order 1) get the kernel with constant moment arms
        variant = arrays.model_variant(model)
        if self.lanes > 1:
            self._kernel = lane_kernels.rollout_kernel(model.nmuscle, model.nbody, self.lanes, variant, _shared)
        else:
            self._kernel = kernels.rollout_kernel(
                model.nmuscle, model.nbody, fast_math=self.fast_math, max_registers=max_registers,
                by_value=bool(by_value), variant=variant, shared=_shared,
            )  # fmt: skip
        self.model, self.dt, self.activation_dynamics = model, float(dt), bool(activation_dynamics)
        self.device = str(self._device)
        cores = os.cpu_count() or 1
        self.threads = 1 if self._device.is_cuda else max(1, int(threads or cores))
        self._arrays = arrays.put_model(model, self._device)
        self._no_models = wp.empty(0, dtype=arrays.ModelArrays, device=self._device)  # one-model kernels
        self._no_index = wp.empty(0, dtype=wp.int32, device=self._device)
        # Compile/load once here: concurrent first launches from the pool would race.
        wp.load_module(self._kernel.module, device=self._device, block_dim=self.block_dim)
        self._buffers: dict[tuple, dict] = {}
        self._commands: dict[tuple, object] = {}
        self._pool = ThreadPoolExecutor(self.threads) if self.threads > 1 else None
        self.profile = {"to_device_s": 0.0, "simulate_s": 0.0, "to_host_s": 0.0, "calls": 0, "candidates": 0}
        """Where ``rollout`` spent its time since construction (``PROFILE_FIELDS``): seconds
        copying inputs to the device, simulating (launch to finish: on CUDA the device is
        synchronised before the copy back) and copying results to the host, with the number of
        calls and of candidates simulated. ``launch`` on arrays already on the device is not
        counted."""

    def buffers(self, nbatch: int, nsegment: int = 1, nrecord: int = 0) -> dict:
        """Device arrays for a batch size, allocated on first use and then reused."""
        key = (nbatch, nsegment, nrecord)
        if key not in self._buffers:
            wp, dev, nm = self._wp, self._device, self.model.nmuscle
            nr = max(nrecord, 1)
            self._buffers[key] = {
                "q_start": wp.empty(nbatch, dtype=wp.vec4, device=dev),
                "qd_start": wp.empty(nbatch, dtype=wp.vec4, device=dev),
                "act_start": wp.empty((nbatch, nm), dtype=wp.float32, device=dev),
                "control": wp.empty((nbatch, nsegment, nm), dtype=wp.float32, device=dev),
                "q_out": wp.empty(nbatch, dtype=wp.vec4, device=dev),
                "qd_out": wp.empty(nbatch, dtype=wp.vec4, device=dev),
                "act_out": wp.empty((nbatch, nm), dtype=wp.float32, device=dev),
                "work_out": wp.empty(nbatch, dtype=wp.vec4, device=dev),
                "margin_out": wp.empty(nbatch, dtype=wp.float32, device=dev),
                "flags_out": wp.empty(nbatch, dtype=wp.int32, device=dev),
                "seat_out": wp.empty(nbatch, dtype=wp.float32, device=dev),
                "traj_q": wp.empty((nbatch if nrecord else 1, nr), dtype=wp.vec4, device=dev),
                "traj_qd": wp.empty((nbatch if nrecord else 1, nr), dtype=wp.vec4, device=dev),
                "traj_act": wp.empty((nbatch if nrecord else 1, nr, nm), dtype=wp.float32, device=dev),
            }
        return self._buffers[key]

    def _model_args(self, buffers: dict) -> list:
        """The kernel's model arguments: the model, the models and each candidate's index into
        them (here the one model and two empty arrays: only ``SharedSimulator``'s kernel reads them)."""
        return [self._arrays, self._no_models, self._no_index]

    def launch(self, buffers: dict, steps: int, record_every: int = 0) -> None:
        """Run the kernel over arrays already on the device (no host copies)."""
        wp, kernel = self._wp, self._kernel
        nbatch = buffers["q_start"].shape[0]
        ins = [buffers[k] for k in ("q_start", "qd_start", "act_start", "control")]
        outs = [
            buffers[k]
            for k in (
                "q_out",
                "qd_out",
                "act_out",
                "work_out",
                "margin_out",
                "flags_out",
                "seat_out",
                "traj_q",
                "traj_qd",
                "traj_act",
            )
        ]

        def run(start, count):
            # Recorded launches (one per buffers, slice and step count) skip re-packing the
            # arguments, which costs more than a short CUDA rollout itself.
            dynamics = int(self.activation_dynamics)
            args = [*self._model_args(buffers), *ins, steps, self.dt, dynamics, record_every, start]
            if self.lanes > 1:
                dim = -(-count // self.lanes)  # threads of ``lanes`` candidates, the last one partial
                wp.launch(kernel, dim=dim, device=self._device, inputs=[*args, start + count], outputs=outs)
                return
            if not self._device.is_cuda:
                wp.launch(kernel, dim=count, device=self._device, inputs=args, outputs=outs)
                return
            key = (id(buffers), start, count, steps, record_every)
            cached = self._commands.get(key)
            command = cached[1] if cached is not None and cached[0] is buffers else None
            if command is None:
                command = wp.launch(
                    kernel,
                    dim=count,
                    device=self._device,
                    block_dim=self.block_dim,
                    inputs=args,
                    outputs=outs,
                    record_cmd=True,
                )
                if len(self._commands) > 256:
                    self._commands.clear()
                self._commands[key] = (buffers, command)  # holding buffers keeps its id unique
            command.launch()

        # Several chunks per pool thread, taken as threads come free: a core slowed by other work
        # (shared machines) then costs its share, not the whole launch. Chunks of at least
        # _MIN_CHUNK candidates (smaller ones cost more in launch overhead than they save), with
        # edges on whole lane groups, so only the batch's last lane group is partial.
        chunks = min(self.threads * _CHUNKS_PER_THREAD, nbatch // _MIN_CHUNK)
        if self._pool is None or chunks < 2:
            run(0, nbatch)
        else:
            groups = -(-nbatch // self.lanes)
            bounds = np.minimum(np.linspace(0, groups, chunks + 1).astype(int) * self.lanes, nbatch)
            jobs = [self._pool.submit(run, lo, hi - lo) for lo, hi in zip(bounds[:-1], bounds[1:])]
            for job in jobs:
                job.result()

    def rollout(self, q, qd, activation, control, steps: int, *, record_every: int = 0) -> RolloutResult:
        """Simulate B candidates for ``steps`` steps from their start states.

        q, qd: start joint angles [rad] and velocities [rad/s], shape (B, 4).
        activation: start activations [-], shape (B, nmuscle).
        control: activations (or excitations with activation dynamics) [-], either (B, nmuscle)
            held for all steps, or a schedule (B, S, nmuscle) of S equal segments (S divides
            ``steps``). Values are clipped to [0, 1].
        record_every: if > 0, also return the state after every ``record_every`` steps.
        """
        q, qd, act, ctrl = self._check(q, qd, activation, control, steps, record_every)
        return self._run(q, qd, act, ctrl, steps, record_every)

    def _run(self, q, qd, act, ctrl, steps: int, record_every: int, model_of=None) -> RolloutResult:
        """``rollout`` on checked float32 inputs (``model_of``: each candidate's model, shared only)."""
        nbatch, nseg = ctrl.shape[0], ctrl.shape[1]
        nrecord = steps // record_every if record_every else 0
        buf = self.buffers(nbatch, nseg, nrecord)
        clock = time.perf_counter()
        for name, value in (("q_start", q), ("qd_start", qd), ("act_start", act), ("control", ctrl)):
            buf[name].assign(value)
        if model_of is not None:
            buf["model_of"].assign(model_of)
        if self._device.is_cuda:
            self._wp.synchronize_device(self._device)
        copied = time.perf_counter()
        self.launch(buf, steps, record_every)
        if self._device.is_cuda:
            self._wp.synchronize_device(self._device)
        simulated = time.perf_counter()
        work = buf["work_out"].numpy().astype(np.float64)
        trajectory = None
        if nrecord:
            trajectory = Trajectory(
                step=np.arange(1, nrecord + 1) * record_every,
                q=buf["traj_q"].numpy().astype(np.float64),
                qd=buf["traj_qd"].numpy().astype(np.float64),
                activation=buf["traj_act"].numpy().astype(np.float64),
            )
        result = RolloutResult(
            q=buf["q_out"].numpy().astype(np.float64),
            qd=buf["qd_out"].numpy().astype(np.float64),
            activation=buf["act_out"].numpy().astype(np.float64),
            torque_work=work[:, 0],
            segment_work=work[:, 1],
            muscle_work=work[:, 2],
            effort=work[:, 3],
            cop_margin=buf["margin_out"].numpy().astype(np.float64),
            flags=buf["flags_out"].numpy(),
            trajectory=trajectory,
            seat_force=buf["seat_out"].numpy().astype(np.float64),
        )
        done = time.perf_counter()
        profile = self.profile
        profile["to_device_s"] += copied - clock
        profile["simulate_s"] += simulated - copied
        profile["to_host_s"] += done - simulated
        profile["calls"] += 1
        profile["candidates"] += nbatch
        return result

    def _check(self, q, qd, activation, control, steps, record_every):
        return check_rollout(self.model.nmuscle, q, qd, activation, control, steps, record_every)


class SharedSimulator(Simulator):
    """Candidates of several models in one launch (``plan.plan_many``: many plans in lockstep).

    ``rollout`` takes, besides ``Simulator.rollout``'s arguments, ``model_index``: each
    candidate's model (an index into ``models``). The models must share muscle and body counts
    and the kernel variant (``sim.arrays.model_variant``: path form, muscle model, pennation,
    knee translation, seat); their parameters (strength, masses, lengths, ranges) may all
    differ. The kernel runs the one-model kernel's per-candidate function on the model it
    reads for each candidate (on the CPU's lane kernel: for each group of ``lanes`` candidates;
    ``rollout`` pads each model's rows to whole groups), so every candidate's result is bit for
    bit what ``Simulator(models[k])`` gives for it on the same device, alone or in any batch
    (``tests/test_lockstep.py``). On CUDA the parameters are read from device memory rather
    than from constant memory (the one-model kernel's ``by_value``)."""

    def __init__(self, models, **options):
        models = list(models)
        if not models:
            raise ValueError("SharedSimulator: expected at least one model")
        if "by_value" in options or "max_registers" in options:
            raise ValueError("SharedSimulator: by_value and max_registers are options of the one-model kernel")
        from muscleplan.sim import arrays

        first = models[0]
        shape = (first.nmuscle, first.nbody, arrays.model_variant(first))
        for k, model in enumerate(models[1:], 1):
            other = (model.nmuscle, model.nbody, arrays.model_variant(model))
            if other != shape:
                raise ValueError(
                    f"SharedSimulator: model {k} ({model.name!r}) has {other[0]} muscles, {other[1]} bodies and "
                    f"kernel variant {other[2]}; model 0 ({first.name!r}) has {shape[0]}, {shape[1]} and {shape[2]}: "
                    "one launch takes models of one shape"
                )
        super().__init__(first, **options, _shared=True)
        self.models = models
        self._structs = [arrays.put_model(model, self._device) for model in models]  # keeps their arrays alive
        self._models = self._wp.array(self._structs, dtype=arrays.ModelArrays, device=self._device)

    def buffers(self, nbatch: int, nsegment: int = 1, nrecord: int = 0) -> dict:
        """``Simulator.buffers`` and each candidate's model index."""
        buffers = super().buffers(nbatch, nsegment, nrecord)
        if "model_of" not in buffers:
            buffers["model_of"] = self._wp.empty(nbatch, dtype=self._wp.int32, device=self._device)
        return buffers

    def _model_args(self, buffers: dict) -> list:
        return [self._arrays, self._models, buffers["model_of"]]

    def rollout(self, q, qd, activation, control, steps: int, *, model_index, record_every: int = 0) -> RolloutResult:
        """``Simulator.rollout`` of candidates of several models; ``model_index`` (B,): each
        candidate's model, an index into ``models``."""
        q, qd, act, ctrl = self._check(q, qd, activation, control, steps, record_every)
        index = np.asarray(model_index)
        if index.shape != (q.shape[0],) or not np.issubdtype(index.dtype, np.integer):
            raise ValueError(
                f"rollout: model_index has shape {index.shape} ({index.dtype}), expected ({q.shape[0]},) integers"
            )
        if index.min() < 0 or index.max() >= len(self.models):
            raise ValueError(f"rollout: model_index out of range 0..{len(self.models) - 1}")
        if self.lanes == 1:
            return self._run(q, qd, act, ctrl, steps, record_every, index.astype(np.int32))
        # each run of one model padded to whole lane groups with copies of its last row
        edges = np.flatnonzero(np.diff(index)) + 1
        starts, ends = np.r_[0, edges], np.r_[edges, len(index)]
        sizes = -(-(ends - starts) // self.lanes) * self.lanes
        take = np.concatenate([np.minimum(np.arange(s, s + n), e - 1) for s, e, n in zip(starts, ends, sizes)])
        keep = np.concatenate([o + np.arange(e - s) for s, e, o in zip(starts, ends, np.r_[0, np.cumsum(sizes)[:-1]])])
        out = self._run(q[take], qd[take], act[take], ctrl[take], steps, record_every, index[take].astype(np.int32))
        return out.take(keep)
