"""Control: dynamic forward model, horizon rollout, control problem, planning."""

from bayes_ccr.control.lags import LagSpec, make_lagged
from bayes_ccr.control.model import DynamicModel
from bayes_ccr.control.planning import METHODS, Plan, plan
from bayes_ccr.control.problem import ControlProblem, ControlWeights
from bayes_ccr.control.rollout import History, RolloutResult, rollout, rollout_torch

__all__ = [
    "METHODS",
    "ControlProblem",
    "ControlWeights",
    "DynamicModel",
    "History",
    "LagSpec",
    "Plan",
    "RolloutResult",
    "make_lagged",
    "plan",
    "rollout",
    "rollout_torch",
]
