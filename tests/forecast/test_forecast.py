"""Tests of the weather forecasters: skill, calibration, bounds, errors, seeds."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from scipy import special, stats

from bayes_ccr.forecast import (
    ClimatologyForecaster,
    NotFittedError,
    PerfectForecast,
    PersistenceForecaster,
    WeatherForecast,
    XGBoostForecaster,
    forecast_skill,
)
from tests.seeds import seeded
from tests.tolerance import p_crit, z_crit


@pytest.fixture(scope="module")
def xgb(train) -> XGBoostForecaster:
    return XGBoostForecaster(max_horizon=24, seed=0).fit(train, ["temp_air", "ghi"])


def synthetic(n_days: int = 365, seed: int = 0) -> pd.DataFrame:
    """Stationary hourly 'temperature': diurnal cycle + AR(1) anomaly (phi 0.9)."""
    rng = np.random.default_rng(seed)
    index = pd.date_range("2021-01-01", periods=24 * n_days, freq="1h")
    a = np.zeros(index.size)
    eps = rng.standard_normal(index.size)
    for t in range(1, index.size):
        a[t] = 0.9 * a[t - 1] + eps[t]
    temp = 10 + 6 * np.sin(2 * np.pi * (index.hour - 9) / 24) + a
    return pd.DataFrame({"temp_air": temp}, index=index)


@pytest.mark.slow
def test_xgboost_beats_persistence_at_6h_and_24h(xgb, beats_persistence):
    """The issue's 'Done when': RMSE of air temperature on held-out TMY days."""
    skill = beats_persistence(xgb)
    assert set(skill["forecaster"]) == {
        "XGBoostForecaster",
        "persistence_daily",
        "persistence_last",
        "climatology",
    }
    assert np.all(np.isfinite(skill[["rmse", "crps", "coverage"]].to_numpy()))


def _coverage(fc_list, truth, shrink=1.0):
    hits = []
    for fc, y in zip(fc_list, truth, strict=True):
        lo, hi = fc.interval(0.9)
        mid = fc.quantile(0.5)
        lo, hi = mid + (lo - mid) / shrink, mid + (hi - mid) / shrink
        hits.append((y >= lo) & (y <= hi))
    return float(np.mean(hits))


def _stationary_coverage(seed: int = 0):
    w = synthetic(seed=seed)
    split = 24 * 270
    f = XGBoostForecaster(max_horizon=24, n_estimators=60, seed=seed + 1).fit(
        w.iloc[:split]
    )
    origins = np.arange(split + 24, len(w) - 25, 24)
    leads = np.array([6, 12, 24]) - 1
    fcs, truth = [], []
    for o in origins:
        fc = f.forecast(w.iloc[: o + 1], 24)
        fcs.append(
            WeatherForecast(
                fc.index[leads],
                fc.columns,
                fc.mean[leads],
                fc.levels,
                fc.quantiles[:, leads],
                fc.lead_correlation,
            )
        )
        truth.append(w.to_numpy()[o + 1 + leads])
    return fcs, truth, origins.size


@pytest.mark.slow
def test_interval_coverage_on_stationary_data_and_shrunk_control():
    """90 % intervals cover 90 % of held-out truths; intervals shrunk 4x do not.

    One origin per day (errors a day apart are nearly independent: 0.9**24 =
    0.08) and leads 6, 12, 24 h. The tolerance is 3 standard errors of two
    binomial sources: the test sample (n = number of origins; leads of one
    origin correlate, so not 3x that) and the error quantiles themselves,
    estimated from about one independent error per training day (270); z is
    the threshold of the test's two checks at a false-alarm rate of 1e-3.
    """
    fcs, truth, n_origins = _stationary_coverage(seed=seeded(0))
    tol = z_crit(2) * np.sqrt(0.9 * 0.1 / n_origins + 0.9 * 0.1 / 270)
    cov = _coverage(fcs, truth)
    assert abs(cov - 0.9) < tol, (cov, tol)
    assert abs(_coverage(fcs, truth, shrink=4.0) - 0.9) > tol


