"""capture: markers made by forward kinematics of a known body come back as its angles."""

import dataclasses
import math

import numpy as np
import pytest
from muscleplan import capture, demo, pipeline, sim


def marker_table(model, q, *, facing=1.0, scale=1.0):
    """Markers of ``model`` at angles q (T, 4): ankle, knee, hip, lumbar, shoulder, heel, toe."""
    kin = sim.kinematics(model, q)
    joints = kin.joint_pos
    chest = model.body_link == 3
    shoulder = joints[:, 3] + 2.0 * (kin.body_pos[:, np.flatnonzero(chest)[0]] - joints[:, 3])
    points = {
        "ankle": joints[:, 0],
        "knee": joints[:, 1],
        "hip": joints[:, 2],
        "lumbar": joints[:, 3],
        "shoulder": shoulder,
        "heel": np.tile([model.heel_x, 0.0], (len(q), 1)),
        "toe": np.tile([model.toe_x, 0.0], (len(q), 1)),
    }
    return {k: (v * np.array([facing, 1.0]) + np.array([0.37, 0.0])) * scale for k, v in points.items()}


def noisy_marker_csv(path, time, q, *, sd_mm: float = 4.0, seed: int = 7):
    """A marker CSV [mm] of the ``paper`` body at angles q with Gaussian noise of ``sd_mm`` on
    every marker but heel and toe (4 mm: about 2 px of a phone video of a body 1000 px tall)."""
    points = marker_table(sim.preset("paper"), q, scale=1000.0)
    rng = np.random.default_rng(seed)
    noisy = {k: v + rng.normal(0.0, sd_mm, v.shape) if k not in ("heel", "toe") else v for k, v in points.items()}
    write_csv(path, time, noisy, header_comment="# units: mm")
    return path


def write_angles_mot(path, time, q, title: str = "motion"):
    """An OpenSim-style .mot of the four joint angles q [rad] (T, 4) in degrees, by our names."""
    rows = "\n".join(f"{ti:.4f}\t" + "\t".join(f"{v:.6f}" for v in np.degrees(qi)) for ti, qi in zip(time, q))
    path.write_text(
        f"{title}\nversion=1\nnRows={len(time)}\nnColumns=5\ninDegrees=yes\nendheader\n"
        "time\tankle_dorsiflexion\tknee_flexion\thip_flexion\tlumbar_flexion\n" + rows + "\n"
    )
    return path


def write_csv(path, time, points, *, header_comment=None, names=None):
    names = names or {}
    cols = ["time"] + [f"{names.get(k, k)}_{a}" for k in points for a in "xy"]
    lines = ([header_comment] if header_comment else []) + [",".join(cols)]
    for i, t in enumerate(time):
        values = [f"{t:.6f}"] + ["" if np.isnan(v) else f"{v:.9f}" for k in points for v in points[k][i]]
        lines.append(",".join(values))
    path.write_text("\n".join(lines) + "\n")


@pytest.fixture(scope="module")
def squat():
    t, q, _ = demo.expert_squat(duration=3.0, rate=100.0)
    return t, q


def test_noise_free_angles_recovered(tmp_path, paper, squat):
    t, q = squat
    write_csv(tmp_path / "m.csv", t, marker_table(paper, q))
    kin = capture.read_kinematics(tmp_path / "m.csv", cutoff_hz=None)
    np.testing.assert_allclose(kin.q, q, atol=1e-6)
    np.testing.assert_allclose(kin.points["ankle"], np.tile([0.0, paper.ankle_height], (len(t), 1)), atol=1e-7)


def test_noisy_markers_with_gap(tmp_path, paper, squat, rng):
    t, q = squat
    points = {k: v + rng.normal(0.0, 0.002, v.shape) for k, v in marker_table(paper, q).items()}
    points["knee"][120:130] = np.nan  # a 10-frame gap
    write_csv(tmp_path / "m.csv", t, points)
    kin = capture.read_kinematics(tmp_path / "m.csv")  # default 6 Hz low-pass
    rms = np.degrees(np.sqrt(np.mean((kin.q - q) ** 2, axis=0)))
    assert (rms < 0.5).all(), rms
    assert (kin.confidence[120:130] == 0).all() and kin.confidence[:120].min() == 1
    assert any("knee: filled 10" in note for note in kin.notes)


