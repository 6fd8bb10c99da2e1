"""Segment lengths, masses, COM locations and radii of gyration from height, mass and sex.

de Leva P. (1996) Adjustments to Zatsiorsky-Seluyanov's segment inertia parameters.
J Biomech 29(9):1223-1230, Tables 4 (mass %, COM % from the proximal end, sagittal radius
of gyration %) and the mean segment lengths of its reference subjects (stature 1741 mm male,
1735 mm female), expressed here as fractions of stature. Both legs are lumped into one
planar leg (masses doubled), the arms are carried by the chest, and the trunk is split at
the lumbar joint into de Leva's lower trunk (pelvis) and upper + middle trunk (chest).
"""

from __future__ import annotations

import dataclasses

from muscleplan.errors import InputError

# per sex: fraction of body mass, COM from the proximal joint as a fraction of the length,
# sagittal radius of gyration as a fraction of the length, length as a fraction of stature.
# Proximal ends: head from the vertex downwards (we measure it from the chest top upwards),
# thigh from the hip, shank from the knee, foot from the heel, trunk parts from the top.
DE_LEVA = {
    "male": {
        "stature_mm": 1741.0,
        "head": dict(mass=0.0694, com=0.5976, gyration=0.362, length=242.9),
        "upper_trunk": dict(mass=0.1596, com=0.5066, gyration=0.505, length=242.1),
        "middle_trunk": dict(mass=0.1633, com=0.4502, gyration=0.482, length=215.5),
        "lower_trunk": dict(mass=0.1117, com=0.6115, gyration=0.615, length=145.7),
        "arms": dict(mass=2 * (0.0271 + 0.0162 + 0.0061), com=0.5, gyration=0.3, length=0.0),
        "thigh": dict(mass=0.1416, com=0.4095, gyration=0.329, length=422.2),
        "shank": dict(mass=0.0433, com=0.4459, gyration=0.255, length=434.0),
        "foot": dict(mass=0.0137, com=0.4415, gyration=0.257, length=258.1),
    },
    "female": {
        "stature_mm": 1735.0,
        "head": dict(mass=0.0668, com=0.5894, gyration=0.330, length=243.7),
        "upper_trunk": dict(mass=0.1545, com=0.5050, gyration=0.466, length=228.0),
        "middle_trunk": dict(mass=0.1465, com=0.4512, gyration=0.433, length=205.3),
        "lower_trunk": dict(mass=0.1247, com=0.4920, gyration=0.433, length=181.5),
        "arms": dict(mass=2 * (0.0255 + 0.0138 + 0.0056), com=0.5, gyration=0.3, length=0.0),
        "thigh": dict(mass=0.1478, com=0.3612, gyration=0.369, length=368.5),
        "shank": dict(mass=0.0481, com=0.4416, gyration=0.271, length=432.3),
        "foot": dict(mass=0.0129, com=0.4014, gyration=0.299, length=228.3),
    },
}
ANKLE_HEIGHT_FRACTION = 0.039
"""Lateral malleolus height / stature (Drillis & Contini 1966)."""


@dataclasses.dataclass(frozen=True)
class Segment:
    length: float
    """[m]"""
    mass: float
    """[kg] (both sides for the legs)"""
    com_from_distal: float
    """COM distance from the segment's distal joint along its axis [m]."""
    inertia: float
    """Sagittal moment of inertia about the COM [kg·m^2]."""


def body_segments(height: float, mass: float, sex: str) -> dict[str, Segment]:
    """Planar segments shank, thigh, pelvis, chest, head and foot (de Leva 1996).

    COM positions are measured from each segment's distal joint (the one it turns about in
    ``sim``): shank from the ankle, thigh from the knee, pelvis from the hip, chest from the
    lumbar joint, head from the chest's top.
    """
    if sex not in DE_LEVA:
        raise InputError(f"sex = {sex!r}: expected one of {sorted(DE_LEVA)} (selects de Leva's table)")
    table = DE_LEVA[sex]
    scale = height / table["stature_mm"]

    def length(name):
        return table[name]["length"] * scale

    out = {}
    for name, both in (("shank", 2), ("thigh", 2)):
        row, seg_len = table[name], length(name)
        seg_mass = both * row["mass"] * mass
        # de Leva's COM is measured from the proximal end (knee for the shank, hip for the thigh)
        out[name] = Segment(seg_len, seg_mass, (1 - row["com"]) * seg_len, seg_mass * (row["gyration"] * seg_len) ** 2)
    lower = table["lower_trunk"]
    pelvis_len = length("lower_trunk")
    pelvis_mass = lower["mass"] * mass
    out["pelvis"] = Segment(
        pelvis_len, pelvis_mass, (1 - lower["com"]) * pelvis_len, pelvis_mass * (lower["gyration"] * pelvis_len) ** 2
    )
    up, mid, arms = table["upper_trunk"], table["middle_trunk"], table["arms"]
    chest_len = length("upper_trunk") + length("middle_trunk")
    m_up, m_mid, m_arms = up["mass"] * mass, mid["mass"] * mass, arms["mass"] * mass
    # middle trunk sits below the upper trunk; COMs from the lumbar joint (bottom of middle)
    c_mid = (1 - mid["com"]) * length("middle_trunk")
    c_up = length("middle_trunk") + (1 - up["com"]) * length("upper_trunk")
    c_arms = length("middle_trunk") + 0.5 * length("upper_trunk")  # arms hang beside the chest
    chest_mass = m_up + m_mid + m_arms
    chest_com = (m_up * c_up + m_mid * c_mid + m_arms * c_arms) / chest_mass
    chest_inertia = (
        m_up * ((up["gyration"] * length("upper_trunk")) ** 2 + (c_up - chest_com) ** 2)
        + m_mid * ((mid["gyration"] * length("middle_trunk")) ** 2 + (c_mid - chest_com) ** 2)
        + m_arms * (c_arms - chest_com) ** 2
    )
    out["chest"] = Segment(chest_len, chest_mass, chest_com, chest_inertia)
    head = table["head"]
    head_len, head_mass = length("head"), head["mass"] * mass
    out["head"] = Segment(
        head_len, head_mass, (1 - head["com"]) * head_len, head_mass * (head["gyration"] * head_len) ** 2
    )
    foot = table["foot"]
    foot_len, foot_mass = length("foot"), 2 * foot["mass"] * mass
    out["foot"] = Segment(foot_len, foot_mass, foot["com"] * foot_len, foot_mass * (foot["gyration"] * foot_len) ** 2)
    return out


def ankle_height(height: float) -> float:
    return ANKLE_HEIGHT_FRACTION * height