def test_irradiance_non_negative_and_zero_at_night(greensboro, xgb):
    history = greensboro.loc[:"2021-10-20 12:00"]
    fc = xgb.forecast(history, 24, n_samples=200, seed=0)
    j = fc.columns.index("ghi")
    assert np.all(fc.quantiles[..., j] >= 0)
    assert np.all(fc.samples[..., j] >= 0)
    assert np.all(fc.mean[:, j] >= 0)
    night = (fc.index.hour >= 0) & (fc.index.hour <= 3)
    assert night.sum() == 4
    assert np.all(fc.quantiles[:, night, j] == 0)
    assert np.all(fc.samples[:, night, j] == 0)
    noon = fc.index.hour == 12
    assert fc.mean[noon, j].item() > 50  # a clear bound: it is not all zero


def test_bad_inputs_raise_clear_errors(greensboro, train, xgb):
    history = greensboro.loc[:"2021-10-20"]
    with pytest.raises(ValueError, match="max_horizon"):
        xgb.forecast(history, 25)
    with pytest.raises(ValueError, match="horizon"):
        xgb.forecast(history, 0)
    with pytest.raises(ValueError, match="history has 5 rows"):
        xgb.forecast(history.iloc[-5:], 6)
    with pytest.raises(ValueError, match="lacks the fitted columns"):
        xgb.forecast(history[["temp_air"]], 6)
    with pytest.raises(ValueError, match="training step"):
        xgb.forecast(history.iloc[::2], 6)
    with pytest.raises(NotFittedError):
        XGBoostForecaster().forecast(history, 6)
    with pytest.raises(ValueError, match="columns"):
        PersistenceForecaster().fit(train, ["nope"])
    with pytest.raises(ValueError, match="circular"):
        PersistenceForecaster().fit(train, ["wind_direction"])
    with pytest.raises(ValueError, match="mode"):
        PersistenceForecaster(mode="yesterday").fit(train, ["temp_air"])
    with pytest.raises(ValueError, match="calendar names"):
        XGBoostForecaster(calendar=("hour", "moon")).fit(train, ["temp_air"])
    with pytest.raises(ValueError, match="too little training data"):
        XGBoostForecaster(max_horizon=24).fit(train.iloc[:60], ["temp_air"])
    with pytest.raises(ValueError, match="cover"):
        forecast_skill(xgb, greensboro, greensboro.index[-3:], 24, baselines={})
    with pytest.raises(TypeError, match="DataFrame"):
        xgb.forecast(history.to_numpy(), 6)


def test_same_seed_same_numbers_other_seed_differs():
    w = synthetic(60)
    kw = {"max_horizon": 12, "n_estimators": 20, "n_origins": 300}
    a = XGBoostForecaster(seed=3, **kw).fit(w).forecast(w, 12, n_samples=5, seed=7)
    b = XGBoostForecaster(seed=3, **kw).fit(w).forecast(w, 12, n_samples=5, seed=7)
    c = XGBoostForecaster(seed=4, **kw).fit(w).forecast(w, 12, n_samples=5, seed=8)
    np.testing.assert_array_equal(a.mean, b.mean)
    np.testing.assert_array_equal(a.samples, b.samples)
    assert not np.array_equal(a.mean, c.mean)
    assert not np.array_equal(a.samples, c.samples)


def test_sequential_update_refits_on_new_observations():
    w = synthetic(60)
    kw = {"max_horizon": 12, "n_estimators": 20, "n_origins": 300, "seed": 0}
    seq = XGBoostForecaster(sequential=True, **kw).fit(w.iloc[: 24 * 40])
    fc = seq.forecast(w.iloc[: 24 * 45], 12)
    assert seq.trained_until_ == w.index[24 * 45 - 1]
    ref = XGBoostForecaster(**kw).fit(w.iloc[: 24 * 45]).forecast(w.iloc[: 24 * 45], 12)
    np.testing.assert_allclose(fc.mean, ref.mean)
    static = XGBoostForecaster(**kw).fit(w.iloc[: 24 * 40])
    static.forecast(w.iloc[: 24 * 45], 12)
    assert static.trained_until_ == w.index[24 * 40 - 1]
    with pytest.raises(ValueError, match="without a gap"):
        static.update(w.iloc[24 * 41 :])


