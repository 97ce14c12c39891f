"""``plan``: solve a control problem with any inverse method and summarise it."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from bayes_ccr.control.methods import (
    GRADIENT_METHODS,
    METHODS,
    SAMPLER_DEFAULTS,
    TORCH_METHODS,
    solver,
)
from bayes_ccr.control.problem import ControlProblem
from bayes_ccr.control.rollout import rollout
from bayes_ccr.jsonsafe import jsonable

__all__ = ["METHODS", "TRANSFORMS", "Plan", "plan"]

QUANTILES = (0.05, 0.25, 0.5, 0.75, 0.95)

#: The free-space map of the block controls' box per method, where it is not the
#: logit (``inference.transforms``; the posterior over controls is the same). ChEES
#: on the probit: on the 24 h problem (``benchmarks.bench_sampler --part b``) it
#: reached R-hat < 1.01 and ESS >= 400 in 9-38 % fewer gradient calls than on
#: the logit (the free-space tails at P = 0 and P_max are Gaussian, not
#: exponential). The other methods keep the logit, as their numbers were measured;
#: Laplace on the probit was measured too and stayed untrusted (PSIS k-hat 0.96-0.98,
#: logit 0.91-0.96, same problem), so it gained nothing from a change.
TRANSFORMS: dict[str, str] = {"chees": "probit"}


@dataclass(frozen=True)
class Plan:
    """A posterior over the control trajectory and what it predicts.

    Attributes
    ----------
    posterior : inference.Posterior
        Draws of the block controls (chain, draw, n_params).
    controls : ndarray (n_draws, horizon, n_controls)
        Posterior draws expanded to per-step controls.
    temperature : ndarray (n_paths, horizon)
        Posterior predictive room temperature: sampled rollouts (mixture component,
        noise and, if given, forecast sample paths) under posterior control draws.
    problem : ControlProblem
    chosen : int or None
        With the ``"risk"`` decision rule: the row of ``controls`` it applies.
    decision_info : dict or None
        What the rule saw (candidates, how many kept the constraint, the
        chosen draw's predicted violation or CVaR and its energy cost).
    """

    posterior: Any
    controls: np.ndarray
    temperature: np.ndarray
    problem: ControlProblem
    chosen: int | None = None
    decision_info: dict[str, Any] | None = None

    @property
    def method(self) -> str:
        """Name of the inverse method."""
        return str(self.posterior.method)

    def control_quantiles(
        self, levels: tuple[float, ...] = QUANTILES
    ) -> dict[str, np.ndarray]:
        """Per-step control quantiles, ``{"0.05": (horizon, n_controls), ...}``."""
        q = np.quantile(self.controls, levels, axis=0)
        return {_key(lv): q[i] for i, lv in enumerate(levels)}

    def temperature_quantiles(
        self, levels: tuple[float, ...] = QUANTILES
    ) -> dict[str, np.ndarray]:
        """Per-step quantiles of the predicted room temperature (horizon,) each."""
        q = np.quantile(self.temperature, levels, axis=0)
        return {_key(lv): q[i] for i, lv in enumerate(levels)}

    def first_control(self, summary: str | None = None) -> np.ndarray:
        """The control to apply now: posterior median, mean, MAP or the risk rule.

        ``None`` (default): the problem's ``decision`` (``"median"`` unless set).
        """
        return self.control_at(0, summary)

    def control_at(self, step: int, summary: str | None = None) -> np.ndarray:
        """The summary control ``step`` steps after the plan's origin."""
        if not 0 <= step < self.controls.shape[1]:
            raise ValueError(
                f"step must lie in 0..{self.controls.shape[1] - 1}, got {step}"
            )
        if summary is None:
            summary = self.problem.decision
        if summary == "risk":
            if self.chosen is None:
                raise ValueError(
                    "this plan has no risk-aware choice: plan a problem with "
                    "decision='risk' (and a risk term)"
                )
            return np.asarray(self.controls[self.chosen, step])
        draws = self.controls[:, step, :]
        if summary == "median":
            return np.asarray(np.median(draws, axis=0))
        if summary == "mean":
            return np.asarray(draws.mean(axis=0))
        if summary == "map":
            if self.posterior.map is None:
                raise ValueError(f"{self.method} gives no MAP; use 'median' or 'mean'")
            return np.asarray(self.problem.expand(self.posterior.map)[0, step])
        raise ValueError(
            f"summary must be 'median', 'mean', 'map' or 'risk', got {summary!r}"
        )

    def to_dict(self) -> dict[str, Any]:
        """The ``plan.json`` content (lists, JSON-safe)."""
        lo, hi = self.problem.control_bounds
        diag = self.posterior.diagnostics()
        return {
            "method": self.method,
            "horizon": self.problem.horizon,
            "step": self.problem.step,
            "control_bands": {
                k: v.tolist() for k, v in self.control_quantiles().items()
            },
            "temperature_intervals": {
                k: v.tolist() for k, v in self.temperature_quantiles().items()
            },
            "setpoint": self.problem.setpoint_path.tolist(),
            "comfort_band": [b.tolist() for b in self.problem.band_path],
            "bounds": [lo.tolist(), hi.tolist()],
            "n_forward_evals": int(self.posterior.n_forward_evals),
            "wall_time_s": float(self.posterior.wall_time_s),
            "diagnostics": jsonable(diag),
            "decision": self.problem.decision,
            "applied_first_control": self.first_control().tolist(),
            "risk": None
            if self.problem.risk is None
            else jsonable(asdict(self.problem.risk)),
            "decision_info": jsonable(self.decision_info),
        }


def _key(level: float) -> str:
    return f"{level:g}"


def plan(
    problem: ControlProblem,
    method: str = "lm_ies",
    *,
    seed: int | np.random.Generator | None = None,
    n_predictive: int = 200,
    transform: str | None = None,
    **settings: Any,
) -> Plan:
    """Posterior over the control trajectory of ``problem`` with ``method``.

    Parameters
    ----------
    problem : ControlProblem
    method : {"lm_ies", "esmda", "chees", "laplace", "nuts", "random_walk", \
"nelder_mead", "lbfgs"}
    seed : int, Generator or None
        Seeds the method and the posterior predictive sampling.
    n_predictive : int
        Sampled temperature trajectories for the predictive intervals.
    transform : {"logit", "probit"} or None
        The map of the control box to free space the method works in (the
        posterior over controls is the same); None: :data:`TRANSFORMS`'s choice
        for ``method`` (the probit for ChEES), else the logit.
    **settings
        Passed to the method (``n_members``, ``n_draws``, ``max_iter``, ...).
        A sampler given none of the keywords of its
        :data:`~bayes_ccr.control.methods.SAMPLER_DEFAULTS` entry runs with
        that entry (ChEES: 16 chains until R-hat < 1.01 and ESS >= 400, at
        most 600 draws); given any of them, the method's own defaults fill
        the rest.

    Returns
    -------
    Plan
    """
    if method not in METHODS:
        raise ValueError(
            f"unknown method {method!r}; choose one of {', '.join(METHODS)}"
        )
    if transform is None:
        transform = TRANSFORMS.get(method, "logit")
    inverse = problem.to_inverse_problem(transform=transform)
    has_torch = inverse.torch_forward is not None
    if (method in TORCH_METHODS and not has_torch) or (
        method in GRADIENT_METHODS and not has_torch and inverse.forward_vjp is None
    ):
        raise ValueError(
            f"{method} needs gradients, but this model has no torch path (use a "
            "softmax gate and torch-capable experts, or a gradient-free method: "
            "lm_ies, esmda or random_walk)"
        )
    from bayes_ccr.control.risk import check_method

    defaults = SAMPLER_DEFAULTS.get(method, {})
    if not defaults.keys() & settings.keys():
        settings = {**defaults, **settings}
    check_method(method, settings, problem.risk)
    run = solver(method)
    rng = np.random.default_rng(seed)
    method_seed = int(rng.integers(2**31))
    posterior = run(inverse, seed=method_seed, **settings)
    flat = posterior.draws.reshape(-1, posterior.draws.shape[-1])
    controls = problem.expand(flat)
    pick = rng.choice(len(flat), size=n_predictive, replace=len(flat) < n_predictive)
    f = np.asarray(problem.forecast, dtype=float)
    # One forecast sample path per predictive trajectory, when there are paths.
    exog = f[rng.integers(f.shape[0], size=n_predictive)] if f.ndim == 3 else f
    temps = rollout(
        problem.model,
        problem.spec,
        problem.hist,
        exog,
        controls[pick],
        sample=True,
        seed=rng,
    ).y
    chosen, info = None, None
    if problem.decision == "risk":
        from bayes_ccr.control.decisions import choose_draw

        chosen, info = choose_draw(problem, flat, rng)
    return Plan(
        posterior=posterior,
        controls=controls,
        temperature=temps,
        problem=problem,
        chosen=chosen,
        decision_info=info,
    )
