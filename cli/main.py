"""The ``muscleplan`` command line. Exit codes: 0 success, 2 bad input (nothing written)."""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np

EXIT_OK, EXIT_BAD_INPUT, EXIT_INCOMPLETE = 0, 2, 3


class InputError(ValueError):
    """Bad user input: printed as one line, exit code 2."""


def _load_model(spec: str):
    from muscleplan import sim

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
    from muscleplan import sim
    from muscleplan.cli.output import atomic_directory

    model = _load_model(args.model)
    q0 = _pose(args.pose_deg)
    if np.any(q0 < model.joint_min) or np.any(q0 > model.joint_max):
        raise InputError(
            f"--pose-deg {args.pose_deg}: outside the joint ranges "
            f"{np.degrees(model.joint_min).round(1).tolist()}..{np.degrees(model.joint_max).round(1).tolist()} deg"
        )
    if not (0 < args.seconds <= 60):
        raise InputError(f"--seconds {args.seconds}: expected 0 < seconds <= 60")
    q0[model.joint_locked] = 0.0
    hold, residual = sim.hold_activations(model, q0)
    if args.activations:
        schedule = read_schedule(Path(args.activations), model.muscle_names, args.seconds, args.dt)
    else:
        schedule = np.repeat(hold[None], round(args.seconds / args.dt), axis=0)
    simulator = sim.Simulator(
        model, device=_check_device(args.device), dt=args.dt, activation_dynamics=args.activation_dynamics
    )
    nsteps = schedule.shape[0]
    result = simulator.rollout(q0[None], np.zeros((1, 4)), hold[None], schedule[None], nsteps, record_every=1)
    traj = result.trajectory
    q, qd, act = traj.q[0], traj.qd[0], traj.activation[0]
    dyn = sim.evaluate(model, q, qd, act)
    time = traj.step * args.dt
    with atomic_directory(Path(args.out)) as tmp:
        with open(tmp / "motion.csv", "w", newline="") as handle:
            writer = csv.writer(handle)
            writer.writerow(
                ["time_s"]
                + [f"{j}_deg" for j in sim.JOINT_NAMES]
                + [f"{j}_vel_deg_s" for j in sim.JOINT_NAMES]
                + ["grf_x_N", "grf_y_N", "cop_x_m"]
            )
            for i in range(nsteps):
                writer.writerow(
                    [
                        f"{time[i]:.4f}",
                        *(np.degrees(q[i]).round(5) + 0.0),
                        *(np.degrees(qd[i]).round(4) + 0.0),
                        *(dyn.grf[i].round(4) + 0.0),
                        f"{dyn.cop[i]:.5f}",
                    ]
                )
        with open(tmp / "activations.csv", "w", newline="") as handle:
            writer = csv.writer(handle)
            writer.writerow(["time_s", *model.muscle_names])
            for i in range(nsteps):
                writer.writerow([f"{time[i]:.4f}", *act[i].round(5)])
        summary = {
            "model": model.name,
            "device": simulator.device,
            "dt_s": args.dt,
            "steps": nsteps,
            "start_pose_deg": np.degrees(q0).tolist(),
            "hold_activations": dict(zip(model.muscle_names, hold.tolist())),
            "hold_residual_Nm": residual.tolist(),
            "final_pose_deg": np.degrees(result.q[0]).tolist(),
            "flags": {
                "balance_lost": bool(result.flags[0] & sim.FLAG_BALANCE),
                "joint_limit": bool(result.flags[0] & sim.FLAG_JOINT_LIMIT),
                "non_finite": bool(result.flags[0] & sim.FLAG_NONFINITE),
            },
            "min_cop_margin_m": float(result.cop_margin[0]),
            "work_J": {
                "joint_torque": float(result.torque_work[0]),
                "segment_force": float(result.segment_work[0]),
                "muscle": float(result.muscle_work[0]),
            },
            "effort_s": float(result.effort[0]),
        }
        (tmp / "summary.json").write_text(json.dumps(summary, indent=2))
    if not args.quiet:
        print(
            f"simulated {args.seconds} s of {model.name!r} on {simulator.device}: final pose "
            f"{np.degrees(result.q[0]).round(2).tolist()} deg, min COP margin "
            f"{result.cop_margin[0] * 100:.1f} cm -> {args.out}"
        )
    return EXIT_OK


