"""Batched Warp rollout (float32) against the float64 reference, flags, balance."""

import dataclasses

import numpy as np
import pytest
from muscleplan import sim
from muscleplan.sim import reference

from tests.conftest import random_states

OUT_NAMES = ("q_out", "qd_out", "act_out", "work_out", "margin_out", "flags_out", "seat_out")


def _compare(got, ref, *, q_tol=1e-5):
    np.testing.assert_allclose(got.q, ref.q, atol=q_tol)
    np.testing.assert_allclose(got.qd, ref.qd, atol=2e-3)
    np.testing.assert_allclose(got.activation, ref.activation, atol=1e-6)
    for name in ("torque_work", "segment_work", "muscle_work", "effort"):
        np.testing.assert_allclose(
            getattr(got, name),
            getattr(ref, name),
            rtol=1e-4,
            atol=1e-6 * np.abs(getattr(ref, name)).max(),
            err_msg=name,
        )
    np.testing.assert_array_equal(got.flags, ref.flags)
    ok = ref.flags == 0
    np.testing.assert_allclose(got.cop_margin[ok], ref.cop_margin[ok], atol=1e-4)


@pytest.mark.parametrize("name", ["paper", "moco-squat"])
def test_warp_matches_reference(name, rng):
    model = sim.preset(name)
    q, qd, a = random_states(model, rng, 96)
    delta = rng.choice([-0.02, 0.0, 0.02], size=a.shape)
    control = np.clip(a + delta, 0, 1)
    got = sim.Simulator(model).rollout(q, qd, a, control, 20)
    ref = reference.rollout(model, q, qd, a, control, 20)
    _compare(got, ref)
    assert (ref.flags == 0).sum() >= 10  # the comparison covered feasible candidates too
    if model.joint_locked.any():
        np.testing.assert_array_equal(got.q[:, model.joint_locked], 0.0)


def test_schedule_activation_dynamics_and_trajectory(paper, rng):
    q, qd, a = random_states(paper, rng, 24)
    schedule = rng.uniform(0.0, 0.6, (24, 4, paper.nmuscle))
    warp_sim = sim.Simulator(paper, activation_dynamics=True)
    got = warp_sim.rollout(q, qd, a, schedule, 20, record_every=5)
    ref = reference.rollout(paper, q, qd, a, schedule, 20, activation_dynamics=True, record_every=5)
    _compare(got, ref)
    np.testing.assert_array_equal(got.trajectory.step, [5, 10, 15, 20])
    np.testing.assert_allclose(got.trajectory.q, ref.trajectory.q, atol=1e-5)
    np.testing.assert_allclose(got.trajectory.activation, ref.trajectory.activation, atol=1e-6)
    np.testing.assert_allclose(got.trajectory.q[:, -1], got.q)
    # activation dynamics: activations lag the excitation instead of jumping to it
    assert np.abs(got.activation - schedule[:, -1]).max() > 1e-3


def test_every_output_written(paper, paper_sim, rng):
    """Poison the output buffers with inf/sentinel first; every field must be overwritten."""
    q, qd, a = random_states(paper, rng, 40)
    buf = paper_sim.buffers(40, 1, 4)
    for name in OUT_NAMES + ("traj_q", "traj_qd", "traj_act"):
        buf[name].fill_(-7 if name == "flags_out" else float("inf"))
    for name, value in (("q_start", q), ("qd_start", qd), ("act_start", a), ("control", a[:, None])):
        buf[name].assign(value.astype(np.float32))
    paper_sim.launch(buf, 20, record_every=5)
    for name in OUT_NAMES + ("traj_q", "traj_qd", "traj_act"):
        values = buf[name].numpy()
        if name == "flags_out":
            assert (values >= 0).all()
        else:
            assert np.isfinite(values).all(), name


@pytest.mark.parametrize("lanes", [1, None])
def test_threads_split_gives_same_result(paper, rng, lanes):
    """A batch split into chunks over a thread pool (3 chunks here, the last lane group partial)
    gives the same result as one launch."""
    nbatch = 3 * 512 + 37
    q, qd, a = random_states(paper, rng, nbatch)
    one = sim.Simulator(paper, threads=1, lanes=lanes).rollout(q, qd, a, a, 10)
    two = sim.Simulator(paper, threads=2, lanes=lanes)
    calls = []
    two._pool.submit = lambda fn, *args, submit=two._pool.submit: calls.append(args) or submit(fn, *args)
    split = two.rollout(q, qd, a, a, 10)
    assert len(calls) == 3 and sum(count for _, count in calls) == nbatch
    np.testing.assert_array_equal(one.q, split.q)
    np.testing.assert_array_equal(one.cost, split.cost)
    np.testing.assert_array_equal(one.flags, split.flags)


