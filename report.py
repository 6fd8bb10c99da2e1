"""Writing a plan to its output folder: CSV, JSON, OpenSim .mot/.sto, and the report figures."""

from __future__ import annotations

import csv
import dataclasses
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


def _series_csv(path: Path, t, columns, values, digits: int) -> None:
    """A time series as CSV: ``time_s`` then ``columns``, one row per sample of ``values``."""
    _write_csv(path, ["time_s", *columns], [[f"{t[i]:.4f}", *np.round(values[i], digits)] for i in range(len(t))])


def write_tables(folder: Path, result) -> None:
    """motion.csv, activations.csv, muscle_forces.csv, torques.csv, grf.csv, plan.mot and
    activations.sto of a plan into ``folder``; excitations.csv and excitations.sto too where the
    model has activation dynamics (``Plan.excitation``)."""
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
    _series_csv(folder / "activations.csv", t, result.muscle_names, result.activation, 5)
    _series_csv(folder / "muscle_forces.csv", t, [f"{m}_N" for m in result.muscle_names], result.muscle_force, 3)
    _series_csv(folder / "torques.csv", t, [f"{j}_moment_Nm" for j in joints], result.joint_torque, 4)
    seat = result.seat_force  # with a seat: its reaction beside the ground's (the foot's share)
    _write_csv(
        folder / "grf.csv",
        ["time_s", "grf_x_N", "grf_y_N", "cop_x_m", *([] if seat is None else ["seat_x_N", "seat_y_N"])],
        [
            [
                f"{t[i]:.4f}",
                *np.round(result.grf[i], 4),
                f"{result.cop[i]:.5f}",
                *([] if seat is None else np.round(seat[i], 4)),
            ]
            for i in range(len(t))
        ],
    )
    _storage(folder / "plan.mot", "muscleplan joint angles", ["time", *joints], np.column_stack([t, deg]), degrees=True)
    _storage(
        folder / "activations.sto",
        "muscleplan activations",
        ["time", *[f"{m}/activation" for m in result.muscle_names]],
        np.column_stack([t, result.activation]),
        degrees=False,
    )
    if result.excitation is not None:  # activation dynamics: the controls that drive them
        _series_csv(folder / "excitations.csv", t, result.muscle_names, result.excitation, 5)
        _storage(
            folder / "excitations.sto",
            "muscleplan excitations (controls)",
            ["time", *result.muscle_names],
            np.column_stack([t, result.excitation]),
            degrees=False,
        )


