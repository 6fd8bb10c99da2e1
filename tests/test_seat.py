"""The seat: a unilateral spring-damper with friction under the thigh (``Model.seat``)."""

import copy
import dataclasses
import tomllib

import numpy as np
import pytest
import scipy.optimize
from muscleplan import sim
from muscleplan.sim import reference
from muscleplan.sim.model_io import PRESET_DIR
from muscleplan.sim.types import SEAT_POINTS

SITTING = np.array([0.0, np.pi / 2, np.pi / 2, 0.0])  # shank upright, thigh level, trunk upright


def _seated(name="paper"):
    """The preset with a seat under its thighs in SITTING (``sim.seat_under``)."""
    return sim.seat_under(sim.preset(name), SITTING)


SLUMPED = np.radians([0.0, 90.0, 70.0, 30.0])
"""Where the search for the relaxed sitting pose starts: the trunk slumped forward."""


def _relaxed_sitting(model):
    """The pose where gravity, the passive tissues and the seat balance with every muscle off and
    no friction, the trunk slumped forward (Levenberg-Marquardt from ``SLUMPED``: Powell's hybrid method
    wanders off on the seat's kinks, depending on the last bit of rounding; from an upright
    trunk the search may instead find the body lying back past the seat, hip near 0)."""
    off = np.zeros((1, model.nmuscle))
    # the one that needs no friction: the seat's static friction would hold a whole family of them
    frictionless = dataclasses.replace(model, seat=model.seat * [1, 1, 1, 1, 1, 1, 0])
    solution = scipy.optimize.root(
        lambda x: reference.dynamics(frictionless, x[None], np.zeros((1, 4)), off).qdd[0],
        SLUMPED,
        method="lm",
        tol=1e-12,
    )
    assert solution.success and np.degrees(solution.x[2]) > 30.0  # sitting, trunk over the thighs
    return solution.x[None]


def test_seat_force_closed_form():
    """At a pose sunk 5 mm into the seat and at rest, each contact point inside the seat gets
    N = k pen straight up, the joint-space force is the virtual work of those forces (central
    differences of the points' heights), and a point beyond the front edge gets nothing."""
    model = _seated()
    stiffness, friction = model.seat[4], model.seat[6]
    q = SITTING[None]
    lowered = dataclasses.replace(model, seat=model.seat + [0.005, 0, 0, 0, 0, 0, 0])
    seat = reference.seat_reaction(lowered, q, np.zeros((1, 4)))
    np.testing.assert_allclose(seat.force[0, :, 1], stiffness * 0.005, rtol=1e-12)
    np.testing.assert_allclose(seat.force[0, :, 0], 0.0, atol=1e-12)

    def heights(qq):
        kin = reference.kinematics(model, qq)
        return [kin.joint_pos[:, 1, 1] + s * (kin.joint_pos[:, 2, 1] - kin.joint_pos[:, 1, 1]) for s in SEAT_POINTS]

    h = 1e-7
    for j in range(4):
        step = np.zeros(4)
        step[j] = h
        work = sum(
            f * (up - down) / (2 * h)
            for f, up, down in zip(seat.force[0, :, 1], heights(q + step), heights(q - step), strict=True)
        )
        assert seat.generalised[0, j] == pytest.approx(float(work[0]), abs=1e-4)
    beyond = dataclasses.replace(lowered, seat=lowered.seat - [0, 0.25, 0, 0, 0, 0, 0])  # front edge moved back
    off = reference.seat_reaction(beyond, q, np.zeros((1, 4)))
    assert off.force[0, 0, 1] > 0 and off.force[0, 1, 1] == 0.0  # mid-thigh is now past the edge
    # sliding: friction opposes the motion, capped at mu N
    moving = reference.seat_reaction(lowered, q, np.array([[1.0, 0.0, 0.0, 0.0]]))
    assert np.all(np.abs(moving.force[0, :, 0]) <= friction * moving.force[0, :, 1] + 1e-9)
    assert sim.preset("paper").has_seat is False
    with pytest.raises(ValueError, match=r"not a sitting pose"):
        sim.seat_under(sim.preset("paper"), SITTING, tissue=0.5)


