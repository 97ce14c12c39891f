"""The controller's view of the future weather: exogenous sources.

A source is a callable ``(origin, times, rng) -> (len(times), E)`` or
``(S, len(times), E)``: the model's exogenous inputs at ``times``, from weather
observed up to ``origin`` only. :class:`ForecasterSource` wraps any fitted
forecaster of :mod:`bayes_ccr.forecast`, the perfect forecast (the truth, to
separate model error from forecast error) included.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import pandas as pd

from bayes_ccr.weather_columns import weather_names

__all__ = [
    "ExogenousSource",
    "ForecasterSource",
    "make_forecast_source",
    "with_previous_year",
]

ExogenousSource = Callable[
    [pd.Timestamp, pd.DatetimeIndex, np.random.Generator], np.ndarray
]


class ForecasterSource:
    """Exogenous inputs from a fitted weather forecaster (:mod:`bayes_ccr.forecast`).

    At each origin the forecaster sees the observed weather up to and including
    the origin, and nothing after it. With ``n_samples > 0`` the controller gets
    forecast sample paths (the planning rollout uses their mean, the posterior
    predictive one path per trajectory); otherwise the forecast mean.

    Parameters
    ----------
    forecaster : fitted forecaster with ``forecast(history, horizon, n_samples, seed)``
    observed : DataFrame of the weather as it is observed (truth up to each origin)
    columns : the weather columns of the model's exogenous inputs, in order
        (:func:`bayes_ccr.weather_columns.weather_names` of the model's inputs)
    n_samples : forecast sample paths per origin (0 = mean only)
    lookback : rows of observed weather handed to the forecaster
    """

    def __init__(
        self,
        forecaster: Any,
        observed: pd.DataFrame,
        columns: list[str] | tuple[str, ...],
        n_samples: int = 0,
        lookback: int = 2 * 96,
    ) -> None:
        self._cols = list(columns)
        fc_cols = list(getattr(forecaster, "columns_", self._cols))
        missing = [c for c in self._cols if c not in fc_cols]
        if missing:
            raise ValueError(f"the forecaster does not forecast {missing}")
        self.forecaster = forecaster
        self.observed = observed
        self.n_samples = n_samples
        self.lookback = lookback

    def __call__(
        self, origin: pd.Timestamp, times: pd.DatetimeIndex, rng: np.random.Generator
    ) -> np.ndarray:
        past = self.observed.loc[:origin].iloc[-self.lookback :]
        if past.index[-1] != origin:
            raise ValueError(f"no observed weather at the origin {origin}")
        step = past.index[1] - past.index[0]
        lead0 = round((times[0] - origin) / step)
        horizon = lead0 + len(times) - 1
        fc = self.forecaster.forecast(past, horizon, n_samples=self.n_samples, seed=rng)
        cols = [list(fc.columns).index(c) for c in self._cols]
        sl = slice(lead0 - 1, lead0 - 1 + len(times))
        if self.n_samples and fc.samples is not None:
            return np.asarray(fc.samples[:, sl][:, :, cols], dtype=float)
        return np.asarray(fc.mean[sl][:, cols], dtype=float)


def with_previous_year(weather: pd.DataFrame) -> pd.DataFrame:
    """The weather with the same TMY year prepended, one year earlier.

    A TMY file is one typical year, so the days before its 1 January are taken
    from the end of the same file (training data and forecaster history for a
    window in early January).
    """
    before = weather.copy()
    before.index = pd.DatetimeIndex(before.index) - pd.Timedelta(days=365)
    return pd.concat([before[before.index < weather.index[0]], weather])


def make_forecast_source(
    kind: str,
    weather: pd.DataFrame,
    start: pd.Timestamp,
    columns: tuple[str, ...],
    *,
    train_days: float = 90.0,
    n_samples: int = 30,
    seed: int = 0,
) -> ForecasterSource:
    """The CCR controller's view of the future weather.

    ``"xgboost"`` (default) fits the paper's §4 forecaster on the ``train_days``
    of weather before ``start`` only; ``"persistence"`` repeats the last day;
    ``"perfect"`` hands it the truth (to separate model error from forecast
    error; one path, whatever ``n_samples``). ``columns`` are the model's
    exogenous inputs (dataset names).
    """
    from bayes_ccr.forecast import (
        PerfectForecast,
        PersistenceForecaster,
        XGBoostForecaster,
    )

    ext = with_previous_year(weather)
    cols = weather_names(columns)
    if kind == "perfect":
        truth = PerfectForecast(weather).fit(columns=cols)
        return ForecasterSource(truth, ext, cols, n_samples=0)
    train = ext.loc[start - pd.Timedelta(days=train_days) : start - pd.Timedelta("1ns")]
    if kind == "xgboost":
        fc: Any = XGBoostForecaster(seed=seed)
    elif kind == "persistence":
        fc = PersistenceForecaster(mode="daily")
    else:
        raise ValueError(
            f"forecast must be xgboost, persistence or perfect, got {kind!r}"
        )
    fc.fit(train[cols], columns=cols)
    return ForecasterSource(fc, ext, cols, n_samples=n_samples)
