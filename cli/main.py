"""The ``muscleplan`` command line: parses options and calls the library's stages.

Exit codes: 0 success; 1 internal error (a bug: please report it; ``--debug`` shows the
traceback); 2 bad input or a refused output path (one line, nothing written); 3 plan incomplete
(partial results written, the diagnosis printed); 130 interrupted (Ctrl-C); 143 terminated
(SIGTERM). An interrupted run leaves no half-written output.
"""

from __future__ import annotations

import argparse
import csv
import math
import signal
import sys
import time
from pathlib import Path

import numpy as np
from muscleplan.errors import InputError, MuscleplanError

EXIT_OK, EXIT_INTERNAL, EXIT_BAD_INPUT, EXIT_INCOMPLETE = 0, 1, 2, 3
EXIT_SIGINT, EXIT_SIGTERM = 130, 143
MAX_SIM_STEPS = 600_000
"""``simulate`` records every step: this caps its memory (about 0.5 GB) and time."""

EPILOG = (
    "exit codes: 0 success, 1 internal error (please report), 2 bad input or refused --out, "
    "3 plan incomplete (partial results written), 130 interrupted, 143 terminated. "
    "--out must be a new path, an empty folder or a folder muscleplan wrote before; anything else "
    "is refused, and nothing of yours is deleted or overwritten. The first run on a machine compiles the "
    "simulator's kernels (about 20 s on 2 cores; cached afterwards)."
)


class _Terminated(BaseException):
    """SIGTERM, raised in the main thread so that temporary output is cleaned up."""


def _finite(option: str, value: float, lo: float, hi: float, unit: str = "") -> float:
    if not (math.isfinite(value) and lo <= value <= hi):
        raise InputError(f"{option} {value}: expected a number in {lo:g}..{hi:g}{' ' + unit if unit else ''}")
    return value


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
    from muscleplan.capture.readers import finite_number, read_text

    rows = list(csv.reader(read_text(Path(path), "CSV activation schedule").splitlines()))
    if len(rows) < 2:
        raise InputError(f"{path}: empty activation schedule (need a header and at least one row)")
    header = [h.strip() for h in rows[0]]
    if header[0] != "time_s":
        raise InputError(f"{path}: first column must be 'time_s', got {header[0]!r}")
    unknown = [h for h in header[1:] if h not in muscle_names]
    if unknown:
        raise InputError(f"{path}: unknown muscle column(s) {unknown}; the model has {list(muscle_names)}")
    values = []
    for r, row in enumerate(rows[1:], start=2):
        if not row:
            continue
        if len(row) != len(header):
            raise InputError(f"{path}: row {r} has {len(row)} values, the header has {len(header)}")
        values.append([finite_number(cell, f"{path}: row {r}, column {header[c]!r}") for c, cell in enumerate(row)])
    if not values:
        raise InputError(f"{path}: no data rows after the header")
    table = np.array(values)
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
    from muscleplan.output import atomic_directory, check_output_folder, write_json

    _finite("--dt", args.dt, 1e-5, 0.01, "s")
    _finite("--seconds", args.seconds, 1e-3, 60, "s")
    if round(args.seconds / args.dt) > MAX_SIM_STEPS:
        raise InputError(
            f"--seconds {args.seconds} with --dt {args.dt}: {round(args.seconds / args.dt)} steps; at most "
            f"{MAX_SIM_STEPS} (every step is recorded). Use a larger --dt or fewer seconds"
        )
    device = _check_device(args.device)
    inputs = [args.activations] if args.activations else []
    if args.model not in sim.PRESETS:
        inputs.append(args.model)
    check_output_folder(args.out, inputs=inputs)
    model = _load_model(args.model)
    q0 = _pose(args.pose_deg)
    if np.any(q0 < model.joint_min) or np.any(q0 > model.joint_max):
        raise InputError(
            f"--pose-deg {args.pose_deg}: outside the joint ranges "
            f"{np.degrees(model.joint_min).round(1).tolist()}..{np.degrees(model.joint_max).round(1).tolist()} deg"
        )
    q0[model.joint_locked] = 0.0
    hold, residual = sim.hold_activations(model, q0)
    if args.activations:
        schedule = read_schedule(Path(args.activations), model.muscle_names, args.seconds, args.dt)
    else:
        schedule = np.repeat(hold[None], round(args.seconds / args.dt), axis=0)
    simulator = sim.Simulator(model, device=device, dt=args.dt, activation_dynamics=args.activation_dynamics)
    nsteps = schedule.shape[0]
    result = simulator.rollout(q0[None], np.zeros((1, 4)), hold[None], schedule[None], nsteps, record_every=1)
    traj = result.trajectory
    q, qd, act = traj.q[0], traj.qd[0], traj.activation[0]
    dyn = sim.evaluate(model, q, qd, act)
    time = traj.step * args.dt
    if not np.all(np.isfinite(q)):
        raise InputError(
            f"{args.model}: the simulation diverged (non-finite state): check the model's parameters "
            "(gravity, masses, muscle forces)"
        )
    with atomic_directory(Path(args.out), inputs=inputs) as tmp:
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
            "format": "muscleplan-simulate/1",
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
        write_json(tmp / "summary.json", summary, atomic=False)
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


EXPANSIONS_PER_SECOND = 4000
"""Default expansion budget per second of the expert's motion (at least the preset's)."""


