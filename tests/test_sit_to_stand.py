"""Sit-to-stand: rises found in a recording, a seat under the user's seated pose, balance judged
with the seat while seated, seat-off as a planner state, and the whole rise planned."""

import dataclasses
import json

import numpy as np
import pytest
from muscleplan import capture, demo, pages, pipeline, plan, retarget, sim
from muscleplan.cli.main import main
from muscleplan.plan import fidelity
from muscleplan.plan.planner import touch_down_index
from muscleplan.sim import reference
from muscleplan.sim.statics import SEAT_COP_MARGIN, SEAT_FOOT_SHARE

from tests.test_capture import marker_table, noisy_marker_csv, write_angles_mot, write_csv


@pytest.fixture(scope="module")
def rise():
    return demo.expert_sit_to_stand()


@pytest.fixture(scope="module")
def sts_csv(tmp_path_factory, rise):
    t, q, _ = rise
    path = tmp_path_factory.mktemp("sts") / "sit_to_stand.csv"
    write_csv(path, t, marker_table(sim.preset("paper"), q, scale=1000.0), header_comment="# units: mm")
    return path


@pytest.fixture(scope="module")
def marker_body(tmp_path_factory):
    """The body ``retarget`` estimates from markers of the built-in squat (de Leva proportions)."""
    from muscleplan import capture

    t, q, _ = demo.expert_squat()
    path = tmp_path_factory.mktemp("squat") / "squat.csv"
    write_csv(path, t, marker_table(sim.preset("paper"), q, scale=1000.0), header_comment="# units: mm")
    return pipeline.retarget_kinematics(capture.read_kinematics(path), source=str(path)).expert_model()


def test_rises_found_and_squats_are_not_seats(paper, rise, marker_body):
    """The rise's seated frame is the last one sitting still, seat-off the first with the hip
    1 cm above its lowest since, standing the first still frame at full height; a squat (even a
    deep one whose COM passes behind the heel) has no rise; two rises with a sit-down between
    are two."""
    t, q, _ = rise
    ((sit, off, stand),) = retarget.find_rises(t, q, paper)
    hip = sim.kinematics(paper, q).joint_pos[:, 2, 1]
    assert t[sit] == pytest.approx(demo.expert_sit_to_stand.__kwdefaults__["sit_s"], abs=0.1)
    # before the lean begins (at sit_s, analytically), so the plan starts at rest: with 3 cm/s as
    # "still" (REP_REST_SPEED) the seated frame was 0.54 s, 0.04 s into the lean
    assert t[sit] <= demo.expert_sit_to_stand.__kwdefaults__["sit_s"] + 1e-9
    assert hip[off] - hip[sit : off + 1].min() > 0.01 >= hip[off - 1] - hip[sit:off].min()
    assert np.ptp(q[stand:], axis=0).max() < np.radians(0.5)  # standing still from there on
    for depth in (demo.SQUAT_DEG, [25.0, 115.0, 110.0, 10.0]):
        ts, qs, _ = demo.expert_squat(duration=6.0, depth_deg=depth)
        assert retarget.find_rises(ts, qs, paper) == []
    # a body estimated from markers puts the squat's slow bottom 0.7 cm behind the heel: not a seat
    assert (
        retarget.find_rises(*demo.expert_squat(duration=10.0, depth_deg=[25.0, 115.0, 110.0, 10.0])[:2], marker_body)
        == []
    )
    twice = np.vstack([q, q[::-1][1:], q[1:]])
    tt = np.arange(len(twice)) / 100.0
    rises = retarget.find_rises(tt, twice, paper)
    assert len(rises) == 2 and rises[0] == (sit, off, stand)
    names = [k.name for k in retarget.identify_keyframes(tt, twice, paper, rep="all")]
    assert names == ["seated 1", "seat-off 1", "standing 1", "seated 2", "seat-off 2", "end"]
    second = retarget.identify_keyframes(tt, twice, paper, rep=2)
    assert [k.seat for k in second] == ["on", "off", None] and second[1].name == "seat-off (rep 2 of 2)"
    with pytest.raises(ValueError, match=r"2 rise\(s\) from a seat"):
        retarget.identify_keyframes(tt, twice, paper, rep=3)
    plain = retarget.identify_keyframes(t, q, paper, seats=False)
    assert [k.name for k in plain] == ["start", "deepest", "end"] and all(k.seat is None for k in plain)


