"""The muscle-level A* planner (method.md section 6) on top of ``sim``'s batched rollout.

For each keyframe in turn: A* from the current state, each expansion simulating every
candidate change of activations of the expanded nodes in one batched call, pruning
candidates that lose balance, leave a joint range or go non-finite. The reached state is the
start of the next keyframe's search. The plan is then re-simulated step by step to report
every quantity at 1 ms resolution.
"""

from __future__ import annotations

import dataclasses
import itertools
import math

import numpy as np
from muscleplan import sim
from muscleplan.errors import InfeasibleError
from muscleplan.plan import heuristics, lockstep, refine, scoring
from muscleplan.plan.astar import astar
from muscleplan.plan.types import KeyframeResult, Plan, PlanState, Problem, Search
from muscleplan.sim import reference

_MAX_ENUMERATED = 200_000
BALANCE_TOLERANCE = 1e-3
"""[m] The search keeps the centre of pressure at least this far inside the foot (1 mm: far
below anything physical, far above float32 rounding of the COP)."""


def standing_start(model: sim.Model, q=None, settings: refine.Refine | None = None) -> PlanState:
    """At rest in pose q (default upright) with the minimum-effort activations that hold it
    (``plan.minimum_effort_hold``: static optimisation under the model's own curves; the effort
    in the form of ``settings``, default sum a^2)."""
    q = np.zeros(4) if q is None else np.asarray(q, dtype=np.float64)
    act = refine.minimum_effort_hold(model, q, settings)
    # what those activations leave of the torque that holds the pose
    zero = sim.evaluate(model, q[None], np.zeros((1, 4)), act[None])
    residual = np.where(model.joint_locked, 0.0, (zero.joint_torque - sim.gravity_torque(model, q[None]))[0])
    if np.abs(residual).max() > 1.0:
        raise InfeasibleError(
            f"pose {np.degrees(q).round(1).tolist()} deg cannot be held at rest by "
            f"{model.name!r}'s muscles (torque short by {np.abs(residual).max():.1f} N m)"
        )
    return PlanState(q.copy(), np.zeros(4), act)


def action_matrix(nmuscle: int, steps, sample: int | None, rng) -> np.ndarray:
    """Candidate activation changes, (ncandidates, nmuscle), always with 'no change' and every
    single-muscle change among them: all combinations (row 0 'no change'), or with ``sample`` that
    many distinct rows, sorted (``np.unique``), the rest drawn from ``rng``."""
    levels = np.concatenate([[0.0], *[[-s, s] for s in steps]])
    total = len(levels) ** nmuscle
    if sample is None or sample >= total:
        if total > _MAX_ENUMERATED:
            raise ValueError(
                f"{total} action combinations for {nmuscle} muscles: too many to enumerate; set ActionSet(sample=...)"
            )
        return np.array(list(itertools.product(levels, repeat=nmuscle)))
    singles = [np.zeros(nmuscle)]
    for i, s in itertools.product(range(nmuscle), levels[1:]):
        row = np.zeros(nmuscle)
        row[i] = s
        singles.append(row)
    rows = np.array(singles)
    extra = max(sample - len(rows), 0)
    drawn = levels[rng.integers(0, len(levels), size=(extra, nmuscle))]
    return np.unique(np.vstack([rows, drawn]), axis=0)[: max(sample, len(rows))]


COM_TOL_MAX = 0.03
"""[m] Largest derived COM tolerance (``com_tolerance``)."""


def com_tolerance(model: sim.Model, q, angle_tol: float) -> np.ndarray:
    """Per-segment COM tolerance [m], (nbody,), consistent with an angle tolerance at pose q: the
    most a segment's COM moves when every free joint at or below it is off by ``angle_tol``
    (the sum of its distances from those joints times the angle), capped at ``COM_TOL_MAX``."""
    kin = sim.kinematics(model, np.asarray(q, float)[None])
    joints, bodies = kin.joint_pos[0], kin.body_pos[0]
    free = ~model.joint_locked
    tol = np.zeros(model.nbody)
    for b in range(model.nbody):
        below = [k for k in range(model.body_link[b] + 1) if free[k]]
        tol[b] = angle_tol * sum(np.linalg.norm(bodies[b] - joints[k]) for k in below)
    return np.minimum(np.maximum(tol, 1e-4), COM_TOL_MAX)


def _resolve(problem: Problem) -> list[heuristics.Goal]:
    model = problem.model
    goals = []
    for kf in problem.keyframes:
        q = kf.q.copy()
        q[model.joint_locked] = problem.start.q[model.joint_locked]
        com = sim.kinematics(model, q[None]).body_pos[0] if kf.com is None else np.asarray(kf.com, float)
        qd = kf.qd
        energy, trans = heuristics.mechanical_energy(model, q[None], (np.zeros(4) if qd is None else qd)[None])
        goals.append(
            heuristics.Goal(
                q,
                qd,
                com,
                kf.angle_tol,
                com_tolerance(model, q, kf.angle_tol) if kf.com_tol is None else np.full(model.nbody, kf.com_tol),
                kf.velocity_tol,
                np.abs(sim.gravity_torque(model, q))[0],
                float(energy[0]),
                float(trans[0]),
                kf.seat,
            )
        )
    return goals


