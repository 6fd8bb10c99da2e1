"""Sagittal angles from 3D keypoints (capture.world): any view, side choice, quality, refusal."""

import dataclasses
import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from muscleplan import demo, pipeline, retarget, sim
from muscleplan.capture import kinematics, pose, video
from muscleplan.cli import main as cli
from muscleplan.errors import InputError

DATA = Path(__file__).parent / "data" / "opencap-squat"


def _subject_3d(view_deg: float, *, frames_q=None):
    """BlazePose-style keypoints of the built-in squat on the ``paper`` body, both legs 0.1 m to
    either side, turned so the medio-lateral axis is ``view_deg`` from the camera's optical axis
    (0: a side view, 90: frontal): world points (hip-centred, camera axes x right, y down, z away)
    and their orthographic image (2 px/cm)."""
    model = sim.preset("paper")
    t, q, _ = demo.expert_squat()
    if frames_q is not None:
        q = frames_q
    kin = sim.kinematics(model, q)
    joints = kin.joint_pos  # (T, 4, 2): ankle, knee, hip, lumbar; (forward, up)
    chest = kin.body_pos[:, list(model.body_names).index("chest")]
    shoulder = joints[:, 3] + 2.0 * (chest - joints[:, 3])
    head = kin.body_pos[:, list(model.body_names).index("head")]
    sag = {"ankle": joints[:, 0], "knee": joints[:, 1], "hip": joints[:, 2], "shoulder": shoulder, "ear": head}
    floor = np.zeros_like(joints[:, 0])
    sag["heel"] = floor + (model.heel_x, 0.0)
    sag["foot_index"] = floor + (model.toe_x, 0.0)
    theta = np.radians(view_deg)
    forward = np.array([np.cos(theta), 0.0, np.sin(theta)])
    left = np.array([-np.sin(theta), 0.0, np.cos(theta)])
    up = np.array([0.0, -1.0, 0.0])
    names = pose.BLAZEPOSE_NAMES
    world = np.full((len(q), len(names), 3), np.nan)
    for stem, xy in sag.items():
        width = {"shoulder": 0.18, "ear": 0.07}.get(stem, 0.10)
        for side, sign in (("left", 1.0), ("right", -1.0)):
            name = f"{side}_{stem}"
            world[:, names.index(name)] = xy[:, :1] * forward + xy[:, 1:] * up + sign * width * left
    mid_hip = 0.5 * (world[:, names.index("left_hip")] + world[:, names.index("right_hip")])
    image = (world[..., :2] - mid_hip[:, None, :2] * 0) * 200.0 + np.array([640.0, 100.0 + 200.0 * 1.8])
    world = world - mid_hip[:, None]
    nose = names.index("nose")
    world[:, nose] = world[:, names.index("left_ear")] + 0.1 * forward
    image[:, nose] = image[:, names.index("left_ear")]
    conf = np.ones((1, len(q), len(names)))
    vk = pose.VideoKeypoints("synthetic.mp4", 100.0, (1280, 720), names, image[None], conf, (0,), {}, world[None])

    def tilt(a, b):
        d = sag[b] - sag[a]
        return np.arctan2(d[:, 0], d[:, 1])

    # what keypoints measure: ankle, knee, and the trunk-thigh angle (one trunk segment)
    expected = np.column_stack([q[:, 0], q[:, 1], tilt("hip", "shoulder") - tilt("knee", "hip")])
    return vk, expected


@pytest.mark.parametrize("view", [0.0, 30.0, 60.0])
def test_3d_angles_do_not_depend_on_the_view(view):
    vk, q = _subject_3d(view)
    # the geometry alone: the balance prior (balance_lean) would lean this squat's bottom by up to 4.4 deg
    kin, _ = video.kinematics_from_keypoints(vk, method="3d", height_m=1.70, balance=False)
    quality = kin.video["quality"]
    assert quality["view_angle_deg"] == pytest.approx(view, abs=1.0)
    trunk_thigh = kin.q[:, 2] + kin.q[:, 3]  # hip + lumbar: split by the lumbo-pelvic rhythm
    error = np.degrees(np.abs(np.column_stack([kin.q[:, :2], trunk_thigh]) - q[: len(kin.q)]))
    inner = slice(20, -20)  # away from the low-pass filter's ends
    # ankle, knee and the trunk-thigh angle within 3 deg at every frame
    assert error[inner].max() < 3.0, error[inner].max(axis=0)
    assert kin.q[:, 3] == pytest.approx(0.25 * trunk_thigh, abs=1e-9)
    assert "1:3" in quality["trunk"] and "Tully" in quality["trunk"]


