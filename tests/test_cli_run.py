"""`muscleplan run` end to end on markers and on joint angles; bad inputs exit 2, write nothing."""

import json

import numpy as np
import pytest
from muscleplan import capture, demo, pipeline, retarget, sim
from muscleplan.cli.main import main

from tests.test_capture import marker_table, noisy_marker_csv, write_angles_mot, write_csv

ADULT_USER = retarget.profile_from_dict({"user": {"height_m": 1.75, "mass_kg": 75.0, "sex": "male"}}, origin="test")


@pytest.fixture(scope="module")
def marker_csv(tmp_path_factory):
    path = tmp_path_factory.mktemp("in") / "expert.csv"
    t, q, _ = demo.expert_squat()
    write_csv(path, t, marker_table(sim.preset("paper"), q, facing=-1.0, scale=1000.0), header_comment="# units: mm")
    return path


def test_run_on_marker_csv(marker_csv, tmp_path):
    out = tmp_path / "plan"
    assert main(["run", str(marker_csv), "--out", str(out), "--quiet"]) == 0
    summary = json.loads((out / "plan.json").read_text())
    assert summary["feasible"] and [k["name"] for k in summary["keyframes"]] == ["deepest", "end"]
    # one repetition: from standing still (COM within 2 cm of standing, moving < 3 cm/s), the
    # lowest COM, back to standing still, of the 3 s squat
    start, deepest, end = summary["inputs"]["keyframe_frames"]
    assert 0 <= start <= 40 and deepest == 150 and 260 <= end <= 300
    assert any("flipped" in n for n in summary["inputs"]["capture_notes"])
    assert (out / "filmstrip.png").exists() and (out / "plan.mot").exists()


def test_run_on_mot_with_keyframe_times(tmp_path):
    t, q, _ = demo.expert_squat()
    mot = write_angles_mot(tmp_path / "expert.mot", t, q, "squat")
    out = tmp_path / "plan"
    assert main(["run", str(mot), "--out", str(out), "--keyframes", "0,1.5,3.0", "--quiet"]) == 0
    summary = json.loads((out / "plan.json").read_text())
    assert summary["complete"] and summary["keyframes"][0]["name"] == "t=1.50s"
    knee = summary["inputs"]["keyframes"][0]["angles_deg"]["knee"]
    assert knee == pytest.approx(100.0, abs=1.5)


def test_run_on_a_real_opencap_ik_result(tmp_path):
    """OpenCap's own IK .mot of five squats (tests/data/opencap-squats1): the chain is anchored on
    its pelvis_tilt (a capture note says how far the recorded ankle angle is from the chain's:
    5.3 deg RMS), and the first repetition plans completely at the expert's pace (1.62 s against
    1.53 s, the end at rest and relaxed). Summed from the recorded ankle (its pelvis columns left
    out: ``test_run_on_a_real_ik_result_without_its_pelvis``)."""
    from pathlib import Path

    mot = Path(__file__).parent / "data" / "opencap-squats1" / "squats1_videoAndMocap.mot"
    out = tmp_path / "plan"
    assert main(["run", str(mot), "--out", str(out), "--quiet"]) == 0
    summary = json.loads((out / "plan.json").read_text())
    assert summary["complete"] and summary["feasible"]
    assert summary["search"]["refinement"]["nominal"] == "expert"
    assert any("ankle from pelvis_tilt" in n for n in summary["inputs"]["capture_notes"])
    # its pelvis_tx and the legs' angles: the feet stay within 6 cm (the limit is 25 cm)
    travel = [n for n in summary["inputs"]["capture_notes"] if n.startswith("the feet move")]
    assert travel and 0.0 < float(travel[0].split()[3]) < 0.06
    fid = summary["fidelity"]
    assert fid["duration_s"] <= 1.2 * fid["expert_duration_s"] and fid["end_activation_excess"] <= 0.05
    # no --user: planned on the seed's body, whose trunk carries the COM at the bottom 13.2 cm in
    # front of the ankle, where an average adult's would be 6.9 cm (pipeline.body_note); the note
    # says so and points to --user, and is not there when a body is given
    body = [n for n in summary["inputs"]["capture_notes"] if n.startswith("body:")]
    assert body and "13.2 cm in front of the ankle" in body[0] and "6.9 cm" in body[0] and "--user" in body[0]
    targets = pipeline.retarget_kinematics(capture.read_kinematics(mot), source=str(mot), user_profile=ADULT_USER)
    assert not any(n.startswith("body:") for n in targets.capture_notes)


