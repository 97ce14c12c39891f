"""One planning step at a chosen origin on the default house (`bayes-ccr control`),
and the checks that `control`, `closed-loop` and `fleet` share before any work.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from bayes_ccr.commands.common import (
    check_choice,
    check_count,
    check_out_dir,
    check_span,
    check_start,
    fail,
)
from bayes_ccr.commands.fit import EXPERTS

if TYPE_CHECKING:
    from bayes_ccr.control.model import DynamicModel
    from bayes_ccr.control.planning import Plan

__all__ = [
    "FORECASTS",
    "check_gradients",
    "check_loop_options",
    "check_model_step",
    "check_run_options",
    "load_plant_model",
    "load_weather_or_fail",
    "method_settings",
    "plan_at",
    "warmup_steps",
]

FORECASTS = ("xgboost", "persistence", "perfect")


def check_loop_options(
    *,
    horizon: int,
    blocking: int | None,
    members: int,
    draws: int | None,
    chains: int | None,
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
    check_choice("--forecast", forecast, FORECASTS)


def check_run_options(
    *,
    out: Path,
    start: str,
    days: float,
    train_days: float,
    expert: str,
    **loop: Any,
) -> str:
    """The options of a closed-loop run (``closed-loop``, ``fleet``), in order.

    ``loop``: the keywords of :func:`check_loop_options`. Returns ``start``
    normalised to ``MM-DD``.
    """
    check_out_dir(out)
    start = check_start(start)
    check_span("--days", days)
    check_span("--train-days", train_days)
    check_loop_options(**loop)
    check_choice("--expert", expert, EXPERTS)
    return start


def method_settings(
    method: str,
    *,
    members: int,
    draws: int | None,
    chains: int | None,
    max_iter: int | None = None,
    per_step: bool = False,
) -> dict[str, Any]:
    """Keywords of an inverse method from the loop commands' options.

    ``per_step``: the settings of one receding-horizon step
    (:data:`~bayes_ccr.control.methods.LOOP_SETTINGS`, what ``closed-loop`` and
    ``fleet`` use); otherwise those of one plan (``control``: the samplers get
    :data:`~bayes_ccr.control.methods.SAMPLER_DEFAULTS`). ``draws`` /
    ``chains`` None keep those defaults.
    """
    from bayes_ccr.control.methods import LOOP_SETTINGS, SAMPLER_DEFAULTS

    base = LOOP_SETTINGS if per_step else SAMPLER_DEFAULTS
    out: dict[str, Any] = dict(base.get(method, {}))
    if method in ("lm_ies", "esmda"):
        out["n_members"] = members
    if method == "lm_ies" and max_iter is not None:
        out["max_iter"] = max_iter
    if method in SAMPLER_DEFAULTS:
        if draws is not None:
            # Draws the user asked for are what they get: no stop rule.
            out.pop("stop_rhat", None)
            out.update(n_draws=draws, n_warmup=draws)
        if chains is not None:
            out["n_chains"] = chains
    return out


def check_gradients(method: str, fitted: DynamicModel | None, where: Any) -> None:
    """Fail early when ``method`` needs gradients the saved model cannot give."""
    from bayes_ccr.control.planning import GRADIENT_METHODS, TORCH_METHODS

    if fitted is None or method not in GRADIENT_METHODS:
        return
    if fitted.supports_torch:
        return
    has_lean = True
    try:
        fitted.lean()
    except (NotImplementedError, AttributeError):
        has_lean = False
    if method in TORCH_METHODS or not has_lean:
        fail(
            f"{method} needs gradients; the model {where} has none (use lm_ies, "
            "esmda or random_walk)"
        )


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
    risk: Any = None,
    decision: str = "median",
    weights: Any = None,
    prices: str | None = None,
) -> Plan:
    """Fit (or take) a model, take the measured past from the emulator, and plan.

    ``weather`` and ``origin`` come checked from the command (the horizon fits).
    ``risk``, ``decision``, ``weights`` and ``prices`` come from
    :func:`~bayes_ccr.commands.risk_options.check_risk_options`.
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
    n_paths = 30 if risk is None else max(30, risk.n_scenarios)
    source = make_forecast_source(
        forecast, wx, origin, spec.exogenous, seed=seed, n_samples=n_paths
    )
    extra = {} if weights is None else {"weights": weights}
    settings_obj = MPCSettings(
        horizon=horizon,
        blocking=blocking,
        method=method,
        risk=risk,
        summary=decision,
        **extra,
    )
    scenario = Scenario()
    if prices is not None:
        from bayes_ccr.plant.prices import load_prices

        scenario = Scenario(prices=load_prices(prices, control_step=step))
    rng = np.random.default_rng(seed)
    problem = problem_at(
        model,
        source,
        scenario,
        origin=origin,
        step=step,
        y_past=y_past,
        u_past=u_past,
        bounds=(0.0, hp.p_max),
        settings=settings_obj,
        rng=rng,
    )
    return plan(problem, method, seed=rng, **settings)
