"""``BayesianCCR(recalibration=...)``: coverage restored through the option.

The miscalibrated model is deliberate: a Bayesian polynomial expert whose
predictive variance is divided by 4 (a callable expert, the estimator's own
extension point), on the two-regime step function with N(0, 0.1²) noise.  Its
90 % intervals cover about 0.58.  With ``recalibration_fraction=0.4`` of 1500
rows, 900 fit the model and the last 600 calibrate it; the test block is 1000
fresh rows.

Tolerance: split-conformal coverage given the calibration block scatters
around the level with variance about l(1-l)/n_cal, the test block adds
l(1-l)/n_test, so the check is 3·sqrt(l(1-l)(1/n_cal + 1/n_test)), i.e.
``coverage_tolerance`` at n_eff = 1/(1/600 + 1/1000) = 375; the isotonic map's
error is of the same order and gets the same check.
"""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest
from sklearn.base import clone
from sklearn.exceptions import NotFittedError
from sklearn.utils.estimator_checks import (
    check_do_not_raise_errors_in_init_or_set_params,
    check_get_params_invariance,
    check_no_attributes_set_in_init,
    check_parameters_default_constructible,
    check_set_params,
)

from bayes_ccr.calibration import (
    RecalibratedPredictive,
    coverage_ok,
    coverage_tolerance,
    crps_from_quantiles,
    interval_summary,
)
from bayes_ccr.ccr import BayesianCCR, GaussianPredictive
from bayes_ccr.ccr.experts import PolyExpert
from bayes_ccr.metrics import crps_gaussian

from .conftest import make_step

LEVELS = (0.5, 0.8, 0.9, 0.95)
N, N_TEST, FRACTION = 1500, 1000, 0.4
N_CAL = round(FRACTION * N)
N_FIT = N - N_CAL
N_EFF = int(1 / (1 / N_CAL + 1 / N_TEST))
METHODS = ("conformal", "mondrian", "isotonic")


class OverconfidentPoly(PolyExpert):
    """Bayesian polynomial expert reporting a quarter of its predictive variance."""

    def predict_moments(self, X):  # type: ignore[no-untyped-def]
        m, v = super().predict_moments(X)
        return m, 0.25 * v


def _est(recalibration=None, expert=OverconfidentPoly, **kw):  # type: ignore[no-untyped-def]
    params = {"degree": 5}
    return BayesianCCR(
        gate="xgboost",
        expert=expert,
        n_clusters=2,
        random_state=0,
        expert_params=params,
        recalibration=recalibration,
        recalibration_fraction=FRACTION,
        **kw,
    )


@pytest.fixture(scope="module")
def data():  # type: ignore[no-untyped-def]
    return make_step(N, seed=21), make_step(N_TEST, seed=22)


@pytest.fixture(scope="module")
def base_model(data):  # type: ignore[no-untyped-def]
    """The same model without recalibration, fitted on the same first 900 rows."""
    (X, y), _ = data
    return _est(None).fit(X[:N_FIT], y[:N_FIT])


@pytest.fixture(scope="module")
def recalibrated(data):  # type: ignore[no-untyped-def]
    (X, y), _ = data
    out = {}
    for m in METHODS:
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # no Mondrian fallback expected
            out[m] = _est(m).fit(X, y)
    return out


def _summary(dist, y):  # type: ignore[no-untyped-def]
    return interval_summary(y, {lv: dist.interval(lv) for lv in LEVELS})


