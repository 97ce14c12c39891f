"""HMC transitions for many chains in lock-step: the metric and the leapfrog.

Used by :mod:`inference.chees`. The metric is an inverse mass matrix ``Σ = L L^T``
(dense, Ledoit-Wolf-shrunk, or diagonal) estimated from an ensemble of free-space
points; a trajectory is ``n_steps`` leapfrog steps of every chain, each step one
batched potential-and-gradient call. A chain whose energy error passes
:data:`DIVERGENCE` or whose forward fails leaves the batch, and its proposal is
rejected.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy.linalg import solve_triangular

from inference.walls import Walls, reflect_drift

Array = npt.NDArray[np.floating[Any]]

__all__ = [
    "DIVERGENCE",
    "Metric",
    "Trajectory",
    "as_cov",
    "harmonic_mean",
    "initial_step_size",
    "trajectory",
]

DIVERGENCE = 1000.0  # energy error beyond which a trajectory is divergent
_DENSE_FACTOR = 10  # dense metric only with >= 10 n_params points


# ------------------------------------------------------------------- metric
@dataclass(frozen=True)
class Metric:
    """Inverse mass matrix ``Σ = L L^T`` (dense) or ``diag(sd^2)``.

    Momenta ``p ~ N(0, Σ^{-1})``, velocity ``Σ p``, kinetic energy ``½ p^T Σ p``;
    whitened coordinates ``w = L^{-1} z`` with velocity ``L^T p``.
    """

    kind: str
    sd: Array  # diag: standard deviations
    chol: Array | None = None  # dense: L
    cov: Array | None = None  # dense: Σ

    @classmethod
    def from_cov(cls, cov: Array) -> Metric:
        if cov.ndim == 1:
            return cls("diag", np.sqrt(cov))
        return cls("dense", np.sqrt(np.diag(cov)), np.linalg.cholesky(cov), cov)

    @classmethod
    def from_samples(cls, zs: Array) -> Metric:
        """Dense (shrunk) with >= 10 n_params points, else diagonal."""
        n, p = zs.shape
        if n < 2:
            return cls("diag", np.ones(p))
        var = zs.var(0, ddof=1)
        good = np.isfinite(var) & (var > 1e-12)
        fill = float(np.median(var[good])) if np.any(good) else 1.0
        var = np.where(good, var, fill)
        if n < _DENSE_FACTOR * p or p == 1:
            return cls("diag", np.sqrt(var))
        sd = np.sqrt(var)
        x = (zs - zs.mean(0)) / sd
        corr = ledoit_wolf(x)
        cov = corr * np.outer(sd, sd)
        return cls.from_cov(0.5 * (cov + cov.T))

    def sample_momentum(self, rng: np.random.Generator, n: int) -> Array:
        xi = rng.standard_normal((n, self.sd.size))
        if self.chol is None:
            return xi / self.sd
        # L^{-T} xi has covariance (L L^T)^{-1} = Σ^{-1}
        return solve_triangular(self.chol, xi.T, lower=True, trans="T").T

    def velocity(self, mom: Array) -> Array:
        if self.cov is None:
            return mom * self.sd**2
        return mom @ self.cov

    def whiten(self, dz: Array) -> Array:
        if self.chol is None:
            return dz / self.sd
        return solve_triangular(self.chol, dz.T, lower=True).T

    def whitened_velocity(self, mom: Array) -> Array:
        if self.chol is None:
            return mom * self.sd
        return mom @ self.chol


def ledoit_wolf(x: Array) -> Array:
    """Ledoit & Wolf (2004) shrinkage of ``x^T x / n`` towards ``mean(diag) I``.

    ``x`` (n, p) is centred and standardised, so this shrinks the correlation matrix
    towards the identity, with the optimal intensity estimated from the data.
    """
    n, p = x.shape
    s = x.T @ x / n
    mu = np.trace(s) / p
    d2 = np.sum((s - mu * np.eye(p)) ** 2)
    b2_bar = (np.sum(np.sum(x**2, axis=1) ** 2) - n * np.sum(s**2)) / n**2
    shrink = 1.0 if d2 <= 0 else min(max(b2_bar, 0.0), d2) / d2
    out = shrink * mu * np.eye(p) + (1.0 - shrink) * s
    dscale = np.sqrt(np.diag(out))
    return out / np.outer(dscale, dscale)


def as_cov(init_cov: npt.ArrayLike, p: int) -> Array:
    cov = np.asarray(init_cov, dtype=float)
    if cov.shape not in ((p,), (p, p)):
        raise ValueError(
            f"init_cov must have shape ({p},) or ({p}, {p}); got {cov.shape}"
        )
    if not np.all(np.isfinite(cov)):
        raise ValueError("init_cov contains NaN or inf")
    if cov.ndim == 1:
        if np.any(cov <= 0):
            raise ValueError("init_cov variances must be > 0")
        return cov
    if not np.allclose(cov, cov.T):
        raise ValueError("init_cov must be symmetric")
    try:
        np.linalg.cholesky(cov)
    except np.linalg.LinAlgError:
        raise ValueError("init_cov must be positive definite") from None
    return cov


@dataclass
class Trajectory:
    z: Array
    p: Array
    lp: Array
    grad: Array
    log_accept: Array
    failed: npt.NDArray[np.bool_]
    diverged: npt.NDArray[np.bool_]


def trajectory(
    potential: Any,
    metric: Metric,
    z0: Array,
    lp0: Array,
    grad0: Array,
    mom0: Array,
    eps: float,
    n_steps: int,
    walls: Walls | None = None,
) -> Trajectory:
    """``n_steps`` leapfrog steps of every chain, one batched gradient call per step.

    A chain whose forward fails or whose energy error passes ``DIVERGENCE`` stops (and
    leaves the batch); its proposal is rejected. With ``walls``, the position
    updates reflect at the walls of its reflected coordinates
    (:func:`inference.walls.reflect_drift`).
    """
    reflect = walls if walls is not None and walls.any else None
    n = z0.shape[0]
    h0 = -lp0 + 0.5 * np.sum(mom0 * metric.velocity(mom0), axis=1)
    z, lp, grad = z0.copy(), lp0.copy(), grad0.copy()
    mom = mom0 + 0.5 * eps * grad0
    failed = np.zeros(n, dtype=bool)
    diverged = np.zeros(n, dtype=bool)
    alive = np.arange(n)
    for i in range(n_steps):
        if reflect is None:
            vel = metric.velocity(mom[alive])
            z[alive] += eps * vel
        else:
            z[alive], mom[alive] = reflect_drift(
                z[alive], mom[alive], eps, metric, reflect
            )
            vel = metric.velocity(mom[alive])  # |p|_Σ unchanged by reflections
        lp_a, g_a, bad_a = potential(z[alive])
        lp[alive], grad[alive] = lp_a, g_a
        # Half-step momentum: a cheap proxy for the energy, enough to catch blow-ups.
        err = -lp_a + 0.5 * np.sum(mom[alive] * vel, axis=1) - h0[alive]
        div_a = ~bad_a & ~(err < DIVERGENCE)
        failed[alive[bad_a]] = True
        diverged[alive[div_a]] = True
        mom[alive] += (eps if i < n_steps - 1 else 0.5 * eps) * g_a
        alive = alive[~(bad_a | div_a)]
        if alive.size == 0:
            break
    h1 = -lp + 0.5 * np.sum(mom * metric.velocity(mom), axis=1)
    with np.errstate(invalid="ignore"):
        delta = h1 - h0
    diverged |= ~failed & ~(delta < DIVERGENCE)
    log_accept = np.where(failed | diverged, -np.inf, np.minimum(0.0, -delta))
    return Trajectory(z, mom, lp, grad, log_accept, failed, diverged)


def initial_step_size(
    potential: Any,
    metric: Metric,
    z: Array,
    lp: Array,
    grad: Array,
    rng: np.random.Generator,
    target: float,
    walls: Walls | None = None,
) -> float:
    """Double or halve ``ε`` until one leapfrog step's harmonic-mean acceptance
    crosses ``target`` (Hoffman & Gelman 2014, Algorithm 4, over all chains)."""
    eps = 1.0
    direction = 0
    for _ in range(40):
        mom = metric.sample_momentum(rng, z.shape[0])
        res = trajectory(potential, metric, z, lp, grad, mom, eps, 1, walls)
        ok = ~(res.failed | res.diverged)
        up = harmonic_mean(np.exp(res.log_accept[ok])) > target
        if direction == 0:
            direction = 1 if up else -1
        elif (direction == 1) != up:
            break
        eps = eps * 2.0 if direction == 1 else eps / 2.0
    return eps if direction == -1 else eps / 2.0


def harmonic_mean(a: Array) -> float:
    if a.size == 0 or np.any(a <= 0):
        return 0.0
    with np.errstate(over="ignore", divide="ignore"):
        return float(1.0 / np.mean(1.0 / a))
