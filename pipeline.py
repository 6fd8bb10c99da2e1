"""The stages as library code, and the typed records passed between them.

    capture ─► Kinematics ─► retarget ─► Targets ─► plan ─► PlanRecord ─► report
              (kinematics.csv)         (targets.json)      (the plan folder)

Each record has one writer and one reader of its file form: ``Kinematics.to_csv`` /
``capture.read_kinematics``; ``Targets.write`` / ``Targets.read``; ``PlanRecord.write`` /
``PlanRecord.read``. The command line only parses options and calls these.

``targets.json`` (format ``muscleplan-targets/1``) holds everything the plan stage needs to
rebuild both bodies and the keyframes exactly: the base preset, the expert's and the user's
profiles (or null), the keyframes (degrees, metres; the first is the start), the adaptations
with their reasons, the expert motion and, for a video, how to draw over it.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
from muscleplan import plan, retarget, sim
from muscleplan.errors import InputError
from muscleplan.output import write_json
from muscleplan.plan.planner import touch_down_index
from muscleplan.retarget.adapt import com_lead, over_the_foot, record

TARGETS_FORMAT = "muscleplan-targets/1"
PLAN_FORMAT = "muscleplan-plan/1"

SEAT_FIELDS = ("height_m", "front_x_m", "depth_m", "tissue_m", "stiffness_N_m", "damping_N_s_m", "friction")
"""``sim.Model.seat``'s values by name, as targets.json and plan.json hold them."""

SEATED_CONTROL_STEPS = 10
"""Control interval [steps of 1 ms] of a problem with a seat: its stiff contact moves the load
between seat and feet within a few milliseconds, and 20 ms intervals let the tracking rock it."""

START_VELOCITY_TOL = 0.3
"""Velocity tolerance of an intermediate keyframe [rad/s]: the plan passes through it moving."""
END_VELOCITY_TOL = 0.1
"""Velocity tolerance of the last keyframe [rad/s]: the plan ends at rest."""


@dataclasses.dataclass(frozen=True)
class ExpertMotion:
    """The expert's motion on the expert's body: time [s] (T,), joint angles [rad] (T, 4)."""

    time: np.ndarray
    q: np.ndarray


