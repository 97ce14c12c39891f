"""The control objective's weights and terms, written once for every controller.

The posterior (bounded controls, uniform prior inside the bounds) is

    p(u | setpoint) ∝ exp(-½ Σ_t (T_t(u) - s_t)² / (σ_track² + v_t)      tracking
                           -½ Σ_t (band_t(T_t(u)) / σ_band)²             comfort band
                           - w_E Σ_t price_t · P_t(u) · Δt               energy cost
                           -½ w_S Σ_t (u_t - u_{t-1})²                   smoothness
                           -½ w_G Σ_t out_t(u)²)                         guard

with T(u) the mean rollout of the forward model, v_t the model's predictive
variance along a nominal rollout (so far-ahead steps, where the model knows
less, constrain the controls less), band_t the distance outside the comfort
band, and out_t how far the inputs the controls move (controls and lagged
temperatures; not the weather) leave the training range, in units of that
range. Every term is written as a residual with a unit-noise
pseudo-observation, so the Gaussian ensemble smoothers (which take no
``log_penalty``) optimise exactly the same posterior as MCMC: the energy term,
linear in P, is the residual sqrt(2 w_E price_t Δt P_t), which is real because
P >= 0. A negative price (a spot market paying for consumption) uses
0 <= P <= P_max: price·P = |price|·(P_max - P) - |price|·P_max, so its residual
is sqrt(2 w_E |price_t| Δt (P_max - P_t)) and the rest is a constant
(:meth:`~bayes_ccr.control.problem.ControlProblem.energy_offset`), which
leaves the posterior unchanged.

CCR-MPC's :class:`~bayes_ccr.control.problem.ControlProblem` writes each term
as a residual (numpy or torch, through the small array shims here); the oracle
(:mod:`bayes_ccr.control.oracle`) sums the same terms in closed form on the
plant's exact model. The functions below are the terms' one definition:
:func:`band_excess` (band_t), :func:`energy_weight` (w_E price_t Δt) and its
residual form :func:`energy_residual`, :func:`control_moves` (u_t - u_{t-1}).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
import pandas as pd

__all__ = [
    "NP",
    "ControlWeights",
    "TorchOps",
    "band_excess",
    "band_slope",
    "control_moves",
    "energy_residual",
    "energy_weight",
    "schedules",
    "step_hours",
]


@dataclass(frozen=True)
class ControlWeights:
    """Weights of the control objective (see :mod:`bayes_ccr.control.problem`).

    Parameters
    ----------
    comfort_std : float
        σ_track in K: how far from the setpoint is "acceptable". Smaller is a
        tighter comfort weight.
    band_std : float
        σ_band in K: softness of the comfort-band walls.
    energy : float
        w_E, weight on the energy cost (per unit of currency).
    smoothness : float
        w_S in 1/kW², weight on squared control moves between blocks.
    guard : float
        w_G, weight of the extrapolation guard (0 = off).
    model_variance : bool
        Add the model's predictive variance v_t to σ_track² per step.
    """

    comfort_std: float = 0.5
    band_std: float = 0.2
    energy: float = 1.0
    smoothness: float = 0.0
    guard: float = 0.0
    model_variance: bool = True

    def __post_init__(self) -> None:
        for name in ("comfort_std", "band_std"):
            if not getattr(self, name) > 0:
                raise ValueError(
                    f"weights.{name} must be positive, got {getattr(self, name)}"
                )
        for name in ("energy", "smoothness", "guard"):
            v = getattr(self, name)
            if not (v >= 0 and np.isfinite(v)):
                raise ValueError(f"weights.{name} must be finite and >= 0, got {v}")


def step_hours(step: Any) -> float:
    """Length of a control step like ``"15min"`` in hours (Δt), validated."""
    try:
        td = pd.Timedelta(step)
    except ValueError as exc:
        raise ValueError(f"step {step!r} is not a time step like '15min'") from exc
    if td <= pd.Timedelta(0):
        raise ValueError(f"step must be positive, got {step!r}")
    return td.total_seconds() / 3600.0


def _per_step(value: Any, horizon: int, name: str) -> np.ndarray:
    a = np.asarray(value, dtype=float)
    if a.ndim == 0:
        a = np.full(horizon, float(a))
    if a.ndim != 1 or a.shape[0] < horizon:
        raise ValueError(
            f"{name} must be a scalar or cover the horizon ({horizon} steps); "
            f"got shape {np.shape(value)}"
        )
    a = a[:horizon]
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} contains NaN or inf")
    return a


def schedules(
    setpoint: Any, comfort_band: tuple[Any, Any], price: Any, horizon: int
) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray], np.ndarray]:
    """The objective's per-step inputs over ``horizon``, validated.

    Parameters
    ----------
    setpoint : float or array
    comfort_band : (below, above) offsets from the setpoint (scalars), or
        (lower, upper) arrays of absolute bounds
    price : float or array
    horizon : int

    Returns
    -------
    setpoint, (lower, upper), price : arrays (horizon,)
    """
    sp = _per_step(setpoint, horizon, "setpoint")
    band_lo, band_hi = comfort_band
    if np.ndim(band_lo) == 0 and np.ndim(band_hi) == 0:
        if not band_lo <= 0 <= band_hi:
            raise ValueError("comfort_band offsets must satisfy below <= 0 <= above")
        lo_t, hi_t = sp + float(band_lo), sp + float(band_hi)
    else:
        lo_t = _per_step(band_lo, horizon, "comfort_band lower")
        hi_t = _per_step(band_hi, horizon, "comfort_band upper")
        if np.any(lo_t > hi_t):
            raise ValueError("comfort band lower bound above upper bound")
    return sp, (lo_t, hi_t), _per_step(price, horizon, "price")


class _NPOps:
    """numpy spellings of the few array operations the residuals need."""

    @staticmethod
    def asarray(a: Any) -> Any:
        return np.asarray(a, dtype=float)

    @staticmethod
    def relu(a: Any) -> Any:
        return np.maximum(a, 0.0)

    @staticmethod
    def sqrt(a: Any) -> Any:
        return np.sqrt(a)

    @staticmethod
    def clip(a: Any, lo: float) -> Any:
        return np.maximum(a, lo)

    @staticmethod
    def cat(parts: list[Any], axis: int) -> Any:
        return np.concatenate(parts, axis=axis)


class TorchOps:
    """torch spellings of the same operations."""

    def __init__(self, torch: Any) -> None:
        self.t = torch

    def asarray(self, a: Any) -> Any:
        return self.t.as_tensor(np.asarray(a, dtype=float), dtype=self.t.float64)

    def relu(self, a: Any) -> Any:
        return self.t.relu(a)

    def sqrt(self, a: Any) -> Any:
        # sqrt'(0) is infinite; a tiny floor keeps gradients finite at P = 0.
        return self.t.sqrt(a + 1e-12)

    def clip(self, a: Any, lo: float) -> Any:
        return self.t.clamp(a, min=lo)

    def cat(self, parts: list[Any], axis: int) -> Any:
        return self.t.cat(parts, dim=axis)


#: The numpy shim.
NP = _NPOps()


def band_excess(T: Any, lower: Any, upper: Any, xp: Any = NP) -> Any:
    """K outside the comfort band: relu(lower - T) + relu(T - upper)."""
    return xp.relu(lower - T) + xp.relu(T - upper)


def band_slope(T: np.ndarray, lower: npt.ArrayLike, upper: npt.ArrayLike) -> np.ndarray:
    """d :func:`band_excess` / dT in numpy, with relu'(0) = 0 as torch's."""
    return ((T - upper) > 0).astype(float) - ((lower - T) > 0)


def energy_weight(weights: ControlWeights, price: Any, dt: float) -> Any:
    """w_E · price_t · Δt: the energy term per kW held over each step."""
    return weights.energy * price * dt


def energy_residual(
    weights: ControlWeights, price: np.ndarray, dt: float
) -> tuple[np.ndarray, np.ndarray]:
    """The energy term's residual form: coefficient and price sign per step.

    ½ coef² = |:func:`energy_weight`|, so ½ (coef sqrt(P))² is the energy cost
    at a price >= 0, and ½ (coef sqrt(P_max - P))² that cost plus a constant at
    a negative one (module docstring).
    """
    coef = np.sqrt(2.0 * np.abs(energy_weight(weights, price, dt)))
    return coef, np.where(price < 0, -1.0, 1.0)


def control_moves(blocks: Any, previous: Any, xp: Any = NP) -> Any:
    """Moves of block controls (n, n_blocks, C): the first from ``previous``."""
    first = blocks[:, :1] - previous
    return xp.cat([first, blocks[:, 1:] - blocks[:, :-1]], 1)
