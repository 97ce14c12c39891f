"""``bayes-ccr fleet``: many houses in closed loop, serial or on dask."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from bayes_ccr.commands.common import (
    Config,
    check_count,
    fail,
    limit_threads,
)
from bayes_ccr.commands.options import (
    Blocking,
    Forecast,
    Horizon,
    MaxIter,
    Members,
    OutDir,
    StepChains,
    StepDraws,
    Weather,
    WindowDays,
    WindowStart,
)

__all__ = ["fleet"]

#: Exit status cap: a shell reserves 126 and above.
MAX_EXIT = 125


def _controllers(values: list[str]) -> tuple[str, ...]:
    """Repeated ``--controller`` options, each may be a comma-separated list."""
    out = [c.strip() for v in values for c in v.split(",")]
    if any(not c for c in out):
        fail(f"--controller has an empty name in {values!r}")
    return tuple(out)


def _method_settings(
    controllers: tuple[str, ...],
    members: int,
    max_iter: int,
    draws: int | None,
    chains: int | None,
) -> dict[str, dict[str, Any]]:
    """The inverse-method keywords of each CCR controller (as ``closed-loop``)."""
    from bayes_ccr.commands.planning import method_settings
    from bayes_ccr.control.loop_config import _METHOD

    return {
        c: method_settings(
            _METHOD[c],
            members=members,
            draws=draws,
            chains=chains,
            max_iter=max_iter,
            per_step=True,
        )
        for c in controllers
        if c in _METHOD
    }


def fleet(
    out: OutDir,
    houses: Annotated[
        int | None,
        typer.Option(help="Number of houses drawn from the documented ranges."),
    ] = None,
    houses_file: Annotated[
        Path | None,
        typer.Option(
            "--houses-file",
            help="JSON list of houses (as DIR/houses.json) instead of --houses.",
        ),
    ] = None,
    weather: Weather = "greensboro",
    start: WindowStart = "01-15",
    days: WindowDays = 1.0,
    controller: Annotated[
        list[str] | None,
        typer.Option(
            help="Controller(s): repeat the option or separate by commas "
            "(thermostat, pi, oracle, ccr-nm, ccr-ies, ccr-esmda, ccr-nuts)."
        ),
    ] = None,
    scheduler: Annotated[
        str,
        typer.Option(
            help="local (a LocalCluster), none (serial, here) or a dask scheduler "
            "address such as tcp://10.0.0.5:8786."
        ),
    ] = "local",
    workers: Annotated[
        int | None,
        typer.Option(
            help="Local workers (default: the cores), or workers to wait for at "
            "an address."
        ),
    ] = None,
    seed: Annotated[int, typer.Option(help="Fleet seed (houses and runs).")] = 0,
    resume: Annotated[
        bool,
        typer.Option(help="Skip houses whose results in OUT record the same run."),
    ] = True,
    progress: Annotated[
        bool, typer.Option(help="Progress bar with ETA on stderr.")
    ] = True,
    horizon: Horizon = 96,
    blocking: Blocking = 4,
    members: Members = 100,
    max_iter: MaxIter = 10,
    draws: StepDraws = None,
    chains: StepChains = None,
    forecast: Forecast = "xgboost",
    expert: Annotated[
        str, typer.Option(help="Expert of each house's model (auto: by blocked CV).")
    ] = "auto",
    train_days: Annotated[
        float, typer.Option(help="Days of emulator data each house's model fits on.")
    ] = 28.0,
    config: Config = None,
) -> None:
    """Run a fleet of houses in closed loop, each with its own model and controller.

    Every house (drawn from the ranges documented in bayes_ccr.fleet.houses, or
    read from --houses-file) runs under every --controller on the site's TMY
    weather; CCR controllers fit a model per house on its own emulator data.
    Writes OUT/houses/<id>/<controller>/results.json (+ trajectories.csv),
    OUT/houses.json, OUT/fleet.json (per controller: mean and 10/50/90 %
    quantiles of discomfort_kh, energy_kwh, energy_cost, total_cost over the
    houses; failures with house id and error; engine throughput and bytes per
    task) and OUT/report/index.html. A failed task is retried once, then
    reported; the others are kept. Exit status: the number of failed tasks
    (capped at 125); 0 when all ran; 2 with no fleet.json for a bad option
    (every option, the window and any results.json a resume would read are
    checked before the engine starts).
    """
    from bayes_ccr.commands.planning import check_run_options
    from bayes_ccr.fleet import (
        FleetConfig,
        draw_houses,
        load_houses,
        make_engine,
        parse_scheduler,
        run_fleet,
    )

    if (houses is None) == (houses_file is None):
        fail("give exactly one of --houses N and --houses-file FILE")
    if houses is not None and houses < 1:
        fail(f"--houses must be a positive number of houses, got {houses}")
    names = _controllers(controller or ["thermostat"])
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
        plans=any(n.startswith("ccr") for n in names),
    )
    check_count("--workers", workers)
    check_count("--seed", seed, 0)
    if resume:
        _check_resumable(out)
    limit_threads()
    try:
        scheduler = parse_scheduler(scheduler)
        if workers is not None and workers < 1:
            raise ValueError(f"--workers must be a positive integer, got {workers}")
        if scheduler == "none" and workers not in (None, 1):
            raise ValueError(
                f"--workers {workers} needs a cluster: --scheduler none runs the "
                "houses one after the other in this process"
            )
        if Path(weather).suffix.lower() == ".csv":
            # Workers elsewhere resolve paths on their own file system.
            weather = str(Path(weather).resolve())
        cfg = FleetConfig(
            weather=weather,
            start=start,
            days=days,
            controllers=names,
            seed=seed,
            loop={
                "horizon": horizon,
                "blocking": blocking,
                "forecast": forecast,
                "expert": expert,
                "train_days": train_days,
            },
            method_settings=_method_settings(names, members, max_iter, draws, chains),
        )
        _check_window(cfg)
        if houses_file is not None:
            fleet_houses = load_houses(houses_file)
        else:
            fleet_houses = draw_houses(int(houses or 0), seed)
    except (ValueError, FileNotFoundError, OSError) as exc:
        fail(str(exc))
        return
    try:
        engine = make_engine(scheduler, workers)
    except (ValueError, ImportError, OSError, TimeoutError) as exc:
        fail(f"cannot start the {scheduler} engine: {exc}")
        return
    with engine:
        summary = run_fleet(
            fleet_houses, cfg, out, engine, resume=resume, progress=progress
        )
    typer.echo(
        f"wrote {out / 'fleet.json'}: {summary['n_tasks']} tasks, "
        f"{summary['n_resumed']} resumed, {summary['n_failed']} failed"
    )
    for name, e in summary["controllers"].items():
        kh, cost = e["discomfort_kh"], e["total_cost"]
        if kh["mean"] is None:
            typer.echo(f"  {name:11s} no finished house")
            continue
        typer.echo(
            f"  {name:11s} {e['n_houses']} houses  K·h mean {kh['mean']:.3f} "
            f"(q10 {kh['q10']:.3f}, q50 {kh['q50']:.3f}, q90 {kh['q90']:.3f})  "
            f"total cost mean {cost['mean']:.3f}"
        )
    for f in summary["failures"]:
        typer.echo(
            f"  FAILED {f['house_id']}/{f['controller']} after {f['attempts']} "
            f"attempts: {f['error']}",
            err=True,
        )
    if summary["n_failed"]:
        raise typer.Exit(code=min(summary["n_failed"], MAX_EXIT))


def _check_resumable(out: Path) -> None:
    """Every results.json a resume reads must be one a fleet run wrote.

    A resume compares each file's ``run_info.task`` with the task; a file
    edited into another shape would otherwise fail deep inside the run.
    """
    import json

    from bayes_ccr.fleet.results import result_problem

    for path in sorted((out / "houses").glob("*/*/results.json")):
        try:
            data = json.loads(path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            fail(
                f"{path}: not valid JSON ({exc}); delete it or pass --no-resume "
                "to run that house again"
            )
        bad = result_problem(data)
        if bad:
            fail(
                f"{path} is not a result a fleet run wrote ({bad}); delete it or "
                "pass --no-resume to run that house again"
            )


def _check_window(cfg: Any) -> None:
    """The evaluation window (+ horizon) must lie inside the weather year."""
    import pandas as pd

    from bayes_ccr.commands.planning import warmup_steps
    from bayes_ccr.control.closed_loop import start_time
    from bayes_ccr.data.weather import load_weather

    wx = load_weather(cfg.weather)  # a DataError is a ValueError
    t0 = start_time(cfg.start, wx)
    step = wx.index[1] - wx.index[0]
    n_steps = round(pd.Timedelta(days=cfg.days) / step)
    ccr = [c for c in cfg.controllers if c.startswith("ccr")]
    warm = warmup_steps(None)
    if n_steps < 1 or (ccr and n_steps <= warm):
        raise ValueError(
            f"--days {cfg.days:g} gives {n_steps} steps of {step}"
            + (
                f", but {ccr[0]} hands the first {warm} to the fallback thermostat "
                "while its lags fill up"
                if ccr
                else ""
            )
        )
    n = n_steps + int(cfg.loop["horizon"]) + 1
    if t0 < wx.index[0] or t0 + step * n > wx.index[-1]:
        raise ValueError(
            f"the window {t0} + {cfg.days:g} days (+ the {cfg.loop['horizon']}-step "
            f"horizon) lies outside the weather year {wx.index[0]} .. {wx.index[-1]}"
        )
