"""Reference data from OpenSim itself for the ``moco-squat`` preset (dev-only; not run in CI).

Run in a separate environment with the ``[reference]`` extra (``pip install opensim==4.6``):

    python tools/opensim_reference.py --shared ../shared --out tests/data/opensim_moco_squat.json

It processes ``squatToStand_3dof9musc.osim`` exactly as Moco's muscle-driven squat-to-stand
example does (``../shared/reference/moco/moco_squat.py``, mode ``muscle_predict`` with ``fbp``):
DeGrooteFregly2016 muscles, F_max x2, rigid tendons, no passive fibre force, no activation
dynamics (activation = control), active force-length width x1.5, and the fitted
FunctionBasedPaths Moco used. From that model it writes:

- ``curves``: DeGrooteFregly2016's active force-length (width x1.5), force-velocity and passive
  multipliers at a grid of normalised lengths and velocities (OpenSim's own functions);
- ``paths``: every muscle's length and moment arms at a few hundred poses, from the fitted paths
  and from the model's original GeometryPaths (the fit error);
- ``forward``: OpenSim forward simulations (``Manager``) from Moco's squat pose under Moco's 1 s
  optimal controls and three other activation schedules (one of them falls), states every 10 ms;
  ``forward_planar_ankle``: the same on the model whose ankle axis is made perpendicular to the
  sagittal plane (in the .osim it is turned 6 deg about the vertical, which no planar chain has);
- ``inverse_dynamics_moco_rise``: InverseDynamicsSolver net moments of Moco's rise on both models.

Angles are OpenSim's (negative = flexion/dorsiflexion); the tests convert.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np

COORDS = ("ankle_angle_r", "knee_angle_r", "hip_flexion_r")
MUSCLES = (
    "bifemsh_r", "med_gas_r", "glut_max2_r", "psoas_r", "rect_fem_r", "semimem_r", "soleus_r", "tib_ant_r", "vas_int_r"
)  # fmt: skip


OBLIQUE_ANKLE = "<orientation>0 -0.105208 0.0186622</orientation>"
"""The ankle_r PinJoint's two offset frames: its axis is turned 6 deg about the vertical."""


def processed_model(osim, folder: Path, fbp: bool, planar_ankle: bool = False):
    """The model as Moco's example processes it. ``planar_ankle``: the same with the ankle axis
    perpendicular to the sagittal plane (both offset frames unrotated; the standing pose is
    unchanged), the one joint a planar chain cannot represent as OpenSim has it."""
    source = folder / "squatToStand_3dof9musc.osim"
    if planar_ankle:
        text = source.read_text()
        if text.count(OBLIQUE_ANKLE) != 2:
            raise SystemExit(f"{source}: expected the ankle's two offset frames {OBLIQUE_ANKLE}")
        source = folder / "squatToStand_3dof9musc_planar_ankle.osim"
        source.write_text(text.replace(OBLIQUE_ANKLE, "<orientation>0 0 0</orientation>"))
    mp = osim.ModelProcessor(str(source))
    mp.append(osim.ModOpScaleMaxIsometricForce(2.0))
    mp.append(osim.ModOpReplaceMusclesWithDeGrooteFregly2016())
    mp.append(osim.ModOpIgnorePassiveFiberForcesDGF())
    mp.append(osim.ModOpIgnoreTendonCompliance())
    mp.append(osim.ModOpIgnoreActivationDynamics())
    mp.append(osim.ModOpScaleActiveFiberForceCurveWidthDGF(1.5))
    if fbp:
        mp.append(osim.ModOpReplacePathsWithFunctionBasedPaths(str(folder / "squatToStand_FunctionBasedPathSet.xml")))
    return mp.process()


def set_pose(model, state, q):
    """The three angles and the patella's coupled angle (beta = -knee), set directly. Not by
    ``model.assemble``: it keeps clamped coordinates inside their range, and the model clamps
    ankle_angle_r to -0.5236..0.6981 rad while Moco's problem bounds it to +-0.75 and its optimal
    rise dorsiflexes to 36 deg (assembled poses had the ankle at 30 deg from 0.05 to 0.55 s)."""
    for name, value in zip(COORDS, q):
        model.getCoordinateSet().get(name).setValue(state, float(value), False)
    model.getCoordinateSet().get("knee_angle_r_beta").setValue(state, float(-q[1]), False)
    model.realizeVelocity(state)


def curves(osim, model):
    muscle = osim.DeGrooteFregly2016Muscle.safeDownCast(model.getMuscles().get("vas_int_r"))
    lengths = np.linspace(0.3, 1.9, 33)
    velocities = np.linspace(-1.0, 1.0, 21)
    return {
        "active_force_width_scale": muscle.get_active_force_width_scale(),
        "max_contraction_velocity_per_l_opt": muscle.get_max_contraction_velocity(),
        "norm_fiber_length": lengths.tolist(),
        "active_force_length": [muscle.calcActiveForceLengthMultiplier(float(x)) for x in lengths],
        "passive_force_length": [muscle.calcPassiveForceMultiplier(float(x)) for x in lengths],
        "norm_fiber_velocity": velocities.tolist(),
        "force_velocity": [muscle.calcForceVelocityMultiplier(float(v)) for v in velocities],
        "fiber_damping": muscle.get_fiber_damping(),
    }


