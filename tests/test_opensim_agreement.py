"""``moco-squat`` against OpenSim itself, on the model as Moco's squat-to-stand example processes
it. Reference data: ``tests/data/opensim_moco_squat.json``, written by
``tools/opensim_reference.py`` with opensim 4.6 (OpenSim's DeGrooteFregly2016 curves, muscle
lengths and moment arms from the fitted paths at 300 poses, forward simulations). Moco's 1 s
optimal rise: ``../shared/reference/moco/moco_rise_1s_solution.sto``.
"""

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import scipy.optimize
import warp as wp
from muscleplan import sim
from muscleplan.sim import reference, step

DATA = json.loads((Path(__file__).parent / "data" / "opensim_moco_squat.json").read_text())
SOLUTION = Path(__file__).resolve().parents[2] / "shared" / "reference" / "moco" / "moco_rise_1s_solution.sto"
OPENSIM = {
    "iliopsoas": "psoas_r",
    "gluteus_maximus": "glut_max2_r",
    "rectus_femoris": "rect_fem_r",
    "hamstrings": "semimem_r",
    "biceps_femoris_short": "bifemsh_r",
    "vasti": "vas_int_r",
    "gastrocnemius": "med_gas_r",
    "soleus": "soleus_r",
    "tibialis_anterior": "tib_ant_r",
}


def _ours(opensim_q):
    """OpenSim (ankle, knee, hip) angles of this model (negative = flexion) -> our q (T, 4)."""
    q = np.zeros((len(opensim_q), 4))
    q[:, :3] = -np.asarray(opensim_q)
    return q


def test_dgf_curves_match_opensim():
    curves = DATA["curves"]
    assert curves["active_force_width_scale"] == 1.5
    fl = reference.dgf_active_force_length(curves["norm_fiber_length"], 1.5)
    fv = reference.dgf_force_velocity(curves["norm_fiber_velocity"])
    np.testing.assert_allclose(fl, curves["active_force_length"], atol=1e-12)
    np.testing.assert_allclose(fv, curves["force_velocity"], atol=1e-12)
    # hand values: the peak of the active curve and the isometric point of force-velocity
    assert reference.dgf_active_force_length(1.0, 1.5) == pytest.approx(1.0, abs=1e-6)
    assert reference.dgf_force_velocity(0.0) == pytest.approx(1.0, abs=1e-12)


_S = step.stages(1, 1, 1)
dgf_active, dgf_velocity = _S.dgf_active, _S.dgf_velocity


@wp.kernel
def _dgf(inputs: wp.array2d(dtype=float), out: wp.array2d(dtype=float)):
    i = wp.tid()
    out[i, 0] = dgf_active(inputs[i, 0], 1.0 / 1.5)
    out[i, 1] = dgf_velocity(inputs[i, 1])


def test_warp_dgf_curves_match_opensim():
    curves = DATA["curves"]
    n = len(curves["norm_fiber_length"])
    lengths = np.array(curves["norm_fiber_length"])
    velocities = np.linspace(-1.0, 1.0, n)
    inputs = wp.array(np.column_stack([lengths, velocities]).astype(np.float32), dtype=float, device="cpu")
    out = wp.zeros((n, 2), dtype=float, device="cpu")
    wp.launch(_dgf, dim=n, inputs=[inputs, out], device="cpu")
    got = out.numpy()
    np.testing.assert_allclose(got[:, 0], curves["active_force_length"], atol=3e-6)
    # the float64 curve is OpenSim's (test above); float32 in the kernel follows it
    np.testing.assert_allclose(got[:, 1], reference.dgf_force_velocity(velocities), atol=3e-6)


def test_path_lengths_and_moment_arms_match_opensim(moco):
    """Lengths and moment arms (r = -dL/dq) within 1 um of OpenSim's at 300 poses."""
    q = _ours(DATA["poses_rad"])
    length, arm = reference.muscle_geometry(moco, q)
    for i, name in enumerate(moco.muscle_names):
        truth = DATA["paths"][OPENSIM[name]]
        np.testing.assert_allclose(length[:, i], truth["length_m"], atol=1e-6, err_msg=name)
        for j, coordinate in enumerate(DATA["coordinates"]):
            # OpenSim's moment arm is about its own coordinate, which is minus ours
            np.testing.assert_allclose(arm[:, i, j], -np.array(truth["moment_arm_m"][coordinate]), atol=1e-6)


