"""Rigid chain: invariants, CPU MuJoCo as the reference, closed-form physics."""

import dataclasses
import math

import numpy as np
import pytest
from muscleplan import sim
from muscleplan.sim import reference
from muscleplan.sim.mjcf import to_mjcf

from tests.conftest import random_states

mujoco = pytest.importorskip("mujoco")


def _free(model):
    return ~model.joint_locked


@pytest.mark.parametrize("name", ["paper", "moco-squat"])
def test_mass_matrix_symmetric_positive_definite(name, rng):
    model = sim.preset(name)
    q, _, _ = random_states(model, rng, 32, spread=0.6)
    mass = sim.mass_matrix(model, q)
    np.testing.assert_allclose(mass, mass.transpose(0, 2, 1), atol=1e-12)
    assert np.linalg.eigvalsh(mass).min() > 0.0


@pytest.mark.parametrize("name", ["paper", "moco-squat"])
def test_forward_dynamics_matches_mujoco(name, rng):
    """Same chain written as MJCF: qacc and M agree to 1e-8 in float64. MJCF hinges cannot move
    their centre, so moco-squat's translating knee is pinned here (its knee centre is held to
    OpenSim's own dynamics in test_opensim_agreement, and to closed-form checks below)."""
    model = dataclasses.replace(sim.preset(name), knee_shift=np.zeros((3, 2)))
    mj = mujoco.MjModel.from_xml_string(to_mjcf(model))
    data = mujoco.MjData(mj)
    free = _free(model)
    q, qd, _ = random_states(model, rng, 16, spread=0.7, speed=2.0)
    tau = rng.uniform(-80.0, 80.0, (16, 4))
    tau[:, ~free] = 0.0
    ours, _ = reference.forward_dynamics(model, q, qd, tau)
    for i in range(16):
        data.qpos[:] = q[i, free]
        data.qvel[:] = qd[i, free]
        data.qfrc_applied[:] = tau[i, free]
        mujoco.mj_forward(mj, data)
        np.testing.assert_allclose(ours[i, free], data.qacc, rtol=1e-8, atol=1e-8)
        full = np.zeros((mj.nv, mj.nv))
        mujoco.mj_fullM(mj, data, full)
        ours_m = sim.mass_matrix(model, q[i : i + 1])[0][np.ix_(free, free)]
        if model.joint_locked.any():
            continue  # a locked joint welds links: compare accelerations only
        np.testing.assert_allclose(ours_m, full, rtol=1e-8, atol=1e-10)


def test_warp_accelerations_match_reference(paper, paper_sim, rng):
    """One step from rest-free states: (qd1 - qd0) / dt is the kernel's qdd."""
    q, qd, a = random_states(paper, rng, 64)
    out = paper_sim.rollout(q, qd, a, a, 1)
    expected = reference.dynamics(paper, q, qd, a).qdd
    got = (out.qd - qd.astype(np.float32)) / paper_sim.dt
    np.testing.assert_allclose(got, expected, rtol=2e-3, atol=5e-3 * np.abs(expected).max())


def _passive_chain(model, **changes):
    """Muscles off (F_max ~ 0), no damping, joint limits far away, no capsule: a free 4-link
    pendulum."""
    far = np.full(4, 100.0)
    return dataclasses.replace(
        model,
        f_max=model.f_max * 1e-12,
        joint_min=-far,
        joint_max=far,
        limit_damping=0.0,
        joint_damping=np.zeros(4),
        joint_capsule=np.array([[0.0, 1.0]] * 4),
        **changes,
    )