def geometry(osim, model, poses):
    state = model.initSystem()
    out = {m: {"length_m": [], "moment_arm_m": {c: [] for c in COORDS}} for m in MUSCLES}
    for q in poses:
        set_pose(model, state, q)
        for m in MUSCLES:
            muscle = model.getMuscles().get(m)
            out[m]["length_m"].append(muscle.getLength(state))
            for c in COORDS:
                out[m]["moment_arm_m"][c].append(muscle.computeMomentArm(state, model.getCoordinateSet().get(c)))
    return out


def forward(osim, folder: Path, name: str, times, controls, seconds: float, planar_ankle: bool = False):
    model = processed_model(osim, folder, fbp=True, planar_ankle=planar_ankle)
    controller = osim.PrescribedController()
    for i, m in enumerate(MUSCLES):
        controller.addActuator(model.getMuscles().get(m))
        function = osim.PiecewiseLinearFunction()
        for t, u in zip(times, controls[:, i]):
            function.addPoint(float(t), float(u))
        controller.prescribeControlForActuator(m, function)
    model.addController(controller)
    state = model.initSystem()
    set_pose(model, state, (-0.5, -2.0, -2.0))
    for c in COORDS:
        model.getCoordinateSet().get(c).setSpeedValue(state, 0.0)
    manager = osim.Manager(model)
    manager.setIntegratorAccuracy(1e-7)
    state.setTime(0.0)
    manager.initialize(state)
    samples = {"time_s": [], **{c: [] for c in COORDS}, **{c + "_speed": [] for c in COORDS}}
    for t in np.arange(0.0, seconds + 1e-9, 0.01):
        if t > 0:
            state = manager.integrate(float(t))
        samples["time_s"].append(float(state.getTime()))
        for c in COORDS:
            coord = model.getCoordinateSet().get(c)
            samples[c].append(coord.getValue(state))
            samples[c + "_speed"].append(coord.getSpeedValue(state))
    return {"name": name, "control_time_s": list(map(float, times)), "controls": controls.tolist(), **samples}


BODIES = ("tibia_r", "femur_r", "patella_r", "pelvis", "torso", "calcn_r", "toes_r", "talus_r")


def body_positions(osim, model, poses):
    """Each body's COM and origin in the ground frame (x forward, y up) at each pose, and the
    joint centres (the child frames of ankle_r, knee_r, hip_r and back), (T, 2) each."""
    state = model.initSystem()
    out = {b: {"com": [], "origin": []} for b in BODIES}
    centres = {j: [] for j in ("ankle_r", "knee_r", "hip_r", "back")}
    for q in poses:
        set_pose(model, state, q)
        model.realizePosition(state)
        for b in BODIES:
            body = model.getBodySet().get(b)
            com = body.findStationLocationInGround(state, body.getMassCenter())
            origin = body.getPositionInGround(state)
            out[b]["com"].append([com.get(0), com.get(1)])
            out[b]["origin"].append([origin.get(0), origin.get(1)])
        for j in centres:
            frame = model.getJointSet().get(j).getChildFrame()
            p = frame.getPositionInGround(state)
            centres[j].append([p.get(0), p.get(1)])
    return {"bodies": out, "joint_centres": centres}


def inverse_dynamics(osim, model, times, q, qd, qdd):
    """OpenSim's net joint moments of a motion (InverseDynamicsSolver, no muscles acting), and
    the moments of the muscles under given activations, at each time: both (T, 3) in OpenSim's
    coordinate order and signs."""
    state = model.initSystem()
    solver = osim.InverseDynamicsSolver(model)
    index = {}  # each coordinate's place in u (the order of udot and of the result), by probing
    for c in (*COORDS, "knee_angle_r_beta"):
        for other in (*COORDS, "knee_angle_r_beta"):
            model.getCoordinateSet().get(other).setSpeedValue(state, 0.0)
        model.getCoordinateSet().get(c).setSpeedValue(state, 1.0)
        u = state.getU()
        index[c] = next(i for i in range(u.size()) if u.get(i) == 1.0)
    moments = []
    for k in range(len(times)):
        state.setTime(float(times[k]))
        set_pose(model, state, q[k])
        for c, v in zip(COORDS, qd[k]):
            model.getCoordinateSet().get(c).setSpeedValue(state, float(v))
        model.getCoordinateSet().get("knee_angle_r_beta").setSpeedValue(state, float(-qd[k][1]))
        model.realizeAcceleration(state)
        udot = osim.Vector(state.getNU(), 0.0)
        for c, v in zip(COORDS, qdd[k]):
            udot.set(index[c], float(v))
        udot.set(index["knee_angle_r_beta"], float(-qdd[k][1]))
        tau = solver.solve(state, udot)
        # the patella's coupler (beta = -knee angle) folds beta's generalised force into the knee's
        knee = tau.get(index["knee_angle_r"]) - tau.get(index["knee_angle_r_beta"])
        moments.append([tau.get(index["ankle_angle_r"]), knee, tau.get(index["hip_flexion_r"])])
    return np.array(moments)


