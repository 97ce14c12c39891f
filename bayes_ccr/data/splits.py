"""Blocked splits in time: the only honest way to score a model on time series.

Random K-fold on a time series puts neighbouring (nearly identical) days in
train and test. Worse, the paper's seed datasets repeat their first year's
weather in the second year, so a year-1 / year-2 split scores a model on
weather it has already seen. :func:`blocked_splits` makes contiguous folds
with an optional gap, and, given weather groups, removes from the training set
every row whose weather also occurs in the test fold.
"""

from __future__ import annotations

from collections.abc import Iterator
from itertools import pairwise

import numpy as np
import numpy.typing as npt

__all__ = ["blocked_splits", "distinct_prefix", "weather_groups"]


def blocked_splits(
    n_samples: int,
    n_splits: int,
    gap: int = 0,
    groups: npt.ArrayLike | None = None,
) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """Contiguous K-fold splits of ``range(n_samples)``, in time order.

    Parameters
    ----------
    n_samples : int
        Number of rows (in time order).
    n_splits : int
        Number of contiguous test folds (>= 2); fold sizes differ by at most one.
    gap : int, default 0
        Rows on each side of the test fold left out of training, so lagged
        features and thermal inertia do not leak across the boundary.
    groups : array of shape (n_samples,), optional
        Group label per row (e.g. from :func:`weather_groups`). A training row
        whose group also appears in the test fold is removed from training.

    Yields
    ------
    train_idx, test_idx : ndarray of int
    """
    if int(n_splits) != n_splits or n_splits < 2:
        raise ValueError(f"n_splits must be an integer >= 2, got {n_splits}")
    if int(gap) != gap or gap < 0:
        raise ValueError(f"gap must be a non-negative integer, got {gap}")
    if n_samples < n_splits:
        raise ValueError(f"n_samples={n_samples} is fewer than n_splits={n_splits}")
    g = None
    if groups is not None:
        g = np.asarray(groups)
        if g.shape != (n_samples,):
            raise ValueError(f"groups must have shape ({n_samples},), got {g.shape}")
    bounds = np.linspace(0, n_samples, n_splits + 1).round().astype(int)
    rows = np.arange(n_samples)
    for start, stop in pairwise(bounds):
        test = rows[start:stop]
        train_mask = (rows < start - gap) | (rows >= stop + gap)
        if g is not None:
            train_mask &= ~np.isin(g, g[test])
        train = rows[train_mask]
        if train.size == 0:
            raise ValueError(
                f"fold [{start}, {stop}) leaves no training rows (gap={gap}, groups)"
            )
        yield train, test


def weather_groups(weather: npt.ArrayLike, decimals: int = 6) -> np.ndarray:
    """Label rows with identical weather (after rounding) with the same integer.

    Parameters
    ----------
    weather : array of shape (n_samples, n_weather)
        The exogenous columns only (not controls or target).
    decimals : int
        Rounding before comparison, so float noise in a copied year still matches.

    Returns
    -------
    ndarray of int, shape (n_samples,)
        Group ids numbered in order of first appearance.
    """
    w = np.asarray(weather, dtype=float)
    if w.ndim == 1:
        w = w[:, None]
    if w.ndim != 2:
        raise ValueError(f"weather must be 2-D, got shape {w.shape}")
    _, first, inverse = np.unique(
        np.round(w, decimals), axis=0, return_index=True, return_inverse=True
    )
    # Renumber by first appearance so ids follow time.
    order = np.argsort(np.argsort(first))
    return order[inverse.ravel()]


def distinct_prefix(weather: npt.ArrayLike, decimals: int = 6) -> int:
    """Length of the longest leading block of rows whose weather does not repeat.

    On the paper's GSHP.csv this is 366: the first year and the second year's
    first day (which differs a little), then the copy of year 1 begins.
    """
    g = weather_groups(weather, decimals)
    seen: set[int] = set()
    for i, gi in enumerate(g.tolist()):
        if gi in seen:
            return i
        seen.add(gi)
    return len(g)