@dataclasses.dataclass(frozen=True)
class Targets:
    """What retarget hands to plan: both bodies, the keyframes on the user's body (the first is
    the start), the adaptations made, and the expert motion for the report."""

    source: str
    base_preset: str
    expert_profile: dict | None
    """The expert's profile (``retarget.profile_to_dict``), or None: the base preset's body."""
    user_profile: dict | None
    """The user's profile, or None: the user is planned on the expert's body."""
    keyframes: tuple[retarget.Target, ...]
    changes: tuple[retarget.Change, ...]
    expert: ExpertMotion
    user_profile_path: str | None = None
    capture_notes: tuple[str, ...] = ()
    video: dict | None = None
    """For a video input: the mapping onto its pixels and the expert's tracked points."""
    seat: dict | None = None
    """The seat the user rises from (``seat_block``): the seven ``sim.Model.seat`` values by
    name, with where they came from; None: no seat."""

    def expert_model(self) -> sim.Model:
        return _model(self.base_preset, self.expert_profile)

    def user_model(self) -> sim.Model:
        model = _model(self.base_preset, self.user_profile if self.user_profile is not None else self.expert_profile)
        if self.seat is None:
            return model
        return dataclasses.replace(model, seat=np.array([self.seat[k] for k in SEAT_FIELDS], dtype=np.float64))

    def problem(self, model: sim.Model | None = None) -> plan.Problem:
        """The planning task: from the first keyframe at rest through the others."""
        model = self.user_model() if model is None else model
        start = plan.standing_start(model, self.keyframes[0].q)
        goals = tuple(
            keyframe_from_target(t, last=i == len(self.keyframes) - 2) for i, t in enumerate(self.keyframes[1:])
        )
        anchors = [(t.time, t.q) for t in self.keyframes if t.time is not None]
        reference = None
        if len(anchors) == len(self.keyframes):
            reference = expert_reference(self.expert.time, self.expert.q, self.keyframes[0].time, anchors)
            if model.has_seat:
                reference = thighs_held(model, reference, self.keyframes)
            if self.video is not None:  # keypoint jitter: followed smoother than a mocap recording
                reference = dataclasses.replace(reference, smoothing_hz=VIDEO_SMOOTHING_HZ)
        goals = rebalanced_velocity_free(goals, self.changes)
        steps = SEATED_CONTROL_STEPS if model.has_seat else plan.Problem.control_steps
        return plan.Problem(model=model, start=start, keyframes=goals, reference=reference, control_steps=steps)

    # -- file form ---------------------------------------------------------------------------

    def to_dict(self) -> dict:
        return {
            "format": TARGETS_FORMAT,
            "source": self.source,
            "base_preset": self.base_preset,
            "expert_profile": self.expert_profile,
            "user_profile": self.user_profile,
            "user_profile_path": self.user_profile_path,
            "keyframes": [
                {
                    "name": t.name,
                    "time_s": t.time,
                    "frame": t.frame,
                    "angles_deg": np.degrees(t.q).tolist(),
                    "velocities_deg_s": np.degrees(t.qd).tolist(),
                    "velocity_tol_rad_s": t.velocity_tol,
                    "com_m": np.asarray(t.com).tolist(),
                    "seat": t.seat,
                }
                for t in self.keyframes
            ],
            "seat": self.seat,
            "changes": change_dicts(self.changes),
            "expert_motion": {"time_s": self.expert.time.tolist(), "angles_deg": np.degrees(self.expert.q).tolist()},
            "capture_notes": list(self.capture_notes),
            "video": self.video,
        }

    def write(self, path) -> None:
        """targets.json, through a temporary name (see ``output.write_json``)."""
        write_json(Path(path), self.to_dict())

    @classmethod
    def read(cls, path) -> Targets:
        path = Path(path)
        if path.is_dir():
            raise InputError(f"{path}: is a folder; expected a targets.json file written by 'muscleplan retarget'")
        try:
            doc = json.loads(path.read_text(encoding="utf-8-sig"))
        except FileNotFoundError:
            raise InputError(f"{path}: no such file") from None
        except OSError as exc:
            raise InputError(f"{path}: cannot read targets file: {exc.strerror}") from None
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise InputError(f"{path}: not valid JSON: {exc}") from None
        return cls.from_dict(doc, origin=str(path))

    @classmethod
    def from_dict(cls, doc, *, origin: str = "<targets>") -> Targets:
        """Validate a parsed targets document; every problem raises ``InputError`` naming the field."""
        if not isinstance(doc, dict) or doc.get("format") != TARGETS_FORMAT:
            raise InputError(
                f"{origin}: format = {doc.get('format') if isinstance(doc, dict) else None!r}: expected "
                f"{TARGETS_FORMAT!r} (a file written by 'muscleplan retarget')"
            )
        for key in ("base_preset", "keyframes", "expert_motion"):
            if key not in doc:
                raise InputError(f"{origin}: missing field {key!r}")
        base = doc["base_preset"]
        if base not in sim.PRESETS:
            raise InputError(f"{origin}: base_preset = {base!r}: expected one of {', '.join(sim.PRESETS)}")
        profiles = {}
        for key in ("expert_profile", "user_profile"):
            value = doc.get(key)
            if value is not None and not isinstance(value, dict):
                raise InputError(f"{origin}: {key} = {value!r}: expected a profile table or null")
            profiles[key] = value
        frames = doc["keyframes"]
        if not isinstance(frames, list) or len(frames) < 2:
            raise InputError(f"{origin}: keyframes: need a list of at least two (a start and a goal)")
        keyframes = tuple(_target(k, f"{origin}: keyframes[{i}]") for i, k in enumerate(frames))
        times = [k.time for k in keyframes if math.isfinite(k.time)]
        if any(b <= a for a, b in zip(times, times[1:])):
            raise InputError(f"{origin}: keyframes: time_s = {times}: must increase strictly")
        motion = doc["expert_motion"]
        if not isinstance(motion, dict):
            raise InputError(f"{origin}: expert_motion: expected a table with time_s and angles_deg")
        t = _array(motion.get("time_s"), f"{origin}: expert_motion.time_s", ndim=1)
        q = _array(motion.get("angles_deg"), f"{origin}: expert_motion.angles_deg", ndim=2, columns=4)
        if len(t) < 2 or len(q) != len(t):
            raise InputError(
                f"{origin}: expert_motion: {len(t)} times and {len(q)} rows of angles: expected two or more of each"
            )
        if np.any(np.diff(t) <= 0):
            raise InputError(f"{origin}: expert_motion.time_s must increase strictly")
        changes = []
        for i, c in enumerate(doc.get("changes") or []):
            where = f"{origin}: changes[{i}]"
            if not isinstance(c, dict):
                raise InputError(f"{where}: expected a table")
            try:
                changes.append(
                    retarget.Change(
                        str(c["keyframe"]),
                        str(c["joint"]),
                        math.radians(_finite(c["before_deg"], f"{where}.before_deg")),
                        math.radians(_finite(c["after_deg"], f"{where}.after_deg")),
                        str(c["reason"]),
                    )
                )
            except KeyError as exc:
                raise InputError(f"{where}: missing field {exc.args[0]!r}") from None
        targets = cls(
            source=str(doc.get("source", origin)),
            base_preset=base,
            expert_profile=profiles["expert_profile"],
            user_profile=profiles["user_profile"],
            keyframes=keyframes,
            changes=tuple(changes),
            expert=ExpertMotion(t, np.radians(q)),
            user_profile_path=doc.get("user_profile_path"),
            capture_notes=tuple(str(n) for n in doc.get("capture_notes") or ()),
            video=doc.get("video"),
            seat=_seat(doc.get("seat"), f"{origin}: seat"),
        )
        for key in ("expert_profile", "user_profile"):  # the profiles must build a body
            if profiles[key] is not None:
                _model(base, profiles[key], origin=f"{origin}: {key}")
        return targets


def _seat(doc, where) -> dict | None:
    """A targets file's seat block: null, or a table with every ``SEAT_FIELDS`` value."""
    if doc is None:
        return None
    if not isinstance(doc, dict):
        raise InputError(f"{where} = {doc!r}: expected a table or null")
    seat = dict(doc)
    for key in SEAT_FIELDS:
        if key not in doc:
            raise InputError(f"{where}: missing field {key!r}")
        seat[key] = _finite(doc[key], f"{where}.{key}")
        if seat[key] < 0 or (key == "height_m" and not 0.05 < seat[key] < 1.5):
            raise InputError(
                f"{where}.{key} = {seat[key]}: expected "
                + ("a seat height in 0.05..1.5 m" if key == "height_m" else "a value >= 0")
            )
    return seat


