"""The CPU lane kernel (``sim.lanes``): its native primitives (``sim.ops``) against float64 NumPy,
and its rollouts against the one-candidate-per-thread kernel (``lanes=1``, the CUDA kernel)."""

import numpy as np
import pytest
import warp as wp
from muscleplan import sim
from muscleplan.sim import lanes, ops

from tests.conftest import random_states

WIDTHS = lanes.LANE_WIDTHS


def _apply(width, name, x, *extra):
    """Run primitive ``name`` of ``width`` lanes over the float32 values x (a multiple of width)."""
    p = ops.ops(width)
    vl, fn = p.T, getattr(p, name)
    x = np.asarray(x, np.float32).reshape(-1, width)

    if extra:

        @wp.kernel(module="unique")
        def run2(x: wp.array(dtype=vl), y: wp.array(dtype=vl), lo: float, hi: float):
            i = wp.tid()
            y[i] = fn(x[i], lo, hi)

        kernel, args = run2, list(extra)
    else:

        @wp.kernel(module="unique")
        def run1(x: wp.array(dtype=vl), y: wp.array(dtype=vl)):
            i = wp.tid()
            y[i] = fn(x[i])

        kernel, args = run1, []
    xs = wp.array(x, dtype=vl, device="cpu")
    ys = wp.zeros(x.shape[0], dtype=vl, device="cpu")
    wp.launch(kernel, dim=x.shape[0], inputs=[xs, ys, *args], device="cpu")
    return ys.numpy().ravel()


