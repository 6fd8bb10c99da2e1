"""The muscle planner on the paper preset: squat down and up, heuristics, budgets, determinism."""

import dataclasses
import math

import numpy as np
import pytest
from muscleplan import demo, plan, sim
from muscleplan.errors import InfeasibleError
from muscleplan.plan import heuristics


def squat_keyframes():
    return demo.squat_keyframes(*demo.expert_squat())


def squat_problem(model, **changes):
    """The demo expert's squat from its own stance (``demo.STANCE_DEG``), to which it returns."""
    start = plan.standing_start(model, np.radians(demo.STANCE_DEG))
    return plan.Problem(model=model, start=start, keyframes=squat_keyframes(), **changes)


def squat_search(**changes):
    """The production preset (its budgets: what `muscleplan demo` uses) with the free tempo, so
    that the search plans: with the expert tempo, keyframes alone are followed at the natural
    pace instead (``tests/test_refine.py``)."""
    return plan.search_preset("default", **{"refine": plan.Refine(tempo="free"), **changes})


@pytest.fixture(scope="module")
def squat_plans(paper):
    problem = squat_problem(paper)
    return problem, plan.plan(problem, squat_search()), plan.plan(problem, squat_search())


def test_squat_reaches_keyframes(squat_plans, paper):
    problem, result, _ = squat_plans
    assert result.complete and result.feasible, result.diagnosis
    for kf, target in zip(result.keyframes, problem.keyframes):
        assert kf.reached
        assert np.degrees(kf.angle_error).max() <= 3.0, kf
        # each COM within what the angle tolerance implies, and within the 3 cm fidelity target
        assert np.all(kf.com_error <= plan.com_tolerance(paper, target.q, target.angle_tol) + 1e-9), kf
        assert kf.com_error.max() <= 0.03, kf
    assert np.abs(result.qd[-1]).max() <= 0.1  # ends standing still
    squat_knee = problem.keyframes[0].q[1]
    assert result.q[:, 1].max() <= squat_knee + math.radians(5.0)  # no overshoot past the squat
    assert result.activation.min() >= 0.0 and result.activation.max() <= 1.0
    assert (result.cop >= paper.heel_x).all() and (result.cop <= paper.toe_x).all()
    # bookkeeping: the plan's series line up, and the keyframe times are in order
    assert result.q.shape == (len(result.time), 4) and result.muscle_force.shape[1] == paper.nmuscle
    assert result.keyframes[0].time < result.keyframes[1].time
    assert result.cost == pytest.approx(
        sum(result.cost_terms[k] for k in ("torque_work", "segment_work", "muscle_work")), rel=1e-9
    )


def test_same_problem_same_plan(squat_plans):
    _, first, second = squat_plans
    np.testing.assert_array_equal(first.q, second.q)
    np.testing.assert_array_equal(first.activation, second.activation)
    assert first.cost == second.cost


def test_weak_vasti_changes_the_plan(squat_plans, paper):
    """Vasti at half strength: the plan is still feasible and the body moves differently,
    or the diagnosis names the vasti."""
    _, strong, _ = squat_plans
    weak_model = sim.build_model(sim.BodySpec(segment_scale={}, segment_mass={}, muscle_strength={"vasti": 0.5}), paper)
    weak = plan.plan(squat_problem(weak_model), squat_search())
    if not weak.complete:
        assert "vasti" in weak.diagnosis
        return
    assert weak.feasible
    vasti = paper.muscle_index("vasti")
    n = min(len(weak.time), len(strong.time))
    angle_change = np.degrees(np.abs(weak.q[:n] - strong.q[:n])).max()
    force_share = weak.muscle_force[:, vasti].max() / strong.muscle_force[:, vasti].max()
    assert angle_change > 2.0 or abs(force_share - 1) > 0.1 or abs(len(weak.time) - len(strong.time)) > 100


def test_com_tolerance_follows_the_angle_tolerance(paper):
    """A pose within the angle tolerance at every joint moves no COM by more than its tolerance."""
    rng = np.random.default_rng(7)
    for _ in range(20):
        q = rng.uniform(paper.joint_min + 0.1, paper.joint_max - 0.1)
        tol = plan.com_tolerance(paper, q, math.radians(3.0))
        assert tol.max() <= 0.03 and tol.min() > 0
        for _ in range(20):
            moved = q + rng.choice([-1.0, 1.0], 4) * math.radians(3.0) * rng.uniform(0.0, 1.0, 4)
            shift = np.linalg.norm(
                sim.kinematics(paper, moved[None]).body_pos[0] - sim.kinematics(paper, q[None]).body_pos[0], axis=1
            )
            uncapped = tol < 0.03
            assert np.all(shift[uncapped] <= tol[uncapped] + 1e-9)