@pytest.mark.parametrize("lanes", [1, None])
def test_kernels_match_reference_with_a_seat(rng, lanes):
    """Both kernels with the seat, around the sitting pose (on, off and at the edge of the seat,
    sliding): states, flags, COP margins and the final seat force as the float64 reference."""
    model = _seated()
    q = SITTING[None] + rng.normal(0.0, 0.06, (48, 4))
    qd = rng.normal(0.0, 0.4, (48, 4))
    a = rng.uniform(0.0, 0.4, (48, model.nmuscle))
    got = sim.Simulator(model, lanes=lanes).rollout(q, qd, a, a, 100)
    ref = reference.rollout(model, q, qd, a, a, 100)
    np.testing.assert_allclose(got.q, ref.q, atol=2e-5)
    np.testing.assert_array_equal(got.flags, ref.flags)
    np.testing.assert_allclose(got.seat_force, ref.seat_force, atol=0.05)
    ok = ref.flags == 0
    np.testing.assert_allclose(got.cop_margin[ok], ref.cop_margin[ok], atol=1e-4)
    assert (ref.seat_force > 0).sum() >= 10 and (ref.seat_force == 0).sum() >= 1


def test_seat_carries_a_relaxed_body_at_rest():
    """Every muscle off: the seat, the feet and the passive tissues hold a sitting body (a
    slumped trunk, as when sitting relaxed) for 1 s, balanced on the foot, with the seat
    carrying most of the weight and the foot's COP where the static balance puts it."""
    model = _seated()
    q = _relaxed_sitting(model)
    off = np.zeros((1, model.nmuscle))
    out = sim.Simulator(model).rollout(q, np.zeros((1, 4)), off, off, 1000, record_every=100)
    assert out.flags[0] == 0
    np.testing.assert_allclose(out.trajectory.q[0], np.repeat(q, 10, 0), atol=np.radians(0.2))
    weight = model.total_mass * model.gravity
    assert 0.8 * weight < out.seat_force[0] < weight
    dyn = reference.dynamics(model, q, np.zeros((1, 4)), off)
    assert dyn.seat_force[0, 1] == pytest.approx(out.seat_force[0], rel=1e-3)
    assert dyn.grf[0, 1] + dyn.seat_force[0, 1] == pytest.approx(weight, rel=1e-9)  # feet + seat = weight
    # the same body without the seat falls
    free = sim.Simulator(dataclasses.replace(model, seat=np.zeros(7))).rollout(q, np.zeros((1, 4)), off, off, 300)
    assert free.flags[0] != 0 or np.abs(free.q - q).max() > np.radians(5)


@pytest.mark.parametrize("lanes", [1, None])
def test_seat_friction_holds_the_thigh_until_mu_n(lanes):
    """Static friction: from relaxed sitting, hamstrings at 0.08 pull the thigh forward over the
    seat with about 93 N. At mu = 0.6 the friction holds it (the hip moves < 0.1 mm in 0.3 s;
    a viscous friction of 2 x 2000 N s/m let it creep 7 mm); at mu = 0.05 (2.3 % of the load
    it can bear) the thigh slides (> 2 cm) with the friction at mu N against it. Both kernels
    as the reference."""
    model = _seated()
    q = _relaxed_sitting(model)
    act = np.zeros((1, model.nmuscle))
    act[0, model.muscle_index("hamstrings")] = 0.08
    for mu, moved in ((0.6, lambda dx: abs(dx) < 1e-4), (0.05, lambda dx: dx > 0.02)):
        slippery = dataclasses.replace(model, seat=model.seat * [1, 1, 1, 1, 1, 1, 0] + [0, 0, 0, 0, 0, 0, mu])
        got = sim.Simulator(slippery, lanes=lanes).rollout(q, np.zeros((1, 4)), act, act, 300)
        ref = reference.rollout(slippery, q, np.zeros((1, 4)), act, act, 300)
        np.testing.assert_allclose(got.q, ref.q, atol=2e-5)
        assert got.flags[0] == 0 and got.seat_force[0] > 0
        hip = [reference.kinematics(slippery, x).joint_pos[0, 2, 0] for x in (q, got.q)]
        assert moved(hip[1] - hip[0]), (mu, hip[1] - hip[0])
        dyn = reference.dynamics(slippery, got.q, got.qd, act)
        friction, normal = dyn.seat_force[0]
        if mu < 0.1:
            assert friction == pytest.approx(-mu * normal, rel=1e-6)  # sliding forward: mu N backwards
        else:
            assert -mu * normal < friction < -50.0  # holding the pull, inside the cone