def _search(args, problem=None):
    """The default search preset with the command line's device, budgets, cost and tempo. The
    expansion budget, unless given, grows with the length of the motion to plan."""
    from muscleplan import plan

    _finite("--max-seconds", args.max_seconds, 1e-3, 86_400, "s")
    expansions = args.max_expansions
    if expansions is not None and expansions < 1:
        raise InputError(f"--max-expansions {expansions}: expected a whole number >= 1")
    if expansions is None:
        expansions = plan.SEARCH_PRESETS["default"].budgets.max_expansions
        if problem is not None and problem.reference is not None:
            length = float(problem.reference.time[-1] - problem.reference.time[0])
            expansions = max(expansions, int(math.ceil(EXPANSIONS_PER_SECOND * length)))
    return plan.search_preset(
        "default",
        device=_check_device(args.device),
        budgets=plan.Budgets(max_expansions=expansions, max_seconds=args.max_seconds),
        refine=plan.COST_PRESETS[args.cost].refine_settings(tempo=args.tempo),
    )


def _with_options(args, problem):
    """The problem with the command line's cost preset and --activation-dynamics (given: the
    model's switched, and the start's holding activations found again for it: with dynamics none
    is below the model's minimum; found again too for an effort other than sum a^2)."""
    import dataclasses

    from muscleplan import plan

    preset = plan.COST_PRESETS[args.cost]
    problem = dataclasses.replace(problem, weights=preset.weights)
    wanted = getattr(args, "activation_dynamics", None)
    model = problem.model
    if wanted is not None and (wanted == "on") != model.activation_dynamics:
        model = dataclasses.replace(model, activation_dynamics=wanted == "on")
    if model is not problem.model or (preset.effort_exponent, preset.effort_weights) != (2, "equal"):
        # the start holds its pose with the least effort of the form the plan minimises
        start = plan.standing_start(model, problem.start.q, preset.refine_settings())
        problem = dataclasses.replace(problem, model=model, start=start)
    return problem


def cmd_demo(args) -> int:
    from muscleplan import demo, pipeline, retarget, sim
    from muscleplan.output import check_output_folder

    _search(args)
    inputs = [args.user] if args.user else []
    check_output_folder(args.out, inputs=inputs)
    if args.model not in sim.PRESETS:
        raise InputError(f"--model {args.model!r}: expected one of {', '.join(sim.PRESETS)}")
    base = sim.preset(args.model)
    expert_body = sim.preset("paper")  # the built-in squat is the paper body's
    profile = None
    if args.user:
        profile = retarget.load_profile(args.user, muscles=base.muscle_names)
        model = retarget.build_user_model(profile, base)
        problem, expert, changes = demo.demo_problem(model, expert_body=expert_body)
    elif args.model != "paper":  # carried over to the other body (its ranges, locked joints, balance)
        model = base
        problem, expert, changes = demo.demo_problem(model, expert_body=expert_body)
    else:
        model, changes = expert_body, ()
        problem, expert, _ = demo.demo_problem(model)
    problem = _with_options(args, problem)
    settings = _search(args, problem)
    source = "built-in expert squat (muscleplan.demo.expert_squat)"
    targets = pipeline.targets_from_problem(
        problem, pipeline.ExpertMotion(*expert), changes, source=source, user_profile=profile, base_name=args.model
    )
    if not args.quiet:
        print(
            f"planning the built-in expert squat (standing -> squat -> standing) on {model.name!r}, "
            f"{settings.device}...",
            file=sys.stderr,
            flush=True,
        )
    return _plan_and_write(args, problem, settings, targets, {"source": source}, inputs)


COMPILE_NOTICE_S = 2.0
"""[s] Building the simulator longer than this prints a notice (``prepare_simulator``)."""


def prepare_simulator(problem, device: str, *, notice_after: float | None = None) -> None:
    """Build the simulator ``plan`` will use (its kernels are then loaded, and the plan finds
    them so), saying so on stderr if that takes longer than ``notice_after`` (default
    ``COMPILE_NOTICE_S``): the first run on a machine compiles them for its CPU or GPU, about a
    minute on 2 cores, and Warp's kernel cache keeps them for later runs."""
    import threading

    from muscleplan import sim

    def say():
        print(
            "  compiling the simulator's kernels for this machine (first run only: about a minute on 2 cores; "
            "cached for later runs)...",
            file=sys.stderr,
            flush=True,
        )

    notice = threading.Timer(COMPILE_NOTICE_S if notice_after is None else notice_after, say)
    notice.daemon = True
    notice.start()
    try:
        model = problem.model
        sim.Simulator(model, device=device, dt=problem.dt, activation_dynamics=model.activation_dynamics)
    finally:
        notice.cancel()


