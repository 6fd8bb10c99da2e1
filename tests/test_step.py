"""Each stage of the step (``sim.step``) alone against the float64 reference (``sim.reference``),
for T = float (the CUDA kernel's value type) and T = 8 lanes (the CPU kernel's).

A probe kernel runs the stages on reference inputs where a stage takes another stage's output
(the muscle force gets the reference fibre projection and rate, the ground reaction the
reference accelerations), so each check holds one stage. Outputs are poisoned with NaN first.
"""

import dataclasses

import numpy as np
import pytest
import warp as wp
from muscleplan import sim
from muscleplan.sim import arrays, ops, paths, reference, step
from muscleplan.sim.types import SEAT_STICK_TIME

from tests.conftest import random_states

SITTING = np.array([0.0, np.pi / 2, np.pi / 2, 0.0])
S = np.array([[1, 0, 0, 0], [1, -1, 0, 0], [1, -1, 1, 0], [1, -1, 1, 1]], float)  # phi = S q
DT = 0.002
NBATCH = 64


def _pulleys(model):
    """``model`` with every path of order 1 (constant moment arms): the ``linear`` variant."""
    rows = [paths.pulley(float(model.l_rest[i]), model.moment_arm[i], np.zeros(4)) for i in range(model.nmuscle)]
    joints, layout, order = (np.array(column) for column in zip(*rows, strict=True))
    return dataclasses.replace(model, path_joints=joints, path_coef=layout, path_order=order)


def _columns(nm):
    """The probe's output row: each output's column slice, and the row's width."""
    names = [("along", nm), ("arm", 4 * nm), ("force", nm), ("torque", 4), ("effort", 1), ("power", 1),
             ("after", nm), ("passive", 4), ("w", 8), ("u", 8), ("shift", 4), ("seat", 4),
             ("seat_q", 4), ("seat_n", 4), ("seat_row", 4), ("seat_need", 4), ("pdd", 4), ("grf", 3),
             ("inside", 1), ("segment", 1)]  # fmt: skip
    columns, start = {}, 0
    for name, width in names:
        columns[name] = slice(start, start + width)
        start += width
    return columns, start


