"""Planning benchmark, on cpu and cuda, with where each plan's time goes.

    python bench/plan_squat.py --json results.json [--devices cpu,cuda] [--cases ...]

Cases:
- ``squat``: standing -> squat (dorsiflexion 25, knee 100, hip 90, lumbar 10 deg) -> standing
  on ``paper`` from the keyframes alone (no expert motion), the production planner
  (``"default"`` preset: the keyframes joined by minimum jerk at the natural pace, followed with
  minimum-effort activations; the search only if that fails);
- ``squat-search``: the same problem by the search alone (refinement off: the seed paper's
  method, on its model without activation dynamics), the part #15 moves onto the GPU;
  ``squat-search-dynamics`` (not in the default cases) the same with the preset's dynamics;
- ``demo``: the built-in demo (``demo.demo_problem``: the expert's squat followed);
- ``moco-rise``: rising from Moco's squat pose on ``moco-squat`` (dorsiflexion 28.6, knee 114.6,
  hip 114.6 deg -> standing), from the two poses alone, as ``squat``;
- ``--sweep N``: N users of the ``squat`` case (quadriceps 50..100%, two trunk masses) planned one
  after another and then in lockstep (``plan.plan_many``: their launches shared), with plans/s,
  the speed-up and whether every plan came out identical; then by worker processes on the CPU
  (``--workers``, default one per core, NumPy's BLAS on one thread each, as ``muscleplan sweep``
  runs them), with the largest difference from the plans made one after another.

Writes per case: preset, device, plan_seconds, the profile (seconds copying to the device,
simulating, copying back, and the host's share: search bookkeeping, heuristics, refinement),
expansions, successors, keyframe errors, feasible, cost, effort, plus the settings used. The Moco
case turns the balance constraint off: Moco's model welds the foot to the ground, and its squat
pose has the COM behind the heel, which our foot-equilibrium check would call a fall.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import dataclasses
import json
import multiprocessing
import os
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


def squat_problem(model=None):
    model = sim.preset("paper") if model is None else model
    squat = plan.Keyframe(q=np.radians([25.0, 100.0, 90.0, 10.0]), qd=np.zeros(4), velocity_tol=0.3, name="squat")
    stand = plan.Keyframe(q=np.zeros(4), qd=np.zeros(4), velocity_tol=0.1, name="stand")
    return plan.Problem(model=model, start=plan.standing_start(model), keyframes=(squat, stand)), {}


def squat_search_problem(dynamics: bool = False):
    """The seed paper's method: its model has no activation dynamics (the preset's are off here,
    so the figures compare with earlier rounds); ``squat-search-dynamics`` keeps them."""
    model = dataclasses.replace(sim.preset("paper"), activation_dynamics=dynamics)
    problem, _ = squat_problem(model)
    return problem, {"refine": plan.Refine(enabled=False)}


def demo_problem():
    from muscleplan import demo

    return demo.demo_problem(sim.preset("paper"))[0], {}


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
    profile = result.stats["profile"]
    row = {
        "case": name,
        "preset": problem.model.name,
        "device": result.stats["device"],
        "plan_seconds": seconds,
        "profile": profile,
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
    copies = profile["to_device_s"] + profile["to_host_s"]
    print(
        f"{name:12s} {row['device']:6s} {seconds:7.2f} s | {profile['simulate_s']:6.2f} {copies:6.2f} "
        f"{profile['host_s']:6.2f} | {profile['calls']:6d} {profile['candidates']:9d} | {row['expansions']:5d} "
        f"{str(row['feasible']):5s} {row['effort']:6.3f} {row['motion_seconds']:5.2f} s",
        flush=True,
    )
    return row


def sweep_problems(count: int):
    """``count`` users for the ``squat`` case: quadriceps (vasti and rectus femoris) at 50..100%
    and the trunk 1.0 or 1.3 times as heavy, alternately (what ``muscleplan sweep`` plans)."""
    paper = sim.preset("paper")
    out = []
    for k, factor in enumerate(np.linspace(0.5, 1.0, count)):
        spec = sim.BodySpec(
            segment_scale={}, segment_mass={"chest": 1.3} if k % 2 else {},
            muscle_strength={"vasti": float(factor), "rectus_femoris": float(factor)},
        )  # fmt: skip
        out.append(squat_problem(sim.build_model(spec, paper))[0])
    return out


def run_sweep(count: int, device: str, workers: int = 0):
    """The sweep's plans one after another, then all in lockstep (``plan.plan_many``), same run;
    with ``workers`` (on the CPU only), then by that many worker processes (``run_workers``)."""
    problems = sweep_problems(count)
    settings = search(device)
    warm = dataclasses.replace(settings, budgets=plan.Budgets(max_expansions=3, max_seconds=30))
    plan.plan_many(problems[:2], warm)  # warm-up: compile the shared kernel too
    t0 = time.perf_counter()
    alone = [plan.plan(p, settings) for p in problems]
    sequential = time.perf_counter() - t0
    stats = {}
    t0 = time.perf_counter()
    many = plan.plan_many(problems, settings, stats=stats)
    lockstep = time.perf_counter() - t0
    identical = all(
        np.array_equal(a.q, m.q) and np.array_equal(a.activation, m.activation) and a.cost == m.cost
        for a, m in zip(alone, many)
    )
    calls = sum(a.stats["profile"]["calls"] for a in alone)
    row = {
        "case": f"sweep-{count}",
        "device": many[0].stats["device"],
        "plans": count,
        "sequential_seconds": sequential,
        "lockstep_seconds": lockstep,
        "sequential_plans_per_s": count / sequential,
        "lockstep_plans_per_s": count / lockstep,
        "lockstep_speedup": sequential / lockstep,
        "identical": identical,
        "feasible": sum(m.feasible for m in many),
        "launches_alone": calls,
        "launches_lockstep": stats["launches"],
        "lockstep_simulate_s": sum(m.stats["profile"]["simulate_s"] for m in many),
        "lockstep_host_s": sum(m.stats["profile"]["host_s"] for m in many),
    }
    print(
        f"sweep of {count} on {row['device']}: one after another {sequential:.2f} s "
        f"({row['sequential_plans_per_s']:.2f} plans/s, {calls} launches), lockstep {lockstep:.2f} s "
        f"({row['lockstep_plans_per_s']:.2f} plans/s, "
        f"{stats['launches']} launches): {row['lockstep_speedup']:.2f}x; identical plans: {identical}; "
        f"{row['feasible']}/{count} feasible",
        flush=True,
    )
    if workers and device == "cpu":
        row.update(run_workers(problems, workers, alone))
        row["workers_speedup"] = row["workers_plans_per_s"] / row["sequential_plans_per_s"]
        print(
            f"sweep of {count} by {workers} worker processes (cpu): {row['workers_seconds']:.2f} s "
            f"({row['workers_plans_per_s']:.2f} plans/s, {row['workers_speedup']:.2f}x "
            f"one after another); largest activation difference from those plans "
            f"{row['workers_max_activation_difference']:.1e}; {row['workers_feasible']}/{count} feasible",
            flush=True,
        )
    return row


def _plan_in_worker(job):
    """One plan in a worker process: (q, activation, cost, feasible)."""
    problem, settings = job
    result = plan.plan(problem, settings)
    return result.q, result.activation, result.cost, result.feasible


def run_workers(problems, workers: int, alone) -> dict:
    """The sweep's plans (``problems``) on the CPU by ``workers`` processes (started fresh, spawned,
    with NumPy's BLAS on one thread each: ``batch.THREAD_VARIABLES``), each warmed up first with a
    small plan so that imports and kernel loading are not timed; ``alone``: the same plans made
    one after another on the CPU in this process, to compare with (threaded BLAS there differs in
    the last bits, which a plan's feedback can grow)."""
    from muscleplan import batch

    count = len(problems)
    settings = search("cpu")
    warm = dataclasses.replace(settings, budgets=plan.Budgets(max_expansions=3, max_seconds=30))
    saved = {k: os.environ.get(k) for k in batch.THREAD_VARIABLES}
    os.environ.update({k: "1" for k in batch.THREAD_VARIABLES})  # the spawned workers start with these
    try:
        context = multiprocessing.get_context("spawn")
        with concurrent.futures.ProcessPoolExecutor(workers, mp_context=context) as pool:
            list(pool.map(_plan_in_worker, [(problems[0], warm)] * (2 * workers)))
            t0 = time.perf_counter()
            out = list(pool.map(_plan_in_worker, [(p, settings) for p in problems]))
            seconds = time.perf_counter() - t0
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    difference = max(
        float(np.abs(a.activation - o[1]).max()) if a.activation.shape == o[1].shape else float("inf")
        for a, o in zip(alone, out)
    )
    return {"workers": workers, "workers_seconds": seconds, "workers_plans_per_s": count / seconds,
            "workers_feasible": sum(o[3] for o in out), "workers_max_activation_difference": difference}  # fmt: skip


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--json", type=Path)
    parser.add_argument("--devices", default=None, help="comma list (default: cpu, and cuda when present)")
    parser.add_argument("--cases", default="squat,squat-search,demo,moco-rise")
    parser.add_argument(
        "--sweep", type=int, default=0, metavar="N",
        help="also plan N users of the squat case one after another and in lockstep (plan.plan_many)",
    )  # fmt: skip
    parser.add_argument(
        "--workers", type=int, default=os.cpu_count() or 1,
        help="with --sweep on cpu: also plan it by this many worker processes (0: not) [one per core]",
    )  # fmt: skip
    args = parser.parse_args(argv)
    import warp as wp

    wp.config.quiet = True
    wp.config.log_level = max(wp.config.log_level, wp.LOG_WARNING)
    wp.init()
    devices = args.devices.split(",") if args.devices else ["cpu"] + (["cuda"] if wp.is_cuda_available() else [])
    builders = {
        "squat": squat_problem,
        "squat-search": squat_search_problem,
        "squat-search-dynamics": lambda: squat_search_problem(dynamics=True),
        "demo": demo_problem,
        "moco-rise": moco_rise_problem,
    }
    unknown = sorted(set(args.cases.split(",")) - set(builders) - {""})
    if unknown:
        parser.error(f"--cases: unknown {', '.join(unknown)}; expected some of {', '.join(builders)}")
    print(
        f"{'case':12s} {'device':6s} {'plan':>9s} | {'sim':>6s} {'copies':>6s} {'host':>6s} | {'calls':>6s} "
        f"{'candidates':>9s} | {'exp':>5s} {'feas.':5s} {'effort':>6s} {'motion':>7s}"
    )
    cases = [c for c in args.cases.split(",") if c]
    rows = [run_case(case, builders[case], device) for device in devices for case in cases]
    if args.sweep:
        rows += [run_sweep(args.sweep, device, args.workers) for device in devices]
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        tmp = args.json.with_suffix(".tmp")
        tmp.write_text(json.dumps({"rows": rows}, indent=2))
        tmp.replace(args.json)


if __name__ == "__main__":
    main()
