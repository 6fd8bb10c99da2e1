"""Each Warp muscle/limit curve of the step (``sim.step``, T = float), run alone in a one-thread
kernel, against a hand table."""

import math

import numpy as np
import pytest
import warp as wp
from muscleplan.sim import reference, step

_S = step.stages(1, 1, 1)
force_length, max_velocity, force_velocity = _S.force_length, _S.max_velocity, _S.force_velocity
passive_force, limit_torque, solve_spd4 = _S.passive_force, _S.limit_torque, _S.solve_spd4


@wp.kernel
def _curves(inputs: wp.array2d(dtype=float), out: wp.array2d(dtype=float)):
    i = wp.tid()
    x = inputs[i]
    out[i, 0] = force_length(x[0], x[1], 1.0 / x[2])
    out[i, 1] = max_velocity(x[3], x[4], x[5], x[6])
    out[i, 2] = force_velocity(x[7], x[8], x[9], x[10], x[11])
    out[i, 3] = passive_force(x[12], x[13], x[14] / (x[15] * x[13]), 1.0 / (wp.exp(x[14]) - 1.0))
    out[i, 4] = limit_torque(x[16], x[17], x[18], x[19], x[20], x[21], x[22])


def run_curves(rows):
    """rows: dicts of the curve inputs; returns (nrows, 5) float64."""
    keys = [
        "l_ce",
        "l_opt",
        "width",
        "a",
        "f_lce",
        "v_vm",
        "v_er",
        "v",
        "v_max",
        "v_sh",
        "v_shl",
        "v_ml",
        "l_pe",
        "l_opt_pe",
        "k_pe",
        "eps0",
        "q",
        "qd",
        "lo",
        "hi",
        "k",
        "s",
        "c",
    ]
    defaults = dict(
        l_ce=0.1,
        l_opt=0.1,
        width=0.05,
        a=1.0,
        f_lce=1.0,
        v_vm=1.0,
        v_er=0.5,
        v=0.0,
        v_max=1.0,
        v_sh=0.25,
        v_shl=0.3,
        v_ml=1.5,
        l_pe=0.1,
        l_opt_pe=0.1,
        k_pe=4.0,
        eps0=0.6,
        q=0.0,
        qd=0.0,
        lo=-1.0,
        hi=1.0,
        k=10.0,
        s=0.05,
        c=2.0,
    )
    table = np.array([[{**defaults, **r}[k] for k in keys] for r in rows], dtype=np.float32)
    inputs = wp.array(table, dtype=float, device="cpu")
    out = wp.full((len(rows), 5), float("nan"), dtype=float, device="cpu")  # poisoned
    wp.launch(_curves, dim=len(rows), inputs=[inputs, out], device="cpu")
    return out.numpy().astype(np.float64)


def test_force_length_table():
    # F_lce = exp(-((l - l0) / w)^2); l0 = 0.1, w = 0.05
    got = run_curves([{"l_ce": 0.1}, {"l_ce": 0.15}, {"l_ce": 0.05}, {"l_ce": 0.123}])[:, 0]
    expected = [1.0, math.exp(-1.0), math.exp(-1.0), math.exp(-((0.023 / 0.05) ** 2))]
    np.testing.assert_allclose(got, expected, rtol=1e-6)
    np.testing.assert_allclose(got[3], 0.809288, rtol=1e-5)  # by hand: e^-0.2 * e^-0.0116


def test_max_velocity_table():
    # v_max = V_vm (1 - V_er (1 - a F_lce)): 0.7 V_vm at a = 0.5, F_lce = 0.8, V_er = 0.5
    got = run_curves([{"a": 0.5, "f_lce": 0.8, "v_vm": 1.23}, {"a": 0.0, "f_lce": 0.9, "v_vm": 1.23}])[:, 1]
    np.testing.assert_allclose(got, [0.7 * 1.23, 0.5 * 1.23], rtol=1e-6)


