"""ES-MDA: the ensemble smoother with multiple data assimilation.

Emerick & Reynolds (2013, Computers & Geosciences 55:3-15). The same data are
assimilated ``n_assimilations`` times with the noise covariance inflated by ``alpha_a``,
where ``sum_a 1 / alpha_a = 1``; in the linear-Gaussian case with an infinite ensemble
this reproduces the exact posterior.

Work per assimilation: one batched forward call with the whole ensemble, perturbed
observations ``d + sqrt(alpha_a) e`` with ``e ~ N(0, C_D)``, and the update
``z_j <- z_j + K (d_j - g(x_j))`` with the ensemble gain
``K = C_ZD (C_DD + alpha_a C_D)^{-1}`` (Emerick 2013, Eqn 3), computed in whitened data
space with a truncated SVD (:func:`inference.linalg.gain`).

Departures from the paper
-------------------------
* With bounds, the ensemble lives in the free space of :class:`InverseProblem`: the
  prior ensemble is drawn from the bounded prior (truncated Gaussian or uniform) and
  mapped through the bijection, so the smoother's Gaussian prior is the empirical
  Gaussian of that transformed ensemble. Its result is exact only for linear-Gaussian
  problems without bounds.
* After the last assimilation the forward is called once more, to record the final
  data mismatch and reject members whose final forward is not finite.
* Optional covariance localisation (:class:`inference.linalg.Localization`): ``C_ZD``
  and ``C_DD`` are tapered elementwise before the gain is formed.
* By default the observation perturbations are centred to zero mean, and a Gaussian
  prior ensemble (no bounds) is centred on the prior mean.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import numpy.typing as npt

from inference._common import SeedLike, as_rng, blas_limit, evaluate_and_drop
from inference.ensemble import (
    check_penalty,
    data_mismatch,
    perturbations,
    prior_ensemble,
)
from inference.linalg import (
    Localization,
    anomalies,
    as_localization,
    gain,
    localized_gain,
)
from inference.posterior import Posterior
from inference.problem import InverseProblem

Array = npt.NDArray[np.floating[Any]]


def inflation_factors(
    n_assimilations: int = 4, alphas: npt.ArrayLike | None = None
) -> Array:
    """Validated ES-MDA inflation factors (their inverses sum to one).

    ``alphas=None`` gives ``n_assimilations`` equal factors ``alpha = n_assimilations``.
    """
    if alphas is None:
        if int(n_assimilations) != n_assimilations or n_assimilations < 1:
            raise ValueError(
                f"n_assimilations must be a positive int; got {n_assimilations}"
            )
        return np.full(int(n_assimilations), float(n_assimilations))
    a = np.asarray(alphas, dtype=float).reshape(-1)
    if a.size == 0 or not np.all(np.isfinite(a)) or np.any(a <= 0):
        raise ValueError("alphas must be a non-empty sequence of positive numbers")
    if not np.isclose(np.sum(1 / a), 1.0, rtol=0, atol=1e-8):
        raise ValueError(
            f"the inverses of alphas must sum to 1; they sum to {np.sum(1 / a)}"
        )
    return a


def esmda(
    problem: InverseProblem,
    n_members: int = 100,
    n_assimilations: int = 4,
    alphas: npt.ArrayLike | None = None,
    localization: Localization | npt.ArrayLike | None = None,
    seed: SeedLike = None,
    *,
    truncation: float = 1.0,
    center: bool = True,
    blas_threads: int | None = 1,
    ignore_log_penalty: bool = False,
) -> Posterior:
    """Run ES-MDA and return the final ensemble as a :class:`Posterior`.

    Parameters
    ----------
    problem : InverseProblem
    n_members : int
        Ensemble size.
    n_assimilations : int
        Number of assimilations with equal inflation (ignored when ``alphas`` given).
    alphas : array_like, optional
        Inflation factors; their inverses must sum to one.
    localization : Localization or array_like of shape (n_params, n_obs), optional
        Covariance localisation (:class:`inference.linalg.Localization`, e.g.
        ``Localization.horizon(param_times, obs_times, radius)``); a bare array tapers
        ``C_ZD`` only.
    seed : int, Generator or None
    truncation : float in (0, 1]
        Energy fraction kept in the SVD of the predicted-data anomalies (without
        localisation; the localised gain is a dense solve).
    center : bool
        Centre the observation perturbations to zero mean, and the prior ensemble on
        the prior mean when the prior is Gaussian without bounds.
    blas_threads : int or None
        BLAS threads for the ensemble algebra (None: leave as set).
    ignore_log_penalty : bool
        ES-MDA is a Gaussian update and cannot use ``problem.log_penalty``; a problem
        with one is refused unless this is True (then the penalty is ignored).

    Returns
    -------
    Posterior
        ``kind="ensemble"``, draws (1, n_members_kept, n_params); ``iterations`` holds
        ``data_mismatch`` (mean over members of ``|L^{-1}(g(x) - d)|^2 / n_obs``) before
        each assimilation and after the last, and ``alpha``.
    """
    t0 = time.perf_counter()
    check_penalty(problem, ignore_log_penalty, "esmda")
    if int(n_members) != n_members or n_members < 2:
        raise ValueError(f"n_members must be an int >= 2; got {n_members}")
    alpha = inflation_factors(n_assimilations, alphas)
    loc = as_localization(localization, problem.n_params, problem.n_obs)
    noise_cov = problem.noise_covariance
    rng, seed_record = as_rng(seed)

    z = prior_ensemble(problem, int(n_members), rng, center)
    ids = np.arange(int(n_members))
    d_white = problem.whiten(problem.d)
    n_evals = 0
    mismatch: list[float] = []
    for a in alpha:
        y, keep = evaluate_and_drop(problem, "esmda", problem.to_bounded(z), ids)
        n_evals += z.shape[0]
        z, y, ids = z[keep], y[keep], ids[keep]
        y_white = problem.whiten(y)
        mismatch.append(data_mismatch(y_white, d_white))
        # Emerick & Reynolds (2013) Eqn 3, d_j = d + sqrt(alpha) e_j, e_j ~ N(0, C_D),
        # written in whitened data space where C_D = I.
        perturbed = d_white + np.sqrt(a) * perturbations(
            problem, z.shape[0], rng, center
        )
        with blas_limit(blas_threads):
            if loc is None:
                k = gain(anomalies(z), anomalies(y_white), float(a), truncation)
                z = z + (perturbed - y_white) @ k.T
            else:
                k = localized_gain(anomalies(z), anomalies(y), float(a), noise_cov, loc)
                innovation = (perturbed - y_white) @ problem.noise_chol.T  # raw units
                z = z + innovation @ k.T
    y, keep = evaluate_and_drop(problem, "esmda", problem.to_bounded(z), ids)
    n_evals += z.shape[0]
    z, y, ids = z[keep], y[keep], ids[keep]
    mismatch.append(data_mismatch(problem.whiten(y), d_white))
    x = problem.to_bounded(z)
    return Posterior(
        draws=x[None],
        method="esmda",
        kind="ensemble",
        seed=seed_record,
        n_forward_evals=n_evals,
        wall_time_s=time.perf_counter() - t0,
        iterations={
            "data_mismatch": np.asarray(mismatch),
            "alpha": np.append(alpha, np.nan),
        },
        observations=problem.d,
        info={
            "n_members": int(n_members),
            "n_members_kept": int(ids.size),
            "rejected_members": sorted(set(range(int(n_members))) - set(ids.tolist())),
            "localized": loc is not None,
        },
        problem=problem,
    )