def test_option_restores_coverage_and_reports_the_width_cost(
    data, base_model, recalibrated, capsys
) -> None:  # type: ignore[no-untyped-def]
    _, (Xt, yt) = data
    before = _summary(base_model.predict_dist(Xt), yt)
    assert not any(coverage_ok(before).values())
    rows = [("none (variance / 4)", before)]
    for m in METHODS:
        est = recalibrated[m]
        d = est.predict_dist(Xt)
        assert isinstance(d, RecalibratedPredictive)
        assert est.calibration_block_ == (N_FIT, N)
        assert est.n_calibration_ == N_CAL
        # Honest split: the base is exactly the model fitted on the first rows.
        ref = base_model.predict_dist(Xt)
        np.testing.assert_array_equal(d.base.means, ref.means)
        np.testing.assert_array_equal(d.base.variances, ref.variances)
        after = _summary(d, yt)
        rows.append((m, after))
        assert coverage_ok(after, n=N_EFF) == dict.fromkeys(
            ("0.5", "0.8", "0.9", "0.95"), True
        ), m
        for k in after["width"]:
            assert after["width"][k] > before["width"][k]  # the cost, paid
        # Isotonic is marginal and reaches deep into the mixture's tail at the
        # outer levels: R^{-1}(0.975) is about the model's 0.9999 quantile,
        # where the other regime's 1e-4 gate weight (3 K away) sets the end
        # point (measured widths 0.80 and 2.2 at 90 / 95 %, against 0.34 and
        # 0.41 for conformal), so its interval score improves only inside.
        inner = ("0.5", "0.8") if m == "isotonic" else tuple(after["width"])
        for k in inner:
            assert after["interval_score"][k] < before["interval_score"][k], (m, k)
    with capsys.disabled():
        print(
            f"\nrecalibration option, {N_CAL} calibration rows, {N_TEST} test rows "
            f"(tolerance at 90 %: ±{coverage_tolerance(N_EFF, 0.9):.3f})"
        )
        print("  method              " + "".join(f"  cov{k:>5} width" for k in LEVELS))
        for name, s in rows:
            cells = "".join(
                f"  {s['coverage'][f'{k:g}']:8.3f} {s['width'][f'{k:g}']:5.3f}"
                for k in LEVELS
            )
            print(f"  {name:20s} {cells}")


def test_mondrian_option_calibrates_each_regime_on_its_own(
    data, base_model, recalibrated
) -> None:  # type: ignore[no-untyped-def]
    _, (Xt, yt) = data
    est = recalibrated["mondrian"]
    cal = est.recalibrator_
    assert set(cal.group_sizes_) == {0, 1}
    assert cal.fallbacks_ == {lv: [] for lv in LEVELS}
    lo, hi = est.predict_dist(Xt).interval(0.9)
    regime = np.argmax(est.gate_proba(Xt), axis=1)
    for g in (0, 1):
        rows = regime == g
        cov = float(np.mean((yt[rows] >= lo[rows]) & (yt[rows] <= hi[rows])))
        n_eff = int(1 / (1 / rows.sum() + 1 / cal.group_sizes_[g]))
        assert abs(cov - 0.9) <= coverage_tolerance(n_eff, 0.9), (g, cov)


def test_fit_with_option_equals_base_fit_then_recalibrate(data, base_model) -> None:  # type: ignore[no-untyped-def]
    (X, y), (Xt, _) = data
    for m in METHODS:
        a = _est(m).fit(X, y)
        # The base fitted on the first rows, recalibrated on the rest by hand.
        b = clone(base_model).fit(X[:N_FIT], y[:N_FIT]).set_params(recalibration=m)
        b.recalibrate(X[N_FIT:], y[N_FIT:])
        assert b.calibration_block_ is None  # rows chosen by the caller
        for lv in (0.5, 0.9, 0.95):
            np.testing.assert_array_equal(
                a.predict_dist(Xt).interval(lv)[0], b.predict_dist(Xt).interval(lv)[0]
            )


@pytest.mark.parametrize("method", METHODS)
def test_save_load_round_trip_is_exact(data, method, tmp_path) -> None:  # type: ignore[no-untyped-def]
    (X, y), (Xt, yt) = data
    est = _est(method, expert="poly").fit(X, y)
    est.save(tmp_path / "m")
    with np.load(tmp_path / "m" / "arrays.npz", allow_pickle=False) as z:
        assert {"recal.y", "recal.weights", "recal.groups"} <= set(z.files)
        assert all(z[k].dtype != object for k in z.files)
    doc = json.loads((tmp_path / "m" / "model.json").read_text())
    assert doc["meta"]["recalibration"]["method"] == method
    back = BayesianCCR.load(tmp_path / "m")
    assert back.get_params() == est.get_params()
    assert back.calibration_block_ == est.calibration_block_ == (N_FIT, N)
    a, b = est.predict_dist(Xt[:200]), back.predict_dist(Xt[:200])
    assert isinstance(b, RecalibratedPredictive)
    for lv in (0.5, 0.7, 0.9, 0.95):  # 0.7 was not computed at fit time
        for u, v in zip(a.interval(lv), b.interval(lv), strict=True):
            np.testing.assert_array_equal(u, v)
    q = np.array([0.1, 0.5, 0.9])
    np.testing.assert_array_equal(a.quantile(q), b.quantile(q))
    if method == "isotonic":
        np.testing.assert_array_equal(a.cdf(yt[:200]), b.cdf(yt[:200]))


