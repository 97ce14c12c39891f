"""Error quantiles per lead time and the copula correlation, from held-out errors.

The learning forecasters and persistence turn point forecasts into
probabilistic ones the same way: standardised errors ``(y - ŷ) / spread``
(spread from :class:`~bayes_ccr.forecast.climatology.KernelClimatology` at the
target time) on data the point model did not see are pooled per lead time,
and their empirical quantiles are added back, ``ŷ + spread · q``. Pooling
takes the leads within ±25 % of each lead, so the quantiles vary smoothly and
long leads still rest on many errors.
"""

from __future__ import annotations

import numpy as np
from scipy import special, stats

__all__ = ["copula_correlation", "daily_source", "lead_quantiles"]


def lead_quantiles(errors: np.ndarray, levels: np.ndarray) -> np.ndarray:
    """Quantiles per lead of errors (n_origins, horizon, n_vars).

    Returns an array of shape (n_levels, horizon, n_vars).
    """
    e = np.asarray(errors, float)
    if e.ndim != 3 or e.shape[0] < 2:
        raise ValueError(
            f"errors must be (n_origins >= 2, horizon, n_vars), got {e.shape}"
        )
    horizon = e.shape[1]
    out = np.empty((len(levels), horizon, e.shape[2]))
    for i in range(horizon):
        half = (i + 1) // 4
        pool = e[:, max(0, i - half) : i + half + 1].reshape(-1, e.shape[2])
        out[:, i] = np.nanquantile(pool, levels, axis=0)
    return out


def copula_correlation(errors: np.ndarray) -> np.ndarray:
    """Lag-one correlation along lead of the errors' normal scores, per variable.

    Normal scores are ranks per lead mapped through Φ⁻¹, so the estimate is
    that of a Gaussian copula whatever the marginals.
    """
    e = np.asarray(errors, float)
    e = e[np.all(np.isfinite(e), axis=(1, 2))]
    n = e.shape[0]
    if n < 3:
        return np.zeros(np.shape(errors)[2])
    z = special.ndtri((stats.rankdata(e, axis=0) - 0.5) / n)
    out = np.empty(e.shape[2])
    for j in range(e.shape[2]):
        a, b = z[:, :-1, j].ravel(), z[:, 1:, j].ravel()
        out[j] = np.corrcoef(a, b)[0, 1] if a.size > 2 and a.std() > 0 else 0.0
    return np.clip(np.nan_to_num(out), 0.0, 0.999)


def daily_source(leads: np.ndarray, steps_per_day: int) -> np.ndarray:
    """Offset from the origin of the latest observation at the target's slot.

    For lead ℓ (steps) the target's slot of the day was last observed at
    ``origin + ℓ - d·ceil(ℓ/d)`` with d steps per day; returns that offset (<= 0).
    """
    leads = np.asarray(leads, int)
    return leads - steps_per_day * (-(-leads // steps_per_day))
