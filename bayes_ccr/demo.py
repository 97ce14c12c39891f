"""The main job (``bayes-ccr demo``): CCR-MPC with uncertainty, end to end.

1. Real TMY weather (Greensboro), the default house and ground-source heat pump.
2. Emulator data from before the evaluation window; BayesianCCR with the one
   set of defaults (structure and calibration by blocked CV; the softmax gate
   of the closed loop) fitted on the first part, its forward calibration scored
   on the last days it did not see (blocked in time).
3. A weather forecaster (XGBoost on the paper's calendar inputs) fitted on the
   weather before the window; CCR-MPC only ever sees its forecasts.
4. Receding-horizon CCR-MPC with LM-IES over the window, judged on the plant
   against the thermostat, the PI controller and the oracle.
5. The first plan's full 24 h problem with the many-chain sampler (ChEES-HMC,
   chains started at the LM-IES members, run until max R-hat < 1.01 and every
   bulk ESS >= 400) and the Laplace posterior, each set beside a short pyro
   NUTS run (the reference) in the agreement section.
6. The report: HTML page, PNG figures, arviz NetCDF, KPIs as JSON.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import pandas as pd

__all__ = ["DemoModel", "fit_demo_model", "run_demo"]


class DemoModel(NamedTuple):
    """The demo's window and the closed loop's model fitted before it."""

    weather: pd.DataFrame
    start: str  # MM-DD of the window's first day
    t0: pd.Timestamp
    train: pd.DataFrame
    held: pd.DataFrame  # the last ``calibration_days`` before the window
    model: Any  # DynamicModel
    estimator: Any  # its BayesianCCR
    heat_pump: Any  # the house's (ground-source) heat pump
    fit_s: float


def fit_demo_model(
    weather: str = "greensboro",
    start: str | None = None,
    *,
    train_days: float = 28.0,
    calibration_days: float = 4.0,
    seed: int = 0,
) -> DemoModel:
    """Steps 1-2 of the demo: the weather, the window, the emulator data before it
    and the closed loop's model (the defaults, softmax gate) fitted on all but its
    last ``calibration_days``. ``start`` (MM-DD) defaults to the first day of the
    site's peak-heating window."""
    from bayes_ccr.ccr import BayesianCCR
    from bayes_ccr.ccr.experts.gp import LargeClusterWarning
    from bayes_ccr.control.closed_loop import (
        PLANNING_GATE,
        default_spec,
        start_time,
        with_previous_year,
    )
    from bayes_ccr.control.model import DynamicModel
    from bayes_ccr.data.weather import load_weather
    from bayes_ccr.plant import HeatPump, heating_windows
    from bayes_ccr.plant.generator import generate_dataset

    wx = load_weather(weather)
    if start is None:
        start = f"{heating_windows(wx)['peak_heating'].start:%m-%d}"
    t0 = start_time(start, wx)
    hp = HeatPump.gshp()
    data = generate_dataset(
        with_previous_year(wx),
        days=train_days,
        start=t0 - pd.Timedelta(days=train_days),
        heat_pump=hp,
        seed=seed,
    ).set_index("time")
    split = t0 - pd.Timedelta(days=calibration_days)
    train, held = data.loc[data.index < split], data.loc[data.index >= split]
    tic = time.perf_counter()
    est = BayesianCCR(gate=PLANNING_GATE, random_state=seed)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", LargeClusterWarning)  # the GP's default
        model = DynamicModel(est, default_spec()).fit(train)
    return DemoModel(
        wx, start, t0, train, held, model, est, hp, time.perf_counter() - tic
    )


def forward_calibration(model: Any, data: pd.DataFrame) -> dict[str, Any]:
    """One-step-ahead calibration of ``model`` on held-out rows ``data``."""
    from bayes_ccr import metrics
    from bayes_ccr.control.lags import make_lagged

    X, y, _ = make_lagged(data, model.spec)
    dist = model.predict_dist(X)
    levels = [0.5, 0.8, 0.9, 0.95]
    empirical = []
    for lv in levels:
        lo, hi = dist.interval(lv)
        empirical.append(metrics.coverage(y, lo, hi))
    lo90, hi90 = dist.interval(0.9)
    pit = dist.cdf(y)
    return {
        "nominal": levels,
        "empirical": empirical,
        "n": len(y),
        "pit": pit,
        "pit_pvalue": metrics.pit_uniformity(pit)[1],
        "crps": float(np.mean(dist.crps(y))),
        "rmse": metrics.rmse(y, dist.mean),
        "interval_score": metrics.interval_score(y, lo90, hi90, 0.9),
    }


