"""Tests of the LSTM forecaster: skill on held-out TMY days, seeds, bounds, errors."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from bayes_ccr.forecast import LSTMForecaster


@pytest.fixture(scope="module")
def lstm(train) -> LSTMForecaster:
    return LSTMForecaster(max_horizon=24, n_epochs=10, seed=0).fit(
        train, ["temp_air", "ghi"]
    )


@pytest.mark.slow
def test_lstm_beats_persistence_at_6h_and_24h(lstm, beats_persistence):
    beats_persistence(lstm)


def test_lstm_irradiance_bounds_and_errors(greensboro, lstm):
    history = greensboro.loc[:"2021-10-20 12:00"]
    fc = lstm.forecast(history, 24, n_samples=100, seed=0)
    j = fc.columns.index("ghi")
    assert np.all(fc.samples[..., j] >= 0)
    assert np.all(fc.quantiles[..., j] >= 0)
    night = fc.index.hour <= 3
    assert np.all(fc.samples[:, night, j] == 0)
    lo, hi = fc.interval(0.9)
    assert np.all(hi[:, 0] - lo[:, 0] > 0)
    with pytest.raises(ValueError, match="max_horizon"):
        lstm.forecast(history, 25)
    with pytest.raises(ValueError, match="history has 3 rows"):
        lstm.forecast(history.iloc[-3:], 6)
    with pytest.raises(ValueError, match="lookback"):
        LSTMForecaster(lookback=1).fit(history, ["temp_air"])


def test_lstm_same_seed_same_numbers():
    index = pd.date_range("2021-01-01", periods=24 * 40, freq="1h")
    rng = np.random.default_rng(0)
    w = pd.DataFrame(
        {
            "temp_air": 10
            + 5 * np.sin(2 * np.pi * index.hour / 24)
            + rng.standard_normal(index.size).cumsum() * 0.1
        },
        index=index,
    )
    kw = {"max_horizon": 6, "n_epochs": 2, "hidden_size": 8}
    a = LSTMForecaster(seed=1, **kw).fit(w).forecast(w, 6)
    b = LSTMForecaster(seed=1, **kw).fit(w).forecast(w, 6)
    c = LSTMForecaster(seed=2, **kw).fit(w).forecast(w, 6)
    np.testing.assert_array_equal(a.mean, b.mean)
    assert not np.array_equal(a.mean, c.mean)
