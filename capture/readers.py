"""Readers for what users have: CSV markers, OpenSim .trc markers, OpenSim .mot/.sto angles.

Marker CSV scheme (one row per frame, comma separated, header row first):

    time,ankle_x,ankle_y,knee_x,knee_y,hip_x,hip_y,shoulder_x,shoulder_y[,toe_x,toe_y,heel_x,heel_y,lumbar_x,lumbar_y]

- ``time`` (or ``time_s``) in seconds, strictly increasing.
- ``<marker>_x``, ``<marker>_y`` and optionally ``<marker>_z``: y is vertical (up); with 3D
  data the horizontal axis of the motion (x or z) is the one the knee travels along most.
- Markers: ankle, knee, hip and shoulder are needed; toe, heel, lumbar (L5/S1 or L3) and
  ear/head are used when present. Synonyms (malleolus, trochanter, acromion, ...) and a side
  prefix or suffix (``r_``, ``left_``, ``_r``, ``_l``) are understood; with both sides the
  side with fewer missing samples is used.
- Units: metres or millimetres, declared (``units=`` or a first line ``# units: mm``) or
  detected from the shank length (over 2 units: millimetres).
- Empty cells or NaN are missing samples.
"""

from __future__ import annotations

import csv
import math
import re
from pathlib import Path

import numpy as np
from muscleplan.errors import InputError

SYNONYMS = {
    "ankle": ("ankle", "malleolus", "lat_malleolus", "lateral_malleolus", "lmal", "ank", "ajc"),
    "knee": ("knee", "lat_knee", "lateral_knee", "kne", "kjc", "femoral_epicondyle"),
    "hip": ("hip", "greater_trochanter", "trochanter", "gtr", "hjc"),
    "shoulder": ("shoulder", "acromion", "sho", "acr"),
    "lumbar": ("lumbar", "l5", "l3", "l5s1", "sacrum"),
    "heel": ("heel", "calcaneus", "hee", "cal", "calc"),
    "toe": ("toe", "big_toe", "bigtoe", "mtp", "toe_tip", "mt5", "mt1"),
    "ear": ("ear", "head", "tragus"),
    "asis": ("asis", "asi", "anterior_superior_iliac_spine"),
    "psis": ("psis", "psi", "posterior_superior_iliac_spine"),
}
REQUIRED = ("ankle", "knee", "hip", "shoulder")
_SIDES = re.compile(r"^(r|l|right|left)[_.\s-]+|[_.\s-]+(r|l|right|left)$")
_CAMEL_SIDE = re.compile(r"^([RL])(?=[A-Z])")
"""OpenPose's and OpenCap's video keypoints: RKnee, LAnkle, RBigToe, RHJC (a capital R or L
before the capitalised name)."""
_STUDY = re.compile(r"[_.]study$", re.IGNORECASE)
"""OpenCap's augmented marker set ends every name in _study (r_knee_study, RHJC_study)."""
UNIT_SCALE = {"m": 1.0, "mm": 1e-3, "cm": 1e-2}


def _canonical(name: str):
    """(landmark, side) for a marker name, or (None, None)."""
    name = _STUDY.sub("", name.strip())
    found = _landmark(name)
    camel = _CAMEL_SIDE.match(name)
    if found[0] is None and camel:  # RKnee, LHJC: the side glued to the name
        found = _landmark(f"{camel.group(1)}_{name[1:]}")
    return found


def _landmark(name: str):
    low = name.lower()
    side = None
    match = _SIDES.search(low)
    if match:
        side = (match.group(1) or match.group(2))[0]
        low = _SIDES.sub("", low)
    low = low.replace(" ", "_").replace("-", "_")
    for landmark, names in SYNONYMS.items():
        if low in names:
            return landmark, side
    return None, None


