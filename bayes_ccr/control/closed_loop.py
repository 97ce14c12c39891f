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
(currency per K·h) documented below.
"""

from __future__ import annotations

import json
import time
import warnings
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from bayes_ccr.control.lags import LagSpec
from bayes_ccr.control.model import DynamicModel
from bayes_ccr.control.mpc import CCRMPC, MPCSettings, PerfectForecast
from bayes_ccr.control.problem import ControlWeights
from bayes_ccr.jsonsafe import jsonable

__all__ = [
    "CONTROLLERS",
    "DISCOMFORT_PRICE",
    "ClosedLoopConfig",
    "default_spec",
    "fit_default_model",
    "run_closed_loop_experiment",
]

#: Currency per K·h outside the comfort band, in total_cost. One K·h costs about
#: what 3-7 kWh of electricity cost at the default prices (0.15-0.30 per kWh).
DISCOMFORT_PRICE = 1.0

#: The closed loop's model is ``BayesianCCR()``'s defaults (structure and
#: calibration by blocked CV, GP experts sparse above 500 rows) with one
#: exception: the gate is the softmax network, not chosen among the tree gates.
#: A planner runs the model ~100 members x 96 steps per plan, many plans per
#: step; a tree gate is piecewise constant (no gradient for ChEES, Laplace,
#: L-BFGS) and costs a traversal of every tree at every step.
PLANNING_GATE = "softmax"

CONTROLLERS = (
    "thermostat",
    "pi",
    "oracle",
    "ccr-nm",
    "ccr-paper",
    "ccr-ies",
    "ccr-esmda",
    "ccr-chees",
    "ccr-laplace",
    "ccr-nuts",
)
_METHOD = {
    "ccr-nm": "nelder_mead",
    "ccr-paper": "nelder_mead",
    "ccr-ies": "lm_ies",
    "ccr-esmda": "esmda",
    "ccr-chees": "chees",
    "ccr-laplace": "laplace",
    "ccr-nuts": "nuts",
}


def default_spec() -> LagSpec:
    """The default dynamic model inputs on the plant's experiment-2 schema.

    Two lagged room temperatures and 2 h of past power (9 lags at 15 min): the
    emitter stores heat for about 47 min, so fewer power lags leave a bias under
    the smooth powers MPC applies (measured on closed-loop data after fitting on
    exciting on/off data, GP experts: one-step RMSE 0.38 K with 2 power lags,
    0.18 K with 5, 0.145 K with 9, whose 90 % intervals then cover 0.90).
    """
    return LagSpec(
        exogenous=("ambient_temperature [C]", "global_irradiance [W/m2]"),
        controls=("electrical_load [kW]",),
        target="internal_temperature [C]",
        y_lags=2,
        u_lags=8,
        control_delay=1,
    )


@dataclass(frozen=True)
class ClosedLoopConfig:
    """A closed-loop run (the ``bayes-ccr closed-loop`` options).

    Parameters
    ----------
    weather : "greensboro", "sandpoint" or a weather CSV path
    start : "MM-DD" of the evaluation window's first day
    days : length of the evaluation window (days)
    controller : one of :data:`CONTROLLERS`
    heat_pump : "gshp" or "ashp"
    train_days : days of emulator data before ``start`` to fit a model on
    horizon, blocking : planning horizon and move blocking (steps)
    method_settings : keywords of the inverse method (e.g. ``n_members``)
    expert, gate : BayesianCCR expert and gate of a model fitted here
    n_clusters : clusters of a model fitted here
    weights : the control objective's weights (same for every controller)
    forecast : "xgboost", "persistence" or "perfect" weather for CCR-MPC
    replan_every : steps between CCR-MPC plans (1: receding horizon; at least
        the horizon: batch, one open-loop plan applied in turn)
    warm_start : start each CCR-MPC plan from the previous posterior, shifted
    seed : one seed for the data, the model, the plant noise and the planner
    building : :class:`~bayes_ccr.plant.RCBuilding` fields that differ from the
        default house (e.g. ``{"rea": 5.0, "window_area": 4.0}``); used by the
        plant and by the training data of a model fitted here. ``None``: the
        default house.
    heat_pump_size : electrical ``p_max`` (kW) of the heat pump; ``None``: the
        default size of ``heat_pump``.
    heat_pump_p_min : minimum on-power (kW) of the heat pump (0: none); every
        controller and the training data follow ``HeatPump.admissible``.
    keep_plans : which full CCR-MPC plans the controller keeps (see
        :class:`~bayes_ccr.control.mpc.MPCSettings`; default none, the
        per-step records are always kept).
    prices : None (the scenario's time-of-use tariff), a BOPTEST profile
        (``constant``, ``dynamic``, ``highly_dynamic``) or a price CSV path
        (``path.csv`` or ``path.csv:column``); the same for every controller.
    decision : the CCR-MPC decision rule, ``median``, ``mean``, ``map`` or
        ``risk`` (:mod:`bayes_ccr.control.risk`; needs a risk term).
    epsilon : a chance constraint P(outside the comfort band) <= epsilon per
        step in place of the comfort terms (CCR controllers; None: none).
    cvar_alpha : the CVaR_alpha of discomfort in place of the comfort terms
        (CCR controllers; not with ``epsilon``).
    n_scenarios : scenario rollouts per plan of a risk term.
    risk_tracking : keep the setpoint-tracking term beside the risk term.

    ``ccr-paper`` is the paper's deterministic recipe: the model with hard
    gating (argmax cluster), Nelder-Mead, the forecast mean (no sample paths)
    and no model variance in the tracking weight.
    """

    weather: str = "greensboro"
    start: str = "01-15"
    days: float = 2.0
    controller: str = "ccr-ies"
    heat_pump: str = "gshp"
    train_days: float = 28.0
    horizon: int = 96
    blocking: int | None = 4
    method_settings: dict[str, Any] = field(default_factory=dict)
    expert: str = "auto"
    gate: str = PLANNING_GATE
    n_clusters: int | None = None
    weights: ControlWeights = field(default_factory=ControlWeights)
    forecast: str = "xgboost"
    replan_every: int = 1
    warm_start: bool = True
    seed: int = 0
    building: dict[str, float] | None = None
    heat_pump_size: float | None = None
    heat_pump_p_min: float = 0.0
    keep_plans: bool | int = False
    prices: str | None = None
    decision: str = "median"
    epsilon: float | None = None
    cvar_alpha: float | None = None
    n_scenarios: int = 16
    risk_tracking: bool = False

    def __post_init__(self) -> None:
        if self.controller not in CONTROLLERS:
            raise ValueError(
                f"unknown controller {self.controller!r}; "
                f"choose one of {', '.join(CONTROLLERS)}"
            )
        if not self.days > 0:
            raise ValueError(f"days must be positive, got {self.days}")
        if not self.train_days > 0:
            raise ValueError(f"train_days must be positive, got {self.train_days}")
        if self.forecast not in ("xgboost", "persistence", "perfect"):
            raise ValueError(
                "forecast must be xgboost, persistence or perfect, "
                f"got {self.forecast!r}"
            )
        if self.heat_pump not in ("gshp", "ashp"):
            raise ValueError(f"heat_pump must be gshp or ashp, got {self.heat_pump!r}")
        # Built once here so that a bad house fails on construction, naming the field.
        self.make_building()
        self.make_heat_pump()
        self._check_risk()

    def _check_risk(self) -> None:
        from bayes_ccr.control.risk import DECISIONS, check_method

        if self.decision not in DECISIONS:
            raise ValueError(
                f"decision must be one of {', '.join(DECISIONS)}, got {self.decision!r}"
            )
        if self.epsilon is not None and self.cvar_alpha is not None:
            raise ValueError("give epsilon (chance constraint) or cvar_alpha, not both")
        risk = self.risk_spec()
        if risk is not None and self.controller not in _METHOD:
            raise ValueError(
                f"a risk term (epsilon / cvar_alpha) needs a CCR controller, "
                f"not {self.controller}"
            )
        if self.decision == "risk" and risk is None:
            raise ValueError("decision 'risk' needs epsilon or cvar_alpha")
        if risk is not None:
            check_method(_METHOD[self.controller], self.method_settings, risk)
        if self.prices is not None:
            self.make_scenario()  # a bad price file fails here, naming the row

    def risk_spec(self) -> Any:
        """The :class:`~bayes_ccr.control.risk.RiskSpec` of this run, or None."""
        from bayes_ccr.control.risk import RiskSpec
        from bayes_ccr.plant import Scenario

        if self.epsilon is not None:
            # The room is judged without the sensor's noise (Scenario's 0.1 K).
            return RiskSpec(
                objective="chance",
                epsilon=self.epsilon,
                n_scenarios=self.n_scenarios,
                tracking=self.risk_tracking,
                sensor_noise_std=Scenario().noise_std,
            )
        if self.cvar_alpha is not None:
            return RiskSpec(
                objective="cvar",
                alpha=self.cvar_alpha,
                n_scenarios=self.n_scenarios,
                cvar_weight=DISCOMFORT_PRICE,
                tracking=self.risk_tracking,
            )
        return None

    def make_scenario(self, step: Any = "15min") -> Any:
        """The :class:`~bayes_ccr.plant.Scenario` of this run (its prices)."""
        from bayes_ccr.plant import Scenario

        if self.prices is None:
            return Scenario()
        from bayes_ccr.plant.prices import load_prices

        return Scenario(prices=load_prices(self.prices, control_step=step))

    def make_building(self) -> Any:
        """The :class:`~bayes_ccr.plant.RCBuilding` of this run."""
        from dataclasses import fields

        from bayes_ccr.plant import RCBuilding

        if self.building is None:
            return RCBuilding()
        known = {f.name for f in fields(RCBuilding)}
        unknown = sorted(set(self.building) - known)
        if unknown:
            raise ValueError(
                f"unknown building parameter(s) {', '.join(unknown)}; "
                f"RCBuilding has {', '.join(sorted(known))}"
            )
        return RCBuilding(**self.building)

    def make_heat_pump(self) -> Any:
        """The :class:`~bayes_ccr.plant.HeatPump` of this run."""
        from bayes_ccr.plant import HeatPump

        p_min = self.heat_pump_p_min
        if isinstance(p_min, bool) or not isinstance(p_min, int | float):
            raise ValueError(f"heat_pump_p_min must be a number (kW), got {p_min!r}")
        extra = {"p_min": float(p_min)} if p_min else {}
        if self.heat_pump_size is None:
            if not extra:
                return HeatPump.default(self.heat_pump)
            make = HeatPump.gshp if self.heat_pump == "gshp" else HeatPump.ashp
            return make(**extra)
        size = self.heat_pump_size
        if isinstance(size, bool) or not isinstance(size, int | float):
            raise ValueError(f"heat_pump_size must be a number (kW), got {size!r}")
        if self.heat_pump == "gshp":
            return HeatPump.gshp(p_max=float(size), **extra)
        return HeatPump.ashp(p_max=float(size), **extra)


def start_time(start: str, weather: pd.DataFrame) -> pd.Timestamp:
    from bayes_ccr.data.timeindex import parse_month_day

    # MM-DD only: "1-15-2030" or "12" must not become a time or a month start.
    month, day = parse_month_day(start)
    return pd.Timestamp(year=weather.index[0].year, month=month, day=day)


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


def with_previous_year(weather: pd.DataFrame) -> pd.DataFrame:
    """The weather with the same TMY year prepended, one year earlier.

    A TMY file is one typical year, so the days before its 1 January are taken
    from the end of the same file (training data and forecaster history for a
    window in early January).
    """
    before = weather.copy()
    before.index = pd.DatetimeIndex(before.index) - pd.Timedelta(days=365)
    return pd.concat([before[before.index < weather.index[0]], weather])


def make_forecast_source(
    kind: str,
    weather: pd.DataFrame,
    start: pd.Timestamp,
    columns: tuple[str, ...],
    *,
    train_days: float = 90.0,
    n_samples: int = 30,
    seed: int = 0,
) -> Any:
    """The CCR controller's view of the future weather.

    ``"xgboost"`` (default) fits the paper's §4 forecaster on the ``train_days``
    of weather before ``start`` only; ``"persistence"`` repeats the last day;
    ``"perfect"`` hands it the truth (to separate model error from forecast error).
    """
    if kind == "perfect":
        return PerfectForecast(weather, columns)
    from bayes_ccr.control.mpc import WEATHER_COLUMNS, ForecasterSource
    from bayes_ccr.forecast import PersistenceForecaster, XGBoostForecaster

    ext = with_previous_year(weather)
    cols = [WEATHER_COLUMNS.get(c, c) for c in columns]
    train = ext.loc[start - pd.Timedelta(days=train_days) : start - pd.Timedelta("1ns")]
    if kind == "xgboost":
        fc: Any = XGBoostForecaster(seed=seed)
    elif kind == "persistence":
        fc = PersistenceForecaster(mode="daily")
    else:
        raise ValueError(
            f"forecast must be xgboost, persistence or perfect, got {kind!r}"
        )
    fc.fit(train[cols], columns=cols)
    return ForecasterSource(fc, ext, columns, n_samples=n_samples)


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
        hits = [
            r["lead1_lo90"] <= measured[r["k"] + 1] <= r["lead1_hi90"]
            for r in records
            if "lead1_lo90" in r
        ]
        coverage = float(np.mean(hits)) if hits else None
    from bayes_ccr.control.risk import violation_frequency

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