def test_quantiles_interpolate_gaussian_exactly_and_samples_follow_copula():
    levels = np.array([0.05, 0.25, 0.5, 0.75, 0.95])
    mu, sd = np.array([[1.0, -2.0]] * 30), np.array([[2.0, 0.5]] * 30)
    q = mu[None] + sd[None] * special.ndtri(levels)[:, None, None]
    index = pd.date_range("2021-01-01", periods=30, freq="1h")
    fc = WeatherForecast(index, ("a", "b"), mu, levels, q, np.array([0.8, 0.0]))
    np.testing.assert_allclose(fc.quantile(0.3), mu + sd * special.ndtri(0.3))
    np.testing.assert_allclose(fc.quantile(0.01), mu + sd * special.ndtri(0.01))
    lo, hi = fc.interval(0.9)
    np.testing.assert_allclose(lo, q[0])
    np.testing.assert_allclose(hi, q[-1])
    n = 4000
    s = fc.sample(n, seed=seeded(0))
    assert s.shape == (n, 30, 2)
    z = (s - mu) / sd
    se = 1 / np.sqrt(n)
    n_checks = z[0].size + 3  # every mean, two correlations and the KS test
    assert np.all(np.abs(z.mean(axis=0)) < z_crit(n_checks) * se)
    # Lag-one correlation along lead matches the copula's rho (SE about (1-r²)/√n).
    r_a = np.corrcoef(z[:, :-1, 0].ravel(), z[:, 1:, 0].ravel())[0, 1]
    r_b = np.corrcoef(z[:, :-1, 1].ravel(), z[:, 1:, 1].ravel())[0, 1]
    assert abs(r_a - 0.8) < 0.02
    assert abs(r_b) < 0.02
    ks = stats.kstest(z[:, 10, 0], "norm")
    assert ks.pvalue > p_crit(n_checks)
    with pytest.raises(ValueError, match="level"):
        fc.interval(1.5)
    with pytest.raises(ValueError, match="quantiles must be"):
        WeatherForecast(index, ("a", "b"), mu, levels, q[:, :5], np.zeros(2))


def test_perfect_forecast_returns_truth(greensboro):
    oracle = PerfectForecast(greensboro[["temp_air", "ghi"]])
    history = greensboro.loc[:"2021-06-01 06:00"]
    fc = oracle.forecast(history, 8, n_samples=3, seed=0)
    truth = greensboro.loc["2021-06-01 07:00":"2021-06-01 14:00", ["temp_air", "ghi"]]
    np.testing.assert_array_equal(fc.mean, truth.to_numpy())
    np.testing.assert_array_equal(fc.samples[2], truth.to_numpy())
    lo, hi = fc.interval(0.9)
    np.testing.assert_array_equal(lo, hi)
    with pytest.raises(ValueError, match="does not cover"):
        oracle.forecast(greensboro, 3)


def test_persistence_known_answers(train):
    w = train.loc[:"2021-03-31", ["temp_air"]]
    daily = PersistenceForecaster("daily", max_horizon=30).fit(w)
    last = PersistenceForecaster("last", max_horizon=30).fit(w)
    history = w.loc[:"2021-03-10 05:00"]
    fd, fl = daily.forecast(history, 30), last.forecast(history, 30)
    y = history["temp_air"].to_numpy()
    expected = np.concatenate([y[-24:], y[-24:-18]])
    np.testing.assert_array_equal(fd.mean[:, 0], expected)
    np.testing.assert_array_equal(fl.mean[:, 0], np.full(30, y[-1]))
    width = np.diff(np.stack(fl.interval(0.9)), axis=0)[0, :, 0]
    assert width[23] > width[0]  # last-value errors grow with lead


def test_climatology_of_repeated_days_is_that_day():
    index = pd.date_range("2021-01-01", periods=24 * 40, freq="1h")
    day = 5 + np.sin(np.arange(24) / 3.0)
    w = pd.DataFrame({"temp_air": np.tile(day, 40)}, index=index)
    fc = ClimatologyForecaster().fit(w).forecast(w, 24)
    np.testing.assert_allclose(fc.mean[:, 0], day, atol=1e-9)
    np.testing.assert_allclose(fc.quantiles[0, :, 0], day, atol=1e-9)
    np.testing.assert_allclose(fc.quantiles[-1, :, 0], day, atol=1e-9)