def _finite(value, where) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise InputError(f"{where} = {value!r}: expected a finite number")
    return float(value)


def _array(value, where, *, ndim, columns=None) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{where}: expected {'a list' if ndim == 1 else 'rows'} of numbers") from None
    if arr.ndim != ndim or (columns is not None and arr.shape[-1] != columns):
        shape = "(T,)" if ndim == 1 else f"(T, {columns})"
        raise InputError(f"{where}: shape {arr.shape}, expected {shape}")
    if not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))[0].tolist()
        raise InputError(f"{where}[{', '.join(map(str, bad))}] = {arr[tuple(bad)]}: expected a finite number")
    return arr


def _target(doc, where) -> retarget.Target:
    if not isinstance(doc, dict):
        raise InputError(f"{where}: expected a table")
    for key in ("angles_deg", "time_s"):
        if key not in doc:
            raise InputError(f"{where}: missing field {key!r}")
    q = np.radians(_array(doc["angles_deg"], f"{where}.angles_deg", ndim=1))
    if q.shape != (4,):
        raise InputError(f"{where}.angles_deg: {len(q)} values, expected 4 (ankle, knee, hip, lumbar)")
    qd = np.radians(_array(doc.get("velocities_deg_s", [0.0] * 4), f"{where}.velocities_deg_s", ndim=1))
    if qd.shape != (4,):
        raise InputError(f"{where}.velocities_deg_s: {len(qd)} values, expected 4")
    com = doc.get("com_m") or None
    if com is not None:
        com = _array(com, f"{where}.com_m", ndim=2, columns=2)
    frame = doc.get("frame")
    velocity_tol = doc.get("velocity_tol_rad_s")
    if velocity_tol is not None:
        velocity_tol = _finite(velocity_tol, f"{where}.velocity_tol_rad_s")
        if velocity_tol <= 0:
            raise InputError(f"{where}.velocity_tol_rad_s = {velocity_tol}: expected a value > 0")
    # a keyframe built in code (plan.Keyframe(time=None)) has no expert time: null in the file
    time = math.nan if doc["time_s"] is None else _finite(doc["time_s"], f"{where}.time_s")
    seat = doc.get("seat")
    if seat not in (None, "on", "off"):
        raise InputError(f'{where}.seat = {seat!r}: expected "on", "off" or null')
    return retarget.Target(
        str(doc.get("name", "")),
        time,
        None if frame is None else int(frame),
        q,
        qd,
        com,
        velocity_tol,
        seat,
    )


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


def _model(base_name: str, profile: dict | None, *, origin: str = "profile") -> sim.Model:
    base = sim.preset(base_name)
    if profile is None:
        return base
    parsed = retarget.profile_from_dict(profile, muscles=base.muscle_names, origin=origin)
    return retarget.build_user_model(parsed, base)


BODY_NOTE_M = 0.03
"""[m] An angle file planned on a preset's own body (no ``--user``) gets a note when that body puts
a keyframe's COM this much or more further from the ankle than an average adult's would be with
the same angles (``body_note``)."""
AVERAGE_ADULT = {"user": {"height_m": 1.75, "mass_kg": 70.0, "sex": "male", "name": "average adult"}}
"""The body ``body_note`` compares with: de Leva's (1996) proportions under the preset's muscles."""


def body_note(keyframes, model: sim.Model, base_name: str) -> str | None:
    """For joint angles planned on ``model``, a preset's own body: a line saying so when, at a
    keyframe, its whole-body COM lies ``BODY_NOTE_M`` or more from where an average adult's
    (``AVERAGE_ADULT``) would with the same angles, else None. The ``paper`` body (the seed's:
    1.93 m tall, 66 kg, no arms, a 0.85 m trunk) carries a forward-leaning trunk further forward:
    at the bottom of OpenCap's squats (``tests/data/opencap-squats1``, the trunk near horizontal)
    its COM is 13.2 cm in front of the ankle, the adult's 6.9, and OpenSim's under OpenCap's own
    model 6.3 (``tools/opencap_com.py``); the paper body's COM then lies over its knee, the rise
    needs no knee extension moment, and its vasti stay silent (1% of the rise's effort; planned
    for that adult, they peak at 0.26)."""
    adult = _model(base_name, AVERAGE_ADULT, origin="AVERAGE_ADULT")
    q = np.stack([k.q for k in keyframes])
    mine, theirs = sim.whole_body_com(model, q)[:, 0], sim.whole_body_com(adult, q)[:, 0]
    worst = int(np.argmax(np.abs(mine - theirs)))
    if abs(mine[worst] - theirs[worst]) < BODY_NOTE_M:
        return None

    def where(x):
        return f"{100 * abs(x):.1f} cm {'in front of' if x >= 0 else 'behind'} the ankle"

    return (
        f"body: planned on the {model.name!r} preset's own body ({model.total_mass:.0f} kg, no --user): at "
        f"{keyframes[worst].name!r} its COM lies {where(mine[worst])}, an average adult's (de Leva, 1.75 m) "
        f"{where(theirs[worst])} with the same angles, and its muscles carry the motion accordingly; plan for a "
        "body like yours with --user"
    )


