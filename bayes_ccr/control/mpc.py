"""Receding-horizon CCR-MPC (the paper's §3.3.2) as a ``make_step(y) -> u`` controller.

At every step the controller reads the new measurement, rebuilds the control
problem from the measured history and a weather forecast, samples the posterior
over the control trajectory, applies a summary of its first control, and keeps
the plan. What it applies is the posterior **median** of the first control
(robust to a few stray ensemble members; the mean and the MAP are options).

Warm start: each plan's initial ensemble is the previous posterior shifted by
one step (controls re-blocked, the last block repeated), when the method takes
an ``init``; it then needs fewer iterations than a fresh prior draw.

Until the controller has seen ``spec.max_lag`` measurements it cannot form the
model's lagged inputs; for those first steps it defers to a fallback controller
(the thermostat in the closed-loop runner) and says so in its records.
"""

from __future__ import annotations

import inspect
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from bayes_ccr.control.decisions import LeadErrorCalibration
from bayes_ccr.control.methods import METHODS, POINT_INIT_METHODS, method_parameters
from bayes_ccr.control.objective import ControlWeights
from bayes_ccr.control.planning import Plan, plan
from bayes_ccr.control.problem import ControlProblem
from bayes_ccr.control.records import CONTROL_STEP, lead_intervals
from bayes_ccr.control.risk import check_decision, check_method
from bayes_ccr.control.rollout import History
from bayes_ccr.control.sources import ExogenousSource
from inference.errors import NonFiniteForwardError

__all__ = ["CCRMPC", "MPCSettings", "problem_at"]


@dataclass(frozen=True)
class MPCSettings:
    """How CCR-MPC plans.

    Parameters
    ----------
    horizon : int
        Steps planned (96 = 24 h at 15 min).
    blocking : int or None
        Steps per control block.
    method : str
        Inverse method (see :data:`bayes_ccr.control.METHODS`).
    method_settings : dict
        Keywords for the method (``n_members``, ``max_iter``, ``n_draws``...).
    weights : ControlWeights
    summary : {"median", "mean", "map", "risk"}
        The decision rule: what of the control posterior is applied
        (``"risk"``: the draw :func:`bayes_ccr.control.risk.choose_draw` picks;
        it needs ``risk``).
    warm_start : bool
        Start each plan from the previous posterior shifted by one step.
    n_predictive : int
        Sampled trajectories for the predictive intervals.
    replan_every : int
        Steps between plans. 1 (default) is the receding horizon of §3.3.2; in
        between plans the last plan's summary controls are applied in turn, so
        ``replan_every >= horizon`` is the batch (open-loop) mode of §3.3.1.
    keep_plans : bool or int
        Which full plans :attr:`CCRMPC.plans` keeps: ``False`` (default)
        none, ``True`` every one, an int ``N`` the ``N`` most recent. Each
        step's summary (applied control, lead-time intervals) is always in
        :attr:`CCRMPC.records`; a plan holds its posterior, predictive paths
        and problem (a few hundred kB at a 96-step horizon), so keeping every
        plan of a week-long run costs hundreds of MB.
    risk : RiskSpec or None
        A chance constraint or CVaR over scenario rollouts in place of the
        comfort terms (:mod:`bayes_ccr.control.risk`); every plan draws fresh
        scenarios from the controller's seed.
    """

    horizon: int = 96
    blocking: int | None = 4
    method: str = "lm_ies"
    method_settings: dict[str, Any] = field(default_factory=dict)
    weights: ControlWeights = field(default_factory=ControlWeights)
    summary: str = "median"
    warm_start: bool = True
    n_predictive: int = 200
    replan_every: int = 1
    keep_plans: bool | int = False
    risk: Any = None

    def __post_init__(self) -> None:
        keep = self.keep_plans
        if not isinstance(keep, bool) and not (isinstance(keep, int) and keep >= 0):
            raise ValueError(
                f"keep_plans must be True, False or an integer >= 0, got {keep!r}"
            )
        if not (isinstance(self.replan_every, int) and self.replan_every >= 1):
            raise ValueError(
                f"replan_every must be an integer >= 1, got {self.replan_every!r}"
            )

        if self.method not in METHODS:
            raise ValueError(
                f"unknown method {self.method!r}; choose one of {', '.join(METHODS)}"
            )
        check_decision(self.summary, self.risk, name="summary")
        check_method(self.method, self.method_settings, self.risk)