def test_settled_seat_holds_the_sitting_pose(paper):
    """settle_on_seat: the body rests on the seat at (nearly) the recorded pose, held by
    minimum-effort activations for 1 s without moving, the feet pressed down by their share
    with their COP inside the foot."""
    q = np.radians(demo.SEATED_DEG)
    model, pose = sim.settle_on_seat(paper, q)
    assert np.abs(pose - q).max() <= sim.statics.SEAT_TILT + 1e-9
    np.testing.assert_allclose(pose[[0, 3]], q[[0, 3]])  # only the thighs tilt
    start = plan.standing_start(model, pose)
    dyn = reference.dynamics(model, pose[None], np.zeros((1, 4)), start.a[None])
    weight = model.total_mass * model.gravity
    assert dyn.grf[0, 1] >= (SEAT_FOOT_SHARE - 0.01) * weight and dyn.seat_force[0, 1] > 0.5 * weight
    assert model.heel_x + SEAT_COP_MARGIN - 0.005 <= dyn.cop[0] <= model.toe_x - SEAT_COP_MARGIN
    out = sim.Simulator(model).rollout(pose[None], np.zeros((1, 4)), start.a[None], start.a[None], 1000)
    assert out.flags[0] == 0 and np.abs(out.q[0] - pose).max() < np.radians(0.1)
    # the same pose on the recorded thighs, on a seat that only touches, is not held so cheaply
    touching = sim.seat_under(paper, q)
    assert sim.hold_activations(touching, q)[0] @ sim.hold_activations(touching, q)[0] > start.a @ start.a


HIGH_SEAT_DEG = np.array([10.0, 95.0, 85.0, 0.0])
"""Sitting on a high seat with the feet forward: the thighs slope 5 deg down to the knee."""


def test_thighs_that_slope_to_the_knee_perch_on_the_seat(paper):
    """settle_on_seat: a body whose thighs slope down to the knee sits on its buttocks at the
    seat's front (``sim.perched``), in the recorded pose, held at rest for 1 s by low activations
    with the feet pressed and their COP in the foot. A seat under mid-thigh (the lower contact
    point), as before, carried nothing: the trunk sat behind it and the muscles held the body
    above the seat with the feet's COP 14 cm behind the heel. The built-in sitting pose still
    sits on its thighs."""
    model, pose = sim.settle_on_seat(paper, np.radians(HIGH_SEAT_DEG))
    assert sim.perched(model, pose) and not sim.perched(*sim.settle_on_seat(paper, np.radians(demo.SEATED_DEG)))
    np.testing.assert_allclose(pose, np.radians(HIGH_SEAT_DEG))
    start = plan.standing_start(model, pose)
    dyn = reference.dynamics(model, pose[None], np.zeros((1, 4)), start.a[None])
    weight = model.total_mass * model.gravity
    assert dyn.grf[0, 1] >= (SEAT_FOOT_SHARE - 0.01) * weight and dyn.seat_force[0, 1] > 0.5 * weight
    assert model.heel_x + SEAT_COP_MARGIN - 0.005 <= dyn.cop[0] <= model.toe_x - SEAT_COP_MARGIN
    assert start.a @ start.a < 0.1 and 0 < sim.seat_sink(model, pose) <= sim.statics.SEAT_MAX_SINK
    out = sim.Simulator(model).rollout(pose[None], np.zeros((1, 4)), start.a[None], start.a[None], 1000)
    assert out.flags[0] == 0 and np.abs(out.q[0] - pose).max() < np.radians(0.1)
    # on the seat under mid-thigh, no rest: the best the muscles do leaves the feet's COP outside
    under = sim.seat_under(paper, np.radians(HIGH_SEAT_DEG))
    for sink in (0.0, 0.005, 0.01, 0.02):
        sunk = dataclasses.replace(under, seat=under.seat + [sink, 0, 0, 0, 0, 0, 0])
        act, _ = sim.hold_activations(sunk, pose)
        d = reference.dynamics(sunk, pose[None], np.zeros((1, 4)), act[None])
        assert not (model.heel_x <= d.cop[0] <= model.toe_x and d.grf[0, 1] >= SEAT_FOOT_SHARE * weight)


def test_a_rise_from_a_high_seat_is_planned(paper):
    """A sit-to-stand from ``HIGH_SEAT_DEG`` (before the perched seat, every nominal lost its
    balance at 0.01 s and the plan ended incomplete at the start): complete, the seat carrying the
    body until it lets go within 15% of the expert's seat-off, the feet's COP in the foot while
    seated but for moments."""
    t, q, _ = demo.expert_sit_to_stand(seated_deg=HIGH_SEAT_DEG, lean_deg=[10.0, 95.0, 108.0, 35.0])
    kin = capture.kinematics_from_angles(t, q, paper, source="high_seat.mot")
    targets = pipeline.retarget_kinematics(kin, source="high_seat.mot")
    assert "buttocks" in targets.seat["source"]
    problem = targets.problem()
    result = plan.plan(problem)
    assert result.complete and result.feasible, result.diagnosis
    fid = fidelity.metrics(problem, result)
    assert abs(fid["seat_off_s"] - fid["expert_seat_off_s"]) <= 0.15 * fid["expert_seat_off_s"]
    assert fid["seated_feet_outside_s"] <= 0.05 and abs(fid["duration_s"] / fid["expert_duration_s"] - 1) <= 0.2