def trunk_by_movement(kin, model: sim.Model, seat: str = "auto"):
    """``kin`` (``capture.read_kinematics`` with no ``lumbar_share`` given) with the trunk-thigh
    flexion of markers or video without a lumbar point split by the rhythm of the movement it
    shows, found on ``model``'s body as the keyframes are (``retarget.find_rises``,
    ``find_repetitions``): a rise from a seat, and anything that is neither, keeps Tully et al.'s
    1:3 (measured in sit-to-stand); squats get McKean et al. 2010's lumbar flexion at their
    deepest trunk-thigh flexion (``capture.split_as_squats``). On the OpenCap phone clip 1:3 put
    the hip 12 deg below the mocap's at the squats' bottom, where the lumbar share measured is
    0.19 (the squat rhythm gives 0.15 there). ``seat`` "on" finds rises as ``retarget_kinematics``
    does with it."""
    from muscleplan import capture
    from muscleplan.retarget.keyframes import smoothed_velocity

    if not capture.split_by_default(kin) or len(kin.time) < 2:
        return kin  # a lumbar point measured it, a share was given, or angles were read
    qd = smoothed_velocity(kin.time, kin.q)[0]
    if retarget.find_rises(kin.time, kin.q, model, qd, behind=seat_behind(seat)):
        return kin
    if not retarget.find_repetitions(kin.time, sim.whole_body_com(model, kin.q)[:, 1], qd):
        return kin
    return capture.split_as_squats(kin)


def expert_reference(time, q, start_time: float, anchors) -> plan.Reference:
    """The expert's motion from ``start_time`` to the last anchor, bent to pass through the
    anchors: ``(time [s], q [rad] (4,))`` pairs, the poses the planning body must take then
    (the start and the keyframes as adapted to it). The difference to the expert's pose at each
    anchor is interpolated linearly in time between anchors."""
    time, q = np.asarray(time, float), np.asarray(q, float)
    anchors = sorted(anchors, key=lambda a: a[0])
    end = anchors[-1][0]
    keep = (time >= start_time - 1e-9) & (time <= end + 1e-9)
    t, qq = time[keep], q[keep]
    if len(t) < 2:
        raise InputError(f"expert motion: fewer than 2 samples between {start_time:.3f} s and {end:.3f} s")
    from muscleplan.plan.refine import through_anchors

    return plan.Reference(t, through_anchors(t, qq, anchors))


def rebalanced_velocity_free(goals, changes) -> tuple:
    """``goals`` with every keyframe passed through (all but the last, which is reached at rest)
    that retarget moved for balance (a change whose reason begins with
    ``retarget.adapt.BALANCE_REASON``) judged by its pose and COM alone, its velocity free. The
    recorded velocity belongs to the expert's pose; the motion followed is bent through the moved
    one and balanced again by refinement, and reaches it at a velocity of its own. Judged by the
    recorded one (0.33 rad/s tolerance), a rise from a high seat for a 1.95 m, 90 kg user, its
    seat-off leaned 7.6 deg further at the hip, was passed within 3 deg and 3 cm of the pose but
    0.46 rad/s off at the hip and 0.61 at the lumbar, and every nominal missed it (the same for
    1.75 m / 75 kg and 1.70 m / 100 kg); every case of bench/plan_fidelity.py is the same either
    way."""
    from muscleplan.retarget.adapt import BALANCE_REASON

    moved = {c.target for c in changes if c.reason.startswith(BALANCE_REASON)}
    return tuple(
        dataclasses.replace(g, qd=None) if g.name in moved and i < len(goals) - 1 else g for i, g in enumerate(goals)
    )


def keyframe_from_target(target: retarget.Target, *, last: bool) -> plan.Keyframe:
    """The one Target -> Keyframe policy: the last keyframe is reached at rest; the others are
    passed through with the expert's velocity (``Targets.problem`` frees it where retarget moved
    the pose for balance: ``rebalanced_velocity_free``)."""
    return plan.Keyframe(
        q=target.q,
        qd=np.zeros(4) if last else target.qd,
        com=None if target.com is None or np.size(target.com) == 0 else np.asarray(target.com),
        time=target.time,
        name=target.name,
        velocity_tol=END_VELOCITY_TOL if last else max(START_VELOCITY_TOL, target.velocity_tol or 0.0),
        seat=target.seat,
    )


VIDEO_SMOOTHING_HZ = 2.0
"""[Hz] The refinement follows an expert motion captured from video low-passed here, where it
follows a recording of markers or joint angles at ``plan.Refine.smoothing_hz`` (3.5 Hz). Angles
from a keypoint model carry 2-6 Hz jitter: on the OpenCap phone clip 1.9-2.7 deg RMS above 2 Hz,
where its marker mocap has 0.4-0.5, and low-passed at 2 Hz rather than 3.5 the captured ankle,
knee and trunk-thigh angles come closer to the mocap's (3.53 / 5.15 / 6.53 -> 3.31 / 4.58 / 6.16
deg RMS). Followed at 3.5 Hz the plan of that clip rocked heel to toe at about 2 Hz (56 activation
reversals/s, tibialis anterior bursts to 0.57); at 2 Hz, 28/s, and its effort is 14% lower."""

