"""Plan fidelity benchmark (issue 13): how believable the default plans are, case by case.

    python bench/plan_fidelity.py --json fidelity.json [--moco-python /path/to/venv/bin/python]
        [--cases demo-squat,opencap-squat,moco-rise,moco-rise-poses,sit-to-stand]

Cases:
- demo-squat: the built-in expert squat on ``paper`` (what ``muscleplan demo`` plans);
- opencap-squat: the first repetition of the real squats in ``../shared/data/opencap-squat``
  (marker-mocap joint angles, right side) on ``paper``, through the same pipeline as
  ``muscleplan run`` (auto keyframes: repetitions found from the whole-body COM height), written
  as OpenCap's IK .mot would be, with ``pelvis_tilt`` (the chain anchored on the pelvis);
- opencap-squat-foot: the same without ``pelvis_tilt`` (the chain summed from the recorded
  ankle angle, as before the pelvis anchoring);
- opencap-squats1, opencap-squats1-foot: another real trial, five squats as OpenCap's own IK
  .mot (``tests/data/opencap-squats1``), with and without its pelvis columns;
- opencap-squat-adult, opencap-squats1-adult: those two (with the pelvis) planned for a user,
  ``ADULT`` (a 1.75 m, 75 kg man: de Leva's body under the ``paper`` muscles, as ``muscleplan
  run --user`` builds it), rather than on the expert's ``paper`` body;
- opencap-video (not run unless named in ``--cases``: the video stage takes about a minute on
  2 cores and needs the pose model, ``muscleplan models``): the same first repetition from the
  oblique phone video of those squats, as ``muscleplan run video.mp4 --expert-height 1.65``
  captures it;
- moco-rise: rising from Moco's squat pose to standing on ``moco-squat`` with Moco's optimal 1 s
  rise as the expert motion (balance off: Moco's model welds the foot to the floor);
- moco-rise-poses: the same task with only the start and end poses and the 1 s duration given
  (no expert motion): the two poses joined by minimum jerk over 1 s, reshaped for least effort
  and followed;
- moco-rise-poses-cubic, moco-rise-poses-volume (not run unless named in ``--cases``; need
  ``--moco-python``): the same task with the effort's other forms (``--cost effort-cubic`` and
  ``effort-volume``: sum a^3, and sum a^2 weighted by muscle volume), Moco's optimum solved with
  the same form (its MocoControlGoal's exponent and weights set in a copy of the script);
- sit-to-stand: the built-in synthetic rise from a chair (``demo.expert_sit_to_stand``) as
  joint angles on ``paper``: seated -> seat-off -> standing from a seat under the seated pose
  (``seat_off_s`` against ``expert_seat_off_s``); sit-to-stand-sliding: the same rise from feet
  placed 5 deg further forward, so that the shank tilts forward during the lean and the recorded
  hip slides 2.9 cm over the seat before seat-off (the built-in rise until this round; the
  seat's static friction holds the thighs, and retarget takes the slide out);
  sit-to-stand-high-seat: from a high seat with the feet forward (``HIGH_SEAT_DEG``: the thighs
  slope down to the knee, so the body perches on the seat's front, ``sim.perched``);
  sit-to-stand-low-seat: from a low seat with the feet drawn back and the trunk already forward
  (``LOW_SEAT_DEG``, the COM 4.5 cm behind the heel), planned as ``--seat on`` plans it.

Per case: ``plan.fidelity.metrics`` (effort, duration against the expert's, angle RMS against
the time-aligned expert, keyframe time errors, per-phase effort shares, end activation excess
over the minimum-effort hold, ground-reaction roughness, the friction the feet need), the rise's share of the extensors
(vasti + gluteus maximus + hamstrings; ``_with_adductor``: and adductor magnus; ``_legs``: of the
leg muscles' effort alone, as in Moco's model, which has no trunk muscles) and of rectus femoris
+ tibialis anterior, the planning
time and what the search and refinement did. For the Moco cases, Moco's optimum: solved in
this run when ``--moco-python`` names a Python with ``opensim`` 4.6 (MocoStudy, minimum
control effort, 1 s, the fitted paths; about a minute), else the committed solution
``reference/moco/moco_rise_1s_solution.sto`` (said in the row). ``effort_ratio`` is our effort
in the form both minimised (``effort_objective``; ``effort`` is always sum a^2 dt) over Moco's
objective; ``activation_correlation`` is Pearson's r of the activations of all
muscles over normalised time.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared"
sys.path.insert(0, str(ROOT / "tools"))

import moco_preset  # noqa: E402
from muscleplan import demo, pipeline, plan, sim  # noqa: E402  (the installed package)
from muscleplan.plan import fidelity  # noqa: E402

MOCO = SHARED / "reference" / "moco"
MOCO_NAMES = {ours: entry[0] for ours, entry in moco_preset.OURS.items()}
"""Our muscle: Moco's (the map ``tools/moco_preset.py`` builds the preset from)."""