def test_a_walk_filmed_for_the_3d_method_is_not_leaned():
    """The 3D method holds the ankle still (world landmarks are hip-centred), so the balance
    prior (``balance_lean``) reads how far the ankle travels off the image: the built-in squat
    filmed 30 deg off the side is leaned, the same keypoints drifting 1 m across the image (a
    walk's feet, 2 px/cm) are not."""
    vk, _ = _subject_3d(30.0)
    kin, _ = video.kinematics_from_keypoints(vk, method="3d", height_m=1.70)
    assert kin.video["quality"]["balance_lean"]["on_feet_s"] > 1.0
    drift = np.linspace(0.0, 200.0, vk.xy.shape[1])[None, :, None, None] * np.array([1.0, 0.0])
    walking = dataclasses.replace(vk, xy=vk.xy + drift)
    kin, _ = video.kinematics_from_keypoints(walking, method="3d", height_m=1.70)
    assert "balance_lean" not in kin.video["quality"]


def test_image_heights_undo_the_3d_points_compressed_depth():
    """Monocular 3D points lose depth. With the world points' depth (the camera's z) shrunk to 60%
    about the hips, 60 deg from the side (about what BlazePose does to the OpenCap clip's trunk
    lean), the 3D tilts alone are up to 8/14/19 deg off at ankle/knee/trunk-thigh; with the image
    heights (``capture.world.fuse_tilt``) 2.1/2.9/6.1 deg at most (RMS 1.7/2.3/4.5)."""
    from muscleplan.capture import world as w3d

    vk, q = _subject_3d(60.0)
    squashed = vk.world.copy()
    squashed[..., 2] *= 0.6
    vk = dataclasses.replace(vk, world=squashed)
    inner = slice(20, -20)
    kin, _ = video.kinematics_from_keypoints(vk, method="3d", height_m=1.70)
    fused = np.column_stack([kin.q[:, :2], kin.q[:, 2] + kin.q[:, 3]])
    error = np.degrees(np.abs(fused - q[: len(kin.q)]))[inner]
    # the same points without the image: the 3D tilts alone
    points, _ = w3d.sagittal_points(squashed[0], vk.names, "right", vk.fps)
    alone = kinematics.kinematics_from_points(np.arange(len(q)) / vk.fps, points, cutoff_hz=None, lumbar_share=0.0)
    off = np.degrees(np.abs(alone.q[:, :3] - q))[inner]
    assert np.all(off.max(axis=0) > 7.0), off.max(axis=0)
    assert np.all(error.max(axis=0) < 0.4 * off.max(axis=0)), (error.max(axis=0), off.max(axis=0))
    assert np.sqrt(np.mean(error**2, axis=0)).max() < 5.0


def test_view_angle_picks_the_method_and_the_2d_method_shrinks_an_oblique_knee():
    side, _ = _subject_3d(0.0)
    oblique, q = _subject_3d(60.0)
    k_side, _ = video.kinematics_from_keypoints(side)
    k_auto, _ = video.kinematics_from_keypoints(oblique)
    k_2d, _ = video.kinematics_from_keypoints(oblique, method="2d")
    assert k_side.video["quality"]["method"].startswith("2D")
    assert k_auto.video["quality"]["method"].startswith("3D")
    knee = np.degrees(q[:, 1]).max()
    assert np.degrees(k_auto.q[:, 1]).max() == pytest.approx(knee, abs=3.0)
    assert np.degrees(k_2d.q[:, 1]).max() < knee - 10  # foreshortened in the image


def _run_on(kin, monkeypatch, tmp_path, *options) -> int:
    """`muscleplan run` on a video whose capture gives ``kin`` (the reader is replaced)."""
    monkeypatch.setattr("muscleplan.capture.read_kinematics", lambda *a, **k: kin)
    clip = tmp_path / "clip.mp4"
    clip.write_bytes(b"")
    return cli.main(["run", str(clip), *options])