def _check_device(device: str) -> str:
    if device not in ("cpu", "cuda") and not device.startswith("cuda:"):
        raise InputError(f"--device {device!r}: expected cpu or cuda")
    return device


def cmd_demo(args) -> int:
    from muscleplan import sim
    from muscleplan.cli import demo

    device = _check_device(args.device)
    expert_body = sim.preset("paper")
    profile = None
    if args.user:
        from muscleplan import retarget

        profile = retarget.load_profile(args.user, muscles=expert_body.muscle_names)
        model = retarget.build_user_model(profile, expert_body)
        problem, expert, changes = demo.demo_problem(
            model, device=device, max_seconds=args.max_seconds, expert_body=expert_body
        )
    else:
        model, changes = expert_body, ()
        problem, expert, _ = demo.demo_problem(model, device=device, max_seconds=args.max_seconds)
    from muscleplan.cli import pipeline

    source = "built-in expert squat (cli.demo.expert_squat)"
    document = pipeline.document_from_problem(problem, expert, changes, source=source, user_profile=profile)
    if not args.quiet:
        print(
            f"planning the built-in expert squat (standing -> squat -> standing) on {model.name!r}, {device}...",
            file=sys.stderr,
            flush=True,
        )
    return _plan_and_write(args, problem, expert, document["changes"], {"source": source}, document)


def _plan_and_write(args, problem, expert, changes, inputs, document) -> int:
    """Plan, write the output folder atomically, print the summary; the exit code."""
    from muscleplan.cli import report
    from muscleplan.cli.output import atomic_directory
    from muscleplan.plan import plan as run_plan

    progress = None
    live = sys.stderr.isatty() and not args.quiet
    if args.verbose or live:
        names = [k.name for k in problem.keyframes]

        def progress(keyframe, expansions, best):
            if expansions % 50 >= problem.batch:
                return
            line = (
                f"  planning {names[keyframe]!r} ({keyframe + 1}/{len(names)}): {expansions} expansions, "
                f"{best.depth * problem.control_steps * problem.dt:.2f} s of motion, h = {best.h:.0f} J"
            )
            if args.verbose:
                print(line, file=sys.stderr, flush=True)
            else:
                print("\r" + line.ljust(100), end="", file=sys.stderr, flush=True)

    result = run_plan(problem, progress=progress)
    if live and not args.verbose:
        print("\r" + " " * 100 + "\r", end="", file=sys.stderr, flush=True)
    inputs = {
        **inputs,
        "user_profile": getattr(args, "user", None) or document.get("user_profile_path"),
        "adaptations": list(changes),
    }
    with atomic_directory(Path(args.out)) as tmp:
        summary = report.write_plan(tmp, result, problem, expert=expert, inputs=inputs, video=document.get("video"))
        (tmp / "targets.json").write_text(json.dumps(document, indent=1))
    if not args.quiet:
        for c in changes:
            print(
                f"  adapted {c['keyframe']}: {c['joint']} {c['before_deg']:.1f} -> {c['after_deg']:.1f} deg "
                f"({c['reason']})"
            )
        for k in summary["keyframes"]:
            worst = max(k["angle_error_deg"].values())
            print(
                f"  {k['name']:8s} {'reached' if k['reached'] else 'MISSED '} at {k['time_s']:.2f} s, "
                f"worst joint error {worst:.2f} deg, worst COM error {100 * max(k['com_error_m'].values()):.1f} cm"
            )
        print(
            f"plan: {summary['duration_s']:.2f} s of motion, cost {summary['cost_J']:.0f} J, feasible "
            f"{summary['feasible']}, planned in {result.stats['seconds']:.1f} s -> {args.out}"
        )
    if not result.complete:
        print(f"muscleplan {args.command}: plan incomplete: {result.diagnosis}", file=sys.stderr)
        return EXIT_INCOMPLETE
    return EXIT_OK


