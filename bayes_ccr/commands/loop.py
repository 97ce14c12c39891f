"""``bayes-ccr closed-loop`` and ``bayes-ccr control``."""

from __future__ import annotations

from typing import Annotated, Any

import pandas as pd
import typer

from bayes_ccr.commands.common import (
    Config,
    Progress,
    check_choice,
    check_count,
    check_hour,
    check_out_dir,
    check_start,
    fail,
    limit_threads,
    staged_dir,
    write_json,
)
from bayes_ccr.commands.options import (
    Blocking,
    Forecast,
    Horizon,
    MaxIter,
    Members,
    OutDir,
    SavedModel,
    StepChains,
    StepDraws,
    Weather,
    WindowDays,
    WindowStart,
)
from bayes_ccr.commands.planning import (
    check_gradients,
    check_loop_options,
    check_model_step,
    check_run_options,
    load_plant_model,
    load_weather_or_fail,
    method_settings,
    warmup_steps,
)
from bayes_ccr.commands.risk_options import (
    CvarAlpha,
    Decision,
    EnergyWeight,
    Epsilon,
    Prices,
    RiskCalibration,
    Scenarios,
    check_risk_calibration,
    check_risk_options,
)

__all__ = ["closed_loop", "control"]

_CONTROLLER_HELP = (
    "thermostat | pi | oracle | ccr-nm | ccr-paper | ccr-ies | ccr-esmda | "
    "ccr-chees | ccr-laplace | ccr-nuts"
)


