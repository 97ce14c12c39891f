"""BayesianCCR: mixture predictive, calibration on a step, gating, small clusters."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from scipy import stats
from sklearn.exceptions import NotFittedError

from bayes_ccr.ccr import BayesianCCR, MixturePredictive, SmallClusterWarning
from bayes_ccr.ccr.experts import EXPERTS, PolyExpert, make_expert
from bayes_ccr.ccr.structure import tempered
from bayes_ccr.metrics import coverage
from tests.seeds import seeded
from tests.tolerance import fitted_coverage_sd, z_crit

POLY5 = {"expert": "poly", "expert_params": {"degree": 5}}


def _coverage_band(
    n: int, level: float = 0.9, n_train: int = 400
) -> tuple[float, float]:
    """Where a fitted model's coverage of n independent points lies: binomial
    scatter and that of its noise estimate from ``n_train`` rows (the step
    data's 400), at a false-alarm rate of 1e-3 (``tests.tolerance``)."""
    tol = z_crit(1) * fitted_coverage_sd(level, n, n_train)
    return level - tol, level + tol


@pytest.fixture(scope="module")
def ccr_poly(step_train):
    return BayesianCCR(gate="xgboost", random_state=seeded(0), **POLY5).fit(*step_train)


def test_predict_dist_is_a_mixture_with_gate_weights(ccr_poly, step_test):
    X, _ = step_test
    d = ccr_poly.predict_dist(X[:50])
    assert isinstance(d, MixturePredictive)
    assert d.weights.shape == (50, ccr_poly.n_clusters_) == d.means.shape
    # Calibrated: gate probabilities tempered by τ, expert variances times c_l.
    tau = ccr_poly.gate_temperature_
    np.testing.assert_allclose(d.weights, tempered(ccr_poly.gate_proba(X[:50]), tau))
    np.testing.assert_allclose(ccr_poly.predict(X[:50]), d.mean)
    raw = ccr_poly.predict_dist(X[:50], calibrated=False)
    np.testing.assert_allclose(raw.weights, ccr_poly.gate_proba(X[:50]))
    for c, e in enumerate(ccr_poly.experts_):
        m, v = e.predict_moments(ccr_poly.scaler_.transform(X[:50]))
        np.testing.assert_allclose(d.means[:, c], m)
        np.testing.assert_allclose(d.variances[:, c], v * ccr_poly.variance_scales_[c])
        np.testing.assert_allclose(raw.variances[:, c], v)


def test_mixture_of_identical_experts_equals_the_expert(step_train, step_test):
    X, y = step_train
    model = BayesianCCR(
        gate="forest", n_clusters=3, calibration=None, random_state=0, **POLY5
    ).fit(X, y)
    single = model.experts_[0]
    model.experts_ = [single, single, single]
    Xt = step_test[0][:200]
    d = model.predict_dist(Xt)
    m, v = single.predict_moments(model.scaler_.transform(Xt))
    np.testing.assert_allclose(d.mean, m, rtol=1e-12)
    np.testing.assert_allclose(d.var, v, rtol=1e-10)
    lo, hi = d.interval(0.9)
    np.testing.assert_allclose(lo, m - stats.norm.ppf(0.95) * np.sqrt(v), atol=1e-7)
    np.testing.assert_allclose(hi, m + stats.norm.ppf(0.95) * np.sqrt(v), atol=1e-7)


def test_one_cluster_is_the_single_expert(step_train, step_test):
    X, y = step_train
    model = BayesianCCR(n_clusters=1, random_state=0, **POLY5).fit(X, y)
    e = make_expert("poly", degree=5, random_state=0).fit(model.scaler_.transform(X), y)
    Xt = step_test[0][:100]
    m, v = e.predict_moments(model.scaler_.transform(Xt))
    d = model.predict_dist(Xt)
    np.testing.assert_allclose(d.mean, m, rtol=1e-12)
    # The blocked-CV calibration multiplies the expert's variance by c.
    np.testing.assert_allclose(d.var, model.variance_scale_ * v, rtol=1e-12)
    np.testing.assert_allclose(model.predict_dist(Xt, calibrated=False).var, v)


def test_step_intervals_are_calibrated_and_overconfident_ones_fail(ccr_poly, step_test):
    X, y = step_test
    d = ccr_poly.predict_dist(X)
    lo_band, hi_band = _coverage_band(len(y))
    cov = coverage(y, *d.interval(0.9))
    assert lo_band <= cov <= hi_band
    # Negative control: the same mixture with expert variances 10x too small.
    shrunk = MixturePredictive(d.weights, d.means, d.variances / 10.0)
    cov_bad = coverage(y, *shrunk.interval(0.9))
    assert not lo_band <= cov_bad <= hi_band


def test_ccr_beats_one_polynomial_on_crps(ccr_poly, step_train, step_test):
    """A single smooth expert cannot follow the jump; CCR's mixture can."""
    single = BayesianCCR(n_clusters=1, random_state=seeded(0), **POLY5).fit(*step_train)
    X, y = step_test
    ccr = ccr_poly.predict_dist(X).crps(y).mean()
    one = single.predict_dist(X).crps(y).mean()
    assert ccr < 0.7 * one


@pytest.mark.slow
@pytest.mark.skipif("gp" not in EXPERTS, reason="GP expert not available")
def test_gp_ccr_calibrated_and_beats_single_gp_on_crps(step_train, step_test):
    X, y = step_train
    ccr = BayesianCCR(gate="xgboost", expert="gp", random_state=seeded(0)).fit(X, y)
    one = BayesianCCR(expert="gp", n_clusters=1, random_state=seeded(0)).fit(X, y)
    Xt, yt = step_test
    d = ccr.predict_dist(Xt)
    lo_band, hi_band = _coverage_band(len(yt))
    assert lo_band <= coverage(yt, *d.interval(0.9)) <= hi_band
    crps_ccr = d.crps(yt).mean()
    crps_one = one.predict_dist(Xt).crps(yt).mean()
    assert crps_ccr < crps_one
    shrunk = MixturePredictive(d.weights, d.means, d.variances / 10.0)
    assert not lo_band <= coverage(yt, *shrunk.interval(0.9)) <= hi_band


def test_soft_gating_widens_between_regimes_hard_gating_is_argmax(ccr_poly, step_train):
    """Across the step a smooth gate's mixture is wider than away from it; hard
    gating is one-hot.

    The smooth gate is the softmax one. The xgboost gate learns the labels'
    sharp boundary at x0 = 0.5 (K-means splits at the jump): over 10 base seeds
    its largest probability stayed >= 0.997 everywhere in x0 in [0.4, 0.6] for
    8 of them, so "unsure at the step" held for it only by the seed's luck.
    """
    near = np.column_stack([np.full(200, 0.5), np.linspace(0, 1, 200)])
    far = np.column_stack([np.full(200, 0.1), np.linspace(0, 1, 200)])
    smooth = BayesianCCR(gate="softmax", random_state=seeded(0), **POLY5)
    smooth.fit(*step_train)
    assert smooth.gate_proba(near).max(axis=1).min() < 0.9  # unsure at the step
    assert smooth.predict_dist(far).std.mean() < smooth.predict_dist(near).std.mean()
    # L is given: chosen by CV, hard and soft gating may pick different L, and
    # then there is no "same mixture" to compare.
    kw = {"gate": "xgboost", "n_clusters": ccr_poly.n_clusters_, **POLY5}
    hard = BayesianCCR(gating="hard", random_state=seeded(0), **kw)
    dh = hard.fit(*step_train).predict_dist(near)
    assert set(np.unique(dh.weights)) <= {0.0, 1.0}
    # The same mixture before calibration (each model has its own factor).
    dh = hard.predict_dist(near, calibrated=False)
    soft = BayesianCCR(random_state=seeded(0), **kw).fit(*step_train)
    ds = soft.predict_dist(near, calibrated=False)
    np.testing.assert_allclose(dh.mean, ds.hard().mean)
    np.testing.assert_allclose(dh.var, ds.hard().var)


class _NeedsManyRows(PolyExpert):
    """A polynomial expert that claims to need 60 rows (to force small clusters)."""

    @property
    def min_samples(self) -> int:
        return 60


def _lopsided(seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    X = rng.uniform(size=(300, 2))
    y = 5.0 * (X[:, 0] > 0.9) + X[:, 1] + 0.05 * rng.standard_normal(300)
    return X, y  # the upper regime has about 30 rows


def test_small_cluster_is_merged_with_a_warning():
    X, y = _lopsided()
    model = BayesianCCR(n_clusters=2, expert=_NeedsManyRows, random_state=0)
    with pytest.warns(SmallClusterWarning, match="merged"):
        model.fit(X, y)
    assert model.n_clusters_ == 1
    assert np.all(np.isfinite(model.predict_dist(X).var))


def test_small_cluster_is_simplified_with_a_warning():
    X, y = _lopsided()
    model = BayesianCCR(
        n_clusters=2, expert=_NeedsManyRows, small_cluster="simplify", random_state=0
    )
    with pytest.warns(SmallClusterWarning, match="degree 1"):
        model.fit(X, y)
    assert model.n_clusters_ == 2
    assert sorted(model.expert_names_) == ["custom", "poly"]
    small = int(np.argmin(model.cluster_sizes_))
    assert model.expert_names_[small] == "poly"
    assert model.experts_[small].degree == 1
    d = model.predict_dist(X)
    assert np.all(np.isfinite(d.mean))
    assert np.all(np.isfinite(d.var))


def test_no_warning_when_clusters_are_large(step_train):
    with warnings.catch_warnings():
        warnings.simplefilter("error", SmallClusterWarning)
        BayesianCCR(n_clusters=2, random_state=0, **POLY5).fit(*step_train)


def test_same_seed_same_model(step_train, step_test):
    a = BayesianCCR(random_state=3, **POLY5).fit(*step_train)
    b = BayesianCCR(random_state=3, **POLY5).fit(*step_train)
    np.testing.assert_array_equal(a.predict(step_test[0]), b.predict(step_test[0]))


@pytest.mark.parametrize(
    ("params", "exc", "match"),
    [
        ({"gate": "svm"}, ValueError, "unknown gate 'svm'"),
        ({"expert": "spline"}, ValueError, "unknown expert 'spline'"),
        ({"n_clusters": 0}, ValueError, "n_clusters must be >= 1"),
        ({"n_clusters": -2}, ValueError, "n_clusters must be >= 1"),
        ({"n_clusters": 1.5}, TypeError, "n_clusters must be an int"),
        ({"gating": "argmax"}, ValueError, "gating must be"),
        ({"em_iter": -1}, ValueError, "em_iter must be >= 0"),
        ({"small_cluster": "drop"}, ValueError, "small_cluster"),
        ({"expert_params": [1]}, TypeError, "expert_params must be a dict"),
        ({"gate_params": {"depth": 2}}, ValueError, "unknown gate_params"),
    ],
)
def test_bad_hyperparameters_raise(step_train, params, exc, match):
    with pytest.raises(exc, match=match):
        BayesianCCR(**params).fit(*step_train)


def test_bad_data_raises(ccr_poly, step_train):
    X, y = step_train
    with pytest.raises(NotFittedError):
        BayesianCCR(**POLY5).predict(X)
    with pytest.raises(NotFittedError):
        BayesianCCR(**POLY5).predict_dist(X)
    with pytest.raises(ValueError, match="features"):
        ccr_poly.predict(np.zeros((3, 3)))
    with pytest.raises(ValueError, match="NaN"):
        ccr_poly.predict(np.full((3, 2), np.nan))
    Xn = X.copy()
    Xn[5, 1] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        BayesianCCR(**POLY5).fit(Xn, y)
    with pytest.raises(ValueError, match="n_clusters=500 is larger"):
        BayesianCCR(n_clusters=500, **POLY5).fit(X, y)
    with pytest.raises(ValueError, match="inconsistent numbers of samples"):
        BayesianCCR(**POLY5).fit(X, y[:-1])


class _FailsOnBigClusters(PolyExpert):
    """Raises a numerical error (as a GP's Cholesky can) on more than 150 rows."""

    def fit(self, X, y, sample_weight=None):
        if len(y) > 150:
            raise RuntimeError("matrix not positive definite")
        return super().fit(X, y, sample_weight)


def test_expert_that_fails_numerically_is_never_swapped_for_another_type(step_train):
    """Every fit of this family fails (the shared one on all rows too): a clear
    error, not a silent degree-1 polynomial (tests/ccr/test_structure.py has the
    case where the shared expert fits and takes the failed cluster's place)."""
    model = BayesianCCR(
        n_clusters=2, expert=_FailsOnBigClusters, calibration=None, random_state=0
    )
    with pytest.raises(RuntimeError, match="shared expert"):
        model.fit(*step_train)


def test_blocked_cv_calibration_widens_overconfident_experts(step_train, step_test):
    """Experts 10x too confident: the CV factor restores coverage; none is 1."""

    class _Overconfident(PolyExpert):
        def predict_moments(self, X):
            m, v = super().predict_moments(X)
            return m, v / 10.0

    X, y = step_train
    # The gate is given: with "auto" each calibration may choose another gate.
    kw = {
        "expert": _Overconfident,
        "n_clusters": 2,
        "gate": "xgboost",
        "random_state": seeded(0),
    }
    raw = BayesianCCR(calibration=None, **kw).fit(X, y)
    cal = BayesianCCR(calibration="blocked_cv", **kw).fit(X, y)
    assert raw.variance_scale_ == 1.0
    assert 3.0 < cal.variance_scale_ < 30.0
    Xt, yt = step_test
    lo_band, hi_band = _coverage_band(len(yt))
    assert not lo_band <= coverage(yt, *raw.predict_dist(Xt).interval(0.9)) <= hi_band
    assert lo_band <= coverage(yt, *cal.predict_dist(Xt).interval(0.9)) <= hi_band
    # Calibration changes no expert: before it, the two models are the same
    # (the gate temperature it learns moves the mixture mean a little).
    np.testing.assert_allclose(
        cal.predict_dist(Xt, calibrated=False).mean, raw.predict(Xt), rtol=1e-12
    )


def test_bad_calibration_params_raise(step_train):
    with pytest.raises(ValueError, match="calibration must be"):
        BayesianCCR(calibration="isotonic", **POLY5).fit(*step_train)
    with pytest.raises(ValueError, match="cv_folds must be >= 2"):
        BayesianCCR(calibration="blocked_cv", cv_folds=1, **POLY5).fit(*step_train)
