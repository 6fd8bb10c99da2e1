"""retarget: profiles, the user's body, keyframe identification and adaptation."""

import dataclasses
import math

import numpy as np
import pytest
from muscleplan import demo, retarget, sim
from muscleplan.errors import InputError
from muscleplan.retarget.adapt import REBALANCE_INSIDE_M

BASE = {"user": {"height_m": 1.70, "mass_kg": 65.0, "sex": "female"}}


def profile(**tables):
    data = {k: dict(v) for k, v in BASE.items()}
    for table, values in tables.items():
        data.setdefault(table, {}).update(values)
    return retarget.profile_from_dict(data, origin="user.toml")


def test_own_body_changes_nothing(paper):
    t, q, _ = demo.expert_squat()
    targets = retarget.identify_keyframes(t, q, paper)
    result = retarget.adapt(targets, paper)
    assert result.changes == ()
    for before, after in zip(targets, result.targets):
        np.testing.assert_array_equal(after.q, before.q)
        np.testing.assert_allclose(after.com, before.com, rtol=0, atol=1e-15)


def test_taller_user_higher_coms_same_angles():
    t, q, _ = demo.expert_squat(depth_deg=[15.0, 40.0, 45.0, 10.0])
    short = retarget.build_user_model(profile())
    tall = retarget.build_user_model(profile(user={"height_m": 1.70 * 1.2}))
    expert = retarget.identify_keyframes(t, q, short)
    on_short, on_tall = retarget.adapt(expert, short), retarget.adapt(expert, tall)
    assert on_short.changes == () and on_tall.changes == ()
    for a, b in zip(on_short.targets, on_tall.targets):
        np.testing.assert_array_equal(a.q, b.q)
        np.testing.assert_allclose(b.com[:, 1], 1.2 * a.com[:, 1], rtol=1e-9)


def test_heavier_user_same_lengths_stronger():
    light = retarget.build_user_model(profile())
    heavy = retarget.build_user_model(profile(user={"mass_kg": 65.0 * 1.3}))
    np.testing.assert_allclose(heavy.link_next, light.link_next)
    np.testing.assert_allclose(heavy.f_max, light.f_max * 1.3 ** (2 / 3))  # F ~ m^(2/3)
    assert heavy.total_mass == pytest.approx(1.3 * light.total_mass)
    t, q, _ = demo.expert_squat(depth_deg=[15.0, 40.0, 45.0, 10.0])
    targets = retarget.identify_keyframes(t, q, light)
    for a, b in zip(retarget.adapt(targets, light).targets, retarget.adapt(targets, heavy).targets):
        np.testing.assert_array_equal(a.q, b.q)


def test_knee_capped_squat_adapted_within_range_and_balanced():
    user = retarget.build_user_model(profile(joint_range_deg={"knee": [0.0, 90.0]}))
    t, q, _ = demo.expert_squat(depth_deg=[25.0, 110.0, 95.0, 10.0])
    targets = retarget.identify_keyframes(t, q, sim.preset("paper"))
    deepest = next(x for x in targets if x.name == "deepest")
    assert math.degrees(deepest.q[1]) == pytest.approx(110.0, abs=0.1)
    result = retarget.adapt(targets, user)
    adapted = next(x for x in result.targets if x.name == "deepest")
    assert user.joint_min[1] <= adapted.q[1] <= user.joint_max[1] + 1e-12
    assert math.degrees(adapted.q[1]) == pytest.approx(90.0)
    com_x = retarget.whole_body_com(user, adapted.q[None])[0, 0]
    assert user.heel_x < com_x < user.toe_x
    knee = [c for c in result.changes if c.target == "deepest" and c.joint == "knee"]
    assert knee and "outside the user's range" in knee[0].reason
    assert math.degrees(knee[0].before) == pytest.approx(110.0, abs=0.1)
    np.testing.assert_allclose(adapted.com, sim.kinematics(user, adapted.q[None]).body_pos[0])


def test_balance_adaptation_moves_other_joints():
    """A pose whose COM is behind the heel on the user's body is rebalanced, minimally."""
    user = retarget.build_user_model(profile())
    q = np.radians([0.0, 80.0, 30.0, 0.0])  # knees forward, trunk upright: COM far back
    target = retarget.Target("sit", 0.0, 0, q, np.zeros(4), sim.kinematics(user, q[None]).body_pos[0])
    assert retarget.whole_body_com(user, q[None])[0, 0] < user.heel_x + 0.02
    result = retarget.adapt([target], user)
    x = retarget.whole_body_com(user, result.targets[0].q[None])[0, 0]
    assert x == pytest.approx(user.heel_x + 0.04, abs=1e-4)  # at rest: onto the band (heel + 4 cm)
    assert result.changes and all("balance" in c.reason for c in result.changes)
    # passed on the way (between the start and the end), brought REBALANCE_INSIDE_M further inside
    stand = dataclasses.replace(target, name="stand", q=np.zeros(4))
    passed = retarget.adapt([stand, target, stand], user).targets[1]
    x = retarget.whole_body_com(user, passed.q[None])[0, 0]
    assert x == pytest.approx(user.heel_x + 0.04 + REBALANCE_INSIDE_M, abs=1e-4)