def test_run_on_a_real_ik_result_without_its_pelvis(tmp_path):
    """The same IK result with its pelvis columns left out: the chain is summed from the recorded
    ankle angle, which on the planar body puts the deepest pose's COM 0.185 m in front of the ankle
    and the COP its motion needs there (the COM turning back) 0.225 m, past the toe (0.21 m). The
    keyframe is moved back until that COP is over the foot, the change recorded with its reason,
    and the repetition plans completely at the expert's pace. Judged by the COM and its speed
    alone, the pose was left at the band's edge and every plan from it lost its balance on the
    rise; the search then ran out of expansions (exit 3)."""
    from pathlib import Path

    mot = Path(__file__).parent / "data" / "opencap-squats1" / "squats1_videoAndMocap.mot"
    lines = mot.read_text().splitlines()
    end = next(i for i, line in enumerate(lines) if line.strip() == "endheader")
    keep = [i for i, n in enumerate(lines[end + 1].split()) if not n.startswith("pelvis_")]
    body = ["\t".join(row.split()[i] for i in keep) for row in lines[end + 1 :] if row.strip()]
    legs = tmp_path / "squats1_legs.mot"
    legs.write_text("\n".join(lines[: end + 1] + body) + "\n")
    out = tmp_path / "plan"
    assert main(["run", str(legs), "--out", str(out), "--quiet"]) == 0
    summary = json.loads((out / "plan.json").read_text())
    assert summary["complete"] and summary["feasible"]
    reasons = [c["reason"] for c in summary["inputs"]["adaptations"] if c["keyframe"].startswith("deepest")]
    assert reasons and all("the COP its recorded motion needs there" in r for r in reasons)
    fid = summary["fidelity"]
    assert abs(fid["duration_s"] / fid["expert_duration_s"] - 1.0) <= 0.2 and fid["end_activation_excess"] <= 0.05
    # repetition 5, its COP 0.184 m ahead at the bottom: moved 3 cm inside the band
    # (retarget.adapt.REBALANCE_INSIDE_M), not onto its edge (0.170 m), it too is followed at the
    # expert's pace (1.94 s against 1.67); moved onto the edge it was planned only by the search,
    # in 6.64 s
    out = tmp_path / "rep5"
    assert main(["run", str(legs), "--rep", "5", "--out", str(out), "--quiet"]) == 0
    summary = json.loads((out / "plan.json").read_text())
    moved = [c["reason"] for c in summary["inputs"]["adaptations"] if c["keyframe"].startswith("deepest")]
    assert moved and all("now +0.140 m" in r for r in moved)
    fid = summary["fidelity"]
    assert summary["complete"] and abs(fid["duration_s"] / fid["expert_duration_s"] - 1.0) <= 0.2


