"""Probabilistic weather forecasters (XGBoost, paper §4; LSTM, §3.2) and baselines.

``fit(weather, columns) -> self``; ``forecast(history, horizon, n_samples, seed)
-> WeatherForecast`` (mean, quantiles, intervals, copula sample paths);
``update(new_observations)`` for sequential re-learning; ``forecast_skill``
scores a forecaster against persistence and climatology per lead time.
"""

from bayes_ccr.forecast.base import (
    BOUNDS,
    QUANTILE_LEVELS,
    Forecaster,
    NotFittedError,
    WeatherForecast,
)
from bayes_ccr.forecast.baselines import PerfectForecast, PersistenceForecaster
from bayes_ccr.forecast.climatology import ClimatologyForecaster, KernelClimatology
from bayes_ccr.forecast.lstm import LSTMForecaster
from bayes_ccr.forecast.skill import default_baselines, forecast_skill
from bayes_ccr.forecast.xgb import XGBoostForecaster

__all__ = [
    "BOUNDS",
    "QUANTILE_LEVELS",
    "ClimatologyForecaster",
    "Forecaster",
    "KernelClimatology",
    "LSTMForecaster",
    "NotFittedError",
    "PerfectForecast",
    "PersistenceForecaster",
    "WeatherForecast",
    "XGBoostForecaster",
    "default_baselines",
    "forecast_skill",
]