def _probe(model, lanes):
    """A kernel writing every stage's outputs for NBATCH candidates, ``lanes`` per thread."""
    nm = model.nmuscle
    o = ops.ops(lanes)
    T, J, M = o.T, o.joints, o.muscles
    st = step.stages(lanes, nm, model.nbody, False, arrays.model_variant(model))
    col = {name: columns.start for name, columns in _columns(nm)[0].items()}
    c_along, c_arm, c_force, c_torque = col["along"], col["arm"], col["force"], col["torque"]
    c_effort, c_power, c_after, c_passive = col["effort"], col["power"], col["after"], col["passive"]
    c_w, c_u, c_shift, c_seat, c_seat_q = col["w"], col["u"], col["shift"], col["seat"], col["seat_q"]
    c_pdd, c_grf, c_inside, c_segment = col["pdd"], col["grf"], col["inside"], col["segment"]
    c_seat_n, c_seat_row, c_seat_need = col["seat_n"], col["seat_row"], col["seat_need"]
    Array = wp.array2d(dtype=float)

    if lanes == 1:

        @wp.func
        def load(x: Array, base: int, j: int):
            return x[base, j]

        @wp.func
        def store(x: Array, base: int, j: int, value: T):
            x[base, j] = value

    else:

        @wp.func
        def load(x: Array, base: int, j: int):
            out = T(0.0)
            for lane in range(lanes):
                out[lane] = x[base + lane, j]
            return out

        @wp.func
        def store(x: Array, base: int, j: int, value: T):
            for lane in range(lanes):
                x[base + lane, j] = value[lane]

    # as the rollout kernels are built (sim.lanes): no adjoint, lane loops kept as loops
    options = {"enable_backward": False, "cpu_compiler_flags": "-march=native -ffp-contract=fast -fno-unroll-loops"}

    @wp.kernel(module="unique", module_options=options)
    def probe(
        model: arrays.ModelArrays,
        q_in: Array,
        qd_in: Array,
        act_in: Array,
        excitation_in: Array,
        along_in: Array,
        rate_in: Array,
        tau_in: Array,
        pdd_in: Array,
        out: Array,
    ):
        base = wp.tid() * lanes
        q, qd, tau, pdd_ref = J(0.0), J(0.0), J(0.0), J(0.0)
        for j in range(4):
            q[j] = load(q_in, base, j)
            qd[j] = load(qd_in, base, j)
            tau[j] = load(tau_in, base, j)
            pdd_ref[j] = load(pdd_in, base, j)
        act, excitation = M(0.0), M(0.0)
        for i in range(nm):
            act[i] = load(act_in, base, i)
            excitation[i] = load(excitation_in, base, i)
            along, r = st.muscle_geometry(model.muscle_rows, model.path_coef, model.path_info[i], i, q)
            store(out, base, c_along + i, along)
            for j in range(4):
                store(out, base, c_arm + 4 * i + j, r[j])
            f = st.muscle_force(model.muscle_rows, i, act[i], load(along_in, base, i), load(rate_in, base, i))
            store(out, base, c_force + i, f)
        torque, after, effort, power = st.muscle_torques(model, q, qd, excitation, act, 1, DT)
        passive = st.joint_passive(model, q, qd)
        cosp, sinp, phid, wx, wy, ux, uy, shift, grow = st.chain_kinematics(model, q, qd)
        seat_n, seat_q, row, need = st.seat_reaction(model, qd, phid, wx, wy, shift)
        pdd_n = st.link_accelerations(model, tau, phid, wx, wy, ux, uy, shift, grow, seat_q)
        pdd, seat = st.seat_held(model, tau, phid, wx, wy, ux, uy, shift, grow, seat_n, seat_q, row, need, pdd_n)
        grf_x, grf_y, moment = st.ground_reaction(model, tau, phid, pdd_ref, ux, uy, shift, seat)
        inside = st.support_margin(model, moment, grf_y, seat)
        segment = st.segment_power(model, cosp, sinp, phid, pdd_ref, wx, wy, shift, qd[1])
        for j in range(4):
            store(out, base, c_torque + j, torque[j])
            store(out, base, c_passive + j, passive[j])
            store(out, base, c_w + j, wx[j])
            store(out, base, c_w + 4 + j, wy[j])
            store(out, base, c_u + j, ux[j])
            store(out, base, c_u + 4 + j, uy[j])
            store(out, base, c_shift + j, shift[j])
            store(out, base, c_seat + j, seat[j])
            store(out, base, c_seat_q + j, seat_q[j])
            store(out, base, c_seat_n + j, seat_n[j])
            store(out, base, c_seat_row + j, row[j])
            store(out, base, c_seat_need + j, need[j])
            store(out, base, c_pdd + j, pdd[j])
        for i in range(nm):
            store(out, base, c_after + i, after[i])
        store(out, base, c_effort, effort)
        store(out, base, c_power, power)
        store(out, base, c_grf, grf_x)
        store(out, base, c_grf + 1, grf_y)
        store(out, base, c_grf + 2, moment)
        store(out, base, c_inside, inside)
        store(out, base, c_segment, segment)

    return probe


MODELS = {
    "paper": lambda: sim.preset("paper"),
    "moco-squat": lambda: sim.preset("moco-squat"),  # DeGroote-Fregly, translating knee
    "pulleys": lambda: _pulleys(sim.preset("paper")),  # constant moment arms
    "seated": lambda: sim.seat_under(sim.preset("paper"), SITTING),
}


def _states(name, model, rng):
    if name == "seated":  # around sitting: on, off and at the edge of the seat, sliding
        q = SITTING[None] + rng.normal(0.0, 0.06, (NBATCH, 4))
        return q, rng.normal(0.0, 0.4, (NBATCH, 4)), rng.uniform(0.02, 0.4, (NBATCH, model.nmuscle))
    return random_states(model, rng, NBATCH)


