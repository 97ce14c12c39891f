"""``bayes-ccr forecast``: a probabilistic weather forecast from an origin."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from bayes_ccr.commands.common import ConfigOption, fail, limit_threads

__all__ = ["forecast"]

_KINDS = ("xgboost", "lstm", "persistence", "climatology")


def forecast(
    out: Annotated[Path, typer.Option("--out", help="CSV file for the forecast.")],
    weather: Annotated[
        str, typer.Option(help="greensboro, sandpoint or a weather CSV.")
    ] = "greensboro",
    start: Annotated[str, typer.Option(help="Day of the origin, MM-DD.")] = "01-15",
    hour: Annotated[float, typer.Option(help="Hour of day of the origin.")] = 0.0,
    horizon: Annotated[
        int, typer.Option(help="Steps ahead (96 = 24 h at 15 min).")
    ] = 96,
    model: Annotated[str, typer.Option(help=" | ".join(_KINDS))] = "xgboost",
    variables: Annotated[
        list[str] | None, typer.Option("--variable", help="Weather column (repeat).")
    ] = None,
    train_days: Annotated[
        float, typer.Option(help="Days before the origin to fit on.")
    ] = 90.0,
    seed: Annotated[int, typer.Option(help="Seed.")] = 0,
    config: Annotated[Path | None, ConfigOption()] = None,
) -> None:
    """Fit a forecaster on the weather before the origin; write mean and quantiles.

    The CSV has one row per lead time and, per variable, the mean and the 5, 25,
    50, 75 and 95 % quantiles. Only weather up to the origin is used.
    """
    import pandas as pd

    from bayes_ccr.control.closed_loop import start_time, with_previous_year
    from bayes_ccr.data.weather import load_weather
    from bayes_ccr.forecast import (
        ClimatologyForecaster,
        LSTMForecaster,
        PersistenceForecaster,
        XGBoostForecaster,
    )

    limit_threads()
    if model not in _KINDS:
        fail(f"--model must be one of {', '.join(_KINDS)}, got {model!r}")
    try:
        wx = load_weather(weather)
        origin = (start_time(start, wx) + pd.Timedelta(hours=hour)).floor(
            wx.index[1] - wx.index[0]
        )
        ext = with_previous_year(wx)
        cols = list(variables) if variables else ["temp_air", "ghi"]
        past = ext.loc[origin - pd.Timedelta(days=train_days) : origin, cols]
        fc_obj = {
            "xgboost": lambda: XGBoostForecaster(
                max_horizon=max(horizon, 1), seed=seed
            ),
            "lstm": lambda: LSTMForecaster(max_horizon=max(horizon, 1), seed=seed),
            "persistence": lambda: PersistenceForecaster(max_horizon=max(horizon, 1)),
            "climatology": lambda: ClimatologyForecaster(),
        }[model]()
        fc_obj.fit(past.iloc[:-1], columns=cols)
        fc = fc_obj.forecast(past, horizon)
    except (ValueError, KeyError, OSError) as exc:
        fail(str(exc))
        return
    frame = {}
    for j, c in enumerate(fc.columns):
        frame[f"{c} mean"] = fc.mean[:, j]
        for q in (0.05, 0.25, 0.5, 0.75, 0.95):
            frame[f"{c} q{int(q * 100):02d}"] = fc.quantile(q)[:, j]
    out.parent.mkdir(parents=True, exist_ok=True)
    pd.DataFrame(frame, index=fc.index).to_csv(out)
    typer.echo(f"wrote a {horizon}-step {model} forecast from {origin} to {out}")
