"""How believable a plan is, in the figures a biomechanist would look at (method.md section 9).

``metrics(problem, result)`` gives, for a plan: its effort sum a^2 dt, duration against the
expert's, the whole-motion joint-angle RMS against the time-aligned expert (``angle_rms_deg``:
aligned through the keyframes before the last, then at the expert's own pace, so a plan that is
slower shows it; ``angle_rms_shape_deg``: aligned through every keyframe, the shape alone), each keyframe's
time against the expert's, each muscle's share of the effort in each phase (between
consecutive keyframes), how far the end activations lie above the minimum-effort hold of the
end pose, the roughness of the ground reaction (RMS of its rate of change), how often the
activations reverse (``activation_reversals_per_s``: flicker shows there), the friction the
feet need (``foot_friction_required``: the largest ratio of the floor's horizontal to its
vertical force, the required coefficient of friction of slip studies; the model welds the foot
to the floor, so nothing in the plan stops it above what a shoe on a floor gives, about 0.4-0.8)
and, with a seat, when the plan leaves it (``seat_off_s``) against the expert's seat-off keyframe,
and how long and how far the feet's own COP leaves the foot while seated (``seated_feet_outside``).
"""

from __future__ import annotations

import numpy as np
from muscleplan.plan.refine import minimum_effort_hold
from muscleplan.plan.types import Plan, Problem


def phases(problem: Problem, result: Plan) -> list[tuple[str, int, int]]:
    """(name, first row, end row) of each phase: start -> keyframe 1 -> keyframe 2 ..."""
    rows = [0]
    names = []
    previous = "start"
    for kf, res in zip(problem.keyframes, result.keyframes):
        row = int(round(res.time / problem.dt))
        rows.append(min(max(row, rows[-1]), len(result.time) - 1))
        names.append(f"{previous}->{kf.name or len(names) + 1}")
        previous = kf.name or str(len(names))
    return [(name, a, b) for name, a, b in zip(names, rows[:-1], rows[1:])]


def activation_shares(result: Plan, begin: int, end: int) -> dict:
    """Each muscle's share of sum a^2 dt over rows begin..end (fractions summing to 1)."""
    effort = (result.activation[begin:end] ** 2).sum(0)
    total = effort.sum()
    share = effort / total if total > 0 else np.zeros_like(effort)
    return dict(zip(result.muscle_names, np.round(share, 4).tolist()))


def expert_alignment(problem: Problem, result: Plan):
    """Plan time -> expert time: piecewise linear through the start and the keyframes before
    the last, then at the expert's own rate up to the expert's end (a plan that takes longer to
    come to rest is compared with the expert's final pose meanwhile). None without times."""
    ref = problem.reference
    if ref is None or any(kf.time is None for kf in problem.keyframes):
        return None
    plan_times = [0.0, *(r.time for r in result.keyframes[:-1])]
    expert_times = [float(ref.time[0]), *(kf.time for kf in problem.keyframes[:-1])]
    if not (np.all(np.diff(plan_times) > 0) and np.all(np.diff(expert_times) > 0)):
        return None
    end = float(problem.keyframes[-1].time)

    def align(t):
        t = np.asarray(t, float)
        inside = np.interp(t, plan_times, expert_times)
        after = expert_times[-1] + (t - plan_times[-1])
        return np.minimum(np.where(t <= plan_times[-1], inside, after), end)

    return align


def _angle_rms(q, ref, expert_times, free) -> float:
    """RMS [deg] over rows and free joints of q against the expert's angles at ``expert_times``."""
    expert_q = np.stack([np.interp(expert_times, ref.time, ref.q[:, j]) for j in range(4)], 1)
    return float(np.degrees(np.sqrt(np.mean((q - expert_q)[:, free] ** 2))))


def metrics(problem: Problem, result: Plan) -> dict:
    """The fidelity figures of one plan (see the module text); JSON-ready."""
    model, dt = problem.model, problem.dt
    duration = float(result.time[-1])
    effort = float((result.activation[1:] ** 2).sum() * dt)
    out = {
        "effort": effort,
        "effort_per_s": effort / duration if duration > 0 else None,
        "duration_s": duration,
        "expert_duration_s": None,
        "angle_rms_deg": None,
        "keyframe_time_error_s": None,
    }
    ref = problem.reference
    if ref is not None and problem.keyframes[-1].time is not None:
        out["expert_duration_s"] = float(problem.keyframes[-1].time - ref.time[0])
        out["keyframe_time_error_s"] = {
            kf.name: float(r.time - (kf.time - ref.time[0])) for kf, r in zip(problem.keyframes, result.keyframes)
        }
    align = expert_alignment(problem, result)
    free = ~model.joint_locked
    if align is not None:
        out["angle_rms_deg"] = _angle_rms(result.q, ref, align(result.time), free)
    out["angle_rms_shape_deg"] = None
    if ref is not None and all(kf.time is not None for kf in problem.keyframes):
        # the shape alone: both motions re-timed through the start and every keyframe
        plan_t = [0.0, *(r.time for r in result.keyframes)]
        expert_t = [float(ref.time[0]), *(kf.time for kf in problem.keyframes)]
        if np.all(np.diff(plan_t) > 0) and np.all(np.diff(expert_t) > 0):
            out["angle_rms_shape_deg"] = _angle_rms(result.q, ref, np.interp(result.time, plan_t, expert_t), free)
    out["activation_share"] = {name: activation_shares(result, a, b) for name, a, b in phases(problem, result)}
    hold = minimum_effort_hold(model, result.q[-1])
    out["end_activation_excess"] = float(np.max(result.activation[-1] - hold))
    rate = np.diff(result.grf, axis=0) / dt
    out["grf_roughness_N_per_s"] = float(np.sqrt(np.mean(np.sum(rate**2, 1)))) if len(rate) else 0.0
    out["activation_reversals_per_s"] = activation_reversals(result.activation[:: problem.control_steps]) / max(
        duration, 1e-9
    )
    out["foot_friction_required"], out["foot_friction_required_at_s"] = required_friction(problem.model, result)
    if result.seat_force is not None:
        # seat-off: the first time the seat carries nothing after it carried the body
        on = result.seat_force[:, 1] > 0.0
        off = np.flatnonzero(~on & np.maximum.accumulate(on))
        out["seat_off_s"] = float(result.time[off[0]]) if off.size else None
        expert_off = next((kf.time for kf in problem.keyframes if kf.seat == "off"), None)
        if ref is not None and expert_off is not None:
            out["expert_seat_off_s"] = float(expert_off - ref.time[0])
        out["seated_feet_outside_s"], out["seated_feet_outside_m"] = seated_feet_outside(model, result)
    return out