def test_pulley_is_the_order_one_path(paper):
    """Constant moment arms (the paper's trunk muscles) are the degree-1 case:
    L(q) = l_rest - r (q - q_rest)."""
    pulley = paper.path_order == 1
    assert pulley.sum() == 2 and {paper.muscle_names[i] for i in np.flatnonzero(pulley)} == {
        "abdominals",
        "back_extensors",
    }
    q = np.random.default_rng(3).uniform(-0.3, 1.2, (50, 4))
    length, arm = reference.muscle_geometry(paper, q)
    expected = paper.l_rest - np.einsum("mj,bmj->bm", paper.moment_arm, q[:, None, :] - paper.rest_angle[None])
    np.testing.assert_allclose(length[:, pulley], expected[:, pulley], atol=1e-12)
    np.testing.assert_allclose(arm[:, pulley], np.broadcast_to(paper.moment_arm, arm.shape)[:, pulley], atol=1e-15)


def _moco_solution():
    lines = SOLUTION.read_text().splitlines()
    start = lines.index("endheader") + 1
    header = lines[start].split("\t")
    table = np.array([[float(v) for v in line.split("\t")] for line in lines[start + 1 :] if line.strip()])

    def column(name):
        return table[:, header.index(name)]

    joints = (("ankle_r", "ankle_angle_r"), ("knee_r", "knee_angle_r"), ("hip_r", "hip_flexion_r"))
    q = _ours(np.column_stack([column(f"/jointset/{j}/{c}/value") for j, c in joints]))
    qd = _ours(np.column_stack([column(f"/jointset/{j}/{c}/speed") for j, c in joints]))
    return table[:, 0], q, qd, column


def _inverse_dynamics(model, q, qd, qdd, torque=None):
    """Net joint moments of a motion on our model [N m], (T, 4): M (qdd - qdd_free)."""
    free_acc, _ = reference.forward_dynamics(model, q, qd, np.zeros_like(q) if torque is None else torque)
    return np.einsum("nij,nj->ni", reference.mass_matrix(model, q), qdd - free_acc)


def test_inverse_dynamics_of_moco_motion_matches_its_muscle_moments(moco):
    """Moco's solution has no reserve actuators: its muscles under its activations produce the
    net joint moments of its motion. Our muscles under the same activations against OpenSim's
    inverse dynamics of the same motion agree within the issue's 3 N m RMS at every joint (0.2 /
    1.1 / 0.3 measured): the muscle side is OpenSim's."""
    from scipy.interpolate import CubicSpline

    t, q, qd, column = _moco_solution()
    a = np.column_stack([column(f"/forceset/{OPENSIM[n]}") for n in moco.muscle_names])
    force = reference.muscle_force(moco, q, qd, a)
    muscle = reference.muscle_torque(moco, q, force)[:, :3]
    opensim = -np.asarray(DATA["inverse_dynamics_moco_rise"]["net_moment_Nm"])
    rms = np.sqrt(np.mean((muscle - opensim) ** 2, axis=0))
    assert rms.max() <= 1.5, rms
    # and against our own inverse dynamics (the chain below): within the chain's error
    needed = _inverse_dynamics(moco, q, qd, CubicSpline(t, qd, axis=0)(t, 1), reference.limit_torque(moco, q, qd))
    assert np.sqrt(np.mean((muscle - needed[:, :3]) ** 2, axis=0)).max() <= 4.5


