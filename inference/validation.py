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
    "gaussian",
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


def gaussian(std: Any, cov: Any, n: int, name: str) -> tuple[Array, Array | None]:
    """``(sd, chol)`` of a zero-mean Gaussian given by ``std`` or by ``cov``.

    ``name`` is the prefix of the two arguments (``"noise"``, ``"prior"``) for the
    messages. ``chol`` is None when given by standard deviations: no dense (n, n)
    factor is made (a kept problem would carry it).
    """
    if std is not None:
        sd = as_vector(std, n, f"{name}_std")
        if not np.all(np.isfinite(sd)) or np.any(sd <= 0):
            raise ValueError(f"{name}_std must be finite and > 0")
        return sd, None
    full = np.asarray(cov, dtype=float)
    if full.shape != (n, n):
        raise ValueError(f"{name}_cov must have shape ({n}, {n}); got {full.shape}")
    chol = cholesky(full, f"{name}_cov")
    return np.sqrt(np.diag(full)), chol


def noise(
    noise_std: Any, noise_cov: Any, n_obs: int
) -> tuple[bool, Array, Array | None]:
    """``(diagonal, sd, chol)`` of the noise; ``chol`` None when diagonal."""
    if (noise_std is None) == (noise_cov is None):
        raise ValueError("give exactly one of noise_std or noise_cov")
    sd, chol = gaussian(noise_std, noise_cov, n_obs, "noise")
    return chol is None, sd, chol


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
    sd, chol = gaussian(prior_std, prior_cov, n, "prior")
    return mean, sd, chol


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