def test_a_rise_from_a_high_seat_is_planned_for_a_tall_user(paper):
    """The high-seat rise for a 1.95 m, 90 kg user (de Leva's body: its COM at seat-off 11 cm
    behind the ankle): retarget leans the seat-off pose over the foot, and that keyframe is judged
    by its pose and COM alone (``pipeline.rebalanced_velocity_free``). Judged by the recorded
    velocity too, every nominal passed it 0.4-0.6 rad/s off (tolerance 0.33) and the plan ended
    incomplete; now it follows the expert at its pace."""
    t, q, _ = demo.expert_sit_to_stand(seated_deg=HIGH_SEAT_DEG, lean_deg=[10.0, 95.0, 108.0, 35.0])
    kin = capture.kinematics_from_angles(t, q, paper, source="high_seat.mot")
    tall = retarget.profile_from_dict({"user": {"height_m": 1.95, "mass_kg": 90.0, "sex": "male"}}, origin="tall")
    targets = pipeline.retarget_kinematics(kin, source="high_seat.mot", user_profile=tall)
    assert any(c.target == "seat-off" and c.reason.startswith("balance") for c in targets.changes)
    problem = targets.problem()
    seat_off, standing = problem.keyframes
    assert seat_off.qd is None and standing.qd is not None  # the last is still reached at rest
    result = plan.plan(problem)
    assert result.complete and result.feasible, result.diagnosis
    assert result.stats["refinement"]["nominal"] == "expert"
    fid = fidelity.metrics(problem, result)
    assert abs(fid["duration_s"] / fid["expert_duration_s"] - 1) <= 0.2 and fid["angle_rms_deg"] <= 5.0


LOW_SEAT_DEG = np.array([25.0, 120.0, 95.0, 5.0])
"""Sitting on a low seat, feet drawn back and leaning a little forward: the whole-body COM lies
4.5 cm behind the heel, inside the 5 cm that ``--seat auto`` leaves for a body's estimate."""


def test_seat_on_plans_a_rise_that_auto_takes_for_a_squat(paper, tmp_path):
    """``--seat auto`` plans a rise from ``LOW_SEAT_DEG`` as a movement on the feet (start,
    deepest, end; the start rebalanced) and says in a capture note that ``--seat on`` would plan
    it from a seat; ``--seat on`` finds seated -> seat-off -> standing and plans it completely
    (the lean at the expert's pace: seat-off within 15%, duration within 20%). On a squat, which
    never sits, ``--seat on`` is an error naming the option."""
    t, q, _ = demo.expert_sit_to_stand(seated_deg=LOW_SEAT_DEG, lean_deg=[25.0, 120.0, 108.0, 35.0])
    kin = capture.kinematics_from_angles(t, q, paper, source="low_seat.mot")
    auto = pipeline.retarget_kinematics(kin, source="low_seat.mot")
    assert [k.name for k in auto.keyframes] == ["start", "deepest", "end"] and auto.seat is None
    (note,) = [n for n in auto.capture_notes if n.startswith("seat:")]
    assert "--seat on" in note and "4.5 cm behind the heels" in note
    mot = write_angles_mot(tmp_path / "low_seat.mot", t, q, "low seat")
    out = tmp_path / "plan"
    assert main(["run", str(mot), "--seat", "on", "--out", str(out), "--quiet"]) == 0
    summary = json.loads((out / "plan.json").read_text())
    assert summary["complete"] and summary["feasible"] and summary["inputs"]["seat"]["height_m"] > 0.3
    assert [k["name"] for k in summary["keyframes"]] == ["seat-off", "standing"]
    assert not any(n.startswith("seat:") for n in summary["inputs"]["capture_notes"])
    fid = summary["fidelity"]
    assert abs(fid["seat_off_s"] - fid["expert_seat_off_s"]) <= 0.15 * fid["expert_seat_off_s"]
    assert abs(fid["duration_s"] / fid["expert_duration_s"] - 1) <= 0.2
    ts, qs, _ = demo.expert_squat()
    squat = capture.kinematics_from_angles(ts, qs, paper, source="squat.mot")
    assert not any(n.startswith("seat:") for n in pipeline.retarget_kinematics(squat, source="squat.mot").capture_notes)
    with pytest.raises(ValueError, match=r"squat.mot: --seat on, but the recording never sits"):
        pipeline.retarget_kinematics(squat, source="squat.mot", seat="on")