def _balancing_activations(model, q):
    act, residual = sim.hold_activations(model, q)
    assert np.abs(residual).max() < 1e-3  # N m
    # independent check of the held torque: MuJoCo's gravity bias at the same pose
    mujoco = pytest.importorskip("mujoco")
    from muscleplan.sim.mjcf import to_mjcf

    mj = mujoco.MjModel.from_xml_string(to_mjcf(model))
    data = mujoco.MjData(mj)
    data.qpos[:] = np.ravel(q)[~model.joint_locked]
    mujoco.mj_forward(mj, data)
    # what the muscles hold plus what the passive joint torques do (the knee capsule) is gravity's
    passive = reference.limit_torque(model, q, np.zeros_like(q))[0]
    np.testing.assert_allclose(
        (sim.gravity_torque(model, q)[0] + passive)[~model.joint_locked], data.qfrc_bias, rtol=1e-8, atol=1e-8
    )
    return act


def test_standing_balanced_stays_put(paper):
    """Holding activations for a quiet standing pose: 1 s later the pose is unchanged and the
    COP stayed inside the foot, at the horizontal position of the whole-body COM."""
    q = np.array([[0.03, 0.05, 0.06, 0.02]])
    act = _balancing_activations(paper, q)[None]
    out = sim.Simulator(paper, threads=1).rollout(q, np.zeros((1, 4)), act, act, 1000, record_every=100)
    assert out.flags[0] == 0
    np.testing.assert_allclose(out.q, q, atol=np.radians(0.5))
    kin = sim.kinematics(paper, q)
    com_x = (paper.body_mass @ kin.body_pos[0, :, 0] + paper.foot_mass * paper.foot_com[0]) / paper.total_mass
    expected_margin = min(com_x - paper.heel_x, paper.toe_x - com_x)
    assert abs(out.cop_margin[0] - expected_margin) < 2e-3  # static: COP under the COM


def test_lean_forward_loses_balance(paper):
    """A forward lean held by the muscles, whole-body COM ahead of the toes: the static COP
    (under the COM) leaves the foot. The same solve for a lean over the mid-foot does not."""
    poses = np.array([[0.3, 0.05, 0.5, 0.1], [0.03, 0.05, 0.06, 0.02]])
    out_flags, margins, expected = [], [], []
    for q in poses:
        act = _balancing_activations(paper, q[None])[None]
        out = sim.Simulator(paper, threads=1).rollout(q[None], np.zeros((1, 4)), act, act, 20)
        kin = sim.kinematics(paper, q[None])
        com_x = (paper.body_mass @ kin.body_pos[0, :, 0] + paper.foot_mass * paper.foot_com[0]) / paper.total_mass
        out_flags.append(out.flags[0])
        margins.append(out.cop_margin[0])
        expected.append(min(com_x - paper.heel_x, paper.toe_x - com_x))
    assert expected[0] < -0.02 and expected[1] > 0.02  # the poses are what the test claims
    assert out_flags[0] & sim.FLAG_BALANCE and not out_flags[1] & sim.FLAG_BALANCE
    np.testing.assert_allclose(margins, expected, atol=3e-3)


def test_passive_lean_on_ankle_stop_loses_balance(paper):
    """Muscles off, knee/hip/lumbar locked: a rigid body leaning on its dorsiflexion stop.
    Only the passive limit torque holds it, that moment tips the COP past the toes."""
    locked = dataclasses.replace(paper, joint_locked=np.array([False, True, True, True]))
    q = np.array([[paper.joint_max[0] + np.radians(13), 0.0, 0.0, 0.0], [0.02, 0.0, 0.0, 0.0]])
    zero = np.zeros((2, paper.nmuscle))
    out = sim.Simulator(locked, threads=1).rollout(q, np.zeros((2, 4)), zero, zero, 20)
    assert out.flags[0] & sim.FLAG_BALANCE and out.cop_margin[0] < 0
    assert not out.flags[1] & sim.FLAG_BALANCE


