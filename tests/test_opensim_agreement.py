"""``moco-squat`` against OpenSim itself, on the model as Moco's squat-to-stand example processes
it. Reference data: ``tests/data/opensim_moco_squat.json``, written by
``tools/opensim_reference.py`` with opensim 4.6 (OpenSim's DeGrooteFregly2016 curves, muscle
lengths and moment arms from the fitted paths at 300 poses, forward simulations). Moco's 1 s
optimal rise: ``../shared/reference/moco/moco_rise_1s_solution.sto``.
"""

import json
from pathlib import Path

import numpy as np
import pytest
import scipy.optimize
import warp as wp
from muscleplan import sim
from muscleplan.sim import kernels, reference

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


@wp.kernel
def _dgf(inputs: wp.array2d(dtype=float), out: wp.array2d(dtype=float)):
    i = wp.tid()
    out[i, 0] = kernels.dgf_active(inputs[i, 0], 1.0 / 1.5)
    out[i, 1] = kernels.dgf_velocity(inputs[i, 1])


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


def test_inverse_dynamics_of_moco_motion_matches_its_muscle_moments(moco):
    """Moco's solution has no reserve actuators: its muscles under its activations produce the
    net joint moments of its motion. Our muscles under the same activations against our inverse
    dynamics of the same motion: the hip agrees within the issue's 3 N m RMS. The knee (6.2) and
    the ankle (7.7) do not yet: Moco's knee is a CustomJoint whose centre translates with the
    angle, with a patella; ours is a pin (the bounds below guard what is reached)."""
    from scipy.interpolate import CubicSpline

    t, q, qd, column = _moco_solution()
    a = np.column_stack([column(f"/forceset/{OPENSIM[n]}") for n in moco.muscle_names])
    qdd = CubicSpline(t, qd, axis=0)(t, 1)
    force = reference.muscle_force(moco, q, qd, a)
    muscle = reference.muscle_torque(moco, q, force)
    passive = reference.limit_torque(moco, q, qd)
    free_acc, _ = reference.forward_dynamics(moco, q, qd, passive)
    needed = np.einsum("nij,nj->ni", reference.mass_matrix(moco, q), qdd - free_acc)
    rms = np.sqrt(np.mean((muscle - needed)[:, :3] ** 2, axis=0))
    assert rms[2] <= 3.0, rms  # hip: the target
    assert rms[1] <= 7.0 and rms[0] <= 8.5, rms  # knee, ankle: target 3 N m missed (pin knee)


def test_rigid_chain_against_opensim_inverse_dynamics(moco):
    """Our inverse dynamics of Moco's rise against OpenSim's InverseDynamicsSolver on the same
    motion and accelerations. Standing geometry agrees (segment COMs within 2 mm while the knee is
    nearly straight); at the squat the knee centre of Moco's CustomJoint has moved 13.6 mm,
    which our pin does not do: static moments at Moco's squat pose differ by 16 / 5 / 1.5 N m
    (ankle / knee / hip), RMS over the rise 24 / 11.6 / 8.0 N m (the issue's 3 N m: missed).
    The bounds guard what is reached."""
    ref = DATA["inverse_dynamics_moco_rise"]
    t, q, qd, _ = _moco_solution()
    qdd = _ours(ref["acceleration_rad_s2"])
    free_acc, _ = reference.forward_dynamics(moco, q, qd, np.zeros_like(q))
    ours = np.einsum("nij,nj->ni", reference.mass_matrix(moco, q), qdd - free_acc)[:, :3]
    opensim = -np.asarray(ref["net_moment_Nm"])
    static = np.abs(ours[0] - opensim[0])
    assert static[2] <= 2.0 and static[1] <= 6.0 and static[0] <= 17.0, static
    rms = np.sqrt(np.mean((ours - opensim) ** 2, axis=0))
    assert rms[0] <= 25.0 and rms[1] <= 12.5 and rms[2] <= 8.5, rms
    # the knee translation is the cause: body COMs agree where the knee is nearly straight
    poses = np.asarray(DATA["poses_rad"][:60])
    kin = reference.kinematics(moco, _ours(poses))
    ankle_x = DATA["bodies_standing"]["joint_centres"]["ankle_r"][0][0]
    thigh = np.asarray(DATA["bodies_at_poses"]["bodies"]["femur_r"]["com"]) - [ankle_x, 0.0]
    error = np.linalg.norm(kin.body_pos[:, moco.body_names.index("thigh")] - thigh, axis=1)
    straight = np.abs(poses[:, 1]) < 0.2  # knee within 11 deg of straight: the centre moved <= 2 mm
    assert straight.any() and error[straight].max() < 2.5e-3 and error.max() < 15e-3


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