def test_force_velocity_table():
    rows = [{"v": 0.0}, {"v": -1.0}, {"v": -1.7}, {"v": -0.3}, {"v": 0.2}, {"v": 1e6}]
    got = run_curves(rows)[:, 2]
    # isometric 1; at -v_max and beyond 0; shortening 0.25*0.7/(0.25+0.3) = 0.318182;
    # lengthening (0.075 + 1.5*0.2)/(0.075 + 0.2) = 1.363636; fast lengthening -> V_ml = 1.5
    np.testing.assert_allclose(got, [1.0, 0.0, 0.0, 0.175 / 0.55, 0.375 / 0.275, 1.5], rtol=1e-5, atol=1e-6)
    # continuous at v = 0 from both sides
    near = run_curves([{"v": -1e-4}, {"v": 1e-4}])[:, 2]
    np.testing.assert_allclose(near, 1.0, atol=3e-3)


def test_passive_force_table():
    # (exp(k eps / eps0) - 1) / (exp(k) - 1): eps = 0.3, k = 4, eps0 = 0.6 -> 1 / (e^2 + 1)
    got = run_curves([{"l_pe": 0.13}, {"l_pe": 0.16}, {"l_pe": 0.09}])[:, 3]
    np.testing.assert_allclose(got, [1.0 / (math.e**2 + 1.0), 1.0, 0.0], rtol=1e-5, atol=1e-7)


def test_limit_torque_table():
    rows = [{"q": 0.3, "qd": 0.7}, {"q": 1.01, "qd": 0.5}, {"q": -1.02, "qd": -0.25}]
    got = run_curves(rows)[:, 4]
    # inside the range: 0; past max by 0.01: -10 (e^0.2 - 1) - 2*0.5; past min by 0.02: 10 (e^0.4 - 1) + 0.5
    np.testing.assert_allclose(got, [0.0, -10 * math.expm1(0.2) - 1.0, 10 * math.expm1(0.4) + 0.5], rtol=1e-5)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_curves_match_reference(seed):
    """The NumPy reference (used as the oracle elsewhere) agrees with the Warp curves."""
    rng = np.random.default_rng(seed)
    n = 64
    rows = [
        dict(l_ce=x, v=v, a=a, f_lce=f, l_pe=p)
        for x, v, a, f, p in zip(
            rng.uniform(0.03, 0.17, n),
            rng.uniform(-1.2, 1.2, n),
            rng.uniform(0, 1, n),
            rng.uniform(0, 1, n),
            rng.uniform(0.05, 0.16, n),
        )
    ]
    got = run_curves(rows)
    col = lambda k: np.array([r[k] for r in rows])  # noqa: E731
    np.testing.assert_allclose(got[:, 0], reference.force_length(col("l_ce"), 0.1, 0.05), rtol=2e-6, atol=1e-7)
    np.testing.assert_allclose(got[:, 1], reference.max_velocity(col("a"), col("f_lce"), 1.0, 0.5), rtol=2e-6)
    np.testing.assert_allclose(got[:, 2], reference.force_velocity(col("v"), 1.0, 0.25, 0.3, 1.5), rtol=2e-5, atol=1e-6)
    np.testing.assert_allclose(got[:, 3], reference.passive_force(col("l_pe"), 0.1, 4.0, 0.6), rtol=2e-5, atol=1e-7)


@wp.kernel
def _solve(m: wp.array(dtype=wp.mat44), b: wp.array(dtype=wp.vec4), x: wp.array(dtype=wp.vec4)):
    i = wp.tid()
    a = m[i]  # the upper triangle only
    x[i] = solve_spd4(a[0, 0], a[0, 1], a[0, 2], a[0, 3], a[1, 1], a[1, 2], a[1, 3], a[2, 2], a[2, 3], a[3, 3], b[i])


def test_solve_spd4_matches_numpy(rng):
    a = rng.normal(size=(16, 4, 4))
    m = a @ a.transpose(0, 2, 1) + 0.5 * np.eye(4)
    b = rng.normal(size=(16, 4))
    x = wp.full(16, wp.vec4(float("inf")), dtype=wp.vec4, device="cpu")
    wp.launch(
        _solve,
        dim=16,
        device="cpu",
        inputs=[
            wp.array(m.astype(np.float32), dtype=wp.mat44, device="cpu"),
            wp.array(b.astype(np.float32), dtype=wp.vec4, device="cpu"),
            x,
        ],
    )
    np.testing.assert_allclose(x.numpy(), np.linalg.solve(m, b[..., None])[..., 0], rtol=1e-3, atol=1e-4)