def test_identification_finds_deepest_frame(paper):
    t, q, _ = demo.expert_squat(duration=2.4, rate=120.0)
    targets = retarget.identify_keyframes(t, q, paper)
    assert [x.name for x in targets] == ["start", "deepest", "end"]
    truth = int(np.argmin(retarget.whole_body_com(paper, q)[:, 1]))
    assert abs(targets[1].frame - int(np.argmax(q[:, 1]))) <= 1 and targets[1].frame == truth
    at = retarget.identify_keyframes(t, q, paper, times=[0.6, 1.2])
    assert [x.frame for x in at] == [72, 144]
    with pytest.raises(ValueError, match="outside the motion"):
        retarget.identify_keyframes(t, q, paper, times=[9.0])


def test_repetitions_start_and_end_where_the_joints_are_still(paper):
    """Near standing the COM height hardly changes while the knees already bend fast (it goes
    with the cosine of the angles): a repetition is cut where the joints, not only the COM, are
    still -- standing 0.5 s, a 2 s squat, standing 0.5 s -- and, done without a pause, at the
    slowest frame between repetitions."""
    rate = 100.0
    t = np.arange(0.0, 3.0 + 1e-9, 1.0 / rate)
    s = np.clip((t - 0.5) / 2.0, 0.0, 1.0)
    depth = 0.5 * (1.0 - np.cos(2 * np.pi * s))  # 0 -> 1 -> 0 over 0.5..2.5 s, at rest at both ends
    q = np.outer(depth, np.radians([25.0, 100.0, 95.0, 10.0]))
    height = retarget.whole_body_com(paper, q)[:, 1]
    qd, _ = retarget.keyframes.smoothed_velocity(t, q)
    (start, bottom, end), *_ = retarget.find_repetitions(t, height, qd)
    assert t[bottom] == pytest.approx(1.5, abs=0.02)
    # still: the joints under REP_REST_JOINT_SPEED (0.1 rad/s) -- within 0.1 s of 0.5 s and 2.5 s
    assert 0.45 <= t[start] <= 0.6 and 2.4 <= t[end] <= 2.55, (t[start], t[end])
    (start_com, _, end_com), *_ = retarget.find_repetitions(t, height)  # the COM alone cuts later
    assert t[start_com] > t[start] + 0.1 and t[end_com] < t[end] - 0.1
    # three squats without a pause: cut at the top between them (the slowest joints)
    q3 = np.concatenate([q[50:250], q[50:250], q[50:251]])
    t3 = np.arange(len(q3)) / rate
    reps = retarget.find_repetitions(
        t3, retarget.whole_body_com(paper, q3)[:, 1], retarget.keyframes.smoothed_velocity(t3, q3)[0]
    )
    assert len(reps) == 3
    assert [round(t3[e], 1) for _, _, e in reps[:2]] == [2.0, 4.0]


def test_segment_lengths_from_points_robust(paper, rng):
    t, q, _ = demo.expert_squat()
    kin = sim.kinematics(paper, q)
    points = {"ankle": kin.joint_pos[:, 0], "knee": kin.joint_pos[:, 1], "hip": kin.joint_pos[:, 2]}
    exact = retarget.segment_lengths_from_points(points)
    assert exact["shank"] == pytest.approx(0.40, abs=1e-12) and exact["thigh"] == pytest.approx(0.40, abs=1e-12)
    noisy = {k: v + rng.normal(0, 0.004, v.shape) for k, v in points.items()}
    noisy["knee"][::25] += 0.3  # outliers (mis-detected keypoints)
    noisy["hip"][5] = np.nan
    robust = retarget.segment_lengths_from_points(noisy)
    assert abs(robust["shank"] - 0.40) < 0.01 and abs(robust["thigh"] - 0.40) < 0.01
    body = retarget.expert_profile(points, mass=66.0)
    assert body.segment_lengths["thigh"] == pytest.approx(0.40) and 1.4 < body.height < 1.8


