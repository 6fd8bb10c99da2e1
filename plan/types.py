"""Typed, validated planning problems and their results (SI units, batch axis first)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from muscleplan.errors import InputError
from muscleplan.plan.refine import Refine
from muscleplan.sim import NJOINT, Model


def _vector(name, value, size, *, allow_none=False):
    if value is None and allow_none:
        return None
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (size,) or not np.all(np.isfinite(arr)):
        raise InputError(f"{name} = {value!r}: expected {size} finite numbers")
    return arr


@dataclasses.dataclass(frozen=True)
class PlanState:
    """A search state: joint angles q [rad] (4,), velocities qd [rad/s] (4,), activations a (nmuscle,)."""

    q: np.ndarray
    qd: np.ndarray
    a: np.ndarray


@dataclasses.dataclass(frozen=True)
class Keyframe:
    """A target pose the plan must pass through, with tolerances.

    Reached when every free joint is within ``angle_tol`` of ``q``, every segment COM within
    ``com_tol`` of ``com`` and, when ``qd`` is given, every joint velocity within
    ``velocity_tol`` of it. ``com`` defaults to the COMs of ``q`` on the planning body.
    """

    q: np.ndarray
    """Joint angles [rad], shape (4,)."""
    qd: np.ndarray | None = None
    """Target joint velocities [rad/s], shape (4,); None leaves velocity free."""
    com: np.ndarray | None = None
    """Target segment COMs [m], shape (nbody, 2); None: computed from q on the model."""
    time: float | None = None
    """Time of the keyframe in the expert motion [s] (informational)."""
    angle_tol: float = math.radians(3.0)
    """[rad]"""
    com_tol: float | None = None
    """[m]; None: each segment's COM may be off by what the angle tolerance implies at this pose,
    at most 3 cm (``plan.com_tolerance``): a pose within ``angle_tol`` at every joint is never
    rejected for its COMs."""
    velocity_tol: float = 0.1
    """[rad/s]"""
    name: str = ""
    seat: str | None = None
    """"on": reached only while the seat carries the body; "off": only once it carries nothing
    (seat-off); None: either. Needs a model with a seat."""

    @classmethod
    def from_target(cls, target, **tolerances) -> Keyframe:
        """A keyframe from a ``retarget.Target`` (q, qd, com, time, name on the planning body)."""
        return cls(q=target.q, qd=target.qd, com=target.com, time=target.time, name=target.name, **tolerances)

    def __post_init__(self):
        object.__setattr__(self, "q", _vector(f"keyframe {self.name!r} q", self.q, NJOINT))
        object.__setattr__(self, "qd", _vector(f"keyframe {self.name!r} qd", self.qd, NJOINT, allow_none=True))
        if self.seat not in (None, "on", "off"):
            raise InputError(f"keyframe {self.name!r}: seat = {self.seat!r}: expected 'on', 'off' or None")
        for field in ("angle_tol", "com_tol", "velocity_tol"):
            value = getattr(self, field)
            if field == "com_tol" and value is None:
                continue
            if not (math.isfinite(value) and value > 0):
                raise InputError(f"keyframe {self.name!r}: {field} = {value}: expected a finite value > 0")


@dataclasses.dataclass(frozen=True)
class ActionSet:
    """Changes of activation per control interval (the paper: -0.02, 0, +0.02 per muscle).

    ``steps`` are the magnitudes; every muscle takes one of {0, ±s for s in steps}. ``sample``
    = None enumerates all (1 + 2 len(steps))^M combinations; an integer draws that many
    distinct combinations per expansion (seeded, deterministic), always including "no change"
    and every single-muscle change.
    """

    steps: tuple[float, ...] = (0.02,)
    sample: int | None = None
    seed: int = 0

    def __post_init__(self):
        if not self.steps or any(not (0 < s <= 1) for s in self.steps):
            raise InputError(f"action steps = {self.steps}: expected magnitudes in (0, 1]")
        if self.sample is not None and self.sample < 1:
            raise InputError(f"action sample = {self.sample}: expected None or >= 1")


@dataclasses.dataclass(frozen=True)
class CostWeights:
    """Weights of the transition cost (method.md section 6): work terms in J, effort in
    J per (activation^2 s), time in J/s."""

    torque: float = 1.0
    segment: float = 1.0
    muscle: float = 1.0
    effort: float = 0.0
    time: float = 0.0

    def __post_init__(self):
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            if not (math.isfinite(value) and value >= 0):
                raise InputError(f"cost weight {field.name} = {value}: expected a finite value >= 0")

    def total(self, torque_work, segment_work, muscle_work, effort, duration):
        """The weighted transition cost g [J]: the one formula the search and the reports use.
        Arguments are the unweighted terms (J, J, J, activation^2 s, s); arrays broadcast."""
        return (
            self.torque * torque_work
            + self.segment * segment_work
            + self.muscle * muscle_work
            + self.effort * effort
            + self.time * duration
        )


@dataclasses.dataclass(frozen=True)
class Budgets:
    max_expansions: int = 20000
    """Nodes expanded over the whole plan."""
    max_seconds: float = 120.0
    """Wall-clock seconds over the whole plan."""
    max_nodes: int = 2_000_000
    """Nodes kept in memory over the whole plan."""

    def __post_init__(self):
        if not (isinstance(self.max_expansions, int) and self.max_expansions >= 1):
            raise InputError(f"max_expansions = {self.max_expansions!r}: expected a whole number >= 1")
        if not (math.isfinite(self.max_seconds) and self.max_seconds > 0):
            raise InputError(f"max_seconds = {self.max_seconds!r}: expected a finite number of seconds > 0")
        if not (isinstance(self.max_nodes, int) and self.max_nodes >= 1):
            raise InputError(f"max_nodes = {self.max_nodes!r}: expected a whole number >= 1")


@dataclasses.dataclass(frozen=True)
class CostPreset:
    """A named objective (``--cost``): the search's transition cost and whether the motion it
    finds is refined to least effort (``plan.refine``)."""

    weights: CostWeights
    refine: bool
    description: str
    effort_exponent: int = 2
    """p of the effort sum w_i a_i^p the refinement minimises (``Refine.effort_exponent``)."""
    effort_weights: str = "equal"
    """w_i: 'equal' or 'volume' (``Refine.effort_weights``)."""

    def refine_settings(self, **changes) -> Refine:
        """The ``Refine`` this preset asks for (``changes``: other fields, e.g. tempo)."""
        return Refine(
            enabled=self.refine, effort_exponent=self.effort_exponent, effort_weights=self.effort_weights, **changes
        )


COST_PRESETS: dict[str, CostPreset] = {
    # Moco's minimum effort sum a^2 dt, met by refinement. The search keeps the paper's work
    # terms as its guide: with the effort term in g at 1, 100 or 1000 J per a^2 s (work terms
    # at 1, 0.5 or 0.1) weighted A* ran out of its budget on the demo squat that it plans with
    # the work terms alone (measured, issue 13's closing note).
    "effort": CostPreset(
        CostWeights(torque=1.0, segment=1.0, muscle=1.0),
        True,
        "least muscle effort (sum of activation^2 over time, as OpenSim Moco): the expert's motion, "
        "or the searched one, followed with minimum-effort activations",
    ),
    # The same with the effort's other classic forms: cubic (Crowninshield & Brand 1981) and
    # volume-weighted, both also offered by Moco's MocoControlGoal (exponent, weights).
    "effort-cubic": CostPreset(
        CostWeights(torque=1.0, segment=1.0, muscle=1.0),
        True,
        "as 'effort' with the sum of activation^3 (Crowninshield & Brand's endurance criterion: the load "
        "spread over more muscles)",
        effort_exponent=3,
    ),
    "effort-volume": CostPreset(
        CostWeights(torque=1.0, segment=1.0, muscle=1.0),
        True,
        "as 'effort' with each muscle's activation^2 weighted by its volume (F_max x l_opt, over the mean): "
        "a muscle lumped from several heads costs what its heads would",
        effort_weights="volume",
    ),
    # The seed paper's cost: joint-torque, segment and muscle work [J] (method.md section 6),
    # and its method alone: the searched schedule as it is.
    "paper": CostPreset(
        CostWeights(torque=1.0, segment=1.0, muscle=1.0), False, "the seed paper's work cost, the search alone"
    ),
}
"""Named objectives (``--cost``); "effort" is the default."""


@dataclasses.dataclass(frozen=True)
class Reference:
    """The expert's motion on the planning body (retargeted: through the start and the
    keyframes as adapted to it): time in the recording [s] (T,), joint angles [rad] (T, 4).
    ``time[0]`` is the start's time; keyframe times are on the same clock."""

    time: np.ndarray
    q: np.ndarray
    smoothing_hz: float | None = None
    """The low-pass cutoff [Hz] the refinement follows this motion at, for its recording's noise
    (``pipeline.VIDEO_SMOOTHING_HZ`` for a video); None: ``Refine.smoothing_hz``."""

    def __post_init__(self):
        t = np.asarray(self.time, dtype=np.float64)
        q = np.asarray(self.q, dtype=np.float64)
        if t.ndim != 1 or len(t) < 2 or q.shape != (len(t), NJOINT):
            raise InputError(f"reference: time {t.shape} and q {q.shape}: expected (T,) and (T, 4), T >= 2")
        if self.smoothing_hz is not None and not (math.isfinite(self.smoothing_hz) and self.smoothing_hz > 0):
            raise InputError(f"reference: smoothing {self.smoothing_hz!r} Hz: expected a positive number")
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(q)) and np.all(np.diff(t) > 0)):
            raise InputError("reference: time must increase and every value must be finite")
        object.__setattr__(self, "time", t)
        object.__setattr__(self, "q", q)


