"""One planning step at a chosen origin on the default house (`bayes-ccr control`)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from bayes_ccr.control.planning import Plan, plan

__all__ = ["plan_at"]


def plan_at(
    *,
    weather: str,
    start: str,
    hour: float,
    model_path: Path | None,
    horizon: int,
    method: str,
    settings: dict[str, Any],
    blocking: int | None,
    forecast: str,
    seed: int,
    train_days: float = 28.0,
) -> Plan:
    """Fit (or load) a model, take the measured past from the emulator, and plan."""
    import typer

    from bayes_ccr.control.closed_loop import (
        check_model_columns,
        default_spec,
        fit_default_model,
        make_forecast_source,
        start_time,
        with_previous_year,
    )
    from bayes_ccr.control.model import DynamicModel
    from bayes_ccr.control.mpc import MPCSettings, problem_at
    from bayes_ccr.data.weather import load_weather
    from bayes_ccr.plant import HeatPump, Scenario
    from bayes_ccr.plant.generator import generate_dataset

    if not 0 <= hour < 24:
        raise ValueError(f"--hour must lie in [0, 24), got {hour}")
    wx = load_weather(weather)
    step = wx.index[1] - wx.index[0]
    origin = start_time(start, wx) + pd.Timedelta(hours=hour)
    origin = origin.floor(step)
    if origin + step * (horizon + 1) > wx.index[-1]:
        raise ValueError(
            f"the {horizon}-step horizon from {origin} runs past the weather"
        )
    hp = HeatPump.gshp()
    if model_path is None:
        typer.echo(
            f"no --model: fitting a gp CCR model on {train_days:g} days of emulator "
            f"data before {origin}",
            err=True,
        )
        # The data run includes the origin row: its measurement is the newest one.
        model, _ = fit_default_model(wx, origin, train_days, heat_pump=hp, seed=seed)
    else:
        model = DynamicModel.load(model_path)
        check_model_columns(model, default_spec())
    spec = model.spec
    past = generate_dataset(
        with_previous_year(wx),
        days=2,
        start=origin - pd.Timedelta(days=2) + step,
        heat_pump=hp,
        seed=seed + 7,
    ).set_index("time")
    assert past.index[-1] == origin
    y_past = past[spec.target].to_numpy()[-spec.y_lags :]
    u_col = past[list(spec.controls)].to_numpy()
    u_past = u_col[len(u_col) - 1 - spec.u_lags : len(u_col) - 1]
    source = make_forecast_source(forecast, wx, origin, spec.exogenous, seed=seed)
    settings_obj = MPCSettings(horizon=horizon, blocking=blocking, method=method)
    rng = np.random.default_rng(seed)
    problem = problem_at(
        model,
        source,
        Scenario(),
        origin=origin,
        step=step,
        y_past=y_past,
        u_past=u_past,
        bounds=(0.0, hp.p_max),
        settings=settings_obj,
        rng=rng,
    )
    return plan(problem, method, seed=rng, **settings)