BAD = {
    "mass <= 0": ({"user": {"mass_kg": 0.0}}, r"user\.mass_kg = 0\.0"),
    "5 m tall": ({"user": {"height_m": 5.0}}, r"user\.height_m = 5\.0"),
    "thigh longer than the body": ({"segments_m": {"thigh": 1.5}}, r"segments_m\.thigh = 1\.5"),
    "segments add up": ({"segments_m": {"thigh": 0.6, "shank": 0.6, "chest": 0.6}}, r"add up to more than"),
    "unknown muscle": ({"strength": {"deltoid": 0.5}}, r"strength\.deltoid: unknown muscle or group"),
    "negative strength": ({"strength": {"vasti": -1.0}}, r"strength\.vasti = -1\.0"),
    "unknown key": ({"user": {"age": 40}}, r"user\.age"),
    "unknown table": ({"diet": {"kcal": 2000}}, r"unknown table \[diet\]"),
    "bad range": ({"joint_range_deg": {"knee": [90.0, 10.0]}}, r"joint_range_deg\.knee"),
    "unknown joint": ({"joint_range_deg": {"wrist": [0.0, 10.0]}}, r"joint_range_deg\.wrist"),
    "bad sex": ({"user": {"sex": "x"}}, r"user\.sex = 'x'"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_profile_names_the_key(case):
    tables, pattern = BAD[case]
    with pytest.raises(ValueError, match=pattern) as info:
        profile(**tables)
    assert str(info.value).startswith("user.toml")


def test_profile_file_errors(tmp_path):
    missing = tmp_path / "nobody.toml"
    with pytest.raises(ValueError, match="cannot read user profile"):
        retarget.load_profile(missing)
    broken = tmp_path / "broken.toml"
    broken.write_text("[user\nheight_m = 1.7")
    with pytest.raises(ValueError, match="not valid TOML"):
        retarget.load_profile(broken)
    good = tmp_path / "me.toml"
    good.write_text('[user]\nheight_m = 1.8\nmass_kg = 80\nsex = "male"\n[strength]\nquadriceps = 0.6\nvasti = 0.5\n')
    me = retarget.load_profile(good)
    assert me.strength["vasti"] == 0.5 and me.strength["rectus_femoris"] == 0.6
    with pytest.raises(ValueError, match="missing user.sex"):
        retarget.profile_from_dict({"user": {"height_m": 1.7, "mass_kg": 60}})


def test_energy_ratio_adaptation():
    """Knee capped at 90 deg, energy-ratio option: the other joints flex until the user's COM
    drops by the same fraction of standing height as the expert's; recorded as such."""
    expert = sim.preset("paper")
    user = retarget.build_user_model(profile(joint_range_deg={"knee": [0.0, 90.0]}))
    t, q, _ = demo.expert_squat(depth_deg=[25.0, 110.0, 95.0, 10.0])
    targets = retarget.identify_keyframes(t, q, expert)
    plain = retarget.adapt(targets, user)
    matched = retarget.adapt(targets, user, energy_ratio=True, expert=expert)

    def drop(model, pose):
        standing = retarget.whole_body_com(model, np.zeros((1, 4)))[0, 1]
        return (standing - retarget.whole_body_com(model, pose[None])[0, 1]) / standing

    deep_expert = next(x for x in targets if x.name == "deepest")
    deep_plain = next(x for x in plain.targets if x.name == "deepest")
    deep = next(x for x in matched.targets if x.name == "deepest")
    assert drop(user, deep.q) == pytest.approx(drop(expert, deep_expert.q), abs=1e-4)
    assert drop(user, deep_plain.q) < drop(expert, deep_expert.q) - 0.01  # clamping alone is shallower
    assert math.degrees(deep.q[1]) <= 90.0 + 1e-9
    x = retarget.whole_body_com(user, deep.q[None])[0, 0]
    assert user.heel_x < x < user.toe_x
    assert any("energy ratio" in c.reason for c in matched.changes)
    with pytest.raises(ValueError, match="needs the expert's body"):
        retarget.adapt(targets, user, energy_ratio=True)


def test_muscle_geometry_follows_the_body_not_the_trunk_split(paper):
    # the paper body's legs (0.40 m thigh and shank) with de Leva's trunk split (the lumbar joint
    # at the omphalion): the pelvis and chest lengths differ from the base's by where the joint
    # sits, not by the body's size, so every muscle keeps the base's geometry
    trunk = {"pelvis": 0.146, "chest": 0.46}
    same = retarget.build_user_model(profile(segments_m={"thigh": 0.40, "shank": 0.40, **trunk}))
    for field in ("moment_arm", "path_coef", "l_opt", "l_rest", "l_tendon"):
        np.testing.assert_allclose(getattr(same, field), getattr(paper, field), rtol=1e-12, err_msg=field)
    back = paper.muscle_index("back_extensors")
    assert same.moment_arm[back, 3] == pytest.approx(-0.05)  # scaled by the trunk's 0.72 it was -0.036
    # legs 10% longer: every muscle's geometry 1.1x, the back's and the hip's as the shank's
    longer = retarget.build_user_model(profile(segments_m={"thigh": 0.44, "shank": 0.44, **trunk}))
    np.testing.assert_allclose(longer.moment_arm, 1.1 * paper.moment_arm, rtol=1e-12)
    np.testing.assert_allclose(longer.path_coef, 1.1 * paper.path_coef, rtol=1e-12)


def _sway(model, t, x_of_t):
    """A straight body swaying about the ankle (ankle angle only) so that its whole-body COM's
    horizontal place is ``x_of_t`` [m] (Newton on the ankle angle): (q (T, 4), COM height (T,))."""
    q = np.zeros((len(t), 4))
    for _ in range(30):
        x = retarget.whole_body_com(model, q)[:, 0]
        bumped = q.copy()
        bumped[:, 0] += 1e-6
        slope = (retarget.whole_body_com(model, bumped)[:, 0] - x) / 1e-6
        q[:, 0] -= (x - x_of_t) / slope
    return q, retarget.whole_body_com(model, q)[:, 1]


def test_cop_leads_are_the_inverted_pendulums(paper):
    """``cop_leads`` against the closed form: a COM swaying as x = x0 + A sin(wt) needs its COP
    (y / g) A w^2 sin(wt) ahead of it; a 3 Hz wobble on top is smoothed away at 1 Hz (the plan
    follows a COM path low-passed there)."""
    from muscleplan.retarget.adapt import cop_leads

    t = np.arange(0.0, 8.0, 0.01)
    w, amplitude = 2 * np.pi * 0.25, 0.03
    x = 0.04 + amplitude * np.sin(w * t)
    q, height = _sway(paper, t, x)
    np.testing.assert_allclose(retarget.whole_body_com(paper, q)[:, 0], x, atol=1e-12)
    inner = slice(200, -200)  # away from the filter's ends
    expected = height / paper.gravity * amplitude * w**2 * np.sin(w * t)
    np.testing.assert_allclose(cop_leads(paper, t, q, 5.0)[inner], expected[inner], atol=2e-4)
    wobbly, height = _sway(paper, t, x + 0.01 * np.sin(2 * np.pi * 3.0 * t))
    wobble = height / paper.gravity * 0.01 * (2 * np.pi * 3.0) ** 2  # its own lead: 0.33 m
    assert wobble.min() > 0.3
    np.testing.assert_allclose(cop_leads(paper, t, wobbly, 1.0)[inner], expected[inner], atol=3e-3)


def test_a_keyframe_where_the_com_turns_back_is_judged_by_its_cop(paper):
    """At the front of a sway the COM stands still (its extrapolation is the COM, 0.15 m: over
    the foot, whose band ends at 0.17 m) but turns back, so its motion needs the COP 6 cm further
    forward, past the band: with the motion, adapt moves the pose back until that COP is over the
    foot and says why; without it, the pose is kept."""
    t = np.arange(0.0, 6.0, 0.01)
    w = 2 * np.pi * 0.5
    q, _ = _sway(paper, t, 0.08 + 0.07 * np.sin(w * t))
    front = int(np.argmin(np.abs(t - 2.5)))  # sin(wt) = 1
    targets = [
        retarget.Target(name, float(t[i]), i, q[i], np.zeros(4), sim.kinematics(paper, q[i][None]).body_pos[0])
        for name, i in (("start", 0), ("front", front), ("end", len(t) - 1))
    ]
    hi = paper.toe_x - 0.04
    assert retarget.whole_body_com(paper, q[front][None])[0, 0] == pytest.approx(0.15, abs=1e-9)
    assert retarget.adapt(targets, paper).changes == ()
    with pytest.raises(InputError, match="com_hz"):
        retarget.adapt(targets, paper, motion=(t, q))
    result = retarget.adapt(targets, paper, motion=(t, q), com_hz=1.0)
    moved = result.targets[1]
    from muscleplan.retarget.adapt import cop_leads

    lead = cop_leads(paper, t, q, 1.0)[front]
    assert 0.05 < lead < 0.07
    x = retarget.whole_body_com(paper, moved.q[None])[0, 0]
    assert x + lead == pytest.approx(hi - REBALANCE_INSIDE_M, abs=1e-4)  # inside the band, not on its edge
    assert result.changes and all("the COP its recorded motion needs there" in c.reason for c in result.changes)
    assert all(c.target == "front" for c in result.changes)