def test_facing_left_equals_right_and_mm_equals_m(tmp_path, paper, squat):
    t, q = squat
    write_csv(tmp_path / "right.csv", t, marker_table(paper, q))
    write_csv(tmp_path / "left.csv", t, marker_table(paper, q, facing=-1.0))
    write_csv(tmp_path / "mm.csv", t, marker_table(paper, q, scale=1000.0), names={"ankle": "r_ankle"})
    right = capture.read_kinematics(tmp_path / "right.csv", cutoff_hz=None)
    left = capture.read_kinematics(tmp_path / "left.csv", cutoff_hz=None)
    mm = capture.read_kinematics(tmp_path / "mm.csv", cutoff_hz=None)
    np.testing.assert_allclose(left.q, right.q, atol=1e-7)  # files hold 9 decimals
    np.testing.assert_allclose(mm.q, right.q, atol=1e-7)
    assert any("flipped" in n for n in left.notes) and any("units mm (detected" in n for n in mm.notes)
    frame = mm.to_dataframe()
    assert {"time_s", "knee_flexion_deg", "knee_x_m", "thigh_com_y_m", "confidence"} <= set(frame.columns)
    assert frame["knee_flexion_deg"].max() == pytest.approx(100.0, abs=1e-4)


def _write_trc(path, t, points, *, turn_deg: float = 0.0):
    """A TRC file (mm) of sagittal ``points`` {marker name: (T, 2) x forward, y up}, the subject
    turned ``turn_deg`` about the vertical from the lab's x toward its z."""
    names = list(points)
    c, s = math.cos(math.radians(turn_deg)), math.sin(math.radians(turn_deg))
    lines = [
        f"PathFileType\t4\t(X/Y/Z)\t{path.name}",
        "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames",
        f"100\t100\t{len(t)}\t{len(names)}\tmm\t100\t1\t{len(t)}",
        "Frame#\tTime\t" + "\t\t\t".join(names),
        "\t\t" + "\t".join(f"X{i + 1}\tY{i + 1}\tZ{i + 1}" for i in range(len(names))),
    ]
    for i, ti in enumerate(t):
        cells = (f"{p[i, 0] * c:.6f}\t{p[i, 1]:.6f}\t{p[i, 0] * s:.6f}" for p in points.values())
        lines.append(f"{i + 1}\t{ti:.5f}\t" + "\t".join(cells))
    path.write_text("\n".join(lines) + "\n")


def test_trc_and_mot_readers(tmp_path, paper, squat):
    t, q = squat
    pts = {f"R.{n}": p for n, p in marker_table(paper, q, scale=1000.0).items()}
    _write_trc(tmp_path / "m.trc", t, pts)
    kin = capture.read_kinematics(tmp_path / "m.trc", cutoff_hz=None)
    np.testing.assert_allclose(kin.q, q, atol=1e-6)
    # OpenSim angles: Rajagopal names in degrees, lumbar_extension negative = flexion
    deg = np.degrees(q)
    rows = "\n".join(f"{ti:.4f}\t{a:.8f}\t{k:.8f}\t{h:.8f}\t{-lu:.8f}" for ti, (a, k, h, lu) in zip(t, deg))
    header = f"squat\nversion=1\nnRows={len(t)}\nnColumns=5\ninDegrees=yes\nendheader\n"
    (tmp_path / "a.mot").write_text(
        header + "time\tankle_angle_r\tknee_angle_r\thip_flexion_r\tlumbar_extension\n" + rows
    )
    mot = capture.read_kinematics(tmp_path / "a.mot")
    np.testing.assert_allclose(mot.q, q, atol=1e-9)
    # Moco's squatToStand stores flexion negative (chain from the foot)
    rows = "\n".join(f"{ti:.4f}\t{-k:.8f}\t{-h:.8f}\t{-a:.8f}" for ti, (a, k, h, _) in zip(t, np.radians(deg)))
    (tmp_path / "moco.sto").write_text(
        header.replace("inDegrees=yes", "inDegrees=no").replace("nColumns=5", "nColumns=4")
        + "time\tknee_angle_r\thip_flexion_r\tankle_angle_r\n"
        + rows
    )
    moco = capture.read_kinematics(tmp_path / "moco.sto")
    np.testing.assert_allclose(moco.q[:, :3], q[:, :3], atol=1e-7)
    assert any("negated" in n for n in moco.notes)
    # gait2392 stores knee flexion negative, hip flexion positive: the knee alone is negated
    rows = "\n".join(f"{ti:.4f}\t{a:.8f}\t{-k:.8f}\t{h:.8f}" for ti, (a, k, h, _) in zip(t, deg))
    (tmp_path / "gait2392.mot").write_text(
        header.replace("nColumns=5", "nColumns=4") + "time\tankle_angle_r\tknee_angle_r\thip_flexion_r\n" + rows
    )
    gait = capture.read_kinematics(tmp_path / "gait2392.mot")
    np.testing.assert_allclose(gait.q[:, :3], q[:, :3], atol=1e-7)
    assert any("knee negated" in n for n in gait.notes)


