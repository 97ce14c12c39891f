"""Bayesian polynomial expert: closed-form answers and feature sets."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy import stats

from bayes_ccr.ccr.experts import PolyExpert, make_expert
from bayes_ccr.ccr.experts.poly import polynomial_powers
from tests.seeds import seeded
from tests.tolerance import z_crit


def _data(n: int, seed: int, d: int = 2) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    X = rng.random((n, d))
    return X, np.cos(2 * X[:, 0]) + X[:, -1] + 0.1 * rng.standard_normal(n)


def test_known_answer_against_direct_conjugate_formulas() -> None:
    X, y = _data(30, seed=0)
    e = PolyExpert(degree=2, alpha=0.5, noise_shape=2.0, noise_rate=0.3).fit(X, y)
    z = (y - y.mean()) / y.std()
    phi = np.column_stack(
        [np.ones(30), X[:, 0], X[:, 1], X[:, 0] ** 2, X[:, 0] * X[:, 1], X[:, 1] ** 2]
    )
    lam_n = phi.T @ phi + 0.5 * np.eye(6)
    mu_n = np.linalg.solve(lam_n, phi.T @ z)
    a_n = 2.0 + 15.0
    b_n = 0.3 + 0.5 * (z @ z - mu_n @ lam_n @ mu_n)
    np.testing.assert_allclose(e.coef_, mu_n, rtol=1e-9)
    Xt, _ = _data(5, seed=1)
    pt = np.column_stack(
        [
            np.ones(5),
            Xt[:, 0],
            Xt[:, 1],
            Xt[:, 0] ** 2,
            Xt[:, 0] * Xt[:, 1],
            Xt[:, 1] ** 2,
        ]
    )
    s2 = b_n / a_n * (1 + np.einsum("ij,ij->i", pt, np.linalg.solve(lam_n, pt.T).T))
    loc, scale, df = e.predict_student_t(Xt)
    np.testing.assert_allclose(loc, y.mean() + y.std() * pt @ mu_n, rtol=1e-9)
    np.testing.assert_allclose(scale, y.std() * np.sqrt(s2), rtol=1e-9)
    assert df == 2 * a_n
    mean, var = e.predict_moments(Xt)
    np.testing.assert_allclose(var, stats.t(df, loc, scale).var(), rtol=1e-12)
    np.testing.assert_array_equal(mean, loc)


def test_zero_one_weights_are_exactly_the_subset() -> None:
    X, y = _data(80, seed=2)
    w = np.r_[np.ones(50), np.zeros(30)]
    a = PolyExpert(degree=4).fit(X, y, w)
    b = PolyExpert(degree=4).fit(X[:50], y[:50])
    Xt, _ = _data(40, seed=3)
    for u, v in zip(a.predict_moments(Xt), b.predict_moments(Xt), strict=True):
        np.testing.assert_allclose(u, v, rtol=1e-10, atol=1e-12)
    assert a.alpha_ == pytest.approx(b.alpha_, rel=1e-6)


def test_integer_weight_equals_duplicated_rows() -> None:
    """Weights are likelihood powers: weight 2 is the row seen twice."""
    X, y = _data(40, seed=4)
    w = np.ones(40)
    w[:10] = 2.0
    a = PolyExpert(degree=3, alpha=1e-2).fit(X, y, w)
    b = PolyExpert(degree=3, alpha=1e-2).fit(np.r_[X, X[:10]], np.r_[y, y[:10]])
    Xt, _ = _data(20, seed=5)
    for u, v in zip(a.predict_moments(Xt), b.predict_moments(Xt), strict=True):
        np.testing.assert_allclose(u, v, rtol=1e-9)


def test_evidence_picks_a_sensible_precision() -> None:
    X, y = _data(200, seed=seeded(6))
    e = PolyExpert(degree=3).fit(X, y)
    assert 1e-8 <= e.alpha_ <= 1e8
    # The evidence at the chosen alpha beats fixed alphas far off on both sides.
    for alpha in (1e-7, 1e6):
        assert (
            e.log_evidence_ > PolyExpert(degree=3, alpha=alpha).fit(X, y).log_evidence_
        )
    # Noise estimate close to the true sd 0.1: an sd from 200 residuals less
    # 10 coefficients has a relative standard error 1/sqrt(2 (200 - 10)).
    rel = z_crit(1) / np.sqrt(2 * (200 - 10))
    assert np.sqrt(e.b_n_ / e.a_n_) * e.y_scale_ == pytest.approx(0.1, rel=rel)


def test_feature_sets_and_cap() -> None:
    assert polynomial_powers(3, 2, "full").shape == (10, 3)
    assert polynomial_powers(13, 5, "additive").shape == (1 + 13 * 5 + 78, 13)
    full5 = polynomial_powers(2, 5, "full")
    assert full5.shape[0] == math.comb(7, 5)
    assert np.all(full5.sum(1) <= 5)
    X, y = _data(60, seed=7, d=13)
    e = PolyExpert(degree=5).fit(X, y)
    assert e.features_ == "additive"
    assert e.powers_.shape == (144, 13)
    assert np.all(np.isfinite(e.predict_moments(X)[1]))
    with pytest.raises(ValueError, match="max_features"):
        PolyExpert(degree=5, features="full").fit(X, y)
    with pytest.raises(ValueError, match="max_features"):
        PolyExpert(degree=9, max_features=50).fit(X, y)
    small = PolyExpert(degree=2).fit(X[:, :2], y)
    assert small.features_ == "full"


@pytest.mark.parametrize(
    ("params", "match"),
    [
        ({"degree": 0}, "degree"),
        ({"degree": 2.5}, "degree"),
        ({"features": "cubic"}, "features"),
        ({"noise_shape": 0.5}, "noise_shape"),
        ({"noise_rate": 0.0}, "noise_rate"),
        ({"alpha": -1.0}, "alpha"),
    ],
)
def test_bad_parameters(params: dict, match: str) -> None:
    X, y = _data(20, seed=8)
    with pytest.raises(ValueError, match=match):
        make_expert("poly", **params).fit(X, y)


def test_constant_target_is_finite() -> None:
    X, _ = _data(20, seed=9)
    e = PolyExpert().fit(X, np.full(20, 3.0))
    mean, var = e.predict_moments(X)
    np.testing.assert_allclose(mean, 3.0, atol=1e-6)
    assert np.all(np.isfinite(var))
    assert np.all(var > 0)


_FIT = PolyExpert(degree=5).fit(*_data(100, seed=10))


@settings(max_examples=50, deadline=None)
@given(
    arrays(
        np.float64,
        (4, 2),
        elements=st.floats(-1.0, 2.0, allow_nan=False, allow_infinity=False),
    )
)
def test_predictive_variance_positive_anywhere(X: np.ndarray) -> None:
    """Even outside the data, the predictive variance exceeds the noise part."""
    mean, var = _FIT.predict_moments(X)
    assert np.all(np.isfinite(mean))
    floor = _FIT.y_scale_**2 * _FIT.b_n_ / _FIT.a_n_
    assert np.all(var >= floor * (1 - 1e-9))