def test_a_version_1_file_loads_without_recalibration(data, tmp_path) -> None:  # type: ignore[no-untyped-def]
    """Files written before the option (format version 1) still load."""
    import hashlib

    (X, y), (Xt, _) = data
    est = _est(None, expert="poly").fit(X[:300], y[:300])
    est.save(tmp_path / "m")
    path = tmp_path / "m" / "model.json"
    doc = json.loads(path.read_text())
    doc["format_version"] = 1
    for key in ("recalibration", "recalibration_fraction"):
        del doc["meta"]["params"][key]
    del doc["meta"]["recalibration"]
    doc["meta_sha256"] = hashlib.sha256(
        json.dumps(doc["meta"], sort_keys=True, allow_nan=False).encode()
    ).hexdigest()
    path.write_text(json.dumps(doc))
    back = BayesianCCR.load(tmp_path / "m")
    assert back.recalibration is None
    assert back.recalibrator_ is None
    np.testing.assert_array_equal(
        back.predict_dist(Xt).means, est.predict_dist(Xt).means
    )


def test_clone_and_params_carry_the_option() -> None:
    est = _est("mondrian", expert="poly")
    twin = clone(est)
    assert twin.get_params()["recalibration"] == "mondrian"
    assert twin.get_params()["recalibration_fraction"] == FRACTION
    assert twin.get_params() == est.get_params()
    # The estimator contract checks that need no data (the full sklearn suite
    # runs on the default estimator in test_sklearn_checks.py; its datasets of
    # 10-30 rows are below the 20 calibration rows a recalibration needs).
    name = type(est).__name__
    for check in (
        check_parameters_default_constructible,
        check_no_attributes_set_in_init,
        check_get_params_invariance,
        check_set_params,
        check_do_not_raise_errors_in_init_or_set_params,
    ):
        check(name, clone(est))


def test_fit_is_deterministic_and_leaves_params_alone(data) -> None:  # type: ignore[no-untyped-def]
    (X, y), (Xt, _) = data
    est = _est("conformal", expert="poly")
    params = est.get_params()
    assert est.fit(X[:500], y[:500]) is est
    assert est.get_params() == params
    a = est.predict_dist(Xt).interval(0.9)
    b = clone(est).fit(X[:500], y[:500]).predict_dist(Xt).interval(0.9)
    np.testing.assert_array_equal(a[0], b[0])
    # predict stays the base mixture's mean.
    np.testing.assert_allclose(est.predict(Xt), est.predict_dist(Xt).mean)


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"recalibration": "platt"}, "recalibration must be None or one of"),
        ({"recalibration": "conformal", "recalibration_fraction": 1.0}, r"in \(0, 1\)"),
        ({"recalibration": "conformal", "recalibration_fraction": 0.0}, r"in \(0, 1\)"),
        ({"recalibration": "conformal", "recalibration_fraction": "0.2"}, "number"),
    ],
)
def test_bad_options_raise_naming_them(data, kw, match) -> None:  # type: ignore[no-untyped-def]
    (X, y), _ = data
    with pytest.raises(ValueError, match=match):
        BayesianCCR(expert="poly", n_clusters=1, **kw).fit(X[:200], y[:200])


