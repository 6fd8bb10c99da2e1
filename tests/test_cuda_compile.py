"""The CUDA kernels compile, on any machine: Warp generates their CUDA source and compiles it
ahead of time with its own NVRTC for sm_90 (H100/H200), no GPU needed. ``tests/test_cuda.py``
checks their results where a GPU is; this catches, in CI, a kernel variant whose CUDA build
breaks (the seated one is only compiled for a model with a seat)."""

import tempfile
from pathlib import Path

import numpy as np
import pytest
from muscleplan import demo, sim
from muscleplan.sim import arrays, kernels

wp = pytest.importorskip("warp")
wp.config.quiet = True


def _models():
    paper = sim.preset("paper")
    return {
        "paper": paper,
        "moco-squat": sim.preset("moco-squat"),
        "paper-seated": sim.seat_under(paper, np.radians(demo.SEATED_DEG)),
    }


def _compiles(module) -> list[str]:
    """Compile ``module`` for sm_90 into a scratch folder; the files it wrote."""
    with tempfile.TemporaryDirectory() as folder:
        wp.compile_aot_module(module, arch=90, module_dir=folder, use_ptx=False)
        return sorted(p.suffix for p in Path(folder).rglob("*") if p.is_file())


@pytest.mark.parametrize("name", ["paper", "moco-squat", "paper-seated"])
@pytest.mark.parametrize("shared", [False, True], ids=["one-model", "shared"])
def test_rollout_kernel_compiles_for_cuda(name, shared):
    """Each rollout kernel the CUDA simulator builds (``sim.Simulator(device="cuda")``: fast
    math, the model by value; ``sim.SharedSimulator``: the models from an array) compiles to a
    cubin for sm_90."""
    model = _models()[name]
    variant = arrays.model_variant(model)
    assert variant.seated == (name == "paper-seated")
    kernel = kernels.rollout_kernel(
        model.nmuscle, model.nbody, fast_math=True, by_value=not shared, variant=variant, shared=shared
    )
    assert ".cubin" in _compiles(kernel.module)


def test_scoring_kernel_compiles_for_cuda():
    """The search's float64 scoring kernel (``plan.scoring``) compiles to a cubin for sm_90."""
    from muscleplan.plan import scoring

    assert ".cubin" in _compiles(scoring._score.module)
