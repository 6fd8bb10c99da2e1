"""The plan in OpenSim's Rajagopal 2016 names (rajagopal2016.mot / _activations.sto / _forces.sto).

Checked against OpenSim's own forward kinematics of that model: recorded once by
``tools/rajagopal_reference.py`` (tests/data/opensim_rajagopal.json) for CI, and live where
``opensim`` is installed and ``MUSCLEPLAN_RAJAGOPAL_OSIM`` names the model file."""

import json
import os
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from muscleplan import report, sim
from muscleplan.cli.main import main

REFERENCE = json.loads((Path(__file__).parent / "data" / "opensim_rajagopal.json").read_text())


def _storage(path: Path) -> pd.DataFrame:
    lines = path.read_text().splitlines()
    start = lines.index("endheader") + 1
    header = dict(line.split("=", 1) for line in lines[:start] if "=" in line)
    frame = pd.read_csv(path, sep="\t", skiprows=start)
    frame.attrs["inDegrees"] = header.get("inDegrees")
    return frame


@pytest.fixture(scope="module")
def plan_folder(tmp_path_factory):
    out = tmp_path_factory.mktemp("export") / "demo"
    assert main(["demo", "--out", str(out), "--quiet"]) == 0
    return out


def test_exported_coordinates_put_opensims_bodies_where_ours_are():
    """At 24 poses, OpenSim's Rajagopal model, given our exported coordinates, has its hip joint
    centre exactly at our hip, pelvis, femur and torso leaning as our links, the tibia within the
    knee's coupled rotation (< 1 deg) and the foot flat on the floor (the chain is foot-fixed)."""
    body = sim.preset(REFERENCE["body"])
    q = np.array([p["q_rad"] for p in REFERENCE["poses"]])
    ours = report.rajagopal_coordinates(body, q)
    kin = sim.kinematics(body, q)
    for i, pose in enumerate(REFERENCE["poses"]):
        assert {k: v[i] for k, v in ours.items()} == pytest.approx(pose["coordinates"], abs=1e-9)
        osim = pose["opensim"]
        np.testing.assert_allclose(osim["femur_r"]["origin_m"], kin.joint_pos[i, 2], atol=5e-4)
        for name, link in (("pelvis", 2), ("femur_r", 1), ("torso", 3)):
            assert osim[name]["lean_rad"] == pytest.approx(kin.phi[i, link], abs=np.radians(0.05)), name
        assert osim["tibia_r"]["lean_rad"] == pytest.approx(kin.phi[i, 0], abs=np.radians(1.0))
        assert abs(osim["talus_r"]["lean_rad"]) < np.radians(1.5)
    # the demo's squat bends the knee, so the check above is not of a straight leg only
    assert np.degrees(q[:, 1]).max() > 90 and np.degrees(q[:, 2]).max() > 80