def _run(model, lanes, q, qd, a, excitation):
    """The probe's outputs (named columns) and the reference it was fed from."""
    dyn = reference.dynamics(model, q, qd, a)
    length, _ = reference.muscle_geometry(model, q)
    inputs = [q, qd, a, excitation, length - model.l_tendon, dyn.muscle_rate]
    inputs += [dyn.joint_torque + dyn.passive_torque, dyn.qdd @ S.T]
    device_inputs = [wp.array(np.ascontiguousarray(x, np.float32), dtype=float, device="cpu") for x in inputs]
    col, width = _columns(model.nmuscle)
    out = wp.full((NBATCH, width), float("nan"), dtype=float, device="cpu")  # poisoned
    device_model = arrays.put_model(model, "cpu")
    wp.launch(_probe(model, lanes), dim=NBATCH // lanes, inputs=[device_model, *device_inputs, out], device="cpu")
    got = out.numpy().astype(np.float64)
    assert np.isfinite(got).all()
    return {name: got[:, columns] for name, columns in col.items()}, dyn


def _knee_centre_acceleration(model, q, qd):
    """The knee centre's acceleration at qdd = 0 by central differences along q + h qd [m/s^2]."""
    h = 1e-3
    pos = [reference.kinematics(model, q + s * h * qd).joint_pos[:, 1] for s in (1.0, 0.0, -1.0)]
    return (pos[0] - 2.0 * pos[1] + pos[2]) / h**2


# T = float for every variant; 8 lanes for the variants whose code differs most (each 8-lane
# probe takes 0.5-2.5 minutes to compile on 2 cores; sim.lanes' rollouts are held to lanes=1 too).
CASES = [(name, 1) for name in MODELS] + [("moco-squat", 8), ("pulleys", 8)]


@pytest.mark.parametrize(("name", "lanes"), CASES)
def test_stages_match_reference(name, lanes, rng):
    model = MODELS[name]()
    q, qd, a = _states(name, model, rng)
    excitation = rng.uniform(0.0, 1.0, a.shape)
    got, dyn = _run(model, lanes, q, qd, a, excitation)
    nm = model.nmuscle
    # muscle geometry: L(q) - l_tendon and r = -dL/dq
    length, arm = reference.muscle_geometry(model, q)
    np.testing.assert_allclose(got["along"], length - model.l_tendon, rtol=0, atol=2e-6)
    np.testing.assert_allclose(got["arm"].reshape(NBATCH, nm, 4), arm, rtol=0, atol=2e-6)
    # muscle force at the reference fibre state
    scale = model.f_max[None]
    np.testing.assert_allclose(got["force"] / scale, dyn.muscle_force / scale, rtol=0, atol=3e-6)
    # muscle torques, effort and power at the activations (the step's own geometry and force)
    np.testing.assert_allclose(got["torque"], dyn.joint_torque, rtol=2e-5, atol=2e-3)
    np.testing.assert_allclose(got["effort"][:, 0], (a**2).sum(1), rtol=1e-6)
    np.testing.assert_allclose(got["power"][:, 0], np.abs(dyn.muscle_force * dyn.muscle_rate).sum(1), rtol=2e-5)
    # activation dynamics: one explicit Euler step of da/dt = (u - a) / tau, clamped
    tau = np.where(excitation > a, model.tau_activation, model.tau_deactivation)
    want = np.clip(a + DT * (excitation - a) / tau, model.activation_min, 1.0)
    np.testing.assert_allclose(got["after"], want, rtol=0, atol=2e-7)
    # joint limits and damping
    np.testing.assert_allclose(got["passive"], dyn.passive_torque, rtol=1e-5, atol=1e-3)
    # kinematics: w_k = next joint - joint k; u_k = own bodies' m (p - joint k) + mass above x w_k
    kin = reference.kinematics(model, q, qd)
    w = np.zeros((NBATCH, 4, 2))
    w[:, :3] = np.diff(kin.joint_pos, axis=1)
    u = np.zeros((NBATCH, 4, 2))
    for k in range(4):
        own = model.body_link == k
        offset = kin.body_pos[:, own] - kin.joint_pos[:, k, None]
        u[:, k] = np.einsum("b,nbc->nc", model.body_mass[own], offset)
        u[:, k] += model.body_mass[model.body_link > k].sum() * w[:, k]
    np.testing.assert_allclose(got["w"].reshape(NBATCH, 2, 4).transpose(0, 2, 1), w, rtol=0, atol=1e-6)
    np.testing.assert_allclose(got["u"].reshape(NBATCH, 2, 4).transpose(0, 2, 1), u, rtol=0, atol=3e-5)
    # the knee centre: slide D = d knee / d q_knee, its acceleration at qdd = 0 less the shank's turn
    slide = kin.joint_jacobian[:, 1, :, 1]
    phid0 = qd[:, 0]
    centre = _knee_centre_acceleration(model, q, qd) + w[:, 0] * phid0[:, None] ** 2
    np.testing.assert_allclose(got["shift"][:, :2], slide, rtol=0, atol=1e-6)
    np.testing.assert_allclose(got["shift"][:, 2:], centre, rtol=0, atol=2e-5)
    assert model.knee_translates == (np.abs(slide).max() > 1e-3)
    # the seat: its normal forces' total, their moment about the floor under the ankle, J^T F in
    # joint space; what its friction needs (the row, mu N, the slip's rate, the lever); with the
    # friction, the total and moment that the dynamics see
    seat = reference.seat_reaction(model, q, qd)
    np.testing.assert_allclose(got["seat_n"][:, :2], seat.total, rtol=1e-5, atol=2e-2)
    np.testing.assert_allclose(got["seat_n"][:, 2], seat.moment, rtol=1e-5, atol=1e-2)
    np.testing.assert_allclose(got["seat_q"] @ S, seat.generalised, rtol=1e-5, atol=1e-2)
    np.testing.assert_allclose(got["seat_row"] @ S, seat.row, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(got["seat_need"][:, 0], seat.limit, rtol=1e-5, atol=1e-2)
    rate = seat.slip / SEAT_STICK_TIME + seat.slip_bias
    np.testing.assert_allclose(got["seat_need"][:, 1], rate, rtol=1e-5, atol=1e-3)
    on = seat.limit > 0
    np.testing.assert_allclose(got["seat_need"][on, 2], seat.lever[on], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(got["seat"][:, :2], dyn.seat_force, rtol=1e-4, atol=5e-2)
    np.testing.assert_allclose(got["seat"][:, 2], dyn.seat_moment, rtol=1e-4, atol=3e-2)
    if model.has_seat:  # the friction both held and gave way
        held = on & (np.abs(dyn.seat_force[:, 0]) < 0.99 * seat.limit)
        assert held.sum() >= 5 and (on & ~held).sum() >= 5
    # chain dynamics: the link accelerations, as joint accelerations
    np.testing.assert_allclose(got["pdd"] @ np.linalg.inv(S).T, dyn.qdd, rtol=1e-4, atol=2e-2)
    # ground reaction, its moment (the COP) and the support margin
    np.testing.assert_allclose(got["grf"][:, :2], dyn.grf, rtol=1e-5, atol=2e-2)
    np.testing.assert_allclose(got["grf"][:, 2], dyn.cop * dyn.grf[:, 1], rtol=1e-5, atol=2e-2)
    loaded = dyn.grf[:, 1] > 100.0  # the COP itself only where the feet carry weight (seated: little)
    np.testing.assert_allclose(got["grf"][loaded, 2] / got["grf"][loaded, 1], dyn.cop[loaded], rtol=5e-5, atol=2e-5)
    np.testing.assert_allclose(got["inside"][:, 0], dyn.support_margin(model), rtol=5e-5, atol=2e-5)
    # segment power sum_b |N_b . v_b|
    segment = np.abs(np.einsum("nbc,nbc->nb", dyn.body_force, dyn.body_vel)).sum(1)
    np.testing.assert_allclose(got["segment"][:, 0], segment, rtol=2e-5, atol=1e-3)
    if name == "seated":
        on = seat.total[:, 1] > 0
        assert 10 <= on.sum() < NBATCH  # on and off the seat both checked