def _pick_sides(origin, raw: dict) -> tuple[dict, list[str]]:
    """raw: {(landmark, side): (T, 2|3)} -> one side per landmark, fewest missing samples."""
    notes, chosen = [], {}
    landmarks = {k[0] for k in raw}
    for landmark in landmarks:
        options = {side: arr for (lm, side), arr in raw.items() if lm == landmark}
        side = min(options, key=lambda s: (np.isnan(options[s]).any(axis=1).sum(), s != "r", str(s)))
        if len(options) > 1:
            notes.append(f"{landmark}: used side {side!r} of {sorted(map(str, options))}")
        chosen[landmark] = options[side]
    for landmark, arr in chosen.items():
        if np.isnan(arr).all():
            raise InputError(f"{origin}: marker {landmark!r}: every sample is missing (all NaN)")
    missing = [m for m in REQUIRED if m not in chosen]
    if missing:
        raise InputError(
            f"{origin}: missing marker(s) {missing}; found {sorted(chosen)} "
            f"(expected columns like ankle_x, ankle_y; see capture.readers)"
        )
    return chosen, notes


def read_text(path: Path, what: str) -> str:
    """A text file as UTF-8 (a byte-order mark, as Excel writes, is skipped; Windows line
    endings are fine); ``InputError`` naming the file otherwise."""
    if path.is_dir():
        raise InputError(f"{path}: is a folder, not a {what}")
    try:
        return path.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise InputError(f"{path}: no such file") from None
    except UnicodeDecodeError as exc:
        raise InputError(f"{path}: not a UTF-8 text {what} (byte {exc.start}: {exc.reason})") from None
    except OSError as exc:
        raise InputError(f"{path}: cannot read {what}: {exc.strerror}") from None


def finite_number(cell: str, where: str) -> float:
    """A table cell as a finite float; ``InputError`` naming ``where`` (file, row, column) otherwise."""
    try:
        value = float(cell)
    except ValueError:
        raise InputError(f"{where}: {cell!r} is not a number") from None
    if not math.isfinite(value):
        raise InputError(f"{where}: {cell!r} is not a finite number")
    return value


def _check_time(origin, time, column="time"):
    if time.size == 0:
        raise InputError(f"{origin}: no data rows")
    if not np.all(np.isfinite(time)):
        bad = int(np.flatnonzero(~np.isfinite(time))[0])
        raise InputError(f"{origin}: column {column!r} row {bad + 1}: time {time[bad]} is not a number")
    steps = np.diff(time)
    if np.any(steps <= 0):
        bad = int(np.flatnonzero(steps <= 0)[0]) + 1
        raise InputError(
            f"{origin}: column {column!r} is not strictly increasing: row {bad + 1} has "
            f"{time[bad]} after {time[bad - 1]}"
        )


def _units(origin, declared, points2d) -> tuple[float, str]:
    if declared is not None:
        if declared not in UNIT_SCALE:
            raise InputError(f"{origin}: units {declared!r}: expected one of {sorted(UNIT_SCALE)}")
        return UNIT_SCALE[declared], f"units {declared} (declared)"
    shank = np.nanmedian(np.linalg.norm(points2d["knee"] - points2d["ankle"], axis=1))
    if not math.isfinite(shank) or shank <= 0:
        raise InputError(f"{origin}: cannot detect units: ankle and knee never both present")
    if shank > 2.0:
        return 1e-3, f"units mm (detected: median shank length {shank:.0f})"
    return 1.0, f"units m (detected: median shank length {shank:.3f})"


