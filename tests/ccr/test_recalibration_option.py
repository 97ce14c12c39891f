"""``BayesianCCR(calibration=...)``: one knob, coverage restored, one predictive type.

The miscalibrated model is deliberate: a Bayesian polynomial expert whose
predictive variance is divided by 4 (a callable expert, the estimator's own
extension point), on the two-regime step function with N(0, 0.1²) noise.  Its
90 % intervals cover about 0.58.  Of 1500 rows, ``"conformal"`` and
``"mondrian"`` fit the model on the first 900 and calibrate it on the last 600
(``calibration_fraction=0.4``); ``"blocked_cv"`` fits on all 1500 and
calibrates on their out-of-fold predictive.  The test block is 1000 fresh rows.

Tolerance: a conformal factor from n_cal rows scatters the coverage with
variance about l(1-l)/n_cal, the test block adds l(1-l)/n_test, so the check is
z·sqrt(l(1-l)(1/n_cal + 1/n_test)) (``coverage_tolerance`` at n_eff =
1/(1/600 + 1/1000) = 375), z the Bonferroni threshold of the test's checks
(``tests.tolerance``).  One variance factor restores every level here because
the shape is right (Gaussian noise, variance off by a constant); the blocked-CV
factor, fitted on the 1500 out-of-fold rows, gets the same check.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from sklearn.base import clone
from sklearn.utils.estimator_checks import (
    check_do_not_raise_errors_in_init_or_set_params,
    check_get_params_invariance,
    check_no_attributes_set_in_init,
    check_parameters_default_constructible,
    check_set_params,
)

from bayes_ccr.calibration import coverage_ok, coverage_tolerance, interval_summary
from bayes_ccr.ccr import BayesianCCR, MixturePredictive
from bayes_ccr.ccr.experts import PolyExpert
from tests.seeds import seeded
from tests.tolerance import z_crit

from .conftest import make_step

LEVELS = (0.5, 0.8, 0.9, 0.95)
N, N_TEST, FRACTION = 1500, 1000, 0.4
N_CAL = round(FRACTION * N)
N_FIT = N - N_CAL
N_EFF = int(1 / (1 / N_CAL + 1 / N_TEST))
METHODS = ("blocked_cv", "conformal", "mondrian")
Z_ALL = z_crit(len(LEVELS) * len(METHODS))  # every method at every level
FORMAT2 = Path(__file__).parent / "data" / "format2"


class OverconfidentPoly(PolyExpert):
    """Bayesian polynomial expert reporting a quarter of its predictive variance."""

    def predict_moments(self, X):  # type: ignore[no-untyped-def]
        m, v = super().predict_moments(X)
        return m, 0.25 * v


def _est(calibration=None, expert=OverconfidentPoly, **kw):  # type: ignore[no-untyped-def]
    return BayesianCCR(
        gate="xgboost",
        expert=expert,
        n_clusters=2,
        random_state=seeded(0),
        expert_params={"degree": 5},
        calibration=calibration,
        calibration_fraction=FRACTION,
        **kw,
    )


@pytest.fixture(scope="module")
def data():  # type: ignore[no-untyped-def]
    return make_step(N, seed=seeded(21)), make_step(N_TEST, seed=seeded(22))


@pytest.fixture(scope="module")
def base_model(data):  # type: ignore[no-untyped-def]
    """The same model without calibration, fitted on the same first 900 rows."""
    (X, y), _ = data
    return _est(None).fit(X[:N_FIT], y[:N_FIT])


@pytest.fixture(scope="module")
def calibrated(data):  # type: ignore[no-untyped-def]
    (X, y), _ = data
    return {m: _est(m).fit(X, y) for m in METHODS}


def _summary(dist, y):  # type: ignore[no-untyped-def]
    return interval_summary(y, {lv: dist.interval(lv) for lv in LEVELS})


def test_option_restores_coverage_and_reports_the_width_cost(
    data, base_model, calibrated, capsys
) -> None:  # type: ignore[no-untyped-def]
    _, (Xt, yt) = data
    before = _summary(base_model.predict_dist(Xt), yt)
    # Negative control: the uncalibrated model fails the same check.
    assert not any(coverage_ok(before, z=Z_ALL).values())
    rows = [("none (variance / 4)", before)]
    for m in METHODS:
        est = calibrated[m]
        d = est.predict_dist(Xt)
        assert type(d) is MixturePredictive  # one type, whatever the method
        assert est.calibration_["method"] == m
        if m == "blocked_cv":
            assert est.calibration_["block"] is None
            assert est.calibration_["rows"] == N
        else:
            assert est.calibration_["block"] == (N_FIT, N)
            assert est.calibration_["rows"] == N_CAL
            # Honest split: before calibration it is the model of the first rows.
            ref = base_model.predict_dist(Xt)
            raw = est.predict_dist(Xt, calibrated=False)
            np.testing.assert_array_equal(raw.means, ref.means)
            np.testing.assert_array_equal(raw.variances, ref.variances)
        after = _summary(d, yt)
        rows.append((m, after))
        n = N_EFF if m != "blocked_cv" else int(1 / (1 / N + 1 / N_TEST))
        assert coverage_ok(after, z=Z_ALL, n=n) == dict.fromkeys(
            ("0.5", "0.8", "0.9", "0.95"), True
        ), m
        for k in after["width"]:
            assert after["width"][k] > before["width"][k]  # the cost, paid
            assert after["interval_score"][k] < before["interval_score"][k], (m, k)
        # The factor undoes the variance / 4 of the expert.
        assert 2.0 < est.variance_scale_ < 8.0, m
    with capsys.disabled():
        print(
            f"\ncalibration option, {N_CAL} calibration rows, {N_TEST} test rows "
            f"(tolerance at 90 %: ±{coverage_tolerance(N_EFF, 0.9, Z_ALL):.3f})"
        )
        print("  method              " + "".join(f"  cov{k:>5} width" for k in LEVELS))
        for name, s in rows:
            cells = "".join(
                f"  {s['coverage'][f'{k:g}']:8.3f} {s['width'][f'{k:g}']:5.3f}"
                for k in LEVELS
            )
            print(f"  {name:20s} {cells}")


def test_calibrated_predictive_samples_its_own_cdf(data, calibrated) -> None:  # type: ignore[no-untyped-def]
    """Draws follow the calibrated mixture: the share below its 0.3 quantile is
    Binomial(n, 0.3)/n, and not below the uncalibrated one's (negative control)."""
    _, (Xt, _) = data
    d = calibrated["conformal"].predict_dist(Xt[:50])
    q = d.quantile(0.3)
    np.testing.assert_allclose(d.cdf(q), 0.3, atol=1e-8)
    s = d.sample(400, seed=seeded(1))
    tol = z_crit(2) * np.sqrt(0.3 * 0.7 / s.size)
    assert abs(float(np.mean(s <= q)) - 0.3) <= tol
    q_raw = (
        calibrated["conformal"].predict_dist(Xt[:50], calibrated=False).quantile(0.3)
    )
    assert abs(float(np.mean(s <= q_raw)) - 0.3) > tol
    assert np.all(np.isfinite(d.log_prob(d.mean)))
    assert d.crps(d.mean).shape == (50,)