def test_support_while_seated_is_feet_and_seat_together(paper):
    """Seated, balance is the COP of feet and seat together within the seat's rear edge..toe
    (closed form from the forces), so a feet COP behind the heel is balanced on a seat; off the
    seat it is the feet's COP in the foot. The kernels flag the same states."""
    model, pose = sim.settle_on_seat(paper, np.radians(demo.SEATED_DEG))
    q = np.repeat(pose[None], 3, 0)
    q[2, [1, 2]] += [np.radians(-20.0), np.radians(20.0)]  # thighs lifted off the seat
    a = np.zeros((3, model.nmuscle))
    a[1, model.muscle_index("tibialis_anterior")] = 0.6  # pulls the feet's COP behind the heel
    dyn = reference.dynamics(model, q, np.zeros((3, 4)), a)
    both = (dyn.cop * dyn.grf[:, 1] + dyn.seat_moment) / (dyn.grf[:, 1] + dyn.seat_force[:, 1])
    rear = model.seat[1] - model.seat[2]
    margin = dyn.support_margin(model)
    np.testing.assert_allclose(margin[:2], np.minimum(both - rear, model.toe_x - both)[:2])
    assert dyn.cop[1] < model.heel_x and margin[1] > 0  # balanced on the seat
    assert dyn.seat_force[2, 1] == 0 and margin[2] == pytest.approx(
        min(dyn.cop[2] - model.heel_x, model.toe_x - dyn.cop[2])
    )
    for lanes in (1, None):
        got = sim.Simulator(model, lanes=lanes).rollout(q[:2], np.zeros((2, 4)), a[:2], a[:2], 1)
        ref = reference.rollout(model, q[:2], np.zeros((2, 4)), a[:2], a[:2], 1)
        np.testing.assert_array_equal(got.flags, ref.flags)
        np.testing.assert_allclose(got.cop_margin, ref.cop_margin, atol=2e-4)
    assert ref.flags[1] == 0


def test_seated_keyframes_not_rebalanced_and_moving_ones_judged_by_the_extrapolated_com(sts_csv):
    """adapt: a seated target keeps its pose, its COM behind the heel (the seat carries it);
    seat-off, passed moving forward with the COM still near the heel, is judged by the COM
    extrapolated for its speed (x + v / omega_0) and kept; at rest the same pose is moved."""
    from muscleplan import capture

    kin = capture.read_kinematics(sts_csv)
    body = pipeline.retarget_kinematics(kin, source=str(sts_csv)).expert_model()  # from the markers
    found = retarget.identify_keyframes(kin.time, kin.q, body)
    com_x = sim.whole_body_com(body, np.stack([k.q for k in found]))[:, 0]
    assert com_x[0] < body.heel_x and com_x[1] < body.heel_x + 0.04  # within the 4 cm margin
    moved = retarget.adapt(found, body).changes
    assert {c.target for c in moved} <= {"seat-off"} and all(abs(c.after - c.before) < np.radians(1.0) for c in moved)
    still = [dataclasses.replace(k, qd=np.zeros(4)) for k in found]
    at_rest = retarget.adapt(still, body).changes
    assert {c.target for c in at_rest} == {"seat-off"} and max(abs(c.after - c.before) for c in at_rest) > np.radians(2)


def test_targets_carry_the_seat_and_bad_seat_fields_are_refused(sts_csv, tmp_path):
    from muscleplan import capture

    targets = pipeline.retarget_kinematics(capture.read_kinematics(sts_csv), source=str(sts_csv))
    assert [k.seat for k in targets.keyframes] == ["on", "off", None]
    assert targets.seat["sink_m"] > 0 and targets.user_model().has_seat
    assert any(c.reason.startswith("seated: the thighs settle") for c in targets.changes)
    path = tmp_path / "targets.json"
    targets.write(path)
    back = pipeline.Targets.read(path)
    assert back.seat == targets.seat and [k.seat for k in back.keyframes] == ["on", "off", None]
    np.testing.assert_array_equal(back.user_model().seat, targets.user_model().seat)
    doc = json.loads(path.read_text())
    for change, message in (
        (("seat", "height_m"), r"seat.height_m = 3.0: expected a seat height in 0.05..1.5 m"),
        (("keyframes", 0, "seat"), r"keyframes\[0\].seat = 'maybe'"),
    ):
        bad = json.loads(json.dumps(doc))
        node = bad
        for key in change[:-1]:
            node = node[key]
        node[change[-1]] = 3.0 if change[0] == "seat" else "maybe"
        with pytest.raises(ValueError, match=message):
            pipeline.Targets.from_dict(bad, origin="t.json")
    none = pipeline.retarget_kinematics(capture.read_kinematics(sts_csv), source=str(sts_csv), seat="none")
    assert none.seat is None and not none.user_model().has_seat


def test_seat_off_is_a_state_the_planner_sees(paper):
    """A keyframe with seat 'off' is not reached at its pose while the seat still carries the
    body, and is once the thighs are off; 'on' the other way round; a seat keyframe on a model
    without a seat is refused."""
    from muscleplan.plan import planner

    model, pose = sim.settle_on_seat(paper, np.radians(demo.SEATED_DEG))
    start = plan.standing_start(model, pose)
    for seat, expected in (("off", False), ("on", True), (None, True)):
        problem = plan.Problem(model=model, start=start, keyframes=(plan.Keyframe(q=pose, seat=seat),))
        search = planner._Search(problem, plan.SEARCH_PRESETS["default"])
        goal = planner._resolve(problem)[0]
        assert search.is_goal(goal, plan.PlanState(pose, np.zeros(4), None)) is expected, seat
    lifted = dataclasses.replace(model, seat=model.seat - [0.05, 0, 0, 0, 0, 0, 0])
    problem = plan.Problem(model=lifted, start=start, keyframes=(plan.Keyframe(q=pose, seat="off"),))
    search = planner._Search(problem, plan.SEARCH_PRESETS["default"])
    assert search.is_goal(planner._resolve(problem)[0], plan.PlanState(pose, np.zeros(4), None))
    with pytest.raises(ValueError, match=r"seat = 'off' but model 'paper' has no seat"):
        plan.Problem(model=paper, start=start, keyframes=(plan.Keyframe(q=pose, seat="off"),))


