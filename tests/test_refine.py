"""Refinement (plan.refine): each formula against an independent one, then the plans it makes.

- box_least_squares against scipy's lsq_linear; the COP rows against sim.evaluate's COP; the
  inverse dynamics against the forward dynamics of sim.reference; the minimum-effort hold
  against the static equilibrium it must produce.
- The built-in squat and the Moco rise, planned with the default settings, meet the fidelity
  targets of issue 13 (muscle shares, relaxation, duration, shape), and refinement lowers the
  effort of a searched plan (a test that fails with refinement switched off).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import scipy.optimize
from muscleplan import demo, plan, sim
from muscleplan.errors import InputError
from muscleplan.plan import fidelity, heuristics, planner, refine
from muscleplan.plan.presets import search_preset
from muscleplan.sim import reference

EXTENSORS_PAPER = fidelity.EXTENSORS + fidelity.HIP_ADDUCTOR_EXTENSORS
"""The rise's extensors on ``paper``, whose adductor magnus extends the flexed hip (Moco's
nine muscles have none)."""


def test_box_least_squares_matches_scipy():
    rng = np.random.default_rng(5)
    for _ in range(300):
        m = int(rng.integers(2, 16))
        scale = rng.uniform(1, 300)
        matrix = np.vstack([rng.normal(size=(4, m)) * scale, np.eye(m)])
        rhs = np.concatenate([rng.normal(size=4) * scale, np.zeros(m)])
        ours = refine.box_least_squares(matrix, rhs, rng.uniform(0, 1, m))
        theirs = scipy.optimize.lsq_linear(matrix, rhs, bounds=(0, 1), tol=1e-12).x
        assert np.all((ours >= 0) & (ours <= 1))
        ours_cost, their_cost = (np.sum((matrix @ x - rhs) ** 2) for x in (ours, theirs))
        assert ours_cost <= their_cost * (1 + 1e-9) + 1e-12


def test_box_quadratic_solves_many_problems_at_once():
    """The batched active set finishes every problem by itself (no scipy fallback), cold and
    warm-started, and each answer is as good as scipy's lsq_linear for that problem alone."""
    rng = np.random.default_rng(11)
    n, m = 200, 11
    gain = rng.normal(size=(n, 4, m)) * rng.uniform(1, 300, (n, 1, 1))
    need = rng.normal(size=(n, 4)) * 100
    hess = np.einsum("nji,njk->nik", gain, gain) + np.eye(m)
    lin = np.einsum("nji,nj->ni", gain, need)
    for start in (None, rng.uniform(0, 1, (n, m))):
        x, done = refine.box_quadratic(hess, lin, start)
        assert done.all() and np.all((x >= 0) & (x <= 1))
        for i in range(0, n, 7):
            matrix = np.vstack([gain[i], np.eye(m)])
            rhs = np.concatenate([need[i], np.zeros(m)])
            theirs = scipy.optimize.lsq_linear(matrix, rhs, bounds=(0, 1), tol=1e-12).x
            ours_cost, their_cost = (np.sum((matrix @ v - rhs) ** 2) for v in (x[i], theirs))
            assert ours_cost <= their_cost * (1 + 1e-9) + 1e-12


@pytest.mark.parametrize("preset", ["paper", "moco-squat"])
def test_cop_rows_match_dynamics(preset, rng):
    model = sim.preset(preset)
    q = rng.uniform(model.joint_min * 0.5, model.joint_max * 0.5, (20, 4))
    qd = rng.normal(0, 1, (20, 4))
    a = rng.uniform(0, 0.5, (20, model.nmuscle))
    dyn = sim.evaluate(model, q, qd, a)
    for i in range(20):
        g0, g1, m0, m1 = refine._cop_rows(model, q[i : i + 1], qd[i : i + 1])
        np.testing.assert_allclose(g0 + g1 @ dyn.qdd[i], dyn.grf[i, 1], rtol=1e-9)
        np.testing.assert_allclose((m0 + m1 @ dyn.qdd[i]) / (g0 + g1 @ dyn.qdd[i]), dyn.cop[i], rtol=1e-7, atol=1e-9)


def test_inverse_dynamics_inverts_forward_dynamics(paper, rng):
    q = rng.uniform(paper.joint_min * 0.5, paper.joint_max * 0.5, (10, 4))
    qd = rng.normal(0, 1, (10, 4))
    qdd = rng.normal(0, 5, (10, 4))
    need = refine._torques_needed(paper, q, qd, qdd)
    back, _ = reference.forward_dynamics(paper, q, qd, need + reference.limit_torque(paper, q, qd))
    np.testing.assert_allclose(back, qdd, atol=1e-8)
    for i in range(10):  # the one-state form is the same formula
        np.testing.assert_allclose(refine._torque_needed(paper, q[i : i + 1], qd[i : i + 1], qdd[i]), need[i])


@pytest.mark.parametrize("preset", ["paper", "moco-squat"])
def test_minimum_effort_hold_holds_with_less_effort(preset):
    """Static optimisation holds a pose with less sum a^2 than the least-squares hold; with
    activation dynamics (the paper preset's) no activation is below the model's minimum."""
    model = sim.preset(preset)
    direct = dataclasses.replace(model, activation_dynamics=False)
    for q in (np.zeros(4), np.radians([20.0, 60.0, 50.0, 0.0])):
        for body in (model, direct):
            hold = plan.minimum_effort_hold(body, q)
            dyn = sim.evaluate(body, q[None], np.zeros((1, 4)), hold[None])
            assert np.abs(dyn.qdd).max() < 0.05  # still (within what a 1 N m shortfall allows)
            assert hold.min() >= refine.activation_floor(body) - 1e-12
        mild, _ = sim.hold_activations(direct, q)  # the least-squares hold with a pull to 0.05
        assert np.sum(plan.minimum_effort_hold(direct, q) ** 2) <= np.sum(mild**2) + 1e-9
    assert refine.activation_floor(model) == (model.activation_min if model.activation_dynamics else 0.0)


FORMS = [(2, "equal"), (3, "equal"), (2, "volume"), (3, "volume")]