def test_a_walk_is_not_planned(tmp_path, capsys):
    """OpenCap's IK of a walking trial (tests/data/opencap-walking1): the pelvis travels on while
    the legs' reach cannot account for it, so its feet moved 1.39 m over the floor and ``run``
    stops with exit 2 and says so, writing nothing (it used to search for 37 s and end with exit
    3). Markers of a squat whose subject drifts 0.5 m forward are stopped the same way (the same
    squat standing still plans: ``test_run_on_marker_csv``); ``capture`` only says it."""
    from pathlib import Path

    walk = Path(__file__).parent / "data" / "opencap-walking1" / "walking1_videoAndMocap.mot"
    out = tmp_path / "walk"
    assert main(["run", str(walk), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "walking1_videoAndMocap.mot: the feet move 1.39 m over the floor" in err and "--force" in err
    assert not out.exists()
    t, q, _ = demo.expert_squat()
    drifting = marker_table(sim.preset("paper"), q, scale=1000.0)
    drift = np.stack([500.0 * t / t[-1], np.zeros_like(t)], 1)
    path = tmp_path / "drifting.csv"
    write_csv(path, t, {k: v + drift for k, v in drifting.items()}, header_comment="# units: mm")
    assert main(["run", str(path), "--out", str(tmp_path / "drift"), "--quiet"]) == 2
    assert "the feet move 0.50 m over the floor (the ankle marker)" in capsys.readouterr().err
    assert main(["capture", str(path), "--out", str(tmp_path / "kin.csv")]) == 0  # capture only says it
    assert "NOT PLANNABLE: the feet move 0.50 m" in capsys.readouterr().err
    # and what it wrote is stopped too: its ankle points are where the markers were
    assert main(["run", str(tmp_path / "kin.csv"), "--out", str(tmp_path / "again"), "--quiet"]) == 2
    assert "the feet move 0.50 m over the floor (the ankle's path in the kinematics file)" in capsys.readouterr().err


def test_run_bad_inputs_exit_2(tmp_path, marker_csv, capsys):
    video = tmp_path / "clip.mp4"
    video.write_bytes(b"not a video")
    legs_only = tmp_path / "legs.csv"
    legs_only.write_text("time,ankle_x,ankle_y,knee_x,knee_y\n0,0,0.1,0,0.5\n0.01,0,0.1,0,0.5\n")
    profile = tmp_path / "me.toml"
    profile.write_text('[user]\nheight_m = 1.8\nmass_kg = -3\nsex = "male"\n')
    out = tmp_path / "never"
    cases = [
        ([str(tmp_path / "missing.csv")], "no such file"),
        ([str(video)], "clip.mp4: cannot open the video"),
        ([str(marker_csv), "--expert-height", "17"], "--expert-height 17.0: expected a number in 0.5..2.5 m"),
        ([str(legs_only)], "missing marker(s) ['hip', 'shoulder']"),
        ([str(marker_csv), "--user", str(profile)], "user.mass_kg = -3"),
        ([str(marker_csv), "--device", "tpu"], "'tpu'"),
        ([str(marker_csv), "--keyframes", "soon"], "--keyframes 'soon'"),
    ]
    for argv, message in cases:
        assert main(["run", *argv, "--out", str(out), "--quiet"]) == 2, argv
        assert not out.exists(), argv
        assert message in capsys.readouterr().err, message


@pytest.fixture(scope="module")
def three_squats_csv(tmp_path_factory):
    """Three repetitions of the built-in squat with a second of standing between them."""
    t1, q1, _ = demo.expert_squat()
    rest = np.zeros((100, 4))
    q = np.vstack([q1, rest, q1[1:], rest, q1[1:]])
    t = np.arange(len(q)) / 100.0
    path = tmp_path_factory.mktemp("reps") / "three.csv"
    write_csv(path, t, marker_table(sim.preset("paper"), q, scale=1000.0), header_comment="# units: mm")
    return path


def test_run_plans_one_repetition_by_default_and_all_on_request(three_squats_csv, tmp_path, capsys):
    one, every = tmp_path / "one", tmp_path / "all"
    assert main(["run", str(three_squats_csv), "--out", str(one), "--quiet"]) == 0
    summary = json.loads((one / "plan.json").read_text())
    assert [k["name"] for k in summary["keyframes"]] == ["deepest (rep 1 of 3)", "end"]
    assert summary["complete"] and summary["duration_s"] < 4.0  # one 3 s squat, not all three
    assert main(["run", str(three_squats_csv), "--out", str(every), "--rep", "all", "--quiet"]) == 0
    summary = json.loads((every / "plan.json").read_text())
    names = [k["name"] for k in summary["keyframes"]]
    assert names == ["deepest 1", "up 1", "deepest 2", "up 2", "deepest 3", "end"]
    assert summary["complete"] and summary["feasible"]
    second = tmp_path / "second"
    assert main(["run", str(three_squats_csv), "--out", str(second), "--rep", "2", "--quiet"]) == 0
    assert json.loads((second / "plan.json").read_text())["inputs"]["keyframe_frames"][1] == 550
    assert main(["run", str(three_squats_csv), "--out", str(tmp_path / "x"), "--rep", "4", "--quiet"]) == 2
    assert "3 repetition(s)" in capsys.readouterr().err and not (tmp_path / "x").exists()


def test_run_with_keypoint_noise_still_plans(tmp_path):
    """Markers with noise of about 2 px of a phone video (4 mm for a body 1000 px tall)."""
    t, q, _ = demo.expert_squat()
    path = noisy_marker_csv(tmp_path / "noisy.csv", t, q)
    out = tmp_path / "plan"
    assert main(["run", str(path), "--out", str(out), "--quiet"]) == 0
    summary = json.loads((out / "plan.json").read_text())
    assert summary["complete"] and summary["feasible"]
    tolerance = summary["inputs"]["keyframes"][0]["velocity_tol_rad_s"]
    assert tolerance > 0.3  # widened for the noise the recording has
    fid = summary["fidelity"]
    assert abs(fid["duration_s"] - fid["expert_duration_s"]) <= 0.2 * fid["expert_duration_s"]


def test_run_cost_and_tempo_options(marker_csv, tmp_path, capsys):
    out = tmp_path / "paper"
    code = main(["run", str(marker_csv), "--out", str(out), "--cost", "paper", "--tempo", "free", "--quiet"])
    assert code in (0, 3)  # the search alone, with the paper's cost
    summary = json.loads((out / "plan.json").read_text())
    assert summary["inputs"]["cost_weights"] == {
        "torque": 1.0,
        "segment": 1.0,
        "muscle": 1.0,
        "effort": 0.0,
        "time": 0.0,
    }
    assert summary["inputs"]["search"]["refine"]["enabled"] is False
    assert "refinement" not in summary["search"]
    for args, message in (
        (["--max-expansions", "0"], "--max-expansions 0"),
        (["--rep", "first"], "--rep 'first'"),
    ):
        assert main(["run", str(marker_csv), "--out", str(tmp_path / "bad"), *args, "--quiet"]) == 2
        assert message in capsys.readouterr().err and not (tmp_path / "bad").exists()