def read_sto(path: Path) -> tuple[dict, dict]:
    """(header key: value, column: values) of an OpenSim .sto table."""
    lines = path.read_text().splitlines()
    end = next(i for i, line in enumerate(lines) if line.strip() == "endheader")
    header = dict(line.split("=", 1) for line in lines[:end] if "=" in line)
    names = lines[end + 1].split("\t")
    rows = np.array([[float(v) for v in line.split("\t")] for line in lines[end + 2 :] if line.strip()])
    return header, {n: rows[:, i] for i, n in enumerate(names)}


EFFORT_FORMS = {"": (2, "equal"), "-cubic": (3, "equal"), "-volume": (2, "volume")}
"""Case-name suffix: (exponent, weights) of the effort both sides minimise (``plan.Refine``'s
effort_exponent and effort_weights; Moco's MocoControlGoal exponent and weights)."""

_MOCO_GOAL = "    problem.addGoal(osim.MocoControlGoal('control_effort'))\n"


def moco_solution(moco_python: str | None, form=(2, "equal")) -> tuple[dict | None, str]:
    """Moco's optimal 1 s rise for the effort ``form``: solved now with ``moco_python``, or the
    committed one (sum a^2 only; None for the other forms)."""
    if moco_python is None:
        if form != (2, "equal"):
            return None, "not solved: needs --moco-python (only the sum a^2 solution is committed)"
        path = MOCO / "moco_rise_1s_solution.sto"
        return _moco(path), f"committed solution ({path.relative_to(SHARED.parent)})"
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        shutil.copy(MOCO / "squatToStand_3dof9musc.osim", work)
        script = (MOCO / "moco_squat.py").read_text()
        if form != (2, "equal"):  # the same study with the effort's exponent and weights set
            if _MOCO_GOAL not in script:
                raise SystemExit(f"{MOCO / 'moco_squat.py'}: its control-effort goal line changed; cannot set the form")
            exponent, kind = form
            model = sim.preset("moco-squat")
            weights = dict(zip(model.muscle_names, plan.refine.effort_weights(model, kind)))
            lines = ["    goal = osim.MocoControlGoal('control_effort')", f"    goal.setExponent({exponent})"]
            lines += [f"    goal.setWeightForControl('/forceset/{MOCO_NAMES[n]}', {w!r})" for n, w in weights.items()]
            script = script.replace(_MOCO_GOAL, "\n".join([*lines, "    problem.addGoal(goal)"]) + "\n")
        (work / "moco_squat.py").write_text(script)
        (work / "path_fitting").mkdir()
        shutil.copy(MOCO / "squatToStand_FunctionBasedPathSet.xml", work / "path_fitting")
        t0 = time.perf_counter()
        subprocess.run(
            [moco_python, "moco_squat.py", "muscle_predict", "25", "fbp"],
            cwd=work,
            check=True,
            stdout=subprocess.DEVNULL,
        )
        seconds = time.perf_counter() - t0
        return _moco(work / "muscle_predict_N25_fbp_solution.sto"), f"solved in this run ({seconds:.0f} s, MocoStudy)"