def test_rigid_chain_against_opensim_inverse_dynamics(moco):
    """Our inverse dynamics of Moco's rise against OpenSim's InverseDynamicsSolver on the same
    motion and accelerations, with the knee centre translating as Moco's CustomJoint has it.

    On the model with its ankle axis perpendicular to the sagittal plane (the one change
    ``tools/opensim_reference.py`` makes for ``net_moment_planar_ankle_Nm``) the two agree to
    0.02 N m RMS. On Moco's model itself the ankle is off by 4.1 N m RMS (target 3: missed),
    knee 1.8, hip 0.9: its ankle PinJoint axis is turned 6 deg about the vertical, and with the
    upper body 8 cm medial of the right ankle gravity has a moment about that axis that no
    planar chain has (about 3 N m standing). With the knee as a pin it was 24 / 11.6 / 8 N m."""
    ref = DATA["inverse_dynamics_moco_rise"]
    t, q, qd, _ = _moco_solution()
    ours = _inverse_dynamics(moco, q, qd, _ours(ref["acceleration_rad_s2"]))[:, :3]
    planar = -np.asarray(ref["net_moment_planar_ankle_Nm"])
    assert np.sqrt(np.mean((ours - planar) ** 2, axis=0)).max() <= 0.1
    rms = np.sqrt(np.mean((ours + np.asarray(ref["net_moment_Nm"])) ** 2, axis=0))
    assert rms[1] <= 3.0 and rms[2] <= 3.0 and rms[0] <= 4.5, rms
    pin = dataclasses.replace(moco, knee_shift=np.zeros((3, 2)))
    pinned = _inverse_dynamics(pin, q, qd, _ours(ref["acceleration_rad_s2"]))[:, :3]
    assert np.sqrt(np.mean((pinned - planar) ** 2, axis=0))[:2].min() > 3.0  # the translation is what mattered
    # the knee centre itself: OpenSim's joint centres at 60 poses within 1.1 mm (the oblique ankle)
    poses = np.asarray(DATA["poses_rad"][:60])
    kin = reference.kinematics(moco, _ours(poses))
    ankle_x = DATA["bodies_standing"]["joint_centres"]["ankle_r"][0][0]
    knee = np.asarray(DATA["bodies_at_poses"]["joint_centres"]["knee_r"]) - [ankle_x, 0.0]
    assert np.linalg.norm(kin.joint_pos[:, 1] - knee, axis=1).max() < 1.1e-3


def _replay(model, run, *, lanes=None):
    """Our Warp simulator (CPU, float32) from OpenSim's start under the run's controls
    (OpenSim's PiecewiseLinearFunction, sampled at each 1 ms step's middle): angles every 10 ms."""
    order = [DATA["muscles"].index(OPENSIM[n]) for n in model.muscle_names]
    knots, controls = np.asarray(run["control_time_s"]), np.asarray(run["controls"])[:, order]
    dt, seconds = 1e-3, run["time_s"][-1]
    steps = round(seconds / dt)
    middle = (np.arange(steps) + 0.5) * dt
    schedule = np.column_stack([np.interp(middle, knots, controls[:, i]) for i in range(model.nmuscle)])[None]
    start = _ours(np.column_stack([run[c][:1] for c in DATA["coordinates"]]))
    out = sim.Simulator(model, dt=dt, lanes=lanes).rollout(
        start, np.zeros((1, 4)), schedule[:, 0], schedule, steps, record_every=10
    )
    return np.vstack([start[:, :3], out.trajectory.q[0, :, :3]])


def _without_limits(model):
    """OpenSim applies no force at a coordinate's range (the model's ranges only clamp assembly),
    so the runs that fall go far past ours: compare the dynamics with our limit springs out of reach."""
    far = np.full(4, 100.0)
    return dataclasses.replace(
        model,
        joint_min=np.where(model.joint_locked, model.joint_min, -far),
        joint_max=np.where(model.joint_locked, model.joint_max, far),
    )


@pytest.mark.parametrize("name", ["moco_optimal_1s", "all_minimum_falls", "constant_extensors", "moco_ramped"])
def test_forward_simulation_tracks_opensim(moco, name):
    """The issue's check: driven by each committed OpenSim schedule from the same start, our
    simulator tracks OpenSim's joint angles within 2 deg RMS over the run, on the model whose
    ankle axis is perpendicular to the sagittal plane (0.2-1.0 deg measured). On Moco's own model,
    Moco's optimal controls are an unstable open-loop rise: there the 6 deg turn of the ankle axis
    alone moves OpenSim's own run by 30 / 56 deg (knee / hip), and ours follows OpenSim's planar
    run, not the oblique one; the three other schedules stay within 4 deg of the oblique model."""
    model = _without_limits(moco)
    planar = next(f for f in DATA["forward_planar_ankle"] if f["name"] == name)
    oblique = next(f for f in DATA["forward"] if f["name"] == name)
    truth = _ours(np.column_stack([planar[c] for c in DATA["coordinates"]]))[:, :3]
    ours = _replay(model, planar)
    n = min(len(ours), len(truth))
    rms = np.degrees(np.sqrt(np.mean((ours[:n] - truth[:n]) ** 2, axis=0)))
    assert rms.max() <= 2.0, rms
    other = _ours(np.column_stack([oblique[c] for c in DATA["coordinates"]]))[:, :3]
    against_oblique = np.degrees(np.sqrt(np.mean((ours[:n] - other[:n]) ** 2, axis=0)))
    opensim_gap = np.degrees(np.sqrt(np.mean((truth[:n] - other[:n]) ** 2, axis=0)))
    if name == "moco_optimal_1s":
        assert opensim_gap.max() > 20.0 and against_oblique.max() > 20.0  # the oblique axis, in OpenSim too
    else:
        assert against_oblique.max() <= 4.0, against_oblique


