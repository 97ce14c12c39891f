"""Control: dynamic forward model, horizon rollout, control problem, planning."""

from bayes_ccr.control.closed_loop import fit_default_model, run_closed_loop_experiment
from bayes_ccr.control.decisions import scenario_fan, violation_frequency
from bayes_ccr.control.lags import LagSpec, make_lagged
from bayes_ccr.control.loop_config import (
    CONTROLLERS,
    DISCOMFORT_PRICE,
    ClosedLoopConfig,
    default_spec,
)
from bayes_ccr.control.methods import METHODS
from bayes_ccr.control.model import DynamicModel
from bayes_ccr.control.mpc import CCRMPC, MPCSettings
from bayes_ccr.control.objective import ControlWeights
from bayes_ccr.control.oracle import OracleMPC
from bayes_ccr.control.planning import Plan, plan
from bayes_ccr.control.problem import ControlProblem
from bayes_ccr.control.records import LEAD_STEPS
from bayes_ccr.control.risk import RiskSpec
from bayes_ccr.control.rollout import History, RolloutResult, rollout, rollout_torch
from bayes_ccr.control.sources import ForecasterSource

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
    "ForecasterSource",
    "History",
    "LagSpec",
    "MPCSettings",
    "OracleMPC",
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