def _to_sagittal(raw3: dict) -> tuple[dict, str]:
    """(T, 3) x, y(up), z -> (T, 2) horizontal-of-motion, y: the horizontal direction along which
    the knee and the hip move most about the ankle (their principal axis in the floor's plane),
    so a subject standing at any angle to the lab's axes is seen from the side. (Picking the
    lab's x or z, whichever the knee moved more along, shrank the motion of a subject turned 35
    deg: the built-in squat's knee came out 8 deg short at its deepest, 9 deg at worst.)"""
    ankle = raw3["ankle"][:, [0, 2]]
    moves = [raw3[k][:, [0, 2]] - ankle for k in ("knee", "hip") if k in raw3]
    rows = np.vstack([m - np.nanmean(m, axis=0) for m in moves])
    rows = rows[np.all(np.isfinite(rows), axis=1)]
    if len(rows) < 2:
        direction = np.array([1.0, 0.0])
    else:
        direction = np.linalg.eigh(rows.T @ rows)[1][:, -1]
    if direction[np.argmax(np.abs(direction))] < 0:  # the lab axis it is nearest to, + (the facing is found later)
        direction = -direction
    out = {k: np.column_stack([v[:, [0, 2]] @ direction, v[:, 1]]) for k, v in raw3.items()}
    angle = math.degrees(math.atan2(direction[1], direction[0]))
    note = f"3D: sagittal plane along the knee and hip's motion about the ankle, {angle:.0f} deg from x toward z"
    return out, note


def read_markers_csv(path: str | Path, *, units: str | None = None):
    """Markers from a CSV file (scheme in the module docstring).

    Returns (time [s] (T,), points {landmark: (T, 2) [m], y up}, notes).
    """
    path = Path(path)
    lines = read_text(path, "marker file").splitlines()
    declared = units
    while lines and lines[0].lstrip().startswith("#"):
        match = re.search(r"units\s*[:=]\s*(\w+)", lines[0])
        if match and declared is None:
            declared = match.group(1).lower()
        lines.pop(0)
    rows = [r for r in csv.reader(lines) if r and any(c.strip() for c in r)]
    if not rows:
        raise InputError(f"{path}: empty marker file (no header row)")
    header = [h.strip() for h in rows[0]]
    seen = set()
    for h in header:
        if h in seen:
            raise InputError(f"{path}: column {h!r} appears twice")
        seen.add(h)
    time_col = next((i for i, h in enumerate(header) if h.lower() in ("time", "time_s", "t")), None)
    if time_col is None:
        raise InputError(f"{path}: no 'time' column; header is {header}")
    if len(rows) < 2:
        raise InputError(f"{path}: no data rows after the header")
    data = np.full((len(rows) - 1, len(header)), np.nan)
    for r, row in enumerate(rows[1:]):
        if len(row) != len(header):
            raise InputError(f"{path}: row {r + 2} has {len(row)} values, the header has {len(header)}")
        for c, cell in enumerate(row):
            cell = cell.strip()
            if cell == "" or cell.lower() == "nan":
                continue
            try:
                data[r, c] = float(cell)
            except ValueError:
                raise InputError(f"{path}: row {r + 2}, column {header[c]!r}: {cell!r} is not a number") from None
            if math.isinf(data[r, c]):
                raise InputError(f"{path}: row {r + 2}, column {header[c]!r}: {cell!r} is not a finite number")
    time = data[:, time_col]
    _check_time(path, time, header[time_col])
    axes: dict = {}
    for c, h in enumerate(header):
        match = re.match(r"^(.*?)[_.\s-]([xyz])$", h, flags=re.IGNORECASE)
        if c == time_col or not match:
            continue
        landmark, side = _canonical(match.group(1))
        if landmark is None:
            continue
        axes.setdefault((landmark, side), {})[match.group(2).lower()] = data[:, c]
    raw = {}
    three_d = any("z" in v for v in axes.values())
    for key, cols in axes.items():
        need = ("x", "y", "z") if three_d else ("x", "y")
        absent = [a for a in need if a not in cols]
        if absent:
            raise InputError(f"{path}: marker {key[0]!r}: missing column(s) for axis {absent}")
        raw[key] = np.column_stack([cols[a] for a in need])
    chosen, notes = _pick_sides(path, raw)
    if three_d:
        chosen, note = _to_sagittal(chosen)
        notes.append(note)
    scale, note = _units(path, declared, chosen)
    notes.append(note)
    return time, {k: v * scale for k, v in chosen.items()}, notes