def _general_minimum(weights, exponent, gain, right, floor):
    """argmin sum w a^p + |gain a - right|^2 over floor <= a <= 1 by L-BFGS-B from several
    starts (an optimiser that knows nothing of the sequential quadratic models)."""

    def f(a):
        residual = gain @ a - right
        return np.sum(weights * a**exponent) + residual @ residual, (
            exponent * weights * a ** (exponent - 1) + 2.0 * gain.T @ residual
        )

    best = None
    for start in (0.0, 0.3, 1.0):
        x0 = np.full(gain.shape[1], max(start, floor))
        out = scipy.optimize.minimize(f, x0, jac=True, method="L-BFGS-B", bounds=[(floor, 1.0)] * len(x0),
                                      options={"ftol": 1e-15, "gtol": 1e-12, "maxiter": 5000})  # fmt: skip
        best = out if best is None or out.fun < best.fun else best
    return best.x, best.fun


def _assert_optimal(a, gradient, floor, scale):
    """First-order (KKT) conditions of a box-bounded minimum at a: zero gradient inside the box,
    pointing inwards at a bound; tolerance 1e-6 of the objective's gradient scale."""
    tol = 1e-6 * max(1.0, float(np.abs(scale).max()))
    inside = (a > floor + 1e-9) & (a < 1.0 - 1e-9)
    assert np.all(np.abs(gradient[inside]) <= tol), (gradient, a)
    assert np.all(gradient[a <= floor + 1e-9] >= -tol) and np.all(gradient[a >= 1.0 - 1e-9] <= tol)


@pytest.mark.parametrize("form", FORMS, ids=[f"p{p}-{w}" for p, w in FORMS])
@pytest.mark.parametrize("preset", ["paper", "moco-squat"])
def test_effort_forms_hold_is_the_general_optimum(preset, form):
    """The hold of a squat pose under each effort form (sum w_i a_i^p, equal or volume weights)
    is the optimum of that objective (torques linear in a at rest, from sim.reference's muscle
    forces at a = 0 and 1): its own first-order conditions hold (the objective is convex, so
    they make it the optimum), and a general bounded optimiser finds nothing lower."""
    exponent, weights_kind = form
    model = sim.preset(preset)
    settings = refine.Refine(effort_exponent=exponent, effort_weights=weights_kind)
    q = np.radians([25.0, 100.0, 90.0, 10.0])[None]
    hold = plan.minimum_effort_hold(model, q[0], settings)
    nm, free, floor = model.nmuscle, ~model.joint_locked, refine.activation_floor(model)
    _, arm = reference.muscle_geometry(model, q)
    force = reference.muscle_force(model, np.repeat(q, 2, 0), np.zeros((2, 4)), np.vstack([np.zeros(nm), np.ones(nm)]))
    tau0, gain = force[0] @ arm[0], (arm[0] * (force[1] - force[0])[:, None]).T
    need = sim.gravity_torque(model, q)[0]
    w = settings.torque_weight
    weights = refine.effort_weights(model, weights_kind)
    if weights_kind == "volume":
        volume = model.f_max * model.l_opt
        np.testing.assert_allclose(weights, volume / volume.mean())
    g, r = w * gain[free], w * (need - tau0)[free]
    _, their_value = _general_minimum(weights, exponent, g, r, floor)
    residual = g @ hold - r
    assert np.sum(weights * hold**exponent) + residual @ residual <= their_value * (1 + 1e-4) + 1e-9
    _assert_optimal(hold, exponent * weights * hold ** (exponent - 1) + 2.0 * g.T @ residual, floor, 2.0 * g.T @ r)
    if (exponent, weights_kind) != (2, "equal"):  # a different objective: a different hold
        assert np.abs(hold - plan.minimum_effort_hold(model, q[0])).max() > 0.01


@pytest.mark.parametrize("form", FORMS[1:], ids=[f"p{p}-{w}" for p, w in FORMS[1:]])
def test_static_effort_of_each_form_is_the_per_sample_optimum(moco, form):
    """The batched static optimisation along a moving nominal (DeGroote-Fregly: torques exactly
    linear in a) gives every sample the general optimiser's activations, and its total is
    sum w a^p dt plus the shortfall."""
    exponent, weights_kind = form
    model = moco
    settings = refine.Refine(effort_exponent=exponent, effort_weights=weights_kind)
    time = np.linspace(0.0, 1.0, 11)
    q = np.outer(1 - time, np.radians([28.6, 114.6, 114.6, 0.0]))
    nominal = refine.Nominal("rise", time, q)
    total, act = refine._static_effort(model, nominal, settings, 10.0, False)
    spline, duration = nominal.spline()
    t = np.linspace(0.0, duration, len(act))
    qs, qds, qdds = spline(t), spline(t, 1), spline(t, 2)
    need = refine._torques_needed(model, qs, qds, qdds)
    tau0, gain = refine._muscle_maps(model, qs, qds)
    free, w = ~model.joint_locked, settings.torque_weight
    weights = refine.effort_weights(model, weights_kind)
    value = 0.0
    for i in range(len(t)):
        g, r = w * gain[i][free], w * (need[i] - tau0[i])[free]
        residual = g @ act[i] - r
        _assert_optimal(act[i], exponent * weights * act[i] ** (exponent - 1) + 2.0 * g.T @ residual, 0.0, 2 * g.T @ r)
        _, their_value = _general_minimum(weights, exponent, g, r, 0.0)
        ours = np.sum(weights * act[i] ** exponent) + residual @ residual
        assert ours <= their_value * (1 + 1e-4) + 1e-9
        value += ours
    assert total == pytest.approx(value * duration / (len(t) - 1), rel=1e-9)