def closed_loop(
    out: OutDir,
    weather: Weather = "greensboro",
    start: WindowStart = "01-15",
    days: WindowDays = 2.0,
    controller: Annotated[str, typer.Option(help=_CONTROLLER_HELP)] = "ccr-ies",
    model: SavedModel = None,
    horizon: Horizon = 96,
    blocking: Blocking = 4,
    members: Members = 100,
    max_iter: MaxIter = 10,
    draws: StepDraws = None,
    chains: StepChains = None,
    forecast: Forecast = "xgboost",
    expert: Annotated[
        str, typer.Option(help="Expert of a model fitted here (auto: by blocked CV).")
    ] = "auto",
    heat_pump: Annotated[
        str, typer.Option("--heat-pump", help="gshp | ashp.")
    ] = "gshp",
    train_days: Annotated[
        float, typer.Option(help="Days of emulator data to fit on.")
    ] = 28.0,
    prices: Prices = None,
    epsilon: Epsilon = None,
    risk_calibration: RiskCalibration = None,
    cvar_alpha: CvarAlpha = None,
    scenarios: Scenarios = 16,
    decision: Decision = "median",
    energy_weight: EnergyWeight = None,
    seed: Annotated[
        int, typer.Option(help="Seed of data, model, plant noise, planner.")
    ] = 0,
    config: Config = None,
) -> None:
    """Run a controller on the plant emulator and score what the room did.

    Writes OUT/results.json (discomfort_kh, discomfort_mse, energy_kwh,
    energy_cost, total_cost, coverage_90, step_time_median_s, n_steps, ...) and
    OUT/trajectories.csv, renamed into place when the run is done. Without
    --model, CCR controllers fit a model on emulator data from before the
    window (and say so). Every option, the window and a --model (its columns
    and time step against the weather's) are checked before the run starts; a
    CCR window must be longer than the steps its lags take to fill.
    """
    from bayes_ccr.control.closed_loop import (
        CONTROLLERS,
        SUMMARY_KEYS,
        ClosedLoopConfig,
        run_closed_loop_experiment,
        start_time,
        write_results,
    )

    check_choice("--controller", controller, CONTROLLERS)
    ccr = controller.startswith("ccr")
    start = check_run_options(
        out=out,
        start=start,
        days=days,
        train_days=train_days,
        expert=expert,
        horizon=horizon,
        blocking=blocking,
        members=members,
        draws=draws,
        chains=chains,
        forecast=forecast,
        max_iter=max_iter,
        plans=ccr,
    )
    if heat_pump not in ("gshp", "ashp"):
        fail(f"--heat-pump must be gshp or ashp, got {heat_pump!r}")
    check_count("--seed", seed, 0)
    fitted = None if model is None else load_plant_model(model)
    settings: dict[str, Any] = {}
    method = None
    if ccr:
        from bayes_ccr.control.closed_loop import _METHOD

        method = _METHOD[controller]
        settings = method_settings(
            method,
            members=members,
            draws=draws,
            chains=chains,
            max_iter=max_iter,
            per_step=True,
        )
        check_gradients(method, fitted, model)
    risk = check_risk_options(
        method=method,
        settings=settings,
        epsilon=epsilon,
        cvar_alpha=cvar_alpha,
        scenarios=scenarios,
        decision=decision,
        energy_weight=energy_weight,
        prices=prices,
    )
    calibration = check_risk_calibration(risk_calibration, epsilon)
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
            weights=risk["weights"],
            prices=prices,
            decision=decision,
            epsilon=epsilon,
            cvar_alpha=cvar_alpha,
            n_scenarios=scenarios,
            risk_calibration=calibration,
        )
    except ValueError as exc:
        fail(str(exc))
    wx = load_weather_or_fail(weather)
    step = wx.index[1] - wx.index[0]
    check_model_step(fitted, step, f"the weather {weather!r}")
    t0 = start_time(start, wx)
    n_steps = round(pd.Timedelta(days=days) / step)
    if n_steps < 1:
        fail(f"--days {days:g} is shorter than one {step} step")
    if ccr and n_steps <= (warm := warmup_steps(fitted)):
        fail(
            f"--days {days:g} gives {n_steps} steps, but {controller} hands the "
            f"first {warm} to the fallback thermostat while its lags fill up; "
            f"give at least {(warm + 1) * step / pd.Timedelta(days=1):.3g} days"
        )
    end = t0 + step * (n_steps + horizon + 1)
    if t0 < wx.index[0] or end > wx.index[-1]:
        fail(
            f"the window {t0} + {days:g} days (+ the {horizon}-step horizon) lies "
            f"outside the weather year {wx.index[0]} .. {wx.index[-1]}"
        )

    limit_threads()
    if fitted is None and ccr:
        typer.echo(
            f"no --model: fitting a {expert} CCR model on {train_days:g} days "
            "of emulator data before the window",
            err=True,
        )
    keep: dict[str, Any] = {}
    try:
        res = run_closed_loop_experiment(
            cfg, model=fitted, progress=Progress(controller, every=4), keep=keep
        )
        with staged_dir(out) as tmp:
            write_results(res, keep["history"], keep["controller"], tmp)
    except (ValueError, FileNotFoundError, OSError) as exc:
        fail(str(exc))
    typer.echo(f"wrote {out / 'results.json'}")
    for key in SUMMARY_KEYS:
        v = res.get(key)
        typer.echo(
            f"  {key:20s} {v:.3f}" if isinstance(v, float) else f"  {key:20s} {v}"
        )
    v = res["violation"]
    promise = "" if epsilon is None else f" (promised <= {epsilon:g})"
    typer.echo(f"  {'outside the band':20s} {v['frequency']:.3f} of steps{promise}")