def test_too_few_calibration_rows_raise(data) -> None:  # type: ignore[no-untyped-def]
    (X, y), (Xt, yt) = data
    est = BayesianCCR(expert="poly", n_clusters=1, recalibration="conformal")
    with pytest.raises(ValueError, match=r"last 10 of n_samples = 50 .* at least 20"):
        est.fit(X[:50], y[:50])
    fitted = BayesianCCR(expert="poly", n_clusters=1).fit(X[:200], y[:200])
    with pytest.raises(ValueError, match="recalibration is None"):
        fitted.recalibrate(Xt[:50], yt[:50])
    fitted.set_params(recalibration="isotonic")
    with pytest.raises(NotFittedError, match="recalibrate"):
        fitted.predict_dist(Xt)
    with pytest.raises(ValueError, match="at least 20"):
        fitted.recalibrate(Xt[:19], yt[:19])
    with pytest.raises(ValueError, match="y_cal"):
        fitted.recalibrate(Xt[:30], yt[:29])
    # A level whose conformal margin needs more rows than there are says so.
    conf = fitted.set_params(recalibration="conformal").recalibrate(Xt[:30], yt[:30])
    with pytest.raises(ValueError, match="at least 99"):
        conf.predict_dist(Xt[:5]).interval(0.99)


def test_what_conformal_does_not_define_raises(recalibrated, data) -> None:  # type: ignore[no-untyped-def]
    _, (Xt, yt) = data
    d = recalibrated["conformal"].predict_dist(Xt[:20])
    for call in (
        lambda: d.cdf(yt[:20]),
        lambda: d.crps(yt[:20]),
        lambda: d.sample(3, seed=0),
        lambda: d.log_prob(yt[:20]),
    ):
        with pytest.raises(NotImplementedError, match=r"\.base"):
            call()
    # What it defines: quantiles are the ends of the conformal central intervals.
    lo, hi = d.interval(0.8)
    qs = d.quantile(np.array([0.1, 0.5, 0.9]))
    np.testing.assert_array_equal(qs[0], lo)
    np.testing.assert_array_equal(qs[2], hi)
    np.testing.assert_allclose(qs[1], d.base.quantile(0.5))
    assert len(d[3:7]) == 4
    assert d[2].interval(0.9)[0][0] == d.interval(0.9)[0][2]  # row slicing


def test_isotonic_option_is_a_distribution(recalibrated, data) -> None:  # type: ignore[no-untyped-def]
    _, (Xt, yt) = data
    d = recalibrated["isotonic"].predict_dist(Xt[:50])
    q = d.quantile(np.array([0.05, 0.3, 0.95]))
    np.testing.assert_allclose(d.cdf(q[1]), 0.3, atol=2e-3)  # cdf(quantile(q)) = q
    # Inverse-transform draws follow the recalibrated CDF: the share below the
    # 0.3 quantile is Binomial(n, 0.3)/n.
    s = d.sample(400, seed=1)
    frac = float(np.mean(s <= q[1]))
    assert abs(frac - 0.3) <= 3 * np.sqrt(0.3 * 0.7 / s.size)
    c = d.crps(yt[:50])
    assert c.shape == (50,)
    assert np.all(c > 0)
    with pytest.raises(NotImplementedError, match="density"):
        d.log_prob(yt[:50])


def test_crps_from_quantiles_matches_the_gaussian_closed_form() -> None:
    rng = np.random.default_rng(3)
    mu, sd = rng.normal(size=200), rng.uniform(0.5, 2.0, 200)
    y = mu + sd * rng.standard_normal(200)
    g = GaussianPredictive(mu, sd**2)
    num = crps_from_quantiles(g.quantile, y)
    np.testing.assert_allclose(num, crps_gaussian(y, mu, sd), rtol=5e-3)


def test_blocked_cv_and_recalibration_combine(data) -> None:  # type: ignore[no-untyped-def]
    """Blocked-CV picks its variance factor inside the fitted rows only."""
    (X, y), _ = data
    est = BayesianCCR(
        expert="poly",
        n_clusters=1,
        calibration="blocked_cv",
        calibration_folds=3,
        recalibration="conformal",
        recalibration_fraction=0.25,
        random_state=0,
    ).fit(X[:400], y[:400])
    ref = BayesianCCR(
        expert="poly",
        n_clusters=1,
        calibration="blocked_cv",
        calibration_folds=3,
        random_state=0,
    ).fit(X[:300], y[:300])
    assert est.variance_scale_ == ref.variance_scale_
    assert est.calibration_block_ == (300, 400)