@pytest.mark.parametrize("form", FORMS[:2], ids=[f"p{p}-{w}" for p, w in FORMS[:2]])
@pytest.mark.parametrize("preset", ["paper", "moco-squat"])
def test_static_gradient_is_the_gradient_of_the_minimum(preset, form):
    """``_static_gradient`` at the least-effort activations against central differences of the
    minimum itself, re-solved at every probe: on ``paper`` with balance at states whose COP is
    behind the heel, inside and past the toe (the penalty's both sides), on Moco's model without."""
    model = sim.preset(preset)
    balance = preset == "paper"
    settings = refine.Refine(effort_exponent=form[0], effort_weights=form[1])
    rng = np.random.default_rng(4)
    free = ~model.joint_locked
    n = 9
    q = np.radians([25.0, 90.0, 80.0, 10.0]) * rng.uniform(0.3, 1.0, (n, 1)) + rng.normal(0, 0.05, (n, 4))
    qd, qdd = rng.normal(0, 0.5, (n, 4)), rng.normal(0, 4.0, (n, 4))
    qdd[:3, 0] += 15.0  # shanks thrown forward: the COP behind the heel ...
    qdd[3:6, 0] -= 15.0  # ... and past the toe
    q[6:] *= 0.1  # nearly standing, nearly still: inside
    qd[6:] *= 0.05
    qdd[6:] *= 0.05
    q, qd, qdd = (np.where(free, x, 0.0) for x in (q, qd, qdd))
    spacing = 0.04

    def minimum(states):
        effort, penalty, _ = refine._static_rows(model, *states, settings, balance)
        return spacing * effort + penalty

    states = np.stack([q, qd, qdd])
    _, penalty, act = refine._static_rows(model, *states, settings, balance)
    if balance:
        assert (penalty > 0).sum() >= 4 and (penalty == 0).sum() >= 2
    ours = refine._static_gradient(model, q, qd, qdd, act, settings, balance, spacing)
    step = 1e-6
    for k in range(3):
        for j in np.flatnonzero(free):
            up, down = states.copy(), states.copy()
            up[k, :, j] += step
            down[k, :, j] -= step
            theirs = (minimum(up) - minimum(down)) / (2 * step)
            np.testing.assert_allclose(ours[:, k, j], theirs, rtol=2e-4, atol=2e-4 * (1 + np.abs(theirs).max()))


@pytest.mark.parametrize("preset", ["paper", "moco-squat"])
def test_shape_objective_is_static_effort_and_its_gradient(preset):
    """``optimise_shape``'s objective: its value at any offsets is ``static_effort`` of the motion
    it builds (the spline matrices sample the 50 Hz motion as ``Nominal.spline`` does), its
    gradient matches central differences of that value (joint ranges clipping part of the
    motion included), and the optimiser lowers it."""
    model = sim.preset(preset)
    balance = preset == "paper"
    settings = refine.Refine()
    time = np.linspace(0.0, 2.0, 101)
    s = time / 2.0
    bump = 10 * s**3 - 15 * s**4 + 6 * s**5
    squat = np.where(model.joint_locked, 0.0, np.radians([25.0, 100.0, 90.0, 10.0]))
    nominal = refine.Nominal("poses", time, np.outer(np.sin(np.pi * bump) ** 2, squat), shape_known=False)
    cost, shaped, size = refine._shape_objective(model, nominal, [1.0], settings, balance)
    rng = np.random.default_rng(8)
    x = rng.normal(0, 0.5, size)
    x[: np.count_nonzero(~model.joint_locked)] = -3.0  # the first phase's bump below the range
    lo = shaped(x).q <= model.joint_min + 1e-12
    assert lo.any(), "the test's offsets should reach the joint range"
    value, gradient = cost(x)
    assert value == pytest.approx(refine.static_effort(model, shaped(x), settings, balance=balance), rel=1e-9)
    step = 1e-6
    for i in range(size):
        e = np.zeros(size)
        e[i] = step
        theirs = (cost(x + e, gradient=False) - cost(x - e, gradient=False)) / (2 * step)
        assert gradient[i] == pytest.approx(theirs, rel=1e-3, abs=1e-4 * (1 + abs(value)))
    out, before, after = refine.optimise_shape(model, nominal, [1.0], settings, balance=balance)
    assert after < before
    assert refine.static_effort(model, out, settings, balance=balance) == pytest.approx(after, rel=1e-9)


def test_effort_value_and_form():
    model = sim.preset("paper")
    a = np.full((50, model.nmuscle), 0.2)
    assert refine.effort_value(model, a, 0.01) == pytest.approx(model.nmuscle * 0.04 * 0.5)
    cubic = refine.Refine(effort_exponent=3, effort_weights="volume")
    assert refine.effort_value(model, a, 0.01, cubic) == pytest.approx(model.nmuscle * 0.008 * 0.5)
    assert refine.effort_form(cubic) == "sum a^3 dt, volume-weighted"
    with pytest.raises(InputError, match="effort_exponent = 4"):
        refine.Refine(effort_exponent=4)
    with pytest.raises(InputError, match="effort_weights = 'mass'"):
        refine.Refine(effort_weights="mass")


def test_nominal_easing_starts_from_rest_and_keeps_the_timing():
    t = np.linspace(0, 2, 201)
    q = np.stack([np.sin(t), 0.5 * t, np.zeros_like(t), np.zeros_like(t)], 1)  # moving at t = 0
    nominal = refine.Nominal("x", t, q)
    eased = nominal.eased(0.4)
    spline, duration = eased.spline("free")
    assert duration == pytest.approx(2.0)  # no delay: the ramps catch up inside themselves
    assert np.abs(spline(0.0, 1)).max() < 0.02 and np.abs(spline(duration, 1)).max() < 0.02
    np.testing.assert_allclose(eased.q[0], q[0]) and np.testing.assert_allclose(eased.q[-1], q[-1])
    # ramps 4 v / 2 rad/s^2 capped at 0.4 s at both ends (1 and 0.5 rad/s there); between them
    # the motion is the recording's at its own time, and nowhere faster than 4/3 of it
    middle = (eased.time >= 0.4) & (eased.time <= 1.6)
    original, _ = nominal.spline("free")
    np.testing.assert_allclose(eased.q[middle], original(eased.time[middle]), atol=1e-9)
    fine = np.linspace(0.0, 2.0, 2001)
    assert np.abs(spline(fine, 1)).max() <= 4 / 3 * np.abs(original(fine, 1)).max() + 0.02
    still = refine.Nominal("still", t, np.zeros_like(q))
    assert still.eased() is still
    # a recording cut nearly at rest (0.1 rad/s): a ramp of 0.2 s, starting at 2 rad/s^2
    slow = refine.Nominal("slow", t, np.stack([0.1 * t, *np.zeros((3, len(t)))], 1))
    eased = slow.eased(0.4)
    between = (eased.time >= 0.2 - 1e-9) & (eased.time <= 1.8)
    np.testing.assert_allclose(eased.q[between, 0], 0.1 * eased.time[between], atol=1e-9)
    tau = eased.time[:3]
    np.testing.assert_allclose(eased.q[:3, 0], 0.1 * tau**2 * (0.4 - tau) / 0.04, atol=1e-12)