CLIP_INSIDE_DEG = 0.5
"""[deg] An expert motion that runs past an end of the expert body's range is clipped this far
inside it, not onto it: followed there, the activations' lag carries the joint a little past
where the tracking aimed (the phone video's squat, its ankle at 37.7 deg clipped onto the 35 deg
end: the plan reached 35.04 deg, left the range, and the clip was followed only 1.15x slower).
A motion that stays inside its range, up to its ends, is left as it is."""


def retarget_kinematics(
    kin,
    *,
    source: str,
    user_profile=None,
    user_profile_path=None,
    keyframes="auto",
    energy_ratio=False,
    expert_mass=70.0,
    base_name="paper",
    rep=1,
    seat="auto",
) -> Targets:
    """Stage 2: identify the keyframes of ``kin`` on the expert's body and adapt them to the user.

    ``seat`` "auto": a motion that rises from a seat (``retarget.find_rises``) is planned from a
    seat under the user's seated pose (``seat_block``); "on": the same, with sitting found
    wherever the body holds still with its COM behind the heels (``SEAT_ON_BEHIND``), for a
    recording known to rise from a seat, an error if it has no such rise; "none": never a seat.
    Where "auto" finds no rise but "on" would, the capture notes say so (``seat_note``)."""
    if seat not in ("auto", "on", "none"):
        raise InputError(f"--seat {seat!r}: expected 'auto', 'on' or 'none'")
    angles_only = set(kin.points) == {"ankle", "knee", "hip", "lumbar"} and Path(source).suffix.lower() in (
        ".mot",
        ".sto",
    )
    given = ((kin.video or {}).get("quality") or {}).get("expert_height_m") or {}
    height = given.get("value") if given.get("from") == "given" else None  # --expert-height of a video
    expert_profile = (
        None
        if angles_only
        else retarget.profile_to_dict(retarget.expert_profile(kin.points, mass=expert_mass, height=height))
    )
    expert = _model(base_name, expert_profile)
    user_dict = None if user_profile is None else retarget.profile_to_dict(user_profile)
    user = expert if user_dict is None else _model(base_name, user_dict)
    times = None if keyframes == "auto" else list(keyframes)
    q = kin.q.copy()
    clipped = []
    inside = math.radians(CLIP_INSIDE_DEG)
    for j, name in enumerate(sim.JOINT_NAMES):
        low, high = kin.q[:, j] < expert.joint_min[j], kin.q[:, j] > expert.joint_max[j]
        bottom = expert.joint_min[j] + (inside if low.any() else 0.0)
        top = expert.joint_max[j] - (inside if high.any() else 0.0)
        q[:, j] = np.clip(q[:, j], bottom, top)
        for mask, limit, word in ((low, bottom, "below"), (high, top, "above")):
            if mask.any():
                worst = kin.q[mask, j].min() if word == "below" else kin.q[mask, j].max()
                clipped.append(
                    retarget.Change(
                        "expert motion",
                        name,
                        float(worst),
                        float(limit),
                        f"{int(mask.sum())} frame(s) {word} the expert body's range "
                        f"{math.degrees(expert.joint_min[j]):.0f}..{math.degrees(expert.joint_max[j]):.0f} deg: "
                        f"clipped to {CLIP_INSIDE_DEG:g} deg inside it",
                    )
                )
    found = retarget.identify_keyframes(
        kin.time, q, expert, times=times, rep=rep, seats=seat != "none", seat_behind=seat_behind(seat)
    )
    if seat == "on" and times is None and rep is not None and not any(t.seat for t in found):
        raise InputError(
            f"{source}: --seat on, but the recording never sits still with the thighs within "
            f"{retarget.keyframes.SEATED_THIGH_DEG:g} deg of level and the whole-body COM behind the heels, "
            "then rises: no rise from a seat to plan (--seat auto plans it as what it is)"
        )
    auto_missed = seat == "auto" and times is None and rep is not None and not any(t.seat for t in found)
    seat_line = seat_note(kin.time, q, expert) if auto_missed else None
    distinct = [found[0]]
    for target in found[1:]:  # e.g. a recording that starts at its lowest point
        if target.frame != distinct[-1].frame:
            distinct.append(target)
    if len(distinct) < 2 or distinct[-1].time - distinct[0].time <= 0:
        raise InputError(
            f"{source}: the keyframes {[t.name for t in found]} all fall on frame {found[0].frame}: no movement "
            "to plan (a plan with zero duration); give keyframe times that differ, e.g. --keyframes 0,1.5,3"
        )
    found = distinct
    adapted = retarget.adapt(
        found, user, energy_ratio=energy_ratio, expert=expert, motion=(kin.time, q), com_hz=plan.refine.BALANCE_COM_HZ
    )
    keyframes, changes, seat_doc = list(adapted.targets), list(clipped) + list(adapted.changes), None
    seated = [i for i, t in enumerate(keyframes) if t.seat == "on"]
    if seated:
        first = keyframes[seated[0]]
        seat_doc, keyframes[seated[0]], settled = seat_block(user, first)
        changes += settled
        for i in seated[1:]:
            keyframes[i], settled = seated_again(user, first, keyframes[seated[0]], keyframes[i], seat_doc["sink_m"])
            changes += settled
            keyframes[i], landed = seated_where_it_landed(user, kin.time, q, keyframes[i - 1], keyframes[i])
            changes += landed
        settling = keyframes[seated[0]].q - first.q
        for i in seated:  # the pose that leaves the seat: where, and as deep as, the thighs sat
            if i + 1 < len(keyframes) and keyframes[i + 1].seat == "off":
                keyframes[i + 1], kept = seat_off_settled(user, settling, keyframes[i + 1])
                changes += kept
                keyframes[i + 1], kept = seat_off_in_place(user, keyframes[i], keyframes[i + 1])
                changes += kept
    notes = tuple(kin.notes) + (() if seat_line is None else (seat_line,))
    # no body given: the preset's own, the seed's for paper (moco-squat's is OpenSim's human model)
    if angles_only and user_dict is None and base_name == "paper":
        line = body_note(keyframes, user, base_name)
        notes += () if line is None else (line,)
    return Targets(
        source=source,
        base_preset=base_name,
        expert_profile=expert_profile,
        user_profile=user_dict,
        user_profile_path=user_profile_path,
        keyframes=tuple(keyframes),
        changes=tuple(changes),
        expert=ExpertMotion(kin.time, kin.q),
        capture_notes=notes,
        video=None if kin.video is None else video_block(kin, adapted.targets[0].time),
        seat=seat_doc,
    )