def read_tables(folder: Path, summary: dict, problem):
    """A ``plan.Plan`` back from a plan folder's tables and plan.json (what ``write_tables`` and
    ``plan_summary`` wrote); every missing file or column raises ``InputError``."""
    import pandas as pd
    from muscleplan import plan
    from muscleplan.errors import InputError

    folder = Path(folder)
    joints = [JOINT_COLUMNS[j] for j in sim.JOINT_NAMES]
    model = problem.model

    def table(name, columns):
        path = folder / name
        try:
            frame = pd.read_csv(path)
        except FileNotFoundError:
            raise InputError(
                f"{path}: missing from the plan folder (written by 'muscleplan plan', 'run' or 'demo')"
            ) from None
        except (OSError, ValueError, pd.errors.ParserError) as exc:
            raise InputError(f"{path}: cannot read: {exc}") from None
        missing = [c for c in columns if c not in frame.columns]
        if missing:
            raise InputError(f"{path}: missing column(s) {missing}")
        values = frame[columns].to_numpy(float)
        if not np.all(np.isfinite(values)):
            row, col = np.argwhere(~np.isfinite(values))[0]
            raise InputError(
                f"{path}: row {row + 2}, column {columns[col]!r}: {values[row, col]} is not a finite number"
            )
        return values

    bodies = list(model.body_names)
    motion = table(
        "motion.csv",
        ["time_s", *[f"{j}_deg" for j in joints], *[f"{j}_vel_deg_s" for j in joints]]
        + [f"{b}_com_{a}_m" for b in bodies for a in ("x", "y")],
    )
    muscles = list(model.muscle_names)
    acts = table("activations.csv", ["time_s", *muscles])
    forces = table("muscle_forces.csv", [f"{m}_N" for m in muscles])
    torques = table("torques.csv", [f"{j}_moment_Nm" for j in joints])
    grf = table("grf.csv", ["grf_x_N", "grf_y_N", "cop_x_m"])
    rows = len(motion)
    if not all(len(x) == rows for x in (acts, forces, torques, grf)) or rows == 0:
        raise InputError(f"{folder}: the tables have different numbers of rows (a damaged plan folder)")
    keyframes = []
    for k in summary.get("keyframes", []):
        velocity = k.get("velocity_error_rad_s")
        keyframes.append(
            plan.KeyframeResult(
                k["name"],
                bool(k["reached"]),
                float(k["time_s"]),
                np.radians([k["angle_error_deg"][j] for j in sim.JOINT_NAMES]),
                np.array([k["com_error_m"][b] for b in bodies]),
                None if velocity is None else np.asarray(velocity, float),
            )
        )
    terms = summary.get("cost_terms", {})
    return plan.Plan(
        time=motion[:, 0],
        q=np.radians(motion[:, 1:5]),
        qd=np.radians(motion[:, 5:9]),
        activation=acts[:, 1:],
        muscle_force=forces,
        joint_torque=torques,
        grf=grf[:, :2],
        cop=grf[:, 2],
        segment_com=motion[:, 9:].reshape(rows, len(bodies), 2),
        keyframes=tuple(keyframes),
        cost=float(summary.get("cost_J") or 0.0),
        cost_terms={
            "torque_work": terms.get("joint_torque_work_J"),
            "segment_work": terms.get("segment_force_work_J"),
            "muscle_work": terms.get("muscle_work_J"),
            "effort": terms.get("effort_s"),
            "effort_objective": terms.get("effort_objective_s"),
            "time": float(motion[-1, 0]),
        },
        feasible=bool(summary.get("feasible")),
        complete=bool(summary.get("complete")),
        diagnosis=str(summary.get("diagnosis", "")),
        stats=dict(summary.get("search") or {}),
        muscle_names=tuple(muscles),
        body_names=tuple(bodies),
        seat_force=table("grf.csv", ["seat_x_N", "seat_y_N"]) if model.has_seat else None,
        excitation=table("excitations.csv", muscles) if (folder / "excitations.csv").exists() else None,
    )


def write_motion(path: Path, record, *, log=None) -> int:
    """motion.mp4 over the input video when there is one and it can be read, else the stick
    figures on white. Returns the number of frames."""
    video = record.targets.video
    if video is not None:
        if Path(video.get("path", "")).exists():
            return write_video_overlay(path, record.result, record.problem, video)
        if log:
            log(f"input video {video.get('path')} not found: motion.mp4 drawn without it")
    return write_video(path, record.result, record.problem, expert=_expert(record))


def _expert(record):
    """The expert's motion to draw beside the plan: the planned stretch (its start to its last
    keyframe, as the planning body takes it) on the plan's clock, or the whole recording when
    the problem has no expert motion."""
    ref = record.problem.reference
    if ref is not None:
        return (ref.time - ref.time[0], ref.q)
    return (record.targets.expert.time, record.targets.expert.q)


def support_margin(model: sim.Model, result) -> tuple[np.ndarray, np.ndarray]:
    """``sim.reference.support_margin`` of a plan's rows: how far inside its support its COP lies
    [m], and the COP of feet and seat together while seated [m] (NaN off the seat)."""
    if result.seat_force is None:
        zero = np.zeros(len(result.cop))
        return sim.reference.support_margin(model, result.cop, result.grf[:, 1], zero, zero)
    seat_moment = sim.reference.seat_reaction(model, result.q, result.qd).moment
    return sim.reference.support_margin(model, result.cop, result.grf[:, 1], result.seat_force[:, 1], seat_moment)