def control(
    out: OutDir,
    weather: Weather = "greensboro",
    start: Annotated[
        str, typer.Option(help="Day of the plan's origin, MM-DD (e.g. 01-15).")
    ] = "01-15",
    hour: Annotated[float, typer.Option(help="Hour of day of the origin.")] = 0.0,
    model: SavedModel = None,
    horizon: Horizon = 96,
    method: Annotated[
        str,
        typer.Option(
            help="lm_ies | esmda | chees | laplace | nuts | random_walk | "
            "nelder_mead | lbfgs"
        ),
    ] = "lm_ies",
    members: Members = 100,
    draws: Annotated[
        int | None,
        typer.Option(
            help="Draws per chain (samplers; default: the method's own; chees "
            "stops at R-hat < 1.01 and ESS >= 400, at most 600, unless given)."
        ),
    ] = None,
    chains: Annotated[
        int | None,
        typer.Option(help="Chains (chees 16, nuts 2, random walk 4 unless given)."),
    ] = None,
    compare: Annotated[
        str | None,
        typer.Option(
            help="Also solve the same problem with these methods (comma-separated, "
            "e.g. nuts,chees,laplace) and write OUT/agreement.json and "
            "agreement.png: every method beside the reference (nuts if listed, "
            "else the first)."
        ),
    ] = None,
    blocking: Blocking = 4,
    forecast: Forecast = "xgboost",
    prices: Prices = None,
    epsilon: Epsilon = None,
    cvar_alpha: CvarAlpha = None,
    scenarios: Scenarios = 16,
    decision: Decision = "median",
    energy_weight: EnergyWeight = None,
    seed: Annotated[int, typer.Option(help="Seed.")] = 0,
    config: Config = None,
) -> None:
    """Plan one horizon: a posterior over the heat-pump power trajectory.

    Writes OUT/plan.json (method, control_bands, temperature_intervals,
    setpoint, bounds, n_forward_evals, wall_time_s, decision, risk,
    applied_first_control) and OUT/posterior.nc, both renamed into place once
    both are written. Options are checked first.
    """
    from bayes_ccr.control.closed_loop import start_time
    from bayes_ccr.control.planning import METHODS

    check_choice("--method", method, METHODS)
    others = [m.strip() for m in compare.split(",")] if compare else []
    for m in others:
        if m not in METHODS:
            fail(f"--compare: {m!r} is not a method; choose from {', '.join(METHODS)}")
        if m == method:
            fail(f"--compare lists {m!r}, which is already the --method")
    check_out_dir(out)
    start = check_start(start)
    check_hour(hour)
    check_count("--seed", seed, 0)
    check_loop_options(
        horizon=horizon,
        blocking=blocking,
        members=members,
        draws=draws,
        chains=chains,
        forecast=forecast,
    )
    fitted = None if model is None else load_plant_model(model)
    for m in (method, *others):
        check_gradients(m, fitted, model)
    settings = method_settings(method, members=members, draws=draws, chains=chains)
    risk = check_risk_options(
        method=method,
        settings=settings,
        epsilon=epsilon,
        cvar_alpha=cvar_alpha,
        scenarios=scenarios,
        decision=decision,
        energy_weight=energy_weight,
        prices=prices,
    )
    wx = load_weather_or_fail(weather)
    step = wx.index[1] - wx.index[0]
    check_model_step(fitted, step, f"the weather {weather!r}")
    origin = (start_time(start, wx) + pd.Timedelta(hours=hour)).floor(step)
    if origin + step * (horizon + 1) > wx.index[-1]:
        fail(f"the {horizon}-step horizon from {origin} runs past the weather")

    limit_threads()
    from bayes_ccr.commands.planning import plan_at

    try:
        p = plan_at(
            weather=wx,
            origin=origin,
            model=fitted,
            horizon=horizon,
            method=method,
            settings=settings,
            blocking=blocking,
            forecast=forecast,
            seed=seed,
            **risk,
        )
        agr = None
        if others:
            agr = _compare(p, method, others, members, draws, chains, seed)
        with staged_dir(out) as tmp:
            write_json(tmp / "plan.json", p.to_dict())
            p.posterior.to_netcdf(tmp / "posterior.nc")
            if agr is not None:
                from bayes_ccr.report.agreement import plot_agreement

                write_json(tmp / "agreement.json", agr.to_dict())
                plot_agreement(agr, tmp / "agreement.png")
    except (ValueError, FileNotFoundError, OSError) as exc:
        fail(str(exc))
    typer.echo(f"wrote {out / 'plan.json'} and {out / 'posterior.nc'}")
    if agr is not None:
        typer.echo(f"agreement with {agr.reference} (OUT/agreement.json):")
        for r in agr.rows:
            typer.echo(
                f"  {r['method']:12s} {r['wall_time_s']:7.1f} s  max |SMD| "
                f"{r['max_abs_smd']:5.2f}  sd ratio {r['sd_ratio_min']:.2f}-"
                f"{r['sd_ratio_max']:.2f}"
            )


def _compare(
    p: Any,
    method: str,
    others: list[str],
    members: int,
    draws: int | None,
    chains: int | None,
    seed: int,
) -> Any:
    """Every method of ``--compare`` on the plan's problem, against a reference."""
    from bayes_ccr.control.planning import plan
    from inference.agreement import agreement

    posts = {method: p.posterior}
    for m in others:
        kw = method_settings(m, members=members, draws=draws, chains=chains)
        posts[m] = plan(p.problem, m, seed=seed, **kw).posterior
    reference = "nuts" if "nuts" in posts else others[0]
    return agreement(posts, reference=reference)