def _keyframe_times(text: str):
    if text == "auto":
        return "auto"
    try:
        return [float(v) for v in text.split(",")]
    except ValueError:
        raise InputError(f"--keyframes {text!r}: expected 'auto' or times in seconds 'T1,T2,...'") from None


def _frame_progress(args):
    """A per-frame progress line on a terminal (or every 100 frames with --verbose)."""
    live = sys.stderr.isatty() and not args.quiet
    if not (live or args.verbose):
        return None
    start = time.perf_counter()

    def progress(done, total):
        if not live and done % 100 and done != total:
            return
        rate = done / max(time.perf_counter() - start, 1e-9)
        line = f"  pose: frame {done}/{total} ({rate:.0f} frames/s)"
        print(("\r" + line.ljust(60)) if live else line, end="" if live else "\n", file=sys.stderr, flush=True)
        if live and done == total:
            print(file=sys.stderr)

    return progress


def _read_input(args):
    from muscleplan import capture

    path = Path(args.input)
    if args.expert_height is not None and not (0.5 <= args.expert_height <= 2.5):
        raise InputError(f"--expert-height {args.expert_height}: expected 0.5..2.5 m")

    def log(message):
        if not args.quiet:
            print(f"  {message}", file=sys.stderr, flush=True)

    kin = capture.read_kinematics(
        path,
        units=getattr(args, "units", None),
        cutoff_hz=args.cutoff_hz,
        height_m=args.expert_height,
        metres_per_pixel=args.metres_per_pixel,
        side=args.side,
        progress=_frame_progress(args),
        log=log,
    )
    if args.verbose:
        for note in kin.notes:
            print(f"  capture: {note}", file=sys.stderr)
    return kin


def _document(args, kin) -> dict:
    from muscleplan import retarget
    from muscleplan import sim
    from muscleplan.cli import pipeline

    profile = None
    if args.user:
        profile = retarget.load_profile(args.user, muscles=sim.preset("paper").muscle_names)
    return pipeline.retarget_document(
        kin,
        source=str(args.input),
        user_profile=profile,
        user_profile_path=args.user,
        keyframes=_keyframe_times(args.keyframes),
        energy_ratio=args.energy_ratio,
        expert_mass=args.expert_mass,
    )


def _plan_document(args, document) -> int:
    from muscleplan.cli import pipeline

    device = _check_device(args.device)
    problem, expert, changes = pipeline.problem_from_document(document, device=device, max_seconds=args.max_seconds)
    if not args.quiet:
        print(
            f"planning {len(problem.keyframes)} keyframe(s) from {document['source']} on {problem.model.name!r}, "
            f"{device}...",
            file=sys.stderr,
            flush=True,
        )
    inputs = {
        "source": document["source"],
        "capture_notes": document.get("capture_notes", []),
        "keyframe_frames": [k["frame"] for k in document["keyframes"]],
    }
    return _plan_and_write(args, problem, expert, changes, inputs, document)


def cmd_run(args) -> int:
    _check_device(args.device)
    return _plan_document(args, _document(args, _read_input(args)))