def test_balanced_nominal_keeps_its_cop_inside(paper):
    """The demo's expert squat from an upright stance (every joint at zero, the COM 0.6 cm in
    front of the ankle) needs a COP behind the heel on this body (the descent); the balanced
    nominal does not, and keeps its start, end and keyframe poses."""
    problem, _, _ = demo.demo_problem(paper, stance_deg=np.zeros(4))
    nominal, times = planner._expert_nominal(problem)
    smooth = nominal.smoothed(2.5)
    before = refine.nominal_cop(paper, smooth, smooth.time)
    moved, change = refine.balanced(paper, smooth, times, 0.03)
    after = refine.nominal_cop(paper, moved, moved.time)
    assert before.min() < paper.heel_x  # the check has something to do
    # the correction is pinned (d = d' = 0) at the first and last samples: the COP there is the
    # spline's own (the last one 1.2 cm from the heel on the demo squat)
    inner = after[1:-1]
    assert inner.min() >= paper.heel_x + 0.015 and inner.max() <= paper.toe_x - 0.015
    assert after.min() >= paper.heel_x
    assert 0 < change < np.radians(5)
    np.testing.assert_allclose(moved.q[0], smooth.q[0], atol=1e-3)
    np.testing.assert_allclose(moved.q[-1], smooth.q[-1], atol=1e-3)


def test_eased_into_range_bends_a_motion_past_an_end_smoothly(paper):
    """``eased_into_range``: a joint that runs past an end of its range is bent inside it,
    monotonically and without a kink (its curvature stays within the bound the tanh bend gives:
    |q''| + 0.77 q'^2 / w; a clip's kink is a curvature of q' / h); a joint that reaches an end
    without passing it, and the stretch of a bent one more than w from the end, are exactly as
    they were."""
    w = np.radians(refine.RANGE_EASE_DEG)
    h = 1e-3
    t = np.arange(0.0, 2.0 + h / 2, h)
    q = np.zeros((len(t), 4))
    top = paper.joint_max
    q[:, 0] = top[0] - 0.15 + 0.25 * np.sin(np.pi * t / 2.0)  # 0.1 rad past the ankle's end
    q[:, 1] = top[1] * np.sin(np.pi * t / 2.0)  # the knee reaches its end, no further
    q[:, 2] = paper.joint_min[2] - 0.05 * np.sin(np.pi * t / 2.0)  # past the hip's lower end
    out = refine.eased_into_range(paper, q)
    np.testing.assert_array_equal(out[:, 1], q[:, 1])
    for j, end in ((0, top[0]), (2, paper.joint_min[2])):
        inside = out[:, j] < end if j == 0 else out[:, j] > end
        assert inside.all()
        far = (end - q[:, j] if j == 0 else q[:, j] - end) >= w  # more than w inside
        np.testing.assert_array_equal(out[far, j], q[far, j])
        assert np.all(np.diff(out[:, j]) * np.diff(q[:, j]) >= 0)  # order kept
        q1, q2 = np.gradient(q[:, j], h), np.gradient(np.gradient(q[:, j], h), h)
        bound = np.abs(q2).max() + 0.77 * (q1**2).max() / w
        assert np.abs(np.diff(out[:, j], 2) / h**2).max() <= 1.05 * bound
    clipped = np.clip(q[:, 0], None, top[0])
    assert np.abs(np.diff(clipped, 2) / h**2).max() > 50 * bound  # what the bound rules out


def test_balanced_keeps_a_motion_pushed_past_a_joint_end_inside_it(paper):
    """A squat whose ankle the recording took past its range (clipped onto the end, then
    smoothed, as the pipeline did before it clipped 0.5 deg inside) sits at the end;
    ``balanced``'s COM corrections push it past, and the motion it returns is eased back inside
    (``eased_into_range``), not clipped onto the end where the tracking has no room (the phone
    video's squat left the ankle's range there and was slowed x1.32 to be followed), with its COP
    still inside the foot."""
    t, q, _ = demo.expert_squat(depth_deg=[40.0, 100.0, 90.0, 10.0])
    q = np.clip(q, paper.joint_min, paper.joint_max)
    smooth = refine.Nominal("clipped at the ankle's end", t, q).smoothed(3.5)
    assert np.degrees(paper.joint_max[0] - smooth.q[:, 0].max()) < 0.05  # at the end
    moved, _ = refine.balanced(paper, smooth, [1.5], 0.03)
    assert np.degrees(paper.joint_max[0] - moved.q[:, 0].max()) > 0.5
    cop = refine.nominal_cop(paper, moved, moved.time)[1:-1]  # the pinned ends are the spline's own
    assert cop.min() >= paper.heel_x and cop.max() <= paper.toe_x


@pytest.fixture(scope="module")
def demo_plan(paper):
    problem, _, _ = demo.demo_problem(paper)
    return problem, plan.plan(problem, "default")


def test_demo_squat_is_believable(demo_plan):
    """Issue 13's targets on the built-in squat (the default: effort cost, expert tempo)."""
    problem, result = demo_plan
    assert result.complete and result.feasible, result.diagnosis
    m = fidelity.metrics(problem, result)
    rise = m["activation_share"]["squat->stand"]
    assert fidelity.group_share(rise, EXTENSORS_PAPER) >= 0.5, rise
    assert fidelity.group_share(rise, fidelity.ANTERIOR) <= 0.35, rise
    # the descent too: with the COM 1.4 cm behind the ankle half-way down (the trunk not
    # leaning forward on the way down) it was led by the tibialis anterior (41% of its effort)
    descent = m["activation_share"]["start->squat"]
    assert fidelity.group_share(descent, fidelity.ANTERIOR) <= 0.35, descent
    assert m["end_activation_excess"] <= 0.05
    assert abs(m["duration_s"] - m["expert_duration_s"]) <= 0.2 * m["expert_duration_s"]
    assert m["angle_rms_deg"] <= 5.0
    for k in result.keyframes:
        assert np.degrees(k.angle_error).max() <= 3.0 and k.com_error.max() <= 0.03
    assert result.stats["refinement"]["nominal"].startswith("expert")
    assert (result.cop >= problem.model.heel_x).all() and (result.cop <= problem.model.toe_x).all()


def test_excitation_for_reaches_the_target_activation():
    """First-order activation dynamics, stepped as the kernels do (explicit Euler, 10 ms rising,
    40 ms falling): the excitation ``excitation_for`` gives lands each activation on its target
    at the interval's end, and is clipped to [0, 1] where the target is out of reach."""
    model = sim.preset("paper")
    a0 = np.array([0.01, 0.2, 0.5, 0.9, 0.3, 0.05])
    target = np.array([0.1, 0.15, 0.7, 0.6, 0.3, 0.95])
    steps, dt = 20, 1e-3
    u = refine.excitation_for(model, a0, target, steps, dt)
    a = a0.copy()
    for _ in range(steps):
        tau = np.where(u > a, model.tau_activation, model.tau_deactivation)
        a = np.clip(a + dt * (u - a) / tau, model.activation_min, 1.0)
    reachable = (u > 0.0) & (u < 1.0)
    np.testing.assert_allclose(a[reachable], target[reachable], atol=1e-12)
    assert reachable[:5].all() and u[5] == 1.0 and a[5] < target[5]  # 0.05 -> 0.95 needs u > 1


