"""Passive joint moments of the paper preset against Riener & Edrich (1999) (sim.passive)."""

import numpy as np
import pytest
from muscleplan import sim
from muscleplan.sim import passive, reference


def test_riener_edrich_curves_against_hand_values():
    """The published equations evaluated by hand (one leg, N m; angles in degrees)."""
    # hip at (ankle 0, knee 0, hip 0): e^1.4655 - e^1.3403 + 8.072
    # knee at (0, 0, 0): e^1.8 - e^-3.971 - 4.82 + e^2.22
    # ankle at (0, 0, 0): e^-7.9763 - e^2.1016 + 1.792
    at_zero = passive.riener_edrich(np.zeros((1, 4)))[0]
    expected = [
        np.exp(-7.9763) - np.exp(2.1016) + 1.792,
        np.exp(1.800) - np.exp(-3.971) - 4.820 + np.exp(2.220),
        np.exp(1.4655) - np.exp(1.3403) + 8.072,
    ]
    np.testing.assert_allclose(at_zero, expected, rtol=1e-12)
    np.testing.assert_allclose(at_zero, [-6.387, 10.418, 8.582], atol=2e-3)
    # a deep squat (ankle 25, knee 100, hip 90 deg): the hip and knee curves are a few N m of
    # extension (negative), the ankle's a plantarflexing moment of about 10 N m
    deep = passive.riener_edrich(np.radians([[25.0, 100.0, 90.0, 0.0]]))[0]
    assert -10 < deep[1] < 0 and -10 < deep[2] < 5 and -30 < deep[0] < -5


def test_paper_passive_moments_inside_the_band(paper):
    q, ours, low, high = passive.band_check(paper)
    assert len(q) == len(passive.PASSIVE_GRID) == 116
    outside = (ours < low) | (ours > high)
    assert not outside.any(), [
        (
            np.degrees(q[i, :3]).round(0).tolist(),
            ours[i].round(0).tolist(),
            low[i].round(0).tolist(),
            high[i].round(0).tolist(),
        )
        for i in np.flatnonzero(outside.any(1))
    ]


def test_constant_moment_arms_fail_the_band(paper):
    """The check discriminates: the same muscles on constant (standing) moment arms -- the
    paper's pulleys -- give hundreds of N m of passive moment in a deep squat."""
    from muscleplan.sim import paths

    joints, layout, order = [], [], []
    for i in range(paper.nmuscle):
        j, c, o = paths.pulley(float(paper.l_rest[i]), paper.moment_arm[i], np.zeros(4))
        joints.append(j)
        layout.append(c)
        order.append(o)
    import dataclasses

    pulleys = dataclasses.replace(
        paper, path_joints=np.array(joints), path_coef=np.array(layout), path_order=np.array(order)
    )
    _, ours, low, high = passive.band_check(pulleys)
    assert ((ours < low) | (ours > high)).sum() > 20
    assert np.abs(ours).max() > 300


@pytest.mark.parametrize("q_deg", [[25.0, 100.0, 90.0, 10.0], [20.0, 60.0, 50.0, 5.0]])
def test_paper_squat_passive_moments_are_tens_not_hundreds(paper, q_deg):
    moments = passive.passive_moments(paper, np.radians([q_deg]))[0]
    assert np.abs(moments).max() < 60.0, moments


def test_passive_moments_are_the_zero_activation_torques(paper, rng):
    """passive_moments = the muscles' joint torques at zero activation + joint-limit torques."""
    q = rng.uniform(paper.joint_min, paper.joint_max, (20, 4))
    zero = sim.evaluate(paper, q, np.zeros((20, 4)), np.zeros((20, paper.nmuscle)))
    np.testing.assert_allclose(
        passive.passive_moments(paper, q), (zero.joint_torque + zero.passive_torque)[:, :3], atol=1e-9
    )


def test_knee_capsule_is_riener_edrich_extension_term(paper):
    """The knee's capsule moment, in the float64 reference and in the simulator's kernel, is two
    legs of Riener & Edrich's knee term exp(2.220 - 0.25 k) (k in deg) near full extension, and
    nothing at the other joints."""
    knee = np.array([-4.0, 0.0, 3.0, 8.0, 20.0, 60.0])
    q = np.zeros((len(knee), 4))
    q[:, 1] = np.radians(knee)
    expected = 2.0 * np.exp(2.220 - 0.25 * knee)
    ours = reference.limit_torque(paper, q, np.zeros_like(q))
    np.testing.assert_allclose(ours[:, 1], expected, rtol=1e-4)
    np.testing.assert_array_equal(ours[:, [0, 2, 3]], 0.0)
    # the kernel: one step from rest, muscles off, against the reference's accelerations with
    # the capsule (and far from those without it)
    import dataclasses

    simulator = sim.Simulator(paper, device="cpu", activation_dynamics=False)
    zero = np.zeros((len(q), paper.nmuscle))
    out = simulator.rollout(q, np.zeros_like(q), zero, zero, 1)
    got = out.qd / simulator.dt
    expected_qdd = reference.dynamics(paper, q, np.zeros_like(q), zero).qdd
    bare = dataclasses.replace(paper, joint_capsule=np.array([[0.0, 1.0]] * 4))
    bare_qdd = reference.dynamics(bare, q, np.zeros_like(q), zero).qdd
    scale = np.abs(expected_qdd).max()
    np.testing.assert_allclose(got, expected_qdd, rtol=2e-3, atol=5e-3 * scale)
    assert np.abs(bare_qdd - expected_qdd)[:3].max() > 0.1 * scale


def test_quiet_standing_is_held_without_co_contraction(paper):
    """Standing with the whole-body COM 3 cm in front of the ankle (2 deg of dorsiflexion, as in
    quiet standing): the least-effort hold leaves every leg muscle within 0.01 of its activation
    floor, the knee held by its capsule. Without the capsule the same pose takes the hamstrings and
    gastrocnemius against gravity's knee-extending moment, and tibialis anterior against the
    gastrocnemius at the ankle (co-contraction)."""
    import dataclasses

    from muscleplan import plan

    q = np.radians([2.0, 0.0, 0.0, 0.0])
    kin = reference.kinematics(paper, q[None])
    com_x = (paper.body_mass @ kin.body_pos[0, :, 0]) / paper.body_mass.sum()
    assert 0.02 < com_x < 0.04
    floor = plan.refine.activation_floor(paper)
    legs = [i for i, n in enumerate(paper.muscle_names) if n not in ("abdominals", "back_extensors")]
    hold = plan.minimum_effort_hold(paper, q)
    assert np.all(hold[legs] <= floor + 0.01), dict(zip(paper.muscle_names, hold.round(3)))
    bare = dataclasses.replace(paper, joint_capsule=np.array([[0.0, 1.0]] * 4))
    without = dict(zip(paper.muscle_names, plan.minimum_effort_hold(bare, q)))
    assert min(without["hamstrings"], without["gastrocnemius"], without["tibialis_anterior"]) > floor + 0.03
