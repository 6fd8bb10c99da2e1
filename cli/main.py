"""The ``muscleplan`` command line. Exit codes: 0 success, 2 bad input (nothing written)."""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np

EXIT_OK, EXIT_BAD_INPUT, EXIT_INCOMPLETE = 0, 2, 3


class InputError(ValueError):
    """Bad user input: printed as one line, exit code 2."""


def _load_model(spec: str):
    import sim

    if spec in sim.PRESETS:
        return sim.preset(spec)
    path = Path(spec)
    if path.suffix != ".toml":
        raise InputError(f"--model {spec!r}: expected a preset ({', '.join(sim.PRESETS)}) or a .toml file")
    return sim.load_model(path)


def _pose(text: str) -> np.ndarray:
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise InputError(f"--pose-deg {text!r}: expected four numbers 'ankle,knee,hip,lumbar'") from None
    if len(values) != 4 or not np.all(np.isfinite(values)):
        raise InputError(f"--pose-deg {text!r}: expected four finite numbers 'ankle,knee,hip,lumbar'")
    return np.radians(values)


def read_schedule(path: Path, muscle_names, seconds: float, dt: float) -> np.ndarray:
    """Activation schedule CSV (``time_s`` then one column per muscle, values in [0, 1]),
    held piecewise-constant, resampled per step: shape (nsteps, nmuscle)."""
    try:
        with open(path, newline="") as handle:
            rows = list(csv.reader(handle))
    except OSError as exc:
        raise InputError(f"{path}: cannot read activation schedule: {exc.strerror}") from None
    if len(rows) < 2:
        raise InputError(f"{path}: empty activation schedule (need a header and at least one row)")
    header = [h.strip() for h in rows[0]]
    if header[0] != "time_s":
        raise InputError(f"{path}: first column must be 'time_s', got {header[0]!r}")
    unknown = [h for h in header[1:] if h not in muscle_names]
    if unknown:
        raise InputError(f"{path}: unknown muscle column(s) {unknown}; the model has {list(muscle_names)}")
    try:
        table = np.array([[float(v) for v in row] for row in rows[1:]])
    except ValueError as exc:
        raise InputError(f"{path}: non-numeric value ({exc})") from None
    if table.shape[1] != len(header) or not np.all(np.isfinite(table)):
        raise InputError(f"{path}: every row needs {len(header)} finite numbers")
    if np.any(np.diff(table[:, 0]) <= 0):
        bad = int(np.flatnonzero(np.diff(table[:, 0]) <= 0)[0]) + 2
        raise InputError(f"{path}: time_s must increase; row {bad} has {table[bad - 1, 0]}")
    values = table[:, 1:]
    if values.min() < 0 or values.max() > 1:
        raise InputError(f"{path}: activations must lie in [0, 1]; found {values.min()}..{values.max()}")
    nsteps = round(seconds / dt)
    times = np.arange(nsteps) * dt
    index = np.clip(np.searchsorted(table[:, 0], times, side="right") - 1, 0, len(table) - 1)
    schedule = np.zeros((nsteps, len(muscle_names)))
    for col, name in enumerate(header[1:]):
        schedule[:, list(muscle_names).index(name)] = values[index, col]
    return schedule


