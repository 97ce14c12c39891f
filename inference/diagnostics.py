"""Convergence diagnostics: nested R-hat (which arviz does not provide), and
arviz's rank-normalised R-hat vectorised over parameters (for a stop rule).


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

:func:`rank_rhat` is arviz's ``rhat(method="rank")`` (Vehtari, Gelman, Simpson,
Carpenter & Bürkner 2021, "Rank-normalization, folding, and localization: an
improved R-hat", Bayesian Analysis 16(2)) computed for all parameters at once:
arviz loops over parameters through xarray, about 30 ms on 16 x 220 x 24 draws,
which a sampler's stop rule paid at every check.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt
from scipy.special import ndtri

Array = npt.NDArray[np.floating[Any]]

__all__ = ["nested_rhat", "rank_rhat"]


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


def rank_rhat(draws: npt.ArrayLike) -> Array:
    """Rank-normalised split R-hat per parameter, as arviz's ``rhat`` computes it.

    The larger of the bulk R-hat (split chains, pooled ranks mapped to normal
    scores with Blom's offset 3/8) and the tail R-hat (the same of
    ``|x - median|``), Vehtari et al. (2021). Equal to ``az.rhat`` to rounding
    (tested), for all parameters in one pass.

    Parameters
    ----------
    draws : array_like, shape (n_chains, n_draws, n_params)
        At least 2 chains and 4 draws.

    Returns
    -------
    array, shape (n_params,)
        NaN for a parameter with a non-finite draw (arviz gives NaN for NaN).
    """
    x = np.asarray(draws, dtype=float)
    if x.ndim != 3 or x.shape[0] < 2 or x.shape[1] < 4:
        raise ValueError(
            "draws must have shape (n_chains >= 2, n_draws >= 4, n_params); "
            f"got {np.shape(draws)}"
        )
    n_draws, n_params = x.shape[1:]
    half = n_draws // 2
    split = np.concatenate([x[:, :half], x[:, n_draws - half :]])  # (2C, half, p)
    flat = split.reshape(-1, n_params)
    bad = ~np.isfinite(flat).all(0)
    flat = np.where(bad, 0.0, flat)
    folded = np.abs(flat - np.median(flat, axis=0))
    out = np.maximum(
        _rhat(_normal_scores(flat).reshape(split.shape)),
        _rhat(_normal_scores(folded).reshape(split.shape)),
    )
    return np.where(bad, np.nan, out)


def _normal_scores(flat: Array) -> Array:
    """Pooled average ranks per column -> normal quantiles (Blom, c = 3/8)."""
    return ndtri((_average_ranks(flat) - 0.375) / (flat.shape[0] + 0.25))


def _average_ranks(flat: Array) -> Array:
    """``scipy.stats.rankdata(flat, "average", axis=0)``, on rows of the transpose.

    scipy's is 3-4x slower on (3520, 24). Ties matter: a rejected HMC proposal
    repeats the state, and tied values share the mean of their ranks.
    """
    a = np.ascontiguousarray(flat.T)  # (p, n): sorts along contiguous rows
    n = a.shape[1]
    order = np.argsort(a, axis=1)
    srt = np.take_along_axis(a, order, 1)
    new = np.empty(a.shape, dtype=bool)  # where a run of equal values starts
    new[:, 0] = True
    np.not_equal(srt[:, 1:], srt[:, :-1], out=new[:, 1:])
    idx = np.arange(n)
    if new.all():
        mean_rank = np.broadcast_to(idx + 1.0, a.shape)
    else:  # a run [start, end] of sorted positions has ranks start+1 .. end+1
        start = np.maximum.accumulate(np.where(new, idx, 0), axis=1)
        last = np.empty(a.shape, dtype=bool)
        last[:, -1] = True
        last[:, :-1] = new[:, 1:]
        end = np.minimum.accumulate(np.where(last, idx, n - 1)[:, ::-1], axis=1)
        mean_rank = (start + end[:, ::-1]) / 2.0 + 1.0
    rank = np.empty(a.shape)
    np.put_along_axis(rank, order, mean_rank, 1)
    return rank.T


def _rhat(z: Array) -> Array:
    """Classic R-hat of (n_chains, n_draws, p), per parameter."""
    n = z.shape[1]
    between = n * z.mean(1).var(0, ddof=1)
    within = z.var(1, ddof=1).mean(0)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.sqrt((between / within + n - 1) / n)