def test_plan_folder_has_the_motion_activations_and_forces_in_rajagopals_names(plan_folder):
    coordinates, muscles = REFERENCE["coordinates"], set(REFERENCE["muscles"])
    motion = _storage(plan_folder / "rajagopal2016.mot")
    assert motion.attrs["inDegrees"] == "yes" and motion.columns[0] == "time"
    for name in motion.columns[1:]:
        values = motion[name].to_numpy()
        if name not in ("pelvis_tx", "pelvis_ty"):
            values = np.radians(values)
        lo, hi = coordinates[name]  # a KeyError names a column the model does not have
        assert lo - 1e-6 <= values.min() and values.max() <= hi + 1e-6, name
    ours = pd.read_csv(plan_folder / "motion.csv")
    deepest = int(np.argmax(ours["knee_flexion_deg"]))
    row = motion.iloc[deepest]
    # signs of that model: knee and hip flexion +, ankle dorsiflexion +, lumbar extension +,
    # pelvis tilt + backward (so a squat tilts it forward: -)
    assert row["knee_angle_r"] == pytest.approx(ours["knee_flexion_deg"][deepest], abs=1e-4)
    assert row["knee_angle_r"] > 90
    assert row["hip_flexion_l"] == pytest.approx(ours["hip_flexion_deg"][deepest], abs=1e-4)
    assert row["ankle_angle_r"] == pytest.approx(ours["ankle_dorsiflexion_deg"][deepest], abs=1e-4)
    assert row["ankle_angle_r"] > 10
    assert row["lumbar_extension"] == pytest.approx(-ours["lumbar_flexion_deg"][deepest], abs=1e-4)
    forward = row["ankle_angle_r"] - row["knee_angle_r"] + row["hip_flexion_r"]  # the pelvis link's lean
    assert row["pelvis_tilt"] == pytest.approx(-forward, abs=1e-3) and row["pelvis_tilt"] < -10
    assert row["pelvis_ty"] < motion["pelvis_ty"][0] - 0.2  # the hips go down in a squat
    # read back as an input (the chain anchored on its pelvis_tilt): the plan's own angles
    from muscleplan import capture

    _, again, notes = capture.read_mot(plan_folder / "rajagopal2016.mot")
    columns = ["ankle_dorsiflexion_deg", "knee_flexion_deg", "hip_flexion_deg", "lumbar_flexion_deg"]
    np.testing.assert_allclose(np.degrees(again), ours[columns].to_numpy(), atol=2e-3)
    assert any("differs by 0.0 deg RMS" in n for n in notes), notes
    acts = _storage(plan_folder / "rajagopal2016_activations.sto")
    labels = [c.removeprefix("/forceset/").removesuffix("/activation") for c in acts.columns[1:]]
    assert set(labels) <= muscles and {"vasint_r", "vaslat_l", "recfem_r", "soleus_l"} <= set(labels)
    ours_acts = pd.read_csv(plan_folder / "activations.csv")
    np.testing.assert_allclose(acts["/forceset/vasmed_l/activation"], ours_acts["vasti"], atol=1e-5)
    forces = _storage(plan_folder / "rajagopal2016_forces.sto")
    assert {c.removeprefix("/forceset/") for c in forces.columns[1:]} == {
        f"{m}_{s}" for m in ("recfem", "bfsh", "soleus", "tibant") for s in "rl"
    }
    ours_forces = pd.read_csv(plan_folder / "muscle_forces.csv")
    np.testing.assert_allclose(forces["/forceset/soleus_r"], ours_forces["soleus_N"] / 2, rtol=1e-5, atol=1e-3)


def test_opensim_plays_the_exported_motion(plan_folder):
    """Live: OpenSim reads the three files, every label is one of the model's, and at the model's
    own forward kinematics the plan's hip stays where ours is and the feet stay flat."""
    osim = pytest.importorskip("opensim", reason="opensim is not installed (the [reference] extra)")
    path = os.environ.get("MUSCLEPLAN_RAJAGOPAL_OSIM")
    if not path or not Path(path).exists():
        pytest.skip("set MUSCLEPLAN_RAJAGOPAL_OSIM to Rajagopal2016.osim (opensim-models, Models/Rajagopal)")
    osim.Logger.setLevelString("error")
    model = osim.Model(path)
    state = model.initSystem()
    table = osim.TimeSeriesTable(str(plan_folder / "rajagopal2016.mot"))
    labels = list(table.getColumnLabels())
    coords = model.getCoordinateSet()
    assert all(coords.contains(name) for name in labels)
    for name in ("rajagopal2016_activations.sto", "rajagopal2016_forces.sto"):
        sto = osim.TimeSeriesTable(str(plan_folder / name))
        assert all(model.getForceSet().contains(c.split("/")[2]) for c in sto.getColumnLabels())
    ours = pd.read_csv(plan_folder / "motion.csv")
    body = sim.preset("paper")
    q = np.radians(ours[["ankle_dorsiflexion_deg", "knee_flexion_deg", "hip_flexion_deg", "lumbar_flexion_deg"]])
    hips = sim.kinematics(body, q.to_numpy())
    for row in range(0, table.getNumRows(), 150):
        values = table.getRowAtIndex(row).to_numpy()
        for name, value in zip(labels, values):
            coords.get(name).setValue(state, value if name in ("pelvis_tx", "pelvis_ty") else np.radians(value), False)
        model.realizePosition(state)
        hip = model.getBodySet().get("femur_r").getPositionInGround(state)
        np.testing.assert_allclose([hip.get(0), hip.get(1)], hips.joint_pos[row, 2], atol=1e-3)
        foot = model.getBodySet().get("talus_r").getTransformInGround(state).R()
        assert abs(np.arctan2(foot.get(0, 1), foot.get(1, 1))) < np.radians(1.5)
