"""Give the ``paper`` preset an adductor magnus and a gluteus maximus from OpenSim's full-body
models, each made of that model's compartments (dev tool; needs ``opensim``, the ``[reference]``
extra).

    python tools/lumped_muscles.py --rajagopal Rajagopal2016.osim --lai-uhlrich LaiUhlrich2022.osim
    python tools/paper_paths.py --shared ../shared      # then recalibrate the passive curves

``--rajagopal``: ``Models/Rajagopal/Rajagopal2016.osim`` of github.com/opensim-org/opensim-models;
``--lai-uhlrich``: ``OpenSimPipeline/Models/LaiUhlrich2022.osim`` of
github.com/stanfordnmbl/opencap-processing (the model OpenCap computes its joint angles with).

Adductor magnus (Rajagopal 2016). Moco's nine muscles leave out the adductors, which in deep hip
flexion turn into hip extensors (every adductor magnus compartment of Rajagopal 2016 has an
extension moment arm of 23-47 mm at 90-120 deg of flexion); musculoskeletal analyses of the squat
find the adductor magnus a leading hip extensor at the bottom (Vigotsky & Bryanton 2016, J Appl
Biomech 32:317).

Gluteus maximus (LaiUhlrich2022: Rajagopal's three compartments with Lai, Arnold & Wakeling's
2017 tendon slack lengths, Ann Biomed Eng 45:2762). Moco's model keeps one compartment
(glut_max2) with Rajagopal's tendon: at 90-110 deg of hip flexion its fibres are stretched to
1.4-1.5 optimal lengths, far down the descending limb of the force-length curve, and its moment
arm (28 mm at 90 deg, 16 mm at 110) is the smallest of the three. Lai et al. lengthened the
tendons (glmax1-3: 49/68/70 -> 87/109/103 mm) so that the fibres work at the lengths measured in
cadavers over the hip's range; at 90 deg they are at 1.15-1.30, and the three together have 35 mm
at 90 deg, 27 mm at 110.

How: a muscle's compartments are lumped into one: F_max their sum, x2 (both legs, as the other
leg muscles of the preset); path length the F_max-weighted mean of theirs (so its moment arm is
their F_max-weighted mean: the moment of the compartments at equal activation and normalised
force); l_opt, tendon slack length and pennation their F_max-weighted means (plain means where
the compartments are equal, as the adductor magnus's four). Both muscles span the hip alone
(the adductor magnus's length changes by under 0.3 mm over the knee's range), sampled with
OpenSim at every degree of hip flexion over -30..120 deg (the models' range; every other
coordinate at 0), fitted by an order-6 polynomial (least squares on the lengths and OpenSim's
moment arms together, ``fit_path``) and scaled to the paper's thigh like the other muscles
(tools/paper_paths.py). Writes each muscle's samples to ``tests/data/`` (``tests/test_model_io.py``
checks the preset against them without OpenSim) and its [[muscle]] table into
``sim/presets/paper.toml`` (replacing the one that is there, else before rectus femoris).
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

HIP_DEG = (-30.0, 120.0)
ORDER = 6
ARM_WEIGHT = 1.0
"""Weight of the moment arms against the lengths in the path fit [rad] (``fit_path``)."""

MUSCLES = {  # our name: what it is made of, in which model, and where its samples go
    "adductor_magnus": {
        "model": "rajagopal",
        "model_file": "Rajagopal2016.osim",
        "compartments": ("addmagDist_r", "addmagIsch_r", "addmagMid_r", "addmagProx_r"),
        "samples": ROOT / "tests" / "data" / "rajagopal_adductor_magnus.json",
        "short": "addmagDist/Isch/Mid/Prox_r",
        "note": "Rajagopal 2016 addmagDist/Isch/Mid/Prox_r lumped, Fmax x2 (beyond the paper: hip extensor in flexion)",
    },
    "gluteus_maximus": {
        "model": "lai_uhlrich",
        "model_file": "LaiUhlrich2022.osim",
        "compartments": ("glmax1_r", "glmax2_r", "glmax3_r"),
        "samples": ROOT / "tests" / "data" / "laiuhlrich_gluteus_maximus.json",
        "short": "glmax1/2/3_r",
        "note": (
            "LaiUhlrich2022 (OpenCap's model) glmax1/2/3_r lumped: Rajagopal 2016 with Lai et al. 2017's tendons, "
            "Fmax x2 (beyond the paper: drives rising from a squat)"
        ),
    },
}


def sample(model_path: str, compartments) -> dict:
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
    lengths = {n: [] for n in compartments}
    arms = {n: [] for n in compartments}
    for deg in grid:
        hip.setValue(state, math.radians(deg), False)
        model.assemble(state)
        model.realizePosition(state)
        for n in compartments:
            m = muscles.get(n)
            lengths[n].append(m.getLength(state))
            arms[n].append(m.getGeometryPath().computeMomentArm(state, hip))
    params = {}
    for n in compartments:
        m = muscles.get(n)
        params[n] = {
            "f_max_N": m.getMaxIsometricForce(),
            "l_opt_m": m.getOptimalFiberLength(),
            "tendon_slack_m": m.getTendonSlackLength(),
            "pennation_deg": math.degrees(m.getPennationAngleAtOptimalFiberLength()),
        }
    return {
        "source": f"{Path(model_path).name}, OpenSim {osim.__version__}",
        "hip_flexion_deg": grid.tolist(),
        "length_m": lengths,
        "moment_arm_m": arms,
        "params": params,
    }


def weights(samples: dict) -> np.ndarray:
    """Each compartment's share of the summed F_max (the lumping's weights), in sample order."""
    f = np.array([p["f_max_N"] for p in samples["params"].values()])
    return f / f.sum()


def fit_path(q: np.ndarray, length: np.ndarray, arm: np.ndarray, arm_weight: float = ARM_WEIGHT) -> np.ndarray:
    """Coefficients (order ORDER, increasing powers of q) of the least-squares fit of both the
    lengths and the moment arms (r = -dL/dq, weighted by ``arm_weight``, in rad): a fit of the
    lengths alone follows them to 0.09 mm but the wrapping surfaces of the gluteus maximus bend
    its moment arm where the polynomial cannot, and its slope missed OpenSim's moment arms by
    2.0 mm at the range's ends; fitted together, 0.11 mm and 0.70 mm."""
    powers = np.arange(ORDER + 1)
    v = q[:, None] ** powers
    dv = np.zeros_like(v)
    dv[:, 1:] = v[:, :-1] * powers[1:]
    a = np.vstack([v, arm_weight * dv])
    b = np.concatenate([length, -arm_weight * arm])
    return np.linalg.lstsq(a, b, rcond=None)[0]


