"""Fixtures of the CCR estimator tests: the synthetic discontinuous function."""

from __future__ import annotations

import numpy as np
import pytest

from tests.seeds import seeded


def make_step(n: int, seed: int, noise: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """y = 3·1[x0 > 0.5] + sin(2π x1) + N(0, noise²), x ~ U[0, 1]²."""
    rng = np.random.default_rng(seed)
    X = rng.uniform(size=(n, 2))
    y = 3.0 * (X[:, 0] > 0.5) + np.sin(2 * np.pi * X[:, 1])
    return X, y + noise * rng.standard_normal(n)


@pytest.fixture(scope="session")
def step_train() -> tuple[np.ndarray, np.ndarray]:
    return make_step(400, seed=seeded(11))


@pytest.fixture(scope="session")
def step_test() -> tuple[np.ndarray, np.ndarray]:
    return make_step(1000, seed=seeded(12))