def test_frontal_view_is_not_plannable_and_run_refuses_it(monkeypatch, tmp_path, capsys):
    frontal, _ = _subject_3d(88.0)
    kin, _ = video.kinematics_from_keypoints(frontal)
    quality = kin.video["quality"]
    assert not quality["plannable"] and "filmed from the front" in quality["problem"]
    out = tmp_path / "never"
    assert _run_on(kin, monkeypatch, tmp_path, "--out", str(out)) == 2
    err = capsys.readouterr().err
    assert "capture quality:" in err and "NOT PLANNABLE" in err and "Film from the side" in err
    assert "--force plans anyway" in err and not out.exists()


def test_implausible_angles_split_the_clip():
    """A stretch where the keypoints bend the knee 60 deg backwards (lengths intact, so no length
    jump gives it away) is not used: the clip is split there, the longer plausible part is
    planned, and the quality block gives the implausible times. (2D keypoints of a side view:
    they give the knee's sign; the 3D method's knee is the unsigned angle of a hinge.)"""
    t, q, _ = demo.expert_squat()
    bad = q.copy()
    bad[20:40, 1] = np.radians(-60.0)  # knee hyperextended by 60 deg: no body does that
    vk, _ = _subject_3d(0.0, frames_q=bad)
    kin, frame = video.kinematics_from_keypoints(vk, method="2d", height_m=1.70)
    assert np.all(np.degrees(kin.q[:, 1]) >= -30.0)
    spans = kin.video["quality"]["implausible_s"]
    assert spans and spans[0][0] <= t[20] + 0.05 and spans[-1][1] >= t[39]
    assert frame.first_frame >= 40 and len(kin.time) > 0.6 * len(t)  # the part after the bad stretch
    assert "angles plausible" in kin.video["quality"]["frames"]["dropped_why"]
    assert any("angles outside what a body does" in n for n in kin.notes)
    # everywhere implausible: an error naming the joint
    worse = q.copy()
    worse[:, 1] = np.radians(-60.0)
    vk, _ = _subject_3d(0.0, frames_q=worse)
    with pytest.raises(ValueError, match="knee angle"):
        video.kinematics_from_keypoints(vk, method="2d", height_m=1.70)


def test_expert_height_sets_the_experts_stature():
    vk, _ = _subject_3d(45.0)
    for height in (1.55, 1.85):
        kin, _ = video.kinematics_from_keypoints(vk, height_m=height)
        targets = pipeline.retarget_kinematics(kin, source="synthetic.mp4")
        assert targets.expert_profile["user"]["height_m"] == pytest.approx(height, abs=0.02)
        assert kin.video["quality"]["expert_height_m"] == {
            "value": height, "from": "given", "segments": "3D landmark lengths (not foreshortened)"
        }  # fmt: skip


@pytest.fixture(scope="module")
def opencap(pose_cache):
    from muscleplan.capture import models

    paths = models.pose_model_paths(pose_cache)
    model = pose.BlazePose(paths["pose_detection"], paths["pose_landmark_full"])
    kin, frame, vk = video.read_video(DATA / "video.mp4", height_m=1.65, model=model)
    return kin, frame


def _truth_at(kin, frame, column):
    truth = pd.read_csv(DATA / "mocap_angles.csv")
    start = frame.first_frame / frame.fps
    # the clocks agree within about 0.02-0.08 s; 0.02 s is the knee's best lag
    return np.interp(kin.time + start - 0.02, truth["time_s"], truth[column])


