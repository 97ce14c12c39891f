"""Baselines: same predictive API, residual variance from out-of-fold errors."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.exceptions import NotFittedError
from sklearn.linear_model import LinearRegression

from bayes_ccr.ccr import GaussianPredictive
from bayes_ccr.ccr.baselines import (
    BASELINES,
    ResidualGaussianRegressor,
    make_baseline,
)
from bayes_ccr.ccr.experts import EXPERTS
from bayes_ccr.metrics import coverage
from tests.seeds import seeded
from tests.tolerance import fitted_coverage_sd, z_crit


def _available(name: str) -> bool:
    return name not in ("gp", "bnn") or name in EXPERTS


@pytest.mark.parametrize("name", BASELINES)
def test_every_baseline_gives_a_predictive(name, step_train, step_test):
    if not _available(name):
        pytest.skip(f"expert for {name!r} not available")
    X, y = step_train
    fast = {"bnn": {"n_steps": 200, "n_draws": 20}, "mlp": {"n_folds": 2}}
    model = make_baseline(name, random_state=0, **fast.get(name, {}))
    model.fit(X[:200], y[:200])
    d = model.predict_dist(step_test[0][:50])
    assert len(d) == 50
    assert np.all(np.isfinite(d.mean))
    assert np.all(d.var > 0)
    np.testing.assert_allclose(model.predict(step_test[0][:50]), d.mean)


def test_residual_variance_is_out_of_fold_and_calibrated():
    """Linear data with noise 0.5: the OOF residual variance is close to 0.25."""
    rng = np.random.default_rng(seeded(0))
    X = rng.uniform(size=(2000, 3))
    y = X @ np.array([1.0, -2.0, 0.5]) + 0.5 * rng.standard_normal(2000)
    model = ResidualGaussianRegressor(LinearRegression(), n_folds=5).fit(X, y)
    # sd of a variance estimate from 2000 normal residuals: 0.25·sqrt(2/2000).
    z = z_crit(2)  # this and the coverage below
    assert abs(model.residual_var_ - 0.25) < z * 0.25 * np.sqrt(2 / 2000)
    Xt = rng.uniform(size=(1000, 3))
    yt = Xt @ np.array([1.0, -2.0, 0.5]) + 0.5 * rng.standard_normal(1000)
    d = model.predict_dist(Xt)
    assert isinstance(d, GaussianPredictive)
    # Binomial over 1000 test rows, and the variance estimated from 2000.
    sd = fitted_coverage_sd(0.9, 1000, 2000)
    assert abs(coverage(yt, *d.interval(0.9)) - 0.9) < z * sd


def test_baseline_errors():
    with pytest.raises(ValueError, match="unknown baseline 'svr'"):
        make_baseline("svr")
    with pytest.raises(NotFittedError):
        make_baseline("knn").predict_dist(np.zeros((2, 2)))
    with pytest.raises(ValueError, match="estimator must be"):
        ResidualGaussianRegressor().fit(np.zeros((4, 1)), np.zeros(4))