def test_trc_of_a_subject_turned_to_the_lab_axes(tmp_path, paper, squat):
    """3D markers of a subject turned 35 deg (and 120 deg) about the vertical from the lab's x:
    the sagittal plane is the knee and hip's horizontal motion about the ankle, so the angles are
    those of the subject seen from the side. (Projected on the lab's x, the axis the knee moved
    more along, the knee came out 8 deg short at the deepest pose turned 35 deg, 6 deg turned 120.)"""
    t, q = squat
    pts = {f"R.{n}": p for n, p in marker_table(paper, q, scale=1000.0).items()}
    for turn in (35.0, 120.0):
        path = tmp_path / f"turned{turn:.0f}.trc"
        _write_trc(path, t, pts, turn_deg=turn)
        kin = capture.read_kinematics(path, cutoff_hz=None)
        np.testing.assert_allclose(kin.q, q, atol=1e-5)
        said = {f"{turn:.0f} deg from x toward z", f"{turn - 180:.0f} deg from x toward z"}
        assert any(w in n for n in kin.notes for w in said), kin.notes


def test_opencap_and_openpose_marker_names(tmp_path, paper, squat):
    """OpenCap's augmented markers (r_knee_study, r_ankle_study, RHJC_study, r_calc_study, ...,
    with markers we do not use beside them) and OpenPose's video keypoints (RKnee, LAnkle,
    RBigToe: the side glued to the name) are read as our landmarks; a name that is a landmark
    whole (LUMBAR, L5) keeps its meaning."""
    t, q = squat
    pts = marker_table(paper, q, scale=1000.0)
    opencap = {"ankle": "r_ankle_study", "knee": "r_knee_study", "hip": "RHJC_study", "lumbar": "L5",
               "shoulder": "r_shoulder_study", "heel": "r_calc_study", "toe": "r_toe_study"}  # fmt: skip
    named = {opencap[k]: v for k, v in pts.items()}
    named["r_mknee_study"] = pts["knee"] + [0.0, 1.0]  # the medial knee and the pelvis: not ours
    named["r.ASIS_study"] = pts["hip"] + [80.0, 90.0]
    _write_trc(tmp_path / "opencap.trc", t, named)
    np.testing.assert_allclose(capture.read_kinematics(tmp_path / "opencap.trc", cutoff_hz=None).q, q, atol=1e-6)
    openpose = {"ankle": "RAnkle", "knee": "RKnee", "hip": "RHip", "lumbar": "LUMBAR", "shoulder": "RShoulder",
                "heel": "RHeel", "toe": "RBigToe"}  # fmt: skip
    write_csv(tmp_path / "openpose.csv", t, {openpose[k]: v for k, v in pts.items()}, header_comment="# units: mm")
    np.testing.assert_allclose(capture.read_kinematics(tmp_path / "openpose.csv", cutoff_hz=None).q, q, atol=1e-6)


