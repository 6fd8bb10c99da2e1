"""Give the ``paper`` preset's leg muscles anatomical paths (dev tool; no OpenSim needed).

    python tools/paper_paths.py --shared ../shared

Eight of the paper's leg muscles are those of Moco's ``squatToStand_3dof9musc`` (their F_max, fibre
and tendon numbers were already taken from it). This rewrites each of their [[muscle]] tables
in ``sim/presets/paper.toml`` with the polynomial path Moco used
(``reference/moco/squatToStand_FunctionBasedPathSet.xml``, converted to our angles), scaled to
the paper's segment lengths (lengths and moment arms scale with the spanned segments, and so
do l_opt and the tendon slack length), and its pennation angle, replacing the constant moment
arms. The trunk muscles keep theirs; the adductor magnus and the gluteus maximus (Moco's has one
compartment of three, on Rajagopal's short tendon) keep the tables ``tools/lumped_muscles.py``
wrote.

Then, with the paper's Hill-Stroeve passive fibre curve, the passive strain at F_max (eps_0) of
each leg muscle is raised (the curve softened) just enough that the passive joint moments at
every pose of ``sim.passive.PASSIVE_GRID`` stay inside the Riener & Edrich (1999) band, two
legs lumped. Softening the passive curve leaves the fibre lengths, and so the active
force-length operating range of Moco's geometry, as they are (lengthening the tendons instead
would leave rectus femoris at a quarter of its optimal length standing).
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tools"))

import moco_preset  # noqa: E402

MOCO_SEGMENTS = {"shank": 0.39647, "thigh": 0.40796}
"""Knee-ankle and hip-knee distances of the Moco model standing [m] (moco_squat.toml)."""
PAPER_SEGMENTS = {"shank": 0.40, "thigh": 0.40}
SPANS = {  # segments whose length scales each muscle's path
    "iliopsoas": ("thigh",),
    "gluteus_maximus": ("thigh",),
    "rectus_femoris": ("thigh", "shank"),
    "hamstrings": ("thigh", "shank"),
    "biceps_femoris_short": ("thigh", "shank"),
    "vasti": ("thigh", "shank"),
    "gastrocnemius": ("thigh", "shank"),
    "soleus": ("shank",),
    "tibialis_anterior": ("shank",),
}


CALIBRATED_ONLY = ("adductor_magnus", "gluteus_maximus")
"""Leg muscles whose paths come from elsewhere (``tools/lumped_muscles.py``) and whose passive
curve is calibrated here with the others."""

OLD_STRAIN_COMMENTS = ("passive curve", "take all the stretch", "example turns the soleus")
"""Phrases of the comments on pe_strain lines (the tool's own and the hand-written ones)."""
DEFAULT_STRAIN = 0.6
"""The paper's passive strain at F_max ([muscle_defaults] pe_strain, Thelen 2003)."""
BASE_STRAIN = {"gastrocnemius": 1.5, "soleus": 1.5}
"""Starting eps_0 where the preset already softened it (short fibres, long rigid tendons)."""


PATH_SOURCE = (
    "squatToStand_FunctionBasedPathSet.xml ({moco_name}), OpenSim PolynomialPathFitter as Moco used; "
    "x{s:.4f} for the paper's segment lengths"
)


def scale(name: str) -> float:
    return float(np.mean([PAPER_SEGMENTS[s] / MOCO_SEGMENTS[s] for s in SPANS[name]]))


def muscle_blocks(text: str):
    """(start, end, name) of every [[muscle]] table (with its sub-tables) in the file text."""
    starts = [m.start() for m in re.finditer(r"^\[\[muscle\]\]", text, re.M)]
    bounds = []
    for i, s in enumerate(starts):
        end = starts[i + 1] if i + 1 < len(starts) else len(text)
        block = text[s:end]
        # a comment paragraph before the next table belongs to the next table
        cut = re.search(r"\n(#[^\n]*\n)+\s*$", block)
        if cut:
            end = s + cut.start() + 1
        name = re.search(r'^name = "([^"]+)"', text[s:end], re.M).group(1)
        bounds.append((s, end, name))
    return bounds


def rewrite(text: str, softer: dict, fitted: dict, params: dict) -> str:
    """The file text with the leg muscles' paths, and eps_0 x ``softer[name]`` (default 1)."""
    out, last = [], 0
    for start, end, name in muscle_blocks(text):
        out.append(text[last:start])
        last = end
        block = text[start:end]
        if name in CALIBRATED_ONLY:
            out.append(_with_strain(block, softer.get(name, 1.0)))
            continue
        if name not in moco_preset.OURS:
            out.append(block)
            continue
        moco_name = moco_preset.OURS[name][0]
        m = params[moco_name]
        s = scale(name)
        coords, order, dimension, coefficients = fitted[moco_name]
        converted = [c * s for c in moco_preset.convert(coefficients, order, dimension)]
        keep = []
        for line in block.split("\n"):
            key = line.split("=")[0].strip()
            if key in ("l_rest", "moment_arm", "l_opt", "l_tendon", "pennation_deg", "rest_angle_deg", "pe_strain"):
                continue
            if line.strip().startswith("#") and any(p in line for p in OLD_STRAIN_COMMENTS):
                continue  # the old comment on a softened passive curve: written anew below
            if line.startswith("[muscle.path]"):
                break
            keep.append(line)
        while keep and not keep[-1].strip():
            keep.pop()
        head = "\n".join(keep)
        factor = softer.get(name, 1.0)
        base = BASE_STRAIN.get(name, DEFAULT_STRAIN)
        strain = ""
        if factor != 1.0:
            strain = "\n" + _strain_line(base, factor)
        elif base != DEFAULT_STRAIN:
            note = "short fibres on a long rigid tendon take all the stretch"
            strain = f"\npe_strain = {base:.4g}                         # {note}"
        head = head.replace(
            "\nsource =",
            f"\nl_opt = {m['optimal_fiber_length_m'] * s:.6g}\n"
            f"l_tendon = {m['tendon_slack_length_m'] * s:.6g}\n"
            f"pennation_deg = {m['pennation_angle_at_optimal_deg']:.6g}{strain}\nsource =",
            1,
        )
        path = moco_preset.path_table(
            [moco_preset.JOINTS[c] for c in coords], order, converted, PATH_SOURCE.format(moco_name=moco_name, s=s)
        )
        out.append(f"{head}\n\n{path}\n")
    out.append(text[last:])
    return "".join(out)


def _strain_line(base: float, factor: float) -> str:
    note = f"passive curve x{factor:.3g} softer: Riener & Edrich band"
    return f"pe_strain = {base * factor:.4g}                       # {note}"


def _with_strain(block: str, factor: float) -> str:
    """A [[muscle]] table with its pe_strain line for eps_0 x ``factor`` (none at 1)."""
    lines = [line for line in block.split("\n") if not line.startswith("pe_strain")]
    if factor != 1.0:
        at = next(i for i, line in enumerate(lines) if line.startswith("source ="))
        lines.insert(at, _strain_line(DEFAULT_STRAIN, factor))
    return "\n".join(lines)


def calibrate(text: str, fitted, params, *, step=1.1, rounds=400) -> tuple[dict, int]:
    """eps_0 factor per leg muscle, x``step`` at a time for the muscle whose passive torque adds
    most to the moments outside the band, until none is (or softening cannot help: the model's
    passive moment is short of the band, not over it). Returns the factors and the number of
    grid values left outside."""
    from muscleplan import sim
    from muscleplan.sim import passive

    softer = {name: 1.0 for name in (*moco_preset.OURS, *CALIBRATED_ONLY)}
    outside_count = 0
    for _ in range(rounds):
        model = sim.model_from_dict(_toml(rewrite(text, softer, fitted, params)), origin="paper (calibrating)")
        q, ours, low, high = passive.band_check(model)
        over = np.maximum(ours - high, 0.0) - np.maximum(low - ours, 0.0)  # signed excess, (n, 3)
        outside_count = int(np.count_nonzero(over))
        if outside_count == 0:
            break
        contrib = passive.muscle_passive_torque(model, q)[:, :, :3]  # (n, nmuscle, 3)
        # a muscle's share of the excess: its torque in the direction of the excess
        blame = np.einsum("nmj,nj->m", np.maximum(contrib * np.sign(over)[:, None, :], 0.0), np.abs(over))
        legs = [i for i, name in enumerate(model.muscle_names) if name in softer]
        if blame[legs].max() <= 0:
            break  # what is left is short of the band: a softer curve cannot help
        worst = legs[int(np.argmax(blame[legs]))]
        softer[model.muscle_names[worst]] *= step
    return softer, outside_count


def _toml(text):
    import tomllib

    return tomllib.loads(text)


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--shared", type=Path, default=ROOT.parent / "shared")
    args = parser.parse_args()
    moco = args.shared / "reference" / "moco"
    fitted = moco_preset.paths(moco / "squatToStand_FunctionBasedPathSet.xml")
    params = json.loads((moco / "squat_model_params.json").read_text())["muscles"]
    preset = ROOT / "sim" / "presets" / "paper.toml"
    text = preset.read_text()
    softer, left = calibrate(text, fitted, params)
    preset.write_text(rewrite(text, softer, fitted, params))
    print("passive curve softened x:", {k: round(v, 3) for k, v in softer.items() if v != 1.0})
    print(f"grid values outside the band: {left}")
    print(f"wrote the paths of {len(set(moco_preset.OURS) - set(CALIBRATED_ONLY))} leg muscles into {preset}")


if __name__ == "__main__":
    main()
