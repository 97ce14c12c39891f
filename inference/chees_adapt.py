"""ChEES-HMC adaptation: step size, trajectory length, metric windows, stop rule.

The rules are those of :mod:`inference.chees` (its docstring gives the paper, the
symbols and where this departs from it): dual averaging of ``log ε`` towards a
harmonic-mean acceptance, Adam ascent of the ChEES criterion in ``log T``, the
Halton jitter, the warm-up windows that re-estimate the metric, and the optional
stop rule checked every few kept iterations.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from inference.diagnostics import rank_rhat
from inference.hmc import Metric

Array = npt.NDArray[np.floating[Any]]

__all__ = [
    "TARGET_ACCEPT",
    "DualAveraging",
    "TrajectoryAdam",
    "chees_gradient",
    "converged",
    "halton",
    "metric_windows",
]

TARGET_ACCEPT = 0.651  # Beskos et al. (2013), optimal HMC acceptance; paper sec. 3.4
_LOG_UPDATE_CLIP = 0.35  # ~log(2)/2, as the paper's reference code
_ADAM_BETA2 = 0.95


def metric_windows(n_warmup: int) -> list[tuple[int, int]]:
    """Warm-up windows whose pooled states re-estimate the metric.

    ``[0.15, 0.3)`` and ``[0.3, 0.6)`` of warm-up: the second sees chains that
    already move with the first's metric, so directions the starting ensemble
    got too narrow are widened twice; the last 40 % tunes ``ε`` and ``T`` for
    the final metric. None with fewer than 20 warm-up iterations.
    """
    if n_warmup < 20:
        return []
    a, b, c = (round(f * n_warmup) for f in (0.15, 0.3, 0.6))
    return [(a, b), (b, c)]


class DualAveraging:
    """Nesterov dual averaging of ``log ε`` (Hoffman & Gelman 2014, Algorithm 5)."""

    gamma, t0, kappa = 0.05, 10.0, 0.75

    def __init__(self, eps0: float) -> None:
        self.mu = np.log(10.0 * eps0)
        self.h_bar = 0.0
        self.log_eps = np.log(eps0)
        self.log_eps_bar = np.log(eps0)
        self.t = 0

    def update(self, error: float) -> None:
        """``error`` = target - observed acceptance."""
        self.t += 1
        w = 1.0 / (self.t + self.t0)
        self.h_bar = (1.0 - w) * self.h_bar + w * error
        self.log_eps = self.mu - np.sqrt(self.t) / self.gamma * self.h_bar
        eta = self.t**-self.kappa
        self.log_eps_bar = eta * self.log_eps + (1.0 - eta) * self.log_eps_bar

    @property
    def current(self) -> float:
        return float(np.exp(self.log_eps))

    @property
    def final(self) -> float:
        return float(np.exp(self.log_eps_bar))


class TrajectoryAdam:
    """Adam (``β1 = 0``, ``β2 = 0.95``) ascent of ChEES in ``log T``, with averaging."""

    def __init__(self, t_len: float, learning_rate: float) -> None:
        self.log_t = np.log(t_len)
        self.log_t_bar = self.log_t
        self.sq = 0.0
        self.t = 0
        self.lr = learning_rate

    def update(self, grad_t: float, *, max_len: float) -> None:
        """``grad_t``: the criterion's gradient in ``T`` (already times the jitter)."""
        self.t += 1
        # Normalised by its running RMS, the gradient in T moves log T (as the
        # paper's reference code does); the gradient in log T, T times larger,
        # would feed back on its own growth while T grows.
        g = grad_t
        if np.isfinite(g):
            self.sq = _ADAM_BETA2 * self.sq + (1.0 - _ADAM_BETA2) * g**2
            scale = np.sqrt(self.sq / (1.0 - _ADAM_BETA2**self.t) + 1e-20)
            step = np.clip(self.lr * g / scale, -_LOG_UPDATE_CLIP, _LOG_UPDATE_CLIP)
            self.log_t = self.log_t + step
        # No lower clip: ceil(T / ε) >= 1 already, and dual averaging's early
        # large trial steps would otherwise ratchet T up.
        self.log_t = float(min(self.log_t, np.log(max_len)))
        w = self.t**-0.5
        self.log_t_bar = w * self.log_t + (1.0 - w) * self.log_t_bar

    @property
    def current(self) -> float:
        return float(np.exp(self.log_t))

    @property
    def final(self) -> float:
        return float(np.exp(self.log_t_bar))


def chees_gradient(
    metric: Metric,
    z: Array,
    z_prop: Array,
    mom_prop: Array,
    acc: Array,
    ok: npt.NDArray[np.bool_],
) -> float:
    """Acceptance-weighted ChEES gradient in the trajectory length (paper Eqn 7).

    Computed in whitened coordinates; failed and divergent chains get weight zero.
    """
    w = np.where(ok & (acc > 1e-4), acc, 0.0)
    if w.sum() <= 0:
        return 0.0
    x = metric.whiten(z - z.mean(0))
    safe = np.where(ok[:, None], z_prop, z)
    x_prop_mean = (w[:, None] * safe).sum(0) / w.sum()
    xp = metric.whiten(safe - x_prop_mean)
    v = metric.whitened_velocity(np.where(ok[:, None], mom_prop, 0.0))
    g = (np.sum(xp**2, 1) - np.sum(x**2, 1)) * np.sum(xp * v, 1)
    g = np.where(np.isfinite(g), g, 0.0)
    return float(np.sum(w * g) / (w.sum() + 1e-20))


def converged(draws: Array, rhat: float, ess: float) -> bool:
    """Stop rule: max rank-normalised R-hat below ``rhat`` and min bulk ESS at
    least ``ess`` over the parameters of ``draws`` (n_chains, n_draws, n_params)."""
    from inference.arviz_io import mcmc_diagnostics

    # R-hat first, vectorised (:func:`rank_rhat`, arviz's to rounding, about
    # 14 ms on 16 x 220 x 24 draws against arviz's 30-50 ms): it fails most
    # checks, and then the ESS (arviz, per parameter) is not needed.
    if draws.shape[1] < 4:  # R-hat is not defined yet (chees has >= 2 chains)
        return False
    if not np.max(rank_rhat(draws)) < rhat:
        return False
    return bool(np.min(mcmc_diagnostics(draws, ("ess_bulk",))["ess_bulk"]) >= ess)


def halton(n: int, base: int = 2) -> float:
    """The ``n``-th point (n >= 1) of the base-``base`` van der Corput sequence."""
    out, f = 0.0, 1.0 / base
    while n > 0:
        n, r = divmod(n, base)
        out += f * r
        f /= base
    return out