def test_mondrian_option_calibrates_each_regime_on_its_own(data, calibrated) -> None:  # type: ignore[no-untyped-def]
    _, (Xt, yt) = data
    est = calibrated["mondrian"]
    assert est.calibration_["fallbacks"] == []
    assert len(est.variance_scales_) == est.n_clusters_
    lo, hi = est.predict_dist(Xt).interval(0.9)
    regime = np.argmax(est.gate_proba(Xt), axis=1)
    (X, _), _ = data
    cal_regime = np.argmax(est.gate_proba(X[N_FIT:]), axis=1)
    for g in (0, 1):
        rows = regime == g
        cov = float(np.mean((yt[rows] >= lo[rows]) & (yt[rows] <= hi[rows])))
        n_eff = int(1 / (1 / rows.sum() + 1 / (cal_regime == g).sum()))
        assert abs(cov - 0.9) <= coverage_tolerance(n_eff, 0.9, z_crit(2)), (g, cov)


def test_fit_with_option_equals_base_fit_then_recalibrate(data, base_model) -> None:  # type: ignore[no-untyped-def]
    (X, y), (Xt, _) = data
    for m in ("conformal", "mondrian"):
        a = _est(m).fit(X, y)
        # The base fitted on the first rows, recalibrated on the rest by hand.
        b = clone(base_model).fit(X[:N_FIT], y[:N_FIT]).set_params(calibration=m)
        b.recalibrate(X[N_FIT:], y[N_FIT:])
        assert b.calibration_["block"] is None  # rows chosen by the caller
        np.testing.assert_array_equal(a.variance_scales_, b.variance_scales_)
        for lv in (0.5, 0.9, 0.95):
            np.testing.assert_array_equal(
                a.predict_dist(Xt).interval(lv)[0], b.predict_dist(Xt).interval(lv)[0]
            )


@pytest.mark.parametrize("method", [*METHODS, None])
def test_save_load_round_trip_is_exact(data, method, tmp_path) -> None:  # type: ignore[no-untyped-def]
    (X, y), (Xt, _yt) = data
    est = _est(method, expert="poly").fit(X[:600], y[:600])
    est.save(tmp_path / "m")
    with np.load(tmp_path / "m" / "arrays.npz", allow_pickle=False) as z:
        assert all(z[k].dtype != object for k in z.files)
    doc = json.loads((tmp_path / "m" / "model.json").read_text())
    assert doc["format_version"] == 3
    assert doc["meta"]["calibration"]["method"] == method
    back = BayesianCCR.load(tmp_path / "m")
    assert back.get_params() == est.get_params()
    assert back.calibration_ == est.calibration_
    assert back.structure_ == json.loads(json.dumps(est.structure_))
    a, b = est.predict_dist(Xt[:200]), back.predict_dist(Xt[:200])
    for u, v in (
        (a.weights, b.weights),
        (a.means, b.means),
        (a.variances, b.variances),
    ):
        np.testing.assert_array_equal(u, v)


