"""Calibration summaries and the report folder on exact Gaussian predictives."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy import stats

from bayes_ccr.calibration import (
    ScaledVariance,
    calibration_summary,
    coverage_ok,
    coverage_tolerance,
    interval_summary,
    markdown_table,
    write_calibration_report,
)
from bayes_ccr.ccr import GaussianPredictive, MixturePredictive
from tests.seeds import seeded
from tests.tolerance import p_crit, z_crit


def _exact(n: int, seed: int) -> tuple[np.ndarray, GaussianPredictive]:
    """Observations drawn from exactly the predictive: calibrated by construction."""
    rng = np.random.default_rng(seeded(seed))
    mu = rng.normal(0.0, 2.0, n)
    sd = rng.uniform(0.5, 1.5, n)
    return mu + sd * rng.standard_normal(n), GaussianPredictive(mu, sd**2)


def test_tolerance_is_three_binomial_sigmas() -> None:
    assert coverage_tolerance(1000, 0.9) == pytest.approx(3 * np.sqrt(0.09 / 1000))
    with pytest.raises(ValueError, match="positive"):
        coverage_tolerance(0, 0.9)
    with pytest.raises(ValueError, match="level"):
        coverage_tolerance(10, 1.0)


def test_exact_predictive_passes_and_scaled_one_fails() -> None:
    y, d = _exact(2000, 5)
    s = calibration_summary(y, d)
    assert all(coverage_ok(s, z=z_crit(5)).values())  # 4 levels and the PIT
    assert s["pit_pvalue"] > p_crit(5)
    # Width of a central Gaussian interval: 2 z σ, averaged.
    z = stats.norm.ppf(0.95)
    assert s["width"]["0.9"] == pytest.approx(np.mean(2 * z * d.std))
    np.testing.assert_allclose(s["crps"], np.mean(d.crps(y)))

    class Wrap:
        def predict_dist(self, X):  # type: ignore[no-untyped-def]
            return d

    for f in (0.25, 4.0):
        bad = calibration_summary(y, ScaledVariance(Wrap(), f).predict_dist(None))
        assert not any(coverage_ok(bad, z=z_crit(5)).values())
        assert bad["pit_pvalue"] < 1e-6


def test_scaled_variance_keeps_mixture_weights_and_means() -> None:
    w = np.array([[0.3, 0.7], [0.5, 0.5]])
    m = np.array([[0.0, 1.0], [2.0, 3.0]])
    v = np.ones((2, 2))

    class Wrap:
        def predict_dist(self, X):  # type: ignore[no-untyped-def]
            return MixturePredictive(w, m, v)

    d = ScaledVariance(Wrap(), 0.25).predict_dist(None)
    np.testing.assert_array_equal(d.weights, w)
    np.testing.assert_array_equal(d.means, m)
    np.testing.assert_array_equal(d.variances, 0.25 * v)
    with pytest.raises(ValueError, match="positive"):
        ScaledVariance(Wrap(), 0.0)


def test_interval_summary_and_table() -> None:
    y = np.array([0.0, 1.0, 2.0, 3.0])
    s = interval_summary(y, {0.5: (y - 0.5, y + 0.5), 0.9: (y + 1, y + 2)})
    assert s["coverage"] == {"0.5": 1.0, "0.9": 0.0}
    assert s["width"] == {"0.5": 1.0, "0.9": 1.0}
    # Misses by 1 below the lower bound: width 1 + (2/0.1)·1.
    assert s["interval_score"]["0.9"] == pytest.approx(21.0)
    y2, d = _exact(100, 1)
    text = markdown_table(calibration_summary(y2, d))
    assert "| 0.95 |" in text
    assert "pit_pvalue" in text


def test_summary_rejects_mismatched_lengths() -> None:
    y, d = _exact(50, 2)
    with pytest.raises(ValueError, match="rows of the predictive"):
        calibration_summary(y[:-1], d)


def test_report_folder(tmp_path) -> None:  # type: ignore[no-untyped-def]
    y, d = _exact(300, 3)
    s = write_calibration_report(y, d, tmp_path / "r", extra={"model": "m"})
    r = json.loads((tmp_path / "r" / "calibration.json").read_text())
    assert r["coverage"] == pytest.approx(s["coverage"])
    assert r["model"] == "m"
    assert len(r["reliability"]["nominal"]) == len(r["reliability"]["empirical"])
    for name in ("reliability.png", "pit.png", "calibration.md"):
        assert (tmp_path / "r" / name).stat().st_size > 0


def test_summary_of_a_conformal_predictive_says_whose_pit_and_crps() -> None:
    """Coverage from the recalibrated intervals; PIT and CRPS from the base, named."""
    from bayes_ccr.calibration import ConformalCalibrator, RecalibratedPredictive

    y_cal, d_cal = _exact(400, 8)
    y, d = _exact(500, 9)
    narrow = GaussianPredictive(d.mean, d.var / 4)
    cal = ConformalCalibrator().fit(
        GaussianPredictive(d_cal.mean, d_cal.var / 4), y_cal
    )
    r = RecalibratedPredictive(narrow, "conformal", cal)
    s = calibration_summary(y, r)
    lo, hi = r.interval(0.9)
    assert s["coverage"]["0.9"] == pytest.approx(np.mean((y >= lo) & (y <= hi)))
    assert s["crps"] == pytest.approx(np.mean(narrow.crps(y)))
    assert "uncalibrated base" in s["scores_of"]
    assert "PIT and CRPS: uncalibrated base" in markdown_table(s)
    assert "scores_of" not in calibration_summary(y, d)