def test_pelvis_markers_split_the_trunk(tmp_path, paper, squat):
    """ASIS and PSIS markers instead of a lumbar one (OpenCap's r.ASIS_study, Plug-in Gait's RASI
    and RPSI): the pelvis leans as their line does, set in OpenSim's pelvis frame (Rajagopal2016's
    RASI and RPSI about its hip centre: the line 5.9 deg below level, ASIS lower, at zero tilt),
    so hip and lumbar flexion are the pose's own, not the 1:3 rhythm's split."""
    from muscleplan.capture.kinematics import ASIS_PSIS_DEG

    assert ASIS_PSIS_DEG == pytest.approx(-5.87, abs=0.01)
    t, q = squat
    q = q.copy()
    bump = np.sin(np.pi * t / t[-1])
    q[:, 2] -= np.radians(20.0) * bump  # a trunk flexed more at the lumbar joint than the rhythm's 1:3
    q[:, 3] += np.radians(30.0) * bump
    pts = marker_table(paper, q, scale=1000.0)
    pelvis = q @ [1.0, -1.0, 1.0, 0.0]  # the pelvis link's lean
    c, s = np.cos(pelvis)[:, None], np.sin(pelvis)[:, None]
    for name, (fwd, up) in {"r.ASIS_study": (65.8, 96.6), "r.PSIS_study": (-98.7, 113.5)}.items():
        pts[name] = pts["hip"] + np.hstack([fwd * c + up * s, -fwd * s + up * c])  # mm, about the hip centre
    del pts["lumbar"]
    write_csv(tmp_path / "pelvis.csv", t, pts, header_comment="# units: mm")
    kin = capture.read_kinematics(tmp_path / "pelvis.csv", cutoff_hz=None)
    np.testing.assert_allclose(kin.q, q, atol=np.radians(0.3))  # the lumbar joint placed at PELVIS_SHARE
    assert any("ASIS and PSIS" in n for n in kin.notes)
    del pts["r.ASIS_study"], pts["r.PSIS_study"]
    write_csv(tmp_path / "none.csv", t, pts, header_comment="# units: mm")
    rhythm = capture.read_kinematics(tmp_path / "none.csv", cutoff_hz=None)
    assert np.abs(rhythm.q[:, 3] - q[:, 3]).max() > np.radians(5.0)  # what the markers are for


def test_mot_with_pelvis_tilt_is_anchored_on_the_pelvis(tmp_path, squat):
    """An IK result with ``pelvis_tilt`` (+ backward, OpenSim's right-hand turn about the
    rightward axis): the ankle is the shank's inclination that gives the pelvis its recorded tilt
    over a flat foot, -pelvis_tilt + knee - hip, whatever the recorded ankle angle says (here 5 deg
    of neutral offset plus up to 6 deg more at depth, as the real squat's), and a note says by
    how much they differ; without an ankle column the ankle comes from the tilt alone."""
    t, q = squat
    deg = np.degrees(q)
    forward = deg[:, 0] - deg[:, 1] + deg[:, 2]  # the pelvis link's lean: what its tilt records
    recorded_ankle = deg[:, 0] + 5.0 + 6.0 * deg[:, 1] / deg[:, 1].max()
    header = "squat\nversion=1\ninDegrees=yes\nendheader\n"
    rows = zip(t, -forward, recorded_ankle, deg[:, 1], deg[:, 2], -deg[:, 3])
    (tmp_path / "ik.mot").write_text(
        header
        + "time\tpelvis_tilt\tankle_angle_r\tknee_angle_r\thip_flexion_r\tlumbar_extension\n"
        + "".join("\t".join(f"{v:.8f}" for v in row) + "\n" for row in rows)
    )
    kin = capture.read_kinematics(tmp_path / "ik.mot")
    np.testing.assert_allclose(kin.q, q, atol=1e-9)
    note = next(n for n in kin.notes if "pelvis_tilt" in n)
    assert "differs by" in note and "-11.0 deg at most" in note, note
    (tmp_path / "no_ankle.mot").write_text(
        header
        + "time\tpelvis_tilt\tknee_angle_r\thip_flexion_r\n"
        + "".join(f"{ti:.4f}\t{-f:.8f}\t{k:.8f}\t{h:.8f}\n" for ti, f, k, h in zip(t, forward, deg[:, 1], deg[:, 2]))
    )
    np.testing.assert_allclose(capture.read_kinematics(tmp_path / "no_ankle.mot").q[:, :3], q[:, :3], atol=1e-7)
    # a subject facing the lab's -z (pelvis_rotation 90 deg) leans forward in pelvis_list
    (tmp_path / "turned.mot").write_text(
        header
        + "time\tpelvis_tilt\tpelvis_list\tpelvis_rotation\tknee_angle_r\thip_flexion_r\n"
        + "".join(f"{ti:.4f}\t0\t{-f:.8f}\t90\t{k:.8f}\t{h:.8f}\n" for ti, f, k, h in zip(t, forward, *deg[:, 1:3].T))
    )
    np.testing.assert_allclose(capture.read_kinematics(tmp_path / "turned.mot").q[:, :3], q[:, :3], atol=1e-7)
    assert "not flat" not in note
    # a recorded ankle far from the chain's (feet off the floor: walking, heels raised) is said to be
    lifted = (
        header
        + "time\tpelvis_tilt\tankle_angle_r\tknee_angle_r\thip_flexion_r\n"
        + "".join(
            f"{ti:.4f}\t{-f:.8f}\t{a - 25.0 * np.sin(ti * 6.0):.8f}\t{k:.8f}\t{h:.8f}\n"
            for ti, f, a, k, h in zip(t, forward, deg[:, 0], deg[:, 1], deg[:, 2])
        )
    )
    (tmp_path / "lifted.mot").write_text(lifted)
    assert any("not flat on the floor" in n for n in capture.read_kinematics(tmp_path / "lifted.mot").notes)