def run_demo(
    out: str | Path,
    *,
    weather: str = "greensboro",
    start: str | None = None,
    days: float = 2.0,
    horizon: int = 96,
    blocking: int = 4,
    members: int = 100,
    max_iter: int = 10,
    mcmc_chains: int = 16,
    mcmc_draws: int = 600,
    mcmc_warmup: int = 100,
    mcmc_stop_rhat: float | None = 1.01,
    nuts_draws: int = 50,
    nuts_chains: int = 2,
    nuts_max_tree_depth: int = 8,
    train_days: float = 28.0,
    calibration_days: float = 4.0,
    controllers: tuple[str, ...] = ("thermostat", "pi", "oracle", "ccr-ies"),
    seed: int = 0,
    log: Callable[[str], None] = print,
    progress: Callable[[str], Callable[[int, int], None]] | None = None,
) -> dict[str, Any]:
    """Run the demo and write its report into ``out``; return the report's facts.

    ``start`` (MM-DD) defaults to the first day of Greensboro's peak-heating
    window (the coldest two weeks of the TMY year, after a 7-day warm-up).
    """
    from bayes_ccr.control import plan
    from bayes_ccr.control.closed_loop import (
        PLANNING_GATE,
        ClosedLoopConfig,
        default_spec,
        run_closed_loop_experiment,
    )
    from bayes_ccr.report import build_report
    from inference.agreement import agreement

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    # 1-2. The window; data before it, fitted on the first part, calibrated on
    # the rest. The closed loop's model (fit_default_model): defaults, softmax.
    dm = fit_demo_model(
        weather,
        start,
        train_days=train_days,
        calibration_days=calibration_days,
        seed=seed,
    )
    start, t0, train, model, est = dm.start, dm.t0, dm.train, dm.model, dm.estimator
    log(f"[1/6] {weather} TMY weather; evaluation window {t0:%Y-%m-%d} + {days:g} days")
    calib = forward_calibration(model, dm.held)
    log(
        f"[2/6] BayesianCCR (defaults, softmax gate; chose "
        f"{est.structure_['chosen']}) on "
        f"{len(train)} rows in {dm.fit_s:.0f} s; held-out "
        f"{calibration_days:g} days: 90% coverage {calib['empirical'][2]:.2f}, "
        f"CRPS {calib['crps']:.3f} K"
    )

    # 3-4. Closed loop for every controller, same scenario and seed.
    log("[3/6] weather forecaster fitted on the weather before the window (per run)")
    kpis: dict[str, dict[str, Any]] = {}
    trajectories: dict[str, pd.DataFrame] = {}
    kept: dict[str, Any] = {}
    for name in controllers:
        cfg = ClosedLoopConfig(
            weather=weather,
            start=start,
            days=days,
            controller=name,
            horizon=horizon,
            blocking=blocking,
            method_settings={"n_members": members, "max_iter": max_iter}
            if name == "ccr-ies"
            else {},
            seed=seed,
            # The report draws the first plan: keep them all (a short run).
            keep_plans=True,
        )
        keep: dict[str, Any] = {}
        prog = progress(name) if progress is not None else None
        tic = time.perf_counter()
        res = run_closed_loop_experiment(
            cfg, model=model, out_dir=out / "runs" / name, progress=prog, keep=keep
        )
        kpis[name] = res
        trajectories[name] = pd.read_csv(
            out / "runs" / name / "trajectories.csv", index_col=0, parse_dates=True
        )
        if name.startswith("ccr"):
            kept = keep
        log(
            f"[4/6] {name:10s} {res['discomfort_kh']:6.2f} K·h  "
            f"{res['energy_kwh']:6.1f} kWh  cost {res['total_cost']:6.2f}  "
            f"({time.perf_counter() - tic:.0f} s)"
        )

    # 5. The first CCR plan's problem, by the sampler, Laplace and NUTS.
    ies_plan = applied = realised = mcmc_post = agr = None
    if kept:
        ctl = kept["controller"]
        hist = kept["history"]
        ies_plan = ctl.plans[0]
        k0 = next(r["k"] for r in ctl.records if r["mode"] != "fallback")
        h = ies_plan.problem.horizon
        applied = hist["power"].to_numpy()[k0 : k0 + h]
        realised = hist["room_temperature"].to_numpy()[k0 + 1 : k0 + 1 + h]
        if len(realised) < h:
            realised = None
        problem = ies_plan.problem
        init = ies_plan.posterior
        posts = {"lm_ies": ies_plan.posterior}
        tic = time.perf_counter()
        mcmc_post = plan(
            problem,
            "chees",
            seed=seed,
            n_chains=mcmc_chains,
            n_draws=mcmc_draws,
            n_warmup=mcmc_warmup,
            stop_rhat=mcmc_stop_rhat,
            init=init,
        ).posterior
        posts["chees"] = mcmc_post
        diag = mcmc_post.diagnostics()
        kept_draws = mcmc_post.draws.shape[1]
        stopped = " (stop rule met)" if mcmc_post.info.get("stopped_early") else ""
        log(
            f"[5/6] ChEES-HMC {mcmc_chains} chains x {kept_draws} draws{stopped} on "
            f"the {problem.horizon}-step problem ({problem.n_params} blocks) in "
            f"{time.perf_counter() - tic:.1f} s: max R-hat "
            f"{np.max(diag['r_hat']):.3f}, min bulk ESS {np.min(diag['ess_bulk']):.0f}"
        )
        tic = time.perf_counter()
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            posts["laplace"] = plan(
                problem, "laplace", seed=seed, init=np.median(init.flat_draws(), 0)
            ).posterior
        khat = posts["laplace"].info.get("khat", float("nan"))
        log(
            f"      Laplace in {time.perf_counter() - tic:.1f} s, PSIS k-hat "
            f"{khat:.2f}" + (" (not trusted)" if caught else "")
        )
        tic = time.perf_counter()
        posts["nuts"] = plan(
            problem,
            "nuts",
            seed=seed,
            n_chains=nuts_chains,
            n_draws=nuts_draws,
            n_warmup=nuts_draws,
            max_tree_depth=nuts_max_tree_depth,
            init=mcmc_post.draws[:nuts_chains, -1],
        ).posterior
        agr = agreement(posts, reference="nuts")
        smd = ", ".join(
            f"{r['method']} {r['max_abs_smd']:.2f}"
            for r in agr.rows
            if r["method"] != "nuts"
        )
        log(
            f"      NUTS reference {nuts_chains}x{nuts_draws} draws in "
            f"{time.perf_counter() - tic:.0f} s; largest |mean difference| in "
            f"reference sds: {smd} (agreement section)"
        )
    config = {
        "weather": weather,
        "window_start": str(t0),
        "days": days,
        "horizon": horizon,
        "blocking": blocking,
        "lm_ies_members": members,
        "lm_ies_max_iter": max_iter,
        "chees": f"{mcmc_chains} chains x {mcmc_draws} draws at most "
        f"({mcmc_warmup} warm-up, stop at R-hat < {mcmc_stop_rhat} and bulk ESS "
        f">= 400)",
        "nuts_reference": f"{nuts_chains} chains x {nuts_draws} draws "
        f"(tree depth <= {nuts_max_tree_depth})",
        "model": f"BayesianCCR(gate={PLANNING_GATE!r}) (the defaults); chose "
        f"{est.structure_['chosen']}, calibration {est.calibration_['method']} "
        f"(variance factor {est.variance_scale_:.3g}, gate temperature "
        f"{est.gate_temperature_:.3g})",
        "lags": str(default_spec().to_dict()),
        "train_rows": len(train),
        "heat_pump": f"GSHP, {dm.heat_pump.p_max} kW electric",
        "seed": seed,
    }
    path = build_report(
        out,
        config=config,
        kpis=kpis,
        trajectories=trajectories,
        plan=ies_plan,
        applied=applied,
        realised=realised,
        ies_posterior=None if ies_plan is None else ies_plan.posterior,
        mcmc_posterior=mcmc_post,
        agreement=agr,
        calibration=calib,
    )
    log(f"[6/6] report written in {time.perf_counter() - t_start:.0f} s total")
    return {"report": path, "kpis": kpis, "calibration": calib}