def lumped(samples: dict, scale: float) -> dict:
    """The one muscle made of the compartments (module text), scaled by ``scale``."""
    q = np.radians(samples["hip_flexion_deg"])
    names = list(samples["params"])
    w = weights(samples)
    length = w @ np.array([samples["length_m"][n] for n in names])
    arm = w @ np.array([samples["moment_arm_m"][n] for n in names])
    coefficients = fit_path(q, length, arm) * scale
    p = samples["params"]
    mean = lambda key: float(w @ np.array([p[n][key] for n in names]))  # noqa: E731
    fit = np.polynomial.polynomial.polyval(q, coefficients) - length * scale
    return {
        "f_max": 2.0 * sum(p[n]["f_max_N"] for n in names),
        "l_opt": mean("l_opt_m") * scale,
        "l_tendon": mean("tendon_slack_m") * scale,
        "pennation_deg": mean("pennation_deg"),
        "coefficients": coefficients.tolist(),
        "fit_error_mm": float(1000 * np.abs(fit).max()),
        "arm_error_mm": float(1000 * np.abs(_arm(q, coefficients) - arm * scale).max()),
    }


def _arm(q, coefficients):
    """-dL/dq of the path polynomial: its moment arm (negative extends the hip)."""
    return -np.polynomial.polynomial.polyval(q, np.polynomial.polynomial.polyder(coefficients))


def block(name: str, m: dict, scale: float) -> str:
    import moco_preset

    spec = MUSCLES[name]
    path = moco_preset.path_table(
        ["hip"],
        ORDER,
        m["coefficients"],
        f"{spec['model_file']}, F_max-weighted mean length of {spec['short']} at every degree of hip flexion "
        f"-30..120 and their moment arms, order-{ORDER} least squares (max error {m['fit_error_mm']:.3f} mm, "
        f"{m['arm_error_mm']:.2f} mm in moment arm); x{scale:.4f} for the "
        "paper's thigh (tools/lumped_muscles.py)",
    )
    return f"""[[muscle]]
name = "{name}"
origin = "pelvis"
insertion = "thigh"
f_max = {m["f_max"]:.1f}
l_opt = {m["l_opt"]:.6g}
l_tendon = {m["l_tendon"]:.6g}
pennation_deg = {m["pennation_deg"]:.6g}
source = "{spec["note"]}"

{path}
"""


def write(preset: Path, name: str, text_block: str) -> None:
    import paper_paths

    text = preset.read_text()
    for start, end, there in paper_paths.muscle_blocks(text):
        if there == name:
            preset.write_text(text[:start] + text_block.rstrip("\n") + "\n\n" + text[end:].lstrip("\n"))
            return
    anchor = re.search(r'^\[\[muscle\]\]\nname = "rectus_femoris"', text, re.M)
    preset.write_text(text[: anchor.start()] + text_block.rstrip("\n") + "\n\n" + text[anchor.start() :])


def main() -> None:
    import paper_paths

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rajagopal", required=True, help="Rajagopal2016.osim")
    parser.add_argument("--lai-uhlrich", required=True, help="LaiUhlrich2022.osim")
    args = parser.parse_args()
    scale = paper_paths.PAPER_SEGMENTS["thigh"] / paper_paths.MOCO_SEGMENTS["thigh"]
    for name, spec in MUSCLES.items():
        samples = sample(getattr(args, spec["model"]), spec["compartments"])
        spec["samples"].write_text(json.dumps(samples, indent=1) + "\n")
        m = lumped(samples, scale)
        write(ROOT / "sim" / "presets" / "paper.toml", name, block(name, m, scale))
        print(f"{name}: F_max {m['f_max']:.0f} N, fit error {m['fit_error_mm']:.4f} mm; wrote {spec['samples']}")


if __name__ == "__main__":
    main()
