"""``bayes-ccr closed-loop`` and ``bayes-ccr control``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from bayes_ccr.commands.common import (
    ConfigOption,
    Progress,
    fail,
    limit_threads,
    write_json,
)

__all__ = ["closed_loop", "control"]

_CONTROLLER_HELP = "thermostat | pi | oracle | ccr-nm | ccr-ies | ccr-esmda | ccr-nuts"


def closed_loop(
    out: Annotated[Path, typer.Option("--out", help="Output directory.")],
    weather: Annotated[
        str, typer.Option(help="greensboro, sandpoint or a weather CSV.")
    ] = "greensboro",
    start: Annotated[
        str, typer.Option(help="First day of the evaluation window, MM-DD.")
    ] = "01-15",
    days: Annotated[float, typer.Option(help="Days in the evaluation window.")] = 2.0,
    controller: Annotated[str, typer.Option(help=_CONTROLLER_HELP)] = "ccr-ies",
    model: Annotated[
        Path | None,
        typer.Option(help="A model saved by `bayes-ccr fit` (default: fit one here)."),
    ] = None,
    horizon: Annotated[int, typer.Option(help="Planning horizon in steps.")] = 96,
    blocking: Annotated[int, typer.Option(help="Steps per control block.")] = 4,
    members: Annotated[int, typer.Option(help="Ensemble size (ES-MDA, LM-IES).")] = 100,
    max_iter: Annotated[int, typer.Option(help="LM-IES iterations per step.")] = 10,
    draws: Annotated[int, typer.Option(help="NUTS draws per chain.")] = 200,
    chains: Annotated[int, typer.Option(help="NUTS chains.")] = 2,
    forecast: Annotated[
        str, typer.Option(help="xgboost | persistence | perfect.")
    ] = "xgboost",
    expert: Annotated[str, typer.Option(help="Expert of a model fitted here.")] = "gp",
    heat_pump: Annotated[
        str, typer.Option("--heat-pump", help="gshp | ashp.")
    ] = "gshp",
    train_days: Annotated[
        float, typer.Option(help="Days of emulator data to fit on.")
    ] = 28.0,
    seed: Annotated[
        int, typer.Option(help="Seed of data, model, plant noise, planner.")
    ] = 0,
    config: Annotated[Path | None, ConfigOption()] = None,
) -> None:
    """Run a controller on the plant emulator and score what the room did.

    Writes OUT/results.json (discomfort_kh, discomfort_mse, energy_kwh,
    energy_cost, total_cost, coverage_90, step_time_median_s, n_steps, ...) and
    OUT/trajectories.csv. Without --model, CCR controllers fit a model on
    emulator data from before the window (and say so).
    """
    from bayes_ccr.control.closed_loop import (
        CONTROLLERS,
        ClosedLoopConfig,
        run_closed_loop_experiment,
    )
    from bayes_ccr.control.model import DynamicModel

    limit_threads()
    if controller not in CONTROLLERS:
        fail(
            f"--controller must be one of {', '.join(CONTROLLERS)}, got {controller!r}"
        )
    settings: dict[str, Any] = {}
    if controller in ("ccr-ies", "ccr-esmda"):
        settings["n_members"] = members
    if controller == "ccr-ies":
        settings["max_iter"] = max_iter
    if controller == "ccr-nuts":
        settings.update(n_draws=draws, n_warmup=draws, n_chains=chains)
    try:
        cfg = ClosedLoopConfig(
            weather=weather,
            start=start,
            days=days,
            controller=controller,
            heat_pump=heat_pump,
            train_days=train_days,
            horizon=horizon,
            blocking=blocking,
            method_settings=settings,
            expert=expert,
            forecast=forecast,
            seed=seed,
        )
        fitted = None if model is None else DynamicModel.load(model)
        if fitted is None and controller.startswith("ccr"):
            typer.echo(
                f"no --model: fitting a {expert} CCR model on {train_days:g} days "
                "of emulator data before the window",
                err=True,
            )
        res = run_closed_loop_experiment(
            cfg, model=fitted, out_dir=out, progress=Progress(controller, every=4)
        )
    except (ValueError, FileNotFoundError, OSError) as exc:
        fail(str(exc))
        return
    typer.echo(f"wrote {out / 'results.json'}")
    for key in (
        "discomfort_kh",
        "energy_kwh",
        "total_cost",
        "coverage_90",
        "step_time_median_s",
    ):
        v = res.get(key)
        typer.echo(
            f"  {key:20s} {v:.3f}" if isinstance(v, float) else f"  {key:20s} {v}"
        )


def control(
    out: Annotated[Path, typer.Option("--out", help="Output directory.")],
    weather: Annotated[
        str, typer.Option(help="greensboro, sandpoint or a weather CSV.")
    ] = "greensboro",
    start: Annotated[
        str, typer.Option(help="Day of the plan's origin, MM-DD.")
    ] = "01-15",
    hour: Annotated[float, typer.Option(help="Hour of day of the origin.")] = 0.0,
    model: Annotated[
        Path | None,
        typer.Option(help="A model saved by `bayes-ccr fit` (default: fit one here)."),
    ] = None,
    horizon: Annotated[int, typer.Option(help="Planning horizon in steps.")] = 96,
    method: Annotated[
        str,
        typer.Option(help="lm_ies | esmda | nuts | random_walk | nelder_mead | lbfgs"),
    ] = "lm_ies",
    members: Annotated[int, typer.Option(help="Ensemble size (ES-MDA, LM-IES).")] = 100,
    draws: Annotated[
        int, typer.Option(help="Draws per chain (NUTS, random walk).")
    ] = 200,
    chains: Annotated[int, typer.Option(help="Chains (NUTS, random walk).")] = 2,
    blocking: Annotated[int, typer.Option(help="Steps per control block.")] = 4,
    forecast: Annotated[
        str, typer.Option(help="xgboost | persistence | perfect.")
    ] = "xgboost",
    seed: Annotated[int, typer.Option(help="Seed.")] = 0,
    config: Annotated[Path | None, ConfigOption()] = None,
) -> None:
    """Plan one horizon: a posterior over the heat-pump power trajectory.

    Writes OUT/plan.json (method, control_bands, temperature_intervals,
    setpoint, bounds, n_forward_evals, wall_time_s) and OUT/posterior.nc.
    """
    from bayes_ccr.control.planning import METHODS

    limit_threads()
    if method not in METHODS:
        fail(f"--method must be one of {', '.join(METHODS)}, got {method!r}")
    settings: dict[str, Any] = {}
    if method in ("lm_ies", "esmda"):
        settings["n_members"] = members
    if method in ("nuts", "random_walk"):
        settings.update(n_draws=draws, n_warmup=draws, n_chains=chains)
    try:
        from bayes_ccr.commands.planning import plan_at

        p = plan_at(
            weather=weather,
            start=start,
            hour=hour,
            model_path=model,
            horizon=horizon,
            method=method,
            settings=settings,
            blocking=blocking,
            forecast=forecast,
            seed=seed,
        )
    except (ValueError, FileNotFoundError, OSError) as exc:
        fail(str(exc))
        return
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "plan.json", p.to_dict())
    p.posterior.to_netcdf(out / "posterior.nc")
    typer.echo(f"wrote {out / 'plan.json'} and {out / 'posterior.nc'}")