def test_plan_with_activation_dynamics_drives_excitations(paper):
    """The paper preset has activation dynamics (``[activation] dynamics = true``): the demo
    squat is followed through them at the expert's pace, no activation below the model's
    minimum, and the ground reaction is smoother than with activations set directly
    (bench/plan_fidelity.py's demo: 450 against 3,966 N/s)."""
    assert paper.activation_dynamics
    dynamic, _, _ = demo.demo_problem(paper)
    direct = dataclasses.replace(paper, activation_dynamics=False)
    problem = dataclasses.replace(dynamic, model=direct, start=plan.standing_start(direct, dynamic.start.q))
    assert dynamic.start.a.min() >= paper.activation_min - 1e-12
    with_dynamics = plan.plan(dynamic, "default")
    without = plan.plan(problem, "default")
    assert with_dynamics.complete and with_dynamics.feasible, with_dynamics.diagnosis
    assert with_dynamics.stats["search_status"].startswith("skipped")  # followed, not searched
    assert with_dynamics.activation.min() >= paper.activation_min - 1e-6
    m_dyn, m_direct = fidelity.metrics(dynamic, with_dynamics), fidelity.metrics(problem, without)
    assert m_dyn["grf_roughness_N_per_s"] < 0.33 * m_direct["grf_roughness_N_per_s"]
    assert abs(m_dyn["duration_s"] - m_dyn["expert_duration_s"]) <= 0.2 * m_dyn["expert_duration_s"]
    assert m_dyn["end_activation_excess"] <= 0.05
    # the excitations are the plan's controls: each interval's held over its steps, and the
    # float64 reference driven by them from the start gives the plan's activations
    assert without.excitation is None
    u, steps = with_dynamics.excitation, dynamic.control_steps
    assert u.shape == with_dynamics.activation.shape
    schedule = u[:-1:steps]
    np.testing.assert_array_equal(u[:-1], np.repeat(schedule, steps, axis=0))
    start = dynamic.start
    ref = reference.rollout(
        dynamic.model,
        start.q[None],
        start.qd[None],
        start.a[None],
        schedule[None],
        steps * len(schedule),
        activation_dynamics=True,
        record_every=steps,
    )
    np.testing.assert_allclose(ref.trajectory.activation[0], with_dynamics.activation[steps::steps], atol=2e-3)
    assert np.abs(u - with_dynamics.activation).max() > 0.01  # they lead the activations


def test_activation_reversals_count_changes_of_direction():
    """Rise then fall: one reversal; flicker every interval: one per sample; a plateau or
    changes below REVERSAL_STEP do not count; muscles add up."""
    t = np.linspace(0.0, 1.0, 51)
    rise_fall = np.sin(np.pi * t) * 0.5
    flicker = 0.2 + 0.05 * (-1.0) ** np.arange(51)
    tiny = 0.2 + 0.004 * (-1.0) ** np.arange(51)
    assert fidelity.activation_reversals(rise_fall[:, None]) == 1
    assert fidelity.activation_reversals(flicker[:, None]) == 49
    assert fidelity.activation_reversals(tiny[:, None]) == 0
    plateau = np.concatenate([np.linspace(0, 0.5, 10), np.full(10, 0.5), np.linspace(0.5, 0.8, 10)])
    assert fidelity.activation_reversals(plateau[:, None]) == 0
    assert fidelity.activation_reversals(np.column_stack([rise_fall, flicker])) == 50


def test_required_friction_is_the_largest_ratio_where_the_feet_carry_load(paper):
    """|F_x| / F_y at its largest, over the samples where the floor carries at least
    FRICTION_LOAD_SHARE of the weight: a large ratio under a nearly unloaded foot (seated) does
    not count; the sign of F_x does not matter; no loaded sample gives (0, None)."""
    import types

    weight = paper.total_mass * paper.gravity
    time = np.array([0.0, 0.1, 0.2, 0.3])
    grf = np.array([[30.0, 0.05 * weight], [-0.3 * weight, weight], [0.2 * weight, 0.5 * weight], [0.0, weight]])
    plan_like = types.SimpleNamespace(time=time, grf=grf)
    mu, at = fidelity.required_friction(paper, plan_like)
    assert mu == pytest.approx(0.4) and at == pytest.approx(0.2)
    seated = types.SimpleNamespace(time=time, grf=grf * [1.0, 0.0] + [0.0, 0.05 * weight])
    assert fidelity.required_friction(paper, seated) == (0.0, None)


def _real_squat(tmp_path, rep=None, *, pelvis=False):
    """The OpenCap marker-mocap squat (5 repetitions) as `muscleplan run squat.mot` plans it:
    written as an OpenSim .mot, read back, auto keyframes, the first repetition (or ``rep``).
    ``pelvis``: with the pelvis's tilt (the torso's lean less the lumbar flexion) as
    ``pelvis_tilt``, as OpenCap's IK .mot carries it (the chain then anchored on the pelvis)."""
    from muscleplan import capture, pipeline

    table = pd.read_csv(Path(__file__).parent / "data" / "opencap-squat" / "mocap_angles.csv")
    columns = ["time_s", "ankle_dorsiflexion_r_deg", "knee_flexion_r_deg", "hip_flexion_r_deg", "lumbar_flexion_deg"]
    values = table[columns].to_numpy() * [1.0, 1.0, 1.0, 1.0, -1.0]  # lumbar flexion -> OpenSim's extension
    names = "time\tankle_angle_r\tknee_angle_r\thip_flexion_r\tlumbar_extension"
    if pelvis:
        tilt = -(table["trunk_lean_deg"] - table["lumbar_flexion_deg"]).to_numpy()  # + backward
        values, names = np.column_stack([values, tilt]), names + "\tpelvis_tilt"
    mot = tmp_path / "squat.mot"
    mot.write_text(
        "opencap squat (mocap, right side)\nversion=1\ninDegrees=yes\nendheader\n"
        + names
        + "\n"
        + "".join("\t".join(f"{v:.4f}" for v in row) + "\n" for row in values)
    )
    extra = {} if rep is None else {"rep": rep}
    kin = capture.read_kinematics(mot)
    return pipeline.retarget_kinematics(kin, source=str(mot), keyframes="auto", **extra).problem()


