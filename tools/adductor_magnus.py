"""Give the ``paper`` preset an adductor magnus from Rajagopal 2016 (dev tool; needs ``opensim``,
the ``[reference]`` extra).

    python tools/adductor_magnus.py --model Rajagopal2016.osim
    python tools/paper_paths.py --shared ../shared      # then recalibrate the passive curves

``--model``: ``Models/Rajagopal/Rajagopal2016.osim`` of github.com/opensim-org/opensim-models.

Why: Moco's nine muscles leave out the adductors, which in deep hip flexion turn into hip
extensors (every adductor magnus compartment of Rajagopal 2016 has an extension moment arm of
23-47 mm at 90-120 deg of flexion); musculoskeletal analyses of the squat find the adductor
magnus a leading hip extensor at the bottom (Vigotsky & Bryanton 2016, J Appl Biomech 32:317).
Without it the ``paper`` body's gluteus maximus and hamstrings saturate at the bottom of a real
squat and before seat-off.

What: the four compartments (addmagDist, addmagIsch, addmagMid, addmagProx; equal F_max) are
lumped into one muscle: F_max their sum, x2 (both legs, as the other leg muscles of the
preset); path length the mean of theirs (so its moment arm is their mean: equal forces); l_opt,
tendon slack length and pennation their means. The path spans the hip alone (the adductor
magnus inserts on the femur; its length changes by under 0.3 mm over the knee's range), sampled
with OpenSim at every degree of hip flexion over -30..120 deg (Rajagopal's range; every other
coordinate at 0), fitted by an order-6 polynomial (least squares) and scaled to the paper's
thigh like the other muscles (tools/paper_paths.py). Writes the samples to
``tests/data/rajagopal_adductor_magnus.json`` (``tests/test_model_io.py`` checks the preset
against them without OpenSim) and the [[muscle]] table into ``sim/presets/paper.toml``
(replacing one that is there, else after gluteus maximus).
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tools"))

COMPARTMENTS = ("addmagDist_r", "addmagIsch_r", "addmagMid_r", "addmagProx_r")
HIP_DEG = (-30.0, 120.0)
ORDER = 6
SAMPLES = ROOT / "tests" / "data" / "rajagopal_adductor_magnus.json"


def sample(model_path: str) -> dict:
    """Lengths and hip moment arms of the compartments at every degree of HIP_DEG (OpenSim)."""
    import opensim as osim

    osim.Logger.setLevelString("error")
    model = osim.Model(model_path)
    state = model.initSystem()
    coords = model.getCoordinateSet()
    for i in range(coords.getSize()):
        coords.get(i).setValue(state, 0.0, False)
    hip = coords.get("hip_flexion_r")
    muscles = model.getMuscles()
    grid = np.arange(HIP_DEG[0], HIP_DEG[1] + 0.5, 1.0)
    lengths = {n: [] for n in COMPARTMENTS}
    arms = {n: [] for n in COMPARTMENTS}
    for deg in grid:
        hip.setValue(state, math.radians(deg), False)
        model.assemble(state)
        model.realizePosition(state)
        for n in COMPARTMENTS:
            m = muscles.get(n)
            lengths[n].append(m.getLength(state))
            arms[n].append(m.getGeometryPath().computeMomentArm(state, hip))
    params = {}
    for n in COMPARTMENTS:
        m = muscles.get(n)
        params[n] = {
            "f_max_N": m.getMaxIsometricForce(),
            "l_opt_m": m.getOptimalFiberLength(),
            "tendon_slack_m": m.getTendonSlackLength(),
            "pennation_deg": math.degrees(m.getPennationAngleAtOptimalFiberLength()),
        }
    return {
        "source": "Rajagopal2016.osim (opensim-models), OpenSim " + osim.__version__,
        "hip_flexion_deg": grid.tolist(),
        "length_m": lengths,
        "moment_arm_m": arms,
        "params": params,
    }


def lumped(samples: dict, scale: float) -> dict:
    """The one muscle made of the compartments (module text), scaled by ``scale``."""
    q = np.radians(samples["hip_flexion_deg"])
    length = np.mean([samples["length_m"][n] for n in COMPARTMENTS], axis=0)
    coefficients = np.polynomial.polynomial.polyfit(q, length, ORDER) * scale
    p = samples["params"]
    mean = lambda key: float(np.mean([p[n][key] for n in COMPARTMENTS]))  # noqa: E731
    fit = np.polynomial.polynomial.polyval(q, coefficients) - length * scale
    return {
        "f_max": 2.0 * sum(p[n]["f_max_N"] for n in COMPARTMENTS),
        "l_opt": mean("l_opt_m") * scale,
        "l_tendon": mean("tendon_slack_m") * scale,
        "pennation_deg": mean("pennation_deg"),
        "coefficients": coefficients.tolist(),
        "fit_error_mm": float(1000 * np.abs(fit).max()),
    }


def block(m: dict, scale: float) -> str:
    import moco_preset

    path = moco_preset.path_table(
        ["hip"],
        ORDER,
        m["coefficients"],
        f"Rajagopal2016.osim, mean length of addmagDist/Isch/Mid/Prox_r at every degree of hip flexion "
        f"-30..120, order-{ORDER} least squares (max error {m['fit_error_mm']:.3f} mm); x{scale:.4f} for the "
        "paper's thigh (tools/adductor_magnus.py)",
    )
    return f"""[[muscle]]
name = "adductor_magnus"
origin = "pelvis"
insertion = "thigh"
f_max = {m["f_max"]:.1f}
l_opt = {m["l_opt"]:.6g}
l_tendon = {m["l_tendon"]:.6g}
pennation_deg = {m["pennation_deg"]:.6g}
source = "Rajagopal 2016 addmagDist/Isch/Mid/Prox_r lumped, Fmax x2 (beyond the paper: hip extensor in flexion)"

{path}
"""


def write(preset: Path, text_block: str) -> None:
    import paper_paths

    text = preset.read_text()
    for start, end, name in paper_paths.muscle_blocks(text):
        if name == "adductor_magnus":
            preset.write_text(text[:start] + text_block.rstrip("\n") + "\n\n" + text[end:].lstrip("\n"))
            return
    anchor = re.search(r'^\[\[muscle\]\]\nname = "rectus_femoris"', text, re.M)
    preset.write_text(text[: anchor.start()] + text_block.rstrip("\n") + "\n\n" + text[anchor.start() :])


def main() -> None:
    import paper_paths

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", required=True, help="Rajagopal2016.osim")
    args = parser.parse_args()
    samples = sample(args.model)
    SAMPLES.write_text(json.dumps(samples, indent=1) + "\n")
    scale = paper_paths.PAPER_SEGMENTS["thigh"] / paper_paths.MOCO_SEGMENTS["thigh"]
    m = lumped(samples, scale)
    write(ROOT / "sim" / "presets" / "paper.toml", block(m, scale))
    print(f"adductor magnus: F_max {m['f_max']:.0f} N, fit error {m['fit_error_mm']:.4f} mm; wrote {SAMPLES}")


if __name__ == "__main__":
    main()
