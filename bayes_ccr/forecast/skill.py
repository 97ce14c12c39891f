"""Forecast skill per lead time against persistence and climatology.

:func:`forecast_skill` issues forecasts from each origin with the history up
to it, and scores them on the following ``horizon`` rows of ``weather``:
RMSE of the mean, CRPS and the coverage of the central 90 % interval, per lead
time and variable. CRPS uses the forecast's quantiles at the 50 levels
(k + ½)/50 as an equally weighted ensemble (:func:`bayes_ccr.metrics.crps_sample`),
so it needs no random draws. The baselines (daily and last-value persistence,
climatology) are fitted on the forecaster's own training data, so every row of
the table rests on the same information. Score only origins whose future the
forecaster did not train on (a blocked split); the function cannot check that.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pandas as pd

from bayes_ccr.forecast.base import Forecaster
from bayes_ccr.forecast.baselines import PersistenceForecaster
from bayes_ccr.forecast.climatology import ClimatologyForecaster
from bayes_ccr.metrics import crps_sample

__all__ = ["default_baselines", "forecast_skill"]

_CRPS_LEVELS = (np.arange(50) + 0.5) / 50


def default_baselines(forecaster: Forecaster, horizon: int) -> dict[str, Forecaster]:
    """Daily and last-value persistence and climatology, fitted on the
    forecaster's own training data."""
    train = forecaster.train_.dropna()
    cols = list(forecaster.columns_)
    return {
        "persistence_daily": PersistenceForecaster("daily", max_horizon=horizon).fit(
            train, cols
        ),
        "persistence_last": PersistenceForecaster("last", max_horizon=horizon).fit(
            train, cols
        ),
        "climatology": ClimatologyForecaster().fit(train, cols),
    }


def forecast_skill(
    forecaster: Forecaster,
    weather: pd.DataFrame,
    origins: Sequence[pd.Timestamp] | pd.DatetimeIndex,
    horizon: int,
    variables: Sequence[str] | None = None,
    *,
    leads: Sequence[int] | None = None,
    baselines: dict[str, Forecaster] | None = None,
    level: float = 0.9,
    name: str | None = None,
) -> pd.DataFrame:
    """Score a fitted forecaster and its baselines per lead time.

    Parameters
    ----------
    forecaster : Forecaster
        Fitted forecaster.
    weather : DataFrame
        Observed weather holding the history before and the truth after every origin.
    origins : sequence of Timestamp
        Forecast origins (rows of ``weather``; the history ends there).
    horizon : int
        Forecast length in steps.
    variables : sequence of str, optional
        Variables to score (default: all fitted columns).
    leads : sequence of int, optional
        Lead times (steps, 1..horizon) to report (default: all).
    baselines : dict of name -> Forecaster, optional
        Fitted baselines; default :func:`default_baselines`. Pass ``{}`` for none.
    level : float
        Central interval level for the coverage column.
    name : str, optional
        Row label of the forecaster (default: its class name).

    Returns
    -------
    DataFrame with columns ``forecaster, variable, lead, lead_hours, rmse, crps,
    coverage, n_origins``.
    """
    if isinstance(horizon, bool) or int(horizon) != horizon or horizon < 1:
        raise ValueError(f"horizon must be a positive integer, got {horizon}")
    cols = list(forecaster.columns_) if variables is None else list(variables)
    bad = [c for c in cols if c not in forecaster.columns_]
    if bad:
        raise ValueError(f"variables {bad} were not fitted by the forecaster")
    lead_list = (
        list(range(1, horizon + 1)) if leads is None else [int(x) for x in leads]
    )
    if not lead_list or min(lead_list) < 1 or max(lead_list) > horizon:
        raise ValueError(f"leads must lie in 1..{horizon}, got {leads}")
    pos = weather.index.get_indexer(pd.DatetimeIndex(list(origins)))
    if len(pos) == 0 or np.any(pos < 0):
        raise ValueError("every origin must be a timestamp of weather")
    if np.any(pos + horizon >= len(weather)):
        raise ValueError(f"weather does not cover horizon={horizon} after every origin")
    models = {name or type(forecaster).__name__: forecaster}
    models.update(
        default_baselines(forecaster, horizon) if baselines is None else baselines
    )
    li = np.asarray(lead_list) - 1
    truth = np.stack(
        [weather[cols].to_numpy(float)[p + 1 + li] for p in pos]
    )  # (n_origins, n_leads, n_vars)
    rows = []
    for label, model in models.items():
        mean, lo, hi, qs = [], [], [], []
        for p in pos:
            fc = model.forecast(weather.iloc[: p + 1], horizon)
            j = [fc.columns.index(c) for c in cols]
            mean.append(fc.mean[li][:, j])
            a, b = fc.interval(level)
            lo.append(a[li][:, j])
            hi.append(b[li][:, j])
            qs.append(fc.quantile(_CRPS_LEVELS)[:, li][:, :, j])
        mean_a, lo_a, hi_a = np.stack(mean), np.stack(lo), np.stack(hi)
        q_a = np.stack(qs, axis=1)  # (n_levels, n_origins, n_leads, n_vars)
        for k, lead in enumerate(lead_list):
            for v, c in enumerate(cols):
                y = truth[:, k, v]
                rows.append(
                    {
                        "forecaster": label,
                        "variable": c,
                        "lead": lead,
                        "lead_hours": lead * forecaster.step_ / pd.Timedelta("1h"),
                        "rmse": float(np.sqrt(np.mean((mean_a[:, k, v] - y) ** 2))),
                        "crps": float(np.mean(crps_sample(y, q_a[:, :, k, v]))),
                        "coverage": float(
                            np.mean((y >= lo_a[:, k, v]) & (y <= hi_a[:, k, v]))
                        ),
                        "n_origins": len(pos),
                    }
                )
    return pd.DataFrame(rows)