def plan_summary(record) -> dict:
    """plan.json's content: inputs, versions, keyframe errors, feasibility, costs, search."""
    import warp
    from muscleplan import plan
    from muscleplan.pipeline import PLAN_FORMAT, SEAT_FIELDS
    from muscleplan.plan import fidelity

    result, problem, search = record.result, record.problem, record.search
    model = problem.model
    margin = support_margin(model, result)[0].min() if len(result.time) > 1 else None
    summary = {
        "format": PLAN_FORMAT,
        "inputs": {
            **record.inputs,
            "model": model.name,
            "activation_dynamics": bool(model.activation_dynamics),
            "keyframes": [
                {
                    "name": kf.name,
                    "time_s": kf.time,
                    "angles_deg": dict(zip(sim.JOINT_NAMES, np.degrees(kf.q).round(3).tolist())),
                    "angle_tol_deg": float(np.degrees(kf.angle_tol)),
                    "com_tol_m": dict(
                        zip(
                            model.body_names,
                            (
                                plan.com_tolerance(model, kf.q, kf.angle_tol)
                                if kf.com_tol is None
                                else np.full(model.nbody, kf.com_tol)
                            )
                            .round(4)
                            .tolist(),
                        )
                    ),
                    "velocity_tol_rad_s": kf.velocity_tol,
                    # a keyframe retarget moved for balance: judged by pose and COM alone
                    "velocity_free": kf.qd is None,
                }
                for kf in problem.keyframes
            ],
            "seat": None
            if not model.has_seat
            else {
                **(record.targets.seat if record.targets is not None and record.targets.seat else {}),
                **dict(zip(SEAT_FIELDS, model.seat.tolist())),
            },
            "control_interval_s": problem.control_steps * problem.dt,
            "cost_weights": dataclasses.asdict(problem.weights),
            "search": None
            if search is None
            else {
                "actions": {"steps": list(search.actions.steps), "sample": search.actions.sample},
                "heuristic": search.heuristic,
                "heuristic_weight": search.heuristic_weight,
                "max_expansions": search.budgets.max_expansions,
                "max_seconds": search.budgets.max_seconds,
                "refine": dataclasses.asdict(search.refine),
            },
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
            "effort_objective_s": result.cost_terms.get("effort_objective"),
        },
        "duration_s": float(result.time[-1]),
        "rows": len(result.time),
        "min_cop_margin_m": None if margin is None else float(margin),
        "peak_activation": dict(zip(result.muscle_names, result.activation.max(0).round(4).tolist())),
        "search": {k: v for k, v in result.stats.items() if k != "pruned"} | {"pruned": result.stats.get("pruned")},
        "fidelity": fidelity.metrics(problem, result),
    }
    return summary


def _version():
    import muscleplan

    return muscleplan.__version__


def write_figures(folder: Path, record) -> None:
    """activations.png, angles.png, filmstrip.png and balance.png (matplotlib, Agg backend)."""
    _figures(folder, record.result, record.problem, expert=_expert(record))


def redraw(folder: Path, log=None) -> list[str]:
    """Redraw the figures, motion.mp4 and report.html of a plan folder from its files
    (``PlanRecord.read``). Each file is written to a temporary name and renamed into place."""
    import os
    import tempfile

    from muscleplan import pages
    from muscleplan.pipeline import PlanRecord

    folder = Path(folder)
    record = PlanRecord.read(folder)
    tmp = Path(tempfile.mkdtemp(prefix=".report.", dir=folder))
    try:
        write_figures(tmp, record)
        write_motion(tmp / "motion.mp4", record, log=log)
        names = sorted(p.name for p in tmp.iterdir())
        for name in names:
            os.replace(tmp / name, folder / name)
        pages.write_report_html(folder, tmp / "report.html")
        os.replace(tmp / "report.html", folder / "report.html")
        names.append("report.html")
    finally:
        for leftover in tmp.iterdir():
            leftover.unlink()
        tmp.rmdir()
    return names


def _stick(model, q):
    """Joint positions ankle..lumbar, the chest's top and the head centre, (7, 2), plus heel/toe."""
    kin = sim.kinematics(model, np.asarray(q)[None])
    joints = kin.joint_pos[0]
    chest = model.body_link == 3
    top = joints[3] + (kin.body_pos[0][chest][0] - joints[3]) * 2.0
    head = kin.body_pos[0][list(model.body_names).index("head")] if "head" in model.body_names else top
    return np.vstack([joints, top]), head


def _figures(folder: Path, result, problem, *, expert=None):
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
            ax.plot(expert[0], np.degrees(expert[1][:, j]), "--", label="expert (its own timing)", lw=1.5)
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
    ax.plot(t, result.cop, color="tab:red", lw=1.8, label="centre of pressure (feet)")
    title = "Balance: the centre of pressure must stay inside the foot"
    if result.seat_force is not None and np.any(result.seat_force[:, 1] > 0):
        # seated, the feet and the seat together carry the body: their joint COP must lie
        # between the seat's rear edge and the toes (sim.reference.Dynamics.support_margin)
        _, both = support_margin(model, result)
        ax.plot(t, both, color="tab:purple", lw=1.5, label="feet and seat, while seated")
        ax.axhline(model.seat[1] - model.seat[2], color="tab:purple", ls=":", lw=1, label="seat's rear edge")
        title += " (seated: feet and seat together)"
    ax.set(ylabel="x from the ankle [m]", title=title)
    ax.legend(fontsize=9, loc="upper right")
    ax2.plot(t, result.grf[:, 1], label="vertical", lw=1.8)
    ax2.plot(t, result.grf[:, 0], label="horizontal", lw=1.8)
    if result.seat_force is not None:
        ax2.plot(t, result.seat_force[:, 1], label="seat, vertical", lw=1.8, ls="--")
    ax2.set(xlabel="time [s]", ylabel="ground reaction [N]")
    ax2.legend(fontsize=9)
    for a in (ax, ax2):
        for kt in key_times:
            a.axvline(kt, color="0.5", ls=":", lw=1)
        a.grid(alpha=0.3)
    fig.savefig(folder / "balance.png", dpi=110)
    plt.close(fig)