def cmd_simulate(args) -> int:
    import sim
    from cli.output import atomic_directory

    model = _load_model(args.model)
    q0 = _pose(args.pose_deg)
    if np.any(q0 < model.joint_min) or np.any(q0 > model.joint_max):
        raise InputError(f"--pose-deg {args.pose_deg}: outside the joint ranges "
                         f"{np.degrees(model.joint_min).round(1).tolist()}..{np.degrees(model.joint_max).round(1).tolist()} deg")
    if not (0 < args.seconds <= 60):
        raise InputError(f"--seconds {args.seconds}: expected 0 < seconds <= 60")
    q0[model.joint_locked] = 0.0
    hold, residual = sim.hold_activations(model, q0)
    if args.activations:
        schedule = read_schedule(Path(args.activations), model.muscle_names, args.seconds, args.dt)
    else:
        schedule = np.repeat(hold[None], round(args.seconds / args.dt), axis=0)
    simulator = sim.Simulator(model, device=_check_device(args.device), dt=args.dt,
                              activation_dynamics=args.activation_dynamics)
    nsteps = schedule.shape[0]
    result = simulator.rollout(q0[None], np.zeros((1, 4)), hold[None], schedule[None], nsteps, record_every=1)
    traj = result.trajectory
    q, qd, act = traj.q[0], traj.qd[0], traj.activation[0]
    dyn = sim.evaluate(model, q, qd, act)
    time = traj.step * args.dt
    with atomic_directory(Path(args.out)) as tmp:
        with open(tmp / "motion.csv", "w", newline="") as handle:
            writer = csv.writer(handle)
            writer.writerow(["time_s"] + [f"{j}_deg" for j in sim.JOINT_NAMES]
                            + [f"{j}_vel_deg_s" for j in sim.JOINT_NAMES]
                            + ["grf_x_N", "grf_y_N", "cop_x_m"])
            for i in range(nsteps):
                writer.writerow([f"{time[i]:.4f}", *(np.degrees(q[i]).round(5) + 0.0), *(np.degrees(qd[i]).round(4) + 0.0),
                                 *(dyn.grf[i].round(4) + 0.0), f"{dyn.cop[i]:.5f}"])
        with open(tmp / "activations.csv", "w", newline="") as handle:
            writer = csv.writer(handle)
            writer.writerow(["time_s", *model.muscle_names])
            for i in range(nsteps):
                writer.writerow([f"{time[i]:.4f}", *act[i].round(5)])
        summary = {
            "model": model.name, "device": simulator.device, "dt_s": args.dt, "steps": nsteps,
            "start_pose_deg": np.degrees(q0).tolist(), "hold_activations": dict(zip(model.muscle_names, hold.tolist())),
            "hold_residual_Nm": residual.tolist(),
            "final_pose_deg": np.degrees(result.q[0]).tolist(),
            "flags": {"balance_lost": bool(result.flags[0] & sim.FLAG_BALANCE),
                      "joint_limit": bool(result.flags[0] & sim.FLAG_JOINT_LIMIT),
                      "non_finite": bool(result.flags[0] & sim.FLAG_NONFINITE)},
            "min_cop_margin_m": float(result.cop_margin[0]),
            "work_J": {"joint_torque": float(result.torque_work[0]), "segment_force": float(result.segment_work[0]),
                       "muscle": float(result.muscle_work[0])},
            "effort_s": float(result.effort[0]),
        }
        (tmp / "summary.json").write_text(json.dumps(summary, indent=2))
    if not args.quiet:
        print(f"simulated {args.seconds} s of {model.name!r} on {simulator.device}: final pose "
              f"{np.degrees(result.q[0]).round(2).tolist()} deg, min COP margin "
              f"{result.cop_margin[0] * 100:.1f} cm -> {args.out}")
    return EXIT_OK


def _check_device(device: str) -> str:
    if device not in ("cpu", "cuda") and not device.startswith("cuda:"):
        raise InputError(f"--device {device!r}: expected cpu or cuda")
    return device


def cmd_demo(args) -> int:
    import sim
    from cli import demo

    device = _check_device(args.device)
    expert_body = sim.preset("paper")
    if args.user:
        import retarget

        profile = retarget.load_profile(args.user, muscles=expert_body.muscle_names)
        model = retarget.build_user_model(profile, expert_body)
        problem, expert, changes = demo.demo_problem(model, device=device, max_seconds=args.max_seconds,
                                                     expert_body=expert_body)
    else:
        model, changes = expert_body, ()
        problem, expert, _ = demo.demo_problem(model, device=device, max_seconds=args.max_seconds)
    if not args.quiet:
        print(f"planning the built-in expert squat (standing -> squat -> standing) on {model.name!r}, "
              f"{device}...", file=sys.stderr, flush=True)
    return _plan_and_write(args, problem, expert, changes, {"source": "built-in expert squat (cli.demo.expert_squat)"})


