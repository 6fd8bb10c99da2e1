"""Video capture: the TFLite -> ONNX converter, BlazePose's pre/post-processing, keypoints ->
kinematics, and the whole stage on real footage nobody here made (Sports2D's demo video).

The models and the video come from PyPI wheels (fixtures in conftest.py).
"""

import math
import zipfile

import numpy as np
import pytest
from muscleplan import capture
from muscleplan.capture import models, pose
from muscleplan.capture.video import kinematics_from_keypoints

from tests.test_capture import marker_table


@pytest.fixture(scope="session")
def blazepose(pose_cache):
    paths = models.pose_model_paths(pose_cache)
    return pose.BlazePose(paths["pose_detection"], paths["pose_landmark_full"])


@pytest.fixture(scope="session")
def demo_frames(demo_video):
    import cv2

    cap = cv2.VideoCapture(str(demo_video))
    frames = []
    for index in range(180):
        ok, frame = cap.read()
        assert ok
        if index in (10, 90, 150):
            frames.append(frame)
    cap.release()
    return frames


@pytest.fixture(scope="session")
def demo_keypoints(demo_video, blazepose):
    return pose.video_keypoints(demo_video, blazepose)


# -- converter ----------------------------------------------------------------------------------
def _litert(path):
    from ai_edge_litert.interpreter import Interpreter

    interpreter = Interpreter(model_path=str(path))
    interpreter.allocate_tensors()
    return interpreter


def _agree(onnx_path, tflite_bytes, tmp_path, inputs, tolerances):
    import onnxruntime as ort

    tflite_path = tmp_path / "model.tflite"
    tflite_path.write_bytes(tflite_bytes)
    interpreter = _litert(tflite_path)
    session = ort.InferenceSession(str(onnx_path), providers=["CPUExecutionProvider"])
    assert [o.name for o in session.get_outputs()] == sorted(d["name"] for d in interpreter.get_output_details())
    for x in inputs:
        interpreter.set_tensor(interpreter.get_input_details()[0]["index"], x)
        interpreter.invoke()
        ref = {d["name"]: interpreter.get_tensor(d["index"]) for d in interpreter.get_output_details()}
        got = dict(zip([o.name for o in session.get_outputs()], session.run(None, {"input_1": x})))
        for name, r in ref.items():
            rel = tolerances.get(name, 2e-5)
            scale = float(np.abs(r).max())
            err = float(np.abs(got[name] - r).max())
            assert got[name].shape == r.shape
            assert err <= 1e-4 + rel * scale, (name, err, scale)


def test_converted_detector_agrees_with_tflite(pose_cache, mediapipe_wheel, demo_frames, tmp_path):
    """Real frames, letterboxed as the pipeline does. Tolerance: 1e-4 + 2e-5 max|ref| (float32
    summation order differs between XNNPACK and onnxruntime; measured ~3e-6 relative)."""
    import cv2

    tensors = []
    for frame in demo_frames:
        rgb = cv2.cvtColor(frame, cv2.COLOR_BGR2RGB)
        h, w = rgb.shape[:2]
        s = 224 / max(h, w)
        canvas = np.zeros((224, 224, 3), np.float32)
        small = cv2.resize(rgb, (round(w * s), round(h * s)))
        y0 = (224 - small.shape[0]) // 2
        canvas[y0 : y0 + small.shape[0], : small.shape[1]] = small
        tensors.append(canvas[None] / 127.5 - 1.0)
    with zipfile.ZipFile(mediapipe_wheel) as wheel:
        data = wheel.read(models.POSE_MODELS["pose_detection"][0])
    _agree(models.pose_model_paths(pose_cache)["pose_detection"], data, tmp_path, tensors, {})


def test_converted_landmark_model_agrees_with_tflite(pose_cache, mediapipe_wheel, demo_frames, blazepose, tmp_path):
    """Crops of a person from real frames. Same tolerance, except the segmentation logits
    (Identity_2: values ~1.7e3 after a deep decoder) at 2e-3 max|ref|."""
    import cv2

    tensors = []
    for frame in demo_frames:
        rgb = cv2.cvtColor(frame, cv2.COLOR_BGR2RGB)
        detections = blazepose.detect(rgb)
        assert detections, "the detector found nobody in a frame with people in it"
        kp = detections[0][1]
        crop = pose.Roi.from_points(kp[0], kp[1]).crop(rgb, 256)
        tensors.append(crop[None].astype(np.float32) / 255.0)
    with zipfile.ZipFile(mediapipe_wheel) as wheel:
        data = wheel.read(models.POSE_MODELS["pose_landmark_full"][0])
    _agree(models.pose_model_paths(pose_cache)["pose_landmark_full"], data, tmp_path, tensors, {"Identity_2": 2e-3})