class Mp4Writer:
    """H.264 (yuv420p, ``+faststart``) in MP4 through PyAV's bundled FFmpeg and libx264: the
    codec every current browser plays (OpenCV's ``mp4v`` is MPEG-4 Part 2, which none does).
    ``write`` takes BGR uint8 frames of ``size`` (width, height, both even)."""

    CODEC = "libx264"

    def __init__(self, path: Path, fps: float, size):
        from fractions import Fraction

        import av

        if size[0] % 2 or size[1] % 2:
            raise ValueError(f"{path}: H.264 needs an even frame size, got {size[0]}x{size[1]}")
        if self.CODEC not in av.codecs_available:
            raise RuntimeError(f"{path}: this PyAV build has no {self.CODEC} encoder (reinstall the 'av' wheel)")
        self.path = Path(path)
        self._container = av.open(str(path), mode="w", format="mp4", options={"movflags": "+faststart"})
        self._stream = self._container.add_stream(self.CODEC, rate=Fraction(fps).limit_denominator(1001))
        self._stream.width, self._stream.height = int(size[0]), int(size[1])
        self._stream.pix_fmt = "yuv420p"
        self._stream.options = {"crf": "23", "preset": "veryfast"}
        self._size = (int(size[1]), int(size[0]))

    def write(self, image: np.ndarray) -> None:
        import av

        if image.shape[:2] != self._size:
            raise ValueError(
                f"{self.path}: frame of {image.shape[1]}x{image.shape[0]}, expected {self._size[1]}x{self._size[0]}"
            )
        frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(image), format="bgr24")
        for packet in self._stream.encode(frame):
            self._container.mux(packet)

    def close(self) -> None:
        for packet in self._stream.encode():
            self._container.mux(packet)
        self._container.close()


def write_video(path: Path, result, problem, *, expert=None, fps: float = 30.0, size=(960, 540)) -> int:
    """motion.mp4: the plan's stick figure (blue), the expert's beside it (orange), with time,
    floor, foot and the centre of pressure (red dot). Returns the number of frames."""
    import cv2

    model = problem.model
    width, height = size
    writer = Mp4Writer(path, fps, size)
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
    writer.close()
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
    try:
        writer = Mp4Writer(path, fps, size)
    except Exception:
        cap.release()
        raise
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
    writer.close()
    cap.release()
    return frames


# -- the plan in a standard OpenSim model's names ---------------------------------------------

RAJAGOPAL_HIP_IN_PELVIS = (-0.0563, -0.0785)
"""Rajagopal 2016 (opensim-models, Models/Rajagopal/Rajagopal2016.osim): the right hip joint
centre in the pelvis frame [m] (x forward, y up; z = +-0.0773 to the side is dropped)."""

RAJAGOPAL_MUSCLES = {
    "rectus_femoris": ("recfem",),
    "biceps_femoris_short": ("bfsh",),
    "soleus": ("soleus",),
    "tibialis_anterior": ("tibant",),
    "iliopsoas": ("iliacus", "psoas"),
    "gluteus_maximus": ("glmax1", "glmax2", "glmax3"),
    "adductor_magnus": ("addmagDist", "addmagIsch", "addmagMid", "addmagProx"),
    "hamstrings": ("bflh", "semimem", "semiten"),
    "vasti": ("vasint", "vaslat", "vasmed"),
    "gastrocnemius": ("gasmed", "gaslat"),
}
"""Our muscles -> Rajagopal 2016's (``_r``/``_l`` appended). One-to-one where the tuple has one
name; a lumped group otherwise. The trunk muscles have no counterpart (Rajagopal's lumbar joint
is driven by torque actuators)."""