@dataclasses.dataclass(frozen=True)
class Problem:
    """The task: which body moves from where, through which keyframes, at what cost.

    How the search goes about it (actions, heuristic, budgets, device) is a separate ``Search``;
    ``plan.SEARCH_PRESETS`` holds the named settings that work. ``start`` must be given
    (``plan.standing_start`` helps)."""

    model: Model
    start: PlanState
    keyframes: tuple[Keyframe, ...]
    weights: CostWeights = CostWeights()
    dt: float = 1e-3
    """Simulation step [s]."""
    control_steps: int = 20
    """Simulation steps per action (one control interval)."""
    balance: bool = True
    """Prune candidates whose COP leaves the foot (off only to compare with welded-foot models)."""
    reference: Reference | None = None
    """The expert's motion on this body, for imitation and timing (refinement tracks it)."""

    def __post_init__(self):
        nm = self.model.nmuscle
        for name, value, size in (
            ("start.q", self.start.q, NJOINT),
            ("start.qd", self.start.qd, NJOINT),
            ("start.a", self.start.a, nm),
        ):
            _vector(name, value, size)
        if np.any(self.start.a < 0) or np.any(self.start.a > 1):
            raise InputError(f"start.a = {self.start.a.tolist()}: activations must lie in [0, 1]")
        if np.any(self.start.q < self.model.joint_min) or np.any(self.start.q > self.model.joint_max):
            raise InputError(
                f"start.q = {np.degrees(self.start.q).round(2).tolist()} deg: outside the model's joint ranges"
            )
        if not self.keyframes:
            raise InputError("problem: at least one keyframe is needed")
        for kf in self.keyframes:
            if np.any(kf.q < self.model.joint_min) or np.any(kf.q > self.model.joint_max):
                raise InputError(
                    f"keyframe {kf.name!r} q = {np.degrees(kf.q).round(2).tolist()} deg: "
                    "outside the model's joint ranges"
                )
            if kf.seat is not None and not self.model.has_seat:
                raise InputError(f"keyframe {kf.name!r}: seat = {kf.seat!r} but model {self.model.name!r} has no seat")
            if kf.com is not None and np.shape(kf.com) != (self.model.nbody, 2):
                raise InputError(
                    f"keyframe {kf.name!r} com has shape {np.shape(kf.com)}, expected ({self.model.nbody}, 2)"
                )
        if not (math.isfinite(self.dt) and 1e-5 <= self.dt <= 0.01):
            raise InputError(f"dt = {self.dt}: expected 1e-5 <= dt <= 0.01 s")
        if self.control_steps < 1:
            raise InputError(f"control_steps = {self.control_steps}: expected >= 1")


