"""Where a real subject holds the whole-body COM over the foot: an OpenCap IK result put through
OpenSim with OpenCap's own full-body model, arms included (dev tool; needs ``opensim``, the
``[reference]`` extra).

    python tools/opencap_com.py --model LaiArnoldModified2017_contacts.osim \\
        --mot squats1_videoAndMocap.mot [--every 5] [--side r]

``--model``: ``Moco/models/LaiArnoldModified2017_contacts.osim`` of
github.com/stanfordnmbl/opencap-processing (the generic model its Moco examples use);
``--mot``: the trial's full IK result, every coordinate, arms too (``Moco/exampleSquat/`` there;
``tests/data/opencap-squats1`` keeps only the columns the planar chain reads). The model is not
scaled to the subject, which moves the COM relative to the foot by little (proportions, not
size, place it).

Prints, every ``--every`` frames, the COM's horizontal distance in front of the ankle (the
talus origin) and the knee's and hip's, and the heel's (calcaneus origin) and toes' (toes body
origin), all along the ground's x (the direction the subject faces in OpenCap's frame), then the
COM's mean and standard deviation. On ``squats1`` (five bodyweight squats, 8 s, all 801 frames):
the COM stays 4.9 +- 1.4 cm in front of the ankle throughout (0.9-7.4 cm) while the knee travels
to 20 cm in front of it and the hip to 28 cm behind; the figure ``capture.kinematics.balance_lean``
cites.
"""

from __future__ import annotations

import argparse

import numpy as np


def com_over_foot(model_path: str, mot_path: str, every: int = 5, side: str = "r") -> np.ndarray:
    """Rows (time [s], COM, knee, hip, heel, toes: x ahead of the ankle [m]) every ``every`` frames."""
    import opensim as osim

    model = osim.Model(model_path)
    state = model.initSystem()
    table = osim.TimeSeriesTable(mot_path)
    labels = list(table.getColumnLabels())
    time = np.asarray(table.getIndependentColumn())
    coords = model.getCoordinateSet()
    names = {coords.get(i).getName() for i in range(coords.getSize())}
    bodies = model.getBodySet()
    rotational = osim.Coordinate.Rotational if hasattr(osim.Coordinate, "Rotational") else 1

    def x_of(body: str) -> float:
        return float(bodies.get(body).findStationLocationInGround(state, osim.Vec3(0, 0, 0)).get(0))

    rows = []
    for k in range(0, len(time), every):
        values = table.getRowAtIndex(k).to_numpy()
        for label, value in zip(labels, values):
            if label in names:
                c = coords.get(label)
                c.setValue(state, np.radians(value) if c.getMotionType() == rotational else value, False)
        model.realizePosition(state)
        ankle = x_of(f"talus_{side}")
        com = float(model.calcMassCenterPosition(state).get(0))
        parts = [x_of(f"tibia_{side}"), x_of(f"femur_{side}"), x_of(f"calcn_{side}"), x_of(f"toes_{side}")]
        rows.append([time[k], com - ankle, *(p - ankle for p in parts)])
    return np.asarray(rows)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", required=True, help="OpenCap's .osim (LaiArnoldModified2017_contacts.osim)")
    parser.add_argument("--mot", required=True, help="the trial's full IK .mot")
    parser.add_argument("--every", type=int, default=5, help="every n-th frame [5]")
    parser.add_argument("--side", choices=["r", "l"], default="r", help="the foot to measure from [r]")
    args = parser.parse_args(argv)
    rows = com_over_foot(args.model, args.mot, args.every, args.side)
    print("time_s  com_m  knee_m  hip_m  heel_m  toes_m   (x in front of the ankle)")
    for row in rows:
        print("  ".join(f"{v:6.3f}" for v in row))
    print(f"COM in front of the ankle: {rows[:, 1].mean():.3f} +- {rows[:, 1].std():.3f} m over {len(rows)} frames")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
