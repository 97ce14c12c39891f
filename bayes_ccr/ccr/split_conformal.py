"""The split-conformal quantile: its rank, its finite-sample minimum, the margin.

One home for the rule both users share: the estimator's conformal variance
factor (:mod:`bayes_ccr.ccr.structure`, fitted inside ``BayesianCCR.fit``) and
the calibrators on predictive objects (:mod:`bayes_ccr.calibration.conformal`,
above this package).  With q̂ the ⌈(n + 1)·level⌉-th smallest of n exchangeable
calibration scores, coverage is at least ``level`` (Vovk et al. 2005; Lei et
al. 2018).
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from bayes_ccr.ccr.predictive import _check_level

__all__ = [
    "CalibrationWarning",
    "conformal_margin",
    "conformal_rank",
    "min_calibration_size",
]


class CalibrationWarning(UserWarning):
    """A recalibration fell back to a coarser rule (too few calibration rows)."""


def conformal_rank(n: int, level: float) -> int:
    """Rank k = ⌈(n + 1)·level⌉ of the split-conformal quantile among n scores.

    Returns a value above ``n`` when ``n`` calibration scores cannot give
    ``level`` coverage (the interval would have to be infinite).
    """
    # The small epsilon guards (n + 1)·level landing a hair above an integer.
    return math.ceil((n + 1) * _check_level(level) - 1e-9)


def min_calibration_size(level: float) -> int:
    """Fewest calibration scores whose conformal quantile at ``level`` is finite."""
    lv = _check_level(level)
    n = max(1, math.ceil(lv / (1.0 - lv) - 1e-9))
    while conformal_rank(n, lv) > n:
        n += 1
    return n


def conformal_margin(scores: npt.ArrayLike, level: float) -> float:
    """Split-conformal quantile q̂ of nonconformity scores at ``level``.

    Parameters
    ----------
    scores : array (n,)
        Nonconformity scores of the calibration rows.
    level : float
        Target coverage in (0, 1).

    Returns
    -------
    float
        The ⌈(n + 1)·level⌉-th smallest score.

    Raises
    ------
    ValueError
        If there are fewer than :func:`min_calibration_size` scores.
    """
    s = np.sort(np.asarray(scores, dtype=float).ravel())
    if not np.all(np.isfinite(s)):
        raise ValueError("conformal scores contain NaN or inf")
    k = conformal_rank(s.size, level)
    if k > s.size:
        raise ValueError(
            f"{s.size} calibration rows cannot give {level} coverage; "
            f"at least {min_calibration_size(level)} are needed"
        )
    return float(s[k - 1])