@dataclasses.dataclass(frozen=True)
class Search:
    """How the planner searches (solver settings), apart from the task (``Problem``)."""

    actions: ActionSet = ActionSet()
    heuristic: str = "paper"
    """'paper' (gravity/inertia estimate with a braking term) or 'energy' (admissible bound)."""
    heuristic_weight: float = 1.0
    """w in f = g + w h (weighted A* when > 1)."""
    batch: int = 1
    """Open nodes expanded per simulator call."""
    bounded: bool = False
    """Keep weighted A*'s bound whatever ``batch`` is (``plan.astar``: cheaper paths reopen
    expanded states, a goal is returned only as the first node of a batch): with an admissible
    heuristic ('energy') and every child kept, the cost is within ``heuristic_weight`` x the
    search's optimum. Off by default: the default preset's pruning (``children_per_expansion``)
    gives no bound anyway, and reopening costs expansions."""
    children_per_expansion: int | None = 64
    """Keep only this many successors of each expanded node, those of lowest f (None: all).
    Simulating all candidates but queueing the best few keeps the open list small; it trades
    A*'s completeness for speed."""
    budgets: Budgets = Budgets()
    device: str = "cpu"
    via_spacing: float | None = 0.44
    """[beyond] Split each keyframe transition into internal via-goals on the joint-space line
    every ``via_spacing`` rad of the largest joint change (None: one search per keyframe).
    Short greedy searches rarely get trapped; via-goals use ``via_tolerance`` and leave velocity
    free, only the keyframe itself must be met to its own tolerances."""
    via_tolerance: tuple[float, float] = (0.105, 0.06)
    """Via-goal tolerances: joint angle [rad] (6 deg) and segment COM [m]."""
    via_balance_margin: float = 0.02
    """Via-goals are moved (least change) to have the whole-body COM this far inside the foot [m]."""
    attempts: int = 3
    """Replans from the start with another action seed and heuristic weight when an attempt
    spends its share of the budget (1: a single search)."""
    key_resolution: tuple[float, float, float] = (math.radians(0.25), 0.02, 0.01)
    """Duplicate-detection grid for (q [rad], qd [rad/s], a [-])."""
    refine: Refine = Refine()
    """After the search: the motion tracked with minimum-effort activations (``plan.refine``)."""

    def __post_init__(self):
        if self.heuristic not in ("paper", "energy"):
            raise InputError(f"heuristic = {self.heuristic!r}: expected 'paper' or 'energy'")
        if not (self.heuristic_weight >= 1 and math.isfinite(self.heuristic_weight)):
            raise InputError(f"heuristic_weight = {self.heuristic_weight}: expected a finite value >= 1")
        if self.children_per_expansion is not None and self.children_per_expansion < 1:
            raise InputError(f"children_per_expansion = {self.children_per_expansion}: expected None or >= 1")
        if self.attempts < 1:
            raise InputError(f"attempts = {self.attempts}: expected >= 1")
        if self.batch < 1:
            raise InputError(f"batch = {self.batch}: expected >= 1")