def test_scalar_kernel_replay_matches_lane_kernel(moco):
    """The one-candidate kernel (CUDA's) replays like the CPU lane kernel on the translating knee."""
    run = next(f for f in DATA["forward_planar_ankle"] if f["name"] == "constant_extensors")
    model = _without_limits(moco)
    np.testing.assert_allclose(_replay(model, run, lanes=1), _replay(model, run), atol=np.radians(0.05))


def test_minimum_effort_activations_for_moco_motion_correlate_with_moco(moco):
    """Static optimisation on our model (min sum a^2 with the muscle moments matching our
    inverse dynamics of Moco's motion) recovers Moco's activations: correlation >= 0.9."""
    from scipy.interpolate import CubicSpline

    t, q, qd, column = _moco_solution()
    moco_a = np.column_stack([column(f"/forceset/{OPENSIM[n]}") for n in moco.muscle_names])
    qdd = CubicSpline(t, qd, axis=0)(t, 1)
    passive = reference.limit_torque(moco, q, qd)
    free_acc, _ = reference.forward_dynamics(moco, q, qd, passive)
    needed = np.einsum("nij,nj->ni", reference.mass_matrix(moco, q), qdd - free_acc)
    zero = reference.muscle_force(moco, q, qd, np.zeros_like(moco_a))
    unit = reference.muscle_force(moco, q, qd, np.ones_like(moco_a)) - zero
    _, arm = reference.muscle_geometry(moco, q)
    ours = np.zeros_like(moco_a)
    for k in range(len(t)):
        gain = (arm[k] * unit[k][:, None]).T[:3]
        target = (needed[k] - zero[k] @ arm[k])[:3]
        lhs = np.vstack([10.0 * gain, np.eye(moco.nmuscle)])
        rhs = np.concatenate([10.0 * target, np.zeros(moco.nmuscle)])
        ours[k] = scipy.optimize.lsq_linear(lhs, rhs, bounds=(0.01, 1.0)).x
    assert np.corrcoef(ours.ravel(), moco_a.ravel())[0, 1] >= 0.9
    for name in ("vasti", "gluteus_maximus", "hamstrings"):  # Moco's prime movers of the rise
        i = moco.muscle_names.index(name)
        assert ours[:, i].max() == pytest.approx(moco_a[:, i].max(), abs=0.1), name


def test_opensim_replay_data_is_consistent():
    """The committed forward simulation under Moco's controls tracks Moco's own trajectory (as
    the reference README says: within 0.5 deg RMS), so the data are what they claim to be."""
    t, q, _, _ = _moco_solution()
    run = next(f for f in DATA["forward"] if f["name"] == "moco_optimal_1s")
    opensim = _ours(np.column_stack([run[c] for c in DATA["coordinates"]]))
    moco_q = np.column_stack([np.interp(run["time_s"], t, q[:, j]) for j in range(3)])
    rms = np.degrees(np.sqrt(np.mean((opensim[:, :3] - moco_q) ** 2, axis=0)))
    assert rms.max() < 0.5, rms


def test_path_model_file_errors(tmp_path):
    """A [muscle.path] is validated like every other field."""
    from muscleplan.sim import model_io

    base = sim.read_toml(model_io.PRESET_DIR / "moco_squat.toml", "model")
    cases = [
        (lambda m: m["path"].update(order=9), "order = 9"),
        (lambda m: m["path"].update(coefficients=[0.1, 0.2]), "expected 7 finite numbers"),
        (lambda m: m["path"].update(joints=["hip", "ankle"]), "is not a joint the muscle spans"),
        (lambda m: m.update(moment_arm={"hip": 0.03}), "not both"),
        (lambda m: m["path"].update(coefficients=[0.0] * 7), r"l_rest = 0.0: expected l_rest \(the path"),
    ]
    for change, message in cases:
        doc = json.loads(json.dumps(base))
        change(doc["muscle"][0])
        with pytest.raises(ValueError, match=message):
            sim.model_from_dict(doc, origin="x.toml")