def test_run_plans_a_rise_from_the_seat(sts_csv, tmp_path):
    """`muscleplan run` on a synthetic sit-to-stand: seated -> seat-off -> standing, complete and
    balanced; the seat carries the body at the start and nothing after seat-off, and lets go
    within 15% of the expert's seat-off (0.53 s against 0.58 s; 0.35 s before the seat-off pose
    kept the thighs' settling, ``pipeline.seat_off_settled``); the rise runs on the hip and knee
    extensors; while seated, the feet's own COP stays in the foot but for a moment at seat-off
    (0.019 s, where it was outside for 0.253 s, by up to 3.1 m, before ``refine._seated_balanced``);
    the report says so."""
    out = tmp_path / "plan"
    assert main(["run", str(sts_csv), "--out", str(out), "--quiet"]) == 0
    summary = json.loads((out / "plan.json").read_text())
    assert summary["complete"] and summary["feasible"]
    assert [k["name"] for k in summary["keyframes"]] == ["seat-off", "standing"]
    assert summary["inputs"]["seat"]["height_m"] > 0.3 and "settled" in summary["inputs"]["seat"]["source"]
    rows = np.genfromtxt(out / "grf.csv", delimiter=",", names=True)
    seat_off = summary["keyframes"][0]["time_s"]
    assert rows["seat_y_N"][0] > 0.5 * rows["grf_y_N"][0]
    assert np.all(rows["seat_y_N"][rows["time_s"] >= seat_off] == 0.0)
    fid = summary["fidelity"]
    assert 0 < fid["seat_off_s"] <= seat_off and fid["expert_seat_off_s"] > 0
    assert abs(fid["seat_off_s"] - fid["expert_seat_off_s"]) <= 0.15 * fid["expert_seat_off_s"]
    rise = fid["activation_share"]["seat-off->standing"]
    extensors = rise["vasti"] + rise["gluteus_maximus"] + rise["adductor_magnus"] + rise["hamstrings"]
    assert extensors >= 0.5 and rise["rectus_femoris"] + rise["tibialis_anterior"] <= 0.35
    assert fid["end_activation_excess"] <= 0.05
    assert fid["seated_feet_outside_s"] <= 0.05
    assert summary["min_cop_margin_m"] > 0  # balance as the simulator judged it, with the seat while seated
    assert "It rises from a seat" in (out / "report.html").read_text()


def test_refinement_leaves_seated_poses_and_keeps_the_feet_pressed(paper):
    """refine.balanced keeps the nominal's seated stretch as it is (the seat carries it) while
    correcting it after seat-off; refine._pressed gives the least change of accelerations that
    presses the feet by their share, and none when they already are."""
    from muscleplan.plan import refine

    model, pose = sim.settle_on_seat(paper, np.radians(demo.SEATED_DEG))
    t, q, _ = demo.expert_sit_to_stand()
    nominal = refine.Nominal("rise", t, q)
    seated = [(0.0, 1.0)]
    moved, change = refine.balanced(model, nominal, [1.0], 0.03, seated=seated)
    free, _ = refine.balanced(model, nominal, [1.0], 0.03)
    spline, _ = nominal.spline()
    on = moved.time <= 1.0
    np.testing.assert_allclose(moved.q[on], spline(moved.time[on]), atol=1e-9)
    assert change > np.radians(0.1)  # corrected after seat-off
    assert np.abs(free.q[on] - spline(free.time[on])).max() > np.radians(1.0)  # without the seat it moves there
    qd = np.zeros((1, 4))
    weight = model.total_mass * model.gravity
    g0, g1, _, _ = refine._cop_rows(model, pose[None], qd)
    lifted = -np.linalg.lstsq(g1[None], [g0 - 0.02 * weight], rcond=None)[0]  # feet at 2% of the weight
    pressed = refine._pressed(model, pose[None], qd, lifted)
    assert g0 + g1 @ pressed == pytest.approx(SEAT_FOOT_SHARE * weight, rel=1e-9)
    mass = reference.mass_matrix(model, pose[None])[0]
    # the least change in the mass-matrix metric: any other change reaching the share costs more
    other = pressed + np.linalg.svd(g1[None])[2][1:].T @ np.array([0.3, -0.2, 0.1])
    step, other_step = pressed - lifted, other - lifted
    assert step @ mass @ step < other_step @ mass @ other_step
    np.testing.assert_allclose(refine._pressed(model, pose[None], qd, pressed), pressed, atol=1e-9)
    already = pressed + 0.5 * (pressed - lifted)  # pressed harder: left alone
    np.testing.assert_array_equal(refine._pressed(model, pose[None], qd, already), already)