def test_pelvis_lean_agrees_with_opensims_pelvis_joint():
    """``pelvis_lean`` against the pelvis's up and forward axes in the ground frame that OpenSim
    4.6 gives for LaiUhlrich2022 (OpenCap's model) at three sets of pelvis angles (tilt, list,
    rotation [rad]): the lean is the up axis's angle from the vertical towards the heading."""
    from muscleplan.capture.readers import pelvis_lean

    opensim = {  # (tilt, list, rotation): (up, forward) from Body.findStationLocationInGround
        (0.3, 0.0, 0.0): ((-0.2955, 0.9553, 0.0), (0.9553, 0.2955, 0.0)),
        (0.2, 0.1, 1.2): ((-0.1977, 0.9752, 0.0998), (0.3366, 0.1632, -0.9274)),
        (-0.5, 0.2, -2.0): ((0.4699, 0.8601, 0.1987), (-0.4518, 0.041, 0.8912)),
    }
    for angles, (up, forward) in opensim.items():
        heading = np.array([forward[0], forward[2]]) / np.hypot(forward[0], forward[2])
        lean = np.arctan2(up[0] * heading[0] + up[2] * heading[1], up[1])
        assert float(pelvis_lean(*angles)) == pytest.approx(lean, abs=2e-4), angles
    assert float(pelvis_lean(0.3)) == pytest.approx(-0.3)


def _csv(tmp_path, text, name="bad.csv"):
    path = tmp_path / name
    path.write_text(text)
    return path


