"""Isotonic recalibration of a predictive CDF (Kuleshov, Fenner & Ermon 2018).

An isotonic map R is fitted on the PIT values F(y) of a held-out calibration
block against their empirical CDF; the recalibrated CDF is R(F(y)) and the
recalibrated quantile at q is ``F^{-1}(R^{-1}(q))``.  It calibrates on average
over the block (marginal, not conditional).  Like the conformal calibrators it
works on predictive objects (here: anything with ``cdf``, ``quantile`` and
``len``).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from bayes_ccr.calibration.conformal import check_y
from bayes_ccr.ccr.predictive import _check_level, _check_q

__all__ = ["IsotonicCalibrator"]


class IsotonicCalibrator:
    """Isotonic recalibration of the predictive CDF (Kuleshov et al. 2018).

    R is fitted by :class:`sklearn.isotonic.IsotonicRegression` on the pairs
    (p_i, P̂(p_i)) of the calibration block, with p_i = F_i(y_i) the PIT values
    and P̂ their empirical CDF, anchored at (0, 0) and (1, 1).  Quantiles invert
    R on a fine grid (linear interpolation, made strictly increasing by a
    1e-9 slope so flat steps of R invert to their left end).

    Parameters
    ----------
    grid_size : int
        Points of the grid on [0, 1] on which R is inverted.

    Attributes
    ----------
    isotonic_ : sklearn.isotonic.IsotonicRegression
    n_calibration_ : int
    """

    def __init__(self, grid_size: int = 4001) -> None:
        self.grid_size = grid_size

    def fit(
        self, dist: Any, y_cal: npt.ArrayLike, groups: npt.ArrayLike | None = None
    ) -> IsotonicCalibrator:
        """Fit R on the PIT values of the calibration block.

        Parameters
        ----------
        dist : predictive object of the n_cal calibration rows
        y_cal : array (n_cal,)
        groups : ignored (the map is one for all rows)

        Returns
        -------
        self
        """
        from sklearn.isotonic import IsotonicRegression

        y = check_y(y_cal, len(dist))
        p = np.clip(np.asarray(dist.cdf(y), dtype=float), 0.0, 1.0)
        n = p.size
        # Empirical CDF of the PIT values at each PIT value: P̂(p_i) = #{p_j <= p_i}/n.
        ecdf = np.searchsorted(np.sort(p), p, side="right") / n
        px = np.concatenate([[0.0], p, [1.0]])
        py = np.concatenate([[0.0], ecdf, [1.0]])
        iso = IsotonicRegression(y_min=0.0, y_max=1.0, out_of_bounds="clip")
        self.isotonic_ = iso.fit(px, py)
        self.n_calibration_ = int(n)
        grid = np.linspace(0.0, 1.0, int(self.grid_size))
        r = np.asarray(iso.predict(grid), dtype=float)
        self._grid = grid
        self._r_strict = r + 1e-9 * grid
        return self

    def _check_fitted(self) -> None:
        if not hasattr(self, "isotonic_"):
            raise RuntimeError("call fit(dist_cal, y_cal) first")

    def recalibrate_probability(self, p: npt.ArrayLike) -> np.ndarray:
        """R(p): the calibrated probability of a model CDF value ``p``."""
        self._check_fitted()
        pa = np.clip(np.asarray(p, dtype=float), 0.0, 1.0)
        return np.asarray(self.isotonic_.predict(pa.ravel()), dtype=float).reshape(
            pa.shape
        )

    def inverse_probability(self, q: npt.ArrayLike) -> np.ndarray:
        """R^{-1}(q), kept strictly inside (0, 1) so the model quantile exists."""
        self._check_fitted()
        qa = np.asarray(q, dtype=float)
        p = np.interp(qa, self._r_strict, self._grid)
        eps = 1e-9
        return np.clip(p, eps, 1.0 - eps)

    def cdf(self, dist: Any, y: npt.ArrayLike) -> np.ndarray:
        """Recalibrated CDF R(F(y)) of the predictive ``dist``; y shaped (..., n)."""
        return self.recalibrate_probability(dist.cdf(y))

    def quantile(self, dist: Any, q: npt.ArrayLike) -> np.ndarray:
        """Recalibrated quantiles F^{-1}(R^{-1}(q)): q float -> (n,); (k,) -> (k, n)."""
        self._check_fitted()
        qa, scalar = _check_q(q)
        qa = np.atleast_1d(qa)
        out = np.asarray(dist.quantile(self.inverse_probability(qa)), dtype=float)
        out = out.reshape(qa.size, len(dist))
        return out[0] if scalar else out

    def interval(
        self, dist: Any, level: float = 0.9, groups: npt.ArrayLike | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Recalibrated central interval of ``dist`` at ``level``: (lower, upper).

        ``groups`` is unused.
        """
        lv = _check_level(level)
        a = 0.5 * (1.0 - lv)
        qs = self.quantile(dist, np.array([a, 1.0 - a]))
        return qs[0], qs[1]