@dataclasses.dataclass(frozen=True)
class KeyframeResult:
    name: str
    reached: bool
    time: float
    """Plan time at which the keyframe was reached, or at the closest state [s]."""
    angle_error: np.ndarray
    """|q - q_target| per joint [rad], shape (4,)."""
    com_error: np.ndarray
    """|com - com_target| per segment [m], shape (nbody,)."""
    velocity_error: np.ndarray | None
    """|qd - qd_target| per joint [rad/s], shape (4,), or None if velocity was free."""


@dataclasses.dataclass(frozen=True)
class Plan:
    """A planned motion at simulation-step resolution (row 0 is the start)."""

    time: np.ndarray
    """[s], shape (T,)."""
    q: np.ndarray
    """[rad], shape (T, 4)."""
    qd: np.ndarray
    """[rad/s], shape (T, 4)."""
    activation: np.ndarray
    """[-], shape (T, nmuscle)."""
    muscle_force: np.ndarray
    """[N], shape (T, nmuscle)."""
    joint_torque: np.ndarray
    """Muscle joint torques [N·m], shape (T, 4)."""
    grf: np.ndarray
    """Ground reaction force [N], shape (T, 2)."""
    cop: np.ndarray
    """Centre of pressure x relative to the ankle [m], shape (T,)."""
    segment_com: np.ndarray
    """[m], shape (T, nbody, 2)."""
    keyframes: tuple[KeyframeResult, ...]
    cost: float
    """Total transition cost g of the plan [J] (weighted as in the problem)."""
    cost_terms: dict
    """Unweighted totals: torque_work, segment_work, muscle_work [J], effort [s], time [s]."""
    feasible: bool
    """Every keyframe reached, activations in [0, 1], COP inside the foot, joints in range."""
    complete: bool
    """Every keyframe reached (False: budget ran out or a keyframe is unreachable)."""
    diagnosis: str
    """What limited the plan, in words a person can act on ('' when complete)."""
    stats: dict
    """Search statistics: expansions, successors simulated, wall seconds, device, heuristic."""
    muscle_names: tuple[str, ...]
    body_names: tuple[str, ...]
    seat_force: np.ndarray | None = None
    """Force of the seat on the body [N], shape (T, 2); None for a model without a seat. Seat-off
    is where its vertical part reaches zero."""
    excitation: np.ndarray | None = None
    """[-], shape (T, nmuscle): the controls where the model has activation dynamics
    (``Model.activation_dynamics``): row i is the excitation over step i -> i + 1 (the last row
    repeats the one before it); the activations follow them with the model's time constants.
    None where the activations are the controls."""