def _plan_and_write(args, problem, settings, targets, inputs: dict, input_files) -> int:
    """Plan, write the output folder atomically, print the summary; the exit code. The callers
    have checked ``--out`` before any work; ``atomic_directory`` checks it again under its lock."""
    from muscleplan import pipeline
    from muscleplan.output import atomic_directory, raise_if_interrupted
    from muscleplan.plan import plan as run_plan

    live = sys.stderr.isatty() and not args.quiet
    names = [k.name for k in problem.keyframes]

    def progress(keyframe, expansions, best):
        raise_if_interrupted()  # an interrupt some code swallowed stops the search here
        if (args.verbose or live) and expansions % 50 < settings.batch:
            line = (
                f"  planning {names[keyframe]!r} ({keyframe + 1}/{len(names)}): {expansions} expansions, "
                f"{best.depth * problem.control_steps * problem.dt:.2f} s of motion, h = {best.h:.0f} J"
            )
            if args.verbose:
                print(line, file=sys.stderr, flush=True)
            else:
                print("\r" + line.ljust(100), end="", file=sys.stderr, flush=True)

    if not args.quiet:
        prepare_simulator(problem, settings.device)
    result = run_plan(problem, settings, progress=progress)
    if live and not args.verbose:
        print("\r" + " " * 100 + "\r", end="", file=sys.stderr, flush=True)
    changes = pipeline.change_dicts(targets.changes)
    inputs = {
        **inputs,
        "user_profile": getattr(args, "user", None) or targets.user_profile_path,
        "adaptations": changes,
    }
    record = pipeline.PlanRecord(result, problem, settings, targets, inputs)
    with atomic_directory(Path(args.out), inputs=input_files) as tmp:
        summary = record.write(tmp)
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


def _rep(text: str):
    """--rep: a repetition number (1-based) or 'all'."""
    if text == "all":
        return "all"
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise InputError(f"--rep {text!r}: expected a repetition number 1, 2, ... or 'all'")
    return value


def _keyframe_times(text: str):
    if text == "auto":
        return "auto"
    try:
        times = [float(v) for v in text.split(",")]
    except ValueError:
        raise InputError(f"--keyframes {text!r}: expected 'auto' or times in seconds 'T1,T2,...'") from None
    if len(times) < 2 or not all(math.isfinite(t) for t in times):
        raise InputError(f"--keyframes {text!r}: expected two or more finite times 'T1,T2,...' [s]")
    if any(b <= a for a, b in zip(times, times[1:])):
        raise InputError(f"--keyframes {text!r}: the times must increase (a plan with zero duration is not a plan)")
    return times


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


def _check_input_options(args) -> None:
    if args.expert_height is not None:
        _finite("--expert-height", args.expert_height, 0.5, 2.5, "m")
    if args.metres_per_pixel is not None:
        _finite("--metres-per-pixel", args.metres_per_pixel, 1e-6, 1.0, "m/px")
    _finite("--cutoff-hz", args.cutoff_hz, 0.1, 100, "Hz")
    if args.lumbar_share is not None and not (math.isfinite(args.lumbar_share) and 0.0 <= args.lumbar_share < 1.0):
        raise InputError(f"--lumbar-share {args.lumbar_share:g}: expected 0 <= share < 1 (0: one rigid trunk)")
    if hasattr(args, "expert_mass"):
        _finite("--expert-mass", args.expert_mass, 20, 300, "kg")
    if hasattr(args, "keyframes"):
        _keyframe_times(args.keyframes)
    if hasattr(args, "rep"):
        _rep(args.rep)


def _preset_option(args) -> str:
    """--model: the base preset the expert and the user are built on. Only ``paper`` carries the
    de Leva segments that marker and video input are fitted to; other presets take joint angles."""
    from muscleplan import sim

    preset = getattr(args, "model", "paper")
    if preset not in sim.PRESETS:
        raise InputError(f"--model {preset!r}: expected one of {', '.join(sim.PRESETS)}")
    suffix = Path(args.input).suffix.lower()
    if preset != "paper" and suffix not in (".mot", ".sto"):
        raise InputError(
            f"--model {preset}: takes joint-angle input (.mot, .sto); {args.input} has points, which are fitted "
            "to the paper preset's segments (leave --model out)"
        )
    return preset


def _read_input(args):
    from muscleplan import capture, pipeline, sim

    path = Path(args.input)

    def log(message):
        if not args.quiet:
            print(f"  {message}", file=sys.stderr, flush=True)

    preset = _preset_option(args)
    kin = capture.read_kinematics(
        path,
        model=sim.preset(preset),
        units=getattr(args, "units", None),
        cutoff_hz=args.cutoff_hz,
        height_m=args.expert_height,
        metres_per_pixel=args.metres_per_pixel,
        side=args.side,
        video_angles=args.video_angles,
        lumbar_share=args.lumbar_share,
        balance_lean=args.balance_lean == "on",
        progress=_frame_progress(args),
        log=log,
    )
    if args.lumbar_share is None:  # the trunk split by the movement found (`capture` has no --seat)
        kin = pipeline.trunk_by_movement(kin, sim.preset(preset), seat=getattr(args, "seat", "auto"))
    if args.verbose:
        for note in kin.notes:
            print(f"  capture: {note}", file=sys.stderr)
    quality = (kin.video or {}).get("quality")
    if quality and not args.quiet:
        from muscleplan.capture.video import quality_lines

        print("\n".join(["capture quality:", *(f"  {line}" for line in quality_lines(quality))]), file=sys.stderr)
    if quality and not quality.get("plannable", True) and getattr(args, "force", None) is False:
        raise InputError(
            f"{path}: {quality.get('problem', 'the capture quality is too low to plan')} (--force plans anyway)"
        )
    if kin.problem:  # markers and IK results: feet that move over the floor
        _not_plannable(args, path, kin.problem)
    return kin