def test_opencap_oblique_phone_clip_against_mocap(opencap):
    """The real oblique phone clip with marker mocap as truth, automatic settings."""
    kin, frame = opencap
    quality = kin.video["quality"]
    assert quality["method"].startswith("3D") and 45 < quality["view_angle_deg"] < 70  # oblique
    side = quality["side"]["used"]
    # the better-resolved leg (BlazePose's right); by the image it is the farther one
    assert side == "right"
    deg = np.degrees(kin.q)
    rms = lambda a, b: float(np.sqrt(np.mean((a - b) ** 2)))  # noqa: E731
    knee = _truth_at(kin, frame, "knee_flexion_r_deg")
    # measured: knee 5.5 deg RMS (6.7 from the 3D points alone; the 2D method: 14.8 on this leg, 26 on
    # the other), trunk-thigh 6.8 (16.7 from the 3D points alone: their depth is compressed)
    assert rms(deg[:, 1], knee) < 6.5
    assert abs(deg[:, 1].max() - knee.max()) < 10.0  # 108 vs 104
    trunk_thigh = _truth_at(kin, frame, "trunk_thigh_r_deg")
    assert rms(deg[:, 2] + deg[:, 3], trunk_thigh) < 7.5
    ankle = _truth_at(kin, frame, "ankle_dorsiflexion_r_deg")
    # on its feet the body is leaned about the ankle towards where people hold the COM over the
    # foot (capture.kinematics.balance_lean): standing still the captured ankle was 10.2 deg forward
    # of the mocap's (the COM 18 cm in front of the ankle); ankle 6.9 -> 2.4 deg RMS (3.9 with the
    # prior on standing frames alone), the standing ankle 1.1 deg from the mocap's on average
    lean = quality["balance_lean"]
    assert abs(lean["com_after_m"] - kinematics.QUIET_STANDING_COM_M) < 0.01 and lean["largest_lean_deg"] < -8.0
    assert rms(deg[:, 0], ankle) < 3.0
    standing = knee < 15.0
    assert abs(np.mean(deg[standing, 0] - ankle[standing])) < 2.5
    # hip (pelvis-femur) and lumbar from the trunk-thigh angle by sit-to-stand's 1:3 rhythm (Tully
    # et al. 2005, read_video's default): 10.4 and 6.0 deg RMS, the hip 12 deg low at the bottom,
    # where this subject's lumbar share is 0.19; with one rigid trunk it would be 12.1
    hip = _truth_at(kin, frame, "hip_flexion_r_deg")
    lumbar = _truth_at(kin, frame, "lumbar_flexion_deg")
    assert rms(deg[:, 2], hip) < 11.0
    assert rms(deg[:, 3], lumbar) < 7.0
    # as `muscleplan run` splits it, by the movement found (squats: McKean et al. 2010's
    # 19.3 deg of lumbar flexion at the deepest trunk-thigh flexion): hip 6.7, lumbar 6.1 deg RMS
    squats = pipeline.trunk_by_movement(kin, sim.preset("paper"))
    assert "McKean" in squats.video["quality"]["trunk"] and "squats" in squats.video["quality"]["trunk"]
    split = np.degrees(squats.q)
    np.testing.assert_allclose(split[:, 2] + split[:, 3], deg[:, 2] + deg[:, 3], atol=1e-9)
    assert abs(split[:, 3].max() - kinematics.SQUAT_LUMBAR_DEG) < 1e-6
    assert rms(split[:, 2], hip) < 8.0  # the target
    assert rms(split[:, 3], lumbar) < 7.0


class _Nobody:
    names = pose.BLAZEPOSE_NAMES

    def reset(self):
        pass

    def __call__(self, frame):
        return []


def test_scene_cuts_are_found_in_the_video(tmp_path):
    """Frame-to-frame colour histograms: a moving object keeps them, a cut to another shot does not."""
    from muscleplan.report import Mp4Writer

    rng = np.random.default_rng(3)
    path = tmp_path / "cut.mp4"
    writer = Mp4Writer(path, 25.0, (320, 240))
    room = np.full((240, 320, 3), (40, 120, 200), np.uint8)
    street = rng.integers(0, 255, (240, 320, 3), dtype=np.uint8)
    for f in range(40):
        image = (room if f < 23 else street).copy()
        x = 10 + 5 * (f % 23)
        image[100:140, x : x + 40] = 255  # something moving within each shot
        writer.write(image)
    writer.close()
    vk = pose.video_keypoints(path, _Nobody())
    assert vk.cuts == (23,)


