"""Many plans in lockstep: ``sim.SharedSimulator`` (candidates of several models in one launch),
``plan.lockstep`` (jobs one at a time, their rollouts merged) and ``plan.plan_many``, each
checked against the same work done alone."""

import contextlib
import dataclasses
import io
import math
import time

import numpy as np
import pytest
from muscleplan import plan, sim
from muscleplan.plan import lockstep

FIELDS = ("q", "qd", "activation", "torque_work", "segment_work", "muscle_work", "effort", "cop_margin", "flags")


def _models(paper):
    """Three users of one preset: the reference, weaker quadriceps, a heavier and smaller body
    with a narrower knee range."""
    weak = sim.build_model(sim.BodySpec(segment_scale={}, segment_mass={}, muscle_strength={"vasti": 0.5}), paper)
    smaller = {"thigh": 0.9, "shank": 0.9}
    heavy = sim.build_model(
        sim.BodySpec(segment_scale=smaller, segment_mass={"chest": 1.4, "pelvis": 1.2}, muscle_strength={}), paper
    )
    heavy = dataclasses.replace(heavy, joint_max=heavy.joint_max * np.array([1.0, 0.8, 1.0, 1.0]))
    return [paper, weak, heavy]


@pytest.mark.parametrize("lanes", [None, 1], ids=["lanes-default", "lanes-1"])
def test_shared_launch_gives_each_candidate_what_its_model_gives_alone(paper, rng, lanes):
    models = _models(paper)
    n = 101  # runs of one model of odd lengths: the lane kernel's groups are padded
    index = np.repeat([0, 2, 1, 0, 2], [7, 30, 1, 40, 23])
    assert len(index) == n
    q = rng.normal(0.0, 0.3, (n, 4)) * np.array([0.5, 1.0, 1.0, 0.5]) + np.radians([5, 40, 40, 5])
    qd = rng.normal(0.0, 0.5, (n, 4))
    act = rng.uniform(0.0, 0.3, (n, paper.nmuscle))
    control = rng.uniform(0.0, 1.0, (n, 2, paper.nmuscle))
    shared = sim.SharedSimulator(models, lanes=lanes)
    out = shared.rollout(q, qd, act, control, 40, model_index=index, record_every=10)
    differ = 0
    for k, model in enumerate(models):
        rows = np.flatnonzero(index == k)
        alone = sim.Simulator(model, lanes=lanes).rollout(q[rows], qd[rows], act[rows], control[rows], 40,
                                                          record_every=10)  # fmt: skip
        part = out.take(rows)
        for field in FIELDS:
            np.testing.assert_array_equal(getattr(part, field), getattr(alone, field), err_msg=f"model {k} {field}")
        np.testing.assert_array_equal(part.trajectory.q, alone.trajectory.q)
        np.testing.assert_array_equal(part.trajectory.activation, alone.trajectory.activation)
        # the models do differ: the same candidates under model 0 end elsewhere
        if k:
            reference = sim.Simulator(models[0], lanes=lanes).rollout(q[rows], qd[rows], act[rows], control[rows], 40)
            differ += not np.array_equal(reference.q, alone.q)
    assert differ == 2


def test_shared_simulator_refuses_models_of_another_shape_and_bad_indices(paper):
    with pytest.raises(ValueError, match="model 1 .*moco-squat.* one launch takes models of one shape"):
        sim.SharedSimulator([paper, sim.preset("moco-squat")])
    shared = sim.SharedSimulator([paper, paper], lanes=1)
    q, a = np.zeros((3, 4)), np.zeros((3, paper.nmuscle))
    with pytest.raises(ValueError, match="model_index out of range 0..1"):
        shared.rollout(q, q, a, a, 2, model_index=[0, 1, 2])
    with pytest.raises(ValueError, match="model_index has shape"):
        shared.rollout(q, q, a, a, 2, model_index=[0, 1])


def _bend(model, knee_deg, *, up=True):
    """Down to a partial squat (ankle, knee, hip = knee_deg / 4, knee_deg, knee_deg), and up."""
    bottom = np.radians([knee_deg / 4, knee_deg, knee_deg, 0.0])
    keyframes = (plan.Keyframe(q=bottom, name="bend"), plan.Keyframe(q=np.zeros(4), qd=np.zeros(4), name="stand"))
    return plan.Problem(model=model, start=plan.standing_start(model), keyframes=keyframes[: 1 + up])


def _search(expansions):
    return plan.search_preset(
        "default", refine=plan.Refine(tempo="free"), budgets=plan.Budgets(max_expansions=expansions, max_seconds=600)
    )