def read_trc(path: str | Path):
    """Markers from an OpenSim .trc file (units from its header). Returns like read_markers_csv."""
    path = Path(path)
    lines = read_text(path, "TRC file").splitlines()
    if len(lines) < 6 or not lines[0].startswith("PathFileType"):
        raise InputError(f"{path}: not a TRC file (first line must start with 'PathFileType')")
    keys, values = lines[1].split("\t"), lines[2].split("\t")
    header = dict(zip([k.strip() for k in keys], [v.strip() for v in values]))
    unit = header.get("Units", "").lower()
    if unit not in UNIT_SCALE:
        raise InputError(f"{path}: header field Units = {header.get('Units')!r}: expected m, mm or cm")
    names = lines[3].split("\t")
    if len(names) < 3 or names[0].strip().lower() != "frame#" or names[1].strip().lower() != "time":
        raise InputError(f"{path}: line 4 must start with 'Frame#<TAB>Time', got {names[:2]}")
    markers = [n.strip() for n in names[2:] if n.strip()]
    body = [ln.split("\t") for ln in lines[5:] if ln.strip()]
    if not body:
        raise InputError(f"{path}: no data rows")
    ncol = 2 + 3 * len(markers)
    data = np.full((len(body), ncol), np.nan)
    for r, row in enumerate(body):
        for c, cell in enumerate(row[:ncol]):
            cell = cell.strip()
            if cell:
                try:
                    data[r, c] = float(cell)
                except ValueError:
                    raise InputError(f"{path}: data row {r + 1}, column {c + 1}: {cell!r} is not a number") from None
    time = data[:, 1]
    _check_time(path, time, "Time")
    raw = {}
    for m, name in enumerate(markers):
        landmark, side = _canonical(name)
        if landmark is not None:
            raw[(landmark, side)] = data[:, 2 + 3 * m : 5 + 3 * m]
    chosen, notes = _pick_sides(path, raw)
    chosen, note = _to_sagittal(chosen)
    scale = UNIT_SCALE[unit]
    return time, {k: v * scale for k, v in chosen.items()}, [*notes, note, f"units {unit} (TRC header)"]


MOT_NAMES = {  # column -> (joint index, sign to our convention)
    "ankle_dorsiflexion": (0, 1.0),
    "knee_flexion": (1, 1.0),
    "hip_flexion": (2, 1.0),
    "lumbar_flexion": (3, 1.0),
    "ankle_angle_r": (0, 1.0),
    "ankle_angle_l": (0, 1.0),
    "knee_angle_r": (1, 1.0),
    "knee_angle_l": (1, 1.0),
    "hip_flexion_r": (2, 1.0),
    "hip_flexion_l": (2, 1.0),
    "lumbar_extension": (3, -1.0),
}


PELVIS_TILT = "pelvis_tilt"
"""OpenSim's pelvis rotation about the ground's medio-lateral (z, rightward) axis: positive tilts
the pelvis back (right-hand rule: a point above it moves backwards), so with the subject facing
+x the planar chain's pelvis angle (ankle - knee + hip: forward +) is its negative."""
PELVIS_ANGLES = (PELVIS_TILT, "pelvis_list", "pelvis_rotation")
"""The pelvis's ground joint in OpenSim's full-body models (gait2392, Rajagopal, OpenCap's
LaiUhlrich2022): body-fixed turns about z (tilt), x (list), y (rotation: the heading)."""


FLAT_FOOT_GAP_DEG = 10.0
"""[deg] RMS difference between the recorded ankle angle and the pelvis-anchored chain's above which
the capture note says the feet were likely not flat (the two real squat recordings: 5.3 and 3.9 deg; a walking
trial's IK, its feet in swing half the time: 26.9 deg)."""


