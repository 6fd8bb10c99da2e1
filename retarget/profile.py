"""User profiles (TOML): height, mass, sex, measured segments, strength, joint ranges.

[user]
height_m = 1.75          # stature [m]
mass_kg = 70.0           # body mass [kg]
sex = "male"             # "male" or "female": selects de Leva's (1996) table

[segments_m]             # optional measured lengths [m]: shank, thigh, pelvis, chest, head, foot
thigh = 0.43

[strength]               # F_max factors vs. a reference adult of this size (1 = reference);
quadriceps = 0.6         # groups (see MUSCLE_GROUPS) first, then single muscles override them
vasti = 0.5

[joint_range_deg]        # optional [min, max] per joint: ankle, knee, hip, lumbar [deg]
knee = [0.0, 90.0]
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

from muscleplan import sim
from muscleplan.errors import InputError

MUSCLE_GROUPS = {
    "quadriceps": ("vasti", "rectus_femoris"),
    "hip_flexors": ("iliopsoas", "rectus_femoris"),
    "hip_extensors": ("gluteus_maximus", "adductor_magnus", "hamstrings"),
    "knee_flexors": ("hamstrings", "biceps_femoris_short", "gastrocnemius"),
    "plantarflexors": ("soleus", "gastrocnemius"),
    "dorsiflexors": ("tibialis_anterior",),
    "trunk_flexors": ("abdominals",),
    "trunk_extensors": ("back_extensors",),
}
SEGMENTS = ("shank", "thigh", "pelvis", "chest", "head", "foot")
_TABLES = {
    "user": {"height_m", "mass_kg", "sex", "name"},
    "segments_m": set(SEGMENTS),
    "strength": None,
    "joint_range_deg": set(sim.JOINT_NAMES),
}


@dataclasses.dataclass(frozen=True)
class UserProfile:
    height: float
    """[m]"""
    mass: float
    """[kg]"""
    sex: str
    segment_lengths: dict = dataclasses.field(default_factory=dict)
    """Measured lengths [m] by segment name; others come from the anthropometric table."""
    strength: dict = dataclasses.field(default_factory=dict)
    """F_max factor per muscle name, groups already expanded."""
    joint_ranges: dict = dataclasses.field(default_factory=dict)
    """(min, max) [rad] per joint name; others keep the model's ranges."""
    name: str = "user"


def _number(origin, key, value, lo, hi, unit):
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise InputError(f"{origin}: {key} = {value!r}: expected a number [{unit}]")
    if not lo <= value <= hi:
        raise InputError(f"{origin}: {key} = {value!r}: expected {lo} <= {key.split('.')[-1]} <= {hi} {unit}")
    return float(value)


def profile_from_dict(data: dict, *, origin: str = "<profile>", muscles=None) -> UserProfile:
    """Validate a parsed profile; ``muscles`` (names, default: the ``paper`` preset's) checks
    the strength keys."""
    if muscles is None:
        muscles = sim.preset("paper").muscle_names
    for table, value in data.items():
        if table not in _TABLES:
            raise InputError(f"{origin}: unknown table [{table}]; allowed: {', '.join(_TABLES)}")
        if not isinstance(value, dict):
            raise InputError(f"{origin}: [{table}] must be a table")
        allowed = _TABLES[table]
        if allowed is not None:
            unknown = set(value) - allowed
            if unknown:
                raise InputError(
                    f"{origin}: unknown key(s) {', '.join(f'{table}.{k}' for k in sorted(unknown))}; "
                    f"allowed: {', '.join(sorted(allowed))}"
                )
    user = data.get("user")
    if not user:
        raise InputError(f"{origin}: missing [user] table with height_m, mass_kg and sex")
    for key in ("height_m", "mass_kg", "sex"):
        if key not in user:
            raise InputError(f"{origin}: missing user.{key}")
    height = _number(origin, "user.height_m", user["height_m"], 0.5, 2.5, "m")
    mass = _number(origin, "user.mass_kg", user["mass_kg"], 10.0, 300.0, "kg")
    sex = user["sex"]
    if sex not in ("male", "female"):
        raise InputError(f"{origin}: user.sex = {sex!r}: expected 'male' or 'female' (selects de Leva's table)")
    lengths = {}
    for name, value in data.get("segments_m", {}).items():
        lengths[name] = _number(origin, f"segments_m.{name}", value, 0.01, 0.6 * height, "m")
    if sum(lengths.get(n, 0.0) for n in ("shank", "thigh", "pelvis", "chest", "head")) > height:
        raise InputError(f"{origin}: segments_m: the measured segments add up to more than user.height_m = {height}")
    strength: dict[str, float] = {}
    table = data.get("strength", {})
    known = set(muscles)
    for key, value in table.items():
        if key not in MUSCLE_GROUPS and (known is None or key not in known):
            raise InputError(
                f"{origin}: strength.{key}: unknown muscle or group; groups: "
                f"{', '.join(MUSCLE_GROUPS)}; muscles: {', '.join(sorted(known))}"
            )
        _number(origin, f"strength.{key}", value, 0.0, 5.0, "x reference")
    for key, value in table.items():  # groups first, single muscles override them
        if key in MUSCLE_GROUPS:
            for muscle in MUSCLE_GROUPS[key]:
                if muscle in known:
                    strength[muscle] = float(value)
    for key, value in table.items():
        if key not in MUSCLE_GROUPS:
            strength[key] = float(value)
    ranges = {}
    for joint, value in data.get("joint_range_deg", {}).items():
        ok = (
            isinstance(value, list)
            and len(value) == 2
            and all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in value)
        )
        if not ok or not -90 <= value[0] < value[1] <= 180:
            raise InputError(
                f"{origin}: joint_range_deg.{joint} = {value!r}: expected [min, max] degrees with "
                "-90 <= min < max <= 180"
            )
        ranges[joint] = (math.radians(value[0]), math.radians(value[1]))
    return UserProfile(height, mass, sex, lengths, strength, ranges, str(user.get("name", "user")))


def load_profile(path: str | Path, *, muscles=None) -> UserProfile:
    """Read and validate a profile file (format: module docstring)."""
    return profile_from_dict(sim.read_toml(path, "user profile"), origin=str(path), muscles=muscles)


def profile_to_dict(profile: UserProfile) -> dict:
    """The profile as the TOML tables ``profile_from_dict`` reads (strength per muscle)."""
    data = {"user": {"height_m": profile.height, "mass_kg": profile.mass, "sex": profile.sex, "name": profile.name}}
    if profile.segment_lengths:
        data["segments_m"] = dict(profile.segment_lengths)
    if profile.strength:
        data["strength"] = dict(profile.strength)
    if profile.joint_ranges:
        data["joint_range_deg"] = {k: [math.degrees(a), math.degrees(b)] for k, (a, b) in profile.joint_ranges.items()}
    return data