SEAT_ON_BEHIND = 0.0
"""[m] With ``--seat on``, how far behind the heel a seated COM must lie (``retarget.find_rises``'s
``behind``; "auto" asks for ``retarget.keyframes.SEATED_BEHIND``, since a body estimated from
markers can put a squat's slow bottom behind the heel)."""


def seat_behind(seat: str) -> float:
    """How far behind the heel [m] a seated COM must lie under ``--seat`` ``seat``
    (``retarget.find_rises``'s ``behind``)."""
    return SEAT_ON_BEHIND if seat == "on" else retarget.keyframes.SEATED_BEHIND


def seat_note(time, q, model: sim.Model) -> str | None:
    """For a motion (time [s], q [rad] (T, 4)) in which ``--seat auto`` found no rise from a seat
    on ``model``: a capture note if ``--seat on`` would find one (the body holds still with the
    COM behind the heels by less than ``SEATED_BEHIND``: sitting on a low seat leaning forward, or
    a squat held on a body estimated a little off), since the recording is then planned as a
    movement on the feet, a pose off balance there rebalanced. None otherwise."""
    from muscleplan.retarget import keyframes

    rises = keyframes.find_rises(time, q, model, behind=SEAT_ON_BEHIND)
    if not rises:
        return None
    sit = rises[0][0]
    back = 100 * (model.heel_x - sim.whole_body_com(model, np.asarray(q)[sit : sit + 1])[0, 0])
    return (
        f"seat: at {time[sit]:.2f} s the body holds still with its COM {back:.1f} cm behind the heels and then rises; "
        f"--seat auto takes that for sitting from {100 * keyframes.SEATED_BEHIND:g} cm on, so it is planned on the "
        "feet (a pose off balance there rebalanced); if it rises from a seat, plan it with --seat on"
    )


def seat_block(model: sim.Model, target: retarget.Target):
    """The seat for ``model`` sitting as ``target`` (``sim.settle_on_seat``): its targets.json
    block, the target in the pose the body rests in on it, and the changes that made."""
    chair, pose = sim.settle_on_seat(model, target.q)
    where = (
        "under the user's buttocks, the thighs out over its front edge (they slope down to the knee),"
        if sim.perched(chair, pose)
        else "under the user's thighs"
    )
    doc = {
        **{k: float(v) for k, v in zip(SEAT_FIELDS, chair.seat, strict=True)},
        "sink_m": float(sim.seat_sink(chair, pose)),
        "source": f"{where} in the pose of keyframe {target.name!r} "
        f"(the expert's at {target.time:.2f} s), settled under the body's weight",
    }
    settled, changes = _settled(model, target, pose, doc["sink_m"])
    return doc, settled, changes


def _settled(model: sim.Model, target: retarget.Target, pose, sink: float, again: str = ""):
    """``target`` in the seated ``pose``, and the changes that made (``seat_block``)."""
    changes = [
        retarget.Change(
            target.name,
            name,
            float(target.q[j]),
            float(pose[j]),
            f"seated{again}: the thighs settle onto the seat ({1000 * sink:.1f} mm into it), the trunk keeps its lean",
        )
        for j, name in enumerate(sim.JOINT_NAMES)
        if abs(pose[j] - target.q[j]) > 1e-6
    ]
    return _posed(model, target, pose), changes


def seated_again(
    model: sim.Model, first: retarget.Target, settled: retarget.Target, target: retarget.Target, sink: float
):
    """A later seated keyframe ``target`` on the seat that ``seat_block`` put under the first one
    (``first`` as recorded, ``settled`` as it rests): the same settling change of the thighs, so
    that its pose is where a body sitting down on that seat comes to rest (the recorded one is
    the thighs just touching it: tracked, a body sitting down sank 1.1 cm deeper, and that seated
    keyframe was never reached)."""
    pose = np.clip(target.q + (settled.q - first.q), model.joint_min, model.joint_max)
    return _settled(model, target, pose, sink, " again, as on the first sitting")