def _not_plannable(args, source, problem: str) -> None:
    """A recording that cannot be planned as it is: ``run`` stops (exit 2) unless ``--force``;
    the stages that do not plan at once (no ``--force``) only say it."""
    force = getattr(args, "force", None)
    if force is False:
        raise InputError(f"{source}: {problem} (--force plans anyway)")
    if not args.quiet:
        print(f"  NOT PLANNABLE{' (planned anyway, --force)' if force else ''}: {problem}", file=sys.stderr)


def _targets(args, kin):
    from muscleplan import pipeline, retarget, sim

    preset = _preset_option(args)
    quality = (kin.video or {}).get("quality")
    if quality and quality.get("plannable", True) and args.keyframes == "auto":
        # a video cut mid-movement: say so, as for a view the angles cannot be measured from
        problem = retarget.movement_in_view(kin.time, kin.q, sim.preset(preset))
        if problem:
            quality.update(plannable=False, problem=problem)  # 'retarget' records it
            _not_plannable(args, args.input, problem)
    profile = None
    if args.user:
        profile = retarget.load_profile(args.user, muscles=sim.preset(preset).muscle_names)
    return pipeline.retarget_kinematics(
        kin,
        source=str(args.input),
        user_profile=profile,
        user_profile_path=args.user,
        keyframes=_keyframe_times(args.keyframes),
        energy_ratio=args.energy_ratio,
        expert_mass=args.expert_mass,
        base_name=preset,
        rep=_rep(args.rep),
        seat=args.seat,
    )


def _plan_targets(args, targets, input_files) -> int:
    problem = _with_options(args, targets.problem())
    settings = _search(args, problem)
    if not args.quiet:
        print(
            f"planning {len(problem.keyframes)} keyframe(s) from {targets.source} on {problem.model.name!r}, "
            f"{settings.device}...",
            file=sys.stderr,
            flush=True,
        )
        for note in targets.capture_notes:
            if note.startswith(("body:", "seat:")):  # pipeline.body_note, pipeline.seat_note
                print(f"  {note}", file=sys.stderr)
    inputs = {
        "source": targets.source,
        "capture_notes": list(targets.capture_notes),
        "capture_quality": (targets.video or {}).get("quality"),
        "keyframe_frames": [k.frame for k in targets.keyframes],
    }
    return _plan_and_write(args, problem, settings, targets, inputs, input_files)


def _input_files(args) -> list[str]:
    files = [args.input]
    if getattr(args, "user", None):
        files.append(args.user)
    return files


def cmd_run(args) -> int:
    from muscleplan.output import check_output_folder

    _check_input_options(args)
    _search(args)
    check_output_folder(args.out, inputs=_input_files(args))
    return _plan_targets(args, _targets(args, _read_input(args)), _input_files(args))


def cmd_capture(args) -> int:
    import dataclasses
    import json

    from muscleplan import capture
    from muscleplan.capture.types import written_by_to_csv
    from muscleplan.output import atomic_file, check_output_file, finite_json

    _check_input_options(args)
    out = Path(args.out)
    check_output_file(out, inputs=[args.input], formats=[written_by_to_csv])
    if not out.name.endswith(".csv"):
        raise InputError(f"--out {out}: expected a .csv file name (e.g. out/kinematics.csv)")
    sidecar = capture.video_sidecar(out)
    check_output_file(sidecar, inputs=[args.input], formats=[_is_sidecar])
    kin = _read_input(args)
    # the CSV goes last: a reader finding the new CSV finds its sidecar already in place
    if kin.video is not None:
        import json

        from muscleplan.output import finite_json

        atomic_file(
            sidecar,
            lambda p: p.write_text(json.dumps(finite_json(kin.video), indent=1) + "\n"),
            inputs=[args.input],
            formats=[_is_sidecar],
        )
    elif sidecar.exists():
        sidecar.unlink()  # from an earlier video capture to the same name (checked to be ours above)
    atomic_file(
        out,
        lambda p: dataclasses.replace(kin, video=None).to_csv(p),
        inputs=[args.input],
        formats=[written_by_to_csv],
    )
    if not args.quiet:
        print(
            f"{len(kin.time)} frames, {kin.time[-1] - kin.time[0]:.2f} s; knee flexion "
            f"{np.degrees(kin.q[:, 1]).min():.0f}..{np.degrees(kin.q[:, 1]).max():.0f} deg -> {out}"
        )
        for note in kin.notes:
            print(f"  {note}")
    return EXIT_OK


def _is_sidecar(path: Path) -> bool:
    """A ``<name>.video.json`` that capture wrote: every field of ``capture.video.VideoFrame``."""
    import dataclasses
    import json

    from muscleplan.capture.video import VideoFrame

    try:
        doc = json.loads(Path(path).read_text(encoding="utf-8-sig"))
    except (OSError, ValueError):
        return False
    return isinstance(doc, dict) and {f.name for f in dataclasses.fields(VideoFrame)} <= set(doc)


def _is_targets_file(path: Path) -> bool:
    from muscleplan.output import json_format_of
    from muscleplan.pipeline import TARGETS_FORMAT

    return json_format_of(path) == TARGETS_FORMAT


