"""Split-conformal central intervals around a model's predictive distribution.

- :class:`ConformalCalibrator` — split conformal prediction (Vovk et al. 2005;
  Lei et al. 2018).  Score ``"cqr"`` conformalises the model's own central
  interval as in conformalised quantile regression (Romano et al. 2019):
  s = max(lo - y, y - hi), interval ``[lo - q̂, hi + q̂]``.  Score
  ``"normalized"``: s = |y - mean| / std, interval ``mean ± q̂ std``.  With
  q̂ the ⌈(n + 1)·level⌉-th smallest of the n calibration scores, coverage on
  exchangeable data is at least ``level`` (and below ``level + 1/(n + 1)``
  without ties).
- :class:`MondrianCalibrator` — the same, one q̂ per regime (Vovk et al. 2005,
  Mondrian conformal prediction), e.g. the estimator's gate argmax
  (:func:`gate_taxonomy`), so each cluster of the mixture is calibrated on its
  own.  A regime with too few calibration rows for a level falls back to the
  global q̂, with a :class:`CalibrationWarning` and an entry in ``fallbacks_``.

The calibrators work on predictive objects (anything with ``interval``,
``mean``, ``std`` and ``len``), never on a model: ``fit(dist_cal, y_cal,
groups)`` on the predictive of a held-out *calibration block* (rows the model
never saw, later in time than its training rows and earlier than the test
rows), then ``interval(dist, level, groups)``.  They calibrate intervals for
an observation y (observation noise included), as ``predict_dist`` does.
:class:`~bayes_ccr.calibration.RecalibratedPredictive` wraps a fitted one as a
predictive.  (``BayesianCCR(calibration="conformal" | "mondrian")`` fits a
conformal *variance factor* instead, :mod:`bayes_ccr.ccr.structure`, with the
same :func:`conformal_margin`, so that its predictive stays a mixture that
samples.)
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import numpy.typing as npt

from bayes_ccr.calibration.report import INTERVAL_LEVELS
from bayes_ccr.ccr.predictive import _check_level
from bayes_ccr.ccr.split_conformal import (
    CalibrationWarning,
    conformal_margin,
    conformal_rank,
    min_calibration_size,
)

__all__ = [
    "CalibrationWarning",
    "ConformalCalibrator",
    "MondrianCalibrator",
    "conformal_margin",
    "conformal_rank",
    "gate_taxonomy",
    "min_calibration_size",
]


def check_y(y: npt.ArrayLike, n: int | None = None) -> np.ndarray:
    """Observed targets as a finite 1-D float array (of length ``n`` if given)."""
    ya = np.asarray(y, dtype=float)
    if ya.ndim != 1 or ya.size == 0:
        raise ValueError(f"y must be a non-empty 1-D array, got shape {ya.shape}")
    if not np.all(np.isfinite(ya)):
        raise ValueError("y contains NaN or inf")
    if n is not None and ya.shape[0] != n:
        raise ValueError(f"y has {ya.shape[0]} values for {n} predictive rows")
    return ya


def _check_groups(groups: npt.ArrayLike | None, n: int) -> np.ndarray:
    if groups is None:
        raise ValueError("Mondrian calibration needs the regime (groups) of every row")
    g = np.asarray(groups)
    if g.shape != (n,) or not np.issubdtype(g.dtype, np.integer):
        raise ValueError(
            f"groups must be an int array of shape ({n},), got {g.dtype} {g.shape}"
        )
    return g.astype(int)


def _scores(kind: str, dist: Any, y: np.ndarray, level: float) -> np.ndarray:
    if kind == "cqr":
        lo, hi = dist.interval(level)
        return np.maximum(lo - y, y - hi)
    return np.abs(y - dist.mean) / dist.std


def _apply(kind: str, dist: Any, level: float, q: np.ndarray) -> tuple[Any, Any]:
    if kind == "cqr":
        lo, hi = dist.interval(level)
        # A negative q̂ (model intervals too wide) may not cross the bounds.
        half = 0.5 * (hi - lo)
        qq = np.maximum(q, -half)
        return lo - qq, hi + qq
    m, s = dist.mean, dist.std
    return m - q * s, m + q * s


class ConformalCalibrator:
    """Split-conformal central intervals around a model's predictive.

    Parameters
    ----------
    levels : float or sequence of float
        Levels computed at :meth:`fit` (others are computed on demand from the
        stored calibration predictive).
    score : {"cqr", "normalized"}
        ``"cqr"``: distance outside the model's own ``level`` interval (keeps
        the model's asymmetry and mixture shape); ``"normalized"``: absolute
        error in units of the predictive standard deviation.

    Attributes
    ----------
    margins_ : dict of float to float
        q̂ per level (CQR: in the target's units; normalized: in std units).
    n_calibration_ : int
    """

    def __init__(
        self,
        levels: float | Sequence[float] = INTERVAL_LEVELS,
        score: str = "cqr",
    ) -> None:
        if score not in ("cqr", "normalized"):
            raise ValueError(f"score must be 'cqr' or 'normalized', got {score!r}")
        self.levels = levels
        self.score = score

    def _levels(self) -> list[float]:
        lv = self.levels
        seq = [lv] if isinstance(lv, int | float) else list(lv)
        return [_check_level(v) for v in seq]

    def fit(
        self, dist: Any, y_cal: npt.ArrayLike, groups: npt.ArrayLike | None = None
    ) -> ConformalCalibrator:
        """Compute the margins on a held-out calibration block.

        Parameters
        ----------
        dist : predictive object of the n_cal calibration rows
            The model's ``predict_dist`` of rows it did not see in training.
        y_cal : array (n_cal,)
            Their observed targets.
        groups : ignored here (the regimes of :class:`MondrianCalibrator`)

        Returns
        -------
        self
        """
        y = check_y(y_cal, len(dist))
        self._dist_cal = dist
        self._y_cal = y
        self.n_calibration_ = int(y.size)
        self.margins_: dict[float, float] = {}
        for lv in self._levels():
            self.margin(lv)
        return self

    def margin(self, level: float) -> float:
        """q̂ at ``level`` (computed from the calibration block and cached)."""
        if not hasattr(self, "_y_cal"):
            raise RuntimeError("call fit(dist_cal, y_cal) first")
        lv = _check_level(level)
        if lv not in self.margins_:
            s = _scores(self.score, self._dist_cal, self._y_cal, lv)
            self.margins_[lv] = conformal_margin(s, lv)
        return self.margins_[lv]

    def interval(
        self, dist: Any, level: float = 0.9, groups: npt.ArrayLike | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Conformal interval at ``level`` around the predictive ``dist``.

        Returns (lower (n,), upper (n,)); ``groups`` is ignored here (see
        :class:`MondrianCalibrator`).
        """
        q = np.full(len(dist), self.margin(level))
        return _apply(self.score, dist, _check_level(level), q)


def gate_taxonomy_source(model: Any) -> Any:
    """The object carrying ``gate_proba``: ``model`` itself or its ``estimator``."""
    if hasattr(model, "gate_proba"):
        return model
    est = getattr(model, "estimator", None)
    if est is None or not hasattr(est, "gate_proba"):
        raise TypeError(f"{type(model).__name__} has no gate_proba")
    return est


def gate_taxonomy(model: Any) -> Callable[[Any], np.ndarray]:
    """Regime of each row: the argmax of the estimator's gate probabilities.

    Parameters
    ----------
    model : BayesianCCR, or an object holding one as ``estimator``
        (:class:`~bayes_ccr.control.DynamicModel`).

    Returns
    -------
    callable
        ``X -> labels (n,)`` in ``0..n_clusters - 1``: the ``groups`` of
        :class:`MondrianCalibrator`.
    """
    est = gate_taxonomy_source(model)

    def labels(X: Any) -> np.ndarray:
        return np.asarray(np.argmax(est.gate_proba(X), axis=1), dtype=int)

    return labels


class MondrianCalibrator(ConformalCalibrator):
    """Mondrian (per-regime) split-conformal intervals.

    Each regime (e.g. the gate argmax of a BayesianCCR, :func:`gate_taxonomy`)
    gets its own q̂ from its own calibration rows, so a well-predicted regime
    keeps narrow intervals and a badly predicted one is widened; marginal
    coverage holds in every regime separately.

    Parameters
    ----------
    levels, score :
        As in :class:`ConformalCalibrator`.
    min_samples : int
        A regime with fewer calibration rows (or fewer than a level needs, see
        :func:`min_calibration_size`) uses the global q̂ instead.

    Attributes
    ----------
    margins_ : dict of float to float
        Global q̂ per level.
    group_margins_ : dict of (int, float) to float
        q̂ per (regime, level), for the regimes with enough rows.
    group_sizes_ : dict of int to int
        Calibration rows per regime.
    fallbacks_ : dict of float to list of int
        Regimes that use the global q̂ at each level (warned about once per
        regime, at the first level it falls back).
    """

    def __init__(
        self,
        levels: float | Sequence[float] = INTERVAL_LEVELS,
        score: str = "cqr",
        min_samples: int = 30,
    ) -> None:
        super().__init__(levels, score)
        self.min_samples = min_samples

    def fit(
        self, dist: Any, y_cal: npt.ArrayLike, groups: npt.ArrayLike | None = None
    ) -> MondrianCalibrator:
        """Global and per-regime margins on a held-out calibration block.

        Parameters
        ----------
        dist : predictive object of the n_cal calibration rows
        y_cal : array (n_cal,)
        groups : int array (n_cal,)
            Regime of each calibration row (required).

        Returns
        -------
        self
        """
        self._g_cal = _check_groups(groups, len(dist))
        ids, counts = np.unique(self._g_cal, return_counts=True)
        self.group_sizes_ = {int(g): int(c) for g, c in zip(ids, counts, strict=True)}
        self.group_margins_: dict[tuple[int, float], float] = {}
        self.fallbacks_: dict[float, list[int]] = {}
        self._warned: set[int] = set()
        super().fit(dist, y_cal)
        return self

    def margin(self, level: float) -> float:
        """Global q̂ at ``level``; also computes the per-regime ones."""
        lv = _check_level(level)
        new = hasattr(self, "margins_") and lv not in self.margins_
        q = super().margin(lv)
        if new:
            s = _scores(self.score, self._dist_cal, self._y_cal, lv)
            need = max(int(self.min_samples), min_calibration_size(lv))
            small = []
            for g, n_g in self.group_sizes_.items():
                if n_g < need:
                    small.append(g)
                    continue
                self.group_margins_[(g, lv)] = conformal_margin(s[self._g_cal == g], lv)
            self.fallbacks_[lv] = small
            # Warn once per regime, not again at every further level it misses.
            fresh = set(small) - self._warned
            self._warned |= fresh
            if fresh:
                warnings.warn(
                    f"Mondrian calibration at level {lv}: regime(s) {small} have "
                    f"{[self.group_sizes_[g] for g in small]} calibration rows, "
                    f"fewer than {need}; they use the global margin {q:.4g}",
                    CalibrationWarning,
                    stacklevel=2,
                )
        return q

    def interval(
        self, dist: Any, level: float = 0.9, groups: npt.ArrayLike | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Per-regime interval around the predictive ``dist`` of rows in ``groups``.

        ``groups`` (int array (n,), required) is the regime of each row.  Rows
        of a regime unseen in calibration (or with too few rows) use the
        global margin.
        """
        lv = _check_level(level)
        q_global = self.margin(lv)
        g = _check_groups(groups, len(dist))
        q = np.full(len(dist), q_global)
        for (grp, glv), val in self.group_margins_.items():
            if glv == lv:
                q[g == grp] = val
        return _apply(self.score, dist, lv, q)