def rajagopal_coordinates(model, q) -> dict[str, np.ndarray]:
    """The plan's joint angles as Rajagopal 2016 coordinates [rad; m for pelvis_tx/ty], both
    legs the same (the movement is symmetric).

    Signs (that model's): hip_flexion +flexion, knee_angle +flexion, ankle_angle +dorsiflexion,
    lumbar_extension +extension (= -our lumbar flexion), pelvis_tilt + posterior (a rotation
    about the ground's z axis, which points to the subject's right). The pelvis pose comes from
    the foot-fixed chain of this body: the pelvis is tilted as our pelvis link, and its origin sits
    where Rajagopal's pelvis frame puts it given our hip joint centre; x forward from the ankle,
    y up from the floor."""
    q = np.asarray(q, float)
    kin = sim.kinematics(model, q)
    tilt = -kin.phi[:, 2]  # our pelvis link leans forward with +phi; Rajagopal's tilt is + backward
    hip = kin.joint_pos[:, 2]
    hx, hy = RAJAGOPAL_HIP_IN_PELVIS
    c, s = np.cos(tilt), np.sin(tilt)
    origin = hip - np.stack([hx * c - hy * s, hx * s + hy * c], -1)
    coords = {"pelvis_tilt": tilt, "pelvis_tx": origin[:, 0], "pelvis_ty": origin[:, 1]}
    for side in ("r", "l"):
        coords[f"hip_flexion_{side}"] = q[:, 2]
        coords[f"knee_angle_{side}"] = q[:, 1]
        coords[f"ankle_angle_{side}"] = q[:, 0]
    coords["lumbar_extension"] = -q[:, 3]
    return coords


RAJAGOPAL_RANGES_DEG = {"ankle": (-40.0, 30.0), "knee": (0.0, 120.0), "hip": (-30.0, 120.0), "lumbar": (-90.0, 90.0)}
"""Rajagopal 2016's coordinate ranges [deg] in our joints' signs (its lumbar_extension -90..90 is
our lumbar flexion 90..-90); ``write_opensim`` clips the plan into them."""


def write_opensim(folder: Path, record) -> None:
    """rajagopal2016.mot (coordinates), rajagopal2016_activations.sto and
    rajagopal2016_forces.sto: the plan in the names of OpenSim's Rajagopal 2016 model (also the
    base of OpenCap's LaiUhlrich2022), so it plays on that model in the OpenSim GUI.

    Activations: a one-to-one muscle's own; a lumped group's (vasti, hamstrings, ...) given to
    each member (an assumption: equal activation within the group). Forces: one-to-one muscles
    only, per leg (a two-leg body's force halved). Joint angles outside that model's ranges
    (``RAJAGOPAL_RANGES_DEG``: our knee extends to -5 deg and flexes to 125, its knee stops at 0
    and 120) are clipped to them, the pelvis placed by the clipped chain."""
    result, model = record.result, record.problem.model
    t = result.time
    lo, hi = np.radians(np.array([RAJAGOPAL_RANGES_DEG[j] for j in sim.JOINT_NAMES]).T)
    coords = rajagopal_coordinates(model, np.clip(result.q, lo, hi))
    names = list(coords)
    table = np.column_stack([t] + [v if n in ("pelvis_tx", "pelvis_ty") else np.degrees(v) for n, v in coords.items()])
    _storage(folder / "rajagopal2016.mot", "muscleplan plan on Rajagopal2016", ["time", *names], table, degrees=True)
    act_cols, act_vals, force_cols, force_vals = [], [], [], []
    for i, ours in enumerate(result.muscle_names):
        theirs = RAJAGOPAL_MUSCLES.get(ours, ())
        for side in ("r", "l"):
            for name in theirs:
                act_cols.append(f"/forceset/{name}_{side}/activation")
                act_vals.append(result.activation[:, i])
            if len(theirs) == 1:
                force_cols.append(f"/forceset/{theirs[0]}_{side}")
                force_vals.append(result.muscle_force[:, i] / model.legs)
    _storage(
        folder / "rajagopal2016_activations.sto",
        "muscleplan activations on Rajagopal2016",
        ["time", *act_cols],
        np.column_stack([t, *act_vals]),
        degrees=False,
    )
    _storage(
        folder / "rajagopal2016_forces.sto",
        "muscleplan muscle forces on Rajagopal2016 [N]",
        ["time", *force_cols],
        np.column_stack([t, *force_vals]),
        degrees=False,
    )