def cmd_retarget(args) -> int:
    from muscleplan import sim
    from muscleplan.output import atomic_file, check_output_file

    _check_input_options(args)
    check_output_file(args.out, inputs=_input_files(args), formats=[_is_targets_file])
    targets = _targets(args, _read_input(args))
    atomic_file(args.out, targets.write, inputs=_input_files(args), formats=[_is_targets_file])
    if not args.quiet:
        for k in targets.keyframes:
            print(
                f"  {k.name:10s} t = {k.time:.2f} s: "
                + ", ".join(f"{j} {v:.1f}" for j, v in zip(sim.JOINT_NAMES, np.degrees(k.q)))
                + " deg"
            )
        for c in targets.changes:
            print(
                f"  adapted {c.target}: {c.joint} {math.degrees(c.before):.1f} -> {math.degrees(c.after):.1f} deg "
                f"({c.reason})"
            )
        print(f"-> {args.out}")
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
    from muscleplan import pipeline
    from muscleplan.output import check_output_folder

    _search(args)
    check_output_folder(args.out, inputs=[args.targets])
    return _plan_targets(args, pipeline.Targets.read(args.targets), [args.targets])


def cmd_report(args) -> int:
    from muscleplan import report
    from muscleplan.output import is_ours

    folder = Path(args.folder)
    if not folder.is_dir() or not is_ours(folder):
        raise InputError(
            f"{folder}: not a plan folder (written by 'muscleplan plan', 'run' or 'demo' of version 0.2 or later)"
        )
    written = report.redraw(folder, log=lambda m: print(f"  {m}", file=sys.stderr))
    if not args.quiet:
        print(f"redrew {', '.join(written)} in {folder}")
    return EXIT_OK


def cmd_batch(args) -> int:
    import os

    from muscleplan import batch

    jobs = _jobs(args)
    if args.retries < 0 or args.retries > 10:
        raise InputError(f"--retries {args.retries}: expected 0..10")
    device = _check_device(args.device)
    address = args.ray
    batch.check_pool(jobs, address, args.lockstep)
    if not args.quiet:
        trials = batch.read_manifest(args.manifest)
        where = f"{min(jobs or os.cpu_count() or 1, len(trials))} local process(es)"
        if address:
            where = f"Ray ({address})"
        elif args.lockstep:
            where = f"this process, {min(args.lockstep, len(trials))} trial(s) in lockstep"
        print(f"batch of {len(trials)} trial(s) from {args.manifest} on {where} -> {args.out}", file=sys.stderr)
    result = batch.run_batch(
        args.manifest, args.out, jobs=jobs, ray_address=address, device=device, retries=args.retries, quiet=args.quiet,
        lockstep=args.lockstep,
    )  # fmt: skip
    if not args.quiet:
        counts = {s: sum(r["status"] == s for r in result.rows) for s in batch.STATUSES}
        print(
            f"batch: {len(result.rows)} trial(s): "
            + ", ".join(f"{n} {s}" for s, n in counts.items() if n)
            + f"; {result.ran} run, {result.skipped} skipped (done before), in {result.seconds:.1f} s on "
            f"{result.where} -> {Path(args.out) / 'summary.csv'}, {Path(args.out) / 'index.html'}"
        )
    return EXIT_OK if result.exit_code == 0 else EXIT_INCOMPLETE


def cmd_sweep(args) -> int:
    from muscleplan import sweep

    _check_input_options(args)
    _search(args)
    if args.user is None:
        raise InputError("--user: a sweep varies a user profile; give the base one, e.g. --user me.toml")
    result, rows = sweep.run_sweep(
        args.input, args.user, args.vary, args.out, options=_run_options_given(args), jobs=_jobs(args),
        ray_address=args.ray, device=_check_device(args.device), quiet=args.quiet, lockstep=args.lockstep,
    )  # fmt: skip
    if not args.quiet:
        feasible = sum(bool(r.get("feasible")) for r in rows)
        print(
            f"sweep: {len(rows)} point(s), {feasible} feasible; {result.ran} planned, {result.skipped} done before, "
            f"in {result.seconds:.1f} s -> {Path(args.out) / 'sweep.csv'}, {Path(args.out) / 'sweep.png'}"
        )
    return EXIT_OK


def _run_options_given(args) -> dict:
    """The ``run`` options set away from their defaults, as manifest text (``batch.Trial.options``);
    the profile and the device travel on their own."""
    from muscleplan import batch

    options = {}
    for dest, action in batch.run_options().items():
        value = getattr(args, dest, action.default)
        if dest in ("user", "device") or value == action.default:
            continue
        options[dest] = "true" if value is True else repr(value) if isinstance(value, float) else str(value)
    return options


def _jobs(args):
    if args.jobs is not None and args.jobs < 1:
        raise InputError(f"--jobs {args.jobs}: expected a whole number >= 1")
    return args.jobs


def _pool_options(parser) -> None:
    """Where the trials of ``batch`` and ``sweep`` run."""
    parser.add_argument("--jobs", type=int, help="local worker processes [one per core]; 1 runs in this process")
    parser.add_argument(
        "--ray", help="run the trials as Ray tasks: 'auto' (the cluster this machine belongs to) or ADDRESS "
        "(host:port of 'ray start --head'); needs muscleplan[cluster]"
    )  # fmt: skip
    parser.add_argument(
        "--lockstep", type=int, metavar="N",
        help="plan N trials at a time in this process, their simulator launches shared (the same plans as alone; "
        "for --device cuda, where one plan leaves the GPU idle); not with --jobs or --ray",
    )  # fmt: skip