def _plan_and_write(args, problem, expert, changes, inputs) -> int:
    """Plan, write the output folder atomically, print the summary; the exit code."""
    from cli import report
    from cli.output import atomic_directory
    from plan import plan as run_plan

    progress = None
    if args.verbose:
        def progress(keyframe, expansions, best):
            if expansions % 200 < problem.batch:
                print(f"  keyframe {keyframe}: {expansions} expansions, best h {best.h:.1f} J, "
                      f"t = {best.depth * problem.control_steps * problem.dt:.2f} s", file=sys.stderr, flush=True)
    result = run_plan(problem, progress=progress)
    inputs = {**inputs, "user_profile": getattr(args, "user", None), "adaptations": [
        {"keyframe": c.target, "joint": c.joint, "before_deg": float(np.degrees(c.before)),
         "after_deg": float(np.degrees(c.after)), "reason": c.reason} for c in changes]}
    with atomic_directory(Path(args.out)) as tmp:
        summary = report.write_plan(tmp, result, problem, expert=expert, inputs=inputs)
    if not args.quiet:
        for c in changes:
            print(f"  adapted {c.target}: {c.joint} {np.degrees(c.before):.1f} -> {np.degrees(c.after):.1f} deg "
                  f"({c.reason})")
        for k in summary["keyframes"]:
            worst = max(k["angle_error_deg"].values())
            print(f"  {k['name']:8s} {'reached' if k['reached'] else 'MISSED '} at {k['time_s']:.2f} s, "
                  f"worst joint error {worst:.2f} deg, worst COM error {100 * max(k['com_error_m'].values()):.1f} cm")
        print(f"plan: {summary['duration_s']:.2f} s of motion, cost {summary['cost_J']:.0f} J, feasible "
              f"{summary['feasible']}, planned in {result.stats['seconds']:.1f} s -> {args.out}")
    if not result.complete:
        print(f"muscleplan {args.command}: plan incomplete: {result.diagnosis}", file=sys.stderr)
        return EXIT_INCOMPLETE
    return EXIT_OK


def cmd_run(args) -> int:
    import capture
    import plan
    import retarget
    import sim
    from cli import demo

    device = _check_device(args.device)
    path = Path(args.input)
    base = sim.preset("paper")
    if path.suffix.lower() in (".mot", ".sto"):
        expert_body = base  # angles only: the expert is placed on the reference body
        kin = capture.read_kinematics(path, model=expert_body, cutoff_hz=args.cutoff_hz)
    else:
        kin = capture.read_kinematics(path, units=args.units, cutoff_hz=args.cutoff_hz)
        expert_body = retarget.build_user_model(retarget.expert_profile(kin.points, mass=args.expert_mass), base)
    for note in kin.notes:
        if args.verbose:
            print(f"  capture: {note}", file=sys.stderr)
    times = None
    if args.keyframes != "auto":
        try:
            times = [float(v) for v in args.keyframes.split(",")]
        except ValueError:
            raise InputError(f"--keyframes {args.keyframes!r}: expected 'auto' or times in seconds 'T1,T2,...'") from None
    q = np.clip(kin.q, expert_body.joint_min, expert_body.joint_max)
    targets = retarget.identify_keyframes(kin.time, q, expert_body, times=times)
    if args.user:
        profile = retarget.load_profile(args.user, muscles=base.muscle_names)
        user = retarget.build_user_model(profile, base)
    else:
        user = expert_body
    adapted = retarget.adapt(targets, user, energy_ratio=args.energy_ratio, expert=expert_body)
    first, rest = adapted.targets[0], adapted.targets[1:]
    if not rest:
        raise InputError(f"{path}: only one keyframe identified; give --keyframes with two or more times")
    start = plan.standing_start(user, first.q)
    keyframes = [plan.Keyframe.from_target(x, velocity_tol=0.1 if i == len(rest) - 1 else 0.3)
                 for i, x in enumerate(rest)]
    keyframes[-1] = dataclasses.replace(keyframes[-1], qd=np.zeros(4))  # end at rest
    problem = demo.planning_problem(user, start, keyframes, device=device, max_seconds=args.max_seconds)
    if not args.quiet:
        print(f"planning {len(keyframes)} keyframe(s) from {path} on {user.name!r}, {device}...", file=sys.stderr,
              flush=True)
    inputs = {"source": str(path), "capture_notes": list(kin.notes), "keyframe_frames": [t.frame for t in targets]}
    return _plan_and_write(args, problem, (kin.time, kin.q), adapted.changes, inputs)