def _moco(path: Path) -> dict:
    header, cols = read_sto(path)
    t = cols["time"]
    q = np.stack(
        [
            -cols["/jointset/ankle_r/ankle_angle_r/value"],
            -cols["/jointset/knee_r/knee_angle_r/value"],
            -cols["/jointset/hip_r/hip_flexion_r/value"],
            np.zeros_like(t),
        ],
        1,
    )
    # activation = control in this problem (no activation dynamics): the control columns
    act = {
        ours: cols.get(f"/forceset/{theirs}/activation", cols.get(f"/forceset/{theirs}"))
        for ours, theirs in MOCO_NAMES.items()
    }
    effort = float(header.get("objective_control_effort", header.get("objective")))
    return {"time": t, "q": q, "activation": act, "effort": effort}


def moco_problem(solution: dict, *, with_reference: bool, refine=None) -> plan.Problem:
    model = sim.preset("moco-squat")
    t, q = solution["time"], solution["q"]
    start = plan.standing_start(model, q[0], refine)
    end = plan.Keyframe(q=q[-1], qd=np.zeros(4), velocity_tol=0.1, time=float(t[-1]), name="stand")
    reference = plan.Reference(t, q) if with_reference else plan.Reference(np.array([t[0], t[-1]]), q[[0, -1]])
    return plan.Problem(model=model, start=start, keyframes=(end,), balance=False, reference=reference)


ADULT = {"user": {"height_m": 1.75, "mass_kg": 75.0, "sex": "male", "name": "adult"}}
"""The user of the ``-adult`` cases, as a ``--user`` profile's tables."""


def _user(adult: bool):
    from muscleplan import retarget

    return retarget.profile_from_dict(ADULT, origin="ADULT") if adult else None


def opencap_problem(*, pelvis: bool = True, adult: bool = False) -> plan.Problem:
    """The real squat through the pipeline: angles -> targets (auto keyframes) -> problem. As
    OpenCap's IK .mot carries it, with ``pelvis_tilt`` (the pelvis's tilt from the vertical: the
    torso's lean less the lumbar flexion; ``capture.read_mot`` then anchors the chain on it);
    ``pelvis=False``: without it, the chain summed from the recorded ankle angle; ``adult``:
    planned for ``ADULT`` rather than on the expert's body."""
    from muscleplan import capture

    table = np.genfromtxt(SHARED / "data" / "opencap-squat" / "mocap_angles.csv", delimiter=",", names=True)
    columns = {
        "ankle_angle_r": table["ankle_dorsiflexion_r_deg"],
        "knee_angle_r": table["knee_flexion_r_deg"],
        "hip_flexion_r": table["hip_flexion_r_deg"],
        "lumbar_extension": -table["lumbar_flexion_deg"],
    }
    if pelvis:
        columns["pelvis_tilt"] = -(table["trunk_lean_deg"] - table["lumbar_flexion_deg"])  # + backward
    with tempfile.TemporaryDirectory() as tmp:
        mot = Path(tmp) / "opencap_squat.mot"
        rows = "\n".join("\t".join(f"{v:.4f}" for v in row) for row in zip(table["time_s"], *columns.values()))
        mot.write_text(
            "opencap squat (mocap, right side)\nversion=1\ninDegrees=yes\nendheader\n"
            + "\t".join(["time", *columns])
            + "\n"
            + rows
            + "\n"
        )
        kin = capture.read_kinematics(mot)
        targets = pipeline.retarget_kinematics(kin, source=str(mot), keyframes="auto", user_profile=_user(adult))
    return targets.problem()


SQUATS1 = Path(__file__).resolve().parents[1] / "tests" / "data" / "opencap-squats1" / "squats1_videoAndMocap.mot"
"""A real OpenCap IK result (tests/data/opencap-squats1/README.md)."""


def squats1_problem(*, pelvis: bool = True, adult: bool = False) -> plan.Problem:
    """The real OpenCap squat trial ``SQUATS1`` as ``muscleplan run squats1.mot`` plans it (auto
    keyframes, the first repetition); ``pelvis=False``: with its pelvis columns left out (the
    chain summed from the recorded ankle angle); ``adult``: planned for ``ADULT``."""
    from muscleplan import capture

    path = SQUATS1
    with tempfile.TemporaryDirectory() as tmp:
        if not pelvis:
            lines = SQUATS1.read_text().splitlines()
            end = next(i for i, line in enumerate(lines) if line.strip() == "endheader")
            names = lines[end + 1].split()
            keep = [i for i, n in enumerate(names) if not n.startswith("pelvis_")]
            body = [[row.split()[i] for i in keep] for row in lines[end + 1 :] if row.strip()]
            path = Path(tmp) / "squats1_foot.mot"
            path.write_text("\n".join(lines[: end + 1] + ["\t".join(r) for r in body]) + "\n")
        kin = capture.read_kinematics(path)
        targets = pipeline.retarget_kinematics(kin, source=str(path), keyframes="auto", user_profile=_user(adult))
    return targets.problem()