def test_a_cut_to_another_view_splits_the_clip():
    side, expected = _subject_3d(0.0)
    front, _ = _subject_3d(88.0)
    cut = 150

    def join(a, b):
        return np.concatenate([a[:, :cut], b[:, cut:]], axis=1)

    vk = pose.VideoKeypoints(
        side.path, side.fps, side.size, side.names, join(side.xy, front.xy),
        join(side.confidence, front.confidence), side.people, {}, join(side.world, front.world), (cut,),
    )  # fmt: skip
    kin, frame = video.kinematics_from_keypoints(vk)
    quality = kin.video["quality"]
    assert quality["frames"]["used"] == [0, cut - 1] and frame.first_frame == 0
    assert quality["scene_cuts_s"] == [1.5] and quality["frames"]["dropped_s"][0][0] == 1.5
    assert quality["plannable"] and quality["view_angle_deg"] < 5  # the side-view shot is used
    assert any("not used: 1.50..3.01 s" in n for n in kin.notes)
    # the side-view shot is chosen even when it is the shorter one; a clip frontal in every shot is refused
    late = pose.VideoKeypoints(
        side.path, side.fps, side.size, side.names, join(front.xy, side.xy), join(front.confidence, side.confidence),
        side.people, {}, join(front.world, side.world), (cut + 40,),
    )  # fmt: skip
    quality = video.kinematics_from_keypoints(late)[0].video["quality"]
    assert quality["frames"]["used"][0] == cut + 40 and quality["plannable"]
    only_front = dataclasses.replace(front, cuts=(cut,))
    quality = video.kinematics_from_keypoints(only_front)[0].video["quality"]
    assert not quality["plannable"] and "filmed from the front" in quality["problem"]


def test_video_cut_mid_movement_is_refused_with_advice(monkeypatch, tmp_path, capsys):
    """A clip that ends at the bottom of the squat holds less than a whole movement: `run` exits 2
    saying what to film, writes nothing, and plans it with --force; the whole squat passes."""
    t, q, _ = demo.expert_squat()
    half = len(t) // 2 + 1  # standing -> the lowest point
    assert retarget.movement_in_view(t[:half], q[:half], sim.preset("paper")).startswith(
        "less than a whole movement is in view: the recording ends at its lowest point"
    )
    assert "starts at its lowest point" in retarget.movement_in_view(t[half - 1 :], q[half - 1 :], sim.preset("paper"))
    assert retarget.movement_in_view(t, q, sim.preset("paper")) is None
    small = np.radians([5.0, 10.0, 10.0, 5.0]) * np.sin(np.linspace(0, np.pi / 2, 100))[:, None]
    assert retarget.movement_in_view(np.arange(100) / 100.0, small, sim.preset("paper")) is None  # a small sway
    cut, _ = _subject_3d(0.0, frames_q=q[:half])
    kin, _ = video.kinematics_from_keypoints(cut)
    out = tmp_path / "never"
    assert _run_on(kin, monkeypatch, tmp_path, "--out", str(out)) == 2
    err = capsys.readouterr().err
    assert "less than a whole movement is in view" in err and "film the whole movement" in err
    assert "--force plans anyway" in err and not out.exists()
    forced = tmp_path / "forced"
    assert _run_on(kin, monkeypatch, tmp_path, "--out", str(forced), "--force", "--max-expansions", "50") in (0, 3)
    summary = json.loads((forced / "plan.json").read_text())
    assert "less than a whole movement" in summary["inputs"]["capture_quality"]["problem"]


def test_image_tilt_and_its_fusion_with_the_3d_tilt():
    """``image_tilt``: arccos of the image height over the upright height, None when the 3D
    points never show the segment upright; ``fuse_tilt``: the 3D tilt near the vertical (and
    continuous through it), the image's where the segment leans."""
    from muscleplan.capture import world as w3d

    theta = np.radians(np.linspace(-10.0, 80.0, 91))
    length = 120.0  # px
    top = np.stack([length * np.sin(theta), np.zeros_like(theta)], 1)
    bottom = np.stack([np.zeros_like(theta), length * np.cos(theta)], 1)
    image = w3d.image_tilt(top, bottom, theta)
    np.testing.assert_allclose(image[theta > np.radians(15)], np.abs(theta[theta > np.radians(15)]), atol=1e-3)
    # a clip that never shows the segment upright (its tallest frames lean 30 deg or more): no image tilt
    assert w3d.image_tilt(top[40:], bottom[40:], theta[40:]) is None
    squashed = 0.6 * theta  # a 3D estimate that leans too little
    fused = w3d.fuse_tilt(squashed, image)
    assert fused[np.argmin(np.abs(theta))] == pytest.approx(squashed[np.argmin(np.abs(theta))], abs=1e-6)
    lean = theta > np.radians(45)
    assert np.all(np.abs(fused[lean] - theta[lean]) < 0.1 * np.abs(squashed[lean] - theta[lean]))
    assert np.max(np.abs(np.diff(fused))) < 2.5 * np.max(np.abs(np.diff(theta)))  # no jump through 0
    assert w3d.fuse_tilt(squashed, None) is squashed