def _pelvis_forward(tilt, pelvis_list, rotation):
    """The ground x and z components of the pelvis's forward axis R e_x (R = R_z(tilt)
    R_x(list) R_y(rotation), angles [rad])."""
    forward_x = np.cos(tilt) * np.cos(rotation) - np.sin(tilt) * np.sin(pelvis_list) * np.sin(rotation)
    return forward_x, -np.cos(pelvis_list) * np.sin(rotation)


def pelvis_lean(tilt, pelvis_list=0.0, rotation=0.0) -> np.ndarray:
    """The pelvis's forward lean [rad] in the subject's own sagittal plane (its up axis's angle
    from the vertical towards its heading, the horizontal part of its forward axis) from
    OpenSim's pelvis angles [rad]: R = R_z(tilt) R_x(list) R_y(rotation), up = R e_y, forward =
    R e_x. -tilt when the subject faces +x; a subject facing another way leans in list too."""
    t, a, r = np.broadcast_arrays(*(np.asarray(v, dtype=np.float64) for v in (tilt, pelvis_list, rotation)))
    up = np.stack([-np.sin(t) * np.cos(a), np.cos(t) * np.cos(a), np.sin(a)], -1)
    forward_x, forward_z = _pelvis_forward(t, a, r)
    heading = np.hypot(forward_x, forward_z)
    along = (up[..., 0] * forward_x + up[..., 2] * forward_z) / np.maximum(heading, 1e-12)
    return np.arctan2(along, up[..., 1])


FOOT_TRAVEL_M = 0.25
"""[m] How far the feet may move over the floor in a recording before it is not a movement on
planted feet (about a foot's length): the planar chain stands on one fixed foot, so a walk, a
lunge or a jump cannot be planned. OpenCap's IK results (``_mot_feet_travel``): its walking
trial 1.39 m, its five squats 0.056 m."""

PELVIS_TRANSLATIONS = ("pelvis_tx", "pelvis_tz")
"""The pelvis's horizontal translation in OpenSim's ground [m]: x forward and z rightward at
zero rotation."""


HIP_IN_PELVIS = (-0.0563, -0.0785)
"""[m] The hip joint centre in OpenSim's pelvis frame (forward, up): LaiUhlrich2022's (and
Rajagopal2016's) hip_r pelvis_offset, unscaled."""


LEG_SEGMENT_M = 0.45
"""[m] Thigh and shank length for the feet's travel (``_mot_feet_travel``), an adult's: OpenCap's
squats give 0.095 to 0.052 m of travel for 0.38 to 0.50 m, far inside ``FOOT_TRAVEL_M``. Not
from ``pelvis_ty``: OpenCap's ground origin is not on the floor (its squat trial stands with
the pelvis at 1.17 m)."""


def feet_problem(travel: float | None, how: str) -> str | None:
    """Why a recording whose feet moved ``travel`` [m] over the floor (``how``: measured from
    what) cannot be planned, or None (within ``FOOT_TRAVEL_M``, or not known)."""
    if travel is None or not travel > FOOT_TRAVEL_M:
        return None
    return (
        f"the feet move {travel:.2f} m over the floor ({how}): this is not a movement on planted feet "
        "(walking, a lunge, a jump?), and muscleplan plans movements with both feet flat on the floor "
        "(a squat, a sit-to-stand, a lift); record one of those, feet still, or crop the recording to "
        "the part where the feet stay put"
    )


def ankle_problem(points: dict, how: str) -> str | None:
    """``feet_problem`` of points whose ankle (``points["ankle"]``, (T, 2) [m]) is where the
    markers put it: its horizontal range; None without an ankle."""
    return feet_problem(float(np.ptp(points["ankle"][:, 0])) if "ankle" in points else None, how)


