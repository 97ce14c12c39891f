"""Closed-loop runs on the plant emulator: every controller judged by what the room did.

``run_closed_loop_experiment(config)`` builds the default house on TMY weather,
fits a CCR model on emulator data from *before* the evaluation window when none
is given, runs the chosen controller in a receding-horizon loop and scores the
true room temperature (BOPTEST-style KPIs from :mod:`bayes_ccr.plant.kpis`).

One cost definition for every controller:

    total_cost = energy_cost + DISCOMFORT_PRICE · discomfort_kh

with ``energy_cost`` the electricity bill under the scenario's price (the
time-of-use tariff, or a price series given by ``prices``: a CSV or one of
BOPTEST's profiles, :mod:`bayes_ccr.plant.prices`; currency),
``discomfort_kh`` the K·h outside the comfort band, and ``DISCOMFORT_PRICE``
(currency per K·h, :data:`bayes_ccr.control.loop_config.DISCOMFORT_PRICE`).
The run's options are :class:`~bayes_ccr.control.loop_config.ClosedLoopConfig`.
"""

from __future__ import annotations

import json
import time
import warnings
from collections.abc import Callable
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from bayes_ccr.control.decisions import violation_frequency
from bayes_ccr.control.lags import LagSpec
from bayes_ccr.control.loop_config import (
    _METHOD,
    CONTROLLERS,
    DISCOMFORT_PRICE,
    PLANNING_GATE,
    ClosedLoopConfig,
    default_spec,
    start_time,
)
from bayes_ccr.control.model import DynamicModel
from bayes_ccr.control.mpc import CCRMPC, MPCSettings
from bayes_ccr.control.records import interval_keys
from bayes_ccr.control.sources import make_forecast_source, with_previous_year
from bayes_ccr.jsonsafe import jsonable

__all__ = [
    "CONTROLLERS",
    "DISCOMFORT_PRICE",
    "SUMMARY_KEYS",
    "ClosedLoopConfig",
    "default_spec",
    "fit_default_model",
    "run_closed_loop_experiment",
]


#: The headline numbers of a run's results (summaries and tables print these).
SUMMARY_KEYS = (
    "discomfort_kh",
    "energy_kwh",
    "energy_cost",
    "total_cost",
    "coverage_90",
    "step_time_median_s",
)


def fit_default_model(
    weather: pd.DataFrame,
    end: pd.Timestamp,
    days: float,
    *,
    heat_pump: Any = None,
    building: Any = None,
    expert: str = "auto",
    gate: str = PLANNING_GATE,
    n_clusters: int | None = None,
    seed: int = 0,
) -> tuple[DynamicModel, pd.DataFrame]:
    """Simulate ``days`` of exciting emulator data ending at ``end`` and fit on it.

    Returns the fitted model and the training data (the model never sees
    anything at or after ``end``). ``building`` and ``heat_pump`` default to the
    plant generator's default house and GSHP. The model is ``BayesianCCR``'s
    defaults with the softmax gate (:data:`PLANNING_GATE`).
    """
    from bayes_ccr.ccr import BayesianCCR
    from bayes_ccr.ccr.experts.gp import LargeClusterWarning
    from bayes_ccr.plant.generator import generate_dataset

    begin = end - pd.Timedelta(days=days)
    if begin < weather.index[0]:
        weather = with_previous_year(weather)
        if begin < weather.index[0]:
            raise ValueError(f"{days} training days are more than a year of weather")
    data = generate_dataset(
        weather,
        days=days,
        start=begin,
        building=building,
        heat_pump=heat_pump,
        seed=seed,
    )
    data = data.set_index("time")
    assert data.index[-1] < end
    est = BayesianCCR(
        gate=gate,
        expert=expert,
        n_clusters=n_clusters,
        random_state=seed,
    )
    with warnings.catch_warnings():
        # The GP expert's sparse GP on large clusters is its default: not news.
        warnings.simplefilter("ignore", LargeClusterWarning)
        model = DynamicModel(est, default_spec()).fit(data)
    return model, data


def hard_gated(model: DynamicModel) -> DynamicModel:
    """A copy of ``model`` whose CCR estimator gates hard (argmax cluster)."""
    import copy

    est = getattr(model, "estimator", None)
    if est is None or not hasattr(est, "set_params"):
        raise ValueError("ccr-paper needs a CCR model (hard gating of its clusters)")
    out = copy.deepcopy(model)
    out.estimator.set_params(gating="hard")
    return out


def check_model_columns(model: DynamicModel, spec: LagSpec) -> None:
    """Raise a clear error when a loaded model was fitted on other columns."""
    if model.spec != spec:
        raise ValueError(
            "the model was fitted on other columns than the plant provides: "
            f"model {model.spec.to_dict()}, plant {spec.to_dict()}"
        )