def test_the_phone_clip_is_planned_at_the_experts_pace(opencap):
    """The oblique phone clip's first repetition, retargeted and planned as ``muscleplan run`` does
    it: standing still, its COM is where people stand (``balance_lean``; as captured 18 cm in
    front of the ankle, and the plan's start then held it at the toe end of the keyframe band,
    its COP pinned there for 0.6 s and then on the heel), and its ankle, which the capture takes
    to 37.7 deg, past the body's 35, is clipped 0.5 deg inside the end (clipped onto it, the
    plan passed the end by 0.04 deg and was followed only 1.15x slower: 5.7 deg RMS against the
    expert)."""
    from muscleplan import plan
    from muscleplan.plan import fidelity

    kin, _ = opencap
    model = sim.preset("paper")
    targets = pipeline.retarget_kinematics(pipeline.trunk_by_movement(kin, model), source="video.mp4", keyframes="auto")
    start = targets.keyframes[0]
    assert 0.0 < sim.whole_body_com(model, start.q[None])[0, 0] < 0.10
    assert not any(c.target == "start" for c in targets.changes)  # balanced as captured
    clipped = [c for c in targets.changes if c.target == "expert motion" and c.joint == "ankle"]
    assert clipped and "clipped to 0.5 deg inside it" in clipped[0].reason
    problem = targets.problem()
    # followed low-passed at 2 Hz, not 3.5: the keypoints' jitter (pipeline.VIDEO_SMOOTHING_HZ)
    assert problem.reference.smoothing_hz == pipeline.VIDEO_SMOOTHING_HZ
    result = plan.plan(problem)
    assert result.complete and result.feasible, result.diagnosis
    assert result.stats["search_status"].startswith("skipped")  # the expert's motion was followed
    m = fidelity.metrics(problem, result)
    assert abs(m["duration_s"] / m["expert_duration_s"] - 1.0) <= 0.2
    assert m["angle_rms_deg"] <= 5.0 and m["end_activation_excess"] <= 0.05
    # measured 15 reversals/s; with the balance prior on standing-still frames alone, 28; followed
    # at 3.5 Hz, 56 (the plan rocked heel to toe at ~2 Hz)
    assert m["activation_reversals_per_s"] <= 22.0
    # the descent on the extensors, not held from the heel by tibialis anterior: 6% of its effort
    # (19% with the prior on standing frames alone: the COM 2 cm behind the ankle, TA at 0.4)
    descent = next(v for k, v in m["activation_share"].items() if k.startswith("start->"))
    assert descent["tibialis_anterior"] <= 0.12
    with pytest.raises(InputError, match="smoothing"):
        plan.Reference(problem.reference.time, problem.reference.q, smoothing_hz=0.0)


def test_balance_lean_option_reaches_the_capture(monkeypatch, tmp_path):
    """`--balance-lean off` captures as is; by default the balance prior is on."""
    frontal, _ = _subject_3d(88.0)
    kin, _ = video.kinematics_from_keypoints(frontal)
    seen = []

    def reader(*args, **kwargs):
        seen.append(kwargs["balance_lean"])
        return kin

    monkeypatch.setattr("muscleplan.capture.read_kinematics", reader)
    clip = tmp_path / "clip.mp4"
    clip.write_bytes(b"")
    assert cli.main(["run", str(clip), "--out", str(tmp_path / "a"), "--quiet"]) == 2  # filmed from the front
    assert cli.main(["run", str(clip), "--out", str(tmp_path / "b"), "--quiet", "--balance-lean", "off"]) == 2
    assert seen == [True, False]