@pytest.mark.parametrize("width", WIDTHS)
def test_exp_sin_cos_match_float64(width):
    x = np.linspace(-87.0, 88.0, 4096 * width // 16 * 16)
    got = _apply(width, "vexp", x)
    x32 = x.astype(np.float32).astype(np.float64)
    np.testing.assert_allclose(got, np.exp(x32), rtol=3e-7)
    angles = np.concatenate([np.linspace(-60.0, 60.0, 8000), np.linspace(-0.8, 0.8, 192)])
    a32 = angles.astype(np.float32).astype(np.float64)
    np.testing.assert_allclose(_apply(width, "vsin", angles), np.sin(a32), rtol=0, atol=2.5e-7)
    np.testing.assert_allclose(_apply(width, "vcos", angles), np.cos(a32), rtol=0, atol=2.5e-7)
    # small angles: relative accuracy (sin x ~ x)
    tiny = np.geomspace(1e-6, 1e-2, 16 * width)
    np.testing.assert_allclose(_apply(width, "vsin", tiny), np.sin(tiny.astype(np.float32)), rtol=2e-7)


@pytest.mark.parametrize("width", WIDTHS)
def test_log_matches_float64(width):
    """vlog (the DeGroote-Fregly force-velocity curve's asinh) over 1e-30..1e30 and near 1."""
    x = np.concatenate([np.geomspace(1e-30, 1e30, 4000), np.linspace(0.5, 2.0, 96)])
    x = x[: len(x) // width * width]
    x32 = x.astype(np.float32).astype(np.float64)
    got = _apply(width, "vlog", x)
    assert np.all(np.abs(got - np.log(x32)) <= 6e-7 * np.maximum(1.0, np.abs(np.log(x32))))  # about 1 ulp
    special = np.array([0.0, -1.0, np.inf, np.nan] * (width // 4), np.float32)
    out = _apply(width, "vlog", special).reshape(-1, 4)
    assert np.all(out[:, 0] == -np.inf) and np.isnan(out[:, 1]).all()
    assert np.all(out[:, 2] == np.inf) and np.isnan(out[:, 3]).all()


@pytest.mark.parametrize("width", WIDTHS)
def test_primitives_special_values(width):
    inf, nan = np.inf, np.nan
    x = np.resize([0.0, 100.0, -100.0, inf, -inf, nan, 88.0, -87.0], width)
    got = _apply(width, "vexp", x)
    want = np.resize([1.0, inf, 0.0, inf, 0.0, nan, np.exp(np.float32(88.0)), np.exp(np.float32(-87.0))], width)
    np.testing.assert_allclose(got, want, rtol=3e-7)
    assert got[0] == 1.0  # exact: the passive force and limit torques are exactly 0 below threshold
    for name in ("vsin", "vcos"):
        trig = _apply(width, name, np.resize([inf, -inf, nan, 0.0], width))
        assert np.isnan(trig[:3]).all() and trig[3] == (0.0 if name == "vsin" else 1.0)
    np.testing.assert_array_equal(
        _apply(width, "vfinite", np.resize([1.0, inf, -inf, nan, -3e38, 0.0], width)),
        np.resize([1.0, 0.0, 0.0, 0.0, 1.0, 1.0], width),
    )
    np.testing.assert_array_equal(
        _apply(width, "voutside", np.resize([-2.0, -1.0, 0.5, 1.0, 1.5, nan], width), -1.0, 1.0),
        np.resize([1.0, 0.0, 0.0, 0.0, 1.0, 0.0], width),
    )
    np.testing.assert_array_equal(_apply(width, "vsqrt", np.resize([4.0, 0.0, 2.25, -1.0], width))[:3], [2.0, 0.0, 1.5])


def _same(got, want):
    """The lane kernel and the scalar kernel agree to float32 round-off (different exp/sin/cos
    and operation order), flags exactly."""
    np.testing.assert_array_equal(got.flags, want.flags)
    np.testing.assert_allclose(got.q, want.q, rtol=0, atol=2e-6)
    np.testing.assert_allclose(got.qd, want.qd, rtol=1e-5, atol=5e-4)
    np.testing.assert_allclose(got.activation, want.activation, rtol=0, atol=1e-7)
    np.testing.assert_allclose(got.cost, want.cost, rtol=1e-5, atol=1e-7)
    ok = want.flags == 0
    np.testing.assert_allclose(got.cop_margin[ok], want.cop_margin[ok], rtol=0, atol=2e-5)


@pytest.mark.parametrize("width", WIDTHS)
@pytest.mark.parametrize("name", ["paper", "moco-squat"])
def test_lanes_match_one_candidate_kernel(width, name, rng):
    """Batch not a multiple of the width, a 4-segment schedule with activation dynamics and a
    recorded trajectory: the same results as the lanes=1 kernel."""
    model = sim.preset(name)
    nbatch = 3 * width + 5
    q, qd, a = random_states(model, rng, nbatch)
    schedule = np.clip(a[:, None, :] + rng.uniform(-0.1, 0.1, (nbatch, 4, model.nmuscle)), 0, 1)
    for dynamics in (False, True):
        kwargs = {"activation_dynamics": dynamics, "threads": 1}
        got = sim.Simulator(model, lanes=width, **kwargs).rollout(q, qd, a, schedule, 20, record_every=5)
        want = sim.Simulator(model, lanes=1, **kwargs).rollout(q, qd, a, schedule, 20, record_every=5)
        _same(got, want)
        np.testing.assert_allclose(got.trajectory.q, want.trajectory.q, rtol=0, atol=2e-6)
        np.testing.assert_allclose(got.trajectory.activation, want.trajectory.activation, rtol=0, atol=1e-7)
    assert (want.flags == 0).sum() >= 5 and (want.flags != 0).sum() >= 1  # both kinds compared


@pytest.mark.parametrize("width", WIDTHS)
def test_nonfinite_lane_is_frozen_and_others_unaffected(paper, rng, width):
    """A candidate that blows up shares its lane group with normal ones: it keeps its last finite
    state (and repeats it in the trajectory), as the scalar kernel's early exit keeps it; its
    neighbours' results do not change."""
    nbatch = width
    q, qd, a = random_states(paper, rng, nbatch)
    bad = [1, width - 2]
    qd[bad] = [0.0, 1e30, -1e30, 0.0]
    got = sim.Simulator(paper, lanes=width, threads=1).rollout(q, qd, a, a, 20, record_every=4)
    want = sim.Simulator(paper, lanes=1, threads=1).rollout(q, qd, a, a, 20)
    assert (got.flags[bad] & sim.FLAG_NONFINITE).all()
    good = np.setdiff1d(np.arange(nbatch), bad)
    assert not (got.flags[good] & sim.FLAG_NONFINITE).any()
    np.testing.assert_array_equal(got.q[bad], want.q[bad])
    np.testing.assert_array_equal(got.q[bad], q[bad].astype(np.float32))  # failed on its first step
    np.testing.assert_array_equal(got.trajectory.q[bad], np.repeat(got.q[bad][:, None], 5, axis=1))
    clean = sim.Simulator(paper, lanes=width, threads=1).rollout(q[good], qd[good], a[good], a[good], 20)
    np.testing.assert_array_equal(got.q[good], clean.q)
    np.testing.assert_array_equal(got.cost[good], clean.cost)
    _same(got, want)


def test_lane_options_are_checked(paper):
    with pytest.raises(ValueError, match="lanes = 3"):
        sim.Simulator(paper, lanes=3)
    with pytest.raises(ValueError, match="by_value"):
        sim.Simulator(paper, lanes=WIDTHS[0], by_value=True)
    assert sim.Simulator(paper).lanes == lanes.default_lanes()
