"""Planning benchmark: squat down + stand up on ``paper``; rising from Moco's squat pose on
``moco-squat`` (hip 114.6, knee 114.6, dorsiflexion 28.6 deg -> standing), on cpu and cuda.

    python bench/plan_squat.py --json results.json [--devices cpu,cuda]

Writes per case: preset, device, plan_seconds, expansions, successors, keyframe_errors_deg,
com_errors_m, feasible, cost, effort, plus the settings used. The Moco case turns the balance
constraint off: Moco's model welds the foot to the ground, and its squat pose has the COM
behind the heel, which our foot-equilibrium check would call a fall.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from muscleplan import (
    plan,  # noqa: E402
    sim,  # noqa: E402
)


def search(device, **changes):
    """The production search preset (``plan.SEARCH_PRESETS["default"]``) on ``device``, with the
    benchmark's fixed budget. (Wider settings, 4096 candidates x 8 nodes, searched worse and
    slower on an H100: the search, not the simulator, is the bottleneck there.)"""
    return plan.search_preset(
        "default", device=device, budgets=plan.Budgets(max_expansions=8000, max_seconds=120), **changes
    )


def squat_problem():
    model = sim.preset("paper")
    squat = plan.Keyframe(q=np.radians([25.0, 100.0, 90.0, 10.0]), qd=np.zeros(4), velocity_tol=0.3, name="squat")
    stand = plan.Keyframe(q=np.zeros(4), qd=np.zeros(4), velocity_tol=0.1, name="stand")
    return plan.Problem(model=model, start=plan.standing_start(model), keyframes=(squat, stand)), {}


def moco_rise_problem():
    model = sim.preset("moco-squat")
    start = plan.standing_start(model, np.array([0.5, 2.0, 2.0, 0.0]))
    stand = plan.Keyframe(q=np.zeros(4), qd=np.zeros(4), velocity_tol=0.1, name="stand")
    # one search to standing (no via-goals): on this model the joint-space line from Moco's
    # squat is a poor guide, the rise must first bring the trunk over the knees
    return plan.Problem(model=model, start=start, keyframes=(stand,), balance=False), {"via_spacing": None}


def run_case(name, build, device):
    problem, changes = build()
    settings = search(device, **changes)
    warm = search(device, **changes)
    warm = dataclasses.replace(warm, budgets=plan.Budgets(max_expansions=3, max_seconds=30))
    plan.plan(problem, warm)  # warm-up: compile kernels, allocate buffers
    t0 = time.perf_counter()
    result = plan.plan(problem, settings)
    seconds = time.perf_counter() - t0
    row = {
        "case": name,
        "preset": problem.model.name,
        "device": result.stats["device"],
        "plan_seconds": seconds,
        "expansions": result.stats["expansions"],
        "successors": result.stats["successors"],
        "keyframe_errors_deg": [np.degrees(k.angle_error).round(3).tolist() for k in result.keyframes],
        "com_errors_m": [k.com_error.round(4).tolist() for k in result.keyframes],
        "keyframes_reached": [k.reached for k in result.keyframes],
        "feasible": result.feasible,
        "cost": result.cost,
        "effort": result.cost_terms["effort"],
        "motion_seconds": float(result.time[-1]),
        "diagnosis": result.diagnosis,
        "sample": settings.actions.sample,
        "batch": settings.batch,
        "keep": settings.children_per_expansion,
    }
    print(
        f"{name:10s} {row['device']:8s} {seconds:8.2f} s  {row['expansions']:6d} exp  "
        f"{row['successors']:9d} succ  feasible={row['feasible']}  cost={row['cost']:.0f} J  "
        f"motion={row['motion_seconds']:.2f} s",
        flush=True,
    )
    return row


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--json", type=Path)
    parser.add_argument("--devices", default=None, help="comma list (default: cpu, and cuda when present)")
    parser.add_argument("--cases", default="squat,moco-rise")
    args = parser.parse_args(argv)
    import warp as wp

    wp.config.quiet = True
    wp.config.log_level = max(wp.config.log_level, wp.LOG_WARNING)
    wp.init()
    devices = args.devices.split(",") if args.devices else ["cpu"] + (["cuda"] if wp.is_cuda_available() else [])
    builders = {"squat": squat_problem, "moco-rise": moco_rise_problem}
    rows = [run_case(case, builders[case], device) for device in devices for case in args.cases.split(",")]
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        tmp = args.json.with_suffix(".tmp")
        tmp.write_text(json.dumps({"rows": rows}, indent=2))
        tmp.replace(args.json)


if __name__ == "__main__":
    main()
