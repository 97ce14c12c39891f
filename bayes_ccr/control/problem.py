"""The control problem: which heat-pump signals track the setpoint, at what cost?

``ControlProblem`` declares the horizon, the setpoint, the comfort band, the
price and the weights; :meth:`ControlProblem.to_inverse_problem` turns it into
an :class:`inference.InverseProblem` over the control trajectory, so any
inverse method gives a posterior over controls.

The posterior over the controls is the one of :mod:`bayes_ccr.control.objective`
(tracking, comfort band, energy cost, smoothness, guard), every term a
residual with a pseudo-observation and a noise.

The controls are piecewise constant over ``blocking`` steps (move blocking), so
the posterior's dimension, horizon / blocking × n_controls, stays within what an
ensemble can resolve.

With ``risk`` (a :class:`~bayes_ccr.control.risk.RiskSpec`) setpoint tracking
gives way to a chance constraint or the CVaR of discomfort over S scenario rollouts
(weather sample paths × model noise draws), one rollout call for the members
× (S + 1) rows (the mean path first); see :mod:`bayes_ccr.control.risk` for
the posterior this defines. ``decision`` names the rule that picks the applied
control from the posterior (median, mean, MAP or the risk-aware choice).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from bayes_ccr.control.lags import LagSpec
from bayes_ccr.control.objective import (
    NP,
    ControlWeights,
    TorchOps,
    band_excess,
    control_moves,
    energy_residual,
    schedules,
    step_hours,
)
from bayes_ccr.control.records import CONTROL_STEP
from bayes_ccr.control.risk import check_decision
from bayes_ccr.control.rollout import History, rollout, rollout_torch

__all__ = ["ControlProblem", "ControlWeights"]


@dataclass(frozen=True)
class ControlProblem:
    """A finite-horizon control problem over a fitted dynamic forward model.

    Parameters
    ----------
    model : DynamicModel (or an object with ``predict_dist`` and a ``spec``)
    forecast : array (n_steps, E) or (n_samples, n_steps, E)
        Exogenous inputs over at least ``horizon`` steps in ``model.spec.exogenous``
        order: one deterministic path, or sample paths (their mean drives the
        planning rollout; the paths feed the posterior predictive).
    setpoint : float or array (horizon,)
        Room temperature setpoint per step (°C).
    bounds : (lower, upper)
        Physical limits of each control (scalars or per control), e.g. (0, P_max).
    horizon : int
        Steps planned ahead (96 = 24 h at 15 min).
    step : str
        Step length, for energy in kWh (``"15min"``).
    comfort_band : (below, above) or (lower array, upper array)
        Offsets from the setpoint in K (scalars), or absolute bounds per step.
    price : float or array (horizon,)
        Electricity price per kWh; may be negative (a spot price that pays for
        consumption, see the module docstring).
    weights : ControlWeights
    blocking : int or None
        Steps per control block (must divide the horizon); None = every step.
    history : History
        Measured past at the origin (last targets and controls).
    risk : RiskSpec or None
        A chance constraint or CVaR term over scenario rollouts in place of the
        comfort terms (:mod:`bayes_ccr.control.risk`); None: the mean rollout.
    decision : {"median", "mean", "map", "risk"}
        The rule that picks the applied control from the posterior
        (:meth:`bayes_ccr.control.planning.Plan.first_control`); ``"risk"``
        needs ``risk``.
    """

    model: Any
    forecast: Any
    setpoint: Any
    bounds: tuple[Any, Any]
    horizon: int = 96
    step: str = CONTROL_STEP
    comfort_band: tuple[Any, Any] = (-1.0, 1.0)
    price: Any = 0.2
    weights: ControlWeights = field(default_factory=ControlWeights)
    blocking: int | None = None
    history: History | None = None
    risk: Any = None
    decision: str = "median"
    _cache: dict[str, Any] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        spec = self.spec
        h = self.horizon
        if int(h) != h or h < 1:
            raise ValueError(f"horizon must be a positive integer, got {h}")
        blk = 1 if self.blocking is None else self.blocking
        if int(blk) != blk or blk < 1:
            raise ValueError(f"blocking must be a positive integer or None, got {blk}")
        if h % blk:
            raise ValueError(f"blocking {blk} does not divide the horizon {h}")
        f = np.asarray(self.forecast, dtype=float)
        if f.ndim not in (2, 3) or f.shape[-1] != spec.n_exogenous:
            raise ValueError(
                f"forecast must be (n_steps, {spec.n_exogenous}) or "
                f"(n_samples, n_steps, {spec.n_exogenous}); got shape {f.shape}"
            )
        if f.shape[-2] < h:
            raise ValueError(
                f"the horizon ({h} steps) is longer than the forecast "
                f"({f.shape[-2]} steps)"
            )
        if not np.all(np.isfinite(f)):
            raise ValueError("forecast contains NaN or inf")
        lo = np.broadcast_to(np.asarray(self.bounds[0], float), (spec.n_controls,))
        hi = np.broadcast_to(np.asarray(self.bounds[1], float), (spec.n_controls,))
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            raise ValueError("control bounds must be finite")
        if np.any(lo >= hi):
            raise ValueError(f"infeasible control bounds: lower {lo} >= upper {hi}")
        if np.any(lo < 0):
            raise ValueError("control bounds must be >= 0 (electrical power)")
        if self.history is None:
            raise ValueError("history is required: the measured past at the origin")
        self.history.check(spec)
        sp, (lo_t, hi_t), price = schedules(
            self.setpoint, self.comfort_band, self.price, h
        )
        dt = step_hours(self.step)
        check_decision(
            self.decision,
            self.risk,
            needs="a risk term (risk=RiskSpec(...)): it picks the draw that "
            "keeps the chance constraint or CVaR",
        )
        cache = {
            "lo": lo.copy(),
            "hi": hi.copy(),
            "setpoint": sp,
            "band": (lo_t, hi_t),
            "price": price,
            "dt": dt,
            "forecast_mean": f.mean(axis=0) if f.ndim == 3 else f,
        }
        object.__setattr__(self, "_cache", cache)

    # ---------------------------------------------------------------- shapes
    @property
    def hist(self) -> History:
        """The measured past (validated on construction, never None)."""
        assert self.history is not None
        return self.history

    @property
    def spec(self) -> LagSpec:
        """The model's LagSpec."""
        return self.model.spec

    @property
    def n_blocks(self) -> int:
        """Number of control blocks over the horizon."""
        return self.horizon // (self.blocking or 1)

    @property
    def n_params(self) -> int:
        """Dimension of the control posterior: n_blocks × n_controls."""
        return self.n_blocks * self.spec.n_controls

    @property
    def setpoint_path(self) -> np.ndarray:
        """Setpoint per step (horizon,)."""
        return self._cache["setpoint"]

    @property
    def band_path(self) -> tuple[np.ndarray, np.ndarray]:
        """Comfort band (lower, upper) per step."""
        return self._cache["band"]

    @property
    def price_path(self) -> np.ndarray:
        """Price per step (horizon,)."""
        return self._cache["price"]

    @property
    def step_hours(self) -> float:
        """Step length in hours."""
        return self._cache["dt"]

    @property
    def control_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Per-control (lower, upper)."""
        return self._cache["lo"], self._cache["hi"]

    def expand(self, theta: npt.ArrayLike) -> np.ndarray:
        """Block parameters (n, n_params) -> per-step controls (n, horizon, C)."""
        th = np.asarray(theta, dtype=float)
        if th.ndim == 1:
            th = th[None]
        if th.shape[1] != self.n_params:
            raise ValueError(
                f"theta must have {self.n_params} columns, got {th.shape[1]}"
            )
        blocks = th.reshape(th.shape[0], self.n_blocks, self.spec.n_controls)
        return np.repeat(blocks, self.blocking or 1, axis=1)

    def _expand_torch(self, theta: Any) -> Any:
        blocks = theta.reshape(theta.shape[0], self.n_blocks, self.spec.n_controls)
        return blocks.repeat_interleave(self.blocking or 1, dim=1)

    # ------------------------------------------------------------- posterior
    def _nominal_variance(self) -> np.ndarray:
        lo, hi = self.control_bounds
        mid = np.broadcast_to(0.5 * (lo + hi), (1, self.horizon, self.spec.n_controls))
        res = rollout(
            self.model,
            self.spec,
            self.hist,
            self._cache["forecast_mean"],
            mid,
            sample=False,
        )
        assert res.var is not None
        var = res.var[0]
        bad = ~np.isfinite(var)
        if bad.any():
            # The nominal path diverged (the model extrapolates without bound):
            # from there on, the largest variance seen before stands in.
            good = var[~bad]
            var = np.where(bad, good.max() if good.size else 0.0, var)
        return var

    def _tracking_std(self) -> np.ndarray:
        w = self.weights
        key = "tracking_std"
        if key not in self._cache:
            var = w.comfort_std**2 + (
                self._nominal_variance() if w.model_variance else 0.0
            )
            self._cache[key] = np.sqrt(var)
        return self._cache[key]

    def _guard_scale(self) -> tuple[np.ndarray, np.ndarray]:
        # Only the inputs the controls move (controls and lagged temperatures):
        # a forecast colder than the training data is no plan's fault.
        e = self.spec.n_exogenous
        lo, hi = self.model.training_range()
        span = np.where(hi > lo, hi - lo, 1.0)
        return lo[e:], span[e:]

    def scenarios(self) -> Any:
        """The fixed scenarios of the risk term (drawn once, then cached)."""
        if self.risk is None:
            raise ValueError("this problem has no risk term, hence no scenarios")
        if "scenarios" not in self._cache:
            from bayes_ccr.control.risk import make_scenarios

            self._cache["scenarios"] = make_scenarios(self)
        return self._cache["scenarios"]

    def _plain_parts(self) -> list[tuple[str, int]]:
        h, w = self.horizon, self.weights
        parts = [("temperature", h), ("band", h), ("energy", h)]
        if w.smoothness > 0:
            parts.append(("smoothness", self.n_params))
        if w.guard > 0:
            parts.append(("guard", h))
        return parts

    def plain_layout(self) -> dict[str, slice]:
        """Where each term would sit without a risk term (the mean path's rows)."""
        return _slices(self._plain_parts())

    def residual_layout(self) -> dict[str, slice]:
        """Where each term sits in the forward output."""
        parts = self._plain_parts()
        if self.risk is not None:
            # The risk term replaces setpoint tracking (unless it is kept); the
            # mean path's comfort band stays, alone beyond the risk's lead steps.
            drop = set() if self.risk.tracking else {"temperature"}
            parts = [p for p in parts if p[0] not in drop]
            parts += self.risk.layout(self.horizon)
        return _slices(parts)

    def _residuals(self, T: Any, U: Any, feats: Any, theta: Any, xp: Any) -> Any:
        """Forward output rows from mean temperatures, controls and features."""
        w = self.weights
        lo_t, hi_t = (xp.asarray(a) for a in self.band_path)
        parts = [T, band_excess(T, lo_t, hi_t, xp)]
        coef, sign, p_max = self._energy_terms()
        # P where the price is >= 0, P_max - P where it is negative (module doc).
        head = U.sum(-1) * xp.asarray(sign) + xp.asarray(p_max * (sign < 0))
        parts.append(xp.asarray(coef) * xp.sqrt(xp.clip(head, 0.0)))
        if w.smoothness > 0:
            prev = xp.asarray(
                self.hist.u[-1] if self.spec.u_lags else self.control_bounds[0]
            )
            blocks = theta.reshape(theta.shape[0], self.n_blocks, self.spec.n_controls)
            moves = control_moves(blocks, prev, xp)
            parts.append(np.sqrt(w.smoothness) * moves.reshape(theta.shape[0], -1))
        if w.guard > 0:
            glo, gspan = (xp.asarray(a) for a in self._guard_scale())
            z = (feats[..., self.spec.n_exogenous :] - glo) / gspan
            # Outside the training range [0, 1] in units of that range.
            parts.append(np.sqrt(w.guard) * band_excess(z, 0.0, 1.0, xp).sum(-1))
        return xp.cat(parts, 1)

    def _energy_terms(self) -> tuple[np.ndarray, np.ndarray, float]:
        """Per-step residual coefficient sqrt(2 w |price| dt), price sign, P_max."""
        coef, sign = energy_residual(self.weights, self.price_path, self.step_hours)
        return coef, sign, float(self.control_bounds[1].sum())

    def energy_offset(self) -> float:
        """The constant the energy residuals leave out: ½ Σ r² + offset = w·cost.

        ``-w_E Σ_t |price_t| P_max Δt`` over the negative-price steps (module
        docstring); 0 when no price is negative.
        """
        coef, sign, p_max = self._energy_terms()
        return float(-0.5 * (coef**2 * (sign < 0)).sum() * p_max)

    def forward(self, theta: npt.ArrayLike) -> np.ndarray:
        """Batched forward (n_members, n_params) -> (n_members, n_obs), numpy."""
        th = np.asarray(theta, dtype=float)
        if th.ndim == 1:
            th = th[None]
        U = self.expand(th)
        exog, innov, k = self._rows(th.shape[0])
        res = rollout(
            self.model,
            self.spec,
            self.hist,
            exog,
            np.repeat(U, k, axis=0) if k > 1 else U,
            sample=False,
            with_var=False,
            innovations=innov,
        )
        return np.asarray(self._assemble(res.y, U, res.features, th, NP))

    def _rows(self, n: int) -> tuple[np.ndarray, np.ndarray | None, int]:
        """Rollout rows per member: the mean path, then the S scenarios.

        Returns the exogenous inputs and innovations of all n·k rows (member
        by member) and k = S + 1 (k = 1 and no innovations without a risk term).
        """
        mean = self._cache["forecast_mean"]
        if self.risk is None:
            return mean, None, 1
        sc = self.scenarios()
        h = self.horizon
        exog = np.concatenate([mean[None, :h], sc.exog])
        innov = np.vstack([np.zeros((1, h)), sc.innovations])
        return np.tile(exog, (n, 1, 1)), np.tile(innov, (n, 1)), sc.n + 1

    def _assemble(self, T: Any, U: Any, feats: Any, theta: Any, xp: Any) -> Any:
        """Forward rows from the rollout of all rows (see :meth:`_rows`)."""
        if self.risk is None:
            return self._residuals(T, U, feats, theta, xp)
        from bayes_ccr.control.risk import risk_residuals

        n, k = theta.shape[0], self.scenarios().n + 1
        base = self._residuals(T[0::k], U, feats[0::k], theta, xp)
        plain, start, cols = self._plain_parts(), 0, []
        keep = self.residual_layout()
        for name, size in plain:
            if name in keep:
                cols.append(base[:, start : start + size])
            start += size
        T_sc = T.reshape(n, k, self.horizon)[:, 1:]
        return xp.cat([*cols, risk_residuals(self, T_sc)], 1)

    def lean_predictor(self) -> Any:
        """The model's predictor with ``mean_and_grad``, or None (no adjoint).

        ``model.lean()`` when it gives one, else the model itself when it has
        ``mean_and_grad``. Asked each time, not kept: the estimator caches its
        lean form and rebuilds it after a refit, as ``rollout`` sees it.
        """
        pred = None
        lean = getattr(self.model, "lean", None)
        if lean is not None:
            try:
                pred = lean()
            except NotImplementedError:  # e.g. an estimator without a lean form
                pred = None
        if pred is None or not hasattr(pred, "mean_and_grad"):
            pred = self.model if hasattr(self.model, "mean_and_grad") else None
        return pred

    def forward_vjp(
        self, theta: npt.ArrayLike, *, predictor: Any = None
    ) -> tuple[np.ndarray, Callable[[npt.ArrayLike], np.ndarray]]:
        """:meth:`forward` with its vector-Jacobian product, in numpy.

        Parameters
        ----------
        theta : array (n_members, n_params)
            Block controls in the bounded space.
        predictor : object with ``mean_and_grad``, optional
            Default :meth:`lean_predictor`.

        Returns
        -------
        Y : ndarray (n_members, n_obs)
            Equal to ``forward(theta)``.
        vjp : callable ``vjp(G) -> dtheta``
            ``G`` (n_members, n_obs) -> ``dtheta[i] = G[i] @ dY[i]/dtheta[i]``,
            (n_members, n_params). Rows of diverged members are NaN. The energy
            term's derivative uses the torch path's floor, d sqrt(P + 1e-12)
            (of P_max - P at a negative price).
        """
        from bayes_ccr.control.adjoint import problem_vjp

        return problem_vjp(self, theta, predictor=predictor)

    def torch_forward(self, theta: Any) -> Any:
        """The same forward in torch, differentiable in ``theta``."""
        import torch

        U = self._expand_torch(theta)
        exog, innov, k = self._rows(theta.shape[0])
        T, _, feats = rollout_torch(
            self.model,
            self.spec,
            self.hist,
            exog,
            U.repeat_interleave(k, dim=0) if k > 1 else U,
            return_features=True,
            innovations=innov,
        )
        return self._assemble(T, U, feats, theta, TorchOps(torch))

    def observations(self) -> np.ndarray:
        """Pseudo-observations: the setpoint, then zeros for every penalty term."""
        n_obs = self.residual_layout()
        total = max(s.stop for s in n_obs.values())
        d = np.zeros(total)
        if "temperature" in n_obs:
            d[n_obs["temperature"]] = self.setpoint_path
        return d

    def noise_std(self) -> np.ndarray:
        """Per-residual noise: tracking std, band softness, then ones."""
        layout = self.residual_layout()
        sd = np.ones(max(s.stop for s in layout.values()))
        if "temperature" in layout:
            sd[layout["temperature"]] = self._tracking_std()
        if "band" in layout:
            sd[layout["band"]] = self.weights.band_std
        if self.risk is not None:
            from bayes_ccr.control.risk import risk_noise

            names = [name for name in layout if name.startswith("risk")]
            start, stop = layout[names[0]].start, layout[names[-1]].stop
            sd[start:stop] = risk_noise(self)
        return sd

    def to_inverse_problem(self, *, transform: str = "logit") -> Any:
        """The equivalent :class:`inference.InverseProblem` over block controls.

        ``transform`` ("logit" or "probit") maps the box of each block control
        to free space (:mod:`inference.transforms`); the posterior over controls
        is the same, its free-space shape is not (``plan`` picks per method).
        """
        from inference.problem import InverseProblem

        lo, hi = self.control_bounds
        torch_fwd = (
            self.torch_forward if getattr(self.model, "supports_torch", False) else None
        )
        return InverseProblem(
            forward=self.forward,
            observations=self.observations(),
            noise_std=self.noise_std(),
            lower=np.tile(lo, self.n_blocks),
            upper=np.tile(hi, self.n_blocks),
            torch_forward=torch_fwd,
            forward_vjp=self.forward_vjp if self.lean_predictor() is not None else None,
            transform=transform,
        )

    def energy_kwh(self, theta: npt.ArrayLike) -> np.ndarray:
        """Planned electrical energy per member (kWh) over the horizon."""
        return self.expand(theta).sum(axis=(1, 2)) * self.step_hours

    def energy_cost(self, theta: npt.ArrayLike) -> np.ndarray:
        """Planned energy cost per member over the horizon."""
        U = self.expand(theta).sum(axis=2)
        return (U * self.price_path * self.step_hours).sum(axis=1)


def _slices(parts: list[tuple[str, int]]) -> dict[str, slice]:
    """Consecutive slices for (name, size) parts."""
    out, start = {}, 0
    for name, n in parts:
        out[name] = slice(start, start + n)
        start += n
    return out