def _energy_drift(model, q0, dt):
    """Semi-implicit Euler from rest at q0 for 1 s on the float64 reference: the largest energy
    error [J] and the largest kinetic energy reached [J]."""
    q, qd = q0.copy(), np.zeros((1, 4))
    e0, drift, scale = reference.energy(model, q, qd)[0], 0.0, 0.0
    for _ in range(round(1.0 / dt)):
        qdd, _ = reference.forward_dynamics(model, q, qd, reference.limit_torque(model, q, qd))
        qd = np.where(model.joint_locked, 0.0, qd + qdd * dt)
        q = q + qd * dt
        drift = max(drift, abs(reference.energy(model, q, qd)[0] - e0))
        scale = max(scale, 0.5 * float(qd[0] @ sim.mass_matrix(model, q)[0] @ qd[0]))
    return drift, scale


def test_energy_drift_first_order(paper):
    """Semi-implicit Euler is first order: with muscles off and no damping the energy error over
    1 s stays below C * dt * E_scale and halves with dt. E_scale = max kinetic energy reached."""
    # Hanging chain (gravity reversed) swinging with large amplitude: regular, not chaotic.
    model = _passive_chain(paper, gravity=-paper.gravity)
    q0 = np.array([[0.6, -0.5, 0.4, -0.3]])
    errors = []
    for dt in (1e-3, 5e-4):
        drift, scale = _energy_drift(model, q0, dt)
        errors.append(drift)
        # Bound: |dE| <= C dt E_scale with C = 20 /s (an oscillation at a few Hz; symplectic-like
        # schemes keep the error bounded and proportional to dt).
        assert drift <= 20.0 * dt * scale, (dt, drift, scale)
    assert 1.6 < errors[0] / errors[1] < 2.5  # first order in dt


def test_pendulum_period_warp_locked_joints(paper):
    """Knee, hip and lumbar locked: the body is one rigid physical pendulum about the ankle.
    Hanging (gravity reversed), small swings: T = 2 pi sqrt(I_A / (m g d)). Exercises the
    kernel's locked-joint folding and composite-link inertia in float32."""
    locked = np.array([False, True, True, True])
    model = _passive_chain(paper, gravity=-paper.gravity, joint_locked=locked)
    sim_cpu = sim.Simulator(model, threads=1)
    q0 = np.array([[0.02, 0.0, 0.0, 0.0]])
    steps = 4000
    out = sim_cpu.rollout(
        q0, np.zeros((1, 4)), np.zeros((1, model.nmuscle)), np.zeros((1, model.nmuscle)), steps, record_every=1
    )
    angle = out.trajectory.q[0, :, 0]
    np.testing.assert_allclose(out.trajectory.q[0, :, 1:], 0.0, atol=1e-7)  # locked stay put
    t = out.trajectory.step * sim_cpu.dt
    up = np.flatnonzero((angle[:-1] < 0) & (angle[1:] >= 0))
    crossings = t[up] - angle[up] * (t[up + 1] - t[up]) / (angle[up + 1] - angle[up])
    period = np.diff(crossings).mean()
    kin = sim.kinematics(model, np.zeros((1, 4)))
    rel = kin.body_pos[0] - np.array([0.0, model.ankle_height])
    inertia_ankle = np.sum(model.body_mass * (rel**2).sum(1) + model.body_inertia)
    mass = model.body_mass.sum()
    d = np.linalg.norm(model.body_mass @ rel / mass)
    expected = 2 * math.pi * math.sqrt(inertia_ankle / (mass * paper.gravity * d))
    # small-angle amplitude 0.02 rad adds (1 + a^2/16) = 2.5e-5; Euler phase error ~ (w dt)^2
    assert abs(period - expected) / expected < 5e-4, (period, expected)