def opencap_video_problem() -> plan.Problem:
    """The same squats from the phone video (``video.mp4``, oblique), through capture as
    ``muscleplan run video.mp4 --expert-height 1.65`` does it (BlazePose: ``muscleplan models``
    first), then the pipeline's retarget (auto keyframes: repetition 1)."""
    from muscleplan import capture

    video = SHARED / "data" / "opencap-squat" / "video.mp4"
    kin = pipeline.trunk_by_movement(
        capture.read_kinematics(video, model=sim.preset("paper"), height_m=1.65), sim.preset("paper")
    )
    return pipeline.retarget_kinematics(kin, source=str(video), keyframes="auto").problem()


def demo_problem() -> plan.Problem:
    return demo.demo_problem(sim.preset("paper"))[0]


SLIDING_SEATED_DEG = (15.0, 105.0, 90.0, 0.0)
"""The sitting pose of ``sit-to-stand-sliding`` (the built-in rise's until this round)."""


HIGH_SEAT_DEG = ((10.0, 95.0, 85.0, 0.0), (10.0, 95.0, 108.0, 35.0))
"""Sitting and seat-off poses of ``sit-to-stand-high-seat``: the feet forward, the thighs sloping
5 deg down to the knee, so the body perches on the seat's front (``sim.perched``)."""
LOW_SEAT_DEG = ((25.0, 120.0, 95.0, 5.0), (25.0, 120.0, 108.0, 35.0))
"""The same for ``sit-to-stand-low-seat``: the feet drawn back, the trunk already a little forward,
the COM 4.5 cm behind the heel: planned with ``--seat on`` (``--seat auto`` plans it on the feet)."""


def sit_to_stand_problem(*, sliding: bool = False, poses=None, seat: str = "auto") -> plan.Problem:
    """The built-in sit-to-stand (``demo.expert_sit_to_stand``) as joint angles through the
    pipeline: a rise found, a seat under the seated pose, seated -> seat-off -> standing;
    ``sliding``: from ``SLIDING_SEATED_DEG``; ``poses``: (sitting, seat-off) poses [deg];
    ``seat``: as ``--seat``."""
    from muscleplan import capture

    kw = {"seated_deg": np.array(SLIDING_SEATED_DEG)} if sliding else {}
    if poses is not None:
        kw = {"seated_deg": np.array(poses[0]), "lean_deg": np.array(poses[1])}
    t, q, _ = demo.expert_sit_to_stand(**kw)
    kin = capture.kinematics_from_angles(t, q, sim.preset("paper"), source="sit_to_stand.mot")
    return pipeline.retarget_kinematics(kin, source="sit_to_stand.mot", seat=seat).problem()


def _refine_for(name: str) -> plan.Refine:
    """The default refinement with the effort form the case's name asks for (``EFFORT_FORMS``)."""
    exponent, kind = next(EFFORT_FORMS[k] for k in sorted(EFFORT_FORMS, key=len, reverse=True) if name.endswith(k))
    return plan.Refine(effort_exponent=exponent, effort_weights=kind)