def test_noisy_sit_to_stand_still_plans(tmp_path, rise):
    """Markers with about 2 px of phone-video noise (4 mm for a body 1000 px tall): the rise is
    still found (sitting still is judged on the low-passed COM) and planned completely."""
    t, q, _ = rise
    path = noisy_marker_csv(tmp_path / "noisy.csv", t, q)
    out = tmp_path / "plan"
    assert main(["run", str(path), "--out", str(out), "--quiet"]) == 0
    summary = json.loads((out / "plan.json").read_text())
    assert summary["complete"] and [k["name"] for k in summary["keyframes"]] == ["seat-off", "standing"]


def test_two_rises_with_a_sit_down_between_are_planned(paper):
    """``--rep all`` on two rises with a sit-down between (the built-in rise, then it backwards,
    then again): the sit-down lands on the same seat, the seat carries the body from touch-down
    (not only from the seated keyframe: from there the feet alone would have to hold a body
    whose COM is behind the heel, and it lost its balance), the second seated keyframe is the
    pose the body rests in on that seat (the first sitting's settling applied again: the
    recorded pose only touches the seat, and it was never reached), and every keyframe is
    reached at the expert's time (measured: 8.54 s against the expert's 8.42 s, keyframes within
    0.04 s but the end 0.12 s, angle RMS 1.7 deg; the expert's motion with its COM path as
    recorded, after the smoothed one failed to sit still on the seat in time)."""
    t, q, _ = demo.expert_sit_to_stand()
    twice = np.vstack([q, q[::-1][1:], q[1:]])
    time = np.arange(len(twice)) / 100.0
    kin = capture.kinematics_from_angles(time, twice, paper, source="twice.mot")
    targets = pipeline.retarget_kinematics(kin, source="twice.mot", rep="all")
    first, second = (k for k in targets.keyframes if k.seat == "on")
    np.testing.assert_allclose(second.q, first.q, atol=1e-6)  # both sit still in the same recorded pose
    assert any(c.target == second.name and "again" in c.reason for c in targets.changes)
    problem = targets.problem()
    result = plan.plan(problem, "default")
    assert result.complete and result.feasible, result.diagnosis
    assert result.stats["refinement"]["nominal"].startswith("expert")
    assert [k.name for k in result.keyframes] == ["seat-off 1", "standing 1", "seated 2", "seat-off 2", "end"]
    on = result.seat_force[:, 1] > 0.0
    changes = np.flatnonzero(np.diff(on.astype(int))) * problem.dt  # off, down again, off again
    assert len(changes) == 3 and changes[1] < result.keyframes[2].time - 1.0
    m = fidelity.metrics(problem, result)
    assert all(abs(e) <= 0.05 for name, e in m["keyframe_time_error_s"].items() if name != "end"), m
    assert m["angle_rms_deg"] <= 3.0 and m["end_activation_excess"] <= 0.05


SLIDING_SEATED_DEG = np.array([15.0, 105.0, 90.0, 0.0])
"""A sitting pose whose shank then tilts 5 deg forward during the lean to ``demo.LEAN_DEG``
(thigh level): the recording carries the hip 2.9 cm forward over the seat before seat-off."""


@pytest.mark.parametrize("seated_deg", [demo.SEATED_DEG, SLIDING_SEATED_DEG], ids=["still", "sliding"])
def test_the_seat_off_pose_keeps_the_thighs_settling(paper, seated_deg):
    """The seat-off keyframe's hip lies as far above the settled seated hip as the recording's
    seat-off hip lies above its seated one (1 cm: how seat-off is found), within 2 mm: the thighs
    keep the tilt they settled into (``pipeline.seat_off_settled``), and a seat-off pose moved
    back over the seat moves at its height. Before, the bend from the settled start lifted the
    hip by the settling before the rise (the plan left the seat 0.22 s early), and the sliding
    rise's seat-off pose, moved back by the least change, lay 18 mm below its seated height."""
    t, q, _ = demo.expert_sit_to_stand(seated_deg=np.array(seated_deg))
    targets = pipeline.retarget_kinematics(capture.kinematics_from_angles(t, q, paper, source="r.mot"), source="r.mot")
    seated, off = targets.keyframes[0], targets.keyframes[1]
    assert (seated.seat, off.seat) == ("on", "off")
    model = targets.user_model()

    def hip(pose):
        return sim.kinematics(model, np.asarray(pose)[None]).joint_pos[0, 2, 1]

    recorded = hip(targets.expert.q[off.frame]) - hip(targets.expert.q[seated.frame])
    assert abs((hip(off.q) - hip(seated.q)) - recorded) < 2e-3, (hip(off.q) - hip(seated.q), recorded)
    assert any(c.target == "seat-off" and "settled into" in c.reason for c in targets.changes)