def _write_atomic(path: Path, write) -> None:
    """Write a file through a temporary sibling renamed into place."""
    import os
    import tempfile

    path.parent.mkdir(parents=True, exist_ok=True)
    handle, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    os.close(handle)
    try:
        write(Path(tmp))
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _write_kinematics(out: Path, kin) -> None:
    """The kinematics CSV and, for video input, its ``.video.json`` beside it: both written to
    temporary names first, then renamed; a stale sidecar from an earlier video is removed."""
    import os
    import tempfile

    from muscleplan import capture

    sidecar = capture.video_sidecar(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=out.parent, prefix=f".{out.name}.") as tmp:
        csv_tmp = Path(tmp) / "kinematics.csv"
        dataclasses.replace(kin, video=None).to_csv(csv_tmp)
        if kin.video is not None:
            side_tmp = Path(tmp) / "video.json"
            side_tmp.write_text(json.dumps(kin.video, indent=1) + "\n")
            os.replace(side_tmp, sidecar)
        elif sidecar.exists():
            sidecar.unlink()
        os.replace(csv_tmp, out)


def cmd_capture(args) -> int:
    kin = _read_input(args)
    out = Path(args.out)
    _write_kinematics(out, kin)
    if not args.quiet:
        print(
            f"{len(kin.time)} frames, {kin.time[-1] - kin.time[0]:.2f} s; knee flexion "
            f"{np.degrees(kin.q[:, 1]).min():.0f}..{np.degrees(kin.q[:, 1]).max():.0f} deg -> {out}"
        )
        for note in kin.notes:
            print(f"  {note}")
    return EXIT_OK


def cmd_retarget(args) -> int:
    document = _document(args, _read_input(args))
    out = Path(args.out)
    _write_atomic(out, lambda p: p.write_text(json.dumps(document, indent=1)))
    if not args.quiet:
        for k in document["keyframes"]:
            print(
                f"  {k['name']:10s} t = {k['time_s']:.2f} s: "
                + ", ".join(f"{j} {v:.1f}" for j, v in zip(("ankle", "knee", "hip", "lumbar"), k["angles_deg"]))
                + " deg"
            )
        for c in document["changes"]:
            print(
                f"  adapted {c['keyframe']}: {c['joint']} {c['before_deg']:.1f} -> {c['after_deg']:.1f} deg "
                f"({c['reason']})"
            )
        print(f"-> {out}")
    return EXIT_OK


def cmd_models_fetch(args) -> int:
    from muscleplan.capture import models as _capture_models

    def log(message):
        if not args.quiet:
            print(f"  {message}", file=sys.stderr, flush=True)

    cache = Path(args.cache) if args.cache else None
    if args.wheel and not Path(args.wheel).exists():
        raise InputError(f"--wheel {args.wheel}: no such file or folder")
    paths = _capture_models.fetch_pose_models(source=args.wheel, cache=cache, force=args.force, log=log)
    if not args.quiet:
        for name, path in paths.items():
            print(f"{name}: {path} ({path.stat().st_size / 1e6:.1f} MB)")
    return EXIT_OK


def cmd_plan(args) -> int:
    from muscleplan.cli import pipeline

    return _plan_document(args, pipeline.read_document(args.targets))


def cmd_report(args) -> int:
    from muscleplan.cli import report

    folder = Path(args.folder)
    if not (folder / "plan.json").exists() or not (folder / "targets.json").exists():
        raise InputError(
            f"{folder}: not a plan folder (needs plan.json and targets.json, "
            "written by 'muscleplan plan', 'run' or 'demo')"
        )
    written = report.redraw(folder, log=lambda m: print(f"  {m}", file=sys.stderr))
    if not args.quiet:
        print(f"redrew {', '.join(written)} in {folder}")
    return EXIT_OK


def _plan_options(parser, default_out: str, *, user: bool = True) -> None:
    """Options every planning command takes (``plan`` reads the user from targets.json)."""
    if user:
        parser.add_argument(
            "--user",
            help="user profile .toml (height_m, mass_kg, sex, strength, joint ranges); "
            "default: plan on the expert's own body",
        )
    parser.add_argument("--out", default=default_out, help=f"output folder (replaced atomically) [{default_out}]")
    parser.add_argument("--device", default="cpu", help="cpu or cuda [cpu]")
    parser.add_argument("--max-seconds", type=float, default=120.0, help="planning time budget [s] [120]")
    parser.add_argument("--quiet", action="store_true", help="print nothing on success")
    parser.add_argument(
        "--verbose", action="store_true", help=f"print {'capture notes and ' if user else ''}search progress"
    )