def main():
    import opensim as osim

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--shared", type=Path, default=Path(__file__).resolve().parents[2] / "shared")
    parser.add_argument("--out", type=Path, default=Path("tests/data/opensim_moco_squat.json"))
    args = parser.parse_args()
    source = args.shared / "reference" / "moco"
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        for name in ("squatToStand_3dof9musc.osim", "squatToStand_FunctionBasedPathSet.xml"):
            shutil.copy(source / name, folder / name)
        cwd = os.getcwd()
        os.chdir(folder)  # the FunctionBasedPathSet names the model's components, read from here
        try:
            fbp = processed_model(osim, folder, fbp=True)
            geo = processed_model(osim, folder, fbp=False)
            rng = np.random.default_rng(20261216)
            poses = np.column_stack(
                [
                    rng.uniform(-0.52, 0.2, 300),
                    rng.uniform(-2.0, 0.0, 300),
                    rng.uniform(-2.0, 0.3, 300),
                ]  # inside the clamped ranges
            )
            lines = (source / "moco_rise_1s_solution.sto").read_text().splitlines()
            start = lines.index("endheader") + 1
            header = lines[start].split("\t")
            table = np.array([[float(v) for v in line.split("\t")] for line in lines[start + 1 :] if line.strip()])
            times = table[:, 0]
            moco = np.column_stack([table[:, header.index(f"/forceset/{m}")] for m in MUSCLES])
            low = np.full_like(moco, 0.01)
            extensors = low.copy()
            for m, value in (("vas_int_r", 0.7), ("glut_max2_r", 0.5), ("soleus_r", 0.2), ("tib_ant_r", 0.6)):
                extensors[:, MUSCLES.index(m)] = value
            ramp = moco * np.clip(times / 0.5, 0.0, 1.2)[:, None]
            from scipy.interpolate import CubicSpline

            joints = {"ankle_angle_r": "ankle_r", "knee_angle_r": "knee_r", "hip_flexion_r": "hip_r"}
            q_moco = np.column_stack([table[:, header.index(f"/jointset/{joints[c]}/{c}/value")] for c in COORDS])
            qd_moco = np.column_stack([table[:, header.index(f"/jointset/{joints[c]}/{c}/speed")] for c in COORDS])
            qdd_moco = CubicSpline(times, qd_moco, axis=0)(times, 1)
            id_model = processed_model(osim, folder, fbp=True)
            id_model.updForceSet().clearAndDestroy()  # net moments: the motion's own dynamics
            id_planar = processed_model(osim, folder, fbp=True, planar_ankle=True)
            id_planar.updForceSet().clearAndDestroy()
            schedules = [
                ("moco_optimal_1s", moco, 1.0),
                ("all_minimum_falls", low, 0.6),
                ("constant_extensors", extensors, 1.0),
                ("moco_ramped", np.minimum(ramp, 1.0), 1.0),
            ]
            doc_id = {
                "time_s": times.tolist(),
                "speed_derivative": "cubic spline of the solution's speeds",
                "acceleration_rad_s2": qdd_moco.tolist(),
                "net_moment_Nm": inverse_dynamics(osim, id_model, times, q_moco, qd_moco, qdd_moco).tolist(),
                "net_moment_planar_ankle_Nm": inverse_dynamics(
                    osim, id_planar, times, q_moco, qd_moco, qdd_moco
                ).tolist(),
            }
            doc = {
                "inverse_dynamics_moco_rise": doc_id,
                "source": (
                    "OpenSim 4.6: squatToStand_3dof9musc.osim processed as Moco's muscle-driven squat-to-stand "
                    "(tools/opensim_reference.py)"
                ),
                "coordinates": list(COORDS),
                "muscles": list(MUSCLES),
                "curves": curves(osim, fbp),
                "poses_rad": poses.tolist(),
                "paths": geometry(osim, fbp, poses),
                "paths_geometry": geometry(osim, geo, poses),
                "bodies_standing": body_positions(osim, fbp, np.zeros((1, 3))),
                "bodies_at_poses": body_positions(osim, fbp, poses[:60]),
                "forward": [forward(osim, folder, n, times, u, T) for n, u, T in schedules],
                "forward_planar_ankle": [
                    forward(osim, folder, n, times, u, T, planar_ankle=True) for n, u, T in schedules
                ],
            }
        finally:
            os.chdir(cwd)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(doc, indent=None, separators=(",", ":")) + "\n")
    print(f"wrote {args.out} ({args.out.stat().st_size / 1e3:.0f} kB)")


if __name__ == "__main__":
    main()