def _mot_feet_travel(q, lean, pelvis: dict, translation: dict) -> float | None:
    """How far the ankle moves forward and back over the floor [m] in an IK result with
    ``pelvis_tx`` (and ``pelvis_tz``): the pelvis's horizontal path along its mean heading
    (``pelvis_rotation``), moved to the hip centre (``HIP_IN_PELVIS``, turned with the pelvis's
    ``lean``), less the hip's offset from the ankle in the planar chain ``q`` (ankle = the
    shank's inclination, anchored on the pelvis), thigh and shank each ``LEG_SEGMENT_M``. None
    without ``pelvis_tx``."""
    if "pelvis_tx" not in translation:
        return None
    forward_x, forward_z = _pelvis_forward(*(pelvis.get(n, 0.0) for n in PELVIS_ANGLES))
    each = np.arctan2(forward_z, forward_x)
    heading = math.atan2(float(np.mean(np.sin(each))), float(np.mean(np.cos(each))))  # the mean heading
    tz = translation.get("pelvis_tz", 0.0)
    along = translation["pelvis_tx"] * math.cos(heading) + tz * math.sin(heading)
    along = along + HIP_IN_PELVIS[0] * np.cos(lean) + HIP_IN_PELVIS[1] * np.sin(lean)
    hip = LEG_SEGMENT_M * (np.sin(q[:, 0]) + np.sin(q[:, 0] - q[:, 1]))  # the hip ahead of the ankle
    return float(np.ptp(along - hip))


def read_mot(path: str | Path):
    """Joint angles from an OpenSim .mot/.sto file (degrees or radians as its header says).

    Understands our own columns (ankle_dorsiflexion, knee_flexion, hip_flexion,
    lumbar_flexion) and OpenSim's gait/Rajagopal names (ankle_angle_r, knee_angle_r,
    hip_flexion_r, lumbar_extension). Models whose chain runs from the foot (like Moco's
    squatToStand) store flexion as negative: if the knee and the hip are mostly negative, hip,
    knee and ankle are negated; if only the knee is (gait2392's knee_angle), the knee alone; a
    note says which.

    With ``pelvis_tilt`` (an IK result: OpenCap, gait2392, Rajagopal), the chain is anchored on
    the pelvis, the root of OpenSim's tree and the segment whose orientation is measured
    directly: the ankle becomes the shank's inclination over a flat foot that puts the pelvis at
    its recorded lean (``pelvis_lean``, with ``pelvis_list`` and ``pelvis_rotation`` where
    given: -pelvis_tilt for a subject facing +x; + knee - hip). Summed from the foot instead, the recorded
    ankle_angle (the calcaneus relative to the tibia, with the model's neutral offset of about
    5 deg, about an axis turned out with the foot) and the 3D hip and knee angles leaned the real
    squat's trunk 6.4 deg further forward than the recording's own torso at the deepest pose,
    its COM past the toe. A note gives how far the recorded ankle_angle is from the chain's, and
    with ``pelvis_tx`` how far the feet moved over the floor (``read_mot_travel``).
    Returns (time [s], q [rad] (T, 4), notes).
    """
    return read_mot_travel(path)[:3]


