"""Batched-rollout throughput: Warp (cpu 1 thread, cpu all cores, cuda) vs the NumPy float64
reference vs ``mujoco.rollout`` on the same rigid chain driven by joint torques.

    python bench/sim_throughput.py --json results.json [--batches 1,100,1000,10000,59049]

Prints a table and writes one JSON row per measurement (impl, device, threads, batch, steps,
cand_steps_per_s, seconds). Times are medians of repeated calls after a warm-up; Warp rows
time the launch over arrays already on the device (synchronised), ``warp+copy`` rows include
the host copies of ``Simulator.rollout``. The CPU rows of one batch size (Warp and MuJoCo) are
timed interleaved, round by round, so a shared machine's interference spreads over all of them.
CPU rows come per kernel (``--cpu-lanes``): variant ``lanes1`` is one candidate per thread,
``lanes8``/``lanes16`` the SIMD lane kernel; summary ratios over "warp" take the fastest.
Ratios, not absolute times, are what to quote.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from muscleplan import sim  # noqa: E402
from muscleplan.sim import reference  # noqa: E402

# Hand count of float operations per candidate-step of rollout_kernel (paper preset, 11
# muscles, 5 bodies), counting exp/sin/cos/sqrt/div as one each: muscles 11 x 48, limits 4 x 6,
# kinematics 8 + 2 x 24, mass matrix 18, gravity 4, centripetal 12 x 5, Cholesky solve 46,
# ground reaction and COP 40, joint and body kinematics 3 x 12 + 5 x 24, costs 12,
# integration 16, flags 10.
FLOPS_PER_CAND_STEP = 11 * 48 + 24 + 56 + 18 + 4 + 60 + 46 + 40 + 36 + 120 + 12 + 16 + 10
# Non-tensor FP32 peaks (NVIDIA datasheets); "H100 80GB HBM3" is the SXM5 part.
FP32_PEAK = [
    ("H100 PCIe", 51.2e12),
    ("H100 NVL", 60.0e12),
    ("H100 80GB HBM3", 66.9e12),
    ("H100 SXM", 66.9e12),
    ("H200", 66.9e12),
]


def _median_time(fn, *, min_seconds=0.4, max_repeats=50, sync=lambda: None):
    fn()
    sync()
    times = []
    start = time.perf_counter()
    while len(times) < max_repeats and (time.perf_counter() - start < min_seconds or len(times) < 3):
        t0 = time.perf_counter()
        fn()
        sync()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def _inputs(model, nbatch, seed):
    rng = np.random.default_rng(seed)
    q = np.array([0.1, 0.3, 0.3, 0.1]) + rng.uniform(-0.2, 0.2, (nbatch, 4))
    q[:, model.joint_locked] = 0.0
    qd = rng.uniform(-0.5, 0.5, (nbatch, 4))
    qd[:, model.joint_locked] = 0.0
    act = rng.uniform(0.02, 0.4, (nbatch, model.nmuscle))
    control = np.clip(act + rng.choice([-0.02, 0.0, 0.02], act.shape), 0.0, 1.0)
    return q, qd, act, control


def _interleaved_times(calls: dict, *, rounds=9, burst_seconds=0.05) -> dict:
    """(median, best) seconds per call of each callable, measured in rounds that visit every
    callable in turn (a burst of calls each): on a shared machine, interference then hits every
    configuration alike instead of whichever happened to be measured at the time. The best
    round is the least disturbed one."""
    for fn in calls.values():
        fn()
    times = {key: [] for key in calls}
    for _ in range(rounds):
        for key, fn in calls.items():
            count, start = 0, time.perf_counter()
            while True:
                fn()
                count += 1
                elapsed = time.perf_counter() - start
                if elapsed >= burst_seconds:
                    break
            times[key].append(elapsed / count)
    return {key: (statistics.median(value), min(value)) for key, value in times.items()}


def warp_calls(model, device, threads, nbatch, steps, seed, lanes=None, **options):
    """(simulator, launch over device arrays, rollout with host copies) for one configuration."""
    import warp as wp

    simulator = sim.Simulator(model, device=device, threads=threads, lanes=lanes, **options)
    q, qd, act, control = _inputs(model, nbatch, seed)
    buf = simulator.buffers(nbatch)
    for name, value in (("q_start", q), ("qd_start", qd), ("act_start", act), ("control", control[:, None])):
        buf[name].assign(value.astype(np.float32))
    sync = (lambda: wp.synchronize_device(simulator.device)) if "cuda" in simulator.device else (lambda: None)

    def launch():
        simulator.launch(buf, steps)
        sync()

    return simulator, launch, lambda: simulator.rollout(q, qd, act, control, steps)


def bench_warp(model, device, threads, nbatch, steps, seed, **options):
    simulator, launch, full = warp_calls(model, device, threads, nbatch, steps, seed, **options)
    return simulator, _median_time(launch), _median_time(full)


def bench_reference(model, nbatch, steps, seed):
    q, qd, act, control = _inputs(model, nbatch, seed)
    return _median_time(lambda: reference.rollout(model, q, qd, act, control, steps), min_seconds=0.2, max_repeats=3)


def mujoco_call(model, nbatch, steps, seed, threads):
    import mujoco
    from mujoco import rollout
    from muscleplan.sim.mjcf import to_mjcf

    # a speed baseline: a translating knee (moco-squat) is exported as a pin, the same cost to MuJoCo
    mj = mujoco.MjModel.from_xml_string(to_mjcf(model, pin_knee=True))
    datas = [mujoco.MjData(mj) for _ in range(threads)]
    rng = np.random.default_rng(seed)
    nstate = mujoco.mj_stateSize(mj, mujoco.mjtState.mjSTATE_FULLPHYSICS)
    state = np.zeros((nbatch, nstate))
    state[:, 1 : 1 + mj.nq] = rng.uniform(-0.2, 0.2, (nbatch, mj.nq))  # [time, qpos, qvel, ...]
    control = rng.uniform(-20.0, 20.0, (nbatch, steps, mj.nu))
    data = datas[0] if threads == 1 else datas
    return lambda: rollout.rollout(mj, data, state, control)


def cuda_matches_cpu(model, seed=7, nbatch=2048, steps=20, fast_math=None):
    """Max |q_cuda - q_cpu| and max relative cost difference on the same random inputs."""
    q, qd, act, control = _inputs(model, nbatch, seed)
    cpu = sim.Simulator(model, device="cpu").rollout(q, qd, act, control, steps)
    gpu = sim.Simulator(model, device="cuda", fast_math=fast_math).rollout(q, qd, act, control, steps)
    ok = cpu.flags == 0
    return {
        "max_abs_q_diff_rad": float(np.abs(cpu.q - gpu.q).max()),
        "max_abs_qd_diff": float(np.abs(cpu.qd - gpu.qd).max()),
        "max_rel_cost_diff": float((np.abs(cpu.cost - gpu.cost) / np.maximum(np.abs(cpu.cost), 1e-9)).max()),
        "flags_equal_fraction": float((cpu.flags == gpu.flags).mean()),
        "max_abs_margin_diff_feasible_m": float(np.abs(cpu.cop_margin[ok] - gpu.cop_margin[ok]).max())
        if ok.any()
        else None,
    }


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--json", type=Path, help="write the rows here")
    parser.add_argument("--batches", default="1,100,1000,10000,59049")
    parser.add_argument("--steps", type=int, default=20)
    parser.add_argument("--preset", default="paper")
    parser.add_argument("--skip", default="", help="impls to skip, comma list: numpy,mujoco,cuda,cpu (Warp on the CPU)")
    parser.add_argument("--block-dims", default="128", help="CUDA threads per block to measure, comma list")
    parser.add_argument("--cuda-variants", default="fast", help="comma list of precise, fast, fast-r64, fast-r96 ...")
    parser.add_argument(
        "--cpu-lanes", default="1,default", help="CPU kernels: comma list of lane widths (1 = one candidate per thread)"
    )
    args = parser.parse_args(argv)
    import warp as wp

    wp.config.quiet = True
    wp.init()
    model = sim.preset(args.preset)
    batches = [int(b) for b in args.batches.split(",")]
    skip = set(filter(None, args.skip.split(",")))
    cores = os.cpu_count() or 1
    has_cuda = wp.is_cuda_available() and "cuda" not in skip
    rows = []

    def add(impl, device, threads, nbatch, seconds, block_dim=None, variant="", best=None):
        rows.append(
            {
                "impl": impl,
                "device": device,
                "threads": threads,
                "batch": nbatch,
                "steps": args.steps,
                "seconds": seconds,
                "block_dim": block_dim,
                "variant": variant,
                "cand_steps_per_s": nbatch * args.steps / seconds,
            }
        )
        if best is not None:
            rows[-1]["seconds_best"] = best
            rows[-1]["cand_steps_per_s_best"] = nbatch * args.steps / best
        r = rows[-1]
        print(
            f"{impl:10s} {device:8s} {threads:3d} {str(block_dim or ''):>5s} {variant:9s} {nbatch:7d} "
            f"{r['cand_steps_per_s']:12.4g} {r.get('cand_steps_per_s_best', float('nan')):12.4g}",
            flush=True,
        )

    print(
        f"{'impl':10s} {'device':8s} {'thr':>3s} {'block':>5s} {'variant':9s} {'batch':>7s} {'cand-steps/s':>12s}"
        f" {'best round':>12s}"
    )
    block_dims = [int(b) for b in args.block_dims.split(",")]
    from muscleplan.sim import lanes as lane_kernels

    cpu_lanes = [lane_kernels.default_lanes() if w == "default" else int(w) for w in args.cpu_lanes.split(",")]
    cpu_lanes = list(dict.fromkeys(cpu_lanes))
    for nbatch in batches:
        # CPU configurations (Warp kernels, MuJoCo) timed interleaved, round by round
        calls = {}
        for threads in sorted({1, cores}):
            for width in cpu_lanes if "cpu" not in skip else []:
                _, launch, full = warp_calls(model, "cpu", threads, nbatch, args.steps, seed=nbatch, lanes=width)
                calls[("warp", threads, f"lanes{width}")] = launch
                calls[("warp+copy", threads, f"lanes{width}")] = full
            if "mujoco" not in skip:
                calls[("mujoco", threads, "")] = mujoco_call(model, nbatch, args.steps, nbatch, threads)
        for (impl, threads, variant), (seconds, best) in _interleaved_times(calls).items():
            add(impl, "cpu", threads, nbatch, seconds, variant=variant, best=best)
        if has_cuda:
            for variant in args.cuda_variants.split(","):
                fast = variant.startswith("fast")
                regs = int(variant.split("-r")[1]) if "-r" in variant else None
                for block_dim in block_dims:
                    _, kernel, full = bench_warp(
                        model,
                        "cuda",
                        1,
                        nbatch,
                        args.steps,
                        seed=nbatch,
                        block_dim=block_dim,
                        fast_math=fast,
                        max_registers=regs,
                        lanes=1,
                    )
                    add("warp", "cuda", 1, nbatch, kernel, block_dim, variant)
                    add("warp+copy", "cuda", 1, nbatch, full, block_dim, variant)
        if "numpy" not in skip:
            add("numpy-f64", "cpu", 1, nbatch, bench_reference(model, nbatch, args.steps, nbatch))

    def rate(impl, device, threads, nbatch, variant=None, key="cand_steps_per_s"):
        hits = [
            r[key]
            for r in rows
            if (r["impl"], r["device"], r["threads"], r["batch"]) == (impl, device, threads, nbatch)
            and variant in (None, r["variant"])
        ]
        return max(hits) if hits else None

    summary = {
        "machine": platform.node(),
        "cpu_cores": cores,
        "preset": args.preset,
        "flops_per_cand_step": FLOPS_PER_CAND_STEP,
    }
    big = [b for b in batches if b >= 10000]
    for nbatch in big:
        w1, m1 = rate("warp", "cpu", 1, nbatch), rate("mujoco", "cpu", 1, nbatch)
        wn = rate("warp", "cpu", cores, nbatch)
        if w1 and m1:
            summary[f"warp_cpu1_over_mujoco1_batch{nbatch}"] = w1 / m1
        if w1 and wn:
            summary[f"warp_cpu{cores}_over_cpu1_batch{nbatch}"] = wn / w1
            best = "cand_steps_per_s_best"
            summary[f"warp_cpu{cores}_over_cpu1_batch{nbatch}_best_rounds"] = rate(
                "warp", "cpu", cores, nbatch, key=best
            ) / rate("warp", "cpu", 1, nbatch, key=best)
        scalar = rate("warp", "cpu", 1, nbatch, "lanes1")
        for width in cpu_lanes:
            if width > 1 and scalar:
                summary[f"warp_cpu1_lanes{width}_over_lanes1_batch{nbatch}"] = (
                    rate("warp", "cpu", 1, nbatch, f"lanes{width}") / scalar
                )
        numpy_rate = rate("numpy-f64", "cpu", 1, nbatch)
        if w1 and numpy_rate:
            summary[f"warp_cpu1_over_numpy_batch{nbatch}"] = w1 / numpy_rate
    if has_cuda:
        name = wp.get_device("cuda").name
        summary["cuda_device"] = name
        top = max(batches)
        cuda_rate = max(
            r["cand_steps_per_s"]
            for r in rows
            if r["impl"] == "warp" and r["device"].startswith("cuda") and r["batch"] == top
        )
        summary[f"cuda_cand_steps_per_s_batch{top}_best_block"] = cuda_rate
        peak = next((v for k, v in FP32_PEAK if k in name), None)
        if peak:
            summary["cuda_fp32_peak_fraction"] = cuda_rate * FLOPS_PER_CAND_STEP / peak
            summary["cuda_fp32_peak_assumed"] = peak
        summary["cuda_vs_cpu_precise"] = cuda_matches_cpu(model, fast_math=False)
        summary["cuda_vs_cpu_fast_math"] = cuda_matches_cpu(model, fast_math=True)
    print(json.dumps(summary, indent=2))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        tmp = args.json.with_suffix(".tmp")
        tmp.write_text(json.dumps({"rows": rows, "summary": summary}, indent=2))
        tmp.replace(args.json)


if __name__ == "__main__":
    main()
