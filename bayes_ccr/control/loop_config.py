"""What a closed-loop run is: its controllers, its options, one cost for all.

:class:`ClosedLoopConfig` holds the options of ``bayes-ccr closed-loop`` (and
of :func:`bayes_ccr.control.closed_loop.run_closed_loop_experiment`) and
builds the house, heat pump, scenario and risk term they name; a bad option
fails on construction, naming the field. :data:`DISCOMFORT_PRICE` is the price
of a K·h in the one cost every controller is scored by
(:mod:`bayes_ccr.control.closed_loop`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import pandas as pd

from bayes_ccr.control.lags import LagSpec
from bayes_ccr.control.objective import ControlWeights
from bayes_ccr.control.records import CONTROL_STEP
from bayes_ccr.control.risk import (
    CALIBRATIONS,
    RiskSpec,
    check_decision,
    check_method,
)

__all__ = [
    "CONTROLLERS",
    "DISCOMFORT_PRICE",
    "PLANNING_GATE",
    "RISK_CALIBRATIONS",
    "ClosedLoopConfig",
    "default_spec",
    "start_time",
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

#: ``risk_calibration`` values: the corrections, or none.
RISK_CALIBRATIONS = (*CALIBRATIONS, "off")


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
    risk_calibration : how a chance constraint corrects itself from the
        loop's own past errors (:class:`~bayes_ccr.control.decisions.
        LeadErrorCalibration`): ``conformal`` (the default: distribution-free
        margins once enough errors exist), ``gaussian`` or ``off``.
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
    risk_calibration: str = RiskSpec.calibration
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
        if self.epsilon is not None and self.cvar_alpha is not None:
            raise ValueError("give epsilon (chance constraint) or cvar_alpha, not both")
        if self.risk_calibration not in RISK_CALIBRATIONS:
            raise ValueError(
                f"risk_calibration must be one of {', '.join(RISK_CALIBRATIONS)}, "
                f"got {self.risk_calibration!r}"
            )
        risk = self.risk_spec()
        check_decision(self.decision, risk, needs="epsilon or cvar_alpha")
        if risk is not None and self.controller not in _METHOD:
            raise ValueError(
                f"a risk term (epsilon / cvar_alpha) needs a CCR controller, "
                f"not {self.controller}"
            )
        if risk is not None:
            check_method(_METHOD[self.controller], self.method_settings, risk)
        if self.prices is not None:
            self.make_scenario()  # a bad price file fails here, naming the row

    def risk_spec(self) -> Any:
        """The :class:`~bayes_ccr.control.risk.RiskSpec` of this run, or None."""
        from bayes_ccr.plant import Scenario

        if self.epsilon is not None:
            off = self.risk_calibration == "off"  # the field is then unused
            # The room is judged without the sensor's noise (Scenario's 0.1 K).
            return RiskSpec(
                objective="chance",
                epsilon=self.epsilon,
                n_scenarios=self.n_scenarios,
                tracking=self.risk_tracking,
                sensor_noise_std=Scenario().noise_std,
                calibrate=not off,
                calibration=RiskSpec.calibration if off else self.risk_calibration,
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

    def make_scenario(self, step: Any = CONTROL_STEP) -> Any:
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
    """Midnight of ``start`` ("MM-DD") in the weather's first year."""
    from bayes_ccr.data.timeindex import parse_month_day

    # MM-DD only: "1-15-2030" or "12" must not become a time or a month start.
    month, day = parse_month_day(start)
    return pd.Timestamp(year=weather.index[0].year, month=month, day=day)