CASES = {
    "demo-squat": lambda moco: (demo_problem(), None),
    "opencap-squat": lambda moco: (opencap_problem(), None),
    "opencap-squat-foot": lambda moco: (opencap_problem(pelvis=False), None),
    "opencap-squats1": lambda moco: (squats1_problem(), None),
    "opencap-squats1-foot": lambda moco: (squats1_problem(pelvis=False), None),
    "opencap-squat-adult": lambda moco: (opencap_problem(adult=True), None),
    "opencap-squats1-adult": lambda moco: (squats1_problem(adult=True), None),
    "opencap-video": lambda moco: (opencap_video_problem(), None),
    "moco-rise": lambda moco: (moco_problem(moco, with_reference=True), moco),
    "moco-rise-poses": lambda moco: (moco_problem(moco, with_reference=False), moco),
    # the same task with the effort's other forms, on both sides (Moco solved with the same form)
    "moco-rise-poses-cubic": lambda moco: (
        moco_problem(moco, with_reference=False, refine=_refine_for("-cubic")),
        moco,
    ),
    "moco-rise-poses-volume": lambda moco: (
        moco_problem(moco, with_reference=False, refine=_refine_for("-volume")),
        moco,
    ),
    "sit-to-stand": lambda moco: (sit_to_stand_problem(), None),
    "sit-to-stand-sliding": lambda moco: (sit_to_stand_problem(sliding=True), None),
    "sit-to-stand-high-seat": lambda moco: (sit_to_stand_problem(poses=HIGH_SEAT_DEG), None),
    "sit-to-stand-low-seat": lambda moco: (sit_to_stand_problem(poses=LOW_SEAT_DEG, seat="on"), None),
}
DEFAULT_CASES = [
    "demo-squat",
    "opencap-squat",
    "opencap-squat-foot",
    "opencap-squats1",
    "opencap-squats1-foot",
    "opencap-squat-adult",
    "opencap-squats1-adult",
    "moco-rise",
    "moco-rise-poses",
    "sit-to-stand",
    "sit-to-stand-sliding",
    "sit-to-stand-high-seat",
    "sit-to-stand-low-seat",
]
"""What runs without ``--cases``; the cubic and volume-weighted rises need ``--moco-python``."""


def moco_comparison(result: plan.Plan, moco: dict) -> dict:
    """Effort ratio and activation correlation against Moco's optimum (normalised time)."""
    ours_t = result.time / result.time[-1]
    their_t = moco["time"] / moco["time"][-1]
    ours, theirs = [], []
    for i, name in enumerate(result.muscle_names):
        if name in moco["activation"]:
            ours.append(np.interp(their_t, ours_t, result.activation[:, i]))
            theirs.append(moco["activation"][name])
    ours, theirs = np.concatenate(ours), np.concatenate(theirs)
    per_muscle = {}
    for i, name in enumerate(result.muscle_names):
        if name in moco["activation"]:
            a = np.interp(their_t, ours_t, result.activation[:, i])
            b = moco["activation"][name]
            per_muscle[name] = float(np.corrcoef(a, b)[0, 1]) if a.std() > 1e-9 and b.std() > 1e-9 else None
    shares = {n: float(np.trapezoid(a**2, moco["time"])) for n, a in moco["activation"].items()}
    total = sum(shares.values())
    return {
        "moco_effort": moco["effort"],
        # ours in the form both minimised, over Moco's objective
        "effort_ratio": result.cost_terms["effort_objective"] / moco["effort"],
        "activation_correlation": float(np.corrcoef(ours, theirs)[0, 1]),
        "activation_correlation_per_muscle": per_muscle,
        "moco_extensor_share": sum(shares[n] for n in fidelity.EXTENSORS) / total,
        "moco_anterior_share": sum(shares[n] for n in fidelity.ANTERIOR) / total,
    }