def test_all_five_real_repetitions_are_followed(tmp_path):
    """``--rep all`` on the real squat: the expert's motion is followed through all five
    repetitions, slowing only the phases that need it. (The last descent needs the most: once
    it was at the largest slowdown, a failure early in the rise after it used to end the
    slowing; now the rise itself is slowed.)"""
    problem = _real_squat(tmp_path, rep="all")
    result = plan.plan(problem, "default")
    assert result.complete and result.feasible, result.diagnosis
    assert result.stats["refinement"]["nominal"].startswith("expert")
    m = fidelity.metrics(problem, result)
    assert m["duration_s"] <= 1.6 * m["expert_duration_s"]
    assert m["end_activation_excess"] <= 0.05


def test_repetitions_that_flow_into_the_next_are_followed_at_the_experts_pace(tmp_path):
    """Repetitions 3 and 5 of the real squat (anchored on its pelvis) end where the expert
    already sways forward (the COM 2.8 cm in the last 0.25 s of the fifth). The smoothed COM
    path arrives at that end at rest, so the balanced motion's COM stays by the recorded one
    (measured: at most 2.3 and 2.7 cm from it; 4.1 and 7.4 cm when the path kept the sway's
    curvature at the end and bent back half-way up the rise) and the plan keeps the expert's
    pace (measured: 2.50 / 2.51 s and 2.62 / 2.58 s; before, 3.22 and 3.20 s, +28% and +24%,
    the COP on the heel through the end of the rise). The other three keep it as well (measured
    -3%, -2% and -1%)."""
    settings = refine.Refine()
    for rep in (1, 2, 3, 4, 5):
        problem = _real_squat(tmp_path, rep=rep, pelvis=True)
        if rep in (3, 5):
            nominal, times = planner._expert_nominal(problem)
            smooth = nominal.eased().smoothed(settings.smoothing_hz)
            moved, _ = refine.balanced(problem.model, smooth, times, settings.cop_margin + 0.015)
            recorded = sim.whole_body_com(problem.model, smooth.spline()[0](moved.time))[:, 0]
            gap = np.abs(sim.whole_body_com(problem.model, moved.q)[:, 0] - recorded).max()
            assert gap <= 0.035, (rep, gap)
        result = plan.plan(problem, "default")
        assert result.complete and result.feasible, result.diagnosis
        m = fidelity.metrics(problem, result)
        assert abs(m["duration_s"] / m["expert_duration_s"] - 1.0) <= 0.2, (rep, m["duration_s"])
        assert m["end_activation_excess"] <= 0.05, (rep, m["end_activation_excess"])


def test_real_squat_activations_do_not_flicker(tmp_path):
    """The OpenCap mocap squat (its first repetition, auto keyframes): the balance correction of
    the expert's motion is smooth, so the activations rise and fall instead of flipping between
    antagonists every 20 ms (measured: 36 reversals/s summed over 12 muscles; 76/s over 11 with
    the correction unfiltered; 11/s with the COM path smoothed as well; a smooth plan has 1-5),
    and the activation dynamics keep the ground reaction smooth (measured 930 N/s; 1,414 before
    the COM path was smoothed; 6,777 with the activations as the controls). The COP moves from
    mid-foot to the forefoot and back instead of rocking heel to toe (its RMS rate: measured
    0.41 m/s; 1.59 m/s before)."""
    problem = _real_squat(tmp_path)
    result = plan.plan(problem, "default")
    assert result.complete and result.feasible, result.diagnosis
    m = fidelity.metrics(problem, result)
    assert m["activation_reversals_per_s"] <= 20.0, m["activation_reversals_per_s"]
    assert m["grf_roughness_N_per_s"] <= 1500.0, m["grf_roughness_N_per_s"]
    cop_rate = np.sqrt(np.mean((np.diff(result.cop) / problem.dt) ** 2))
    assert cop_rate <= 0.6, cop_rate
    rise = list(m["activation_share"].values())[-1]
    assert fidelity.group_share(rise, EXTENSORS_PAPER) >= 0.5, rise


def test_real_squat_anchored_on_its_pelvis_balances_mid_foot(tmp_path):
    """The real squat with its pelvis tilt (as OpenCap's .mot has it): the chain is anchored on
    the pelvis, not summed from the recorded ankle angle, so the trunk leans as the recording's
    torso does (within 1 deg; summed from the foot: 6.4 deg further forward at the deepest pose),
    and at the bottom the plan's COP is further back than where the balance correction leaves
    the foot-summed chain's (measured: 7.1 cm in front of the ankle against 9.5 cm), for less
    effort (0.62 against 0.76) and less correction of the expert's poses."""
    table = pd.read_csv(Path(__file__).parent / "data" / "opencap-squat" / "mocap_angles.csv")
    plans = {}
    for pelvis in (True, False):
        problem = _real_squat(tmp_path, pelvis=pelvis)
        result = plan.plan(problem, "default")
        assert result.complete and result.feasible, result.diagnosis
        plans[pelvis] = problem, result
    problem, result = plans[True]
    ref = problem.reference
    trunk = np.degrees(ref.q @ [1.0, -1.0, 1.0, 1.0])
    lean = np.interp(ref.time, table["time_s"], table["trunk_lean_deg"])
    assert np.abs(trunk - lean).max() < 1.0
    bottom = {k: int(np.argmax(r.q[:, 1])) for k, (_, r) in plans.items()}
    cop = {k: float(r.cop[bottom[k]]) for k, (_, r) in plans.items()}
    toe = problem.model.toe_x
    # summed from the foot, the deepest pose is moved back 3 cm inside the keyframe band
    # (retarget.adapt.REBALANCE_INSIDE_M): its COP 9.5 cm in front of the ankle (17.0 on the band's
    # edge before), for effort 0.76 (0.94 on the edge); anchored on the pelvis, 7.1 cm and 0.62
    assert cop[True] < cop[False] < toe - 0.1, cop
    effort = {k: fidelity.metrics(p, r)["effort"] for k, (p, r) in plans.items()}
    assert effort[True] < 0.85 * effort[False], effort
    change = {k: r.stats["refinement"]["tried"][-1]["balance_change_deg"] for k, (_, r) in plans.items()}
    assert change[True] < change[False], change


