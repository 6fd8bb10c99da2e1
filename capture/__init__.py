"""capture: the expert's kinematics from what a user has (video, markers or joint angles).

Public face: ``read_kinematics(path)`` dispatches on the file type; ``read_video`` (pose
estimation with BlazePose on onnxruntime), ``read_markers_csv``, ``read_trc``, ``read_mot``
are the readers; ``kinematics_from_points`` turns points into angles and COMs;
``fetch_pose_models`` prepares the pose model once (``muscleplan models fetch``).
"""

import dataclasses
from pathlib import Path

import numpy as np
from muscleplan.capture.kinematics import (
    LUMBAR_SHARE,
    facing_sign,
    fill_gaps,
    kinematics_from_angles,
    kinematics_from_points,
    lowpass,
    split_as_squats,
    split_by_default,
)
from muscleplan.capture.models import fetch_pose_models
from muscleplan.capture.readers import (
    ankle_problem,
    feet_problem,
    read_markers_csv,
    read_mot,
    read_mot_travel,
    read_trc,
)
from muscleplan.capture.types import JOINT_COLUMNS, Kinematics, video_sidecar
from muscleplan.capture.video import kinematics_from_keypoints, read_video
from muscleplan.errors import InputError

VIDEO_SUFFIXES = (".mp4", ".mov", ".avi", ".mkv", ".webm")


def read_kinematics(
    path, *, units=None, cutoff_hz=6.0, model=None, height_m=None, metres_per_pixel=None, side="auto",
    video_angles="auto", lumbar_share=None, balance_lean=True, progress=None, log=None,
) -> Kinematics:  # fmt: skip
    """Kinematics from a video, a .csv / .trc marker file or a .mot / .sto joint-angle file.

    ``model`` (a ``sim.Model``, default the ``paper`` preset) places the points of angle files.
    Video only: ``height_m`` (the subject's height, for the scale) or ``metres_per_pixel``,
    ``side`` (auto, left, right), ``video_angles`` (auto, 2d, 3d: see ``kinematics_from_keypoints``),
    ``balance_lean`` (the balance prior, ``kinematics_from_keypoints``'s ``balance``),
    ``progress(done, total)`` per frame, ``log`` for set-up steps. Markers and video without a
    lumbar point: ``lumbar_share`` of the trunk-thigh flexion is lumbar (``kinematics_from_points``;
    None: ``LUMBAR_SHARE``, which ``pipeline.trunk_by_movement`` may change by the movement found).
    """
    share = LUMBAR_SHARE if lumbar_share is None else lumbar_share
    path = Path(path)
    suffix = path.suffix.lower()
    if not path.exists():
        raise InputError(f"{path}: no such file")
    if path.is_dir():
        raise InputError(f"{path}: is a folder, not a recording (video, .csv, .trc, .mot or .sto)")
    if suffix in VIDEO_SUFFIXES:
        from muscleplan.capture.video import read_video

        kin, _, _ = read_video(
            path, height_m=height_m, metres_per_pixel=metres_per_pixel, side=side, cutoff_hz=cutoff_hz,
            method=video_angles, lumbar_share=share, balance=balance_lean, progress=progress, log=log,
        )  # fmt: skip
        return kin
    if suffix == ".csv" and _is_kinematics_csv(path):
        return read_kinematics_csv(path)
    if suffix == ".csv":
        time, points, notes = read_markers_csv(path, units=units)
    elif suffix == ".trc":
        time, points, notes = read_trc(path)
    elif suffix in (".mot", ".sto"):
        from muscleplan import sim

        time, q, notes, travel = read_mot_travel(path)
        kin = kinematics_from_angles(time, q, model or sim.preset("paper"), source=str(path), notes=notes)
        return dataclasses.replace(kin, problem=feet_problem(travel, "pelvis_tx with the legs' angles"))
    else:
        raise InputError(f"{path}: unknown input type {suffix!r}; expected .csv, .trc, .mot or .sto")
    kin = kinematics_from_points(time, points, cutoff_hz=cutoff_hz, source=str(path), notes=notes, lumbar_share=share)
    return dataclasses.replace(kin, problem=ankle_problem(kin.points, "the ankle marker"))  # points stay put


def _is_kinematics_csv(path: Path) -> bool:
    with open(path) as handle:
        return "knee_flexion_deg" in handle.readline()


def read_kinematics_csv(path) -> Kinematics:
    """A file written by ``Kinematics.to_csv`` (``muscleplan capture``), as it was; feet that
    moved over the floor (``Kinematics.problem``) are found again from its ankle points, unless it
    came from a video (its sidecar)."""
    import pandas as pd

    frame = pd.read_csv(path)
    missing = [c for c in ("time_s", *[f"{j}_deg" for j in JOINT_COLUMNS], "confidence") if c not in frame]
    if missing:
        raise InputError(f"{path}: kinematics file lacks column(s) {missing}")
    time = frame["time_s"].to_numpy(float)
    q = np.radians(frame[[f"{j}_deg" for j in JOINT_COLUMNS]].to_numpy(float))
    points, coms = {}, {}
    for column in frame.columns:
        if column.endswith("_x_m") and column != "body_com_x_m":
            name = column[:-4]
            target = coms if name.endswith("_com") else points
            target[name[:-4] if name.endswith("_com") else name] = frame[[column, name + "_y_m"]].to_numpy(float)
    body = frame[["body_com_x_m", "body_com_y_m"]].to_numpy(float)
    video = None
    sidecar = video_sidecar(path)
    if sidecar.exists():
        import json

        try:
            video = json.loads(sidecar.read_text())
        except json.JSONDecodeError as exc:
            raise InputError(f"{sidecar}: not valid JSON: {exc}") from None
    # the feet's travel again where the points are where markers were (an angle file's chain
    # stands on its ankle, so its travel is not in the file; a video's camera may move)
    problem = None if video is not None else ankle_problem(points, "the ankle's path in the kinematics file")
    return Kinematics(
        time, q, points, coms, body, frame["confidence"].to_numpy(float), str(path), (f"read back from {path}",),
        video=video, problem=problem,
    )  # fmt: skip


__all__ = [
    "LUMBAR_SHARE",
    "read_kinematics_csv",
    "JOINT_COLUMNS",
    "VIDEO_SUFFIXES",
    "Kinematics",
    "facing_sign",
    "fetch_pose_models",
    "fill_gaps",
    "kinematics_from_keypoints",
    "kinematics_from_angles",
    "kinematics_from_points",
    "lowpass",
    "split_as_squats",
    "split_by_default",
    "read_kinematics",
    "read_markers_csv",
    "read_mot",
    "read_mot_travel",
    "read_trc",
    "read_video",
    "video_sidecar",
]