def test_start_equals_goal_returns_empty_plan(paper):
    start = plan.standing_start(paper)
    problem = plan.Problem(model=paper, start=start, keyframes=(plan.Keyframe(q=np.zeros(4), qd=np.zeros(4)),))
    result = plan.plan(problem)
    assert result.complete and result.stats["expansions"] == 0 and len(result.time) == 1
    assert result.cost == 0.0 and result.diagnosis == ""


def test_small_budget_gives_partial_plan_with_diagnosis(paper):
    result = plan.plan(squat_problem(paper), squat_search(budgets=plan.Budgets(max_expansions=5), attempts=1))
    assert not result.complete and not result.feasible
    assert result.stats["expansions"] <= 5 + 4  # one batch may finish past the budget
    assert "keyframe 'squat' not reached" in result.diagnosis and "budget" in result.diagnosis
    assert "(expansions:" in result.diagnosis and "raise --max-expansions" in result.diagnosis
    assert not result.keyframes[0].reached and len(result.time) > 1


def _sampled_short_plans(model, rng, count=40, intervals=4, steps=20):
    """Random activation sequences from quiet standing, kept where the passive joint torques
    do no work (joints inside their ranges), as (start state, end state, true cost)."""
    start = plan.standing_start(model, np.radians([3.0, 10.0, 10.0, 3.0]))
    schedule = np.clip(start.a + np.cumsum(rng.choice([-0.05, 0.0, 0.05], (count, intervals, model.nmuscle)), 1), 0, 1)
    simulator = sim.Simulator(model)
    out = simulator.rollout(
        np.repeat(start.q[None], count, 0),
        np.zeros((count, 4)),
        np.repeat(start.a[None], count, 0),
        schedule,
        intervals * steps,
        record_every=1,
    )
    inside = ((out.trajectory.q > model.joint_min) & (out.trajectory.q < model.joint_max)).all((1, 2))
    keep = inside & ((out.flags & ~sim.FLAG_BALANCE) == 0)
    return start, out, keep


def test_energy_heuristic_is_admissible_on_sampled_plans(paper, rng):
    start, out, keep = _sampled_short_plans(paper, rng)
    assert keep.sum() >= 20
    weights = plan.CostWeights()
    bounds, costs = [], []
    for i in np.flatnonzero(keep):
        q_end, qd_end = out.q[i], out.qd[i]
        energy, trans = heuristics.mechanical_energy(paper, q_end[None], qd_end[None])
        goal = heuristics.Goal(
            q_end,
            qd_end,
            sim.kinematics(paper, q_end[None]).body_pos[0],
            0.01,
            0.01,
            0.01,
            np.zeros(4),
            float(energy[0]),
            float(trans[0]),
        )
        bounds.append(heuristics.energy_bound(paper, weights, goal, start.q[None], start.qd[None])[0])
        costs.append(out.torque_work[i] + out.segment_work[i] + out.muscle_work[i])
    bounds, costs = np.array(bounds), np.array(costs)
    assert (bounds <= costs * (1 + 1e-4) + 1e-6).all(), (bounds / costs).max()  # float32 rollout
    assert (bounds / costs).max() > 0.3  # and it is not a trivial bound


def test_paper_heuristic_can_overestimate(paper, rng):
    """The docstring's claim that the paper's estimate is not admissible."""
    start, out, keep = _sampled_short_plans(paper, rng)
    ratios = []
    for i in np.flatnonzero(keep):
        goal = plan.planner._resolve(
            dataclasses.replace(squat_problem(paper), start=start, keyframes=(plan.Keyframe(q=out.q[i], qd=out.qd[i]),))
        )[0]
        estimate = heuristics.paper_estimate(paper, plan.CostWeights(), goal, start.q[None], start.qd[None])[0]
        ratios.append(estimate / (out.torque_work[i] + out.segment_work[i] + out.muscle_work[i]))
    assert max(ratios) > 1.0