def test_sign_conventions(paper):
    """Dorsiflexion tips the knee forward; knee flexion puts the hip behind the knee; hip and
    lumbar flexion bring the head forward; flexors have positive moment arms."""

    def joint(q):
        return sim.kinematics(paper, np.array([q]))

    base = joint([0, 0, 0, 0])
    assert joint([0.2, 0, 0, 0]).joint_pos[0, 1, 0] > base.joint_pos[0, 1, 0] + 0.05
    kin = joint([0.0, 0.5, 0, 0])
    assert kin.joint_pos[0, 2, 0] < kin.joint_pos[0, 1, 0] - 0.1
    head = paper.body_names.index("head")
    assert joint([0, 0, 0.5, 0]).body_pos[0, head, 0] > 0.3
    assert joint([0, 0, 0, 0.5]).body_pos[0, head, 0] > 0.2
    r = dict(zip(paper.muscle_names, paper.moment_arm))
    assert r["iliopsoas"][2] > 0 and r["gluteus_maximus"][2] < 0
    assert r["vasti"][1] < 0 and r["hamstrings"][1] > 0 and r["hamstrings"][2] < 0
    assert r["tibialis_anterior"][0] > 0 and r["soleus"][0] < 0
    assert r["gastrocnemius"][1] > 0 and r["gastrocnemius"][0] < 0
    # a flexor shortens when its joint flexes
    length, _ = reference.muscle_state(paper, np.array([[0, 0, 0.3, 0]]), np.zeros((1, 4)))
    assert length[0, paper.muscle_index("iliopsoas")] < paper.l_rest[paper.muscle_index("iliopsoas")]


def _cubic_knee(model):
    """moco-squat's knee with an exaggerated cubic centre path (every term of d, d', d'' used)."""
    shift = np.array([[-0.0059, -0.0031], [0.004, -0.003], [-0.0015, 0.001]])
    return dataclasses.replace(model, knee_shift=shift)


def test_translating_knee_kinematics_closed_form(rng):
    """The knee centre sits at n_0 + d(q_knee) in the shank frame; body Jacobians are the
    derivatives of the body positions and the bias accelerations are d/dt (J) qd (central
    differences, float64)."""
    model = _cubic_knee(sim.preset("moco-squat"))
    q, qd, _ = random_states(model, rng, 8, spread=0.7, speed=2.0)
    q[:, 1] = rng.uniform(0.1, 2.0, 8)
    kin = reference.kinematics(model, q, qd)
    phi0 = q[:, 0]
    shift = reference.knee_shift(model, q[:, 1])[0]
    local = model.link_next[0] + shift
    knee = np.stack(
        [
            local[:, 0] * np.cos(phi0) + local[:, 1] * np.sin(phi0),
            -local[:, 0] * np.sin(phi0) + local[:, 1] * np.cos(phi0),
        ],
        -1,
    )
    np.testing.assert_allclose(kin.joint_pos[:, 1], knee + [0.0, model.ankle_height], atol=1e-15)
    h = 1e-6
    for j in range(4):
        step = np.zeros(4)
        step[j] = h
        fd = (reference.kinematics(model, q + step).body_pos - reference.kinematics(model, q - step).body_pos) / (2 * h)
        np.testing.assert_allclose(kin.jacobian[..., j], fd, atol=1e-8)
    dt = 1e-6
    jdot = (
        np.einsum("nbcj,nj->nbc", reference.kinematics(model, q + qd * dt).jacobian, qd)
        - np.einsum("nbcj,nj->nbc", reference.kinematics(model, q - qd * dt).jacobian, qd)
    ) / (2 * dt)
    np.testing.assert_allclose(kin.bias_accel, jdot, atol=1e-6)


def test_translating_knee_conserves_energy():
    """Muscles off, no damping: the chain with a moving knee centre keeps its energy to first
    order in dt (an inconsistent mass matrix or bias term would drift at any dt)."""
    model = _passive_chain(_cubic_knee(sim.preset("moco-squat")), gravity=-9.81)
    q0 = np.array([[0.5, 1.2, -0.4, 0.0]])
    errors = []
    for dt in (1e-3, 5e-4):
        drift, scale = _energy_drift(model, q0, dt)
        errors.append(drift)
        # this hanging chain swings faster than the paper's (C ~ 110-140 /s, with or without the
        # translation; a wrong mass matrix or bias term would not shrink with dt)
        assert drift <= 200.0 * dt * scale, (dt, drift, scale)
    assert 1.6 < errors[0] / errors[1] < 2.5, errors  # first order: the scheme's error, not the model's