def run_closed_loop_experiment(
    config: ClosedLoopConfig,
    *,
    model: DynamicModel | None = None,
    out_dir: str | Path | None = None,
    progress: Callable[[int, int], None] | None = None,
    keep: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Run one controller over the evaluation window and score it on the plant.

    Returns the results dictionary (also written to ``out_dir/results.json``,
    with the trajectories in ``out_dir/trajectories.csv``). A ``keep`` dict
    receives the ``controller``, the ``plant`` and its ``history`` (for reports).
    """
    from bayes_ccr.data.weather import load_weather
    from bayes_ccr.plant import PIController, Plant, Thermostat

    weather = load_weather(config.weather)
    t0 = start_time(config.start, weather)
    step = weather.index[1] - weather.index[0]
    n_steps = round(pd.Timedelta(days=config.days) / step)
    end_needed = t0 + step * (n_steps + config.horizon + 1)
    if t0 < weather.index[0] or end_needed > weather.index[-1]:
        raise ValueError(
            f"the window {t0} + {config.days} days "
            f"(+ the {config.horizon}-step horizon) "
            f"lies outside the weather year {weather.index[0]} .. {weather.index[-1]}"
        )
    hp = config.make_heat_pump()
    building = config.make_building()
    scenario = config.make_scenario(step)
    if scenario.prices is not None:  # the window and the last plan's horizon
        scenario.prices.at(
            pd.DatetimeIndex(t0 + step * np.arange(n_steps + config.horizon))
        )
    plant = Plant(building, hp, weather, scenario, start=t0, seed=config.seed + 1)
    name = config.controller
    fit_info: dict[str, Any] = {}
    if name == "thermostat":
        controller: Any = Thermostat.for_plant(plant)
    elif name == "pi":
        controller = PIController.for_plant(plant)
    elif name == "oracle":
        from bayes_ccr.control.oracle import OracleMPC

        controller = OracleMPC(
            plant, weather, horizon=config.horizon, blocking=1, weights=config.weights
        )
    else:
        if model is None:
            tic = time.perf_counter()
            model, data = fit_default_model(
                weather,
                t0,
                config.train_days,
                heat_pump=hp,
                building=building,
                expert=config.expert,
                gate=config.gate,
                n_clusters=config.n_clusters,
                seed=config.seed,
            )
            fit_info = {
                "fitted_here": True,
                "train_rows": len(data),
                "train_end": str(data.index[-1]),
                "fit_time_s": time.perf_counter() - tic,
            }
        else:
            check_model_columns(model, default_spec())
            fit_info = {"fitted_here": False}
        weights, n_paths = config.weights, 30
        if name == "ccr-paper":
            # The paper's recipe: hard CCR, a point forecast, no model variance.
            model = hard_gated(model)
            weights = replace(weights, model_variance=False)
            n_paths = 0
        settings = MPCSettings(
            horizon=config.horizon,
            blocking=config.blocking,
            method=_METHOD[name],
            method_settings=dict(config.method_settings),
            weights=weights,
            replan_every=config.replan_every,
            warm_start=config.warm_start,
            keep_plans=config.keep_plans,
            risk=config.risk_spec(),
            summary=config.decision,
        )
        source = make_forecast_source(
            config.forecast,
            weather,
            t0,
            model.spec.exogenous,
            seed=config.seed,
            n_samples=max(n_paths, config.n_scenarios if settings.risk else 0),
        )
        controller = CCRMPC(
            model,
            source,
            scenario,
            start=t0,
            bounds=(0.0, hp.p_max),
            settings=settings,
            fallback=Thermostat.for_plant(plant),
            step=str(step),
            seed=config.seed + 2,
            admissible=hp.admissible,
        )
    times = []
    y = plant.observe()
    for k in range(n_steps):
        tic = time.perf_counter()
        u = controller.make_step(y)
        times.append(time.perf_counter() - tic)
        y = plant.make_step(u)
        if progress is not None:
            progress(k + 1, n_steps)
    history = plant.history()
    if keep is not None:
        keep.update(controller=controller, plant=plant, history=history)
    results = score(history, plant, controller, times, config)
    results["fit"] = fit_info
    if out_dir is not None:
        write_results(results, history, controller, out_dir)
    return results


def score(
    history: pd.DataFrame, plant: Any, controller: Any, times: list[float], config: Any
) -> dict[str, Any]:
    """The results.json numbers for a finished run."""
    from bayes_ccr.plant import closed_loop_kpis

    area = plant.building.floor_area
    k = closed_loop_kpis(history, area)
    energy_cost = k["cost_tot"] * area
    records = getattr(controller, "records", None)
    coverage = None
    if records:
        measured = np.r_[history["measured_temperature"].to_numpy(), plant.observe()]
        lo, hi = interval_keys(1, 0.9)
        hits = [r[lo] <= measured[r["k"] + 1] <= r[hi] for r in records if lo in r]
        coverage = float(np.mean(hits)) if hits else None
    scored = violation_frequency(
        history["room_temperature"].to_numpy(),
        history["comfort_lower"].to_numpy(),
        history["comfort_upper"].to_numpy(),
        getattr(config, "epsilon", None),
    )
    return {
        "controller": config.controller,
        "config": jsonable(asdict(config)),
        "prices": getattr(plant.scenario.prices, "name", "time-of-use tariff"),
        "violation": scored,
        "discomfort_kh": k["tdis_tot"],
        "discomfort_mse": k["discomfort"],
        "energy_kwh": k["energy_kwh"],
        "energy_cost": energy_cost,
        "total_cost": energy_cost + DISCOMFORT_PRICE * k["tdis_tot"],
        "discomfort_price_per_kh": DISCOMFORT_PRICE,
        "coverage_90": coverage,
        "step_time_median_s": float(np.median(times)),
        "n_steps": len(times),
        # Steps whose plan diverged and were handed to the fallback controller.
        "n_plan_failures": sum(r.get("mode") == "plan_failed" for r in records or []),
        "peak_power_kw": k["peak_power_kw"],
        "n_switches": k["n_switches"],
        "ener_tot_kwh_m2": k["ener_tot"],
    }


def write_results(
    results: dict[str, Any], history: pd.DataFrame, controller: Any, out_dir: str | Path
) -> Path:
    """``results.json`` and ``trajectories.csv`` (plus per-step plan records)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps(jsonable(results), indent=2))
    traj = history.copy()
    records = getattr(controller, "records", None)
    if records:
        rec = pd.DataFrame(records).set_index("k")
        rec.index = history.index[rec.index.to_numpy()]
        traj = traj.join(rec.drop(columns=["u"]), how="left")
    traj.to_csv(out / "trajectories.csv")
    return out
