"""One planning step at a chosen origin on the default house (`bayes-ccr control`),
and the checks that `control`, `closed-loop` and `fleet` share before any work.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from bayes_ccr.commands.common import check_count, fail

if TYPE_CHECKING:
    from bayes_ccr.control.model import DynamicModel
    from bayes_ccr.control.planning import Plan

__all__ = [
    "FORECASTS",
    "check_loop_options",
    "check_model_step",
    "load_plant_model",
    "load_weather_or_fail",
    "plan_at",
    "warmup_steps",
]

FORECASTS = ("xgboost", "persistence", "perfect")


def check_loop_options(
    *,
    horizon: int,
    blocking: int | None,
    members: int,
    draws: int,
    chains: int,
    forecast: str,
    max_iter: int | None = None,
    plans: bool = True,
) -> None:
    """The planning options every loop command has (fail on the first bad one).

    ``plans``: whether a CCR planner will use them (then --blocking must
    divide --horizon).
    """
    check_count("--horizon", horizon)
    check_count("--blocking", blocking)
    if plans and blocking is not None and horizon % blocking:
        fail(f"--blocking {blocking} does not divide the --horizon {horizon}")
    check_count("--members", members, 2)
    check_count("--max-iter", max_iter)
    check_count("--draws", draws)
    check_count("--chains", chains)
    if forecast not in FORECASTS:
        fail(f"--forecast must be one of {', '.join(FORECASTS)}, got {forecast!r}")


def load_plant_model(path: Path) -> DynamicModel:
    """A saved model for the plant emulator's columns, or fail saying why not."""
    from bayes_ccr.ccr.io import ModelFormatError
    from bayes_ccr.control.closed_loop import check_model_columns, default_spec
    from bayes_ccr.control.model import DynamicModel

    try:
        model = DynamicModel.load(path)
        check_model_columns(model, default_spec())
    except (ModelFormatError, ValueError, FileNotFoundError, OSError) as exc:
        fail(f"--model {path}: {exc}")
    return model


def check_model_step(model: DynamicModel | None, step: pd.Timedelta, what: str) -> None:
    """A model fitted on rows of one step cannot run on another (unknown: no check)."""
    from bayes_ccr.data.timeindex import format_timedelta

    known = getattr(model, "step_", None)
    if known is not None and pd.Timedelta(known) != step:
        fail(
            f"the model was fitted on {format_timedelta(known)} steps but {what} "
            f"has {format_timedelta(step)} steps; fit a model on data of that step"
        )


def load_weather_or_fail(weather: str) -> pd.DataFrame:
    """The weather on the default 15-minute grid, or fail with the loader's reason."""
    from bayes_ccr.data import DataError
    from bayes_ccr.data.weather import load_weather

    try:
        return load_weather(weather)
    except (DataError, OSError) as exc:
        fail(str(exc))


def warmup_steps(model: DynamicModel | None) -> int:
    """Steps CCR-MPC hands to its fallback before it has the lags to plan."""
    from bayes_ccr.control.closed_loop import default_spec

    spec = default_spec() if model is None else model.spec
    return max(max(spec.y_lags, 1) - 1, spec.u_lags)


def plan_at(
    *,
    weather: pd.DataFrame,
    origin: pd.Timestamp,
    model: DynamicModel | None,
    horizon: int,
    method: str,
    settings: dict[str, Any],
    blocking: int | None,
    forecast: str,
    seed: int,
    train_days: float = 28.0,
) -> Plan:
    """Fit (or take) a model, take the measured past from the emulator, and plan.

    ``weather`` and ``origin`` come checked from the command (the horizon fits).
    """
    import typer

    from bayes_ccr.control.closed_loop import (
        fit_default_model,
        make_forecast_source,
        with_previous_year,
    )
    from bayes_ccr.control.mpc import MPCSettings, problem_at
    from bayes_ccr.control.planning import plan
    from bayes_ccr.plant import HeatPump, Scenario
    from bayes_ccr.plant.generator import generate_dataset

    wx = weather
    step = wx.index[1] - wx.index[0]
    hp = HeatPump.gshp()
    if model is None:
        typer.echo(
            f"no --model: fitting a gp CCR model on {train_days:g} days of emulator "
            f"data before {origin}",
            err=True,
        )
        # The data run includes the origin row: its measurement is the newest one.
        model, _ = fit_default_model(wx, origin, train_days, heat_pump=hp, seed=seed)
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