def _via_goals(problem: Problem, origin: np.ndarray, goal: heuristics.Goal, search) -> list[heuristics.Goal]:
    """Intermediate goals on the joint-space line from ``origin`` to ``goal`` (not including it)."""
    settings = search.settings
    if settings.via_spacing is None:
        return []
    model = problem.model
    count = int(np.ceil(np.abs(goal.q - origin).max() / settings.via_spacing))
    vias = []
    margin = settings.via_balance_margin
    for k in range(1, count):
        q = origin + (goal.q - origin) * k / count
        if problem.balance:
            # a via-goal on the straight line may put the COM behind the heel on this body:
            # move it the least that brings the COM back over the foot
            try:
                q = sim.rebalance_pose(model, q, ~model.joint_locked, model.heel_x + margin, model.toe_x - margin)
            except ValueError:
                # No pose within the joint ranges has the COM over the foot here. Keep the
                # straight-line via-goal (the search may still pass near it) and report it.
                search.via_off_balance += 1
        energy, trans = heuristics.mechanical_energy(model, q[None], np.zeros((1, 4)))
        # zero target velocity keeps the braking term (no runaway speed into a via-goal) while an
        # infinite velocity tolerance lets the plan pass through it at any speed
        vias.append(
            heuristics.Goal(
                q,
                np.zeros(4),
                sim.kinematics(model, q[None]).body_pos[0],
                settings.via_tolerance[0],
                np.full(model.nbody, settings.via_tolerance[1]),
                math.inf,
                np.abs(sim.gravity_torque(model, q))[0],
                float(energy[0]),
                float(trans[0]),
            )
        )
    return vias


def _errors(model, goal: heuristics.Goal, q, qd, kin=None):
    """Per-joint angle error [rad], per-segment COM error [m], per-joint velocity error
    (``kin``: ``sim.kinematics(model, q)`` when the caller has it)."""
    angle = np.abs(q - goal.q)
    angle[:, model.joint_locked] = 0.0
    kin = sim.kinematics(model, q) if kin is None else kin
    com = np.linalg.norm(kin.body_pos - goal.com[None], axis=-1)
    vel = None if goal.qd is None else np.abs(qd - goal.qd)
    return angle, com, vel


class _Search:
    """State for one plan: simulator, counters and the pruning statistics for the diagnosis."""

    def __init__(self, problem: Problem, settings: Search):
        self.model = problem.model
        self.problem = problem
        # the model decides whether the controls are excitations (activation dynamics) or activations
        options = dict(device=settings.device, dt=problem.dt, activation_dynamics=problem.model.activation_dynamics)
        shared = lockstep.current()  # in plan_many: launches shared with the other plans
        self.simulator = (
            sim.Simulator(problem.model, **options) if shared is None else shared.client(problem.model, **options)
        )
        self.successors_simulated = 0
        self._scorer = None  # plan.scoring.Scorer, made on first use
        self.reset(settings)

    def reset(self, settings: Search):
        """Start an attempt: its settings, a fresh action stream and pruning counts."""
        self.settings = settings
        self.pruned = {"balance": 0, "joint_limit": 0, "non_finite": 0}
        self.via_off_balance = 0
        self.rng = np.random.default_rng(settings.actions.seed)
        actions = settings.actions
        self.fixed_actions = None
        if actions.sample is None:
            self.fixed_actions = action_matrix(self.model.nmuscle, actions.steps, None, self.rng)
        res = settings.key_resolution
        self.key_scale = np.concatenate(
            [np.full(4, 1 / res[0]), np.full(4, 1 / res[1]), np.full(self.model.nmuscle, 1 / res[2])]
        )

    def key(self, state: PlanState) -> bytes:
        """Duplicate-detection key: the state rounded to ``Search.key_resolution``."""
        return self.keys(state.q[None], state.qd[None], state.a[None])[0]

    def keys(self, q, qd, a) -> list[bytes]:
        """``key`` of n states at once (arrays of shape (n, 4), (n, 4), (n, nmuscle))."""
        values = np.concatenate([q, qd, a], axis=1) * self.key_scale
        grid = np.rint(values).astype(np.int64)
        return [row.tobytes() for row in grid]

    def heuristic(self, goal, q, qd, kin=None):
        p = self.problem
        if self.settings.heuristic == "energy":
            slack = heuristics.energy_slack(self.model, goal.com_tol, goal.velocity_tol, goal.q)
            return heuristics.energy_bound(self.model, p.weights, goal, q, qd, slack=slack, kin=kin)
        return heuristics.paper_estimate(self.model, p.weights, goal, q, qd, kin=kin)

    def goal_met(self, goal, q, qd, kin=None) -> np.ndarray:
        """Per state (q, qd of shape (n, 4)): inside every tolerance of ``goal`` (and on or off
        the seat as it asks), (n,) bool."""
        angle, com, vel = _errors(self.model, goal, q, qd, kin)
        ok = (angle.max(1) <= goal.angle_tol) & np.all(com <= goal.com_tol, axis=1)
        if vel is not None:
            ok &= vel.max(1) <= goal.velocity_tol
        if goal.seat is not None and ok.any():  # seat-off (or still seated) is part of the state
            on = reference.seat_reaction(self.model, q, qd).total[:, 1] > 0.0
            ok &= on == (goal.seat == "on")
        return ok

    def is_goal(self, goal, state: PlanState) -> bool:
        return bool(self.goal_met(goal, state.q[None], state.qd[None])[0])

    def successors(self, goal, nodes):
        p, model, settings = self.problem, self.model, self.settings
        actions = self.fixed_actions
        if actions is None:
            actions = action_matrix(model.nmuscle, settings.actions.steps, settings.actions.sample, self.rng)
        na = len(actions)
        q = np.repeat(np.stack([n.state.q for n in nodes]), na, 0)
        qd = np.repeat(np.stack([n.state.qd for n in nodes]), na, 0)
        a = np.repeat(np.stack([n.state.a for n in nodes]), na, 0)
        control = np.clip(a + np.tile(actions, (len(nodes), 1)), 0.0, 1.0)
        if self.simulator.activation_dynamics:
            # an action changes the activation by the interval's end, as without dynamics: the
            # excitation that gets it there (a falling one often cannot in 20 ms: it is then 0)
            floor = refine.activation_floor(model)
            control = refine.excitation_for(model, a, np.maximum(control, floor), p.control_steps, p.dt)
        out = self.simulator.rollout(q, qd, a, control, p.control_steps)
        self.successors_simulated += len(control)
        flags = out.flags
        if p.balance:
            # float32 rounding: a COP within BALANCE_TOLERANCE of the heel or toe counts as outside,
            # so that the float64 evaluation of the plan (the report) agrees that it stayed inside
            flags = np.where(out.cop_margin < BALANCE_TOLERANCE, flags | sim.FLAG_BALANCE, flags)
        else:
            flags = flags & ~sim.FLAG_BALANCE
        self.pruned["balance"] += int(np.count_nonzero(flags & sim.FLAG_BALANCE)) if p.balance else 0
        self.pruned["joint_limit"] += int(np.count_nonzero(out.flags & sim.FLAG_JOINT_LIMIT))
        self.pruned["non_finite"] += int(np.count_nonzero(out.flags & sim.FLAG_NONFINITE))
        cost = p.weights.total(out.torque_work, out.segment_work, out.muscle_work, out.effort, p.control_steps * p.dt)
        ok = np.flatnonzero(flags == 0)
        h = np.full(len(control), np.inf)
        met = np.zeros(len(control), bool)
        if ok.size and settings.heuristic == "paper":  # both in one Warp kernel (plan.scoring)
            if self._scorer is None:
                self._scorer = scoring.Scorer(model, self.simulator.device)
            h[ok], met[ok] = self._scorer(goal, p.weights, out.q[ok], out.qd[ok])
            if goal.seat is not None and met.any():  # seat-off (or still seated) is part of the state
                rows = np.flatnonzero(met)
                met[rows] = self.goal_met(goal, out.q[rows], out.qd[rows])
        elif ok.size:  # the heuristic and the goal test of every surviving child, one kinematics pass
            kin = sim.kinematics(model, out.q[ok])
            h[ok] = self.heuristic(goal, out.q[ok], out.qd[ok], kin)
            met[ok] = self.goal_met(goal, out.q[ok], out.qd[ok], kin)
        f = cost + settings.heuristic_weight * h
        keep = settings.children_per_expansion
        chosen = []
        for i in range(len(nodes)):
            rows = np.arange(i * na, (i + 1) * na)
            rows = rows[flags[rows] == 0]
            if keep is not None and rows.size > keep:
                # lowest f first; stable tie-break on the candidate index (deterministic)
                rows = rows[np.lexsort((rows, f[rows]))[:keep]]
            chosen.append(rows)
        every = np.concatenate(chosen) if chosen else np.zeros(0, int)
        keys = iter(self.keys(out.q[every], out.qd[every], out.activation[every]))
        costs, hs, goals = cost[every].tolist(), h[every].tolist(), met[every].tolist()
        children, at = [], 0
        for rows in chosen:
            kids = []
            for r in rows:
                state = PlanState(out.q[r], out.qd[r], out.activation[r])
                kids.append((state, costs[at], control[r], hs[at], goals[at], next(keys)))
                at += 1
            children.append(kids)
        return children