def run_case(name: str, moco_python, cache: dict) -> dict | None:
    refine = _refine_for(name)
    form = (refine.effort_exponent, refine.effort_weights)
    moco, moco_source = None, None
    if name.startswith("moco"):
        if form not in cache:
            cache[form] = moco_solution(moco_python, form)
        moco, moco_source = cache[form]
        if moco is None:
            print(f"{name}: skipped, Moco's optimum {moco_source}", file=sys.stderr)
            return None
    problem, against = CASES[name](moco)
    settings = plan.SEARCH_PRESETS["default"]
    settings = dataclasses.replace(settings, refine=dataclasses.replace(settings.refine, **{
        "effort_exponent": refine.effort_exponent, "effort_weights": refine.effort_weights}))  # fmt: skip
    t0 = time.perf_counter()
    result = plan.plan(problem, settings)
    seconds = time.perf_counter() - t0
    metrics = fidelity.metrics(problem, result)
    rise = list(metrics["activation_share"].values())[-1]
    row = {
        "case": name,
        "preset": problem.model.name,
        "effort_form": plan.refine.effort_form(refine),
        "effort_objective": result.cost_terms["effort_objective"],
        "complete": result.complete,
        "feasible": result.feasible,
        "plan_seconds": seconds,
        **metrics,
        "rise_extensor_share": fidelity.group_share(rise, fidelity.EXTENSORS),
        "rise_extensor_share_with_adductor": fidelity.group_share(
            rise, fidelity.EXTENSORS + fidelity.HIP_ADDUCTOR_EXTENSORS
        ),
        "rise_extensor_share_legs": fidelity.group_share(rise, fidelity.EXTENSORS, among=fidelity.is_leg_muscle),
        "rise_anterior_share": fidelity.group_share(rise, fidelity.ANTERIOR),
        "keyframe_errors_deg": [float(np.degrees(k.angle_error).max()) for k in result.keyframes],
        "keyframe_com_errors_m": [float(k.com_error.max()) for k in result.keyframes],
        "search_status": result.stats.get("search_status", result.stats.get("status")),
        "refinement": result.stats.get("refinement"),
        "diagnosis": result.diagnosis,
    }
    if against is not None:
        row.update(moco_comparison(result, against), moco_source=moco_source)
    return row


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--json", type=Path, help="write the rows here")
    parser.add_argument("--cases", default=",".join(DEFAULT_CASES), help=f"comma list of {', '.join(CASES)}")
    parser.add_argument("--moco-python", help="a Python with opensim 4.6: solve Moco's optimum in this run")
    args = parser.parse_args(argv)
    names = [c for c in args.cases.split(",") if c]
    unknown = [c for c in names if c not in CASES]
    if unknown:
        parser.error(f"unknown case(s) {unknown}; expected some of {list(CASES)}")
    # compile the kernels of both presets, and the seated variant, before timing anything (a first
    # run on a machine would otherwise time the seated variant's compilation into sit-to-stand)
    seated = sim.seat_under(sim.preset("paper"), np.radians(demo.SEATED_DEG))
    for model in (sim.preset("paper"), sim.preset("moco-squat"), seated):
        sim.Simulator(model).rollout(
            np.zeros((1, 4)), np.zeros((1, 4)), np.zeros((1, model.nmuscle)), np.zeros((1, model.nmuscle)), 1
        )
    rows, cache = [], {}
    for name in names:
        row = run_case(name, args.moco_python, cache)
        if row is not None:
            rows.append(row)
    columns = [
        ("case", "{}"),
        ("complete", "{}"),
        ("effort", "{:.3f}"),
        ("effort_objective", "{:.3f}"),
        ("effort_ratio", "{:.2f}"),
        ("activation_correlation", "{:.2f}"),
        ("duration_s", "{:.2f}"),
        ("expert_duration_s", "{:.2f}"),
        ("angle_rms_deg", "{:.2f}"),
        ("angle_rms_shape_deg", "{:.2f}"),
        ("rise_extensor_share", "{:.2f}"),
        ("rise_extensor_share_with_adductor", "{:.2f}"),
        ("rise_extensor_share_legs", "{:.2f}"),
        ("rise_anterior_share", "{:.2f}"),
        ("end_activation_excess", "{:.3f}"),
        ("seat_off_s", "{:.2f}"),
        ("expert_seat_off_s", "{:.2f}"),
        ("seated_feet_outside_s", "{:.3f}"),
        ("seated_feet_outside_m", "{:.3f}"),
        ("grf_roughness_N_per_s", "{:.0f}"),
        ("foot_friction_required", "{:.2f}"),
        ("activation_reversals_per_s", "{:.1f}"),
        ("plan_seconds", "{:.1f}"),
    ]
    print(" | ".join(c for c, _ in columns))
    for row in rows:
        print(" | ".join("-" if row.get(c) is None else fmt.format(row[c]) for c, fmt in columns))
    for row in rows:
        print(f"{row['case']}: search {row['search_status']}; refinement {json.dumps(row['refinement'], default=str)}")
        if row["diagnosis"]:
            print(f"  diagnosis: {row['diagnosis']}")
    if args.json:
        args.json.write_text(json.dumps({"rows": rows}, indent=1, default=float))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