def test_balanced_smooths_the_com_path_of_a_real_recording(tmp_path):
    """The real squat's joint angles, replayed on the planar chain, wobble its COM at 2-3 Hz: the
    COP that motion needs swings from far behind the heel to far past the toe. ``balanced``
    smooths the COM's horizontal path (``BALANCE_COM_HZ``) before it keeps the COP inside the
    foot, so the COP moves slowly (measured: RMS rate 0.36 m/s; 1.29 m/s when only the excess
    over the foot's edges is corrected), with the poses changed by under 3 deg."""
    problem = _real_squat(tmp_path)
    model = problem.model
    nominal, times = planner._expert_nominal(problem)
    smooth = nominal.eased().smoothed(refine.Refine().smoothing_hz)
    raw = refine.nominal_cop(model, smooth, smooth.time)
    assert raw.min() < model.heel_x - 0.3 and raw.max() > model.toe_x + 0.3  # the check has something to do

    def cop_rate(com_hz):
        moved, change = refine.balanced(model, smooth, times, 0.03, com_hz=com_hz)
        # the ends of the clamped spline (at rest where the recording still moves) left out
        cop = refine.nominal_cop(model, moved, moved.time)[2:-2]
        assert cop.min() >= model.heel_x and cop.max() <= model.toe_x
        return np.sqrt(np.mean((np.diff(cop) / np.diff(moved.time[2:-2])) ** 2)), change

    smoothed, change = cop_rate(refine.BALANCE_COM_HZ)
    edges_only, _ = cop_rate(None)
    assert smoothed <= 0.6 < 1.0 <= edges_only, (smoothed, edges_only)
    assert change < np.radians(3.5)  # 3.3 deg: the deepest keyframe, moved inside the band, bends the motion


def test_keyframe_is_reached_at_the_nominals_time(tmp_path):
    """The real squat's deepest pose is passed through, not held: the tracking enters its
    tolerances about 0.1 s before the expert gets there. Given the nominal's keyframe times, the
    keyframe counts as reached at the interval nearest its time inside the tolerances, so the
    plan's keyframe time is the expert's, and the motion aligned on it follows the expert within
    2.5 deg RMS (measured 1.4; 4.3 on the previous main, which counted a keyframe at first entry)."""
    problem = _real_squat(tmp_path)
    search = planner._Search(problem, search_preset("default"))
    goals = planner._resolve(problem)
    nominal, times = planner._expert_nominal(problem)
    moved, _ = refine.balanced(problem.model, nominal.eased().smoothed(3.5), times, 0.03)
    common = dict(
        is_goal=lambda g, q, qd: search.is_goal(g, plan.PlanState(q, qd, None)), balance_tol=planner.BALANCE_TOLERANCE
    )
    args = (problem, search.simulator, goals, moved, refine.Refine())
    timed = refine.track(*args, **common, times=times)
    first = refine.track(*args, **common)
    assert timed.ok and first.ok
    interval = problem.control_steps * problem.dt
    at_time, at_first = timed.reached_at[0] * interval, first.reached_at[0] * interval
    assert abs(at_time - times[0]) <= interval + 1e-9 < 0.05 < abs(at_first - times[0]), (at_time, at_first, times)
    result = plan.plan(problem, "default")
    m = fidelity.metrics(problem, result)
    assert m["angle_rms_deg"] <= 2.5, m["angle_rms_deg"]
    assert abs(m["keyframe_time_error_s"][problem.keyframes[0].name]) <= interval + 1e-9


def test_refinement_lowers_the_effort_of_a_searched_plan(paper):
    """With a free tempo the search plans; refinement keeps its motion and keyframes but
    replaces the co-contraction with least-effort activations (the end relaxed too)."""
    stance = np.radians(demo.STANCE_DEG)
    problem = plan.Problem(
        model=paper, start=plan.standing_start(paper, stance), keyframes=demo.squat_keyframes(*demo.expert_squat())
    )
    search = plan.search_preset("default")
    searched = plan.plan(problem, dataclasses.replace(search, refine=plan.Refine(enabled=False)))
    refined = plan.plan(problem, dataclasses.replace(search, refine=plan.Refine(tempo="free")))
    assert searched.complete and refined.complete and refined.feasible
    assert refined.stats["refinement"]["nominal"].startswith("search")
    assert refined.cost_terms["effort"] < 0.7 * searched.cost_terms["effort"]
    hold = plan.minimum_effort_hold(paper, refined.q[-1])
    assert np.max(refined.activation[-1] - hold) <= 0.05
    assert (refined.cop >= paper.heel_x).all() and (refined.cop <= paper.toe_x).all()


def test_paced_times_give_the_natural_peak_speed(paper):
    """A minimum-jerk move of amplitude A over T peaks at 1.875 A / T: the natural pace makes the
    fastest joint of each phase peak at PACE_SPEED, and no phase shorter than PACE_MIN_SECONDS."""
    poses = np.radians([[0, 0, 0, 0], [20, 90, 80, 10], [20, 92, 80, 10], [0, 0, 0, 0]])
    times = planner.paced_times(paper, poses)
    np.testing.assert_allclose(times[0], 1.875 * np.radians(90) / planner.PACE_SPEED)
    np.testing.assert_allclose(np.diff(times)[0], planner.PACE_MIN_SECONDS)  # a 2 deg step
    np.testing.assert_allclose(times[2] - times[1], times[0] * 92 / 90)  # back from 92 deg
    nominal = planner._minimum_jerk("m", poses[0], poses[1:], times)
    speed = np.abs(np.gradient(nominal.q[:, 1], nominal.time))
    assert abs(speed[nominal.time <= times[0]].max() - planner.PACE_SPEED) < 0.01