def test_a_recording_that_slides_on_the_seat_is_planned_with_the_thighs_held(paper):
    """The seat's static friction holds the thighs, so a recording whose hip slides over the seat
    is retargeted without the slide (its seat-off pose moved back, with the reason; the motion's
    hip held over the spot from the start to seat-off) and planned so: while the seat carries the
    body the planned hip moves < 3 mm, the seat's friction takes the horizontal load the lean
    needs (the feet need less than a shoe's friction: 4.0 before static friction, 2.2 with it but
    the plan not choosing the force), and the plan follows the recording (angle RMS <= 3 deg)."""
    t, q, _ = demo.expert_sit_to_stand(seated_deg=SLIDING_SEATED_DEG)
    kin = capture.kinematics_from_angles(t, q, paper, source="slides.mot")
    targets = pipeline.retarget_kinematics(kin, source="slides.mot")
    moved = [c for c in targets.changes if c.target == "seat-off" and "do not slide" in c.reason]
    assert moved and "+29 mm" in moved[0].reason
    problem = targets.problem()
    seat_off = problem.keyframes[0].time - targets.keyframes[0].time
    ref = problem.reference
    hips = sim.kinematics(problem.model, ref.q[ref.time - ref.time[0] <= seat_off]).joint_pos[:, 2, 0]
    assert np.ptp(hips) < 1e-3  # the recording's hip moved 29 mm there
    result = plan.plan(problem, "default")
    assert result.complete and result.feasible, result.diagnosis
    on = result.seat_force[:, 1] > 0.0
    planned = sim.kinematics(problem.model, result.q[on]).joint_pos[:, 2, 0]
    assert np.ptp(planned) < 3e-3
    friction, _ = fidelity.required_friction(problem.model, result)
    assert friction < pages.SHOE_FRICTION, friction
    assert fidelity.metrics(problem, result)["angle_rms_deg"] <= 3.0


def test_a_sit_down_that_slides_after_touching_the_seat_sits_where_it_landed(paper):
    """Two rises with a sit-down between, recorded with the hip sliding over the seat: the
    second seated keyframe is moved to where the sit-down touched the seat (its hip within 1 mm
    of the recording's there), with the reason, and the motion holds it there until seat-off."""
    t, q, _ = demo.expert_sit_to_stand(seated_deg=SLIDING_SEATED_DEG)
    twice = np.vstack([q, q[::-1][1:], q[1:]])
    time = np.arange(len(twice)) / 100.0
    kin = capture.kinematics_from_angles(time, twice, paper, source="twice.mot")
    targets = pipeline.retarget_kinematics(kin, source="twice.mot", rep="all")
    model = targets.user_model()
    seated = next(k for k in targets.keyframes if k.name == "seated 2")
    landed = [c for c in targets.changes if c.target == "seated 2" and "where it sat down" in c.reason]
    assert landed
    before = next(k for k in targets.keyframes if k.name == "standing 1")
    span = (time >= before.time) & (time <= seated.time)
    hips = sim.kinematics(model, kin.q[span]).joint_pos[:, 2]
    touch = hips[touch_down_index(hips[:, 1]), 0]
    assert sim.kinematics(model, seated.q[None]).joint_pos[0, 2, 0] == pytest.approx(touch, abs=1e-3)
    assert hips[-1, 0] < touch - 0.02  # the recording slid back 2.9 cm after touching down
    ref = targets.problem().reference
    second_off = next(k for k in targets.keyframes if k.name == "seat-off 2").time
    held = (ref.time >= seated.time) & (ref.time <= second_off)
    assert np.ptp(sim.kinematics(model, ref.q[held]).joint_pos[:, 2, 0]) < 1e-3


def test_the_feet_cop_outside_the_foot_while_seated_is_measured_and_said(paper):
    """``fidelity.seated_feet_outside``: how long and how far the feet's own COP lies outside the
    foot while the seat carries the body (balance there counts feet and seat together, and the
    welded foot takes any moment), counted only on seated rows; ``plain_words`` says it from
    ``pages.SEATED_FEET_NOTE_S`` on, and nothing below that or without a seat."""
    import types

    model, _ = sim.settle_on_seat(paper, np.radians(demo.SEATED_DEG))
    heel, toe = model.heel_x, model.toe_x
    cop = np.array([0.0, heel - 0.01, heel - 0.03, toe + 0.02, 0.05, toe, toe + 0.5, heel - 0.4, 0.05, 0.05])
    seat = np.zeros((10, 2))
    seat[:6, 1] = 300.0  # seated for six rows, then off (the last rows' COP is the feet's alone)
    rows = types.SimpleNamespace(time=np.arange(10) * 0.01, cop=cop, seat_force=seat)
    outside, by = fidelity.seated_feet_outside(model, rows)
    assert outside == pytest.approx(0.03) and by == pytest.approx(0.03)
    seat[:] = 0.0
    assert fidelity.seated_feet_outside(model, rows) == (0.0, 0.0)
    summary = {"complete": True, "keyframes": [{"reached": True}], "inputs": {"seat": {"height_m": 0.45}}}
    said = "the feet's own centre of pressure lies outside the foot for 0.28 s (by up to 66 cm)"
    fid = {"seated_feet_outside_s": 0.279, "seated_feet_outside_m": 0.664}
    assert said in pages.plain_words({**summary, "fidelity": fid})
    brief = {"seated_feet_outside_s": pages.SEATED_FEET_NOTE_S / 2, "seated_feet_outside_m": 0.664}
    assert "centre of pressure lies outside" not in pages.plain_words({**summary, "fidelity": brief})
    assert "centre of pressure lies outside" not in pages.plain_words({"complete": True, "fidelity": fid})


