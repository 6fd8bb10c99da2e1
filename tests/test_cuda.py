"""CUDA path: same API, results equal to the CPU device within float32 tolerance.
Skipped where Warp sees no CUDA device (CI); run on the GPU machine."""

import numpy as np
import pytest
from muscleplan import sim
from muscleplan.sim import reference

from tests.conftest import random_states

wp = pytest.importorskip("warp")
wp.config.quiet = True
if not wp.is_cuda_available():
    pytest.skip("no CUDA device", allow_module_level=True)


@pytest.mark.parametrize("name", ["paper", "moco-squat"])
@pytest.mark.parametrize("activation_dynamics", [False, True])
@pytest.mark.parametrize("fast_math", [False, True])
def test_cuda_equals_cpu(name, activation_dynamics, fast_math, rng):
    model = sim.preset(name)
    q, qd, a = random_states(model, rng, 4096)
    control = np.clip(a + rng.choice([-0.02, 0.0, 0.02], a.shape), 0, 1)
    cpu = sim.Simulator(model, device="cpu", activation_dynamics=activation_dynamics)
    gpu = sim.Simulator(model, device="cuda", activation_dynamics=activation_dynamics, fast_math=fast_math)
    c = cpu.rollout(q, qd, a, control, 20, record_every=10)
    g = gpu.rollout(q, qd, a, control, 20, record_every=10)
    np.testing.assert_allclose(g.q, c.q, atol=2e-6)
    np.testing.assert_allclose(g.qd, c.qd, atol=2e-4)
    np.testing.assert_allclose(g.cost, c.cost, rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(g.trajectory.q, c.trajectory.q, atol=2e-6)
    assert (g.flags == c.flags).mean() > 0.999  # a COP exactly on the heel may round either way
    ref = reference.rollout(
        model, q[:256], qd[:256], a[:256], control[:256], 20, activation_dynamics=activation_dynamics
    )
    np.testing.assert_allclose(g.q[:256], ref.q, atol=1e-5)


def test_cuda_outputs_written_and_buffers_reused(paper, rng):
    gpu = sim.Simulator(paper, device="cuda")
    q, qd, a = random_states(paper, rng, 1000)
    buf = gpu.buffers(1000)
    for name in ("q_out", "qd_out", "act_out", "work_out", "margin_out"):
        buf[name].fill_(float("inf"))
    first = gpu.rollout(q, qd, a, a, 20)
    assert gpu.buffers(1000) is buf  # allocated once per batch size
    for value in (first.q, first.qd, first.activation, first.cost, first.cop_margin):
        assert np.isfinite(value).all()


def test_cuda_fast_math_keeps_flags(paper):
    """Fast math must not drop the non-finite, joint-limit and balance checks."""
    gpu = sim.Simulator(paper, device="cuda")
    assert gpu.fast_math
    q = np.array([[0.0, paper.joint_max[1] - 1e-3, 0.1, 0.0], [0.1, 0.2, 0.2, 0.1], [0.3, 0.05, 0.5, 0.1]])
    qd = np.array([[0.0, 5.0, 0.0, 0.0], [0.0, 1e30, -1e30, 0.0], [0.0, 0.0, 0.0, 0.0]])
    a = np.zeros((3, paper.nmuscle))
    out = gpu.rollout(q, qd, a, a, 20)
    assert out.flags[0] & sim.FLAG_JOINT_LIMIT
    assert out.flags[1] & sim.FLAG_NONFINITE


def test_cuda_recorded_launches_read_new_inputs(paper, rng):
    """Launches are recorded once per (buffers, steps) and replayed: a second rollout on the
    same buffers must see its own inputs."""
    gpu = sim.Simulator(paper, device="cuda")
    q1, qd1, a1 = random_states(paper, rng, 512)
    q2, qd2, a2 = random_states(paper, rng, 512)
    gpu.rollout(q1, qd1, a1, a1, 20)
    second = gpu.rollout(q2, qd2, a2, a2, 20)
    fresh = sim.Simulator(paper, device="cuda").rollout(q2, qd2, a2, a2, 20)
    np.testing.assert_array_equal(second.q, fresh.q)
    np.testing.assert_array_equal(second.cost, fresh.cost)


@pytest.mark.parametrize("name", ["paper", "moco-squat"])
def test_cuda_scoring_equals_cpu(name, rng):
    """The search's scoring kernel (float64) gives the CPU's h and goal flags on the GPU."""
    from muscleplan import plan
    from muscleplan.plan import planner, scoring
    from muscleplan.plan.presets import search_preset

    model = sim.preset(name)
    kf = plan.Keyframe(q=np.radians([20.0, 60.0, 50.0, 0.0]), qd=np.zeros(4), name="k")
    problem = plan.Problem(model=model, start=plan.standing_start(model), keyframes=(kf,))
    goal = planner._resolve(problem)[0]
    q, qd, _ = random_states(model, rng, 4096)
    h_cpu, met_cpu = scoring.score(model, goal, problem.weights, q, qd, device="cpu")
    h_gpu, met_gpu = scoring.score(model, goal, problem.weights, q, qd, device="cuda")
    np.testing.assert_allclose(h_gpu, h_cpu, rtol=1e-12, atol=1e-9)
    np.testing.assert_array_equal(met_gpu, met_cpu)
    assert planner._Search(problem, search_preset("default", device="cuda")).simulator.device.startswith("cuda")


def test_cuda_shared_launch_equals_each_model_alone(paper, rng):
    """``sim.SharedSimulator`` on CUDA (parameters from device memory) against the one-model CUDA
    kernel (constant memory), per model: the same arithmetic, so equal to float32 round-off at
    most (on the CPU they are bit for bit equal: tests/test_lockstep.py)."""
    weak = sim.build_model(sim.BodySpec(segment_scale={}, segment_mass={}, muscle_strength={"vasti": 0.5}), paper)
    heavy = sim.build_model(sim.BodySpec(segment_scale={}, segment_mass={"chest": 1.4}, muscle_strength={}), paper)
    models = [paper, weak, heavy]
    q, qd, a = random_states(paper, rng, 3000)
    index = rng.integers(0, 3, 3000)
    shared = sim.SharedSimulator(models, device="cuda").rollout(q, qd, a, a, 20, model_index=index, record_every=10)
    exact = 0
    for k, model in enumerate(models):
        rows = np.flatnonzero(index == k)
        alone = sim.Simulator(model, device="cuda").rollout(q[rows], qd[rows], a[rows], a[rows], 20, record_every=10)
        part = shared.take(rows)
        np.testing.assert_allclose(part.q, alone.q, atol=2e-6)
        np.testing.assert_allclose(part.cost, alone.cost, rtol=1e-4, atol=1e-6)
        np.testing.assert_allclose(part.trajectory.q, alone.trajectory.q, atol=2e-6)
        assert (part.flags == alone.flags).mean() > 0.999
        exact += np.array_equal(part.q, alone.q)
    print(f"shared launch bit-identical to the one-model kernel for {exact} of 3 models")