def test_landmark_session_skips_the_unused_segmentation_mask(pose_cache, blazepose, demo_frames):
    """The pipeline's landmark session computes only the outputs it reads (the segmentation
    decoder is most of the model's work), and they are the full model's numbers."""
    import cv2
    import onnxruntime as ort

    path = models.pose_model_paths(pose_cache)["pose_landmark_full"]
    full = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    assert "Identity_2" in [o.name for o in full.get_outputs()]
    used = [o.name for o in blazepose.landmarks.get_outputs()]
    assert used == list(pose.LANDMARK_OUTPUTS)
    rgb = cv2.cvtColor(demo_frames[1], cv2.COLOR_BGR2RGB)
    kp = blazepose.detect(rgb)[0][1]
    x = pose.Roi.from_points(kp[0], kp[1]).crop(rgb, 256)[None].astype(np.float32) / 255.0
    want = dict(zip([o.name for o in full.get_outputs()], full.run(None, {"input_1": x})))
    for name, got in zip(used, blazepose.landmarks.run(None, {"input_1": x})):
        np.testing.assert_allclose(got, want[name], rtol=1e-5, atol=1e-5)


def test_pose_sessions_leave_a_core_to_the_decoder(pose_cache, blazepose, monkeypatch):
    """capture's sessions run on the cores less the decoder thread's (at most 4); 0 asks for
    onnxruntime's own default (every core), what the benchmark compares against."""
    for cores, want in ((1, 1), (2, 1), (3, 2), (16, 4)):
        monkeypatch.setattr(pose.os, "cpu_count", lambda cores=cores: cores)
        assert pose.inference_threads() == want
    monkeypatch.undo()
    for session in (blazepose.detector, blazepose.landmarks):
        assert session.get_session_options().intra_op_num_threads == pose.inference_threads()
    path = models.pose_model_paths(pose_cache)["pose_detection"]
    assert pose._session(path, 0).get_session_options().intra_op_num_threads == 0


def test_fetch_is_cached_and_checks_its_input(pose_cache, tmp_path):
    paths = models.pose_model_paths(pose_cache)
    stamp = {n: p.stat().st_mtime_ns for n, p in paths.items()}
    models.fetch_pose_models(cache=pose_cache)  # complete cache: nothing downloaded or rewritten
    assert {n: p.stat().st_mtime_ns for n, p in paths.items()} == stamp
    (tmp_path / "pose_detection.tflite").write_bytes(b"not a model")
    (tmp_path / "pose_landmark_full.tflite").write_bytes(b"not a model")
    with pytest.raises(ValueError, match="pose_detection.tflite has SHA-256"):
        models.fetch_pose_models(source=tmp_path, cache=tmp_path / "c", force=True)
    (tmp_path / "x.whl").write_text("text")
    with pytest.raises(ValueError, match="not a wheel"):
        models.fetch_pose_models(source=tmp_path / "x.whl", cache=tmp_path / "c", force=True)
    assert not any((tmp_path / "c" / "models").glob("*.onnx"))


# -- pre/post-processing ------------------------------------------------------------------------
def test_ssd_anchors_match_the_detector_grid():
    anchors = pose.ssd_anchors()
    assert anchors.shape == (28 * 28 * 2 + 14 * 14 * 2 + 7 * 7 * 6, 2) == (2254, 2)
    np.testing.assert_allclose(anchors[:2], [[0.5 / 28, 0.5 / 28]] * 2)
    np.testing.assert_allclose(anchors[2], [1.5 / 28, 0.5 / 28])
    np.testing.assert_allclose(anchors[-1], [6.5 / 7, 6.5 / 7])


def test_weighted_nms_merges_overlaps_by_score():
    boxes = np.array([[0, 0, 1, 1], [0.1, 0, 1.1, 1], [5, 5, 6, 6]], float)
    scores = np.array([0.9, 0.6, 0.8])
    kps = np.zeros((3, 1, 2))
    kps[:, 0, 0] = [0.0, 1.0, 5.0]
    out = pose.weighted_nms(boxes, scores, kps)
    assert len(out) == 2 and out[0][2] == 0.9 and out[1][2] == 0.8
    np.testing.assert_allclose(out[0][1][0, 0], 0.6 / 1.5)  # score-weighted keypoint
    np.testing.assert_allclose(out[0][0], [0.04, 0, 1.04, 1])


