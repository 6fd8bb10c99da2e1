"""Writing a plan to its output folder: CSV, JSON, OpenSim .mot/.sto, and the report figures."""

from __future__ import annotations

import csv
import json
import platform
from pathlib import Path

import numpy as np

from muscleplan import sim

JOINT_COLUMNS = {
    "ankle": "ankle_dorsiflexion",
    "knee": "knee_flexion",
    "hip": "hip_flexion",
    "lumbar": "lumbar_flexion",
}


def _write_csv(path: Path, header, rows):
    with open(path, "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(header)
        writer.writerows(rows)


def _storage(path: Path, name: str, header, table, *, degrees: bool):
    """OpenSim storage (.mot/.sto): tab-separated with the standard header block."""
    lines = [
        name,
        "version=1",
        f"nRows={len(table)}",
        f"nColumns={len(header)}",
        f"inDegrees={'yes' if degrees else 'no'}",
        "endheader",
        "\t".join(header),
    ]
    lines += ["\t".join(f"{v:.6f}" for v in row) for row in table]
    path.write_text("\n".join(lines) + "\n")


def write_plan(folder: Path, result, problem, *, expert=None, inputs: dict | None = None, video: dict | None = None):
    """Write every output file of a plan into ``folder`` (which must exist and be empty).

    ``video``: the targets document's ``video`` block (input was a video): motion.mp4 is then
    drawn over the input video."""
    t = result.time
    deg = np.degrees(result.q)
    joints = [JOINT_COLUMNS[j] for j in sim.JOINT_NAMES]
    com = result.segment_com
    body_cols = [f"{b}_com_{axis}_m" for b in result.body_names for axis in ("x", "y")]
    _write_csv(
        folder / "motion.csv",
        ["time_s", *[f"{j}_deg" for j in joints], *[f"{j}_vel_deg_s" for j in joints], *body_cols],
        [
            [f"{t[i]:.4f}", *np.round(deg[i], 5), *np.round(np.degrees(result.qd[i]), 4), *np.round(com[i].ravel(), 5)]
            for i in range(len(t))
        ],
    )
    _write_csv(
        folder / "activations.csv",
        ["time_s", *result.muscle_names],
        [[f"{t[i]:.4f}", *np.round(result.activation[i], 5)] for i in range(len(t))],
    )
    _write_csv(
        folder / "muscle_forces.csv",
        ["time_s", *[f"{m}_N" for m in result.muscle_names]],
        [[f"{t[i]:.4f}", *np.round(result.muscle_force[i], 3)] for i in range(len(t))],
    )
    _write_csv(
        folder / "torques.csv",
        ["time_s", *[f"{j}_moment_Nm" for j in joints]],
        [[f"{t[i]:.4f}", *np.round(result.joint_torque[i], 4)] for i in range(len(t))],
    )
    _write_csv(
        folder / "grf.csv",
        ["time_s", "grf_x_N", "grf_y_N", "cop_x_m"],
        [[f"{t[i]:.4f}", *np.round(result.grf[i], 4), f"{result.cop[i]:.5f}"] for i in range(len(t))],
    )
    _storage(folder / "plan.mot", "muscleplan joint angles", ["time", *joints], np.column_stack([t, deg]), degrees=True)
    _storage(
        folder / "activations.sto",
        "muscleplan activations",
        ["time", *[f"{m}/activation" for m in result.muscle_names]],
        np.column_stack([t, result.activation]),
        degrees=False,
    )
    summary = plan_summary(result, problem, inputs or {})
    (folder / "plan.json").write_text(json.dumps(summary, indent=2))
    write_figures(folder, result, problem, expert=expert)
    write_motion(folder / "motion.mp4", result, problem, expert=expert, video=video)
    return summary


def write_motion(path: Path, result, problem, *, expert=None, video: dict | None = None, log=None) -> int:
    """motion.mp4 over the input video when there is one and it can be read, else the stick
    figures on white. Returns the number of frames."""
    if video is not None:
        if Path(video.get("path", "")).exists():
            return write_video_overlay(path, result, problem, video)
        if log:
            log(f"input video {video.get('path')} not found: motion.mp4 drawn without it")
    return write_video(path, result, problem, expert=expert)


def plan_summary(result, problem, inputs: dict) -> dict:
    import warp

    model = problem.model
    return {
        "inputs": {
            **inputs,
            "model": model.name,
            "keyframes": [
                {
                    "name": kf.name,
                    "time_s": kf.time,
                    "angles_deg": dict(zip(sim.JOINT_NAMES, np.degrees(kf.q).round(3).tolist())),
                    "angle_tol_deg": float(np.degrees(kf.angle_tol)),
                    "com_tol_m": kf.com_tol,
                    "velocity_tol_rad_s": kf.velocity_tol,
                }
                for kf in problem.keyframes
            ],
            "actions": {"steps": list(problem.actions.steps), "sample": problem.actions.sample},
            "control_interval_s": problem.control_steps * problem.dt,
            "heuristic": problem.heuristic,
            "heuristic_weight": problem.heuristic_weight,
        },
        "versions": {
            "muscleplan": _version(),
            "python": platform.python_version(),
            "numpy": np.__version__,
            "warp": warp.config.version,
        },
        "complete": result.complete,
        "feasible": result.feasible,
        "diagnosis": result.diagnosis,
        "keyframes": [
            {
                "name": k.name,
                "reached": k.reached,
                "time_s": k.time,
                "angle_error_deg": dict(zip(sim.JOINT_NAMES, np.degrees(k.angle_error).round(4).tolist())),
                "com_error_m": dict(zip(result.body_names, k.com_error.round(5).tolist())),
                "velocity_error_rad_s": None if k.velocity_error is None else k.velocity_error.round(4).tolist(),
            }
            for k in result.keyframes
        ],
        "cost_J": result.cost,
        "cost_terms": {
            "joint_torque_work_J": result.cost_terms["torque_work"],
            "segment_force_work_J": result.cost_terms["segment_work"],
            "muscle_work_J": result.cost_terms["muscle_work"],
            "effort_s": result.cost_terms["effort"],
        },
        "duration_s": float(result.time[-1]),
        "rows": len(result.time),
        "min_cop_margin_m": float(np.minimum(result.cop - model.heel_x, model.toe_x - result.cop).min()),
        "peak_activation": dict(zip(result.muscle_names, result.activation.max(0).round(4).tolist())),
        "search": {k: v for k, v in result.stats.items() if k != "pruned"} | {"pruned": result.stats.get("pruned")},
    }


def _version():
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("muscleplan")
    except PackageNotFoundError:
        return "unknown"


def _stick(model, q):
    """Joint positions ankle..lumbar, the chest's top and the head centre, (7, 2), plus heel/toe."""
    kin = sim.kinematics(model, np.asarray(q)[None])
    joints = kin.joint_pos[0]
    chest = model.body_link == 3
    top = joints[3] + (kin.body_pos[0][chest][0] - joints[3]) * 2.0
    head = kin.body_pos[0][list(model.body_names).index("head")] if "head" in model.body_names else top
    return np.vstack([joints, top]), head


def write_figures(folder: Path, result, problem, *, expert=None):
    """activations.png, angles.png, filmstrip.png and balance.png (matplotlib, Agg backend)."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    model = problem.model
    t = result.time
    key_times = [k.time for k in result.keyframes if k.reached]
    colours = plt.get_cmap("tab20")(np.linspace(0, 1, 20))

    fig, ax = plt.subplots(figsize=(10, 5), constrained_layout=True)
    for i, name in enumerate(result.muscle_names):
        ax.plot(
            t,
            result.activation[:, i],
            color=colours[(2 * i) % 20 if i < 10 else (2 * i + 1) % 20],
            label=name.replace("_", " "),
            lw=1.8,
        )
    for kt in key_times:
        ax.axvline(kt, color="0.5", ls=":", lw=1)
    ax.set(
        xlabel="time [s]",
        ylabel="activation [-]",
        ylim=(0, max(0.05, result.activation.max() * 1.1)),
        title="Muscle activations of the plan (dotted: keyframes reached)",
    )
    ax.legend(loc="center left", bbox_to_anchor=(1.0, 0.5), fontsize=9)
    fig.savefig(folder / "activations.png", dpi=110)
    plt.close(fig)

    fig, axes = plt.subplots(2, 2, figsize=(10, 6), sharex=True, constrained_layout=True)
    for j, ax in enumerate(axes.ravel()):
        ax.plot(t, np.degrees(result.q[:, j]), label="plan", lw=2)
        if expert is not None:
            ax.plot(expert[0], np.degrees(expert[1][:, j]), "--", label="expert (own timing)", lw=1.5)
        for kf in problem.keyframes:
            ax.axhline(np.degrees(kf.q[j]), color="0.7", lw=0.8)
        for kt in key_times:
            ax.axvline(kt, color="0.5", ls=":", lw=1)
        ax.set(ylabel=f"{JOINT_COLUMNS[sim.JOINT_NAMES[j]].replace('_', ' ')} [deg]")
        ax.grid(alpha=0.3)
    for ax in axes[1]:
        ax.set_xlabel("time [s]")
    axes[0, 0].legend(fontsize=9)
    fig.suptitle("Joint angles, expert vs plan (grey lines: keyframe targets)")
    fig.savefig(folder / "angles.png", dpi=110)
    plt.close(fig)

    frames = 8
    fig, axes = plt.subplots(
        2 if expert is not None else 1,
        frames,
        figsize=(2 * frames, 6.5 if expert is not None else 3.6),
        squeeze=False,
        constrained_layout=True,
    )
    rows = [("plan", t, result.q)] + ([("expert", expert[0], expert[1])] if expert is not None else [])
    for r, (label, times, qs) in enumerate(rows):
        for c, when in enumerate(np.linspace(times[0], times[-1], frames)):
            ax = axes[r, c]
            q = qs[int(np.argmin(np.abs(times - when)))]
            points, head = _stick(model, q)
            ax.plot([model.heel_x, model.toe_x], [0, 0], color="0.3", lw=4, solid_capstyle="round")
            ax.plot([model.heel_x, 0, model.toe_x], [0, model.ankle_height, 0], color="0.3", lw=2)
            ax.plot(points[:, 0], points[:, 1], "-o", color="tab:blue" if label == "plan" else "tab:orange", lw=3, ms=4)
            ax.add_patch(plt.Circle(head, 0.1, fill=False, lw=2, color="tab:blue" if label == "plan" else "tab:orange"))
            ax.set(xlim=(-0.75, 0.75), ylim=(-0.05, 2.1), aspect="equal", xticks=[], yticks=[])
            ax.set_title(f"{label} {when:.1f} s", fontsize=9)
    fig.suptitle("Stick figures at regular times (x forward to the right; floor and foot in grey)")
    fig.savefig(folder / "filmstrip.png", dpi=100)
    plt.close(fig)

    fig, (ax, ax2) = plt.subplots(2, 1, figsize=(10, 5.5), sharex=True, constrained_layout=True)
    ax.fill_between(t, model.heel_x, model.toe_x, color="tab:green", alpha=0.15, label="foot (heel..toe)")
    ax.plot(t, result.cop, color="tab:red", lw=1.8, label="centre of pressure")
    ax.set(ylabel="x from the ankle [m]", title="Balance: the centre of pressure must stay inside the foot")
    ax.legend(fontsize=9, loc="upper right")
    ax2.plot(t, result.grf[:, 1], label="vertical", lw=1.8)
    ax2.plot(t, result.grf[:, 0], label="horizontal", lw=1.8)
    ax2.set(xlabel="time [s]", ylabel="ground reaction [N]")
    ax2.legend(fontsize=9)
    for a in (ax, ax2):
        for kt in key_times:
            a.axvline(kt, color="0.5", ls=":", lw=1)
        a.grid(alpha=0.3)
    fig.savefig(folder / "balance.png", dpi=110)
    plt.close(fig)


def redraw(folder: Path, log=None) -> list[str]:
    """Redraw the figures of a plan folder from motion.csv, activations.csv, grf.csv,
    plan.json and targets.json. Each figure is written to a temporary name and renamed."""
    import os
    import tempfile
    import types

    import pandas as pd

    from muscleplan.cli import pipeline

    folder = Path(folder)
    summary = json.loads((folder / "plan.json").read_text())
    document = pipeline.read_document(folder / "targets.json")
    model = pipeline.user_model(document)
    motion = pd.read_csv(folder / "motion.csv")
    acts = pd.read_csv(folder / "activations.csv")
    grf = pd.read_csv(folder / "grf.csv")
    joints = [JOINT_COLUMNS[j] for j in sim.JOINT_NAMES]
    muscles = tuple(c for c in acts.columns if c != "time_s")
    result = types.SimpleNamespace(
        time=motion["time_s"].to_numpy(float),
        q=np.radians(motion[[f"{j}_deg" for j in joints]].to_numpy(float)),
        activation=acts[list(muscles)].to_numpy(float),
        muscle_names=muscles,
        cop=grf["cop_x_m"].to_numpy(float),
        grf=grf[["grf_x_N", "grf_y_N"]].to_numpy(float),
        keyframes=[types.SimpleNamespace(reached=k["reached"], time=k["time_s"]) for k in summary["keyframes"]],
    )
    problem = types.SimpleNamespace(
        model=model, keyframes=[types.SimpleNamespace(q=np.radians(k["angles_deg"])) for k in document["keyframes"][1:]]
    )
    motion_doc = document["expert_motion"]
    expert = (np.asarray(motion_doc["time_s"]), np.radians(np.asarray(motion_doc["angles_deg"])))
    tmp = Path(tempfile.mkdtemp(prefix=".report.", dir=folder))
    try:
        write_figures(tmp, result, problem, expert=expert)
        write_motion(tmp / "motion.mp4", result, problem, expert=expert, video=document.get("video"), log=log)
        names = sorted(p.name for p in tmp.iterdir())
        for name in names:
            os.replace(tmp / name, folder / name)
    finally:
        for leftover in tmp.iterdir():
            leftover.unlink()
        tmp.rmdir()
    return names


def write_video(path: Path, result, problem, *, expert=None, fps: float = 30.0, size=(960, 540)) -> int:
    """motion.mp4: the plan's stick figure (blue), the expert's beside it (orange), with time,
    floor, foot and the centre of pressure (red dot). Returns the number of frames."""
    import cv2

    model = problem.model
    width, height = size
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, size)
    if not writer.isOpened():
        raise RuntimeError(f"{path}: OpenCV cannot open an mp4 writer here")
    scale = 0.8 * height / 2.1  # pixels per metre: the standing body fits the height
    panels = [("plan", result.time, result.q, (200, 110, 30))]
    if expert is not None:
        panels.append(("expert", expert[0], expert[1], (30, 130, 240)))
    duration = max(p[1][-1] for p in panels)
    frames = int(duration * fps) + 1
    for f in range(frames):
        now = f / fps
        image = np.full((height, width, 3), 255, np.uint8)
        for i, (label, times, qs, colour) in enumerate(panels):
            origin = np.array([width * (i + 0.5) / len(panels), 0.92 * height])

            def px(point, origin=origin):
                return (int(origin[0] + scale * point[0]), int(origin[1] - scale * point[1]))

            row = min(int(np.searchsorted(times, now)), len(times) - 1)
            points, head = _stick(model, qs[row])
            cv2.line(image, px((-0.6, 0)), px((0.6, 0)), (150, 150, 150), 2, cv2.LINE_AA)
            foot = [px((model.heel_x, 0)), px((0, model.ankle_height)), px((model.toe_x, 0))]
            cv2.polylines(image, [np.array(foot)], True, (80, 80, 80), 3, cv2.LINE_AA)
            for a, b in zip(points[:-1], points[1:]):
                cv2.line(image, px(a), px(b), colour, 6, cv2.LINE_AA)
            cv2.circle(image, px(head), int(0.1 * scale), colour, 3, cv2.LINE_AA)
            if label == "plan":
                cv2.circle(image, px((result.cop[row], 0)), 7, (40, 40, 220), -1, cv2.LINE_AA)
            done = " (done)" if now > times[-1] else ""
            cv2.putText(
                image,
                f"{label} {min(now, times[-1]):.2f} s{done}",
                (int(origin[0] - 90), 30),
                cv2.FONT_HERSHEY_SIMPLEX,
                0.8,
                colour,
                2,
                cv2.LINE_AA,
            )
        cv2.putText(
            image,
            "red dot: centre of pressure",
            (10, height - 12),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.5,
            (40, 40, 220),
            1,
            cv2.LINE_AA,
        )
        writer.write(image)
    writer.release()
    return frames


def write_video_overlay(path: Path, result, problem, video: dict, *, max_width: int = 960) -> int:
    """motion.mp4 over the input video: the expert as tracked (orange), the plan's stick figure
    for the user's body (blue) standing where the expert stands, the centre of pressure (red).

    ``video``: the targets document's ``video`` block (``capture.video.VideoFrame`` fields plus
    ``time_s`` and ``points`` of the expert in metres). Both start at the first keyframe; the
    last input frame is held if the plan runs longer than the recording."""
    import cv2

    from muscleplan.capture.video import VideoFrame

    mapping = VideoFrame.from_dict(video)
    cap = cv2.VideoCapture(mapping.path)
    if not cap.isOpened():
        raise ValueError(f"{mapping.path}: cannot open the input video to draw on")
    width, height = mapping.size
    shrink = min(1.0, max_width / width)
    size = (int(round(width * shrink)) // 2 * 2, int(round(height * shrink)) // 2 * 2)
    fps = mapping.fps
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, size)
    if not writer.isOpened():
        cap.release()
        raise RuntimeError(f"{path}: OpenCV cannot open an mp4 writer here")
    expert_time = np.asarray(video["time_s"], float)
    points = {k: np.asarray(v, float) for k, v in video["points"].items()}
    chain = [k for k in ("toe", "heel", "ankle", "knee", "hip", "shoulder", "ear") if k in points]
    start = float(video.get("start_time_s", 0.0))
    cap.set(cv2.CAP_PROP_POS_FRAMES, mapping.first_frame + int(round(start * fps)))
    model = problem.model
    duration = max(result.time[-1], expert_time[-1] - start)
    frames = int(duration * fps) + 1
    last = None
    thick = max(2, int(round(4 * shrink / 0.54)))

    def px(xy):
        p = mapping.to_pixels(np.asarray(xy)) * shrink
        return int(round(p[0])), int(round(p[1]))

    for f in range(frames):
        now = f / fps
        ok, image = cap.read()
        if ok:
            last = image
        elif last is None:
            break
        image = cv2.resize(last, size, interpolation=cv2.INTER_AREA)
        row = min(int(np.searchsorted(expert_time, start + now)), len(expert_time) - 1)
        for a, b in zip(chain[:-1], chain[1:]):
            cv2.line(image, px(points[a][row]), px(points[b][row]), (30, 130, 240), thick, cv2.LINE_AA)
        prow = min(int(np.searchsorted(result.time, now)), len(result.time) - 1)
        stick, head = _stick(model, result.q[prow])
        foot = [px((model.heel_x, 0)), px((0, model.ankle_height)), px((model.toe_x, 0))]
        cv2.polylines(image, [np.array(foot)], True, (200, 110, 30), thick, cv2.LINE_AA)
        for a, b in zip(stick[:-1], stick[1:]):
            cv2.line(image, px(a), px(b), (200, 110, 30), thick + 2, cv2.LINE_AA)
        radius = int(0.1 / mapping.metres_per_pixel * shrink)
        cv2.circle(image, px(head), radius, (200, 110, 30), thick, cv2.LINE_AA)
        cv2.circle(image, px((result.cop[prow], 0)), thick + 4, (40, 40, 220), -1, cv2.LINE_AA)
        label = f"plan {min(now, result.time[-1]):.2f} s (blue), expert (orange), centre of pressure (red)"
        cv2.rectangle(image, (0, 0), (size[0], 34), (255, 255, 255), -1)
        cv2.putText(image, label, (10, 24), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (20, 20, 20), 1, cv2.LINE_AA)
        writer.write(image)
    writer.release()
    cap.release()
    return frames