def problem_at(
    model: Any,
    forecast: ExogenousSource,
    scenario: Any,
    *,
    origin: pd.Timestamp,
    step: pd.Timedelta,
    y_past: np.ndarray,
    u_past: np.ndarray,
    bounds: tuple[float, float],
    settings: MPCSettings,
    rng: np.random.Generator,
) -> ControlProblem:
    """The control problem at ``origin`` from measured targets and applied controls.

    ``y_past`` ends with the measurement at ``origin``; ``u_past`` holds the
    ``u_lags`` controls applied before it. The first planned control acts from
    ``origin`` on; the targets are the ``horizon`` measurements after it.
    """
    spec = model.spec
    d, h = spec.control_delay, settings.horizon
    targets = pd.DatetimeIndex(origin + step * (d + np.arange(h)))
    controls = pd.DatetimeIndex(origin + step * np.arange(h))
    exog = forecast(origin, targets, rng)
    hist = History(
        y=np.asarray(y_past, dtype=float),
        u=np.asarray(u_past, dtype=float).reshape(spec.u_lags, spec.n_controls),
    )
    lower, upper = scenario.comfort_bounds(targets)
    risk = settings.risk
    if risk is not None:
        risk = risk.reseeded(int(rng.integers(2**31)))
    return ControlProblem(
        model=model,
        forecast=exog,
        setpoint=scenario.setpoint(targets),
        bounds=bounds,
        horizon=h,
        step=str(step),
        comfort_band=(lower, upper),
        price=scenario.price(controls),
        weights=settings.weights,
        blocking=settings.blocking,
        history=hist,
        risk=risk,
        decision=settings.summary,
    )