def test_paper_heuristic_counts_how_far_each_segment_is_from_the_goal(paper):
    """The segment term is m_b g times each segment COM's distance from the goal's, not its
    height difference alone: the pose the search used to stop in on its way back to the demo's
    stance (the knee 3.3 deg bent, the body leaning back: the head 6 cm off, mostly
    horizontally) scores sum m_b g |dp_b|, several times what its heights give, in NumPy and in
    the search's Warp kernel alike."""
    stance = np.radians(demo.STANCE_DEG)
    goal = plan.planner._resolve(
        dataclasses.replace(squat_problem(paper), keyframes=(plan.Keyframe(q=stance, qd=np.zeros(4)),))
    )[0]
    bent = stance + np.radians([0.0, 3.3, 0.0, 0.0])
    pos = sim.kinematics(paper, bent[None]).body_pos[0]
    offset = pos - goal.com
    assert np.abs(offset[:, 0]).max() > 5 * np.abs(offset[:, 1]).max()  # off horizontally
    distance = paper.gravity * np.linalg.norm(offset, axis=1) @ paper.body_mass
    height = paper.gravity * np.abs(offset[:, 1]) @ paper.body_mass
    weights = plan.CostWeights(torque=0.0, segment=1.0, muscle=0.0)  # the segment term alone
    h = heuristics.paper_estimate(paper, weights, goal, bent[None], np.zeros((1, 4)), balance_gain=0.0)[0]
    assert h == pytest.approx(distance, rel=1e-9) and h > 5 * height
    from muscleplan.plan import scoring

    h_kernel, _ = scoring.score(paper, goal, weights, bent[None], np.zeros((1, 4)), balance_gain=0.0)
    assert h_kernel[0] == pytest.approx(h, rel=1e-12)


def test_problem_validation(paper):
    start = plan.standing_start(paper)
    with pytest.raises(ValueError, match="heuristic"):
        plan.Search(heuristic="magic")
    with pytest.raises(ValueError, match="outside the model's joint ranges"):
        plan.Problem(model=paper, start=start, keyframes=(plan.Keyframe(q=np.radians([0, 170, 0, 0])),))
    with pytest.raises(ValueError, match="at least one keyframe"):
        plan.Problem(model=paper, start=start, keyframes=())
    with pytest.raises(ValueError, match="angle_tol"):
        plan.Keyframe(q=np.zeros(4), angle_tol=-1.0)
    with pytest.raises(InfeasibleError, match="cannot be held"):
        plan.standing_start(paper, np.radians([30, 140, 20, 0]))
    with pytest.raises(ValueError, match="too many to enumerate"):
        plan.action_matrix(11, (0.02, 0.05), None, np.random.default_rng(0))


def test_retries_go_on_from_the_keyframes_reached(paper, monkeypatch):
    """Every second attempt keeps the keyframes the best attempt so far reached and searches on
    from there; the others start again. A small bend passed through (reached) then a pose held
    far off balance (never reached): the second attempt resumes after the bend, with the first
    attempt's controls up to it, the third starts from standing."""
    from muscleplan.plan import planner

    calls = []
    once = planner._plan_once

    def spy(problem, search, budgets, progress, t0, resume=None):
        result, trail = once(problem, search, budgets, progress, t0, resume)
        calls.append((resume, result, trail))
        return result, trail

    monkeypatch.setattr(planner, "_plan_once", spy)
    start = plan.standing_start(paper)
    bend = plan.Keyframe(q=np.radians([8.0, 20.0, 15.0, 0.0]), angle_tol=math.radians(4.0), com_tol=0.1, name="bend")
    lean = plan.Keyframe(q=np.radians([-25.0, 0.0, 0.0, 0.0]), qd=np.zeros(4), name="back")  # COM past the heel
    problem = plan.Problem(model=paper, start=start, keyframes=(bend, lean))
    result = plan.plan(problem, squat_search(budgets=plan.Budgets(max_expansions=600), attempts=3))
    assert not result.complete and result.keyframes[0].reached
    assert [c[0] is None for c in calls] == [True, False, True]
    first, resumed = calls[0], calls[1]
    assert first[2].reached_at and resumed[0] is first[2]
    assert resumed[1].stats["resumed_after"] == "bend" and calls[2][1].stats["resumed_after"] is None
    # the resumed attempt reaches the bend where and as the first did
    n = first[2].reached_at[-1] * problem.control_steps
    assert resumed[1].keyframes[0].time == first[1].keyframes[0].time
    np.testing.assert_array_equal(resumed[1].activation[: n + 1], first[1].activation[: n + 1])