def read_mot_travel(path: str | Path):
    """``read_mot`` and how far the feet moved over the floor [m] (``_mot_feet_travel``; None
    without ``pelvis_tx``): (time, q, notes, travel)."""
    path = Path(path)
    lines = read_text(path, "motion file").splitlines()
    try:
        end = next(i for i, ln in enumerate(lines) if ln.strip().lower() == "endheader")
    except StopIteration:
        raise InputError(f"{path}: no 'endheader' line: not an OpenSim .mot/.sto file") from None
    head = {ln.split("=")[0].strip().lower(): ln.split("=", 1)[1].strip() for ln in lines[:end] if "=" in ln}
    degrees = head.get("indegrees", "").lower()
    if degrees not in ("yes", "no"):
        raise InputError(f"{path}: header inDegrees = {head.get('indegrees')!r}: expected yes or no")
    if end + 1 >= len(lines):
        raise InputError(f"{path}: no column names after endheader")
    columns = lines[end + 1].split()
    if not columns or columns[0].lower() != "time":
        raise InputError(f"{path}: first column must be 'time', got {columns[:1]}")
    rows = [ln.split() for ln in lines[end + 2 :] if ln.strip()]
    if not rows:
        raise InputError(f"{path}: no data rows")
    for r, row in enumerate(rows):
        if len(row) != len(columns):
            raise InputError(f"{path}: data row {r + 1} has {len(row)} values, the header has {len(columns)}")
    data = np.array(
        [
            [finite_number(cell, f"{path}: data row {r + 1}, column {columns[c]!r}") for c, cell in enumerate(row)]
            for r, row in enumerate(rows)
        ]
    )
    time = data[:, 0]
    _check_time(path, time)

    def angle(c, name):
        values = data[:, c]
        if degrees == "no" and np.abs(values).max() > 2 * math.pi:
            raise InputError(
                f"{path}: column {name!r} reaches {np.abs(values).max():.1f}, but the header says "
                "inDegrees=no (radians): these look like degrees. Fix the header to inDegrees=yes"
            )
        if degrees == "yes" and np.abs(values).max() > 360:
            raise InputError(f"{path}: column {name!r} reaches {np.abs(values).max():.1f} deg: beyond a full turn")
        return np.radians(values) if degrees == "yes" else values

    q = np.zeros((len(time), 4))
    found = set()
    pelvis, translation = {}, {}
    for c, name in enumerate(columns[1:], start=1):
        if name in PELVIS_ANGLES:
            pelvis[name] = angle(c, name)
        elif name in PELVIS_TRANSLATIONS:
            translation[name] = data[:, c]
        elif name in MOT_NAMES:
            j, sign = MOT_NAMES[name]
            if j in found:
                continue  # keep the first side given
            q[:, j] = sign * angle(c, name)
            found.add(j)
    notes = [f"angles in {'degrees' if degrees == 'yes' else 'radians'} (header)"]
    for j, joint in ((1, "knee"), (2, "hip")):
        if j not in found:
            raise InputError(
                f"{path}: no {joint} angle column; expected one of {[n for n, (k, _) in MOT_NAMES.items() if k == j]}"
            )
    if np.median(q[:, 1]) < -math.radians(5):
        if np.median(q[:, 2]) < -math.radians(5):
            q[:, :3] *= -1.0
            notes.append(
                "knee and hip mostly negative: model chain runs from the foot (e.g. Moco squatToStand); "
                "hip, knee and ankle negated to flexion-positive"
            )
        else:
            q[:, 1] *= -1.0
            notes.append("knee mostly negative, hip not (gait2392's knee_angle): the knee negated to flexion-positive")
    if PELVIS_TILT in pelvis:
        lean = pelvis_lean(*(pelvis.get(n, 0.0) for n in PELVIS_ANGLES))
        chain = lean + q[:, 1] - q[:, 2]  # the shank's inclination that gives the pelvis its lean
        if 0 in found:
            gap = np.degrees(chain - q[:, 0])
            rms = float(np.sqrt(np.mean(gap**2)))
            notes.append(
                f"ankle from {PELVIS_TILT} (the chain anchored on the pelvis): the recorded ankle angle differs "
                f"by {rms:.1f} deg RMS, {gap[np.argmax(np.abs(gap))]:+.1f} deg at most"
                + (
                    f"; more than {FLAT_FOOT_GAP_DEG:g} deg: the feet were likely not flat on the floor (walking, "
                    "heels raised), which the planar chain cannot show"
                    if rms > FLAT_FOOT_GAP_DEG
                    else ""
                )
            )
        else:
            notes.append(f"ankle from {PELVIS_TILT} (the chain anchored on the pelvis; no ankle column)")
        q[:, 0] = chain
    if 3 not in found:
        notes.append("no lumbar column: lumbar flexion set to 0")
    travel = _mot_feet_travel(q, lean, pelvis, translation) if PELVIS_TILT in pelvis else None
    if travel is not None:
        notes.append(f"the feet move {travel:.3f} m over the floor (pelvis_tx with the legs' angles)")
    return time, q, notes, travel
