"""Baselines with the forecaster interface: the oracle and persistence.

:class:`PerfectForecast` returns the true future (CCR-MPC's ``"perfect"``
forecast, to separate model error from forecast error).
:class:`PersistenceForecaster` repeats the past: ``mode="daily"``
repeats the last observed day (the value at the same slot of the day, 24 h
before the target for leads up to a day), ``mode="last"`` holds the last
observed value. Daily persistence is the strong baseline for irradiance and
for air temperature's diurnal cycle; last-value persistence is the one to beat
at the shortest leads. Its spread is the empirical quantiles of its own
standardised errors on the training data, per lead time.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from bayes_ccr.forecast.base import QUANTILE_LEVELS, Forecaster, NotFittedError
from bayes_ccr.forecast.climatology import KernelClimatology
from bayes_ccr.forecast.residuals import (
    copula_correlation,
    daily_source,
    lead_quantiles,
)

__all__ = ["PerfectForecast", "PersistenceForecaster"]


class PerfectForecast(Forecaster):
    """Oracle: forecasts the true weather taken from ``truth``.

    ``fit`` is optional (it only fixes the columns); quantiles collapse onto
    the truth, so every interval has zero width. The closed loop's
    ``forecast="perfect"`` hands it to CCR-MPC through
    :class:`~bayes_ccr.control.sources.ForecasterSource`.

    Parameters
    ----------
    truth : DataFrame
        Weather covering every forecast the oracle will be asked for.
    """

    def __init__(self, truth: pd.DataFrame):
        self.truth = truth

    def fit(
        self, weather: pd.DataFrame | None = None, columns: list[str] | None = None
    ):
        """Fix the columns (default: those of ``truth``); returns self."""
        return super().fit(self.truth if weather is None else weather, columns)

    def _fit(self) -> None:
        missing = [c for c in self.columns_ if c not in self.truth.columns]
        if missing:
            raise ValueError(f"truth lacks the columns {missing}")

    def forecast(self, history, horizon, n_samples=0, seed=None):
        if not hasattr(self, "train_"):
            self.fit()
        return super().forecast(history, horizon, n_samples, seed)

    def _predict(self, history, horizon, index):
        future = self.truth.reindex(index)[list(self.columns_)]
        if future.isna().to_numpy().any():
            raise ValueError(
                f"truth does not cover the forecast {index[0]} .. {index[-1]}"
            )
        y = future.to_numpy(float)
        levels = np.asarray(QUANTILE_LEVELS)
        return (
            y,
            levels,
            np.broadcast_to(y, (levels.size, *y.shape)).copy(),
            np.zeros(y.shape[1]),
        )


class PersistenceForecaster(Forecaster):
    """Persistence of the last observed day (``"daily"``) or value (``"last"``).

    Parameters
    ----------
    mode : {"daily", "last"}
    max_horizon : int
        Longest horizon (steps) the error quantiles are estimated for.
    bandwidth_days, levels :
        As in :class:`~bayes_ccr.forecast.base.Forecaster`.
    """

    def __init__(
        self,
        mode: str = "daily",
        max_horizon: int = 96,
        bandwidth_days: float = 10.0,
        levels=QUANTILE_LEVELS,
    ):
        self.mode = mode
        self.max_horizon = max_horizon
        self.bandwidth_days = bandwidth_days
        self.levels = levels

    def _fit(self) -> None:
        if self.mode not in ("daily", "last"):
            raise ValueError(f"mode must be 'daily' or 'last', got {self.mode!r}")
        self._max_h()  # validates
        self.steps_per_day_ = int(pd.Timedelta("1D") / self.step_)
        self.min_history = self.steps_per_day_ if self.mode == "daily" else 1
        clim = KernelClimatology(self.train_, self.step_, self.bandwidth_days)
        y = self.train_.to_numpy(float)
        h = self._max_h()
        leads = np.arange(1, h + 1)
        origins = np.arange(self.min_history - 1, len(y) - h)
        if origins.size < 2:
            raise ValueError(
                f"training data too short for max_horizon={h} (needs more than "
                f"{self.min_history + h} rows)"
            )
        target = origins[:, None] + leads
        pred = y[origins[:, None] + self._offsets(leads)]
        spread = clim.spread_at(pd.DatetimeIndex(self.train_.index))[target]
        err = (y[target] - pred) / spread
        self.climatology_ = clim
        self.error_quantiles_ = lead_quantiles(err, np.asarray(self.levels, float))
        self.rho_ = copula_correlation(err)

    def _offsets(self, leads: np.ndarray) -> np.ndarray:
        if self.mode == "last":
            return np.zeros_like(leads)
        return daily_source(leads, self.steps_per_day_)

    def _predict(self, history, horizon, index):
        if not hasattr(self, "error_quantiles_"):
            raise NotFittedError("PersistenceForecaster is not fitted")
        y = history.to_numpy(float)
        leads = np.arange(1, horizon + 1)
        mean = y[len(y) - 1 + self._offsets(leads)]
        spread = self.climatology_.spread_at(index)
        quant = mean[None] + spread[None] * self.error_quantiles_[:, :horizon]
        return mean, np.asarray(self.levels, float), quant, self.rho_