def test_keyframes_alone_are_followed_at_the_natural_pace(paper):
    """With no expert motion and the expert tempo (the default), the keyframes joined by minimum
    jerk at the natural pace are followed; the search is not needed, and the plan takes far
    less effort than the searched one (``--tempo free``) and reaches each keyframe near its
    paced time."""
    keyframes = demo.squat_keyframes(*demo.expert_squat())
    start = plan.standing_start(paper, np.radians(demo.STANCE_DEG))
    problem = plan.Problem(model=paper, start=start, keyframes=keyframes)
    result = plan.plan(problem, "default")
    assert result.complete and result.feasible, result.diagnosis
    assert result.stats["expansions"] == 0 and result.stats["search_status"].startswith("skipped")
    assert "natural pace" in result.stats["refinement"]["nominal"]
    poses = np.vstack([problem.start.q[None], [kf.q for kf in keyframes]])
    paced = planner.paced_times(paper, poses)
    for k, t in zip(result.keyframes[:-1], paced[:-1]):
        assert abs(k.time - t) <= 0.25 * t
    searched = plan.plan(problem, plan.search_preset("default", refine=plan.Refine(enabled=False)))
    assert result.cost_terms["effort"] < 0.7 * searched.cost_terms["effort"]
    assert np.max(result.activation[-1] - plan.minimum_effort_hold(paper, result.q[-1])) <= 0.05


MOCO_EFFORT = 0.314564
"""Objective (sum u^2 dt) of Moco's optimal 1 s rise (reference/moco/moco_rise_1s_solution.sto)."""


def _moco_rise(model, *, demonstrated: bool):
    """Rising from Moco's squat pose to standing in Moco's 1 s, foot welded (balance off): with
    Moco's optimal motion as the expert's, or with the two poses only."""
    from tests.test_opensim_agreement import OPENSIM, _moco_solution

    t, q, _, column = _moco_solution()
    start = plan.standing_start(model, q[0])
    stand = plan.Keyframe(q=q[-1], qd=np.zeros(4), velocity_tol=0.1, time=float(t[-1]), name="stand")
    reference = plan.Reference(t, q) if demonstrated else plan.Reference(t[[0, -1]], q[[0, -1]])
    problem = plan.Problem(model=model, start=start, keyframes=(stand,), balance=False, reference=reference)
    activations = {ours: column(f"/forceset/{theirs}") for ours, theirs in OPENSIM.items()}
    return problem, t, activations


@pytest.mark.parametrize("demonstrated", [True, False], ids=["moco-motion", "poses-only"])
def test_moco_rise_effort_against_mocos_optimum(moco, demonstrated):
    """Issue 13's targets on the Moco rise: effort <= 1.25 x Moco's optimum, activations
    correlating >= 0.8 with Moco's. With the poses only, the minimum-jerk motion between them is
    reshaped for least effort (no expert shape to keep); Moco's own motion keeps its shape."""
    problem, t, theirs = _moco_rise(moco, demonstrated=demonstrated)
    result = plan.plan(problem, "default")
    assert result.complete and result.feasible, result.diagnosis
    nominal = result.stats["refinement"]["nominal"]
    assert nominal.startswith("expert") and (("reshaped" in nominal) != demonstrated), nominal
    assert result.cost_terms["effort"] <= 1.25 * MOCO_EFFORT
    ours_t = result.time / result.time[-1]
    ours = np.concatenate([np.interp(t / t[-1], ours_t, result.activation[:, moco.muscle_index(n)]) for n in theirs])
    assert np.corrcoef(ours, np.concatenate(list(theirs.values())))[0, 1] >= 0.8
    shares = fidelity.metrics(problem, result)["activation_share"]["start->stand"]
    assert fidelity.group_share(shares, fidelity.EXTENSORS) >= 0.5
    assert result.time[-1] <= 1.3  # Moco's 1 s, 1.15 x at most, and coming to rest


def test_effort_cost_keeps_the_energy_bound_admissible(paper, rng):
    """h_energy(S0 -> S1) <= g(S0 -> S1) when g includes effort (CostWeights.effort > 0, with
    smaller work weights): effort adds a non-negative term and the work terms keep their bound
    scaled by their weights (heuristics module text), on sampled transitions in range."""
    weights = plan.CostWeights(torque=0.1, segment=0.1, muscle=0.1, effort=100.0)
    simulator = sim.Simulator(paper)
    q = rng.uniform(paper.joint_min * 0.3, paper.joint_max * 0.3, (256, 4))
    qd = rng.normal(0, 0.5, (256, 4))
    a = rng.uniform(0, 0.3, (256, paper.nmuscle))
    control = np.clip(a + rng.normal(0, 0.1, a.shape), 0, 1)
    out = simulator.rollout(q, qd, a, control, 100)
    g = weights.total(out.torque_work, out.segment_work, out.muscle_work, out.effort, 0.1)
    energy, trans = heuristics.mechanical_energy(paper, out.q, out.qd)
    # (the balance flag does not matter to the bound: the foot is welded in the dynamics)
    inside = ((out.flags & ~sim.FLAG_BALANCE) == 0) & np.all((out.q > paper.joint_min) & (out.q < paper.joint_max), 1)
    checked = 0
    for i in np.flatnonzero(inside):
        goal = heuristics.Goal(out.q[i], out.qd[i], None, 0.0, None, 0.0, None, float(energy[i]), float(trans[i]))
        h = heuristics.energy_bound(paper, weights, goal, q[i : i + 1], qd[i : i + 1])[0]
        assert h <= g[i] * (1 + 1e-3) + 1e-3, (i, h, g[i])
        checked += 1
    assert checked > 50
    assert np.all(out.effort[inside] > 0) and weights.effort > 0  # the effort term is in g


def test_searched_plan_relaxed_at_its_end(moco):
    """When no motion can be followed, the searched plan is kept as it is and then held at its
    last pose with minimum-effort activations until they are back at the hold."""
    start = plan.standing_start(moco, np.array([0.5, 2.0, 2.0, 0.0]))
    stand = plan.Keyframe(q=np.zeros(4), qd=np.zeros(4), velocity_tol=0.1, name="stand")
    problem = plan.Problem(model=moco, start=start, keyframes=(stand,), balance=False)
    search = plan.search_preset("default", via_spacing=None, refine=plan.Refine(enabled=False))
    searched = plan.plan(problem, search)
    assert searched.complete
    state = planner._Search(problem, dataclasses.replace(search, refine=plan.Refine()))
    tried = []
    relaxed = planner._relax_end(problem, state, searched, tried)
    assert relaxed is not None and relaxed.complete and relaxed.feasible, tried
    n = len(searched.time)
    np.testing.assert_array_equal(relaxed.q[:n], searched.q)  # the searched motion, unchanged
    assert relaxed.time[-1] >= searched.time[-1]
    hold = plan.minimum_effort_hold(moco, relaxed.q[-1])
    assert np.max(relaxed.activation[-1] - hold) <= 0.05
    assert np.max(searched.activation[-1] - plan.minimum_effort_hold(moco, searched.q[-1])) > 0.05
