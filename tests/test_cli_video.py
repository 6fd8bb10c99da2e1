"""The command line on a real video: models fetch, capture -> retarget -> plan stage by stage,
and run in one go, with motion.mp4 drawn over the input video."""

import json

import numpy as np
import pytest
from muscleplan.cli.main import main


@pytest.fixture
def cache(tmp_path, mediapipe_wheel, monkeypatch, capsys):
    folder = tmp_path / "cache"
    assert main(["models", "fetch", "--wheel", str(mediapipe_wheel), "--cache", str(folder)]) == 0
    out = capsys.readouterr().out
    assert "pose_detection: " in out and "pose_landmark_full: " in out
    assert {p.name for p in (folder / "models").iterdir()} == {
        "manifest.json",
        "pose_detection.onnx",
        "pose_landmark_full.onnx",
    }
    monkeypatch.setenv("MUSCLEPLAN_CACHE", str(folder))
    return folder


def _first_frame(path):
    import cv2

    cap = cv2.VideoCapture(str(path))
    ok, image = cap.read()
    size = (int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)))
    cap.release()
    assert ok
    return image, size


def _assert_drawn_over(motion, demo_video, video_block):
    """motion.mp4's first frame is the input frame it starts at (resized), not a white page."""
    import cv2

    image, size = _first_frame(motion)
    assert size == (960, 540)  # 1768 x 994 scaled to 960 wide, even
    cap = cv2.VideoCapture(str(demo_video))
    start = video_block["first_frame"] + round(video_block["start_time_s"] * video_block["fps"])
    cap.set(cv2.CAP_PROP_POS_FRAMES, start)
    ok, source = cap.read()
    cap.release()
    assert ok
    source = cv2.resize(source, size, interpolation=cv2.INTER_AREA).astype(float)
    below_banner = slice(40, None)
    diff = np.abs(image.astype(float) - source)[below_banner]
    assert np.median(diff) < 12.0  # same picture (codec noise, stick figures on top)
    assert np.median(np.abs(255.0 - source[below_banner])) > 40.0  # and the picture is not blank


def test_models_fetch_second_call_is_a_no_op(cache, mediapipe_wheel, capsys):
    stamp = (cache / "models" / "pose_detection.onnx").stat().st_mtime_ns
    assert main(["models", "fetch", "--cache", str(cache)]) == 0  # no wheel needed: cached
    assert (cache / "models" / "pose_detection.onnx").stat().st_mtime_ns == stamp
    assert main(["models", "fetch", "--wheel", "/nonexistent.whl", "--cache", str(cache)]) == 2
    assert "--wheel /nonexistent.whl: no such file" in capsys.readouterr().err


def test_video_stage_by_stage(cache, demo_video, tmp_path, capsys):
    kin_csv = tmp_path / "kin.csv"
    assert main(["capture", str(demo_video), "--out", str(kin_csv), "--expert-height", "1.65"]) == 0
    printed = capsys.readouterr().out
    assert "people tracked" in printed and "from a height of 1.65 m" in printed
    sidecar = json.loads((tmp_path / "kin.video.json").read_text())
    assert sidecar["size"] == [1768, 994] and sidecar["facing"] == -1.0
    header = kin_csv.read_text().splitlines()[0].split(",")
    assert {"time_s", "knee_flexion_deg", "heel_x_m", "toe_y_m", "confidence"} <= set(header)

    targets = tmp_path / "targets.json"
    assert main(["retarget", str(kin_csv), "--out", str(targets), "--quiet"]) == 0
    document = json.loads(targets.read_text())
    assert document["video"]["path"] == str(demo_video.resolve())
    assert set(document["video"]["points"]) >= {"ankle", "knee", "hip", "shoulder"}

    out = tmp_path / "plan"
    code = main(["plan", str(targets), "--out", str(out), "--max-seconds", "3", "--quiet"])
    assert code in (0, 3)  # walking is not done in place: the plan may stay incomplete
    _assert_drawn_over(out / "motion.mp4", demo_video, document["video"])
    assert main(["report", str(out), "--quiet"]) == 0  # redraw keeps the video underneath
    _assert_drawn_over(out / "motion.mp4", demo_video, document["video"])


def test_video_run_in_one_go(cache, demo_video, tmp_path):
    out = tmp_path / "run"
    code = main(["run", str(demo_video), "--out", str(out), "--max-seconds", "3", "--quiet"])
    assert code in (0, 3)
    summary = json.loads((out / "plan.json").read_text())
    assert summary["inputs"]["source"] == str(demo_video)
    assert any("people tracked" in n for n in summary["inputs"]["capture_notes"])
    document = json.loads((out / "targets.json").read_text())
    _assert_drawn_over(out / "motion.mp4", demo_video, document["video"])
