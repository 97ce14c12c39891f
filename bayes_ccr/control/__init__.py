"""Control: dynamic forward model, horizon rollout, control problem, planning."""

from bayes_ccr.control.closed_loop import (
    CONTROLLERS,
    DISCOMFORT_PRICE,
    ClosedLoopConfig,
    default_spec,
    fit_default_model,
    run_closed_loop_experiment,
)
from bayes_ccr.control.lags import LagSpec, make_lagged
from bayes_ccr.control.model import DynamicModel
from bayes_ccr.control.mpc import CCRMPC, LEAD_STEPS, MPCSettings, PerfectForecast
from bayes_ccr.control.oracle import OracleMPC
from bayes_ccr.control.planning import METHODS, Plan, plan
from bayes_ccr.control.problem import ControlProblem, ControlWeights
from bayes_ccr.control.risk import RiskSpec, scenario_fan, violation_frequency
from bayes_ccr.control.rollout import History, RolloutResult, rollout, rollout_torch

__all__ = [
    "CCRMPC",
    "CONTROLLERS",
    "DISCOMFORT_PRICE",
    "LEAD_STEPS",
    "METHODS",
    "ClosedLoopConfig",
    "ControlProblem",
    "ControlWeights",
    "DynamicModel",
    "History",
    "LagSpec",
    "MPCSettings",
    "OracleMPC",
    "PerfectForecast",
    "Plan",
    "RiskSpec",
    "RolloutResult",
    "default_spec",
    "fit_default_model",
    "make_lagged",
    "plan",
    "rollout",
    "rollout_torch",
    "run_closed_loop_experiment",
    "scenario_fan",
    "violation_frequency",
]