def test_limit_and_nonfinite_flags(paper, paper_sim):
    q = np.array([[0.0, paper.joint_max[1] - 1e-3, 0.1, 0.0], [0.1, 0.2, 0.2, 0.1]])
    qd = np.array([[0.0, 5.0, 0.0, 0.0], [0.0, 1e30, -1e30, 0.0]])
    a = np.full((2, paper.nmuscle), 0.1)
    out = paper_sim.rollout(q, qd, a, a, 20)
    assert out.flags[0] & sim.FLAG_JOINT_LIMIT
    assert out.flags[1] & sim.FLAG_NONFINITE
    assert np.isfinite(out.q[1]).all()  # the last finite state is kept


def test_rollout_rejects_bad_input(paper_sim, paper):
    nm = paper.nmuscle
    with pytest.raises(ValueError, match="q has shape"):
        paper_sim.rollout(np.zeros((2, 3)), np.zeros((2, 4)), np.zeros((2, nm)), np.zeros((2, nm)), 5)
    with pytest.raises(ValueError, match="control has shape"):
        paper_sim.rollout(np.zeros((2, 4)), np.zeros((2, 4)), np.zeros((2, nm)), np.zeros((2, nm + 1)), 5)
    with pytest.raises(ValueError, match="steps"):
        paper_sim.rollout(np.zeros((2, 4)), np.zeros((2, 4)), np.zeros((2, nm)), np.zeros((2, 3, nm)), 5)
    with pytest.raises(ValueError, match="NaN"):
        paper_sim.rollout(np.full((2, 4), np.nan), np.zeros((2, 4)), np.zeros((2, nm)), np.zeros((2, nm)), 5)
    with pytest.raises(ValueError, match="device 'cuda:7'"):
        sim.Simulator(paper, device="cuda:7")


def test_by_value_parameter_layout_matches_arrays(paper, rng):
    """The CUDA kernel's parameter layout (by-value matrices), run on the CPU, gives the same
    rollouts as the CPU layout (arrays), so CI checks the code the GPU runs: to float32 rounding
    (the path polynomials of the leg muscles are summed in another order; a layout error would
    be orders of magnitude larger)."""
    q, qd, a = random_states(paper, rng, 64)
    control = np.clip(a + rng.choice([-0.05, 0.0, 0.05], a.shape), 0, 1)
    arrays = sim.Simulator(paper, device="cpu", threads=1, lanes=1).rollout(q, qd, a, control, 30, record_every=10)
    matrix = sim.Simulator(paper, device="cpu", threads=1, lanes=1, by_value=True)
    assert matrix._kernel is not sim.Simulator(paper, device="cpu", threads=1, lanes=1)._kernel
    by_value = matrix.rollout(q, qd, a, control, 30, record_every=10)
    np.testing.assert_allclose(by_value.q, arrays.q, rtol=0, atol=1e-6)
    np.testing.assert_allclose(by_value.cost, arrays.cost, rtol=1e-5)
    np.testing.assert_array_equal(by_value.flags, arrays.flags)
    np.testing.assert_allclose(by_value.trajectory.q, arrays.trajectory.q, rtol=0, atol=1e-6)


@pytest.mark.parametrize("lanes", [1, None])
def test_translating_knee_kernels_match_reference(rng, lanes):
    """Both kernels (one candidate per thread, as on CUDA; SIMD lanes) on a knee centre moving
    along a cubic path: states, costs, flags and COP margins as the float64 reference."""
    model = dataclasses.replace(
        sim.preset("moco-squat"), knee_shift=np.array([[-0.0059, -0.0031], [0.004, -0.003], [-0.0015, 0.001]])
    )
    q, qd, a = random_states(model, rng, 64)
    control = np.clip(a + rng.choice([-0.05, 0.0, 0.05], size=a.shape), 0, 1)
    got = sim.Simulator(model, lanes=lanes).rollout(q, qd, a, control, 20)
    ref = reference.rollout(model, q, qd, a, control, 20)
    _compare(got, ref)
    pin = reference.rollout(dataclasses.replace(model, knee_shift=np.zeros((3, 2))), q, qd, a, control, 20)
    assert np.abs(pin.q - ref.q).max() > 1e-4  # the translation changed the motion the kernels matched
