"""The trend_gp expert: a GP on the residuals of a Bayesian quadratic.

Known truth: a quadratic trend plus a narrow bump.  Inside the training box
the expert must resolve the bump (as a GP does, a quadratic cannot); beyond
it, it must follow the trend (as the quadratic does, a GP reverting to its
constant cannot).  Each check has its negative control: the expert that lacks
that behaviour fails it.  The contract checks (state, torch, weights,
calibration) run in ``test_expert_contract.py``.
"""

from __future__ import annotations

import numpy as np
import pytest

from bayes_ccr.ccr.experts import make_expert
from tests.seeds import seeded

NOISE_SD = 0.1


def truth(X: np.ndarray) -> np.ndarray:
    bump = np.exp(-((X[:, 0] - 0.5) ** 2 + (X[:, 1] - 0.5) ** 2) / (2 * 0.08**2))
    return 1.0 + 2.0 * X[:, 0] - 3.0 * X[:, 0] ** 2 + X[:, 1] + 1.5 * bump


@pytest.fixture(scope="module")
def fits() -> dict[str, object]:
    rng = np.random.default_rng(seeded(31))
    X = rng.random((300, 2))
    y = truth(X) + NOISE_SD * rng.standard_normal(300)
    specs = {"trend_gp": {}, "poly": {"degree": 2}, "gp": {}}
    return {
        n: make_expert(n, random_state=seeded(0), **p).fit(X, y)
        for n, p in specs.items()
    }


def _rmse(expert, X: np.ndarray) -> float:
    return float(np.sqrt(np.mean((expert.predict_moments(X)[0] - truth(X)) ** 2)))


def test_resolves_the_bump_inside_the_data(fits) -> None:
    """RMSE to the truth below the noise sd on 500 rows inside the box (the
    GP-like fit measured 0.05-0.08 over base seeds; a quadratic, 0.18-0.20)."""
    X = np.random.default_rng(seeded(32)).random((500, 2))
    assert _rmse(fits["trend_gp"], X) < NOISE_SD
    assert _rmse(fits["gp"], X) < NOISE_SD
    # Negative control: the quadratic alone cannot.
    assert _rmse(fits["poly"], X) > NOISE_SD


def test_follows_the_trend_beyond_the_data(fits) -> None:
    """x0 in [1.2, 1.5], beyond the training box [0, 1]: the trend falls by
    2-4 units there.  The threshold (1.0) sits between what the quadratic
    extrapolates (0.3-0.6, biased by the bump) and a GP reverting to its
    constant (1.7-2.3)."""
    rng = np.random.default_rng(seeded(33))
    X = np.column_stack([rng.uniform(1.2, 1.5, 500), rng.random(500)])
    r = _rmse(fits["trend_gp"], X)
    assert r < 1.0
    assert r <= 1.1 * _rmse(fits["poly"], X)
    # Negative control: the plain GP does not extrapolate the trend.
    assert _rmse(fits["gp"], X) > 1.0


def test_variance_adds_the_trend_uncertainty(fits) -> None:
    """Predictive variance = the trend's latent variance + the residual GP's
    predictive variance (module docstring), and it grows beyond the data."""
    e = fits["trend_gp"]
    rng = np.random.default_rng(seeded(34))
    Xi = rng.random((50, 2))
    Xo = np.column_stack([rng.uniform(1.2, 1.5, 50), rng.random(50)])
    for X in (Xi, Xo):
        m, v = e.predict_moments(X)
        m_t, v_t = e.trend_.predict_moments(X)
        m_r, v_r = e.residual_.predict_moments(X)
        np.testing.assert_allclose(m, m_t + m_r, rtol=1e-12)
        np.testing.assert_allclose(
            v, v_t - e.trend_latent_var_factor() + v_r, rtol=1e-10
        )
    assert np.mean(e.predict_moments(Xo)[1]) > np.mean(e.predict_moments(Xi)[1])


def test_bad_degree_is_named() -> None:
    X = np.random.default_rng(0).random((20, 2))
    with pytest.raises(ValueError, match="degree"):
        make_expert("trend_gp", degree=0).fit(X, X[:, 0])