def _common(parser, *, verbose: str | None = None) -> None:
    parser.add_argument("--quiet", action="store_true", help="print nothing on success")
    parser.add_argument("--debug", action="store_true", help="show the traceback of an internal error")
    if verbose:
        parser.add_argument("--verbose", action="store_true", help=verbose)


def _plan_options(parser, default_out: str, *, user: bool = True, verbose: bool = True) -> None:
    """Options every planning command takes (``plan`` reads the user from targets.json;
    ``sweep``'s trials run quietly, so it takes no --verbose)."""
    if user:
        parser.add_argument(
            "--user",
            help="user profile .toml (height_m, mass_kg, sex, strength, joint ranges); "
            "default: plan on the expert's own body",
        )
    parser.add_argument(
        "--out",
        default=default_out,
        help=f"output folder: a new path, an empty folder or one muscleplan wrote (replaced atomically) "
        f"[{default_out}]",
    )
    parser.add_argument("--device", default="cpu", help="cpu or cuda [cpu]")
    parser.add_argument("--max-seconds", type=float, default=120.0, help="planning time budget [s] [120]")
    parser.add_argument(
        "--max-expansions",
        type=int,
        help=f"search expansion budget [{EXPANSIONS_PER_SECOND} per second of the expert's motion, at least 16000]",
    )
    parser.add_argument(
        "--cost",
        choices=["effort", "effort-cubic", "effort-volume", "paper"],
        default="effort",
        help="'effort': least muscle effort (sum of activation^2 over time, as OpenSim Moco): the expert's "
        "motion, or the searched one, followed with minimum-effort activations; 'effort-cubic': the same with "
        "activation^3 (spreads the load over more muscles); 'effort-volume': activation^2 weighted by muscle "
        "volume; 'paper': the seed paper's torque, segment and muscle work, the search alone [effort]",
    )
    parser.add_argument(
        "--activation-dynamics",
        choices=["on", "off"],
        help="'on': plan through first-order activation dynamics (the model's time constants, 10 / 40 ms): the "
        "plan drives excitations (written as excitations.csv and .sto) and the activations follow them; 'off': "
        "the activations are the controls [the model's: on for paper, off for moco-squat as Moco's example]",
    )
    parser.add_argument(
        "--tempo",
        choices=["expert", "free"],
        default="expert",
        help="'expert': follow the expert's motion at the expert's timing where the body can; 'free': "
        "the search's own timing (the paper's) [expert]",
    )
    _common(parser, verbose=f"print {'capture notes and ' if user else ''}search progress" if verbose else None)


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
        help="video: body side to use [auto: by geometry, see the capture quality block]",
    )  # fmt: skip
    parser.add_argument(
        "--video-angles", choices=["auto", "2d", "3d"], default="auto",
        help="video: sagittal angles from the 2D keypoints (a side view) or from the model's 3D points in the "
        "subject's own sagittal plane (any view up to about 60 deg off the side) [auto: 3D unless filmed "
        "within 15 deg of the side]",
    )  # fmt: skip
    parser.add_argument(
        "--balance-lean", choices=["on", "off"], default="on",
        help="video: where the subject is on their feet, lean the body about the ankle towards where people "
        "hold the COM, over the mid-foot 4.5 cm in front of the ankle (Winter 1995), as far as the capture's "
        "error of that lean allows (less in fast phases, none while seated); the quality block says how far [on]",
    )  # fmt: skip
    parser.add_argument(
        "--lumbar-share", type=float, default=None,
        help="markers or video without a lumbar point: the share of the trunk-thigh flexion that is lumbar "
        "flexion, the rest hip flexion (0: one rigid trunk) [by the movement: lumbar:hip 1:3 for a rise "
        "from a seat and anything else (Tully et al. 2005), 19.3 deg of lumbar flexion at the deepest "
        "trunk-thigh flexion for squats (McKean et al. 2010)]",
    )  # fmt: skip


def _retarget_options(parser) -> None:
    """Options of every command that identifies and adapts keyframes."""
    parser.add_argument(
        "--keyframes",
        default="auto",
        help="'auto' (each repetition's start, lowest whole-body COM and end, or for a rise from a seat "
        "its seated, seat-off and standing frames; see --rep) or times 'T1,T2,...' [s] [auto]",
    )
    parser.add_argument(
        "--rep",
        default="1",
        help="with --keyframes auto: which repetition (or rise from a seat) to plan (1, 2, ...) or 'all' [1]",
    )
    parser.add_argument(
        "--seat",
        choices=("auto", "on", "none"),
        default="auto",
        help="'auto': a recording that sits (thighs level, body 5 cm or more behind the heels) and rises is "
        "planned from a seat under the user's seated pose; 'on': the same for a recording known to rise from a "
        "seat, sitting found with the body anywhere behind the heels (a low seat, leaning forward); 'none': never "
        "a seat [auto]",
    )
    parser.add_argument(
        "--energy-ratio",
        action="store_true",
        help="where a keyframe exceeds the user's range, match the expert's relative COM drop "
        "(the paper's adaptation step)",
    )
    parser.add_argument("--expert-mass", type=float, default=70.0, help="expert body mass for marker input [kg] [70]")
    parser.add_argument(
        "--model",
        default="paper",
        help="base body and muscles: paper, or moco-squat (OpenSim Moco's squat model; joint-angle input) [paper]",
    )