def test_roi_geometry_and_crop_round_trip():
    upright = pose.Roi.from_points((100, 200), (100, 150), scale=1.0)  # end above start: no rotation
    assert upright.angle == pytest.approx(0.0) and upright.side == pytest.approx(100.0)
    np.testing.assert_allclose(upright.to_image([0.5, 0.0]), [100, 150])  # crop top-centre = end point
    sideways = pose.Roi.from_points((100, 200), (150, 200), scale=1.0)  # end to the right: rotated +90 deg
    assert sideways.angle == pytest.approx(math.pi / 2) and sideways.side == pytest.approx(100.0)
    np.testing.assert_allclose(sideways.to_image([0.5, 0.0]), [150, 200], atol=1e-9)
    assert pose.Roi.from_points((100, 200), (150, 200)).side == pytest.approx(125.0)  # default scale 1.25
    # a bright dot in the image lands where to_image says it is
    image = np.zeros((400, 500, 3), np.uint8)
    image[240:243, 300:303] = 255  # centre (301.5, 241.5) in continuous pixel coords
    roi = pose.Roi(280.0, 230.0, 120.0, 0.4)
    crop = roi.crop(image, 256).astype(float).sum(axis=2)
    rows, cols = np.mgrid[:256, :256]
    uv = np.array([((cols + 0.5) * crop).sum(), ((rows + 0.5) * crop).sum()]) / crop.sum() / 256
    np.testing.assert_allclose(roi.to_image(uv), [301.5, 241.5], atol=0.05)


def test_heatmap_refinement_moves_points_to_the_peak():
    rows, cols = np.mgrid[:64, :64]
    peak = (21.0, 30.5)  # continuous (x, y) in heatmap cells: a cell edge in x, a cell centre in y
    logits = 6.0 - 6.0 * ((cols + 0.5 - peak[0]) ** 2 + (rows + 0.5 - peak[1]) ** 2)
    heatmap = logits[:, :, None].astype(np.float32)
    uv = np.array([[21.0 / 64, 31.0 / 64], [0.9, 0.1]])
    out = pose.refine_from_heatmap(uv, np.concatenate([heatmap, np.full_like(heatmap, -10.0)], axis=2))
    np.testing.assert_allclose(out[0] * 64, peak, atol=0.01)  # cell k's centre is k + 0.5
    np.testing.assert_array_equal(out[1], uv[1])  # low confidence: left alone


# -- keypoints -> kinematics --------------------------------------------------------------------
def _synthetic(paper, q, *, mpp=0.004, facing=-1.0, dim_right=True):
    """VideoKeypoints: a side-view squatter (both sides coincide) in frames 20.., and a person
    filmed from the front standing in every frame (more frames, but not a side view)."""
    names = pose.BLAZEPOSE_NAMES
    idx = {n: i for i, n in enumerate(names)}
    frames = len(q) + 20
    xy = np.full((2, frames, len(names), 2), np.nan)
    conf = np.zeros((2, frames, len(names)))
    pts = marker_table(paper, q, facing=facing)
    to_px = lambda p: np.stack([900 + p[:, 0] / mpp, 800 - p[:, 1] / mpp], axis=1)  # noqa: E731
    stem = {"ankle": "ankle", "knee": "knee", "hip": "hip", "shoulder": "shoulder", "heel": "heel", "toe": "foot_index"}
    for landmark, name in stem.items():
        for side in ("left", "right"):
            xy[0, 20:, idx[f"{side}_{name}"]] = to_px(pts[landmark])
            conf[0, 20:, idx[f"{side}_{name}"]] = 0.7 if (side == "right" and dim_right) else 0.95
    front = {"shoulder": (0.2, 1.4), "hip": (0.15, 0.9), "knee": (0.12, 0.5), "ankle": (0.1, 0.08)}
    for landmark, (half, y) in front.items():
        for side, sign in (("left", 1), ("right", -1)):
            xy[1, :, idx[f"{side}_{landmark}"]] = [300 + sign * half / mpp, 800 - y / mpp]
            conf[1, :, idx[f"{side}_{landmark}"]] = 0.99
    vk = pose.VideoKeypoints("synthetic.mp4", 50.0, (1920, 1080), names, xy, conf, (0, 1), {})
    return vk, to_px


def _rhythm(q):
    """Angles with one trunk segment (lumbar 0) as the default lumbo-pelvic rhythm splits them."""
    from muscleplan.capture.kinematics import LUMBAR_SHARE

    out = q.copy()
    out[:, 2], out[:, 3] = (1.0 - LUMBAR_SHARE) * q[:, 2], LUMBAR_SHARE * q[:, 2]
    return out


