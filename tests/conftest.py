"""Shared fixtures. Warp runs on its CPU device here (CI has no GPU)."""

import numpy as np
import pytest

import sim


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
