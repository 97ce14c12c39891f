"""Synthetic data with known noise for the calibration suite.

Tolerances: a calibrated model's empirical coverage of n independent held-out
values is Binomial(n, level)/n, so it lies within 3·sqrt(level(1-level)/n) of
the level with probability 0.997 (``coverage_tolerance``).  The model's own
estimation error adds a little: with 1000 training rows a noise std estimated
to about 2 % moves the 90 % coverage by under 0.01, well inside the 0.028 of
n = 1000 test rows.
"""

from __future__ import annotations

import numpy as np
import pytest

from tests.seeds import seeded

NOISE_SMOOTH = 0.2
NOISE_STEP = 0.1


def make_smooth(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """y = sin(2π x0) + 0.5 x1 + N(0, 0.2²), x ~ U[0, 1]²: one regime."""
    rng = np.random.default_rng(seed)
    X = rng.uniform(size=(n, 2))
    y = np.sin(2 * np.pi * X[:, 0]) + 0.5 * X[:, 1]
    return X, y + NOISE_SMOOTH * rng.standard_normal(n)


def make_step(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """y = 3·1[x0 > 0.5] + sin(2π x1) + N(0, 0.1²): two regimes, a jump."""
    rng = np.random.default_rng(seed)
    X = rng.uniform(size=(n, 2))
    y = 3.0 * (X[:, 0] > 0.5) + np.sin(2 * np.pi * X[:, 1])
    return X, y + NOISE_STEP * rng.standard_normal(n)


@pytest.fixture(scope="session")
def smooth_data() -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Train 1000, test 1000 rows of the one-regime function."""
    return {"train": make_smooth(1000, seeded(1)), "test": make_smooth(1000, seeded(2))}


@pytest.fixture(scope="session")
def step_data() -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Train 600, calibration 600, test 1000 rows of the two-regime function."""
    return {
        "train": make_step(600, seeded(11)),
        "cal": make_step(600, seeded(13)),
        "test": make_step(1000, seeded(12)),
    }


@pytest.fixture(scope="session")
def step_mixture(step_data):  # type: ignore[no-untyped-def]
    """BayesianCCR, xgboost gate, 2 exact-GP experts, fitted on the step data."""
    from bayes_ccr.ccr import BayesianCCR

    return BayesianCCR(
        gate="xgboost", expert="gp", n_clusters=2, random_state=seeded(0)
    ).fit(*step_data["train"])


@pytest.fixture
def gshp_year1(gshp_path):  # type: ignore[no-untyped-def]
    """GSHP.csv's first year, (X, y) in time order: only the weather-distinct
    rows (year 2 repeats year 1's weather, so it would leak into a test block),
    at most 365 days."""
    from bayes_ccr.data import distinct_prefix, load_csv

    ds = load_csv(gshp_path, target="Zone Mean Air Temperature")
    X_all, y_all = ds.to_numpy()
    weather = ds.frame[[c for c in ds.inputs if not c.startswith("GSHP")]]
    n1 = min(distinct_prefix(weather.to_numpy()), 365)
    return X_all[:n1], y_all[:n1]


def gshp_ccr(**params):  # type: ignore[no-untyped-def]
    """The model the GSHP tests fit: xgboost gate, 2 clusters, quadratic experts."""
    from bayes_ccr.ccr import BayesianCCR

    return BayesianCCR(
        gate="xgboost",
        expert="poly",
        n_clusters=2,
        random_state=seeded(0),
        expert_params={"degree": 2},
        **params,
    )


@pytest.fixture
def gshp_model():  # type: ignore[no-untyped-def]
    """:func:`gshp_ccr`, as a factory of unfitted estimators."""
    return gshp_ccr