def seat_off_settled(model: sim.Model, settling, target: retarget.Target):
    """The seat-off keyframe ``target`` with the seated keyframes' ``settling`` change (the
    first sitting's pose as it rests on the seat minus as recorded, ``seat_block``): the thighs
    tilted as they sat. Seat-off is the frame whose hip is ``retarget.SEAT_OFF_RISE`` above its
    seated height, so the recorded seat-off pose lies that far above the recorded seated one;
    with the same settling, its thighs lie that far above the settled ones (about where they
    touch the unloaded seat), and the motion between keeps the settling. Without it, the bend from
    the settled start to the recorded seat-off pose lifted the hip by the settling (16 mm on
    the built-in rise) while the trunk leaned over still legs, and the plan left the seat 0.22 s
    before the expert (0.36 s against 0.58 s). Returns the target and the changes."""
    pose = np.clip(target.q + settling, model.joint_min, model.joint_max)
    changes = []
    record(changes, target.name, target.q, pose, "seat-off as seated: the thighs keep the tilt they settled into")
    return _posed(model, target, pose), changes


SEAT_SLIP_M = 0.005
"""A seat-off pose whose hip lies more than this [m] forward or back of where it sat is moved
back over the seat (``seat_off_in_place``)."""


def seat_off_in_place(model: sim.Model, seated: retarget.Target, target: retarget.Target):
    """The seat-off keyframe ``target`` with its hip over the spot where it sat (``seated``, as
    it rests on the seat): the seat's static friction holds the thighs until they leave it, so a
    recording whose hip moved over the seat meanwhile (markers on the skin, a body of other
    proportions, a scoot) asks for a slide the body would need its feet to push for (friction
    of 2-4 against the floor, where a shoe gives about 0.8). The ankle and knee move the hip
    back (``_hip_to``), then the trunk leans to keep the COM over the foot
    (``retarget.adapt.over_the_foot``). Returns the target and the changes (none when its hip
    is within ``SEAT_SLIP_M`` of the spot)."""
    spot = sim.kinematics(model, seated.q[None]).joint_pos[0, 2, 0]
    q, moved = _hip_to(model, target.q, spot, keep_height=True)
    if abs(moved) <= SEAT_SLIP_M:
        return target, []
    words = (
        f"seat-off over the seat: the thighs do not slide (the recording's hip moved {1000 * moved:+.0f} mm "
        "while seated)"
    )
    changes = []
    record(changes, target.name, target.q, q, words)
    lead = com_lead(model, q, target.qd)
    q, leaned = over_the_foot(model, target.name, q, lead, np.ones(4, bool), seat_off=True)
    return _posed(model, target, q), changes + leaned


def seated_where_it_landed(model: sim.Model, time, q, before: retarget.Target, target: retarget.Target):
    """A seated keyframe ``target`` after a sit-down (from ``before``) with its hip where the
    recording's thighs touched the seat (``plan.planner.touch_down_index``): the seat's static
    friction holds them from there, so the slide back over the seat that a recording may show after touching down
    is not made (tracked, the body sat 2.7 cm further forward than that pose and lost its
    balance rising from it). Returns the target and the changes."""
    time, q = np.asarray(time, float), np.asarray(q, float)
    span = (time >= before.time - 1e-9) & (time <= target.time + 1e-9)
    if span.sum() < 2:
        return target, []
    hips = sim.kinematics(model, q[span]).joint_pos[:, 2]
    landed = touch_down_index(hips[:, 1])
    spot = hips[landed, 0]
    moved_q, moved = _hip_to(model, target.q, spot, keep_height=True)
    if abs(moved) <= SEAT_SLIP_M:
        return target, []
    words = (
        "seated where it sat down: the thighs do not slide over the seat (the recording's hip moved "
        f"{-1000 * moved:+.0f} mm after touching it)"
    )
    changes = []
    record(changes, target.name, target.q, moved_q, words)
    return _posed(model, target, moved_q), changes


def _posed(model: sim.Model, target: retarget.Target, q) -> retarget.Target:
    """``target`` in pose q, its segment COMs recomputed on ``model``."""
    return dataclasses.replace(target, q=q, com=sim.kinematics(model, np.asarray(q)[None]).body_pos[0])


def thighs_held(model: sim.Model, reference: plan.Reference, keyframes) -> plan.Reference:
    """The expert's motion with the thighs held where they sit from each sitting (the start,
    or the touch-down of a sit-down: ``plan.planner.touch_down_index``) to the seat-off that
    follows: each pose there with its hip at the spot (``_hip_to``, keeping its height), as the
    seat's static friction holds them. The seated and seat-off keyframes were moved so
    (``seated_where_it_landed``, ``seat_off_in_place``), so the motion stays continuous."""
    time, q = reference.time, reference.q.copy()
    for k, target in enumerate(keyframes):
        if target.seat != "off" or k == 0 or keyframes[k - 1].seat != "on":
            continue
        seated = keyframes[k - 1]
        begin = time[0] if k - 1 == 0 else None
        if begin is None:  # after a sit-down: from where it touched the seat
            span = (time >= keyframes[k - 2].time - 1e-9) & (time <= seated.time + 1e-9)
            if span.sum() < 2:
                continue
            hips = sim.kinematics(model, q[span]).joint_pos[:, 2, 1]
            begin = time[span][touch_down_index(hips)]
        inside = (time >= begin - 1e-9) & (time <= target.time + 1e-9)
        first = int(np.flatnonzero(inside)[0])
        spot = sim.kinematics(model, q[first][None]).joint_pos[0, 2, 0]
        for i in np.flatnonzero(inside):
            q[i] = _hip_to(model, q[i], spot, keep_height=True)[0]
    return plan.Reference(time, q)


