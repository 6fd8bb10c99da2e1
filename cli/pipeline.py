"""The files passed between stages: kinematics CSV -> targets.json -> plan folder.

``targets.json`` (format ``muscleplan-targets/1``) holds everything the plan stage needs to
rebuild the bodies and the keyframes exactly: the base preset, the expert's and the user's
profiles (or null), the adapted keyframes (degrees, metres), the changes, the expert motion.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

FORMAT = "muscleplan-targets/1"


def change_dicts(changes) -> list[dict]:
    """retarget.Change records as JSON-ready dicts (degrees)."""
    return [
        {
            "keyframe": c.target,
            "joint": c.joint,
            "before_deg": float(np.degrees(c.before)),
            "after_deg": float(np.degrees(c.after)),
            "reason": c.reason,
        }
        for c in changes
    ]


def _model(base_name: str, profile: dict | None):
    from muscleplan import retarget
    from muscleplan import sim

    base = sim.preset(base_name)
    if profile is None:
        return base
    return retarget.build_user_model(retarget.profile_from_dict(profile, muscles=base.muscle_names), base)


def retarget_document(
    kin,
    *,
    source: str,
    user_profile=None,
    user_profile_path=None,
    keyframes="auto",
    energy_ratio=False,
    expert_mass=70.0,
    base_name="paper",
) -> dict:
    """Identify and adapt the keyframes of ``kin`` for the user: the targets.json content."""
    from muscleplan import retarget

    angles_only = set(kin.points) == {"ankle", "knee", "hip", "lumbar"} and Path(source).suffix.lower() in (
        ".mot",
        ".sto",
    )
    expert_profile = (
        None if angles_only else retarget.profile_to_dict(retarget.expert_profile(kin.points, mass=expert_mass))
    )
    expert = _model(base_name, expert_profile)
    user_dict = None if user_profile is None else retarget.profile_to_dict(user_profile)
    user = expert if user_dict is None else _model(base_name, user_dict)
    times = None if keyframes == "auto" else list(keyframes)
    q = np.clip(kin.q, expert.joint_min, expert.joint_max)
    targets = retarget.identify_keyframes(kin.time, q, expert, times=times)
    if len(targets) < 2:
        raise ValueError(f"{source}: only one keyframe identified; give two or more keyframe times")
    adapted = retarget.adapt(targets, user, energy_ratio=energy_ratio, expert=expert)
    return {
        "format": FORMAT,
        "source": source,
        "base_preset": base_name,
        "expert_profile": expert_profile,
        "user_profile": user_dict,
        "user_profile_path": user_profile_path,
        "keyframes": [
            {
                "name": t.name,
                "time_s": t.time,
                "frame": t.frame,
                "angles_deg": np.degrees(t.q).tolist(),
                "velocities_deg_s": np.degrees(t.qd).tolist(),
                "com_m": t.com.tolist(),
            }
            for t in adapted.targets
        ],
        "changes": change_dicts(adapted.changes),
        "expert_motion": {"time_s": kin.time.tolist(), "angles_deg": np.degrees(kin.q).tolist()},
        "capture_notes": list(kin.notes),
        "video": None if kin.video is None else video_block(kin, adapted.targets[0].time),
    }


def video_block(kin, start_time: float) -> dict:
    """What motion.mp4 needs to draw over the input video: the mapping, the expert's points."""
    names = [k for k in ("toe", "heel", "ankle", "knee", "hip", "shoulder", "ear") if k in kin.points]
    return {
        **kin.video,
        "start_time_s": float(start_time),
        "time_s": kin.time.tolist(),
        "points": {k: np.round(kin.points[k], 5).tolist() for k in names},
    }


def read_document(path) -> dict:
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except OSError as exc:
        raise ValueError(f"{path}: cannot read targets file: {exc.strerror}") from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not valid JSON: {exc}") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise ValueError(
            f"{path}: format = {doc.get('format') if isinstance(doc, dict) else None!r}: expected "
            f"{FORMAT!r} (a file written by 'muscleplan retarget')"
        )
    for key in ("base_preset", "keyframes", "expert_motion"):
        if key not in doc:
            raise ValueError(f"{path}: missing field {key!r}")
    if len(doc["keyframes"]) < 2:
        raise ValueError(f"{path}: keyframes: need at least two (a start and a goal)")
    return doc


def user_model(doc: dict):
    return _model(
        doc["base_preset"], doc["user_profile"] if doc.get("user_profile") is not None else doc.get("expert_profile")
    )


def problem_from_document(doc: dict, *, device="cpu", max_seconds=120.0):
    """(problem, expert motion (t, q), changes as dicts) from a targets document."""
    from muscleplan import plan
    from muscleplan.cli import demo

    model = user_model(doc)
    kfs = doc["keyframes"]
    start = plan.standing_start(model, np.radians(kfs[0]["angles_deg"]))
    keyframes = []
    for i, k in enumerate(kfs[1:]):
        last = i == len(kfs) - 2
        keyframes.append(
            plan.Keyframe(
                q=np.radians(k["angles_deg"]),
                qd=np.zeros(4) if last else np.radians(k["velocities_deg_s"]),
                com=np.asarray(k["com_m"]) if k.get("com_m") else None,
                time=k["time_s"],
                name=k["name"],
                velocity_tol=0.1 if last else 0.3,
            )
        )
    problem = demo.planning_problem(model, start, keyframes, device=device, max_seconds=max_seconds)
    motion = doc["expert_motion"]
    expert = (np.asarray(motion["time_s"]), np.radians(np.asarray(motion["angles_deg"])))
    return problem, expert, doc.get("changes", [])


def document_from_problem(problem, expert, changes, *, source, user_profile=None, base_name="paper") -> dict:
    """targets.json for a problem built in code (the demo), so ``report`` can redraw it."""
    from muscleplan import retarget

    start = problem.start
    keyframes = [
        {
            "name": "start",
            "time_s": 0.0,
            "frame": 0,
            "angles_deg": np.degrees(start.q).tolist(),
            "velocities_deg_s": [0.0] * 4,
            "com_m": [],
        }
    ]
    for k in problem.keyframes:
        keyframes.append(
            {
                "name": k.name,
                "time_s": k.time,
                "frame": None,
                "angles_deg": np.degrees(k.q).tolist(),
                "velocities_deg_s": np.degrees(k.qd if k.qd is not None else np.zeros(4)).tolist(),
                "com_m": [] if k.com is None else np.asarray(k.com).tolist(),
            }
        )
    return {
        "format": FORMAT,
        "source": source,
        "base_preset": base_name,
        "expert_profile": None,
        "user_profile": None if user_profile is None else retarget.profile_to_dict(user_profile),
        "user_profile_path": None,
        "keyframes": keyframes,
        "changes": change_dicts(changes),
        "expert_motion": {
            "time_s": np.asarray(expert[0]).tolist(),
            "angles_deg": np.degrees(np.asarray(expert[1])).tolist(),
        },
        "capture_notes": [],
    }