def test_seat_releases_at_seat_off():
    """From relaxed sitting, the vasti at 0.8 (open loop: no forward lean, so the body then tips
    backwards) lift the thighs off the seat: the seat force falls to zero and stays there while
    the hip rises above the seat."""
    model = _seated()
    q = _relaxed_sitting(model)
    act = np.zeros((1, model.nmuscle))
    act[0, model.muscle_index("vasti")] = 0.8
    simulator = sim.Simulator(model)
    forces, hips = [], []
    state = (q, np.zeros((1, 4)), act)
    for _ in range(60):  # 5 ms at a time, to watch the contact
        out = simulator.rollout(*state, act, 5)
        state = (out.q, out.qd, out.activation)
        forces.append(out.seat_force[0])
        hips.append(reference.kinematics(model, out.q).joint_pos[0, 2, 1])
    forces, hips = np.array(forces), np.array(hips)
    off = np.flatnonzero(forces == 0.0)
    assert forces[0] > 0 and off.size, forces
    assert np.all(forces[off[0] :] == 0.0)  # released, not bouncing
    level = model.seat[0] + model.seat[3]
    assert hips[-1] > level + 0.02 and hips[off[0]] >= level - 1e-3


def test_seat_in_model_files():
    """[seat] in a model file: defaults for everything but height and front edge; errors name
    the field."""
    base = tomllib.loads((PRESET_DIR / "paper.toml").read_text())
    doc = copy.deepcopy(base)
    doc["seat"] = {"height": 0.45, "front_x": 0.05, "source": "a test chair"}
    model = sim.model_from_dict(doc, origin="chair.toml")
    assert model.has_seat and model.seat[:2].tolist() == [0.45, 0.05] and model.sources["seat"] == "a test chair"
    np.testing.assert_allclose(model.seat[2:], [0.45, 0.08, 5.0e4, 3.0e3, 0.6])
    for change, message in (
        ({"height": 0.0, "front_x": 0.0}, r"chair.toml: seat.height = 0.0: expected a value > 0"),
        ({"height": 2.0, "front_x": 0.0}, r"seat.height = 2.0: expected a seat height below 1.5 m"),
        ({"front_x": 0.0}, r"seat: missing required key 'height'"),
        ({"height": 0.4, "front_x": 0.0, "cushion": 1}, r"seat: unknown key\(s\) cushion"),
    ):
        doc = copy.deepcopy(base)
        doc["seat"] = change
        with pytest.raises(ValueError, match=message):
            sim.model_from_dict(doc, origin="chair.toml")


def test_statics_and_refinement_see_the_seat():
    """The hold solve and the planner's inverse dynamics and COP rows include the seat: relaxed
    sitting needs only the passive fibres' torque, and the COP rows with the seat's friction
    give the feet's COP of the dynamics."""
    from muscleplan.plan import refine

    model = _seated()
    q = _relaxed_sitting(model)
    passive = reference.muscle_torque(
        model, q, reference.muscle_force(model, q, np.zeros((1, 4)), np.zeros((1, model.nmuscle)))
    )
    np.testing.assert_allclose(sim.gravity_torque(model, q), passive, atol=1e-6)
    act, residual = sim.hold_activations(model, q)
    assert np.abs(residual).max() < 1e-3 and act.max() < 0.1
    rng = np.random.default_rng(5)
    qs = q + rng.normal(0.0, 0.03, (6, 4))
    qd = rng.normal(0.0, 0.3, (6, 4))
    a = rng.uniform(0.0, 0.3, (6, model.nmuscle))
    dyn = reference.dynamics(model, qs, qd, a)
    # the rows and the torques leave out the seat's friction F (the plan chooses it): F at the
    # seat's height h moves the feet's COP by h F / load and adds row F to the joint torques
    seat, friction = reference.seat_reaction(model, qs, qd), dyn.seat_force[:, 0]
    g0, g1, m0, m1 = refine._cop_rows_batch(model, qs, qd)
    moment = m0 + np.einsum("nj,nj->n", m1, dyn.qdd) + seat.lever * friction
    np.testing.assert_allclose(moment / (g0 + np.einsum("nj,nj->n", g1, dyn.qdd)), dyn.cop, atol=1e-9)
    muscle = reference.muscle_torque(model, qs, reference.muscle_force(model, qs, qd, a))
    needed = refine._torques_needed(model, qs, qd, dyn.qdd) - seat.row * friction[:, None]
    np.testing.assert_allclose(needed, muscle, atol=1e-8)
    assert (dyn.seat_force[:, 1] > 0).sum() >= 3 and np.abs(friction).max() > 10.0