def _hip_to(model: sim.Model, q, x: float, *, keep_height: bool = False):
    """Pose q with its ankle and knee changed so that the hip centre lies at x [m] (Newton's
    method; nearly linear over a few degrees), within the joint ranges: the least change, or
    with ``keep_height`` along the direction that keeps the hip's height (a seated pose keeps its
    sink into the seat). Returns the pose and how far the hip was from x [m] (positive: ahead)."""
    q = np.asarray(q, float).copy()
    start = None
    for _ in range(8):
        kin = sim.kinematics(model, q[None])
        off = kin.joint_pos[0, 2, 0] - x
        start = off if start is None else start
        if abs(off) <= 1e-4:
            break
        jac = kin.joint_jacobian[0, 2]  # (2, 4): d hip / d q
        slide = np.array([jac[1, 1], -jac[1, 0], 0.0, 0.0] if keep_height else [*jac[0, :2], 0.0, 0.0])
        q -= slide * (off / (jac[0] @ slide))
    return np.clip(q, model.joint_min, model.joint_max), float(start)


def video_block(kin, start_time: float) -> dict:
    """What motion.mp4 needs to draw over the input video: the mapping, the expert's points."""
    names = [k for k in ("toe", "heel", "ankle", "knee", "hip", "shoulder", "ear") if k in kin.points]
    return {
        **kin.video,
        "start_time_s": float(start_time),
        "time_s": kin.time.tolist(),
        "points": {k: np.round(kin.points[k], 5).tolist() for k in names},
    }


def targets_from_problem(
    problem: plan.Problem, expert: ExpertMotion, changes, *, source: str, user_profile=None, base_name="paper"
) -> Targets:
    """Targets for a problem built in code (the demo), so that ``report`` can redraw its folder."""
    start = retarget.Target("start", 0.0, 0, problem.start.q.copy(), np.zeros(4), None)
    goals = tuple(
        retarget.Target(
            k.name,
            k.time if k.time is not None else math.nan,
            None,
            k.q,
            np.zeros(4) if k.qd is None else k.qd,
            None if k.com is None else np.asarray(k.com),
        )
        for k in problem.keyframes
    )
    return Targets(
        source=source,
        base_preset=base_name,
        expert_profile=None,
        user_profile=None if user_profile is None else retarget.profile_to_dict(user_profile),
        keyframes=(start, *goals),
        changes=tuple(changes),
        expert=expert,
    )


# -- the plan folder --------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class PlanRecord:
    """What the plan stage hands to the report stage, and what a plan folder holds: the plan,
    its task and search settings, the targets it came from and the run's inputs."""

    result: plan.Plan
    problem: plan.Problem
    search: plan.Search | None
    """The settings it was planned with (None when read back from a folder)."""
    targets: Targets
    inputs: dict

    def write(self, folder: Path) -> dict:
        """Every file of the plan folder into ``folder`` (existing, empty); returns plan.json's content."""
        from muscleplan import pages, report

        folder = Path(folder)
        summary = report.plan_summary(self)
        write_json(folder / "plan.json", summary, atomic=False)
        self.targets.write(folder / "targets.json")
        report.write_tables(folder, self.result)
        report.write_figures(folder, self)
        report.write_motion(folder / "motion.mp4", self)
        report.write_opensim(folder, self)
        pages.write_report_html(folder)
        return summary

    @classmethod
    def read(cls, folder: Path) -> PlanRecord:
        """A plan folder back into its record: the tables, plan.json and targets.json."""
        from muscleplan import report

        folder = Path(folder)
        if not folder.is_dir():
            raise InputError(
                f"{folder}: not a folder; expected a plan folder written by 'muscleplan plan', 'run' or 'demo'"
            )
        summary = read_plan_json(folder / "plan.json")
        targets = Targets.read(folder / "targets.json")
        problem = targets.problem()
        result = report.read_tables(folder, summary, problem)
        return cls(result, problem, None, targets, summary.get("inputs", {}))


def read_plan_json(path: Path) -> dict:
    """plan.json, checked to be one that muscleplan wrote."""
    try:
        summary = json.loads(Path(path).read_text(encoding="utf-8-sig"))
    except FileNotFoundError:
        raise InputError(
            f"{path}: no such file (not a plan folder written by 'muscleplan plan', 'run' or 'demo')"
        ) from None
    except (OSError, json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: cannot read plan summary: {exc}") from None
    if not isinstance(summary, dict) or summary.get("format") != PLAN_FORMAT:
        raise InputError(
            f"{path}: format = {summary.get('format') if isinstance(summary, dict) else None!r}: "
            f"expected {PLAN_FORMAT!r} (written by muscleplan 0.2 or later)"
        )
    return summary