def test_plan_many_makes_each_plan_as_it_is_made_alone(paper):
    models = _models(paper)
    problems = [_bend(models[0], 25, up=False), _bend(models[1], 15), _bend(models[2], 15), _bend(models[0], 15)]
    searches = [_search(2000), _search(2000), _search(2000), _search(60)]  # the last runs out of expansions
    alone = [plan.plan(p, s) for p, s in zip(problems, searches)]
    stats = {}
    many = plan.plan_many(problems, searches, stats=stats)
    assert [m.complete for m in many] == [a.complete for a in alone]
    assert alone[0].complete and not alone[3].complete
    for a, m in zip(alone, many):
        np.testing.assert_array_equal(m.q, a.q)
        np.testing.assert_array_equal(m.activation, a.activation)
        np.testing.assert_array_equal(m.muscle_force, a.muscle_force)
        assert m.cost == a.cost and m.cost_terms == a.cost_terms
        assert [k.time for k in m.keyframes] == [k.time for k in a.keyframes]
        assert m.stats["expansions_all_attempts"] == a.stats["expansions_all_attempts"]
        assert m.stats["profile"]["calls"] == a.stats["profile"]["calls"]
        assert m.stats["profile"]["candidates"] == a.stats["profile"]["candidates"]
    # the users' plans differ, and their launches were shared
    assert not np.array_equal(alone[0].activation[: len(alone[1].time)], alone[1].activation[: len(alone[0].time)])
    calls = [a.stats["profile"]["calls"] for a in alone]
    assert stats["launches"] < sum(calls) and stats["launches"] >= max(calls)
    assert stats["host_calls"] > 0  # the refinements' static optimisations were shared too
    # a plan's profile leaves out its one-candidate warm-up call (it compiles the kernels)
    assert stats["candidates"] == sum(a.stats["profile"]["candidates"] for a in alone) + len(problems)


def _rolls(paper, count, out=None):
    """A lockstep job: ``count`` one-step rollouts, printing between them."""
    simulator = lockstep.current().client(paper)
    for k in range(count):
        result = simulator.rollout(np.zeros((1, 4)), np.zeros((1, 4)), np.zeros((1, paper.nmuscle)),
                                   np.zeros((1, paper.nmuscle)), 1)  # fmt: skip
        print(f"step {k}")
    return result.q


def test_lockstep_jobs_keep_their_own_output_errors_and_clock(paper):
    def printing(count):
        buffer = io.StringIO()
        with contextlib.redirect_stdout(buffer):
            _rolls(paper, count)
        return buffer.getvalue()

    def failing():
        _rolls(paper, 2)
        raise ValueError("job 2 failed")

    def sleeping():
        start = lockstep.now()
        time.sleep(0.2)
        _rolls(paper, 1)
        time.sleep(0.2)
        return lockstep.now() - start

    stats = {}
    outside = io.StringIO()
    with contextlib.redirect_stdout(outside):
        results = lockstep.run([lambda: printing(3), lambda: printing(1), failing, sleeping, sleeping], stats=stats)
    assert results[0] == "step 0\nstep 1\nstep 2\n" and results[1] == "step 0\n"
    assert isinstance(results[2], ValueError) and "job 2 failed" in str(results[2])
    # each sleeper's clock counts its own 0.4 s, not the other's
    assert all(0.39 <= t < 0.6 for t in results[3:]), results[3:]
    # what the jobs printed outside their own redirections went to the caller's stdout
    assert sorted(outside.getvalue().splitlines()) == ["step 0"] * 3 + ["step 1"]
    assert stats["launches"] == 3  # the rounds: every job's k-th rollout in one launch
    assert lockstep.now() == pytest.approx(time.perf_counter(), abs=0.05)  # outside a run: wall time
    with pytest.raises(RuntimeError, match="outside its own run"):
        lockstep.Client(None, paper, device="cpu", dt=1e-3, activation_dynamics=False).rollout(
            np.zeros((1, 4)), np.zeros((1, 4)), np.zeros((1, paper.nmuscle)), np.zeros((1, paper.nmuscle)), 1
        )
    assert math.isfinite(lockstep.now())


def test_stream_yields_jobs_as_they_finish_and_closing_it_stops_the_others(paper):
    """What ``batch --lockstep`` relies on: each trial is handed over as it finishes, and an
    interrupted batch stops the trials still running (their clean-up runs)."""
    cleaned = []

    def job(count):
        try:
            _rolls(paper, count)
            return count
        finally:
            cleaned.append(count)

    with contextlib.redirect_stdout(io.StringIO()):
        results = lockstep.stream([lambda: job(3), lambda: job(1), lambda: job(2)])
        assert next(results) == (1, 1)
        assert next(results) == (2, 2)
        assert cleaned == [1, 2]
        results.close()
    assert cleaned == [1, 2, 3]  # the first job was stopped waiting for its third rollout


def test_a_shared_host_call_gives_each_job_its_own_rows_bit_for_bit(rng):
    """``lockstep.rows``: jobs' ``box_quadratic`` problems (the refinement's static optimisation)
    stacked into one call come back as each job's own call gives them."""
    from muscleplan.plan.refine import box_quadratic, shared_box_quadratic

    def problems(n):
        a = rng.normal(size=(n, 12, 12))
        return a @ a.transpose(0, 2, 1) + np.eye(12), 3.0 * rng.normal(size=(n, 12)), rng.uniform(0, 1, (n, 12))

    inputs = [problems(n) for n in (1, 5, 105, 1)]
    alone = [box_quadratic(*p) for p in inputs]
    stats = {}
    shared = lockstep.run([lambda p=p: shared_box_quadratic(*p) for p in inputs], stats=stats)
    assert stats["host_calls"] == 1 and stats["launches"] == 0
    for (x, done), (y, done_shared) in zip(alone, shared):
        np.testing.assert_array_equal(y, x)
        np.testing.assert_array_equal(done_shared, done)
    # outside a lockstep run it is the function itself
    np.testing.assert_array_equal(shared_box_quadratic(*inputs[2])[0], alone[2][0])
