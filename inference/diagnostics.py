"""Convergence diagnostics that arviz does not provide: nested R-hat.

Margossian, C. C., Hoffman, M. D., Sountsov, P., Riou-Durand, L., Vehtari, A. &
Gelman, A. (2024), "Nested R-hat: assessing the convergence of Markov chain Monte
Carlo when running many short chains", Bayesian Analysis (arXiv 2110.13017).

With many short chains, R-hat compares chains that are each too short to say much;
nested R-hat instead groups the chains into ``K`` superchains of ``M`` chains each,
where the chains of a superchain start from the same point, and compares the
superchain means (paper Eqns 15-19; ``N`` draws per chain, ``f`` one parameter):

* between superchains: ``B_ν = 1/(K-1) Σ_k (f̄_..k - f̄_...)²``;
* within superchain ``k``: ``B̃_k = 1/(M-1) Σ_m (f̄_.mk - f̄_..k)²`` (0 when ``M = 1``)
  plus ``W̃_k = 1/M Σ_m 1/(N-1) Σ_n (f_nmk - f̄_.mk)²`` (0 when ``N = 1``);
  ``W_ν = 1/K Σ_k (B̃_k + W̃_k)``;
* ``nR̂ = sqrt(1 + B_ν / W_ν)``.

Chains that have forgotten their common start make the superchain means agree up to
Monte Carlo error, so ``nR̂`` is near 1; superchains stuck apart make it large. For
independent draws ``B_ν / W_ν`` is about ``χ²_{K-1} / ((K - 1) M N)``, the scale
against which a threshold ``1 + δ`` is read (tests/inference/test_chees.py).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

Array = npt.NDArray[np.floating[Any]]

__all__ = ["nested_rhat"]


def nested_rhat(draws: npt.ArrayLike, n_superchains: int) -> Array:
    """Nested R-hat per parameter (Margossian et al. 2024, Eqn 19).

    Parameters
    ----------
    draws : array_like, shape (n_chains, n_draws) or (n_chains, n_draws, n_params)
        Chains ``k * M ... (k + 1) * M - 1`` form superchain ``k``, with
        ``M = n_chains / n_superchains``.
    n_superchains : int
        ``K >= 2``; must divide ``n_chains``.

    Returns
    -------
    array, shape (n_params,) (a float array of shape () for 2-D input)
        ``sqrt(1 + B_ν / W_ν)``; NaN where ``W_ν`` is zero.
    """
    x = np.asarray(draws, dtype=float)
    scalar = x.ndim == 2
    if scalar:
        x = x[..., None]
    if x.ndim != 3:
        raise ValueError(
            "draws must have shape (n_chains, n_draws[, n_params]); "
            f"got {np.shape(draws)}"
        )
    n_chains, n_draws, n_params = x.shape
    k = int(n_superchains)
    if k != n_superchains or k < 2:
        raise ValueError(f"n_superchains must be an int >= 2; got {n_superchains}")
    if n_chains % k:
        raise ValueError(f"n_superchains={k} must divide n_chains={n_chains}")
    m = n_chains // k
    if m == 1 and n_draws == 1:
        raise ValueError("nested R-hat needs 2+ chains per superchain or 2+ draws")
    xs = x.reshape(k, m, n_draws, n_params)
    chain_mean = xs.mean(axis=2)  # (K, M, p)
    super_mean = chain_mean.mean(axis=1)  # (K, p)
    b_nu = super_mean.var(axis=0, ddof=1)
    b_tilde = chain_mean.var(axis=1, ddof=1) if m > 1 else np.zeros((k, n_params))
    w_tilde = (
        xs.var(axis=2, ddof=1).mean(axis=1) if n_draws > 1 else np.zeros((k, n_params))
    )
    w_nu = (b_tilde + w_tilde).mean(axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.sqrt(1.0 + b_nu / w_nu)
    out = np.where(w_nu > 0, out, np.nan)
    return out[0] if scalar else out