def build_parser() -> argparse.ArgumentParser:
    import muscleplan

    parser = argparse.ArgumentParser(
        prog="muscleplan",
        description=(
            "Turn an expert's movement into a muscle-driven plan for this user's body. "
            "Units: SI inside; angles in degrees on the command line and in files."
        ),
        epilog=EPILOG,
    )
    parser.add_argument("--version", action="version", version=f"muscleplan {muscleplan.__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    simulate = sub.add_parser(
        "simulate",
        help="forward-simulate an activation schedule on a model",
        description="Forward-simulate a model from a pose at rest. Without "
        "--activations the muscles hold the start pose (quiet standing).",
        epilog=EPILOG,
    )
    simulate.add_argument("--model", default="paper", help="preset (paper, moco-squat) or model .toml [paper]")
    simulate.add_argument(
        "--pose-deg",
        default="0,0,0,0",
        help="start pose 'ankle,knee,hip,lumbar' in degrees (dorsiflexion/flexion +) [0,0,0,0]",
    )
    simulate.add_argument("--activations", help="CSV: time_s, then one column per muscle (0..1), piecewise constant")
    simulate.add_argument("--seconds", type=float, default=1.0, help="duration [s] [1.0]")
    simulate.add_argument("--dt", type=float, default=1e-3, help="time step, 1e-5..0.01 [s] [0.001]")
    simulate.add_argument(
        "--activation-dynamics",
        action="store_true",
        help="treat the schedule as excitations with first-order activation dynamics",
    )
    simulate.add_argument("--device", default="cpu", help="cpu or cuda [cpu]")
    simulate.add_argument(
        "--out", default="out/simulate", help="output folder (new, empty or written by muscleplan) [out/simulate]"
    )
    _common(simulate)
    simulate.set_defaults(func=cmd_simulate)
    demo = sub.add_parser(
        "demo",
        help="plan the built-in expert squat end to end (no download, CPU)",
        description="Plan standing -> squat -> standing for the built-in 'paper' body "
        "from an expert squat the package generates, and write the plan and its report.",
        epilog=EPILOG,
    )
    _plan_options(demo, "out/demo")
    demo.add_argument("--model", default="paper", help="body and muscles to plan on: paper or moco-squat [paper]")
    demo.set_defaults(func=cmd_demo)
    run = sub.add_parser(
        "run",
        help="from an expert recording to a plan for this user (capture, retarget, plan, report)",
        description="INPUT: a video filmed from the side or up to about 60 deg off it (.mp4, .mov, .avi, .mkv, "
        ".webm; pose by BlazePose, "
        "prepared on first use, see 'models fetch'), CSV or TRC markers (sagittal; see "
        "capture.readers for the CSV columns), or OpenSim .mot/.sto joint angles.",
        epilog=EPILOG,
    )
    run.add_argument("input", help="expert recording: video, .csv, .trc, .mot or .sto")
    run.add_argument(
        "--force", action="store_true",
        help="plan even when the recording cannot be planned as it is: a video's capture quality too low "
        "(filmed from the front, cut mid-movement), or feet that move over the floor (walking)",
    )  # fmt: skip
    _plan_options(run, "out/run")
    _input_options(run)
    _retarget_options(run)
    run.set_defaults(func=cmd_run)

    cap = sub.add_parser(
        "capture",
        help="stage 1: expert recording -> kinematics CSV",
        description="Read a video filmed from the side or obliquely (pose estimation), markers (.csv, .trc) or "
        "joint angles (.mot, .sto) and write the expert's kinematics (angles in degrees, points and COMs in "
        "metres) as CSV; for a video, the mapping onto it goes beside, in <name>.video.json.",
        epilog=EPILOG,
    )
    cap.add_argument("input", help="expert recording: video, .csv, .trc, .mot or .sto")
    cap.add_argument(
        "--out", default="out/kinematics.csv", help="kinematics CSV to write (new, or one capture wrote) "
        "[out/kinematics.csv]"
    )  # fmt: skip
    _common(cap, verbose="print what the reader decided")
    _input_options(cap)
    cap.set_defaults(func=cmd_capture)

    ret = sub.add_parser(
        "retarget",
        help="stage 2: kinematics -> keyframes for this user's body (targets.json)",
        description="Identify keyframes in the expert motion and adapt them to the user's body.",
        epilog=EPILOG,
    )
    ret.add_argument("input", help="kinematics CSV from 'muscleplan capture' (or any input 'capture' reads)")
    ret.add_argument(
        "--out",
        default="out/targets.json",
        help="targets file to write (new, or one retarget wrote) [out/targets.json]",
    )
    ret.add_argument("--user", help="user profile .toml; default: the expert's own body")
    _common(ret, verbose="print capture notes")
    _input_options(ret)
    _retarget_options(ret)
    ret.set_defaults(func=cmd_retarget)

    pla = sub.add_parser(
        "plan",
        help="stage 3: targets.json -> plan folder (A* over the simulator)",
        description="Plan a muscle-driven motion through the targets and write the plan folder.",
        epilog=EPILOG,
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
    _common(fetch)
    fetch.set_defaults(func=cmd_models_fetch)

    bat = sub.add_parser(
        "batch",
        help="many trials from a manifest, on local cores or a Ray cluster; resumable",
        description="MANIFEST: CSV with a header 'input' (required; relative to the manifest), optional 'id' "
        "and 'user', and any 'run' option by its long name with underscores (keyframes, rep, cost, tempo, "
        "model, side, expert_height, ...; an empty cell is the default); or TOML with the same keys in "
        "[[trial]] tables and [defaults] for all. Each trial becomes DIR/<id>/ (the folder 'run' writes); "
        "DIR/summary.csv has a row per trial and DIR/index.html links every report. Re-running skips the "
        "trials whose input, profile, options and muscleplan version are unchanged.",
        epilog="exit codes: 0 every trial ok, 3 some trial not ok (see summary.csv), 2 a bad manifest or a "
        "refused --out, 130/143 interrupted (finished trials are kept; re-run to go on).",
    )
    bat.add_argument("manifest", help="manifest .csv or .toml")
    bat.add_argument("--out", default="out/batch", help="batch folder: new, empty or an earlier batch's [out/batch]")
    _pool_options(bat)
    bat.add_argument("--retries", type=int, default=2, help="retries of a trial whose worker died [2]")
    bat.add_argument("--device", default="cpu", help="cpu or cuda for every trial (a manifest column overrides) [cpu]")
    _common(bat)
    bat.set_defaults(func=cmd_batch)

    swp = sub.add_parser(
        "sweep",
        help="what if: plan one recording for a grid of strengths or body sizes",
        description="Plan INPUT for every point of a grid of user profiles: each --vary KEY=LOW:HIGH:N is an "
        "axis of N values of a strength group or muscle (factors of the reference adult) or of mass_kg or "
        "height_m, applied to --user. Writes one plan folder per point (a batch: resumable, local cores or "
        "Ray), DIR/sweep.csv (values, feasible, effort, peak activations and joint torque, COP margin, "
        "diagnosis) and DIR/sweep.png. Infeasible points keep their row and diagnosis. Every 'run' option "
        "given is passed to each point.",
        epilog="exit codes: 0 the sweep ran (see sweep.csv for each point), 2 bad input or a refused --out.",
    )
    swp.add_argument("input", help="expert recording: video, .csv, .trc, .mot or .sto")
    swp.add_argument("--vary", action="append", required=True, metavar="KEY=LOW:HIGH:N",
                     help="an axis of the grid, e.g. quadriceps=0.5:1.0:6 or mass_kg=60:90:4 (repeatable)")  # fmt: skip
    _plan_options(swp, "out/sweep", verbose=False)
    _input_options(swp)
    _retarget_options(swp)
    _pool_options(swp)
    swp.set_defaults(func=cmd_sweep)

    rep = sub.add_parser(
        "report",
        help="stage 4: redraw the figures of a plan folder from its files",
        description="Redraw activations.png, angles.png, filmstrip.png, balance.png, motion.mp4 and report.html from "
        "the CSV, plan.json and targets.json files of a plan folder (e.g. after editing them).",
        epilog=EPILOG,
    )
    rep.add_argument("folder", help="plan folder written by 'muscleplan plan', 'run' or 'demo'")
    _common(rep)
    rep.set_defaults(func=cmd_report)
    return parser


def _what_stays(args) -> str:
    if args.command in ("batch", "sweep"):
        return f"the trials that finished are kept in {args.out}; run the same command again to go on"
    return "nothing was written"


def _on_sigterm(signum, frame):
    raise _Terminated()


def _on_sigint(signum, frame):
    from muscleplan import output

    output.mark_interrupted()  # remembered: code that swallows the KeyboardInterrupt cannot hide it
    raise KeyboardInterrupt


def main(argv=None) -> int:
    """Run one command; returns its exit code (see the module docstring)."""
    args = build_parser().parse_args(argv)
    name = f"muscleplan {args.command}"
    from muscleplan import output

    previous = previous_int = None
    output.mark_interrupted(False)
    try:
        previous = signal.signal(signal.SIGTERM, _on_sigterm)
        if signal.getsignal(signal.SIGINT) is signal.default_int_handler:  # not where it is ignored
            previous_int = signal.signal(signal.SIGINT, _on_sigint)
    except ValueError:  # not the main thread: leave the signals alone
        pass
    try:
        code = args.func(args)
        output.raise_if_interrupted()  # a swallowed interrupt still ends the command as one
        return code
    except MuscleplanError as exc:
        print(f"{name}: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print(f"\n{name}: interrupted; {_what_stays(args)}", file=sys.stderr)
        return EXIT_SIGINT
    except _Terminated:
        print(f"{name}: terminated; {_what_stays(args)}", file=sys.stderr)
        return EXIT_SIGTERM
    except Exception as exc:  # a bug in muscleplan: say so, traceback only on request
        if getattr(args, "debug", False):
            import traceback

            traceback.print_exc()
        print(
            f"{name}: internal error, please report it with the command you ran "
            f"({type(exc).__name__}: {exc}); add --debug for the traceback",
            file=sys.stderr,
        )
        return EXIT_INTERNAL
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
        if previous_int is not None:
            signal.signal(signal.SIGINT, previous_int)
        output.mark_interrupted(False)  # this command's interrupt: not the next one's (in-process callers)


if __name__ == "__main__":
    sys.exit(main())
