"""`muscleplan run` end to end on markers and on joint angles; bad inputs exit 2, write nothing."""

import json

import numpy as np
import pytest
from muscleplan import demo, sim
from muscleplan.cli.main import main

from tests.test_capture import marker_table, write_csv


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
    assert summary["inputs"]["keyframe_frames"] == [0, 150, 300]  # start, lowest COM, end of the 3 s squat
    assert any("flipped" in n for n in summary["inputs"]["capture_notes"])
    assert (out / "filmstrip.png").exists() and (out / "plan.mot").exists()


def test_run_on_mot_with_keyframe_times(tmp_path):
    t, q, _ = demo.expert_squat()
    rows = "\n".join(f"{ti:.4f}\t" + "\t".join(f"{v:.6f}" for v in np.degrees(qi)) for ti, qi in zip(t, q))
    mot = tmp_path / "expert.mot"
    mot.write_text(
        f"squat\nversion=1\nnRows={len(t)}\nnColumns=5\ninDegrees=yes\nendheader\n"
        "time\tankle_dorsiflexion\tknee_flexion\thip_flexion\tlumbar_flexion\n" + rows + "\n"
    )
    out = tmp_path / "plan"
    assert main(["run", str(mot), "--out", str(out), "--keyframes", "0,1.5,3.0", "--quiet"]) == 0
    summary = json.loads((out / "plan.json").read_text())
    assert summary["complete"] and summary["keyframes"][0]["name"] == "t=1.50s"
    knee = summary["inputs"]["keyframes"][0]["angles_deg"]["knee"]
    assert knee == pytest.approx(100.0, abs=1.5)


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
