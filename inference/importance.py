"""Laplace's check and correction: proposals, PSIS and independence Metropolis.

Used by :mod:`inference.laplace` (its docstring gives the choices): whitened draws of
the defensive mixture ``(1 - b) N(0, I) + b t_df(0, I)`` with their log density, the
Pareto-smoothed importance weights and ``k̂`` of the log ratios (arviz ``psislw``),
and independence Metropolis-Hastings over a pool of proposals, chains in lock-step.
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np
import numpy.typing as npt

Array = npt.NDArray[np.floating[Any]]

__all__ = ["imh", "psis", "sample_proposal"]


def sample_proposal(
    rng: np.random.Generator, n: int, p: int, defensive: float, df: float
) -> tuple[Array, Array]:
    """Whitened draws ``u`` of ``(1 - b) N(0, I) + b t_df(0, I)`` and ``log q(u)``."""
    from scipy.special import gammaln, logsumexp

    eps = rng.standard_normal((n, p))
    is_t = rng.random(n) < defensive
    radius = np.ones(n)
    radius[is_t] = np.sqrt(df / rng.chisquare(df, int(is_t.sum())))
    u = eps * radius[:, None]
    u2 = np.sum(u**2, axis=1)
    log_n = -0.5 * p * np.log(2 * np.pi) - 0.5 * u2
    log_t = (
        gammaln(0.5 * (df + p))
        - gammaln(0.5 * df)
        - 0.5 * p * np.log(df * np.pi)
        - 0.5 * (df + p) * np.log1p(u2 / df)
    )
    if defensive == 0:
        return u, log_n
    if defensive == 1:
        return u, log_t
    parts = np.stack([np.log1p(-defensive) + log_n, np.log(defensive) + log_t])
    return u, logsumexp(parts, axis=0)


def psis(log_w: Array, ok: npt.NDArray[np.bool_]) -> dict[str, Any]:
    """PSIS of the finite log ratios: k-hat, threshold, smoothed weights, ESS."""
    import arviz as az

    lw = log_w[ok] - np.max(log_w[ok])
    if np.ptp(lw) < 1e-9:
        # Equal ratios (q is the posterior up to round-off): there is no tail to fit,
        # and the Pareto fit of round-off is meaningless.
        lw_s, khat = lw, -np.inf
    else:
        with warnings.catch_warnings():
            # arviz warns itself when k-hat is large; laplace's warning says more.
            warnings.simplefilter("ignore", UserWarning)
            warnings.simplefilter("ignore", RuntimeWarning)
            lw_s, khat = az.psislw(lw, reff=1.0)
    w_ok = np.exp(lw_s - np.max(lw_s))
    w_ok /= w_ok.sum()
    weights = np.zeros(log_w.shape[0])
    weights[ok] = w_ok
    n_ok = int(ok.sum())
    return {
        "khat": float(khat),
        "khat_threshold": float(min(0.7, 1.0 - 1.0 / np.log10(n_ok))),
        "weights": weights,
        "ess": float(1.0 / np.sum(w_ok**2)),
    }


def imh(
    z: Array,
    lp: Array,
    log_w: Array,
    weights: Array,
    n_chains: int,
    rng: np.random.Generator,
) -> tuple[Array, Array, Array]:
    """Independence Metropolis-Hastings over the proposals, chains in lock-step.

    Chain ``c`` proposes rows ``c * m .. (c + 1) * m - 1`` in turn; it starts from a
    PSIS-weighted draw of the pool, so it begins close to stationarity.
    """
    n, p = z.shape
    m = n // n_chains
    prop = z.reshape(n_chains, m, p)
    prop_lw = log_w.reshape(n_chains, m)
    prop_lp = lp.reshape(n_chains, m)
    start = rng.choice(n, size=n_chains, p=weights)
    cur, cur_lw, cur_lp = z[start].copy(), log_w[start].copy(), lp[start].copy()
    out = np.empty((n_chains, m, p))
    out_lp = np.empty((n_chains, m))
    out_acc = np.empty((n_chains, m))
    u = rng.random((n_chains, m))
    for t in range(m):
        with np.errstate(over="ignore", invalid="ignore"):
            acc = np.where(
                np.isfinite(prop_lw[:, t]),
                np.minimum(1.0, np.exp(prop_lw[:, t] - cur_lw)),
                0.0,
            )
        move = u[:, t] < acc
        cur = np.where(move[:, None], prop[:, t], cur)
        cur_lw = np.where(move, prop_lw[:, t], cur_lw)
        cur_lp = np.where(move, prop_lp[:, t], cur_lp)
        out[:, t], out_lp[:, t], out_acc[:, t] = cur, cur_lp, acc
    return out, out_lp, out_acc