_ATTEMPTS = ((1.0, 1.0), (1.4, 1.0), (1.4, 0.7), (0.7, 1.35), (2.0, 1.0))
"""Per attempt: (heuristic weight factor, via-goal spacing factor); seeds differ too."""


def plan(problem: Problem, search: Search | str = "default", *, progress=None) -> Plan:
    """Plan through ``problem.keyframes`` in order with the search settings ``search`` (a
    ``Search`` or the name of one of ``SEARCH_PRESETS``). Never raises for budgets or unreachable
    keyframes: returns the best partial plan with a diagnosis instead. Deterministic.

    Greedy (weighted) search can get trapped; when an attempt spends its share of the budget
    without completing, the next attempt plans with another action seed, heuristic weight and
    via-goal spacing (``_ATTEMPTS``), up to ``search.attempts``: the second, fourth, ... go on from
    the keyframes that the best attempt so far reached, kept as it reached them
    (``stats["resumed_after"]`` names the last), the others replan from the start. The
    budget clock starts once the simulator is built (its kernels compiled), and the first
    attempt always runs, however small the budget.
    """
    if isinstance(search, str):
        from muscleplan.plan.presets import search_preset

        settings = search_preset(search)
    else:
        settings = search
    state = _Search(problem, settings)
    start = problem.start
    # compile the kernels (first use on this machine) before the budget clock starts
    state.simulator.rollout(start.q[None], start.qd[None], start.a[None], start.a[None], 1)
    warm = dict(state.simulator.profile)
    t0 = lockstep.now()
    tried: list = []
    # nothing to follow when the start already meets every keyframe: the search returns at once
    moving = not all(state.is_goal(goal, start) for goal in _resolve(problem))
    if settings.refine.enabled and settings.refine.tempo == "expert" and moving:
        followed = _refine(problem, state, None, tried)
        if followed is not None:
            followed.stats["seconds"] = lockstep.now() - t0
            followed.stats["profile"] = _profile(state, followed.stats["seconds"], warm)
            followed.stats["budgets"] = {
                "max_expansions": settings.budgets.max_expansions,
                "max_seconds": settings.budgets.max_seconds,
            }
            return followed
    best, best_trail, total = None, None, 0
    budgets = settings.budgets
    for attempt in range(settings.attempts):
        left = settings.attempts - attempt
        spent = lockstep.now() - t0
        share = _Share(
            max(1, (budgets.max_expansions - total) // left), (budgets.max_seconds - spent) / left, budgets.max_nodes
        )
        if share.max_seconds <= 0 and best is not None:
            break
        weight_factor, spacing_factor = _ATTEMPTS[attempt % len(_ATTEMPTS)]
        variant = dataclasses.replace(
            settings,
            heuristic_weight=max(1.0, settings.heuristic_weight * weight_factor),
            via_spacing=None if settings.via_spacing is None else settings.via_spacing * spacing_factor,
            actions=dataclasses.replace(settings.actions, seed=settings.actions.seed + attempt),
        )
        state.reset(variant)
        # every other attempt goes on from the keyframes the best attempt so far reached, the
        # others replan from the start (an arrival can leave the next leg out of reach)
        resume = best_trail if attempt % 2 == 1 and best_trail is not None and best_trail.reached_at else None
        result, trail = _plan_once(problem, state, share, progress, t0, resume)
        total += result.stats["expansions"]
        result.stats.update(
            attempts=attempt + 1,
            expansions_all_attempts=total,
            resumed_after=None if resume is None else problem.keyframes[len(resume.reached_at) - 1].name,
        )
        if best is None or _progress(result) > _progress(best):
            best, best_trail = result, trail
        if result.complete:
            break
    searched_effort, searched_duration = best.cost_terms["effort"], float(best.time[-1])
    if settings.refine.enabled:
        best = _refine(problem, state, best, tried) or _relax_end(problem, state, best, tried) or best
    if settings.refine.enabled:
        best.stats.setdefault("refinement", dict(nominal=None, tried=tried))
        best.stats["refinement"]["searched"] = dict(effort=searched_effort, duration_s=searched_duration)
    best.stats["seconds"] = lockstep.now() - t0
    best.stats["profile"] = _profile(state, best.stats["seconds"], warm)
    best.stats["successors"] = state.successors_simulated
    best.stats["expansions_all_attempts"] = total
    best.stats["budgets"] = {"max_expansions": budgets.max_expansions, "max_seconds": budgets.max_seconds}
    return best


def plan_many(problems, search: Search | str | list = "default", *, stats: dict | None = None) -> list[Plan]:
    """``plan(problem, search)`` for every problem, in lockstep (``plan.lockstep``): the plans'
    simulator calls are merged into shared launches of ``sim.SharedSimulator``, so that N plans
    cost about one plan's launches (what a GPU needs; on the CPU the host work, which is most of
    a plan's time there, stays as it is). The problems may differ in user, strength, keyframes
    and preset; those of the same muscle and body counts and kernel variant share launches.

    ``search``: one setting (a ``Search`` or a preset name) for all, or one per problem. Each
    plan is bit for bit the plan ``plan`` makes of its problem alone on the same device, unless
    a seconds budget stopped it (its clock then counts only its own time: ``lockstep.now``);
    its ``stats["seconds"]`` is that own time. ``stats`` (optional dict) gets the number of
    shared launches and candidates. An error of one plan is raised after all have finished.
    """
    problems = list(problems)
    settings = list(search) if isinstance(search, list | tuple) else [search] * len(problems)
    if len(settings) != len(problems):
        raise ValueError(f"plan_many: {len(settings)} search settings for {len(problems)} problems")
    results = lockstep.run([lambda p=p, s=s: plan(p, s) for p, s in zip(problems, settings)], stats=stats)
    for result in results:
        if isinstance(result, BaseException):
            raise result
    return results


def _profile(search: _Search, seconds: float, before: dict) -> dict:
    """Where the plan's ``seconds`` went: the simulator's ``profile`` since ``before`` (copies to
    and from the device, simulation), and the rest, host work (search bookkeeping, heuristics,
    goal tests, refinement's inverse dynamics and static optimisation)."""
    now = search.simulator.profile
    out = {k: now[k] - before[k] for k in sim.PROFILE_FIELDS}
    out["host_s"] = seconds - out["to_device_s"] - out["simulate_s"] - out["to_host_s"]
    return out


def _relax_end(problem: Problem, search: _Search, searched: Plan, tried: list) -> Plan | None:
    """When no motion could be followed: the searched plan as it is, then held at its last pose
    by minimum-effort tracking until its activations are back at the hold (nobody ends a squat
    co-contracting). None if the plan is incomplete or the hold cannot be reached."""
    if not searched.complete or len(searched.time) < 2:
        return None
    steps, settings = problem.control_steps, search.settings.refine
    goals = _resolve(problem)
    schedule = searched.activation[1::steps]
    end = PlanState(searched.q[-1], searched.qd[-1], searched.activation[-1])
    rest = dataclasses.replace(problem, start=end, keyframes=problem.keyframes[-1:])
    # held a degree inside the joint ranges (the keyframe's tolerance allows it): a plan that ends
    # on the edge of a range (the knee straight) would leave it on the first correction
    model, inner = problem.model, math.radians(1.0)
    pose = np.clip(searched.q[-1], model.joint_min + inner, model.joint_max - inner)
    pose = np.where(model.joint_locked, searched.q[-1], pose)
    still = refine.Nominal("the last pose, held", np.array([0.0, 1.0]), np.repeat(pose[None], 2, 0), noisy=False)
    tracked = refine.track(
        rest,
        search.simulator,
        goals[-1:],
        still,
        settings,
        is_goal=lambda g, q, qd: search.is_goal(g, PlanState(q, qd, None)),
        balance_tol=BALANCE_TOLERANCE,
    )
    entry = dict(nominal="search, then relaxed at its last pose", ok=tracked.ok, reason=tracked.reason)
    tried.append(entry)
    if not tracked.ok:
        return None
    reached = [int(round(k.time / (steps * problem.dt))) for k in searched.keyframes[:-1]]
    reached.append(len(schedule) + tracked.reached_at[-1])
    full = np.vstack([schedule, tracked.schedule])
    result = _assemble(problem, search, goals, full, reached, "found", searched.stats["expansions"], 0.0)
    if not result.feasible:
        entry.update(ok=False, reason="the replayed plan is infeasible")
        return None
    margin = result.stats["min_cop_margin"]
    result.stats.clear()
    result.stats.update(searched.stats, search_status=searched.stats["status"], status="found", min_cop_margin=margin)
    result.stats["refinement"] = dict(nominal=entry["nominal"], tried=tried)
    return result


PACE_SPEED = math.radians(90.0)
"""[rad/s] With no expert timing, each phase between keyframes lasts as long as a minimum-jerk
move needs for its fastest joint to peak at this speed (a controlled squat or sit-to-stand peaks
at 90-150 deg/s at the knee), ..."""
PACE_MIN_SECONDS = 0.6
"""[s] ... and at least this long."""


def paced_times(model, poses) -> list[float]:
    """Keyframe times [s] from the start for poses (n + 1, 4), start first, at the natural pace
    (``PACE_SPEED``, ``PACE_MIN_SECONDS``): a minimum-jerk move of amplitude A over T peaks at
    1.875 A / T."""
    poses = np.asarray(poses, float)[:, ~model.joint_locked]
    steps = np.abs(np.diff(poses, axis=0)).max(axis=1) if poses.shape[1] else np.zeros(len(poses) - 1)
    return np.cumsum(np.maximum(1.875 * steps / PACE_SPEED, PACE_MIN_SECONDS)).tolist()


def _minimum_jerk(name, start_q, poses, times) -> refine.Nominal:
    """The poses (n, 4) joined from ``start_q`` by minimum-jerk moves, reached at ``times``, at
    rest at each, sampled at 100 Hz."""
    knots = np.array([0.0, *times])
    poses = np.vstack([np.asarray(start_q, float)[None], poses])
    t = np.linspace(0.0, knots[-1], max(int(round(knots[-1] * 100)), 2) + 1)
    phase = np.clip(np.searchsorted(knots, t, side="right") - 1, 0, len(knots) - 2)
    s = (t - knots[phase]) / (knots[phase + 1] - knots[phase])
    blend = (10 * s**3 - 15 * s**4 + 6 * s**5)[:, None]
    q = poses[phase] + (poses[phase + 1] - poses[phase]) * blend
    return refine.Nominal(name, t, q, shape_known=False, noisy=False)


def _expert_nominal(problem: Problem):
    """The motion to follow first with ``--tempo expert``, with its keyframe times (from 0).

    The expert's motion (``Problem.reference``) at the expert's keyframe times (None when they
    cannot be used); a reference of the poses alone: the poses joined by minimum jerk at those
    times; no reference: the same at the natural pace (``paced_times``)."""
    ref = problem.reference
    poses = np.stack([kf.q for kf in problem.keyframes])
    if ref is None:  # keyframe times alone have no origin (the start's time is not known)
        times = paced_times(problem.model, np.vstack([problem.start.q[None], poses]))
        name = f"keyframes at a natural pace ({math.degrees(PACE_SPEED):.0f} deg/s peak), minimum jerk"
        return _minimum_jerk(name, problem.start.q, poses, times), times
    t0 = float(ref.time[0])
    times = None
    if all(kf.time is not None for kf in problem.keyframes):
        times = [kf.time - t0 for kf in problem.keyframes]
        if not np.all(np.diff([0.0, *times]) > 0):
            times = None
    end = float(ref.time[-1]) if times is None else times[-1] + t0
    keep = ref.time <= end + 1e-9
    if times is not None and keep.sum() <= len(times) + 1:
        # a reference of the poses only (no demonstrated shape): minimum jerk between them
        return _minimum_jerk("expert poses, minimum jerk", problem.start.q, poses, times), times
    return refine.Nominal("expert", ref.time[keep] - t0, ref.q[keep]), times


def _refine(problem: Problem, search: _Search, searched: Plan | None, tried: list) -> Plan | None:
    """Track motions with minimum-effort activations (``plan.refine``): with ``searched`` None,
    the expert's; else the searched plan's at the expert's timing, then as it is. Returns the
    first plan that reaches every keyframe in balance (None if none does); ``tried`` collects
    what each nominal gave."""
    settings = search.settings.refine
    if problem.reference is not None and problem.reference.smoothing_hz is not None:  # the recording's own
        settings = dataclasses.replace(settings, smoothing_hz=problem.reference.smoothing_hz)
    goals = _resolve(problem)
    expert, expert_times = _expert_nominal(problem)
    nominals = []
    feedback: dict = {}
    if searched is None:
        if expert is not None:
            nominals.append(("expert", expert_times))
    elif searched.complete and len(searched.time) > 1:
        reached = [k.time for k in searched.keyframes]
        # the searched motion bent to pass through each keyframe exactly (it reached them
        # within their tolerances; tracking it would end on the edge of them)
        bent = refine.through_anchors(
            searched.time, searched.q, [(0.0, problem.start.q), *((t, g.q) for t, g in zip(reached, goals))]
        )
        if settings.tempo == "expert" and expert_times is not None and np.all(np.diff([0.0, *reached]) > 0):
            warped = refine.warp_to(searched.time, bent, [0.0, *reached], [0.0, *expert_times])
            nominals.append((dataclasses.replace(warped, shape_known=False), expert_times))
        nominals.append((refine.Nominal("search", searched.time, bent, shape_known=False), reached))

    def expert_variants(fixed):
        """The expert's motion, then (each time following it failed) with the phase where it
        failed slowed (``Refine.slow_step``), up to ``Refine.max_slowdown``."""
        if not fixed:
            yield expert, []
            return
        factors = np.ones(len(fixed))
        while True:
            feedback.clear()
            yield expert.slowed(fixed, factors)
            failed = feedback.get("time")
            if failed is None:
                return
            knots = np.array([0.0, *expert.slowed(fixed, factors)[1]])
            phase = int(np.clip(np.searchsorted(knots, failed, side="right") - 1, 0, len(fixed) - 1))
            room = factors * settings.slow_step <= settings.max_slowdown + 1e-9
            if not room[phase]:
                return
            # the phase before too, when the failure came just after it ended and it has room left
            slow = [phase] + ([phase - 1] if phase > 0 and failed - knots[phase] < 0.2 and room[phase - 1] else [])
            factors[slow] *= settings.slow_step

    def with_reshaping(nominal, fixed):
        if nominal.shape_known:
            yield nominal, fixed
            return

        def reshaped():
            smooth = nominal.smoothed(settings.smoothing_hz) if nominal.noisy else nominal
            return refine.optimise_shape(problem.model, smooth, fixed, settings, balance=problem.balance)[0]

        # nothing to imitate: a motion built from poses alone is reshaped for least effort
        # first; a searched one (its shape is the search's) is followed as it is first,
        # reshaped only if that fails
        if nominal.noisy:
            yield nominal, fixed
            yield reshaped(), fixed
        else:
            yield reshaped(), fixed
            yield nominal, fixed

    def candidates():
        for nominal, fixed in nominals:
            if isinstance(nominal, str):  # the expert's motion, slowed where it fails
                for variant, times in expert_variants(fixed or []):
                    yield from with_reshaping(variant, times)
            else:
                yield from with_reshaping(nominal, fixed)

    for nominal, fixed in candidates():
        # from rest, as the problem starts: a recorded or searched motion (one built here,
        # minimum jerk or reshaped, is at rest at its ends already, though it may accelerate hard
        # enough there for ``eased`` to see it moving: it ran the Moco rise's poses 4/3 as fast)
        nominal = nominal.eased() if nominal.noisy else nominal
        smooth = nominal.smoothed(settings.smoothing_hz) if nominal.noisy else nominal
        seated = _seated_spans(problem.keyframes, fixed, problem.model, nominal)
        # a balanced motion's COM path is smoothed first (``refine.BALANCE_COM_HZ``); where that
        # fails, the same motion with its COM path as recorded (only corrected where the COP
        # leaves the foot) is tried before anything slows down: smoothing moved the phone video's
        # squat 4 deg, and from its start (standing with the COM 4 cm from the toe) it could not
        # be followed
        for com_hz in (refine.BALANCE_COM_HZ, None) if problem.balance else (None,):
            moved, change = smooth, 0.0
            if problem.balance:
                moved, change = refine.balanced(
                    problem.model, smooth, fixed, settings.cop_margin + 0.015, seated=seated, com_hz=com_hz
                )
            tracked = refine.track(
                problem,
                search.simulator,
                goals,
                moved,
                settings,
                is_goal=lambda g, q, qd: search.is_goal(g, PlanState(q, qd, None)),
                balance_tol=BALANCE_TOLERANCE,
                times=fixed or None,
            )
            name = nominal.name + ("" if com_hz is not None or not problem.balance else ", COM path as recorded")
            entry = dict(nominal=name, ok=tracked.ok, reason=tracked.reason, balance_change_deg=math.degrees(change))
            tried.append(entry)
            if tracked.ok:
                break
            feedback["time"] = tracked.fail_time  # on the nominal's own clock (easing keeps it)
        if not tracked.ok:
            continue
        expansions = 0 if searched is None else searched.stats["expansions"]
        result = _assemble(problem, search, goals, tracked.schedule, tracked.reached_at, "found", expansions, 0.0)
        if not result.feasible:  # the replay disagrees with the tracking (it should not)
            entry.update(ok=False, reason="the replayed plan is infeasible")
            continue
        if searched is not None:
            margin = result.stats["min_cop_margin"]
            result.stats.clear()
            result.stats.update(searched.stats, search_status=searched.stats["status"], status="found")
            result.stats["min_cop_margin"] = margin
        else:
            what = "the expert's motion" if problem.reference is not None else "the keyframes' minimum-jerk motion"
            result.stats["search_status"] = f"skipped: {what} was followed"
        result.stats["refinement"] = dict(nominal=name, tried=tried)
        return result
    return None


TOUCH_DOWN_DROP = 0.01
"""[m] Sitting down, the seat takes the body from the last time the hip is this far above the
lowest it gets before the seated keyframe (``_touch_down``: seat-off mirrored, as
``retarget.keyframes.SEAT_OFF_RISE`` finds it)."""


def _seated_spans(keyframes, times, model=None, nominal=None) -> list[tuple[float, float]]:
    """(begin, end) [s] of each stretch spent on the seat, on the clock of ``times`` (one per
    keyframe): up to each seat-off keyframe from the keyframe before it (the start for the
    first), or, where that is a seated keyframe, from the touch-down on the seat in
    ``nominal``'s motion since the keyframe (or the start) before it (``_touch_down``; needs
    ``model`` and ``nominal``; a body seated all along touches down at the seated keyframe
    itself): the seat carries the body from there, and the feet alone need not."""
    spans = []
    if times is None:
        return spans
    for i, kf in enumerate(keyframes):
        if kf.seat != "off":
            continue
        begin = times[i - 1] if i > 0 else 0.0
        if i > 0 and keyframes[i - 1].seat == "on" and nominal is not None:
            begin = _touch_down(model, nominal, times[i - 2] if i > 1 else 0.0, times[i - 1])
        spans.append((begin, times[i]))
    return spans


def _touch_down(model, nominal, begin: float, seated: float, rate: float = 100.0) -> float:
    """When the body sitting down between ``begin`` and ``seated`` [s] (on ``nominal``'s clock)
    lands on the seat: the first time after the hip was last ``TOUCH_DOWN_DROP`` above the lowest
    it gets until ``seated``; ``seated`` itself if it never was."""
    spline, _ = nominal.spline()
    t = np.linspace(begin, seated, max(int(round((seated - begin) * rate)), 1) + 1)
    return float(t[touch_down_index(sim.kinematics(model, spline(t)).joint_pos[:, 2, 1])])


def touch_down_index(height) -> int:
    """The sample where a hip sitting down (heights [m], in time order) lands on the seat: the
    first after it was last ``TOUCH_DOWN_DROP`` above the lowest it gets; the last if never."""
    height = np.asarray(height, float)
    lowest_after = np.minimum.accumulate(height[::-1])[::-1]
    above = np.flatnonzero(height > lowest_after + TOUCH_DOWN_DROP)
    return int(min(above[-1] + 1, len(height) - 1)) if above.size else len(height) - 1


@dataclasses.dataclass(frozen=True)
class _Share:
    """What is left of the budgets for one attempt or one search (may be spent: <= 0)."""

    max_expansions: int
    max_seconds: float
    max_nodes: int


def _progress(result: Plan):
    """Order partial plans: more keyframes reached, then a smaller worst relative error."""
    reached = sum(k.reached for k in result.keyframes)
    nxt = next((k for k in result.keyframes if not k.reached), None)
    error = 0.0 if nxt is None else float(np.degrees(nxt.angle_error).max() + 100 * nxt.com_error.max())
    return (reached, -error)


@dataclasses.dataclass(frozen=True)
class _Trail:
    """The search nodes of an attempt up to the last keyframe it reached, and the interval count
    at which it reached each keyframe up to that one (where a later attempt can go on from)."""

    nodes: tuple
    reached_at: tuple


def _plan_once(problem: Problem, search, budgets: _Share, progress, t0, resume: _Trail | None = None):
    """One attempt: the plan (complete or the best partial one) and its ``_Trail``. With
    ``resume``, the keyframes that trail reached are kept as they were reached and the search
    goes on from there."""
    t_start = lockstep.now()
    goals = _resolve(problem)
    state, path_nodes = problem.start, []
    reached_at: list[int | None] = []
    status, expansions = "found", 0
    settings = search.settings
    origin = problem.start.q
    if resume is not None:  # ``plan`` passes only trails that reached a keyframe
        path_nodes, reached_at = list(resume.nodes), list(resume.reached_at)
        state = path_nodes[-1].state if path_nodes else problem.start
        origin = goals[len(reached_at) - 1].q
    for index, goal in enumerate(goals):
        if index < len(reached_at):
            continue  # reached on the trail this attempt resumes
        if search.is_goal(goal, state):
            reached_at.append(len(path_nodes))
            origin = goal.q
            continue
        for target in [*_via_goals(problem, origin, goal, search), goal]:
            remaining = _Share(
                budgets.max_expansions - expansions,
                budgets.max_seconds - (lockstep.now() - t_start),
                budgets.max_nodes,
            )
            if remaining.max_expansions <= 0 or (remaining.max_seconds <= 0 and expansions > 0):
                result = None
            else:
                result = astar(
                    state,
                    successors=lambda nodes, g=target: search.successors(g, nodes),
                    heuristic=lambda states, g=target: search.heuristic(
                        g, np.stack([s.q for s in states]), np.stack([s.qd for s in states])
                    ),
                    is_goal=lambda s, g=target: search.is_goal(g, s),
                    key=search.key,
                    weight=settings.heuristic_weight,
                    batch=settings.batch,
                    bounded=settings.bounded,
                    clock=lockstep.now,
                    max_expansions=remaining.max_expansions,
                    max_seconds=max(remaining.max_seconds, 1e-9),
                    max_nodes=remaining.max_nodes,
                    progress=None if progress is None else (lambda n, best, k=index: progress(k, n, best)),
                )
            if result is not None:
                expansions += result.expansions
                path_nodes.extend(result.path[1:])
            if result is None or result.status != "found":
                status = "budget" if result is None or result.status == "budget" else "exhausted"
                break
            state = result.path[-1].state
        if status != "found":
            reached_at.append(None)
            break
        reached_at.append(len(path_nodes))
        origin = goal.q
    schedule = np.stack([n.info for n in path_nodes]) if path_nodes else np.zeros((0, problem.model.nmuscle))
    last = len(reached_at) - (bool(reached_at) and reached_at[-1] is None)  # only the last can be None
    trail = _Trail(tuple(path_nodes[: reached_at[last - 1]] if last else ()), tuple(reached_at[:last]))
    return _assemble(problem, search, goals, schedule, reached_at, status, expansions, t0, budgets), trail


def _assemble(problem, search, goals, schedule, reached_at, status, expansions, t0, share=None):
    """The plan of a control schedule (n, nmuscle) replayed from the start on the search's
    simulator; ``reached_at``: the interval count at which each keyframe was reached (None: not)."""
    model, steps = problem.model, problem.control_steps
    start, settings = problem.start, search.settings
    if len(schedule):
        schedule = np.asarray(schedule)[None]
        total_steps = steps * schedule.shape[1]
        # replay on the search's own device: the plan is then bit-for-bit what the search saw
        out = search.simulator.rollout(
            start.q[None], start.qd[None], start.a[None], schedule, total_steps, record_every=1
        )
        q = np.vstack([start.q[None], out.trajectory.q[0]])
        qd = np.vstack([start.qd[None], out.trajectory.qd[0]])
        first = start.a if search.simulator.activation_dynamics else schedule[0, 0]
        act = np.vstack([np.asarray(first)[None], out.trajectory.activation[0]])
        excitation = None
        if search.simulator.activation_dynamics:  # each interval's control, per step
            held = np.repeat(schedule[0], steps, axis=0)
            excitation = np.vstack([held, held[-1:]])
        flags, margin = int(out.flags[0]), float(out.cop_margin[0])
        terms = dict(
            torque_work=float(out.torque_work[0]),
            segment_work=float(out.segment_work[0]),
            muscle_work=float(out.muscle_work[0]),
            effort=float(out.effort[0]),
        )
    else:
        q, qd, act = start.q[None], start.qd[None], start.a[None]
        excitation = start.a[None] if search.simulator.activation_dynamics else None
        flags, margin = 0, None  # no motion: no COP margin was measured
        terms = dict(torque_work=0.0, segment_work=0.0, muscle_work=0.0, effort=0.0)
    dyn = sim.evaluate(model, q, qd, act)
    t = np.arange(len(q)) * problem.dt
    terms["time"] = float(t[-1])
    # the effort in the form the refinement minimised (sum a^2 dt, the default, is "effort")
    terms["effort_objective"] = refine.effort_value(model, act[1:], problem.dt, settings.refine)
    cost = problem.weights.total(
        terms["torque_work"], terms["segment_work"], terms["muscle_work"], terms["effort"], terms["time"]
    )
    results = []
    padded = reached_at + [None] * (len(goals) - len(reached_at))
    for index, (kf, goal, at) in enumerate(zip(problem.keyframes, goals, padded)):
        if at is not None:
            row = at * steps
        elif index > 0 and padded[index - 1] is None:
            row = len(q) - 1  # never attempted: an earlier keyframe was missed; report the end state
        else:
            # closest state to this keyframe after the previous one was reached, by the
            # worst error relative to the tolerances
            begin = (padded[index - 1] or 0) * steps if index > 0 else 0
            angle, com, _ = _errors(model, goal, q[begin:], qd[begin:])
            score = np.maximum(angle.max(1) / goal.angle_tol, (com / goal.com_tol).max(1))
            row = begin + int(np.argmin(score))
        angle, com, vel = _errors(model, goal, q[row : row + 1], qd[row : row + 1])
        results.append(
            KeyframeResult(kf.name, at is not None, float(t[row]), angle[0], com[0], None if vel is None else vel[0])
        )
    complete = all(r.reached for r in results)
    feasible_flags = flags if problem.balance else flags & ~sim.FLAG_BALANCE
    feasible = complete and feasible_flags == 0 and np.all((act >= 0) & (act <= 1))
    diagnosis = "" if complete else _diagnose(problem, search, results, act, status, expansions, t0, share)
    stats = dict(
        expansions=expansions,
        successors=search.successors_simulated,
        seconds=lockstep.now() - t0,
        device=search.simulator.device,
        status=status,
        heuristic=settings.heuristic,
        heuristic_weight=settings.heuristic_weight,
        pruned=dict(search.pruned),
        via_goals_off_balance=search.via_off_balance,
        min_cop_margin=margin,
        effort_form=refine.effort_form(settings.refine),
    )
    return Plan(
        time=t,
        q=q,
        qd=qd,
        activation=act,
        muscle_force=dyn.muscle_force,
        joint_torque=dyn.joint_torque,
        grf=dyn.grf,
        cop=dyn.cop,
        segment_com=dyn.body_pos,
        keyframes=tuple(results),
        cost=float(cost),
        cost_terms=terms,
        feasible=bool(feasible),
        complete=complete,
        diagnosis=diagnosis,
        stats=stats,
        muscle_names=model.muscle_names,
        body_names=model.body_names,
        seat_force=dyn.seat_force if model.has_seat else None,
        excitation=excitation,
    )


def _diagnose(problem, search, results, act, status, expansions, t0, share=None) -> str:
    model = problem.model
    budgets = search.settings.budgets
    if status == "budget":
        spent = lockstep.now() - t0
        hit_expansions = share is not None and expansions >= share.max_expansions
        which = "expansions" if hit_expansions else "time"
        reason = (
            f"search budget ran out ({which}: this attempt used {expansions} expansions and the plan "
            f"{spent:.1f} s, of {budgets.max_expansions} expansions and {budgets.max_seconds:g} s in all"
            + (
                "; raise --max-seconds)"
                if which == "time"
                else "; each attempt gets its share of the expansions: raise --max-expansions)"
            )
        )
    else:
        reason = "no feasible successor left"
    missed = next(r for r in results if not r.reached)
    worst_joint = int(np.argmax(missed.angle_error))
    worst_body = int(np.argmax(missed.com_error))
    lines = [
        f"keyframe {missed.name or results.index(missed)!r} not reached "
        f"({reason}); closest at "
        f"t = {missed.time:.2f} s: worst joint {sim.JOINT_NAMES[worst_joint]} off by "
        f"{math.degrees(missed.angle_error[worst_joint]):.1f} deg, worst segment COM {model.body_names[worst_body]} "
        f"off by {100 * missed.com_error[worst_body]:.1f} cm"
        + (
            ""
            if missed.velocity_error is None
            else f", fastest joint {math.degrees(missed.velocity_error.max()):.0f} deg/s from the target velocity"
        )
    ]
    full = act >= 0.99
    if full.any():
        dt = problem.dt
        parts = [
            f"{model.muscle_names[i]} {full[:, i].sum() * dt:.2f} s"
            for i in np.argsort(-full.sum(0))
            if full[:, i].any()
        ]
        lines.append("muscles at full activation: " + ", ".join(parts) + " (too weak for this motion?)")
    pruned = search.pruned
    total = max(search.successors_simulated, 1)
    if pruned["balance"] > 0.3 * total:
        lines.append(
            f"balance was the limit: {100 * pruned['balance'] / total:.0f}% of candidates moved "
            "the centre of pressure out of the foot"
        )
    if pruned["joint_limit"] > 0.3 * total:
        lines.append(f"joint ranges were the limit: {100 * pruned['joint_limit'] / total:.0f}% of candidates")
    if search.via_off_balance:
        lines.append(
            f"{search.via_off_balance} intermediate pose(s) on the way could not be balanced over the foot "
            "within the joint ranges"
        )
    return "; ".join(lines)
