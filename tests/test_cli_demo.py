"""`muscleplan demo` end to end: the output folder, its columns and units, plan.json vs CSVs."""

import csv
import json

import numpy as np
import pytest
from muscleplan.cli.main import main
from muscleplan.retarget.adapt import REBALANCE_INSIDE_M

FILES = [
    "plan.json",
    "motion.csv",
    "activations.csv",
    "muscle_forces.csv",
    "torques.csv",
    "grf.csv",
    "plan.mot",
    "activations.sto",
    "excitations.csv",
    "excitations.sto",
    "activations.png",
    "angles.png",
    "filmstrip.png",
    "balance.png",
    "motion.mp4",
    "report.html",
    "rajagopal2016.mot",
    "rajagopal2016_activations.sto",
    "rajagopal2016_forces.sto",
    "targets.json",
]


@pytest.fixture(scope="module")
def demo_out(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo") / "out"
    code = main(["demo", "--out", str(out), "--quiet"])
    return code, out


def _rows(path):
    with open(path) as handle:
        return list(csv.DictReader(handle))


def test_demo_writes_every_file(demo_out):
    code, out = demo_out
    assert code == 0
    for name in FILES:
        assert (out / name).stat().st_size > 100, name
    assert not list(out.parent.glob(".out.*"))  # no temporary folder left behind


def test_the_demo_stands_relaxed_at_both_ends(demo_out):
    """The demo expert stands as people do, the whole-body COM a few cm in front of the ankle, so
    that the start and the end are held with every muscle near its floor: no muscle above 0.05
    (upright with every joint at zero the tibialis anterior held the calf's passive moment at
    0.12 throughout), and the end within 0.05 of the start's minimum-effort hold."""
    import pandas as pd
    from muscleplan import demo, plan, sim

    _, out = demo_out
    model = sim.preset("paper")
    stance = np.radians(demo.STANCE_DEG)
    com = sim.whole_body_com(model, stance)[0]
    assert 0.03 <= com[0] <= 0.06, com  # in front of the ankle (Winter 1995: 3-6 cm)
    acts = pd.read_csv(out / "activations.csv").iloc[:, 1:].to_numpy()
    hold = plan.minimum_effort_hold(model, stance)
    assert hold.max() <= 0.05, dict(zip(model.muscle_names, hold.round(3)))
    np.testing.assert_allclose(acts[0], hold, atol=1e-4)
    assert np.max(acts[-1] - hold) <= 0.05


def test_demo_video(demo_out):
    import cv2

    _, out = demo_out
    video = cv2.VideoCapture(str(out / "motion.mp4"))
    frames = int(video.get(cv2.CAP_PROP_FRAME_COUNT))
    duration = __import__("json").loads((out / "plan.json").read_text())["duration_s"]
    assert abs(frames - (int(duration * 30) + 1)) <= 1 and video.get(cv2.CAP_PROP_FRAME_WIDTH) == 960
    ok, image = video.read()
    assert ok and image.std() > 5  # something is drawn


def test_demo_plan_json_agrees_with_csvs(demo_out):
    _, out = demo_out
    summary = json.loads((out / "plan.json").read_text())
    assert summary["complete"] and summary["feasible"]
    motion, acts, grf = _rows(out / "motion.csv"), _rows(out / "activations.csv"), _rows(out / "grf.csv")
    assert len(motion) == len(acts) == len(grf) == summary["rows"]
    assert float(motion[-1]["time_s"]) == pytest.approx(summary["duration_s"], abs=1e-3)
    assert {"knee_flexion_deg", "hip_flexion_deg", "ankle_dorsiflexion_deg", "head_com_y_m"} <= set(motion[0])
    for name, peak in summary["peak_activation"].items():
        assert max(float(r[name]) for r in acts) == pytest.approx(peak, abs=1e-4)
    margin = min(min(float(r["cop_x_m"]) + 0.06, 0.21 - float(r["cop_x_m"])) for r in grf)
    assert margin == pytest.approx(summary["min_cop_margin_m"], abs=2e-5) and margin >= 0
    # the squat keyframe: the motion passes within the reported error of the target
    squat = summary["keyframes"][0]
    row = min(motion, key=lambda r: abs(float(r["time_s"]) - squat["time_s"]))
    target = summary["inputs"]["keyframes"][0]["angles_deg"]
    assert abs(float(row["knee_flexion_deg"]) - target["knee"]) == pytest.approx(
        squat["angle_error_deg"]["knee"], abs=1e-3
    )
    # units: degrees in the CSV (a 100 deg squat), newtons in the forces
    assert 95 < max(float(r["knee_flexion_deg"]) for r in motion) < 106
    assert 400 < float(grf[0]["grf_y_N"]) < 900  # ~ body weight 66 kg x g


def test_demo_opensim_files(demo_out):
    _, out = demo_out
    lines = (out / "plan.mot").read_text().splitlines()
    assert lines[lines.index("endheader") - 1] == "inDegrees=yes"
    header = lines[lines.index("endheader") + 1].split("\t")
    assert header[0] == "time" and "knee_flexion" in header
    n_rows = int(next(line for line in lines if line.startswith("nRows=")).split("=")[1])
    assert len(lines) - lines.index("endheader") - 2 == n_rows
    sto = (out / "activations.sto").read_text().splitlines()
    assert "inDegrees=no" in sto and "vasti/activation" in sto[sto.index("endheader") + 1]
    values = np.array([line.split("\t") for line in sto[sto.index("endheader") + 2 :]], float)
    assert values[:, 1:].min() >= 0 and values[:, 1:].max() <= 1


def test_demo_with_a_cubic_effort(tmp_path):
    """--cost effort-cubic: the plan minimises sum a^3 dt, says so in plan.json and reports that
    sum beside sum a^2 dt; the start already holds with the cubic's activations."""
    import pandas as pd
    from muscleplan import demo, plan, sim

    out = tmp_path / "cubic"
    assert main(["demo", "--out", str(out), "--cost", "effort-cubic", "--quiet"]) == 0
    summary = json.loads((out / "plan.json").read_text())
    assert summary["complete"] and summary["feasible"]
    assert summary["search"]["effort_form"] == "sum a^3 dt"
    acts = pd.read_csv(out / "activations.csv")
    a = acts.iloc[1:, 1:].to_numpy()
    dt = float(acts.time_s.iloc[1] - acts.time_s.iloc[0])
    terms = summary["cost_terms"]
    assert terms["effort_objective_s"] == pytest.approx(np.sum(a**3) * dt, rel=2e-3)
    assert terms["effort_s"] == pytest.approx(np.sum(a**2) * dt, rel=2e-3)
    model, stance = sim.preset("paper"), np.radians(demo.STANCE_DEG)
    cubic_hold = plan.minimum_effort_hold(model, stance, plan.COST_PRESETS["effort-cubic"].refine_settings())
    np.testing.assert_allclose(acts.iloc[0, 1:].to_numpy(), cubic_hold, atol=2e-5)  # the CSV's 5 decimals
    # the check above tells the two holds apart: standing relaxed, most muscles are at their
    # floor in both, and the rest (gluteus maximus, hamstrings) differ by 15 times its tolerance
    assert np.abs(cubic_hold - plan.minimum_effort_hold(model, stance)).max() > 3e-4
    assert "effort minimised (Σ activation³ over time)" in (out / "report.html").read_text(encoding="utf-8")


def test_demo_bad_device_exit_2(tmp_path, capsys):
    out = tmp_path / "never"
    assert main(["demo", "--out", str(out), "--device", "tpu", "--quiet"]) == 2
    assert not out.exists() and "tpu" in capsys.readouterr().err


def test_demo_budget_exhausted_exit_3(tmp_path, capsys):
    out = tmp_path / "partial"
    # the paper's cost (search only, no following of the expert): the search alone runs out
    assert main(["demo", "--out", str(out), "--cost", "paper", "--max-seconds", "0.5", "--quiet"]) == 3
    assert (out / "plan.json").exists()  # partial results written
    summary = json.loads((out / "plan.json").read_text())
    assert not summary["complete"] and summary["diagnosis"]
    assert "plan incomplete" in capsys.readouterr().err


def test_demo_bad_profile_exit_2(tmp_path, capsys):
    bad = tmp_path / "me.toml"
    bad.write_text('[user]\nheight_m = 5.0\nmass_kg = 70\nsex = "male"\n')
    out = tmp_path / "never"
    assert main(["demo", "--out", str(out), "--user", str(bad), "--quiet"]) == 2
    assert not out.exists() and "user.height_m = 5.0" in capsys.readouterr().err


def test_demo_with_user_profile(tmp_path):
    """A 1.80 m user with weaker quadriceps: keyframes adapted to their body, plan feasible."""
    me = tmp_path / "me.toml"
    me.write_text('[user]\nheight_m = 1.80\nmass_kg = 78.0\nsex = "male"\n\n[strength]\nquadriceps = 0.8\n')
    out = tmp_path / "user"
    assert main(["demo", "--out", str(out), "--user", str(me), "--quiet"]) == 0
    summary = json.loads((out / "plan.json").read_text())
    assert summary["feasible"] and summary["inputs"]["user_profile"] == str(me)
    assert summary["inputs"]["adaptations"], "the expert's squat needs balancing on this body"
    assert all("balance" in a["reason"] for a in summary["inputs"]["adaptations"])
    motion = _rows(out / "motion.csv")
    # the head of a 1.80 m person standing: its COM about 1.6-1.7 m above the floor
    assert 1.55 < float(motion[0]["head_com_y_m"]) < 1.8
    # the squat is a keyframe passed on the way (retarget.adapt is given the start too): moved
    # REBALANCE_INSIDE_M inside the band, not onto its edge
    (moved,) = {a["reason"] for a in summary["inputs"]["adaptations"] if a["keyframe"] == "deepest"}
    band, now = moved.split("(")[-1].split(" m); now ")  # "... (lo..hi m); now x m"
    low, high = (float(v) for v in band.split(".."))
    now = float(now.split()[0])
    assert min(abs(now - low), abs(high - now)) == pytest.approx(REBALANCE_INSIDE_M, abs=1e-3), moved


def test_demo_on_the_moco_model_keeps_the_experts_pace(tmp_path):
    """The built-in squat carried over to ``moco-squat``: its squat, a keyframe passed on the
    way, is judged so and moved 3 cm inside the band; planned in 3.04 s against the expert's
    3.0 (judged as at rest, it was moved onto the band's edge and took 3.94 s)."""
    out = tmp_path / "moco"
    assert main(["demo", "--model", "moco-squat", "--out", str(out), "--quiet"]) == 0
    summary = json.loads((out / "plan.json").read_text())
    fid = summary["fidelity"]
    assert summary["complete"] and abs(fid["duration_s"] / fid["expert_duration_s"] - 1.0) <= 0.2


def test_demo_writes_the_excitations_of_its_activation_dynamics(tmp_path, demo_out):
    """The paper preset has activation dynamics: the plan drives excitations, written beside the
    activations they lead (each interval's held over its steps); with --activation-dynamics off
    the activations are the controls and neither file is written."""
    from muscleplan import pipeline

    _, out = demo_out
    summary = json.loads((out / "plan.json").read_text())
    assert summary["feasible"] and summary["inputs"]["activation_dynamics"] is True
    excitations, activations = _rows(out / "excitations.csv"), _rows(out / "activations.csv")
    assert len(excitations) == len(activations) and excitations[0].keys() == activations[0].keys()
    muscles = [k for k in activations[0] if k != "time_s"]
    u = np.array([[float(r[m]) for m in muscles] for r in excitations])
    a = np.array([[float(r[m]) for m in muscles] for r in activations])
    steps = round(summary["inputs"]["control_interval_s"] / 0.001)
    np.testing.assert_array_equal(u[:-1], np.repeat(u[:-1:steps], steps, axis=0))
    assert np.abs(u - a).max() > 0.01 and a.min() >= 0.01 - 1e-6  # activations lag; never below the minimum
    header = (out / "excitations.sto").read_text().splitlines()
    assert header[header.index("endheader") + 1].split("\t") == ["time", *muscles]
    record = pipeline.PlanRecord.read(out)
    np.testing.assert_allclose(record.result.excitation, u, atol=1e-5)
    plain = tmp_path / "direct"
    assert main(["demo", "--out", str(plain), "--quiet", "--activation-dynamics", "off"]) == 0
    assert json.loads((plain / "plan.json").read_text())["inputs"]["activation_dynamics"] is False
    assert not (plain / "excitations.csv").exists() and not (plain / "excitations.sto").exists()
    assert pipeline.PlanRecord.read(plain).result.excitation is None


def test_a_slow_first_compile_is_announced(monkeypatch, capsys):
    """Building the simulator (a first run compiles its kernels: about a minute on 2 cores) says
    so on stderr when it takes a while, and says nothing when the kernels are cached."""
    import importlib
    import time

    from muscleplan import demo, sim

    cli = importlib.import_module("muscleplan.cli.main")

    problem, _, _ = demo.demo_problem(sim.preset("paper"))
    built = []

    class Slow:
        def __init__(self, model, **kwargs):
            built.append(kwargs["device"])
            time.sleep(0.3)

    monkeypatch.setattr(sim, "Simulator", Slow)
    cli.prepare_simulator(problem, "cpu", notice_after=0.05)
    assert built == ["cpu"] and "compiling the simulator's kernels" in capsys.readouterr().err
    cli.prepare_simulator(problem, "cpu", notice_after=1.0)
    time.sleep(1.0)  # the notice would have fired by now had it not been cancelled
    assert capsys.readouterr().err == ""
