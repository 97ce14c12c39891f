"""Checks of what a user gives :class:`~inference.problem.InverseProblem`.

Each function validates one part (observations, noise, prior, bounds) and returns it
as float arrays, or raises a ``ValueError`` that names the argument and what to give.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

Array = npt.NDArray[np.floating[Any]]

__all__ = [
    "as_vector",
    "box",
    "cholesky",
    "gaussian_prior",
    "n_params",
    "noise",
    "observations",
]


def as_vector(value: Any, n: int, name: str) -> Array:
    """``value`` as a float vector of length ``n`` (a scalar is repeated)."""
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    if arr.shape != (n,):
        raise ValueError(
            f"{name} must be a scalar or have shape ({n},); got {arr.shape}"
        )
    return arr


def cholesky(cov: Array, name: str) -> Array:
    """Lower Cholesky factor of a covariance, checked finite, symmetric and PD."""
    if not np.all(np.isfinite(cov)):
        raise ValueError(f"{name} contains non-finite values")
    if not np.allclose(cov, cov.T, rtol=1e-10, atol=1e-12):
        raise ValueError(f"{name} must be symmetric")
    try:
        return np.linalg.cholesky(cov)
    except np.linalg.LinAlgError:
        raise ValueError(f"{name} must be positive definite") from None


def observations(value: Any) -> Array:
    """The data ``d``: a finite, non-empty 1-D float array."""
    d = np.asarray(value, dtype=float)
    if d.ndim != 1 or d.size == 0:
        raise ValueError(f"observations must be a non-empty 1-D array; got {d.shape}")
    if not np.all(np.isfinite(d)):
        raise ValueError("observations contain NaN or inf")
    return d


def noise(
    noise_std: Any, noise_cov: Any, n_obs: int
) -> tuple[bool, Array, Array | None]:
    """``(diagonal, sd, chol)`` of the noise; ``chol`` None when diagonal.

    A diagonal noise keeps no dense (n_obs, n_obs) factor: a kept problem would carry
    it.
    """
    if (noise_std is None) == (noise_cov is None):
        raise ValueError("give exactly one of noise_std or noise_cov")
    if noise_std is not None:
        sd = as_vector(noise_std, n_obs, "noise_std")
        if not np.all(np.isfinite(sd)) or np.any(sd <= 0):
            raise ValueError("noise_std must be finite and > 0")
        return True, sd, None
    cov = np.asarray(noise_cov, dtype=float)
    if cov.shape != (n_obs, n_obs):
        raise ValueError(
            f"noise_cov must have shape ({n_obs}, {n_obs}); got {cov.shape}"
        )
    chol = cholesky(cov, "noise_cov")
    return False, np.sqrt(np.diag(cov)), chol


def n_params(*values: Any) -> int:
    """The dimension, from the first of ``values`` given as an array."""
    for value in values:
        if value is None:
            continue
        arr = np.asarray(value, dtype=float)
        if arr.ndim >= 1:
            if arr.shape[0] == 0:
                break
            return int(arr.shape[0])
    raise ValueError("cannot tell n_params: give prior_mean or lower/upper as arrays")


def gaussian_prior(
    prior_mean: Any, prior_std: Any, prior_cov: Any, n: int
) -> tuple[Array | None, Array, Array | None]:
    """``(mean, sd, chol)`` of the Gaussian prior; ``mean`` None without one.

    ``chol`` is None for independent priors (``prior_std``); without a Gaussian prior
    ``sd`` is ones (unused).
    """
    if prior_mean is None:
        if prior_std is not None or prior_cov is not None:
            raise ValueError("prior_std / prior_cov given without prior_mean")
        return None, np.ones(n), None
    mean = as_vector(prior_mean, n, "prior_mean")
    if not np.all(np.isfinite(mean)):
        raise ValueError("prior_mean contains NaN or inf")
    if (prior_std is None) == (prior_cov is None):
        raise ValueError("prior_mean needs exactly one of prior_std or prior_cov")
    if prior_std is not None:
        sd = as_vector(prior_std, n, "prior_std")
        if not np.all(np.isfinite(sd)) or np.any(sd <= 0):
            raise ValueError("prior_std must be finite and > 0")
        return mean, sd, None
    cov = np.asarray(prior_cov, dtype=float)
    if cov.shape != (n, n):
        raise ValueError(f"prior_cov must have shape ({n}, {n}); got {cov.shape}")
    chol = cholesky(cov, "prior_cov")
    return mean, np.sqrt(np.diag(cov)), chol


def box(lower: Any, upper: Any, n: int, has_gaussian: bool) -> tuple[Array, Array]:
    """``(lo, hi)`` bounds with ``-inf`` / ``inf`` where unbounded.

    Without a Gaussian prior the prior is uniform on the box, so both bounds must
    then be finite everywhere.
    """
    lo = np.full(n, -np.inf) if lower is None else as_vector(lower, n, "lower")
    hi = np.full(n, np.inf) if upper is None else as_vector(upper, n, "upper")
    if np.any(np.isnan(lo)) or np.any(np.isnan(hi)):
        raise ValueError("lower / upper contain NaN (use -inf / inf for no bound)")
    if np.any(lo == np.inf) or np.any(hi == -np.inf):
        raise ValueError("lower must be < inf and upper > -inf")
    bad = np.flatnonzero(lo >= hi)
    if bad.size:
        raise ValueError(
            f"lower must be < upper; violated for parameters {bad.tolist()}"
        )
    if not has_gaussian and not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        missing = np.flatnonzero(~(np.isfinite(lo) & np.isfinite(hi)))
        raise ValueError(
            "without prior_mean the prior is uniform on the box, so lower and upper "
            f"must be finite; parameters {missing.tolist()} are unbounded"
        )
    return lo, hi