def _input_options(parser) -> None:
    """Options of every command that reads an expert recording."""
    parser.add_argument("--units", choices=["m", "mm", "cm"], help="marker units (default: from the file or detected)")
    parser.add_argument(
        "--cutoff-hz", type=float, default=6.0, help="low-pass cutoff for markers and keypoints [Hz] [6]"
    )
    parser.add_argument(
        "--expert-height",
        type=float,
        help="video: the filmed person's height, sets the pixel-to-metre scale [m] [1.70 assumed]",
    )
    parser.add_argument("--metres-per-pixel", type=float, help="video: a known scale instead of the height [m/px]")
    parser.add_argument(
        "--side", choices=["auto", "left", "right"], default="auto",
        help="video: body side to use [auto: the more visible one]",
    )  # fmt: skip


def _retarget_options(parser) -> None:
    """Options of every command that identifies and adapts keyframes."""
    parser.add_argument(
        "--keyframes", default="auto", help="'auto' (start, lowest whole-body COM, end) or times 'T1,T2,...' [s] [auto]"
    )
    parser.add_argument(
        "--energy-ratio",
        action="store_true",
        help="where a keyframe exceeds the user's range, match the expert's relative COM drop "
        "(the paper's adaptation step)",
    )
    parser.add_argument("--expert-mass", type=float, default=70.0, help="expert body mass for marker input [kg] [70]")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="muscleplan",
        description=(
            "Turn an expert's movement into a muscle-driven plan for this user's body. "
            "Units: SI inside; angles in degrees on the command line and in files."
        ),
    )
    sub = parser.add_subparsers(dest="command", required=True)
    simulate = sub.add_parser(
        "simulate",
        help="forward-simulate an activation schedule on a model",
        description="Forward-simulate a model from a pose at rest. Without "
        "--activations the muscles hold the start pose (quiet standing).",
    )
    simulate.add_argument("--model", default="paper", help="preset (paper, moco-squat) or model .toml [paper]")
    simulate.add_argument(
        "--pose-deg",
        default="0,0,0,0",
        help="start pose 'ankle,knee,hip,lumbar' in degrees (dorsiflexion/flexion +) [0,0,0,0]",
    )
    simulate.add_argument("--activations", help="CSV: time_s, then one column per muscle (0..1), piecewise constant")
    simulate.add_argument("--seconds", type=float, default=1.0, help="duration [s] [1.0]")
    simulate.add_argument("--dt", type=float, default=1e-3, help="time step [s] [0.001]")
    simulate.add_argument(
        "--activation-dynamics",
        action="store_true",
        help="treat the schedule as excitations with first-order activation dynamics",
    )
    simulate.add_argument("--device", default="cpu", help="cpu or cuda [cpu]")
    simulate.add_argument("--out", default="out/simulate", help="output folder (replaced atomically) [out/simulate]")
    simulate.add_argument("--quiet", action="store_true", help="print nothing on success")
    simulate.set_defaults(func=cmd_simulate)
    demo = sub.add_parser(
        "demo",
        help="plan the built-in expert squat end to end (no download, CPU)",
        description="Plan standing -> squat -> standing for the built-in 'paper' body "
        "from an expert squat the package generates, and write the plan and its report.",
    )
    _plan_options(demo, "out/demo")
    demo.set_defaults(func=cmd_demo)
    run = sub.add_parser(
        "run",
        help="from an expert recording to a plan for this user (capture, retarget, plan, report)",
        description="INPUT: a side-view video (.mp4, .mov, .avi, .mkv, .webm; pose by BlazePose, "
        "prepared on first use, see 'models fetch'), CSV or TRC markers (sagittal; see "
        "capture.readers for the CSV columns), or OpenSim .mot/.sto joint angles.",
    )
    run.add_argument("input", help="expert recording: video, .csv, .trc, .mot or .sto")
    _plan_options(run, "out/run")
    _input_options(run)
    _retarget_options(run)
    run.set_defaults(func=cmd_run)

    cap = sub.add_parser(
        "capture",
        help="stage 1: expert recording -> kinematics CSV",
        description="Read a side-view video (pose estimation), markers (.csv, .trc) or joint angles "
        "(.mot, .sto) and write the expert's kinematics (angles in degrees, points and COMs in "
        "metres) as CSV; for a video, the mapping onto it goes beside, in <name>.video.json.",
    )
    cap.add_argument("input", help="expert recording: video, .csv, .trc, .mot or .sto")
    cap.add_argument("--out", default="out/kinematics.csv", help="kinematics CSV to write [out/kinematics.csv]")
    cap.add_argument("--quiet", action="store_true", help="print nothing on success")
    cap.add_argument("--verbose", action="store_true", help="print what the reader decided")
    _input_options(cap)
    cap.set_defaults(func=cmd_capture)

    ret = sub.add_parser(
        "retarget",
        help="stage 2: kinematics -> keyframes for this user's body (targets.json)",
        description="Identify keyframes in the expert motion and adapt them to the user's body.",
    )
    ret.add_argument("input", help="kinematics CSV from 'muscleplan capture' (or any input 'capture' reads)")
    ret.add_argument("--out", default="out/targets.json", help="targets file to write [out/targets.json]")
    ret.add_argument("--user", help="user profile .toml; default: the expert's own body")
    ret.add_argument("--quiet", action="store_true", help="print nothing on success")
    ret.add_argument("--verbose", action="store_true", help="print capture notes")
    _input_options(ret)
    _retarget_options(ret)
    ret.set_defaults(func=cmd_retarget)

    pla = sub.add_parser(
        "plan",
        help="stage 3: targets.json -> plan folder (A* over the simulator)",
        description="Plan a muscle-driven motion through the targets and write the plan folder.",
    )
    pla.add_argument("targets", help="targets.json from 'muscleplan retarget'")
    _plan_options(pla, "out/plan", user=False)
    pla.set_defaults(func=cmd_plan, user=None)

    models = sub.add_parser(
        "models",
        help="prepare the pose model for video input (once; offline afterwards)",
        description="Pose models for video input. 'fetch' downloads the mediapipe==0.10.21 wheel "
        "with pip (not installed), extracts BlazePose's two .tflite files, checks them, converts "
        "them to ONNX and caches them ($MUSCLEPLAN_CACHE, else ~/.cache/muscleplan).",
    )
    models_sub = models.add_subparsers(dest="models_command", required=True)
    fetch = models_sub.add_parser("fetch", help="download, convert and cache the BlazePose models")
    fetch.add_argument("--wheel", help="use this mediapipe wheel (or a folder with the two .tflite files); no download")
    fetch.add_argument("--cache", help="cache folder [$MUSCLEPLAN_CACHE or ~/.cache/muscleplan]")
    fetch.add_argument("--force", action="store_true", help="convert again even if the cache is complete")
    fetch.add_argument("--quiet", action="store_true", help="print nothing on success")
    fetch.set_defaults(func=cmd_models_fetch)

    rep = sub.add_parser(
        "report",
        help="stage 4: redraw the figures of a plan folder from its files",
        description="Redraw activations.png, angles.png, filmstrip.png and balance.png from the "
        "CSV, plan.json and targets.json files of a plan folder (e.g. after editing them).",
    )
    rep.add_argument("folder", help="plan folder written by 'muscleplan plan', 'run' or 'demo'")
    rep.add_argument("--quiet", action="store_true", help="print nothing on success")
    rep.set_defaults(func=cmd_report)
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