def seated_feet_outside(model, result: Plan) -> tuple[float, float]:
    """While the seat carries the body: how long the feet's own COP lies outside the foot [s],
    and how far at most [m] (0 inside). The plan's balance is judged by the COP of feet and seat
    together there (``sim.reference.support_margin``), and the model welds the foot to the floor,
    so nothing in the simulation stops this; a real foot would lift its heel or toes."""
    seated = result.seat_force[:, 1] > 0.0
    if not seated.any():
        return 0.0, 0.0
    cop = result.cop[seated]
    beyond = np.maximum(model.heel_x - cop, cop - model.toe_x)
    dt = float(result.time[1] - result.time[0]) if len(result.time) > 1 else 0.0
    return float(np.count_nonzero(beyond > 0.0) * dt), float(max(beyond.max(), 0.0))


EXTENSORS = ("vasti", "gluteus_maximus", "hamstrings")
"""Muscles that carry a rise (Moco's optimum: 74% of the effort)."""
HIP_ADDUCTOR_EXTENSORS = ("adductor_magnus",)
"""Extensors in deep hip flexion that Moco's nine muscles lack (the ``paper`` preset has one):
bench/plan_fidelity.py's ``rise_extensor_share_with_adductor`` counts them with ``EXTENSORS``."""
ANTERIOR = ("rectus_femoris", "tibialis_anterior")
"""Muscles that should not (Moco's optimum: 25%)."""
TRUNK = ("abdominals", "back_extensors")
"""The ``paper`` preset's trunk muscles. Moco's model has none (its torso is welded to the
pelvis), so its shares are of the leg muscles alone: bench/plan_fidelity.py's
``rise_extensor_share_legs`` compares like with like."""


REVERSAL_STEP = 0.01
"""[-] Smallest change of an activation from one control interval to the next that counts as a
direction (``activation_reversals``)."""


def activation_reversals(activation) -> int:
    """How many times the activations (samples, nmuscle), one sample per control interval,
    change direction, summed over the muscles; only changes of at least ``REVERSAL_STEP`` count.
    A muscle that rises and falls once reverses once; one that flickers from interval to
    interval reverses at every sample."""
    steps = np.diff(np.asarray(activation, float), axis=0)
    total = 0
    for column in steps.T:
        signs = np.sign(column[np.abs(column) >= REVERSAL_STEP])
        total += int(np.count_nonzero(signs[1:] != signs[:-1]))
    return total


FRICTION_LOAD_SHARE = 0.1
"""[-] Share of the body weight the floor must carry for a sample to count in
``required_friction`` (while a seat carries the body, the feet's few newtons make any ratio)."""


def required_friction(model, result: Plan) -> tuple[float, float | None]:
    """The largest |F_x| / F_y of the floor's reaction over the samples where F_y is at least
    ``FRICTION_LOAD_SHARE`` of the body weight, and its time [s]; (0.0, None) if there are none."""
    loaded = np.flatnonzero(result.grf[:, 1] >= FRICTION_LOAD_SHARE * model.total_mass * model.gravity)
    if not loaded.size:
        return 0.0, None
    ratio = np.abs(result.grf[loaded, 0]) / result.grf[loaded, 1]
    peak = int(np.argmax(ratio))
    return float(ratio[peak]), float(result.time[loaded[peak]])


def group_share(shares: dict, names, *, among=None) -> float:
    """Sum of the shares of the named muscles present; with ``among`` (a predicate on a muscle's
    name), as a share of the effort of the muscles it accepts only."""
    part = float(sum(shares.get(n, 0.0) for n in names))
    if among is None:
        return part
    total = float(sum(v for n, v in shares.items() if among(n)))
    return part / total if total > 0 else 0.0


def is_leg_muscle(name: str) -> bool:
    """Not one of ``TRUNK``: the muscles Moco's model has kinds of."""
    return name not in TRUNK
