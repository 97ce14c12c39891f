"""``bayes-ccr forecast``: a probabilistic weather forecast from an origin."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from bayes_ccr.commands.common import (
    Config,
    check_choice,
    check_count,
    check_hour,
    check_out_file,
    check_span,
    check_start,
    fail,
    limit_threads,
    staged_file,
)
from bayes_ccr.commands.options import Weather

__all__ = ["forecast"]

_KINDS = ("xgboost", "lstm", "persistence", "climatology")


def forecast(
    out: Annotated[Path, typer.Option("--out", help="CSV file for the forecast.")],
    weather: Weather = "greensboro",
    start: Annotated[
        str, typer.Option(help="Day of the origin, MM-DD (e.g. 01-15).")
    ] = "01-15",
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
    config: Config = None,
) -> None:
    """Fit a forecaster on the weather before the origin; write mean and quantiles.

    The CSV has one row per lead time and, per variable, the mean and the 5, 25,
    50, 75 and 95 % quantiles. Only weather up to the origin is used.
    """
    check_choice("--model", model, _KINDS)
    check_out_file(out, (".csv",))
    start = check_start(start)
    check_hour(hour)
    check_count("--horizon", horizon)
    check_span("--train-days", train_days)
    check_count("--seed", seed, 0)

    import pandas as pd

    from bayes_ccr.commands.planning import load_weather_or_fail
    from bayes_ccr.control.closed_loop import start_time, with_previous_year
    from bayes_ccr.forecast import (
        ClimatologyForecaster,
        LSTMForecaster,
        PersistenceForecaster,
        XGBoostForecaster,
    )

    wx = load_weather_or_fail(weather)
    cols = list(variables) if variables else ["temp_air", "ghi"]
    unknown = [c for c in cols if c not in wx.columns]
    if unknown:
        fail(
            f"--variable {', '.join(unknown)} not in the weather; it has "
            f"{', '.join(wx.columns)}"
        )
    step = wx.index[1] - wx.index[0]
    origin = (start_time(start, wx) + pd.Timedelta(hours=hour)).floor(step)
    ext = with_previous_year(wx)
    if origin - pd.Timedelta(days=train_days) < ext.index[0]:
        fail(
            f"--train-days {train_days:g} before {origin} reach past the weather "
            f"(from {ext.index[0]})"
        )
    limit_threads()
    try:
        past = ext.loc[origin - pd.Timedelta(days=train_days) : origin, cols]
        fc_obj = {
            "xgboost": lambda: XGBoostForecaster(max_horizon=horizon, seed=seed),
            "lstm": lambda: LSTMForecaster(max_horizon=horizon, seed=seed),
            "persistence": lambda: PersistenceForecaster(max_horizon=horizon),
            "climatology": lambda: ClimatologyForecaster(),
        }[model]()
        fc_obj.fit(past.iloc[:-1], columns=cols)
        fc = fc_obj.forecast(past, horizon)
    except (ValueError, KeyError, OSError) as exc:
        fail(str(exc))
    frame = {}
    for j, c in enumerate(fc.columns):
        frame[f"{c} mean"] = fc.mean[:, j]
        for q in (0.05, 0.25, 0.5, 0.75, 0.95):
            frame[f"{c} q{int(q * 100):02d}"] = fc.quantile(q)[:, j]
    with staged_file(out) as tmp:
        pd.DataFrame(frame, index=fc.index).to_csv(tmp)
    typer.echo(f"wrote a {horizon}-step {model} forecast from {origin} to {out}")