BAD = {
    "empty file": ("", r"empty marker file"),
    "no data": ("time,ankle_x,ankle_y\n", r"no data rows"),
    "no time": ("t0,ankle_x\n1,2\n", r"no 'time' column"),
    "time goes back": (
        "time,ankle_x,ankle_y,knee_x,knee_y,hip_x,hip_y,shoulder_x,shoulder_y\n"
        "0,0,0.1,0,0.5,0,0.9,0,1.4\n0.02,0,0.1,0,0.5,0,0.9,0,1.4\n0.01,0,0.1,0,0.5,0,0.9,0,1.4\n",
        r"column 'time' is not strictly increasing: row 3 has 0.01",
    ),
    "duplicated column": ("time,ankle_x,ankle_x\n0,1,2\n", r"column 'ankle_x' appears twice"),
    "all-NaN marker": (
        "time,ankle_x,ankle_y,knee_x,knee_y,hip_x,hip_y,shoulder_x,shoulder_y\n"
        "0,,,0,0.5,0,0.9,0,1.4\n0.01,,,0,0.5,0,0.9,0,1.4\n",
        r"marker 'ankle': every sample is missing",
    ),
    "missing marker": (
        "time,ankle_x,ankle_y,knee_x,knee_y\n0,0,0.1,0,0.5\n0.01,0,0.1,0,0.5\n",
        r"missing marker\(s\) \['hip', 'shoulder'\]",
    ),
    "unknown units": (
        "# units: furlong\ntime,ankle_x,ankle_y,knee_x,knee_y,hip_x,hip_y,shoulder_x,shoulder_y\n"
        "0,0,0.1,0,0.5,0,0.9,0,1.4\n",
        r"units 'furlong'",
    ),
    "not a number": (
        "time,ankle_x,ankle_y,knee_x,knee_y,hip_x,hip_y,shoulder_x,shoulder_y\n0,0,abc,0,0.5,0,0.9,0,1.4\n",
        r"row 2, column 'ankle_y': 'abc' is not a number",
    ),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_marker_csv_is_a_clear_error(tmp_path, case):
    text, pattern = BAD[case]
    path = _csv(tmp_path, text)
    with pytest.raises(ValueError, match=pattern) as info:
        capture.read_kinematics(path)
    assert str(path) in str(info.value)


def test_other_bad_inputs(tmp_path):
    with pytest.raises(ValueError, match="no such file"):
        capture.read_kinematics(tmp_path / "nothing.csv")
    with pytest.raises(ValueError, match="clip.mp4: cannot open the video"):
        capture.read_kinematics(_csv(tmp_path, "x", "clip.mp4"))
    with pytest.raises(ValueError, match="unknown input type '.xyz'"):
        capture.read_kinematics(_csv(tmp_path, "x", "data.xyz"))
    with pytest.raises(ValueError, match="no 'endheader'"):
        capture.read_kinematics(_csv(tmp_path, "time\tknee_angle_r\n0\t1\n", "a.mot"))
    with pytest.raises(ValueError, match="inDegrees"):
        capture.read_kinematics(_csv(tmp_path, "x\nendheader\ntime\tknee_angle_r\n0\t1\n", "b.mot"))
    with pytest.raises(ValueError, match="not a TRC file"):
        capture.read_kinematics(_csv(tmp_path, "hello\n1\n2\n3\n4\n5\n", "c.trc"))


def test_trunk_without_a_lumbar_marker_is_split_by_the_lumbo_pelvic_rhythm(paper):
    """Hip and shoulder markers give the trunk-thigh angle only: a quarter of it becomes lumbar
    flexion and the rest hip flexion (Tully et al. 2005's 1:3), or, with ``lumbar_share=0``, one
    rigid trunk; a lumbar marker, when there is one, is used instead."""
    from muscleplan.capture.kinematics import LUMBAR_SHARE, kinematics_from_points
    from muscleplan.errors import InputError

    t, q, _ = demo.expert_squat(duration=2.0, rate=50.0)
    points = marker_table(paper, q)
    with_lumbar = kinematics_from_points(t, points, cutoff_hz=None)
    assert not any("lumbar marker" in n for n in with_lumbar.notes)
    del points["lumbar"]
    split = kinematics_from_points(t, points, cutoff_hz=None)
    rigid = kinematics_from_points(t, points, cutoff_hz=None, lumbar_share=0.0)
    trunk_thigh = rigid.q[:, 2]
    assert np.all(rigid.q[:, 3] == 0.0) and any("one segment" in n for n in rigid.notes)
    np.testing.assert_allclose(split.q[:, :2], rigid.q[:, :2], atol=1e-12)
    np.testing.assert_allclose(split.q[:, 3], LUMBAR_SHARE * trunk_thigh, atol=1e-12)
    np.testing.assert_allclose(split.q[:, 2], (1 - LUMBAR_SHARE) * trunk_thigh, atol=1e-12)
    assert LUMBAR_SHARE == 0.25 and any("1:3" in n and "Tully" in n for n in split.notes)
    assert np.degrees(split.q[:, 3]).max() > 20.0  # the squat's trunk-thigh angle is about 100 deg
    numpy_share = kinematics_from_points(t, points, cutoff_hz=None, lumbar_share=np.float32(0.25))
    np.testing.assert_allclose(numpy_share.q, split.q, atol=1e-7)
    for bad in (1.0, -0.1, float("nan")):
        with pytest.raises(InputError, match="lumbar share"):
            kinematics_from_points(t, points, cutoff_hz=None, lumbar_share=bad)


def test_read_kinematics_splits_the_trunk_by_the_movement(paper, tmp_path):
    """Without a lumbar marker and without ``lumbar_share`` (what ``muscleplan run`` does:
    ``pipeline.trunk_by_movement`` after ``read_kinematics``), the trunk-thigh flexion is split by
    the movement found: squats get McKean et al.'s 19.3 deg of lumbar
    flexion at their deepest trunk-thigh flexion (the rest hip flexion, the sum unchanged), a rise
    from a seat keeps Tully et al.'s 1:3 (measured in sit-to-stand), and a given share is used as
    given."""
    from muscleplan.capture.kinematics import LUMBAR_SHARE, SQUAT_LUMBAR_DEG

    def markers(name, q, t):
        points = marker_table(paper, q, scale=1000.0)
        del points["lumbar"]
        path = tmp_path / name
        write_csv(path, t, points, header_comment="# units: mm")
        return path

    t, q, _ = demo.expert_squat()
    squat = markers("squat.csv", q, t)
    auto = pipeline.trunk_by_movement(capture.read_kinematics(squat), paper)
    fixed = capture.read_kinematics(squat, lumbar_share=LUMBAR_SHARE)
    np.testing.assert_allclose(auto.q[:, 2] + auto.q[:, 3], fixed.q[:, 2] + fixed.q[:, 3], atol=1e-12)
    np.testing.assert_allclose(auto.q[:, :2], fixed.q[:, :2], atol=1e-12)
    assert np.degrees(auto.q[:, 3]).max() == pytest.approx(SQUAT_LUMBAR_DEG, abs=1e-9)
    assert np.degrees(fixed.q[:, 3]).max() > 24.0  # 1:3 of the squat's ~100 deg
    assert any("McKean" in n and "squats" in n for n in auto.notes)
    assert any("Tully" in n for n in fixed.notes) and not any("McKean" in n for n in fixed.notes)
    t, q, _ = demo.expert_sit_to_stand()
    rise = pipeline.trunk_by_movement(capture.read_kinematics(markers("rise.csv", q, t)), paper)
    trunk_thigh = rise.q[:, 2] + rise.q[:, 3]
    np.testing.assert_allclose(rise.q[:, 3], LUMBAR_SHARE * trunk_thigh, atol=1e-12)
    assert any("Tully" in n for n in rise.notes)


@pytest.mark.parametrize(("rate", "cutoff"), [(30.0, 6.0), (60.0, 1.0), (100.0, 12.0), (240.0, 45.0)])
def test_lowpass_is_scipys_zero_lag_butterworth(rng, rate, cutoff):
    """The capture stage's own filter (written out so that it needs no ``scipy.signal``) against
    ``scipy.signal.filtfilt`` of the same 2nd-order Butterworth, columns of random walks."""
    import scipy.signal
    from muscleplan.capture.kinematics import lowpass

    x = np.cumsum(rng.normal(size=(230, 4, 3)), axis=0)
    b, a = scipy.signal.butter(2, cutoff / (0.5 * rate))
    reference = scipy.signal.filtfilt(b, a, x, axis=0)
    np.testing.assert_allclose(lowpass(x, rate, cutoff), reference, rtol=0, atol=1e-12 * np.abs(x).max())
    still = np.full((40, 2), 0.3)  # a constant passes unchanged (each pass starts at rest)
    np.testing.assert_allclose(lowpass(still, rate, cutoff), still, atol=1e-14)
    short = x[:15]  # too short to filter: returned as it is
    assert lowpass(short, rate, cutoff) is short


def _stand_squat_stand(paper, lean_deg: float = 0.0):
    """1 s standing (the demo's stance), a 2 s squat, 1 s standing, as joint-angle kinematics;
    ``lean_deg``: the whole body leaned forward about the ankle by that much while standing (a
    camera's error), fading out over the squat's first and last 0.4 s."""
    from muscleplan.capture import kinematics

    t = np.arange(0.0, 4.0, 0.01)
    phase = np.clip((t - 1.0) / 2.0, 0.0, 1.0)
    depth = 0.5 * (1 - np.cos(2 * np.pi * phase))
    q = np.radians(demo.STANCE_DEG + depth[:, None] * np.array([25.0, 90.0, 80.0, 15.0]))
    kin = capture.kinematics_from_angles(t, q, paper)
    upright = np.clip(1.0 - np.minimum(np.abs(t - 1.0), np.abs(t - 3.0)) / 0.4, 0.0, 1.0)
    upright[(t < 1.0) | (t > 3.0)] = 1.0
    return kinematics.leaned_about_ankle(kin, np.radians(lean_deg) * upright), kin


def test_the_body_on_its_feet_is_leaned_to_where_people_hold_the_com(paper):
    """``balance_lean``: a capture that leans the standing body 10 deg forward about the ankle
    (its COM 19 cm in front of it, where people hold it 3-6 cm) is leaned back there; the knee,
    hip and lumbar angles are untouched. A recording whose COM is where people hold it keeps its
    ankle angle within 2 deg, a deep squat included (its COM 2-4 cm in front of the ankle), and a
    sit-to-stand's seated stretch (the COM 15 cm behind the ankle, the thighs horizontal: a seat
    holds it) is not leaned at all, nor is a recording whose feet travel (walking)."""
    from muscleplan.capture import kinematics

    leaned, truth = _stand_squat_stand(paper, 10.0)
    standing = slice(0, 80)
    ahead = lambda k: k.body_com[:, 0] - k.points["ankle"][:, 0]  # noqa: E731
    assert ahead(leaned)[standing].min() > 0.15 and 0.03 < ahead(truth)[standing].max() < 0.06
    lean, info = kinematics.balance_lean(leaned, 8.0)
    fixed = kinematics.leaned_about_ankle(leaned, lean)
    np.testing.assert_allclose(fixed.q[:, 1:], truth.q[:, 1:], atol=1e-12)
    assert info["com_before_m"] > 0.15 and abs(info["com_after_m"] - kinematics.QUIET_STANDING_COM_M) < 0.01
    assert np.all(np.abs(ahead(fixed)[standing] - kinematics.QUIET_STANDING_COM_M) < 0.01)
    error = np.degrees(np.abs(fixed.q[:, 0] - truth.q[:, 0]))
    assert error[standing].max() < 2.0 and error[150:250].max() < 2.0  # the deep squat too
    np.testing.assert_allclose(fixed.body_com[:, 1], leaned.body_com[:, 1], atol=0.02)  # a turn, not a lift
    lean, info = kinematics.balance_lean(truth, 8.0)
    assert np.degrees(np.abs(lean)).max() < 2.0 and abs(info["com_after_m"] - info["com_before_m"]) < 0.01
    t, q, _ = demo.expert_sit_to_stand()
    rise = capture.kinematics_from_angles(t, q, paper)
    lean, info = kinematics.balance_lean(rise, 8.0)
    seated = ahead(rise) < -0.12
    assert seated[:50].all() and np.abs(lean[seated]).max() < 1e-3
    assert info is not None and np.degrees(np.abs(lean)).max() < 5.0
    first = {k: v[:1].repeat(len(t), 0) for k, v in rise.points.items()}
    sitting = dataclasses.replace(rise, points=first, body_com=rise.body_com[:1].repeat(len(t), 0))
    lean, info = kinematics.balance_lean(sitting, 8.0)  # never on its feet
    assert info is None and not lean.any()
    walk = np.linspace(0.0, 1.0, len(leaned.time))[:, None] * np.array([1.0, 0.0])  # the feet travel 1 m
    moved = {k: v + walk for k, v in leaned.points.items()}
    lean, info = kinematics.balance_lean(
        dataclasses.replace(leaned, points=moved, body_com=leaned.body_com + walk), 8.0
    )
    assert info is None and not lean.any()
