"""Write the muscles of ``sim/presets/moco-squat`` from Moco's own data (dev tool; no OpenSim).

    python tools/moco_preset.py --shared ../shared

Reads ``reference/moco/squatToStand_FunctionBasedPathSet.xml`` (the polynomial paths Moco's
muscle-driven squat-to-stand used, fitted by OpenSim's PolynomialPathFitter with
``reference/moco/path_fit.py``) and ``squat_model_params.json`` (F_max, fibre, tendon and
pennation numbers of ``squatToStand_3dof9musc.osim``), and rewrites everything from
``[muscle_defaults]`` on in ``sim/presets/moco_squat.toml``: DeGroote-Fregly muscles with the
options of Moco's example (F_max x2, active force-length width x1.5, rigid tendon, no passive
fibre force), each with its [muscle.path]. The path coefficients are converted from OpenSim's
coordinates (negative = flexion / dorsiflexion in this model) to ours.
"""

from __future__ import annotations

import argparse
import json
import xml.etree.ElementTree as ET
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

OURS = {  # our name: (OpenSim muscle, origin segment, insertion segment, note)
    "iliopsoas": ("psoas_r", "pelvis", "thigh", "psoas_r (iliacus path points)"),
    "gluteus_maximus": ("glut_max2_r", "pelvis", "thigh", "glut_max2_r (beyond the paper: drives rising from a squat)"),
    "rectus_femoris": ("rect_fem_r", "pelvis", "shank", "rect_fem_r"),
    "hamstrings": ("semimem_r", "pelvis", "shank", "semimem_r (stands in for the group)"),
    "biceps_femoris_short": ("bifemsh_r", "thigh", "shank", "bifemsh_r"),
    "vasti": ("vas_int_r", "thigh", "shank", "vas_int_r (one lumped vastus)"),
    "gastrocnemius": ("med_gas_r", "thigh", "foot", "med_gas_r (medial head stands in for both)"),
    "soleus": ("soleus_r", "shank", "foot", "soleus_r"),
    "tibialis_anterior": ("tib_ant_r", "shank", "foot", "tib_ant_r"),
}
JOINTS = {"ankle_angle_r": "ankle", "knee_angle_r": "knee", "hip_flexion_r": "hip"}
SIGN = -1.0  # OpenSim angle = -our angle for the hip, knee and ankle of this model

DEFAULTS = """[muscle_defaults]
fl_width_scale = 1.5                    # Moco's example widens the active force-length curve x1.5
fiber_damping = 0.01                    # DeGrooteFregly2016Muscle fiber_damping after Moco's processing
v_vm_per_l_opt = 10.0                   # model's max_contraction_velocity [l_opt/s]
pe_shape = 4.0                          # unused: passive_fibres = false (as in Moco's example)
pe_strain = 0.6
# Hill-Stroeve constants, unused by DeGroote-Fregly muscles (the file format asks for them)
fl_width_per_l_opt = 0.75
v_sh = 0.25
v_shl = 0.3
v_ml = 1.4
v_er = 0.5
source = "DeGrooteFregly2016Muscle as processed by Moco's squat-to-stand example (reference/moco/moco_squat.py)"

# Muscles: F_max x2 as in Moco's examples; l_opt, l_tendon, pennation from the model; paths are
# Moco's fitted polynomials (squatToStand_FunctionBasedPathSet.xml), in our angles (flexion +).
"""


def paths(xml: Path) -> dict:
    out = {}
    for node in ET.parse(xml).getroot().iter("FunctionBasedPath"):
        name = node.get("name").split("/")[-1]
        coords = [c.split("/")[-1] for c in node.findtext("coordinate_paths").split()]
        poly = node.find("length_function/MultivariatePolynomialFunction")
        order = int(poly.findtext("order"))
        dimension = int(poly.findtext("dimension"))
        coefficients = [float(c) for c in poly.findtext("coefficients").split()]
        out[name] = (coords, order, dimension, coefficients)
    return out


def convert(coefficients, order, dimension):
    """c x0^p0 x1^p1 with x = SIGN q: multiply by SIGN^(p0 + p1)."""
    from muscleplan.sim import paths as sim_paths

    terms = sim_paths.monomials(order, dimension)
    return [c * SIGN ** (p0 + p1) for c, (p0, p1) in zip(coefficients, terms)]


def path_table(joints, order: int, coefficients, source: str) -> str:
    """A [muscle.path] table: joint names, order, coefficients four to a line, source."""
    names = ", ".join(f'"{j}"' for j in joints)
    numbers = ",\n    ".join(
        ", ".join(f"{c:.17g}" for c in coefficients[i : i + 4]) for i in range(0, len(coefficients), 4)
    )
    return f"""[muscle.path]
joints = [{names}]
order = {order}
coefficients = [
    {numbers},
]
source = "{source}"
"""


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--shared", type=Path, default=ROOT.parent / "shared")
    args = parser.parse_args()
    moco = args.shared / "reference" / "moco"
    fitted = paths(moco / "squatToStand_FunctionBasedPathSet.xml")
    params = json.loads((moco / "squat_model_params.json").read_text())["muscles"]
    blocks = [DEFAULTS]
    for ours, (name, origin, insertion, note) in OURS.items():
        m = params[name]
        coords, order, dimension, coefficients = fitted[name]
        converted = convert(coefficients, order, dimension)
        path = path_table(
            [JOINTS[c] for c in coords],
            order,
            converted,
            f"squatToStand_FunctionBasedPathSet.xml ({name}): OpenSim PolynomialPathFitter, as Moco's example used",
        )
        blocks.append(
            f"""[[muscle]]
name = "{ours}"
origin = "{origin}"
insertion = "{insertion}"
f_max = {2 * m["max_isometric_force_N"]:.6g}
l_opt = {m["optimal_fiber_length_m"]:.6g}
l_tendon = {m["tendon_slack_length_m"]:.6g}
pennation_deg = {m["pennation_angle_at_optimal_deg"]:.6g}
source = "squatToStand_3dof9musc {note}; Fmax x2"

{path}"""
        )
    preset = ROOT / "sim" / "presets" / "moco_squat.toml"
    text = preset.read_text()
    head = text[: text.index("[muscle_defaults]")]
    preset.write_text(head + "\n".join(blocks))
    print(f"wrote {len(OURS)} muscles into {preset}")


if __name__ == "__main__":
    main()