def test_seated_accelerations_keep_the_feet_cop_inside_the_foot(paper):
    """``refine._seated_balanced``: the accelerations nearest the wanted ones (mass-matrix metric)
    for which some seat friction F lies in the seat's cone, the feet's friction cone and the
    window that keeps the feet's own COP inside the foot, with the feet pressed and the thighs
    held. Checked against the same programme written independently, in (qdd, F) with F as an
    unknown (trust-constr instead of the pairwise bounds on F in qdd alone), and on the plan:
    the built-in rise's feet COP was outside the foot for 0.28 s of its seated 0.51 s, by up to
    66 cm (this change: 0.05 s, by 2.3 cm, at seat-off where the activations cannot follow)."""
    import scipy.optimize
    from muscleplan.plan import refine

    model, pose = sim.settle_on_seat(paper, np.radians(demo.SEATED_DEG))
    settings = refine.Refine()
    q, qd = pose[None], np.zeros((1, 4))
    seat = reference.seat_reaction(model, q, qd)
    free = ~model.joint_locked
    wanted = np.radians([0.0, 10.0, 400.0, 300.0])  # the trunk thrown forward: the feet unload
    got = refine._seated_balanced(model, q, qd, wanted, seat, settings)
    kin = reference.kinematics(model, q, qd)
    mass = reference.mass_matrix(model, q, kin)[0][np.ix_(free, free)]
    g0, g1, m0, m1 = refine._cop_rows(model, q, qd, kin)
    push0, push1 = model.body_mass @ kin.bias_accel[0, :, 0], model.body_mass @ kin.jacobian[0, :, 0]
    lever, limit, mu, margin = float(seat.lever[0]), float(seat.limit[0]), settings.foot_friction, settings.cop_margin
    share = SEAT_FOOT_SHARE * model.total_mass * model.gravity

    def parts(x):
        acc = np.zeros(4)
        acc[free] = x[:-1]
        return acc, x[-1]

    def conditions(x):
        acc, force = parts(x)
        load, moment = g0 + g1 @ acc, m0 + m1 @ acc + lever * force
        horizontal = push0 + push1 @ acc - force
        return np.array([
            load - share, limit - force, limit + force, mu * load - horizontal, mu * load + horizontal,
            moment - (model.heel_x + margin) * load, (model.toe_x - margin) * load - moment,
        ])  # fmt: skip

    def slip(x):
        return seat.row[0] @ parts(x)[0] + seat.slip_bias[0] + seat.slip[0] / reference.SEAT_STICK_TIME

    # the wanted accelerations unload the feet and put their COP outside under every friction
    assert g0 + g1 @ wanted < share or not any(
        np.all(conditions(np.append(wanted[free], f)) >= 0) for f in np.linspace(-limit, limit, 201)
    )
    # every condition is affine in (qdd, F): as matrices, from their values at the unit vectors
    n = int(free.sum()) + 1
    zero = np.zeros(n)
    matrix = np.stack([conditions(e) - conditions(zero) for e in np.eye(n)], 1)
    slip_row = np.array([slip(e) - slip(zero) for e in np.eye(n)])
    independent = scipy.optimize.minimize(
        lambda x: 0.5 * (x[:-1] - wanted[free]) @ mass @ (x[:-1] - wanted[free]),
        np.append(wanted[free], 0.0),
        jac=lambda x: np.append(mass @ (x[:-1] - wanted[free]), 0.0),
        hess=lambda x: np.pad(mass, ((0, 1), (0, 1))),
        constraints=[
            scipy.optimize.LinearConstraint(matrix, -conditions(zero), np.inf),
            scipy.optimize.LinearConstraint(slip_row[None], -slip(zero), -slip(zero)),
        ],
        method="trust-constr",
        options={"gtol": 1e-10, "xtol": 1e-12, "maxiter": 5000},
    )
    np.testing.assert_allclose(got[free], independent.x[:-1], atol=2e-3 * np.abs(wanted).max())
    # some friction satisfies every condition at the accelerations found
    load, moment = g0 + g1 @ got, m0 + m1 @ got
    push = push0 + push1 @ got
    lowest = max(-limit, push - mu * load, ((model.heel_x + margin) * load - moment) / lever)
    highest = min(limit, push + mu * load, ((model.toe_x - margin) * load - moment) / lever)
    assert lowest <= highest + 1e-6 * limit and load >= share * (1 - 1e-9)
    assert np.all(conditions(np.append(got[free], 0.5 * (lowest + highest))) >= -1e-6 * limit)
    assert abs(slip(np.append(got[free], 0.0))) < 1e-6
    assert not np.allclose(got, wanted)
