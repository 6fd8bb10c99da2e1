"""Shared fixtures. Warp runs on its CPU device here (CI has no GPU).

Video tests use the BlazePose models and Sports2D's demo video from PyPI wheels fetched with
``pip download --no-deps`` (mediapipe==0.10.21, sports2d==0.8.34): set
MUSCLEPLAN_TEST_DOWNLOADS to a folder to keep them between runs.
"""

import os
from pathlib import Path

import numpy as np
import pytest
from muscleplan import sim
from muscleplan.capture import models


@pytest.fixture(scope="session")
def paper():
    return sim.preset("paper")


@pytest.fixture(scope="session")
def moco():
    return sim.preset("moco-squat")


@pytest.fixture(scope="session")
def paper_sim(paper):
    return sim.Simulator(paper, device="cpu")


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


def random_states(model, rng, nbatch, *, spread=0.2, speed=0.5, act=(0.02, 0.4)):
    """Non-special states inside the joint ranges, batch axis first."""
    centre = np.array([0.1, 0.3, 0.3, 0.1])
    q = centre + rng.uniform(-spread, spread, (nbatch, 4))
    q = np.clip(q, model.joint_min + 0.05, model.joint_max - 0.05)
    q[:, model.joint_locked] = 0.0
    qd = rng.uniform(-speed, speed, (nbatch, 4))
    qd[:, model.joint_locked] = 0.0
    a = rng.uniform(*act, (nbatch, model.nmuscle))
    return q, qd, a


@pytest.fixture(scope="session")
def registry():
    """Skip (with the reason) when the package registry pip is configured for cannot be reached."""
    import subprocess
    import sys

    try:
        probe = subprocess.run(
            [sys.executable, "-m", "pip", "index", "versions", "pip"], capture_output=True, text=True, timeout=60
        )
        ok = probe.returncode == 0
    except (OSError, subprocess.TimeoutExpired):
        ok = False
    if not ok:
        pytest.skip("the package registry is not reachable (this test downloads from it)")


@pytest.fixture(scope="session")
def downloads(tmp_path_factory):
    folder = os.environ.get("MUSCLEPLAN_TEST_DOWNLOADS")
    if folder:
        Path(folder).mkdir(parents=True, exist_ok=True)
        return Path(folder)
    return tmp_path_factory.mktemp("downloads")


@pytest.fixture(scope="session")
def mediapipe_wheel(downloads, request):
    found = sorted(downloads.glob("mediapipe-0.10.21-*.whl"))
    if found:
        return found[0]
    request.getfixturevalue("registry")
    return models.download_mediapipe_wheel(downloads)


@pytest.fixture(scope="session")
def pose_cache(tmp_path_factory, mediapipe_wheel):
    cache = tmp_path_factory.mktemp("cache")
    models.fetch_pose_models(source=mediapipe_wheel, cache=cache)
    return cache


@pytest.fixture(scope="session")
def demo_video(downloads, request):
    if not sorted(downloads.glob("sports2d-*.whl")):
        request.getfixturevalue("registry")
    return models.sample_video(downloads)