class CCRMPC:
    """CCR-MPC with a posterior over the controls at every step.

    Parameters
    ----------
    model : DynamicModel
        Fitted forward model with ``spec.control_delay >= 1``.
    forecast : callable ``(origin, times, rng) -> (horizon, E) or (S, horizon, E)``
        Exogenous inputs at the target times, using weather up to ``origin`` only.
    scenario : Scenario
        Setpoint, comfort band and price schedules (by time).
    start : Timestamp
        Time of the first step; steps are ``step`` apart.
    bounds : (lower, upper)
        Control limits, e.g. ``(0, heat_pump.p_max)``.
    settings : MPCSettings
    fallback : controller with ``make_step(y)``
        Used until ``spec.max_lag`` measurements are in.
    step : str
    seed : int, Generator or None
    admissible : callable, optional
        Maps the clipped control to one the actuator accepts (e.g.
        ``HeatPump.admissible``, for a heat pump with a minimum on-power);
        ``None``: clipping to ``bounds`` only.

    Attributes
    ----------
    records : list of dict
        One summary per step (mode, applied control, lead-time intervals).
    plans : list of Plan
        Full plans, as many as ``settings.keep_plans`` asks for.
    """

    def __init__(
        self,
        model: Any,
        forecast: ExogenousSource,
        scenario: Any,
        start: pd.Timestamp,
        bounds: tuple[float, float],
        settings: MPCSettings | None = None,
        fallback: Any = None,
        step: str = CONTROL_STEP,
        seed: int | np.random.Generator | None = None,
        admissible: Callable[[np.ndarray], Any] | None = None,
    ) -> None:
        spec = model.spec
        if spec.control_delay < 1:
            raise ValueError(
                "closed-loop MPC needs a model with control_delay >= 1: with delay 0 "
                "the control would have to act before the measurement it follows"
            )
        self.model = model
        self.forecast = forecast
        self.scenario = scenario
        self.start = pd.Timestamp(start)
        self.step = pd.Timedelta(step)
        self.bounds = bounds
        self.settings = settings if settings is not None else MPCSettings()
        self.fallback = fallback
        self.admissible = admissible
        self._rng = np.random.default_rng(seed)
        self._y: list[float] = []
        self._u: list[np.ndarray] = []
        self._last: Plan | None = None
        self._last_k = 0
        self.records: list[dict[str, Any]] = []
        self.plans: list[Plan] = []
        self._method_takes_init = self._takes_init()
        # The chance constraint's online correction from past errors (decisions).
        self.calibration = LeadErrorCalibration.for_risk(
            self.settings.risk, self.settings.horizon
        )

    def _takes_init(self) -> bool:
        return "init" in method_parameters(self.settings.method)

    def _n_starts(self) -> int | None:
        """Starting points the method takes: members, chains, or None for one point."""
        if self.settings.method in POINT_INIT_METHODS:
            return None
        ms = self.settings.method_settings
        params = method_parameters(self.settings.method)
        for key in ("n_members", "n_chains"):
            if key in params:
                default = params[key].default
                if default is inspect.Parameter.empty:
                    default = 100
                return int(ms.get(key, default))
        return None

    @property
    def k(self) -> int:
        """Steps taken so far."""
        return len(self._u)

    def _times(self, first: int, n: int) -> pd.DatetimeIndex:
        return pd.DatetimeIndex(self.start + self.step * (first + np.arange(n)))

    def build_problem(self) -> ControlProblem:
        """The control problem at the current step, from the measured history."""
        spec = self.model.spec
        return problem_at(
            self.model,
            self.forecast,
            self.scenario,
            origin=self._times(self.k, 1)[0],
            step=self.step,
            y_past=np.array(self._y[len(self._y) - spec.y_lags :]),
            u_past=np.array(self._u[len(self._u) - spec.u_lags :]),
            bounds=self.bounds,
            settings=self.settings,
            rng=self._rng,
        )

    def _warm_init(self, problem: ControlProblem) -> np.ndarray | None:
        prev = self._last
        if prev is None or not self.settings.warm_start or not self._method_takes_init:
            return None
        n_starts = self._n_starts()
        per_step = prev.controls  # (n_draws, horizon, C)
        shift = self.k - self._last_k
        if shift >= per_step.shape[1] or (n_starts and per_step.shape[0] < 2):
            return None
        if n_starts is None:
            # One starting point (optimisers, Laplace): the previous median.
            per_step = np.median(per_step, axis=0, keepdims=True)
        n = n_starts or 1
        rows = self._rng.choice(
            per_step.shape[0], size=n, replace=per_step.shape[0] < n
        )
        # Shift by the steps since that plan; repeat its last control at the end.
        tail = np.repeat(per_step[rows, -1:], shift, axis=1)
        shifted = np.concatenate([per_step[rows, shift:], tail], axis=1)
        blk = problem.blocking or 1
        blocks = shifted.reshape(n, problem.n_blocks, blk, -1).mean(axis=2)
        # Samplers and optimisers start strictly inside the bounds (free space).
        lo, hi = problem.control_bounds
        eps = 1e-6 * (hi - lo)
        blocks = np.clip(blocks, lo + eps, hi - eps)
        out = blocks.reshape(n, problem.n_params)
        return out if n_starts else out[0]

    def make_step(self, y: float) -> float:
        """Read measurement ``y`` (°C) at the current step, return the power (kW)."""
        if not np.isfinite(y):
            raise ValueError(f"measurement must be finite, got {y}")
        self._y.append(float(y))
        if self.calibration is not None:
            self.calibration.observe(self.k, y)
        spec = self.model.spec
        t0 = time.perf_counter()
        if len(self._y) < max(spec.y_lags, 1) or len(self._u) < spec.u_lags:
            if self.fallback is None:
                raise ValueError(
                    f"CCR-MPC needs {spec.max_lag} measurements before it can plan; "
                    "give it a fallback controller for the first steps"
                )
            u = np.atleast_1d(float(self.fallback.make_step(y)))
            self.records.append(
                {
                    "k": self.k,
                    "mode": "fallback",
                    "u": float(u[0]),
                    "step_time_s": time.perf_counter() - t0,
                }
            )
        elif (j := self._replay_offset()) is not None:
            if self.fallback is not None:
                self.fallback.make_step(y)
            assert self._last is not None
            u = self._admit(self._last.control_at(j, self.settings.summary))
            self.records.append(
                {
                    "k": self.k,
                    "mode": "replay",
                    "u": float(u[0]),
                    "step_time_s": time.perf_counter() - t0,
                }
            )
        else:
            # The fallback runs every step to keep its clock and state in step.
            fb = None if self.fallback is None else self.fallback.make_step(y)
            problem = self.build_problem()
            if self.calibration is not None:
                problem = self.calibration.apply(problem, self.k)
            settings = dict(self.settings.method_settings)
            init = self._warm_init(problem)
            if init is not None:
                settings["init"] = init
            try:
                p = plan(
                    problem,
                    self.settings.method,
                    seed=self._rng,
                    n_predictive=self.settings.n_predictive,
                    **settings,
                )
            except NonFiniteForwardError as exc:
                # The model's rollouts diverged for most members: a controller
                # must still act, so the fallback does, and the record says why.
                if fb is None:
                    raise
                u = np.atleast_1d(float(fb))
                self._last = None
                self.records.append(
                    {
                        "k": self.k,
                        "mode": "plan_failed",
                        "u": float(u[0]),
                        "error": str(exc)[:200],
                        "step_time_s": time.perf_counter() - t0,
                    }
                )
            else:
                u = self._admit(p.first_control(self.settings.summary))
                self._last = p
                self._last_k = self.k
                if self.calibration is not None:
                    self.calibration.record(self.k, p, self.settings.summary)
                self._keep(p)
                self.records.append(self._record(p, u, time.perf_counter() - t0))
        self._u.append(u)
        return float(u[0])

    def _admit(self, u: np.ndarray) -> np.ndarray:
        """Clip to the bounds, then apply the actuator's rule if one is given."""
        u = np.clip(u, *self.bounds)
        if self.admissible is None:
            return u
        return np.atleast_1d(np.asarray(self.admissible(u), dtype=float))

    def _keep(self, p: Plan) -> None:
        keep = self.settings.keep_plans
        if keep is False or keep == 0:
            return
        self.plans.append(p)
        if keep is not True:
            del self.plans[: -int(keep)]

    def _replay_offset(self) -> int | None:
        """Steps since the last plan while its controls are still to be applied."""
        if self._last is None:
            return None
        j = self.k - self._last_k
        if j < self.settings.replan_every and j < self._last.controls.shape[1]:
            return j
        return None

    def _record(self, p: Plan, u: np.ndarray, seconds: float) -> dict[str, Any]:
        rec: dict[str, Any] = {
            "k": self.k,
            "mode": p.method,
            "u": float(u[0]),
            "step_time_s": seconds,
            "n_forward_evals": int(p.posterior.n_forward_evals),
        }
        for key, value in (p.decision_info or {}).items():
            rec[f"decision_{key}"] = value
        rec.update(lead_intervals(p.temperature))
        return rec