def test_keypoints_to_kinematics_recovers_the_angles(paper):
    from muscleplan import demo

    _, q, _ = demo.expert_squat(duration=2.0, rate=50.0)
    q[:, 3] = 0.0  # no lumbar keypoint in a video: the keypoints see one trunk segment
    vk, to_px = _synthetic(paper, q)
    assert vk.subject() == 0  # the side-view person, though the other is seen longer
    assert vk.side_view(0) < 0.01 and vk.side_view(1) > 0.5
    exact = dict(height_m=None, metres_per_pixel=0.004, cutoff_hz=None, balance=False)
    kin, frame = kinematics_from_keypoints(vk, **exact)
    np.testing.assert_allclose(kin.q, _rhythm(q), atol=1e-6)
    one, _ = kinematics_from_keypoints(vk, **exact, lumbar_share=0.0)
    np.testing.assert_allclose(one.q, q, atol=1e-6)
    # on its feet the balance prior leans the body about the ankle alone: by under a degree where
    # the COM is where people hold it (the stance's 3.6 cm in front of the ankle), by 3.5 deg at
    # the bottom of this squat, whose one-segment trunk puts the COM 2.5 cm behind that
    leaned, _ = kinematics_from_keypoints(vk, height_m=None, metres_per_pixel=0.004, cutoff_hz=None)
    change = np.degrees(np.abs(leaned.q[:, 0] - kin.q[:, 0]))
    assert 0.0 < change[:5].max() < 1.0 and change.max() < 4.0
    np.testing.assert_allclose(leaned.q[:, 1:], kin.q[:, 1:], atol=1e-12)
    assert abs(leaned.video["quality"]["balance_lean"]["lean_deg"]) < 2.5  # the median frame: 1.9
    assert "1:3" in kin.video["quality"]["trunk"] and "one segment" in one.video["quality"]["trunk"]
    assert any("side: left" in n for n in kin.notes) and any("used frames 20..120" in n for n in kin.notes)
    assert frame.first_frame == 20 and frame.facing == -1.0
    knee_px = to_px(marker_table(paper, q, facing=-1.0)["knee"])
    np.testing.assert_allclose(frame.to_pixels(kin.points["knee"]), knee_px, atol=1e-6)


def test_keypoints_scale_from_height(paper):
    from muscleplan import demo

    _, q, _ = demo.expert_squat(duration=2.0, rate=50.0)
    q[:, 3] = 0.0
    vk, _ = _synthetic(paper, q)
    kin, frame = kinematics_from_keypoints(vk, height_m=1.80, cutoff_hz=None, balance=False)
    chain = sum(
        np.linalg.norm(kin.points[b][0] - kin.points[a][0])
        for a, b in (("ankle", "knee"), ("knee", "hip"), ("hip", "shoulder"))
    )
    assert chain == pytest.approx(0.779 * 1.80, rel=1e-3)  # q[0] is standing; chain length is pose-free
    np.testing.assert_allclose(kin.q, _rhythm(q), atol=1e-6)


def test_keypoints_errors_name_the_problem(paper):
    from muscleplan import demo

    _, q, _ = demo.expert_squat(duration=2.0, rate=50.0)
    vk, _ = _synthetic(paper, q)
    with pytest.raises(ValueError, match="side 'up'"):
        kinematics_from_keypoints(vk, side="up")
    with pytest.raises(ValueError, match="outside 0.5..2.5 m"):
        kinematics_from_keypoints(vk, height_m=25.0)
    dark = pose.VideoKeypoints(vk.path, vk.fps, vk.size, vk.names, vk.xy, vk.confidence * 0.1, vk.people, {})
    with pytest.raises(ValueError, match="never all seen with confidence"):
        kinematics_from_keypoints(dark)


def test_bad_video_files(tmp_path):
    (tmp_path / "clip.mp4").write_text("this is not a video")
    with pytest.raises(ValueError, match="clip.mp4: cannot open the video"):
        capture.read_kinematics(tmp_path / "clip.mp4")
    with pytest.raises(ValueError, match="no such file"):
        capture.read_kinematics(tmp_path / "missing.mov")


# -- real footage -------------------------------------------------------------------------------
def test_demo_video_pose_found_and_knee_in_range(demo_keypoints):
    vk = demo_keypoints
    assert vk.frames == 230 and vk.size == (1768, 994) and vk.fps == pytest.approx(30.0)
    assert vk.found.mean() >= 0.95
    person = vk.subject()
    assert vk.side_view(person) < 0.35  # the side-view walker, not the man facing the camera
    kin, frame = kinematics_from_keypoints(vk)
    knee = np.degrees(kin.q[:, 1])
    assert len(kin.time) >= 90  # three seconds of walking
    assert knee.min() > -10.0 and knee.max() < 120.0, (knee.min(), knee.max())
    assert knee.max() - knee.min() > 30.0  # she walks: the knee flexes in swing
    hip = np.degrees(kin.q[:, 2])
    assert hip.min() > -45.0 and hip.max() < 90.0
    assert frame.facing == -1.0  # she walks towards image-left
    assert kin.confidence.mean() > 0.7
