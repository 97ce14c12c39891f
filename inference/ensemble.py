"""Pieces both ensemble smoothers share.

The prior ensemble, the perturbations of the data, the data mismatch they record and
the refusal of a ``log_penalty``. :func:`inference.esmda` and :func:`inference.lm_ies`
work in the free space of :class:`~inference.problem.InverseProblem` and in whitened
data space (``C_D = I``).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from inference.problem import InverseProblem

Array = npt.NDArray[np.floating[Any]]

__all__ = ["check_penalty", "data_mismatch", "perturbations", "prior_ensemble"]


def prior_ensemble(
    problem: InverseProblem, n_members: int, rng: np.random.Generator, center: bool
) -> Array:
    """Free-space prior ensemble (n_members, n_params).

    With ``center`` and a Gaussian prior without bounds, the draws are shifted so that
    their mean is exactly the prior mean (removes the sampling error of the mean, which
    otherwise dominates the error in directions the data do not inform).
    """
    z = problem.to_free(problem.sample_prior(n_members, rng))
    if center and problem.has_gaussian_prior and not problem.has_bounds:
        z = z - z.mean(0) + np.asarray(problem.prior_mean, dtype=float)
    return z


def perturbations(
    problem: InverseProblem, n_members: int, rng: np.random.Generator, center: bool
) -> Array:
    """Whitened perturbations ``N(0, I)`` (n_members, n_obs), centred if asked."""
    e = rng.standard_normal((n_members, problem.n_obs))
    if center:
        e = e - e.mean(0)
    return e


def data_mismatch(y_white: Array, d_white: Array) -> float:
    """Mean over members of ``|L^{-1}(g(x) - d)|^2 / n_obs``, from whitened arrays.

    Parameters
    ----------
    y_white : array, shape (n_members, n_obs)
        Whitened predictions ``L^{-1} g(x_j)``.
    d_white : array, shape (n_obs,)
        Whitened data ``L^{-1} d``.
    """
    return float(np.mean(np.sum((y_white - d_white) ** 2, axis=1)) / d_white.size)


def check_penalty(problem: InverseProblem, ignore: bool, method: str) -> None:
    """Refuse a problem with ``log_penalty`` unless ``ignore`` (a Gaussian update)."""
    if problem.log_penalty is not None and not ignore:
        raise ValueError(
            f"{method} is a Gaussian ensemble update and cannot use log_penalty; "
            "express the penalty as extra observations of the forward, use nuts / "
            "random_walk / nelder_mead, or pass ignore_log_penalty=True"
        )
