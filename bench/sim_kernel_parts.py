"""Where a rollout's time goes: the same launch with fewer muscles or bodies unrolled, and a
one-step launch (launch overhead plus one step), side by side on one device.

    python bench/sim_kernel_parts.py --device cuda --json parts.json [--batch 59049]

The ablated kernels read the same model (only the first muscle / body counts), so their
results are not physical: they only say what the muscle and body loops cost. Rows: label,
batch, steps, seconds (median of repeated launch + synchronise), cand_steps_per_s.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from muscleplan import sim  # noqa: E402
from muscleplan.sim import arrays, kernels  # noqa: E402
from muscleplan.sim import lanes as lane_kernels  # noqa: E402


def _fill(simulator, model, batch):
    buf = simulator.buffers(batch)
    rng = np.random.default_rng(0)
    hold, _ = sim.hold_activations(model, np.zeros(4))
    buf["q_start"].assign(np.tile(np.float32([0.1, 0.3, 0.3, 0.1]), (batch, 1)))
    buf["qd_start"].zero_()
    buf["act_start"].assign(np.tile(hold.astype(np.float32), (batch, 1)))
    control = np.clip(hold + rng.choice([-0.02, 0.0, 0.02], (batch, model.nmuscle)), 0, 1).astype(np.float32)
    buf["control"].assign(control.reshape(buf["control"].shape))
    return buf


def _time(simulator, buf, steps, repeats):
    import warp as wp

    for _ in range(3):
        simulator.launch(buf, steps)
    wp.synchronize()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        simulator.launch(buf, steps)
        wp.synchronize()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--device", default="cpu", help="cpu or cuda [cpu]")
    parser.add_argument("--batch", type=int, default=59049)
    parser.add_argument("--steps", type=int, default=20)
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--preset", default="paper")
    parser.add_argument("--json", type=Path, help="write the rows here")
    parser.add_argument("--lanes", help="CPU kernel: 1 (one candidate per thread) or 8/16 (default: the CPU's default)")
    args = parser.parse_args()
    import warp as wp

    wp.config.quiet = True
    model = sim.preset(args.preset)
    rows = []
    cases = [("full", model.nmuscle, model.nbody, args.steps), ("one step (launch overhead + 1 step)", None, None, 1)]
    cases += [
        (f"{m} muscle(s), {b} body(ies)", m, b, args.steps) for m, b in ((1, model.nbody), (model.nmuscle, 1), (1, 1))
    ]
    lanes = None if args.lanes is None else int(args.lanes)
    base = sim.Simulator(model, device=args.device, threads=1, lanes=lanes)
    for label, nmuscle, nbody, steps in cases:
        simulator = base
        if nmuscle is not None and (nmuscle, nbody) != (model.nmuscle, model.nbody):
            simulator = sim.Simulator(model, device=args.device, threads=1, lanes=lanes)
            if simulator.lanes > 1:
                simulator._kernel = lane_kernels.rollout_kernel(
                    nmuscle, nbody, simulator.lanes, arrays.model_variant(model)
                )
            else:
                simulator._kernel = kernels.rollout_kernel(
                    nmuscle, nbody, fast_math=simulator.fast_math, by_value=simulator._device.is_cuda,
                    variant=arrays.model_variant(model),
                )  # fmt: skip
            wp.load_module(simulator._kernel.module, device=simulator._device, block_dim=simulator.block_dim)
        buf = _fill(simulator, model, args.batch)
        seconds = _time(simulator, buf, steps, args.repeats)
        rows.append(
            {
                "label": label,
                "batch": args.batch,
                "steps": steps,
                "seconds": seconds,
                "cand_steps_per_s": args.batch * steps / seconds,
            }
        )
        print(f"{label:40s} {args.batch * steps / seconds:10.3e} candidate-steps/s  ({seconds * 1e6:8.0f} us)")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        summary = {"device": base.device, "lanes": base.lanes, "preset": args.preset, "rows": rows}
        args.json.write_text(json.dumps(summary, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