def _plan_options(parser, default_out: str) -> None:
    """Options every planning command takes."""
    parser.add_argument("--user", help="user profile .toml (height_m, mass_kg, sex, strength, joint ranges); "
                        "default: plan on the expert's own body")
    parser.add_argument("--out", default=default_out, help=f"output folder (replaced atomically) [{default_out}]")
    parser.add_argument("--device", default="cpu", help="cpu or cuda [cpu]")
    parser.add_argument("--max-seconds", type=float, default=120.0, help="planning time budget [s] [120]")
    parser.add_argument("--quiet", action="store_true", help="print nothing on success")
    parser.add_argument("--verbose", action="store_true", help="print capture notes and search progress")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="muscleplan", description=(
        "Turn an expert's movement into a muscle-driven plan for this user's body. "
        "Units: SI inside; angles in degrees on the command line and in files."))
    sub = parser.add_subparsers(dest="command", required=True)
    simulate = sub.add_parser("simulate", help="forward-simulate an activation schedule on a model",
                              description="Forward-simulate a model from a pose at rest. Without "
                              "--activations the muscles hold the start pose (quiet standing).")
    simulate.add_argument("--model", default="paper", help="preset (paper, moco-squat) or model .toml [paper]")
    simulate.add_argument("--pose-deg", default="0,0,0,0",
                          help="start pose 'ankle,knee,hip,lumbar' in degrees (dorsiflexion/flexion +) [0,0,0,0]")
    simulate.add_argument("--activations", help="CSV: time_s, then one column per muscle (0..1), piecewise constant")
    simulate.add_argument("--seconds", type=float, default=1.0, help="duration [s] [1.0]")
    simulate.add_argument("--dt", type=float, default=1e-3, help="time step [s] [0.001]")
    simulate.add_argument("--activation-dynamics", action="store_true",
                          help="treat the schedule as excitations with first-order activation dynamics")
    simulate.add_argument("--device", default="cpu", help="cpu or cuda [cpu]")
    simulate.add_argument("--out", default="out/simulate", help="output folder (replaced atomically) [out/simulate]")
    simulate.add_argument("--quiet", action="store_true", help="print nothing on success")
    simulate.set_defaults(func=cmd_simulate)
    demo = sub.add_parser("demo", help="plan the built-in expert squat end to end (no download, CPU)",
                          description="Plan standing -> squat -> standing for the built-in 'paper' body "
                          "from an expert squat the package generates, and write the plan and its report.")
    _plan_options(demo, "out/demo")
    demo.set_defaults(func=cmd_demo)
    run = sub.add_parser("run", help="from an expert recording to a plan for this user (capture, retarget, plan, report)",
                         description="INPUT: CSV or TRC markers (sagittal; see capture.readers for the CSV "
                         "columns), or OpenSim .mot/.sto joint angles. Video input is not available yet.")
    run.add_argument("input", help="expert recording: .csv, .trc, .mot or .sto")
    _plan_options(run, "out/run")
    run.add_argument("--keyframes", default="auto",
                     help="'auto' (start, lowest whole-body COM, end) or times 'T1,T2,...' [s] [auto]")
    run.add_argument("--units", choices=["m", "mm", "cm"], help="marker units (default: from the file or detected)")
    run.add_argument("--cutoff-hz", type=float, default=6.0, help="low-pass cutoff for markers [Hz] [6]")
    run.add_argument("--expert-mass", type=float, default=70.0, help="expert body mass for marker input [kg] [70]")
    run.add_argument("--energy-ratio", action="store_true",
                     help="where a keyframe exceeds the user's range, match the expert's relative COM drop "
                     "(the paper's adaptation step)")
    run.set_defaults(func=cmd_run)
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (InputError, ValueError) as exc:
        print(f"muscleplan {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT


if __name__ == "__main__":
    sys.exit(main())
