"""Refinement: a motion tracked with minimum-effort activations (issue 13, item 6).

Weighted A* finds a *feasible* schedule of activation changes, not a low-effort one: it reaches
the keyframes with whatever co-contraction its greedy path happened to build up. Refinement
keeps a motion (the *nominal*: the expert's retargeted motion at the expert's timing, or the
searched plan's own motion, time-warped onto the expert's keyframe times or as it is) and
replaces the activations by the least-effort ones that make the body follow it:

for every control interval, from the simulated state at its start,

1. desired accelerations: the nominal's, plus a critically damped correction of the tracking
   error (``Refine.bandwidth_hz``): qdd* = qdd_n + w^2 (q_n - q) + 2 zeta w (qd_n - qd), then
   changed the least (mass-matrix metric) that keeps the COP ``Refine.cop_margin`` inside the
   foot (the COP is affine in qdd: ``_cop_rows``) and every joint inside its range; while a
   seat carries the body, with no part that would slide the thighs over it (``_held``: the
   seat's static friction holds them, and the error along the slip is not corrected), the feet
   pressed on the floor, and their own COP inside the foot under a seat friction the seat and
   the floor can give (``_seated_balanced``);
2. the joint torques that give qdd* at the interval's midpoint (inverse dynamics of the chain,
   float64 ``sim.reference``), less the joint-limit and damping torques;
3. static optimisation: activations a in [floor, 1] minimising
   ``sum w_i a_i^p + s^2 |a - a_prev|^2 + w^2 |tau(a) - tau*|^2`` with the muscles' own
   force-length and force-velocity curves at that state, linearised in a (exactly linear for
   DeGroote-Fregly, about the previous activations for Hill-Stroeve), and while seated the
   seat's friction force with them (``_seat_friction_box``); floor:
   ``activation_floor``; the effort's form from ``Refine.effort_exponent`` (p = 2, Moco's
   default, or 3) and ``Refine.effort_weights`` (equal, or by muscle volume): a cubic is solved
   as a sequence of quadratic models about the last solution;
4. where the model has activation dynamics (``Model.activation_dynamics``), the
   excitations that bring the activations there 3/4 into the interval (``excitation_for``);
5. the interval simulated with those controls by the same Warp simulator the search used
   (so the replayed plan is bit for bit what was checked).

The keyframes are then checked in order on the simulated states, with their own tolerances;
the last one also needs every activation within ``Refine.relax_tol`` of the minimum-effort
hold of its pose (nobody ends a squat co-contracting). The COP must stay inside the foot and
the joints inside their ranges throughout. A nominal that fails any of these is reported with
the reason and the next one is tried (``plan.planner._refine`` decides the order: the expert's
motion, slowed only where it fails, then the searched one; motions nobody demonstrated may be
``optimise_shape``-d for least effort first). The nominals are prepared here: ``smoothed``,
``eased`` from rest, ``balanced`` (the COP their own motion needs kept inside the foot).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import scipy.interpolate
import scipy.optimize
from muscleplan import sim
from muscleplan.errors import InputError
from muscleplan.plan import lockstep
from muscleplan.sim import reference
from muscleplan.sim.statics import SEAT_FOOT_SHARE
from muscleplan.sim.types import SEAT_STICK_TIME

EFFORT_EXPONENTS = (2, 3)
EFFORT_WEIGHTS = ("equal", "volume")

CUBIC_MIN_CURVATURE = 0.3
"""Least curvature of the quadratic model of w a^3 about a_k in the sequential solve (``_effort_rows``):
6 a_k, at least this (that of a_k = 0.05), so the model stays positive definite at a_k = 0. Its
slope at a_k is exact, so the iterations stop only where the cubic problem's own optimality
conditions hold."""

CUBIC_ITERATIONS = 12
"""Sequential quadratic solves of a cubic effort at one state, at most (they stop sooner when no
activation moves by 1e-5)."""


def effort_weights(model: sim.Model, kind: str = "equal") -> np.ndarray:
    """w_i of the effort sum (``Refine.effort_weights``), shape (nmuscle,): ones, or each
    muscle's volume F_max l_opt (PCSA x optimal fibre length at one specific tension) over their
    mean."""
    if kind == "equal":
        return np.ones(model.nmuscle)
    if kind == "volume":
        volume = np.asarray(model.f_max, float) * np.asarray(model.l_opt, float)
        return volume / volume.mean()
    raise InputError(f"effort weights {kind!r}: expected one of {', '.join(EFFORT_WEIGHTS)}")


def effort_value(model: sim.Model, activations, dt: float, settings=None) -> float:
    """The effort sum w_i a_i^p dt of activations (T, nmuscle) sampled every ``dt`` [s] in the
    form of ``settings`` (a ``Refine``; default: sum a^2 dt)."""
    settings = Refine() if settings is None else settings
    w = effort_weights(model, settings.effort_weights)
    a = np.clip(np.asarray(activations, float), 0.0, None)
    return float(np.sum(w * a**settings.effort_exponent) * dt)


def effort_form(settings=None) -> str:
    """The effort sum of ``settings`` (a ``Refine``) in words, e.g. "sum a^3 dt, volume-weighted"."""
    settings = Refine() if settings is None else settings
    weighted = ", volume-weighted" if settings.effort_weights == "volume" else ""
    return f"sum a^{settings.effort_exponent} dt{weighted}"


def _effort_rows(weights, exponent: int, around):
    """The effort sum w_i a_i^p as a quadratic about activations ``around`` (..., nm):
    (h, c) with sum w a^p ~ const + sum h_i (a_i - c_i)^2 near there. Exact for p = 2
    (h = w, c = 0); for p = 3 the tangent quadratic with curvature max(6 a_k,
    ``CUBIC_MIN_CURVATURE``): h = w k / 2, c = a_k - 3 a_k^2 / k."""
    if exponent == 2:
        return np.broadcast_to(weights, np.shape(around)).copy(), np.zeros(np.shape(around))
    ak = np.clip(np.asarray(around, float), 0.0, 1.0)
    k = np.maximum(6.0 * ak, CUBIC_MIN_CURVATURE)
    return weights * k / 2.0, ak - 3.0 * ak**2 / k


@dataclasses.dataclass(frozen=True)
class Refine:
    """Settings of the refinement (``Search.refine``)."""

    enabled: bool = True
    tempo: str = "expert"
    """'expert': first follow the expert's motion at the expert's timing (``Problem.reference``;
    the search runs only when that fails: a weaker or differently built user, an unbalanced
    recording), and re-time a searched motion onto the expert's keyframe times; 'free': the
    searched motion keeps its own timing (the paper's)."""
    bandwidth_hz: float = 2.5
    """Tracking bandwidth w / 2 pi of the error correction [Hz]."""
    damping_ratio: float = 1.0
    torque_weight: float = 3.0
    """w: weight of a joint-torque shortfall [per N·m] against the effort sum."""
    smooth_weight: float = 0.5
    """s: weight of a change of activation from one interval to the next."""
    smoothing_hz: float = 3.5
    """Low-pass cutoff of the motion tracked [Hz] (its accelerations set the torques): a 2 Hz
    part of the motion keeps 99% of its amplitude (the filter runs both ways), what a squat or a
    rise of 1-2 s is made of; at 2.5 Hz it kept 86%, and the real squat's angles lagged by up
    to 7 deg (angle RMS 6.2 deg against 5.0)."""
    slow_step: float = 1.15
    """When following the expert fails, the phase (between keyframes) where it failed, and the
    one before it if that ended within 0.2 s and is below ``max_slowdown``, is slowed by this
    factor and the motion tried again (1.15: the edge of the +-15% tempo window); only the phases
    that need it slow down."""
    max_slowdown: float = 1.6
    """No phase is slowed more than this."""
    settle_seconds: float = 0.8
    """Time allowed after the nominal's end to come to rest and relax [s]."""
    cop_margin: float = 0.015
    """The desired accelerations are changed (least change) to keep the COP this far inside the
    foot [m], so that what the muscles cannot deliver exactly does not tip the body."""
    relax_tol: float = 0.05
    """Largest activation above the minimum-effort hold at the last keyframe [-]."""
    effort_exponent: int = 2
    """p of the effort sum w_i a_i^p that the activations minimise: 2 (Moco's default) or 3
    (Crowninshield & Brand 1981's endurance criterion: spreads the load over more muscles)."""
    effort_weights: str = "equal"
    """w_i: 'equal' (1 each, Moco's default) or 'volume' (each muscle's volume, F_max l_opt, over
    the mean: a muscle lumped from several heads then costs what its heads would)."""
    foot_friction: float = 0.5
    """While a seat carries the body, the most friction the plan asks of the feet, |F_x| / F_y
    (a shoe on a dry floor gives about 0.4-0.8): the seat's static friction takes the rest of the
    horizontal load, within its own mu N (``_seat_friction_box``)."""

    def __post_init__(self):
        if self.tempo not in ("expert", "free"):
            raise InputError(f"tempo = {self.tempo!r}: expected 'expert' or 'free'")
        if self.effort_exponent not in EFFORT_EXPONENTS:
            raise InputError(f"refine effort_exponent = {self.effort_exponent!r}: expected 2 or 3")
        if self.effort_weights not in EFFORT_WEIGHTS:
            raise InputError(f"refine effort_weights = {self.effort_weights!r}: expected 'equal' or 'volume'")
        for name in (
            "bandwidth_hz",
            "damping_ratio",
            "torque_weight",
            "smoothing_hz",
            "settle_seconds",
            "relax_tol",
            "cop_margin",
            "foot_friction",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise InputError(f"refine {name} = {value!r}: expected a finite value > 0")
        if not (math.isfinite(self.smooth_weight) and self.smooth_weight >= 0):
            raise InputError(f"refine smooth_weight = {self.smooth_weight!r}: expected a finite value >= 0")


@dataclasses.dataclass(frozen=True)
class Nominal:
    """A motion to track: time from the start [s] (T,), joint angles [rad] (T, 4)."""

    name: str
    time: np.ndarray
    q: np.ndarray
    shape_known: bool = True
    """False for a motion nobody demonstrated (a searched one, or poses only): refinement may
    reshape it for least effort (``optimise_shape``); an expert's shape is kept."""
    noisy: bool = True
    """Samples of a recorded or searched motion: low-passed before tracking (``smoothed``);
    False for motions built smooth here (minimum jerk, reshaped)."""

    def spline(self, ends: str = "clamped"):
        """Cubic spline and its duration: "clamped" (at rest at both ends) or "free"
        ('not-a-knot', the motion's own end velocities)."""
        t, q = np.asarray(self.time, float), np.asarray(self.q, float)
        keep = np.concatenate([[True], np.diff(t) > 1e-9])
        bc = "not-a-knot" if ends == "free" and keep.sum() > 3 else "clamped"
        return scipy.interpolate.CubicSpline(t[keep], q[keep], bc_type=bc), float(t[keep][-1])

    def slowed(self, knots, factors) -> tuple[Nominal, list]:
        """The motion with each phase between ``knots`` (its keyframe times, from 0) taking
        ``factors`` times as long; returns it and its new keyframe times."""
        knots = np.array([0.0, *knots])
        new = np.concatenate([[0.0], np.cumsum(np.diff(knots) * np.asarray(factors))])
        if np.all(np.asarray(factors) == 1.0):
            return self, list(new[1:])
        name = f"{self.name}, phases x{'/'.join(f'{f:.3g}' for f in factors)} slower"
        return dataclasses.replace(self, name=name, time=np.interp(self.time, knots, new)), list(new[1:])

    def eased(self, seconds: float = 0.4, *, speed: float = 0.05, accel: float = 2.0) -> Nominal:
        """The motion starting (ending) from rest on its own clock: where its joints move faster
        than ``speed`` [rad/s] at an end (a recording cut while moving, or nearly still), time
        runs from 0 to full pace over a ramp of T = 4 v / ``accel`` (v: the fastest joint's
        speed there, ``_end_speed`` [rad/s]; at most ``seconds``) and catches up inside it:
        t = tau^2 (2T - tau) / T^2, at most 4/3 of the pace, the joints' acceleration at the
        end 4 v / T (``accel`` unless the ramp is capped). After the ramp the motion is the
        recording's at its own time, so a plan keeps the expert's timing (a ramp that only slowed
        down delayed everything after it by T/2: on the real squat repetition 0.04 s, 4 deg of
        knee at 100 deg/s).
        A motion at rest at both ends, or too short for its ramps, comes back unchanged."""
        spline, duration = self.spline("free")
        window = min(0.1, 0.25 * duration)
        ends = [_end_speed(spline, 0.0, window), _end_speed(spline, duration, -window)]
        ramps = [min(seconds, 4.0 * v / accel) if v > speed else 0.0 for v in ends]
        if not any(ramps) or sum(ramps) > 0.5 * duration:
            return self
        tau = np.linspace(0.0, duration, max(int(round(duration * 100)), 2) + 1)
        t = tau.copy()
        for ramp, sign, origin in ((ramps[0], 1.0, 0.0), (ramps[1], -1.0, duration)):
            s = sign * (tau - origin)  # time from that end
            inside = s < ramp
            t[inside] = origin + sign * s[inside] ** 2 * (2 * ramp - s[inside]) / ramp**2
        return dataclasses.replace(self, time=tau, q=spline(t))

    def smoothed(self, cutoff_hz: float, rate: float = 100.0) -> Nominal:
        """Resampled at ``rate`` Hz and low-passed (4th-order Butterworth, forward and back,
        ends padded at rest): accelerations of recorded angles are otherwise mostly noise."""
        spline, duration = self.spline()
        t = np.linspace(0.0, duration, max(int(round(duration * rate)), 1) + 1)
        return dataclasses.replace(self, time=t, q=_lowpass_at_rest(spline(t), cutoff_hz, rate))


def _end_speed(spline, at: float, window: float) -> float:
    """The fastest joint's speed [rad/s] at ``at``, from a quadratic fitted (least squares) to
    the motion over ``window`` [s] from there (negative: before it): a recording's own end
    derivative is mostly its noise, and a motion that starts at rest but accelerates hard is
    still at rest there."""
    s = np.linspace(0.0, window, 11)
    coefficients = np.polynomial.polynomial.polyfit(s, spline(at + s), 2)  # (3, 4)
    return float(np.abs(coefficients[1]).max())


def _lowpass_at_rest(q, cutoff_hz: float, rate: float) -> np.ndarray:
    """Samples q (T, ...) at ``rate`` Hz low-passed at ``cutoff_hz`` (4th-order Butterworth,
    forward and back), both ends padded with their own value (at rest); as they are when too
    short or too coarse to filter."""
    import scipy.signal

    if cutoff_hz >= 0.5 * rate or len(q) < 4:
        return q
    pad = int(rate / cutoff_hz)
    padded = np.concatenate([np.repeat(q[:1], pad, 0), q, np.repeat(q[-1:], pad, 0)])
    sos = scipy.signal.butter(4, cutoff_hz, fs=rate, output="sos")
    return scipy.signal.sosfiltfilt(sos, padded, axis=0)[pad:-pad]


@dataclasses.dataclass(frozen=True)
class Tracked:
    """What tracking a nominal gave."""

    nominal: str
    ok: bool
    reason: str
    """Why it failed ('' when ok)."""
    schedule: np.ndarray
    """Activations per control interval, (n, nmuscle)."""
    reached_at: list
    """Interval count at which each keyframe was reached (None: not reached)."""
    effort: float
    """sum a^2 dt over the tracked motion [s]."""
    fail_time: float | None = None
    """When it failed [s from the start] (None when ok)."""


def activation_floor(model: sim.Model) -> float:
    """The least activation a plan's muscles can have: the model's minimum activation where
    activation dynamics are on (``Model.activation_dynamics``: they never fall below it), else 0."""
    return float(model.activation_min) if model.activation_dynamics else 0.0


def minimum_effort_hold(model: sim.Model, q, settings: Refine | None = None) -> np.ndarray:
    """Activations of least effort (``settings``' form; default sum a^2), none below
    ``activation_floor``, that hold pose q at rest (static optimisation; a torque shortfall costs
    ``settings.torque_weight`` per N·m), shape (nmuscle,)."""
    q = np.asarray(q, float)[None]
    need = sim.gravity_torque(model, q)[0]
    zero = np.zeros(model.nmuscle)
    settings = Refine() if settings is None else settings
    return _solve(model, q, np.zeros((1, 4)), need, zero, settings, smooth=0.0, floor=activation_floor(model))


def _muscle_map(model, q, qd, a):
    """Muscle joint torque ~ tau0 + G a near activations a at (q, qd): (tau0 (4,), G (4, nm))."""
    nm = model.nmuscle
    length, arm = reference.muscle_geometry(model, q)
    both = np.repeat(length, 2, 0), np.repeat(arm, 2, 0)  # the geometry of the two probes' rows
    if model.muscle_model == "degroote-fregly":
        probe = np.vstack([np.zeros(nm), np.ones(nm)])
        force = reference.muscle_force(model, np.repeat(q, 2, 0), np.repeat(qd, 2, 0), probe, both)
        base, gain = force[0], force[1] - force[0]
    else:  # v_max depends on a: secant about the current activations
        eps = 0.02
        lo, hi = np.clip(a - eps, 0, 1), np.clip(a + eps, 0, 1)
        hi = np.where(hi - lo < 1e-9, lo + eps, hi)
        force = reference.muscle_force(model, np.repeat(q, 2, 0), np.repeat(qd, 2, 0), np.vstack([lo, hi]), both)
        gain = (force[1] - force[0]) / (hi - lo)
        base = force[0] - lo * gain
    return base @ arm[0], (arm[0] * gain[:, None]).T


def _solve(model, q, qd, need, a_prev, settings: Refine, *, smooth=None, floor: float = 0.0, friction=None):
    """Least-effort activations for joint torques ``need`` at (q, qd) (see the module text), each
    at least ``floor`` (the model's minimum activation where activation dynamics keep them there).

    ``friction``: (row (4,), lo, hi, preferred) while a seat carries the body: its friction force
    F [N] in [lo, hi] is then one more unknown, with joint torques row F (``sim.reference.
    SeatReaction.row``; ``need`` without it), and a weak pull (``FRICTION_PULL`` per newton of
    the box) towards ``preferred``. Returns the activations, or (activations, F) with ``friction``."""
    if friction is not None:
        row, lo, hi, preferred = friction
        width = hi - lo
        if width < 1e-6:  # nothing to choose
            return _solve(model, q, qd, need - row * lo, a_prev, settings, smooth=smooth, floor=floor), lo
        extra = (row * width, FRICTION_PULL, (preferred - lo) / width)
        b = _solve_rows(model, q, qd, need - row * lo, a_prev, settings, smooth, floor, extra)
        return b[:-1], lo + width * b[-1]
    return _solve_rows(model, q, qd, need, a_prev, settings, smooth, floor, None)


FRICTION_PULL = 1e-3
"""Weight of the seat friction's pull towards its preferred force in ``_solve`` (per box width;
an activation's effort weighs 1): it only decides among equally cheap forces."""


def _solve_rows(model, q, qd, need, a_prev, settings: Refine, smooth, floor, extra):
    """``_solve``'s least squares; ``extra`` = (torque column (4,), pull weight, preferred value
    in [0, 1]): one more unknown in [0, 1] after the activations (returned last)."""
    free = ~model.joint_locked
    nm = model.nmuscle
    a_lin = np.maximum(a_prev, floor)
    smooth = settings.smooth_weight if smooth is None else smooth
    weights = effort_weights(model, settings.effort_weights)
    cubic = settings.effort_exponent == 3
    passes = 1 if model.muscle_model == "degroote-fregly" else 2
    y = None  # the extra unknown's last value
    # a cubic effort: sequential quadratic models about the last solution (``_effort_rows``)
    for iteration in range(CUBIC_ITERATIONS if cubic else passes):
        if iteration < passes:  # the muscles' map, about the current activations for Hill-Stroeve
            tau0, gain = _muscle_map(model, q, qd, a_lin)
        h, c = _effort_rows(weights, settings.effort_exponent, a_lin)
        w = settings.torque_weight
        # a = floor + b with b in [0, 1 - floor], scaled to [0, 1]
        span = 1.0 - floor
        root = np.sqrt(h)
        rows = [w * gain[free] * span, np.diag(root) * span]
        rhs = [w * (need - tau0 - gain @ np.full(nm, floor))[free], root * (c - floor)]
        if smooth > 0:
            rows.append(smooth * span * np.eye(nm))
            rhs.append(smooth * (a_prev - floor))
        start = (a_lin - floor) / span
        if extra is not None:
            column, pull, preferred = extra
            rows = [np.hstack([r, np.zeros((len(r), 1))]) for r in rows]
            rows[0][:, -1] = w * column[free]
            rows.append(np.eye(1, nm + 1, nm) * pull)
            rhs.append(np.array([pull * preferred]))
            start = np.append(start, preferred if y is None else y)
        b = box_least_squares(np.vstack(rows), np.concatenate(rhs), start)
        if extra is not None:
            b, y = b[:-1], b[-1]
        a_new = floor + span * b
        moved = float(np.max(np.abs(a_new - a_lin)))
        a_lin = a_new
        if cubic and iteration + 1 >= passes and moved < 1e-5:
            break
    return a_lin if extra is None else np.append(a_lin, y)


def box_least_squares(matrix, rhs, start=None, *, iterations: int = 200) -> np.ndarray:
    """argmin |matrix x - rhs|^2 over 0 <= x <= 1 for a full-column-rank matrix
    (``box_quadratic`` on its normal equations), warm-started at ``start``."""
    lin = (matrix.T @ rhs)[None]
    start = np.zeros_like(lin) if start is None else np.asarray(start, float)[None]
    x, done = shared_box_quadratic((matrix.T @ matrix)[None], lin, start, iterations=iterations)
    if done[0]:
        return x[0]
    return scipy.optimize.lsq_linear(matrix, rhs, bounds=(0.0, 1.0), tol=1e-12).x


def box_quadratic(hess, lin, start=None, *, iterations: int = 200):
    """argmin x.H x / 2 - lin.x over 0 <= x <= 1 for n positive definite problems at once,
    hess (n, m, m), lin (n, m): primal active set, each problem warm-started at its row of
    ``start``. Returns (x (n, m), done (n,)): done is False where a problem had not finished in
    ``iterations`` steps (its x is then feasible, not optimal)."""
    n, m = lin.shape
    x = np.clip(np.zeros((n, m)) if start is None else np.broadcast_to(start, (n, m)).astype(float), 0.0, 1.0)
    bound = (x <= 0.0) | (x >= 1.0)  # the working set: variables held at their bound
    tol = 1e-10 * np.maximum(1.0, np.abs(lin).max(axis=1))
    todo = np.ones(n, dtype=bool)
    eye = np.eye(m, dtype=bool)
    for _ in range(iterations):
        rows = np.flatnonzero(todo)
        if rows.size == 0:
            break
        h, c, xr, held = hess[rows], lin[rows], x[rows], bound[rows]
        free = ~held
        # the free variables' equations with the held ones fixed; a held one's row says x = bound
        both = free[:, :, None] & free[:, None, :]
        system = np.where(both, h, 0.0) + np.where(held[:, :, None] & eye, 1.0, 0.0)
        right = np.where(free, c - np.einsum("kij,kj->ki", h, np.where(held, xr, 0.0)), xr)
        target = np.linalg.solve(system, right[..., None])[..., 0]
        step = target - xr
        inside = np.all((target >= 0.0) & (target <= 1.0), axis=1)
        # inside the box: optimal unless a held bound's multiplier has the wrong sign (at 0 the
        # gradient must be >= 0, at 1 <= 0); then release all of them (fewer steps than one at a
        # time on static optimisation; a problem that does not finish is reported, not wrong)
        g = np.einsum("kij,kj->ki", h, target) - c
        wrong = np.where(held & (target <= 0.0), -g, 0.0) + np.where(held & (target >= 1.0), g, 0.0)
        finished = inside & (wrong.max(axis=1) <= tol[rows])
        release = inside & ~finished
        # outside: move towards the target until the first free variable hits a bound; hold it
        with np.errstate(divide="ignore", invalid="ignore"):
            limit = np.where(step < 0, -xr / step, np.where(step > 0, (1.0 - xr) / step, np.inf))
        limit[held] = np.inf
        hit = np.argmin(limit, axis=1)
        out = np.flatnonzero(~inside)
        new_x = target.copy()
        new_x[out] = np.clip(xr[out] + limit[out, hit[out]][:, None] * step[out], 0.0, 1.0)
        new_x[out, hit[out]] = np.where(step[out, hit[out]] < 0, 0.0, 1.0)
        new_held = held.copy()
        new_held[release] &= ~(wrong[release] > tol[rows][release, None])
        new_held[out, hit[out]] = True
        x[rows], bound[rows] = new_x, new_held
        todo[rows[finished]] = False
    return x, ~todo


shared_box_quadratic = lockstep.rows(box_quadratic)
"""``box_quadratic`` (start given, (n, m)); in ``plan.plan_many`` one call for every plan's rows."""


def _torque_needed(model, q, qd, qdd):
    """Muscle joint torques that give accelerations qdd at (q, qd) [N·m], (4,) (one state of
    ``_torques_needed``)."""
    return _torques_needed(model, q, qd, np.asarray(qdd, float)[None])[0]


def _cop_rows_batch(model, q, qd, kin=None):
    """Vertical ground reaction and moment about the ankle's floor point as affine functions of
    the joint accelerations at n states (q, qd): (g0 (n,), g1 (n, 4), m0 (n,), m1 (n, 4)), so
    that the COP is (m0 + m1 . qdd) / (g0 + g1 . qdd) (``sim.reference.dynamics``; ``kin`` as in
    ``_torques_needed``)."""
    kin = reference.kinematics(model, q, qd) if kin is None else kin
    jac, bias, pos = kin.jacobian, kin.bias_accel, kin.body_pos  # (n, nb, 2, 4), (n, nb, 2), (n, nb, 2)
    mass, g = model.body_mass, model.gravity
    foot = model.foot_mass * g
    g0 = (bias[..., 1] + g) @ mass + foot
    g1 = np.einsum("b,nbj->nj", mass, jac[:, :, 1])
    fx0, fy0 = mass * bias[..., 0], mass * (bias[..., 1] + g)
    fx1, fy1 = mass[:, None] * jac[:, :, 0], mass[:, None] * jac[:, :, 1]
    rot = reference._S[model.body_link]  # d phidd_b / d qdd
    m0 = np.sum(pos[..., 0] * fy0 - pos[..., 1] * fx0, axis=1) + model.foot_com[0] * foot
    m1 = (pos[..., 0, None] * fy1 - pos[..., 1, None] * fx1).sum(1) - model.body_inertia @ rot
    if model.has_seat:  # the seat's normal push depends on the state only (its friction: none here)
        seat = reference.seat_reaction(model, q, qd)
        g0, m0 = g0 - seat.total[:, 1], m0 - seat.moment
    return g0, g1, m0, m1


def _cop_rows(model, q, qd, kin=None):
    """``_cop_rows_batch`` at one state (q, qd of shape (1, 4)): (g0, g1 (4,), m0, m1 (4,))."""
    g0, g1, m0, m1 = _cop_rows_batch(model, q, qd, kin)
    return float(g0[0]), g1[0], float(m0[0]), m1[0]


SEATED_PIN = 1e3
"""Weight of holding a seated nominal's COM where it is (``balanced``; a COP excess weighs 1)."""


def _least_change(mass, row, value, qdd, free) -> np.ndarray:
    """qdd changed the least in the metric of ``mass`` (the free joints' mass matrix) that
    brings ``value + row . dqdd`` (a constraint on the free joints' accelerations) up to zero;
    qdd itself when the constraint holds (value >= 0)."""
    if value >= 0:
        return qdd
    out = qdd.copy()
    step = np.linalg.solve(mass, row)
    out[free] += step * (-value / (row @ step))
    return out


def _balanced(model, q, qd, qdd, margin):
    """The joint accelerations nearest qdd (in the mass-matrix metric) whose COP lies at least
    ``margin`` inside the foot; qdd itself when it already does."""
    free = ~model.joint_locked
    kin = reference.kinematics(model, q, qd)
    g0, g1, m0, m1 = _cop_rows(model, q, qd, kin)
    mass = reference.mass_matrix(model, q, kin)[0][np.ix_(free, free)]
    out = qdd
    # moment - x grf_y >= 0 keeps the COP in front of x, <= 0 behind it
    for edge, sign in ((model.heel_x + margin, 1.0), (model.toe_x - margin, -1.0)):
        row = sign * (m1 - edge * g1)[free]
        out = _least_change(mass, row, sign * (m0 - edge * g0) + row @ out[free], out, free)
    return out


def _pressed(model, q, qd, qdd, share: float = SEAT_FOOT_SHARE):
    """While seated: the joint accelerations nearest qdd (mass-matrix metric) with the feet
    pressed on the floor by at least ``share`` of the body weight (the seat carries the rest;
    a thigh sunk a fraction of a millimetre deeper would otherwise take the feet's load)."""
    free = ~model.joint_locked
    kin = reference.kinematics(model, q, qd)
    g0, g1, _, _ = _cop_rows(model, q, qd, kin)
    row = g1[free]
    value = g0 + row @ qdd[free] - share * model.total_mass * model.gravity
    return _least_change(reference.mass_matrix(model, q, kin)[0][np.ix_(free, free)], row, value, qdd, free)


def _feet_bounds(model, load, moment, lever: float, margin: float):
    """The seat friction forces F [N] (lower, upper) under which the feet's own COP lies at least
    ``margin`` inside the foot, for the feet's vertical load and moment about the floor under the
    ankle without friction: the friction acts at the thighs' centre of pressure, ``lever`` above
    the floor, so the feet carry its moment lever F (``sim.reference.SeatReaction.with_friction``)
    on their small share of the weight, and a few tens of newtons of it move their COP by
    decimetres. Numbers, or affine forms in the accelerations alike."""
    return ((model.heel_x + margin) * load - moment) / lever, ((model.toe_x - margin) * load - moment) / lever


def _feet_friction_window(model, q, qd, qdd, seat, margin: float, kin=None):
    """While seated: ``_feet_bounds`` at (q, qd, qdd) (lo > hi: no friction does); ``kin`` as in
    ``_cop_rows``."""
    g0, g1, m0, m1 = _cop_rows(model, q, qd, kin)
    load, lever = g0 + g1 @ qdd, float(seat.lever[0])
    if lever <= 0.0 or load <= 0.0:
        return -math.inf, math.inf
    return _feet_bounds(model, load, m0 + m1 @ qdd, lever, margin)


def _seated_balanced(model, q, qd, qdd, seat, settings: Refine):
    """While seated: the joint accelerations nearest qdd (mass-matrix metric) that keep the feet
    pressed on the floor (``_pressed``'s share of the weight) and the thighs held where they sit
    (``_held``'s slip law), with some seat friction force F that the seat (mu N) and the floor
    (the feet's ``Refine.foot_friction``) can give and under which the feet's own COP lies
    ``Refine.cop_margin`` inside the foot. The friction acts ``seat.lever`` above the floor, so
    the feet carry its moment lever F on their small share of the weight. Every bound on F is
    affine in qdd (``_cop_rows``), so "some F" is "every lower bound below every upper bound": a
    small quadratic programme in qdd alone. (A welded foot takes any moment; a real one lifts
    its heel or toes when its COP leaves it, so a plan that drives the shank with the feet's COP
    out of the foot uses moments nobody has.) Where no accelerations meet all of them, the
    feet's COP is let go; where none meet even the rest, only the feet's share and the thighs'
    hold are asked for (``_pressed``, ``_held``)."""
    free = ~model.joint_locked
    kin = reference.kinematics(model, q, qd)
    mass = reference.mass_matrix(model, q, kin)[0][np.ix_(free, free)]
    g0, g1, m0, m1 = _cop_rows(model, q, qd, kin)
    load = np.append(g0, g1[free])  # affine forms: value = f[0] + f[1:] . qdd[free]
    moment = np.append(m0, m1[free])
    push = np.append(model.body_mass @ kin.bias_accel[0, :, 0], (model.body_mass @ kin.jacobian[0, :, 0])[free])
    lever, limit, mu = float(seat.lever[0]), float(seat.limit[0]), settings.foot_friction
    constant = np.zeros_like(load)
    constant[0] = 1.0
    cone = [(-limit * constant, limit * constant), (push - mu * load, push + mu * load)]  # (lower, upper) of F
    feet = [_feet_bounds(model, load, moment, lever, settings.cop_margin)] if lever > 0.0 else []
    pressed = load - SEAT_FOOT_SHARE * model.total_mass * model.gravity * constant
    slip = np.append(seat.slip_bias[0] + seat.slip[0] / SEAT_STICK_TIME, seat.row[0][free])
    held = bool(np.any(slip[1:]))  # the legs can slide the thighs: their slip law holds
    hold = [{"type": "eq", "fun": lambda x: slip[:1] + slip[1:] @ x, "jac": lambda x: slip[None, 1:]}] if held else []
    target = qdd[free]
    for bounds in (cone + feet, cone):
        rows = [pressed] + [hi - lo for i, (_, hi) in enumerate(bounds) for j, (lo, _) in enumerate(bounds) if i != j]
        rows = np.array(rows)
        constraints = [
            {"type": "ineq", "fun": lambda x, r=rows: r[:, 0] + r[:, 1:] @ x, "jac": lambda x, r=rows: r[:, 1:]},
            *hold,
        ]
        found = scipy.optimize.minimize(
            lambda x: 0.5 * (x - target) @ mass @ (x - target),
            target,
            jac=lambda x: mass @ (x - target),
            constraints=constraints,
            method="SLSQP",
            options={"maxiter": 100, "ftol": 1e-12},
        )
        # SLSQP may stop on its line search at a point that meets every condition: that will do
        x = found.x
        met = np.all(rows[:, 0] + rows[:, 1:] @ x > -1e-6 * (1.0 + np.abs(rows[:, 0])))
        if met and (not held or abs(slip[0] + slip[1:] @ x) < 1e-6 * (1.0 + abs(slip[0]))):
            out = qdd.copy()
            out[free] = x
            return out
    return _held(model, seat, _pressed(model, q, qd, qdd))


def _slide_direction(model, seat):
    """The ankle-and-knee direction that moves the thighs' centre of pressure along the seat and
    not into it (zero at the hip and lumbar: only the legs move the thigh), and the slip's rate
    of change along it (r . d, r = ``seat.row``); None where the legs cannot slide it."""
    lift = seat.lift[0]
    slide = np.array([lift[1], -lift[0], 0.0, 0.0])  # lift . slide = 0
    slide[model.joint_locked] = 0.0
    gain = float(seat.row[0] @ slide)
    return (slide, gain) if abs(gain) > 1e-9 else None


def _without_slip(model, seat, vector):
    """A joint-space vector (an angle or velocity error) less its part that would slide the
    thighs over the seat: v - d (r . v) / (r . d) (``_slide_direction``). The tracking does not
    correct what the seat's friction holds (in the mass-matrix metric the correction moved the
    hip and lumbar too, and the tracked trunk drifted 20 deg in 0.4 s)."""
    vector = np.asarray(vector, float)
    found = _slide_direction(model, seat)
    if found is None:
        return vector
    slide, gain = found
    return vector - slide * (seat.row[0] @ vector / gain)


def _held(model, seat, qdd):
    """Joint accelerations qdd changed along ``_slide_direction`` so that the thighs' slip over
    the seat decays as its static friction makes it (r . qdd + slip_bias = -slip /
    SEAT_STICK_TIME): the simulator's friction then gives the force the muscles were solved
    with (``_seat_friction_box``)."""
    found = _slide_direction(model, seat)
    if found is None:
        return qdd
    slide, gain = found
    asked = seat.row[0] @ qdd + seat.slip_bias[0] + seat.slip[0] / SEAT_STICK_TIME
    return qdd - slide * (asked / gain)


def _seat_friction_box(model, q, qd, qdd, seat, foot_friction: float, kin=None):
    """The seat friction forces F [N] a plan may use at (q, qd, qdd) while seated, (lo, hi,
    preferred): within the seat's mu N and, where it can, within the feet's ``foot_friction``
    (the floor's horizontal push P_x - F, with P = sum_b m_b (pddot_b - g), at most that times
    the feet's vertical load); preferred: the seat taking all of P_x that it can. (Keeping the
    feet's own COP inside the foot as well, which F moves by its height times F over their small
    load, made the box push the thighs forward at the start: friction 1.42 on the built-in rise;
    ``track`` now asks for it where the accelerations allow, ``_seated_balanced`` and
    ``_feet_friction_window``.) ``kin``: ``reference.kinematics(model, q, qd)`` when the caller
    has it."""
    kin = reference.kinematics(model, q, qd) if kin is None else kin
    accel = np.einsum("nbcj,j->nbc", kin.jacobian, qdd)[0] + kin.bias_accel[0]
    push = model.body_mass @ accel
    limit = float(seat.limit[0])
    g0, g1, _, _ = _cop_rows(model, q, qd, kin)
    load = max(float(g0 + g1 @ qdd), 0.0)  # the feet's vertical share
    lo, hi = max(-limit, push[0] - foot_friction * load), min(limit, push[0] + foot_friction * load)
    if lo > hi:  # the feet would slip whatever the seat does: the seat does what it can
        lo = hi = float(np.clip(push[0], -limit, limit))
    return lo, hi, float(np.clip(push[0], lo, hi))


def track(
    problem, simulator, goals, nominal: Nominal, settings: Refine, *, is_goal, balance_tol, times=None
) -> Tracked:
    """Follow ``nominal`` from ``problem.start`` with least-effort activations (module text).
    While a seat carries the body, the desired accelerations also keep the feet pressed on the
    floor by ``sim.statics.SEAT_FOOT_SHARE`` of the weight, as the settled seat leaves them, and
    the feet's own COP inside the foot under a seat friction the seat and floor can give
    (``_seated_balanced``), and that friction is asked of the muscles' solution
    (``_feet_friction_window``).

    ``times``: when the nominal is at each keyframe [s, from its start]. A keyframe before the
    last then counts as reached at the interval nearest its time while the body is inside its
    tolerances (or at the last one inside them, if it is outside them at that time; one that
    leaves them and comes back before its time is judged when it is back), not where it first
    enters them: a motion that passes through a pose enters its tolerance band early
    (the real squat's deepest pose 0.09 s early), a pose held a while (seated) from when it
    settles there (1.1 s early), and everything aligned on the keyframe times would lead by as
    much. Without ``times``: where the body first enters them. The last keyframe is reached on
    arrival at rest and relaxed."""
    model, steps = problem.model, problem.control_steps
    interval = steps * problem.dt
    # the motion's own end velocities ("free"): a clamped spline through samples that are not
    # quite at rest (a low-pass overshoots a hard stop by a few deg/s) pins a zero velocity on
    # the last knot, and its last 0.02 s asked for 11 rad/s^2 at the hip (real squat repetition)
    spline, duration = nominal.spline("free")
    velocity, accel = spline.derivative(1), spline.derivative(2)
    omega = 2 * math.pi * settings.bandwidth_hz
    kp, kd = omega**2, 2 * settings.damping_ratio * omega
    free = ~model.joint_locked
    hold = minimum_effort_hold(model, goals[-1].q, settings)
    q, qd, a = problem.start.q.copy(), problem.start.qd.copy(), problem.start.a.copy()
    floor = activation_floor(model) if simulator.activation_dynamics else 0.0
    schedule, reached_at, index = [], [], 0
    best = None  # interval count inside the tolerances of the keyframe being passed, nearest its time
    limit = int(math.ceil((duration + settings.settle_seconds) / interval))
    effort = 0.0
    # the nominal at every interval's midpoint, at rest at its last pose after its end
    centres = (np.arange(limit) + 0.5) * interval
    mids, past = np.minimum(centres, duration), centres > duration
    nominal_q, nominal_qd, nominal_qdd = spline(mids), velocity(mids), accel(mids)
    nominal_qd[past], nominal_qdd[past] = 0.0, 0.0
    for k in range(limit):
        qn, qdn, qddn = nominal_q[k], nominal_qd[k], nominal_qdd[k]
        # state at the interval's midpoint if the desired acceleration held from its start
        error, rate = qn - (q + 0.5 * interval * qd), qdn - qd
        seated = reference.seat_reaction(model, q[None], qd[None]) if model.has_seat else None
        if seated is not None and seated.limit[0] > 0.0:  # its friction holds the thighs: no slip is asked for
            error, rate = _without_slip(model, seated, error), _without_slip(model, seated, rate)
        qdd = qddn + kp * error + kd * rate
        qdd = np.where(free, qdd, 0.0)
        # never aim past a joint's range: at most the acceleration that ends the interval inside it
        edge = math.radians(0.05)
        drift = q + qd * interval
        qdd = np.clip(
            qdd,
            2.0 * (model.joint_min + edge - drift) / interval**2,
            2.0 * (model.joint_max - edge - drift) / interval**2,
        )
        middle = (q + 0.5 * interval * qd)[None]
        seat = reference.seat_reaction(model, middle, qd[None]) if model.has_seat else None
        on = seat is not None and seat.limit[0] > 0.0
        if problem.balance and on:  # the feet pressed, their COP in the foot, the thighs held
            qdd = _seated_balanced(model, middle, qd[None], qdd, seat, settings)
        elif problem.balance:
            qdd = _balanced(model, middle, qd[None], qdd, settings.cop_margin)
        elif on:
            qdd = _held(model, seat, qdd)
        q_mid = q + 0.5 * interval * qd + 0.125 * interval**2 * qdd
        qd_mid = qd + 0.5 * interval * qdd
        need = _torque_needed(model, q_mid[None], qd_mid[None], qdd)
        if on:  # the seat's friction force is the muscles' to choose, within its cone and the feet's
            seat = reference.seat_reaction(model, q_mid[None], qd_mid[None])
            kin = reference.kinematics(model, q_mid[None], qd_mid[None])
            box = _seat_friction_box(model, q_mid[None], qd_mid[None], qdd, seat, settings.foot_friction, kin)
            if problem.balance:  # and within what keeps the feet's own COP in the foot, where it can
                low, high = _feet_friction_window(
                    model, q_mid[None], qd_mid[None], qdd, seat, 0.5 * settings.cop_margin, kin
                )
                if max(low, box[0]) <= min(high, box[1]):
                    lo, hi = max(low, box[0]), min(high, box[1])
                    box = (lo, hi, float(np.clip(box[2], lo, hi)))
            friction = (seat.row[0], *box)
            a_new, _ = _solve(model, q_mid[None], qd_mid[None], need, a, settings, floor=floor, friction=friction)
        else:
            a_new = _solve(model, q_mid[None], qd_mid[None], need, a, settings, floor=floor)
        # with activation dynamics: the excitation that brings the activation to a_new 3/4 into
        # the interval. Aimed at its end the motion lagged (the built-in sit-to-stand as markers
        # passed seat-off 1.01-1.17 times its velocity tolerance off, and failed); aimed at its
        # midpoint, where the accelerations are aimed, the activation overshot by the end (a 90 kg
        # user's squat lost its balance 0.04 s in). 3/4 passes both: a compromise from two cases.
        u = a_new
        if simulator.activation_dynamics:
            u = excitation_for(model, a, a_new, max(1, (3 * steps) // 4), problem.dt)
        out = simulator.rollout(q[None], qd[None], a[None], u[None], steps)
        schedule.append(u)
        effort += float(out.effort[0])
        flags = int(out.flags[0])
        if problem.balance and (flags & sim.FLAG_BALANCE or out.cop_margin[0] < balance_tol):
            return _failed(nominal, schedule, reached_at, effort, interval, "lost balance")
        if flags & (sim.FLAG_JOINT_LIMIT | sim.FLAG_NONFINITE):
            word = "went non-finite"
            if flags & sim.FLAG_JOINT_LIMIT:
                outside = (out.q[0] < model.joint_min) | (out.q[0] > model.joint_max)
                names = [n for n, o in zip(sim.JOINT_NAMES, outside) if o]
                word = (
                    f"left the range of the {', '.join(names)}"
                    if names
                    else "left a joint's range (inside it again by the control interval's end)"
                )
            return _failed(nominal, schedule, reached_at, effort, interval, word)
        q, qd, a = out.q[0], out.qd[0], out.activation[0]
        while index < len(goals):
            last = index == len(goals) - 1
            inside = is_goal(goals[index], q, qd)
            if not last and times is not None:
                due = times[index] / interval  # interval count at the keyframe's time
                if inside and (best is None or abs(k + 1 - due) < abs(best - due)):
                    best = k + 1
                if best is None or k + 1 < due:
                    break  # not there yet, or there before its time: wait for it (it may come back)
                reached_at.append(best)
                best = None
                index += 1
                continue
            if not inside or (last and np.max(a - hold) > settings.relax_tol):
                break
            reached_at.append(k + 1)
            index += 1
        if index == len(goals):
            return Tracked(nominal.name, True, "", np.asarray(schedule), reached_at, effort)
    if best is not None:  # the keyframe it was inside at the end
        reached_at.append(best)
        index += 1
    missed = "the last keyframe at rest and relaxed" if index == len(goals) - 1 else f"keyframe {index + 1}"
    reason = f"did not reach {missed} within {settings.settle_seconds:g} s of its end"
    return _failed(nominal, schedule, reached_at, effort, interval, reason, at_time=False)


def excitation_for(model: sim.Model, a, target, steps: int, dt: float) -> np.ndarray:
    """Excitations that bring activations ``a`` to ``target`` at the end of the next ``steps``
    steps of ``dt`` under the simulator's first-order activation dynamics (explicit Euler, time
    constant ``model.tau_activation`` rising, ``tau_deactivation`` falling), within [0, 1]:
    a_n = u + (a_0 - u) rho^n with rho = 1 - dt / tau. (Matching the interval's mean instead
    asks for 1.8x / 4.9x the change in excitation over 20 ms, and the tracking then flickers
    between bounds.)"""
    a, target = np.asarray(a, float), np.asarray(target, float)
    tau = np.where(target > a, model.tau_activation, model.tau_deactivation)
    m = (1.0 - dt / tau) ** steps
    return np.clip((target - a * m) / (1.0 - m), 0.0, 1.0)


def _failed(nominal, schedule, reached_at, effort, interval, what, *, at_time=True) -> Tracked:
    """A failed tracking; ``what`` happened at the end of the last interval simulated."""
    when = len(schedule) * interval
    reason = f"{what} at t = {when:.2f} s" if at_time else what
    return Tracked(nominal.name, False, reason, np.asarray(schedule), reached_at, effort, when)


def nominal_cop(model: sim.Model, nominal: Nominal, times) -> np.ndarray:
    """COP [m] the nominal motion itself needs at ``times`` (inverse dynamics of its spline)."""
    spline, _ = nominal.spline()
    return _cop(model, spline(times), spline(times, 1), spline(times, 2))


def _cop(model, q, qd, qdd, kin=None) -> np.ndarray:
    """COP [m] at n states (q, qd) accelerating at qdd (``_cop_rows_batch``)."""
    g0, g1, m0, m1 = _cop_rows_batch(model, q, qd, kin)
    return (m0 + np.einsum("nj,nj->n", m1, qdd)) / (g0 + np.einsum("nj,nj->n", g1, qdd))


BALANCE_COM_HZ = 1.0
"""[Hz] Low-pass cutoff of the whole-body COM's horizontal path in ``balanced`` (``_com_smoothed``).
The COP follows the COM's acceleration, x_cop ~ x - (y / g) x'': at 2-3 Hz a 1 cm wobble of the
COM is a 15-25 cm swing of the COP. Joint angles recorded in 3D and replayed on the planar chain
carry such wobbles (the real squat repetition: COM accelerations of 4.4 m/s^2, a COP its own
motion needs from 0.9 m behind the heel to 0.4 m past the toe), and the plan then rocked heel to
toe at 3 Hz with tibialis anterior and gastrocnemius in turn (36 activation reversals/s). A
squat's or a rise's COM moves at under 1 Hz; with this cutoff the same repetition's COP moves
smoothly from mid-foot to the forefoot and back (11 reversals/s)."""

RANGE_EASE_DEG = 3.0
"""[deg] Width of the band inside each end of a joint's range over which ``eased_into_range``
bends a motion that runs past the end back inside it."""


def eased_into_range(model: sim.Model, q, width_deg: float = RANGE_EASE_DEG) -> np.ndarray:
    """Joint angles q (T, 4) kept inside the model's ranges smoothly. A joint whose motion runs
    past an end of its range is bent there: unchanged up to w = ``width_deg`` from the end, and
    beyond that end - w + w tanh((q - (end - w)) / w), which meets the identity with equal slope
    and curvature and never reaches the end (where q is at the end: 0.24 w inside it). A hard clip
    is a kink there, and the tracking then has no room: the phone video's squat, its ankle pushed
    past 35 deg by the balance correction and clipped, left the ankle's range at every pace but
    x1.32 slower than the expert. A joint that stays inside its range, up to its ends (a
    recording clipped to them and smoothed), is left as it is, as are locked joints: the bend's
    curvature moves the COP too (13 cm at the real squat's bottom, its ankle 0.7 deg short of the
    end, where nothing needed it)."""
    q = np.asarray(q, dtype=np.float64)
    w = math.radians(width_deg)
    free = ~model.joint_locked
    upper = free & (q > model.joint_max + 1e-9).any(0)
    lower = free & (q < model.joint_min - 1e-9).any(0)
    if not (upper.any() or lower.any()):
        return q
    lo, hi = model.joint_min + w, model.joint_max - w
    out = np.where(upper & (q > hi), hi + w * np.tanh((q - hi) / w), q)
    return np.where(lower & (q < lo), lo - w * np.tanh((lo - q) / w), out)


BALANCE_SMOOTHING_HZ = 5.0
"""[Hz] Low-pass cutoff of the pose change ``balanced`` makes (measured on the real squat
repetition: activation reversals 76/s unfiltered, 21-26/s with 4-8 Hz, 29/s with 2.5 Hz)."""


def _com_jacobian(model, q) -> np.ndarray:
    """d x_com / d q at n poses (n, 4), the locked joints' columns zero."""
    jac = np.einsum("b,nbj->nj", model.body_mass, reference.kinematics(model, q).jacobian[:, :, 0]) / model.total_mass
    jac[:, model.joint_locked] = 0.0
    return jac


def _com_step(model, q, shift) -> np.ndarray:
    """The least (Euclidean, linearised) joint change that moves the whole-body COM of each pose
    q (n, 4) forward by ``shift`` (n,) [m], (n, 4) [rad]."""
    jac = _com_jacobian(model, q)
    return jac * (shift / np.maximum((jac**2).sum(1), 1e-12))[:, None]


def _com_smoothed(model, t, q, fixed, on_seat, cutoff_hz: float, *, iterations: int = 3) -> np.ndarray:
    """Poses q (n, 4) at times t changed the least (``_com_step``, linearised, repeated
    ``iterations`` times, at most 5 cm a step) that makes their whole-body COM's horizontal
    path its own low-pass at ``cutoff_hz`` (``BALANCE_COM_HZ``), the COM kept where it is at the
    ``fixed`` samples and while ``on_seat``: there the low-pass's difference is taken out by a
    quintic Hermite interpolant of it (value, slope and curvature), so that the path stays
    smooth through them. (A Whittaker smoother held to the COM there by least squares instead
    left the real squat's COP rocking at 1.5 m/s RMS, against 0.4 m/s.)

    The motion's first and last samples are at rest (a plan starts and ends still): there the
    path keeps its value but arrives with the low-pass's slope and curvature, which are zero at
    rest, not the recording's. A repetition cut from a set ends where its expert already sways
    into the next one (the real squat's fifth: the COM 2.8 cm forward in its last 0.25 s);
    matching that sway's curvature at the end bent the path 3 cm back half-way up the rise, the
    correction after it moved the COM 8 cm behind the recorded one, and the plan, its COP on
    the heel, reached the end 0.6-0.7 s after the expert (+24% and +28% on repetitions 5 and 3;
    now +2% and 0%)."""
    rate = 1.0 / (t[1] - t[0])
    com = sim.whole_body_com(model, q)[:, 0]
    target = _lowpass_at_rest(com, cutoff_hz, rate)
    keep = np.zeros(len(t), bool)
    keep[fixed] = True
    keep |= on_seat
    where = np.flatnonzero(keep)
    gap = target - com
    if len(where) > 1:  # up to the second derivative: a kink in it is a jolt of the COP
        slope = np.gradient(gap, t)
        derivatives = np.stack([gap, slope, np.gradient(slope, t)], axis=1)
        own = np.gradient(target, t)
        derivatives[[0, -1], 1:] = np.stack([own, np.gradient(own, t)], axis=1)[[0, -1]]  # at rest
        derivatives = derivatives[where]
        target -= scipy.interpolate.BPoly.from_derivatives(t[where], derivatives)(t)
    for _ in range(iterations):
        shift = np.clip(target - sim.whole_body_com(model, q)[:, 0], -0.05, 0.05)
        shift[keep] = 0.0
        q = q + _com_step(model, q, shift)
    return q  # possibly past a joint's range: ``balanced`` eases it back (``eased_into_range``)


def balanced(
    model: sim.Model,
    nominal: Nominal,
    fixed_times,
    margin: float,
    *,
    seated=(),
    rate=50.0,
    iterations=6,
    com_hz: float | None = BALANCE_COM_HZ,
):
    """The nominal changed the least that makes the COP its own motion needs stay ``margin``
    inside the foot, with the poses at ``fixed_times`` (the keyframes) kept. Within the
    ``seated`` spans ((begin, end) [s] on the nominal's clock: sitting until seat-off) the seat
    carries the body: the feet's COP is not corrected there and the poses are kept (the COM
    shift is held at zero, weight ``SEATED_PIN``, so the correction after seat-off starts from
    the seated motion).

    First the COM's horizontal path is smoothed (``_com_smoothed``, ``com_hz``; None: not), so
    that the COP moves no faster than a squat or a rise does. Then an inverted-pendulum
    correction: where the COP would leave the band by e(t), the whole-body COM
    is moved by d(t) with d - (y_com / g) d'' = e (least squares; d = d' = 0 at the start and the
    end, and weakly at the fixed times between),
    each pose by the least joint change that moves its COM so (linearised), that change
    low-passed at ``BALANCE_SMOOTHING_HZ``; repeated on the new motion (each repetition's
    change filtered alone). Where the changes take a joint past its range, the motion is bent
    back inside it (``eased_into_range``), not clipped. Returns the new nominal
    (sampled at ``rate`` Hz) and the largest change [rad]."""
    spline, duration = nominal.spline()
    t = np.linspace(0.0, duration, max(int(round(duration * rate)), 2) + 1)
    q0 = spline(t)
    lo, hi = model.heel_x + margin, model.toe_x - margin
    fixed = sorted({0, len(t) - 1, *(int(np.argmin(np.abs(t - f))) for f in fixed_times)})
    h = t[1] - t[0]
    on_seat = np.zeros(len(t), bool)
    for begin, end in seated:
        on_seat |= (t >= begin - 1e-9) & (t <= end + 1e-9)
    raw = _com_smoothed(model, t, q0, fixed, on_seat, com_hz) if com_hz is not None else q0
    q = eased_into_range(model, raw)  # the changes add up unbounded in raw; q is eased from it
    for _ in range(iterations):
        current = Nominal(nominal.name, t, q)
        cop = nominal_cop(model, current, t)
        excess = np.where(cop < lo, lo - cop, np.where(cop > hi, hi - cop, 0.0))
        excess[on_seat] = 0.0  # the seat carries the body there
        if model.has_seat:  # and wherever the thighs press on it (its friction is the plan's to choose)
            excess[reference.seat_reaction(model, q, np.gradient(q, t, axis=0)).limit > 0.0] = 0.0
        if np.abs(excess).max() < 1e-3:
            break
        com = sim.whole_body_com(model, q)
        c = np.maximum(com[:, 1], 0.1) / model.gravity / h**2
        # d - c d'' = e in least squares, with d = d' = 0 at the fixed samples (heavily weighted)
        n = len(t)
        second = np.zeros((n, n))
        idx = np.arange(1, n - 1)
        second[idx, idx - 1], second[idx, idx], second[idx, idx + 1] = 1.0, -2.0, 1.0
        rows = [np.eye(n) - c[:, None] * second]
        rhs = [excess]
        for f in fixed:
            # the start and the end are held; a keyframe between may move a little (a COM
            # shift there costs 30 times a COP excess: well inside its tolerances)
            weight = 1e3 if f in (0, n - 1) else 30.0
            pin = np.zeros((2, n))
            pin[0, f] = weight
            pin[1, max(f - 1, 0)], pin[1, min(f + 1, n - 1)] = -weight, weight
            rows.append(pin)
            rhs.append(np.zeros(2))
        if on_seat.any():  # seated poses stay as they are (the seat, not the feet, carries them)
            rows.append(SEATED_PIN * np.eye(n)[on_seat])
            rhs.append(np.zeros(int(on_seat.sum())))
        shift = np.clip(np.linalg.lstsq(np.vstack(rows), np.concatenate(rhs), rcond=None)[0], -0.05, 0.05)
        shift[on_seat] = 0.0
        # least-norm pose change that moves the whole-body COM by the shift (linearised),
        # low-passed: a correction made sample by sample is rough at the scale of the samples,
        # and the tracked accelerations (the spline's second derivative) amplify that roughness
        # into ankle torques that flip from one control interval to the next. Only this
        # iteration's change is filtered: filtering the sum again each time wore away the COM
        # smoothing's 2-3 Hz part, and the COP swings it had cancelled came back.
        change = _lowpass_at_rest(_com_step(model, q, shift), BALANCE_SMOOTHING_HZ, rate)
        change[on_seat] = 0.0  # the filter spreads the change after seat-off back onto the seat
        raw = raw + change
        q = eased_into_range(model, raw)
    return dataclasses.replace(nominal, time=t, q=q), float(np.abs(q - q0).max())


def _torques_needed(model, q, qd, qdd, kin=None):
    """Muscle joint torques that give accelerations qdd at each of n states [N·m], (n, 4);
    ``kin``: ``reference.kinematics(model, q, qd)`` when the caller has it."""
    kin = reference.kinematics(model, q, qd) if kin is None else kin
    force = model.body_mass[None, :, None] * (np.array([0.0, -model.gravity]) - kin.bias_accel)
    generalised = np.einsum("nbc,nbcj->nj", force, kin.jacobian)
    passive = reference.limit_torque(model, q, qd) + reference.seat_reaction(model, q, qd).generalised
    return np.einsum("nij,nj->ni", reference.mass_matrix(model, q, kin), qdd) - generalised - passive


def _muscle_maps(model, q, qd, a_guess: float = 0.2):
    """Batched muscle torque maps tau ~ tau0 + G a at n states: (tau0 (n, 4), G (n, 4, nm));
    exact for DeGroote-Fregly, the secant over 0..2 a_guess for Hill-Stroeve."""
    n, nm = len(q), model.nmuscle
    top = 1.0 if model.muscle_model == "degroote-fregly" else 2 * a_guess
    geometry = reference.muscle_geometry(model, q)
    lo = reference.muscle_force(model, q, qd, np.zeros((n, nm)), geometry)
    hi = reference.muscle_force(model, q, qd, np.full((n, nm), top), geometry)
    gain = (hi - lo) / top
    arm = geometry[1]
    return np.einsum("nm,nmj->nj", lo, arm), np.einsum("nm,nmj->njm", gain, arm)


STATIC_RATE = 25.0
"""[Hz] Sampling rate of ``static_effort``."""


def static_effort(model, nominal: Nominal, settings: Refine, *, rate: float = STATIC_RATE, balance: bool = True):
    """Effort sum w_i a_i^p dt [s] (``settings``' form) of following ``nominal`` exactly with
    least-effort activations (inverse dynamics and static optimisation at ``rate`` Hz), plus
    penalties: a torque the muscles cannot give (w^2 per N·m^2, as in tracking) and, with
    ``balance``, the COP outside the foot (1e4 per m^2 per sample)."""
    return _static_effort(model, nominal, settings, rate, balance)[0]


def _static_effort(model, nominal: Nominal, settings: Refine, rate, balance, start=None):
    """``static_effort`` and the activations (samples, nmuscle) that give it; ``start``: a guess
    of them (the solution is unique; a close guess saves active-set steps)."""
    spline, duration = nominal.spline()
    t = np.linspace(0.0, duration, max(int(round(duration * rate)), 2) + 1)
    cost, penalty, a = _static_rows(model, spline(t), spline(t, 1), spline(t, 2), settings, balance, start)
    return float(np.sum(cost)) * duration / (len(t) - 1) + float(np.sum(penalty)), a


def _static_terms(model, q, qd, qdd, settings: Refine, balance):
    """What ``static_effort`` needs at n states besides the activations: the weighted muscle map
    g (n, nfree, nmuscle) and torque r (n, nfree), so that the torque penalty is |g a - r|^2,
    and the COP (n,) (None without ``balance``; ``_cop_penalty``)."""
    kin = reference.kinematics(model, q, qd)
    need = _torques_needed(model, q, qd, qdd, kin)
    tau0, gain = _muscle_maps(model, q, qd)
    free = ~model.joint_locked
    w = settings.torque_weight
    cop = _cop(model, q, qd, qdd, kin) if balance else None
    return w * gain[:, free], w * (need - tau0)[:, free], cop


def _cop_penalty(model, settings: Refine, cop):
    """``static_effort``'s penalty of a COP outside the foot less ``cop_margin``, per sample, and
    its derivative by the COP (zeros for ``cop`` None)."""
    if cop is None:
        return 0.0, 0.0
    behind = np.maximum(model.heel_x + settings.cop_margin - cop, 0.0)
    ahead = np.maximum(cop - model.toe_x + settings.cop_margin, 0.0)
    return 1e4 * (behind**2 + ahead**2), 2e4 * (ahead - behind)


def _static_rows(model, q, qd, qdd, settings: Refine, balance, start=None):
    """Per state (n rows of q, qd, qdd): the integrand of ``static_effort`` (torque penalty and
    effort: sum it times the sample spacing), its COP penalty (per sample) and the least-effort
    activations (n, nmuscle); ``start``: a guess of them."""
    g, r, cop = _static_terms(model, q, qd, qdd, settings, balance)
    penalty = np.broadcast_to(_cop_penalty(model, settings, cop)[0], (len(q),))
    weights = effort_weights(model, settings.effort_weights)
    # every sample's least squares |g a - r|^2 + sum w_i a_i^p over 0 <= a <= 1 at once (a cubic
    # p by sequential quadratic models, ``_effort_rows``)
    gram, right = np.matmul(g.transpose(0, 2, 1), g), np.einsum("nji,nj->ni", g, r)
    a = start if start is not None and len(start) == len(q) else None
    cubic = settings.effort_exponent == 3
    if cubic and a is None:
        a = np.zeros((len(q), model.nmuscle))
    for _ in range(CUBIC_ITERATIONS if cubic else 1):
        h, c = _effort_rows(weights, settings.effort_exponent, np.zeros_like(right) if a is None else a)
        hess = gram + h[:, :, None] * np.eye(model.nmuscle)
        lin = right + h * c
        previous = a
        a, done = shared_box_quadratic(hess, lin, np.zeros_like(lin) if a is None else a)
        for i in np.flatnonzero(~done):  # (not seen) a sample the active set did not finish
            root = np.sqrt(h[i])
            a[i] = box_least_squares(np.vstack([g[i], np.diag(root)]), np.concatenate([r[i], root * c[i]]))
        if not cubic or (previous is not None and np.max(np.abs(a - previous)) < 1e-5):
            break
    residual = np.einsum("njm,nm->nj", g, a) - r
    return np.sum(residual**2, 1) + np.sum(weights * a**settings.effort_exponent, 1), penalty, a


SHAPE_SCALE = 0.1
"""[rad] Unit of ``optimise_shape``'s offsets: L-BFGS's first step is one unit long, and a
radian-long first step lands far outside the feet (a COP penalty of 10^7)."""

STATIC_STEP = 1e-6
"""[rad, rad/s, rad/s^2] Forward-difference step of ``_static_gradient``."""


def _static_gradient(model, q, qd, qdd, a, settings: Refine, balance, spacing):
    """Gradient of sum_n (spacing (torque penalty + effort) + COP penalty) at n states with
    respect to each state's q, qd and qdd, (n, 3, 4), at the least-effort activations ``a``
    (n, nmuscle) of those states.

    The activations stay fixed: they minimise the sum at every state over a box that does not
    depend on the state, so the minimum's gradient is the gradient at the minimiser (Danskin's
    theorem; the effort, not depending on the state, drops out). The torque penalty is |e|^2
    with e = g a - r, so its gradient is 2 e . de/dx; the COP penalty's is its derivative by
    the COP times dCOP/dx. In qdd both are exact: r is affine in qdd through the mass matrix
    (dr/dqdd = torque_weight M) and the COP a ratio of affine functions (``_cop_rows_batch``).
    In q and qd the smooth e and COP are differenced (forward, the 8 inputs of every state in
    one batched call), not the penalties: the torque penalty at fixed activations is steep in q
    (torque_weight^2), and a forward difference of it is off by its curvature."""
    n = len(q)
    free = ~model.joint_locked
    base = np.stack([q, qd], 1)  # (n, 2, 4)
    probes = np.repeat(base[None], 8, 0)  # (8, n, 2, 4): probe k moves input k of every state
    probes.reshape(8, n, 8)[np.arange(8), :, np.arange(8)] += STATIC_STEP
    rows = np.concatenate([base[None], probes]).reshape(9 * n, 2, 4)
    g, r, cop = _static_terms(model, rows[:, 0], rows[:, 1], np.tile(qdd, (9, 1)), settings, balance)
    e = (np.einsum("njm,nm->nj", g, np.tile(a, (9, 1))) - r).reshape(9, n, -1)
    gradient = np.zeros((n, 3, 4))
    by_state = 2.0 * spacing * np.einsum("nj,knj->kn", e[0], (e[1:] - e[0]) / STATIC_STEP)
    kin = reference.kinematics(model, q, qd)
    mass = reference.mass_matrix(model, q, kin)[:, free]  # (n, nfree, 4): d need / d qdd
    gradient[:, 2] = -2.0 * spacing * settings.torque_weight * np.einsum("nj,nji->ni", e[0], mass)
    if cop is not None:
        cop = cop.reshape(9, n)
        slope = _cop_penalty(model, settings, cop[0])[1]
        by_state += slope * (cop[1:] - cop[0]) / STATIC_STEP
        g0, g1, _, m1 = _cop_rows_batch(model, q, qd, kin)
        height = g0 + np.einsum("nj,nj->n", g1, qdd)
        gradient[:, 2] += (slope / height)[:, None] * (m1 - cop[0][:, None] * g1)
    gradient[:, :2] = by_state.T.reshape(n, 2, 4)
    return gradient


def optimise_shape(model, nominal: Nominal, fixed_times, settings: Refine, *, balance: bool = True, evaluations=60):
    """A motion with no demonstrated shape (a searched one, or poses only), reshaped for least
    effort: smooth offsets sin^2(pi s) and sin^2(pi s)(2 s - 1) of every free joint in every phase
    (s: time within the phase; zero, with zero slope, at the start, the keyframes and the end),
    chosen by L-BFGS on ``static_effort`` with its gradient (``_shape_objective``), at most
    ``evaluations`` of both. Returns (nominal, effort before, after)."""
    cost, shaped, size = _shape_objective(model, nominal, fixed_times, settings, balance)
    x0 = np.zeros(size)
    before = cost(x0, gradient=False)
    best = scipy.optimize.minimize(cost, x0, jac=True, method="L-BFGS-B", options={"maxfun": evaluations})
    if not best.fun < before:
        return nominal, before, before
    out = shaped(best.x)
    return dataclasses.replace(out, name=f"{nominal.name}, reshaped for least effort"), before, float(best.fun)


def _shape_objective(model, nominal: Nominal, fixed_times, settings: Refine, balance):
    """``optimise_shape``'s problem: (cost, shaped, size). ``cost(x, gradient=True)`` is
    ``static_effort`` of the motion with offsets x (size,) in units of ``SHAPE_SCALE``, and its
    gradient; ``shaped(x)`` that motion as a Nominal.

    The motion is sampled at 50 Hz and clipped to the joint ranges; ``static_effort`` samples its
    clamped cubic spline at ``STATIC_RATE``. That spline is linear in the 50 Hz samples, so its
    angles, velocities and accelerations at the static samples are fixed matrices times them,
    and the gradient is exact up to ``_static_gradient``'s differences: the chain rule through
    those matrices, the clip and the offsets' basis."""
    spline, duration = nominal.spline()
    t = np.linspace(0.0, duration, max(int(round(duration * 50.0)), 2) + 1)
    q0 = spline(t)
    bounds = sorted({0.0, duration, *(min(max(f, 0.0), duration) for f in fixed_times)})
    basis = []
    for a, b in zip(bounds[:-1], bounds[1:]):
        if b - a < 1e-6:
            continue
        s = np.clip((t - a) / (b - a), 0.0, 1.0)
        bump = np.where((t >= a) & (t <= b), np.sin(np.pi * s) ** 2, 0.0)
        basis += [bump, bump * (2 * s - 1)]
    basis = np.array(basis)  # (nbasis, T)
    free = np.flatnonzero(~model.joint_locked)
    at = np.linspace(0.0, duration, max(int(round(duration * STATIC_RATE)), 2) + 1)
    unit = scipy.interpolate.CubicSpline(t, np.eye(len(t)), bc_type="clamped")  # as Nominal.spline
    maps = np.stack([unit(at, k) for k in range(3)])  # (3, n, T): q, qd, qdd from the samples
    spacing = duration / (len(at) - 1)

    def raw(x):
        q = q0.copy()
        q[:, free] += basis.T @ (SHAPE_SCALE * np.asarray(x, float)).reshape(len(basis), len(free))
        return q

    last = [None]  # the previous evaluation's activations: the next one is close to it

    def cost(x, gradient=True):
        unclipped = raw(x)
        states = np.matmul(maps, np.clip(unclipped, model.joint_min, model.joint_max))  # (3, n, 4)
        effort, penalty, last[0] = _static_rows(model, *states, settings, balance, last[0])
        value = float(np.sum(effort)) * spacing + float(np.sum(penalty))
        if not gradient:
            return value
        by_state = _static_gradient(model, *states, last[0], settings, balance, spacing)
        by_sample = np.einsum("knt,nkj->tj", maps, by_state)
        by_sample *= (unclipped >= model.joint_min) & (unclipped <= model.joint_max)
        return value, SHAPE_SCALE * (basis @ by_sample[:, free]).ravel()

    def shaped(x):
        q = np.clip(raw(x), model.joint_min, model.joint_max)
        return Nominal(nominal.name, t, q, shape_known=False, noisy=False)

    return cost, shaped, len(basis) * len(free)


def through_anchors(time, q, anchors) -> np.ndarray:
    """Joint angles q (T, 4) sampled at ``time`` plus the difference to each anchor's pose
    ``(time, q (4,))`` at its time, interpolated linearly in time between the anchors: the motion
    bent to pass through them."""
    time, q = np.asarray(time, float), np.asarray(q, float)
    at = np.array([a[0] for a in anchors])
    delta = np.stack(
        [np.asarray(p, float) - np.array([np.interp(t, time, q[:, j]) for j in range(4)]) for t, p in anchors]
    )
    return q + np.stack([np.interp(time, at, delta[:, j]) for j in range(4)], 1)


def warp_to(time, q, source_times, target_times, name: str = "search, at the expert's timing") -> Nominal:
    """A motion sampled at ``time`` re-timed so that ``source_times`` land on ``target_times``
    (both increasing, starting at 0; piecewise-linear time map)."""
    mapped = np.interp(time, source_times, target_times)
    return Nominal(name, mapped, q)