@pytest.mark.parametrize(
    ("name", "method"),
    [
        ("plain", None),
        ("blocked_cv", "blocked_cv"),
        ("conformal", "conformal"),
        ("mondrian", "mondrian"),
        ("isotonic", "conformal"),
    ],
)
def test_format_2_models_still_load_and_sample(name, method) -> None:  # type: ignore[no-untyped-def]
    """Models saved before the one knob (format 2, data/format2/make_format2.py):
    the same mixture means; a recalibrated one (conformal, Mondrian, isotonic)
    gets today's calibration of its stored block, so it samples and plans."""
    path = FORMAT2 / f"v2_{name}"
    est = BayesianCCR.load(path)
    ref = np.load(path / "expected.npz")
    d = est.predict_dist(ref["X"])
    assert type(d) is MixturePredictive
    # To rounding: the fixture was written on another machine (its exp and BLAS
    # kernels move the last bits; a wrongly loaded parameter moves far more).
    np.testing.assert_allclose(d.mean, ref["mean"], rtol=1e-12, atol=0)
    assert est.calibration == method
    assert d.sample(3, seed=0).shape == (3, ref["X"].shape[0])
    lo, hi = d.interval(0.9)
    if name in ("conformal", "mondrian", "isotonic"):
        assert "converted on load" in est.calibration_["note"]
        assert est.calibration_["rows"] == 60
        # Intervals near the old ones (conformal at 90 % on the same 60 rows:
        # the old CQR margin or isotonic map against today's variance factor;
        # measured within 0.1 and, isotonic, 0.12 of a 3.5 K wide interval).
        tol = 0.25 if name == "isotonic" else 0.15
        assert np.abs(hi - ref["hi"]).max() < tol
        assert np.abs(lo - ref["lo"]).max() < tol
    else:
        np.testing.assert_allclose(lo, ref["lo"], atol=1e-8)
        np.testing.assert_allclose(hi, ref["hi"], atol=1e-8)


def test_clone_and_params_carry_the_option() -> None:
    est = _est("mondrian", expert="poly")
    twin = clone(est)
    assert twin.get_params()["calibration"] == "mondrian"
    assert twin.get_params()["calibration_fraction"] == FRACTION
    assert twin.get_params() == est.get_params()
    # The estimator contract checks that need no data (the full sklearn suite
    # runs on the default estimator in test_sklearn_checks.py).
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
    np.testing.assert_allclose(est.predict(Xt), est.predict_dist(Xt).mean)


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"calibration": "platt"}, "calibration must be one of"),
        ({"calibration": "isotonic"}, "calibration must be one of"),
        ({"calibration": "conformal", "calibration_fraction": 1.0}, r"in \(0, 1\)"),
        ({"calibration": "conformal", "calibration_fraction": 0.0}, r"in \(0, 1\)"),
        ({"calibration_fraction": "0.2"}, "calibration_fraction must be a number"),
        ({"calibration_level": 1.5}, "calibration_level must be a number"),
        ({"cv_folds": 1}, "cv_folds must be >= 2"),
        ({"selection": "silhouette"}, "selection must be"),
        ({"sharing": "pool"}, "sharing must be"),
        ({"small_cluster": "drop"}, "small_cluster must be"),
    ],
)
def test_bad_options_raise_naming_them(data, kw, match) -> None:  # type: ignore[no-untyped-def]
    (X, y), _ = data
    with pytest.raises(ValueError, match=match):
        BayesianCCR(expert="poly", n_clusters=1, **kw).fit(X[:200], y[:200])


def test_too_few_calibration_rows_raise(data) -> None:  # type: ignore[no-untyped-def]
    (X, y), (Xt, yt) = data
    est = BayesianCCR(expert="poly", n_clusters=1, calibration="conformal")
    with pytest.raises(ValueError, match=r"last 10 of n_samples = 50 .* at least 20"):
        est.fit(X[:50], y[:50])
    fitted = BayesianCCR(expert="poly", n_clusters=1).fit(X[:200], y[:200])
    with pytest.raises(ValueError, match="recalibrate needs calibration"):
        fitted.recalibrate(Xt[:50], yt[:50])
    fitted.set_params(calibration="conformal")
    with pytest.raises(ValueError, match="at least 20"):
        fitted.recalibrate(Xt[:19], yt[:19])
    with pytest.raises(ValueError, match="y_cal"):
        fitted.recalibrate(Xt[:30], yt[:29])
    # A level whose conformal factor needs more rows than there are says so.
    fitted.set_params(calibration_level=0.99)
    with pytest.raises(ValueError, match="at least 99"):
        fitted.recalibrate(Xt[:30], yt[:30])
