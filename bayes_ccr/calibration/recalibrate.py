"""Recalibration of a fitted forward model's predictive distribution.

Every wrapper here takes a fitted model with ``predict_dist(X)`` (a
:class:`~bayes_ccr.ccr.BayesianCCR`, a :class:`~bayes_ccr.control.DynamicModel`
or anything returning a predictive object with ``interval``, ``quantile``,
``cdf``, ``mean`` and ``std``), is fitted on a held-out *calibration block*
(rows the model never saw, later in time than its training rows and earlier
than the test rows), and returns intervals or quantiles of the shapes the
predictive objects return: ``interval(X, level) -> (lower (n,), upper (n,))``,
``quantile(X, q) -> (n,)`` for a float ``q`` and ``(k, n)`` for ``k`` levels.

- :class:`ConformalCalibrator` — split conformal prediction (Vovk et al. 2005;
  Lei et al. 2018).  Score ``"cqr"`` conformalises the model's own central
  interval as in conformalised quantile regression (Romano et al. 2019):
  s = max(lo - y, y - hi), interval ``[lo - q̂, hi + q̂]``.  Score
  ``"normalized"``: s = |y - mean| / std, interval ``mean ± q̂ std``.  With
  q̂ the ⌈(n + 1)·level⌉-th smallest of the n calibration scores, coverage on
  exchangeable data is at least ``level`` (and below ``level + 1/(n + 1)``
  without ties).
- :class:`MondrianCalibrator` — the same, one q̂ per regime (Vovk et al. 2005,
  Mondrian conformal prediction): the taxonomy is the estimator's gate argmax,
  so each cluster of the mixture is calibrated on its own.  A cluster with too
  few calibration rows for a level falls back to the global q̂, with a
  :class:`CalibrationWarning` and an entry in ``fallbacks_``.
- :class:`IsotonicCalibrator` — recalibration of the predictive CDF (Kuleshov,
  Fenner & Ermon 2018): an isotonic map R fitted on the PIT values F(y) of the
  calibration block against their empirical CDF; the recalibrated CDF is
  R(F(y)) and the recalibrated quantile at q is ``F^{-1}(R^{-1}(q))``.  It
  calibrates on average over the block (marginal, not conditional).
- :class:`LeadTimeConformal` — for multi-step rollouts: one conformal margin
  per lead time on already computed intervals (the ``lead{k}_lo90`` /
  ``lead{k}_hi90`` records of the receding-horizon loop), because the error of
  a k-step rollout grows with k and one margin for all leads would be too wide
  at short leads and too narrow at long ones.
- :class:`ScaledVariance` — a model whose predictive variances are multiplied
  by a factor: the over/underconfident negative controls of the calibration
  tests, and the simplest recalibration (one variance factor).

All the wrappers are *predictive*: they calibrate intervals for an observation
y (observation noise included), as ``predict_dist`` does.

The three calibrators also work on predictive objects directly
(``fit_predictive(dist, y, groups)``, ``interval_of(dist, level, groups)``;
isotonic also ``cdf_of`` and ``quantile_of``), which is how
:class:`~bayes_ccr.calibration.RecalibratedPredictive` uses them without
predicting twice.  (``BayesianCCR(calibration="conformal" | "mondrian")``
fits a conformal *variance factor* instead, :mod:`bayes_ccr.ccr.structure`,
so that its predictive stays a mixture that samples.)
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np
import numpy.typing as npt

from bayes_ccr.ccr.predictive import GaussianPredictive, MixturePredictive

__all__ = [
    "CalibrationWarning",
    "ConformalCalibrator",
    "IsotonicCalibrator",
    "LeadTimeConformal",
    "MondrianCalibrator",
    "ScaledVariance",
    "conformal_margin",
    "gate_taxonomy",
]

DEFAULT_LEVELS: tuple[float, ...] = (0.5, 0.8, 0.9, 0.95)


class CalibrationWarning(UserWarning):
    """A recalibration fell back to a coarser rule (too few calibration rows)."""


def _check_level(level: float) -> float:
    lv = float(level)
    if not 0.0 < lv < 1.0:
        raise ValueError(f"level must lie strictly inside (0, 1), got {level}")
    return lv


def _check_y(y: npt.ArrayLike, n: int | None = None) -> np.ndarray:
    ya = np.asarray(y, dtype=float)
    if ya.ndim != 1 or ya.size == 0:
        raise ValueError(f"y must be a non-empty 1-D array, got shape {ya.shape}")
    if not np.all(np.isfinite(ya)):
        raise ValueError("y contains NaN or inf")
    if n is not None and ya.shape[0] != n:
        raise ValueError(f"y has {ya.shape[0]} values for {n} predictive rows")
    return ya


def _model_of(calibrator: Any) -> Any:
    """The wrapped model, or a clear error for a calibrator built without one."""
    model = calibrator.model
    if model is None:
        raise ValueError(
            f"this {type(calibrator).__name__} has no model (built with model=None): "
            "use fit_predictive / interval_of with predictive objects"
        )
    return model


def _check_groups(groups: npt.ArrayLike | None, n: int) -> np.ndarray:
    if groups is None:
        raise ValueError("Mondrian calibration needs the regime (groups) of every row")
    g = np.asarray(groups)
    if g.shape != (n,) or not np.issubdtype(g.dtype, np.integer):
        raise ValueError(
            f"groups must be an int array of shape ({n},), got {g.dtype} {g.shape}"
        )
    return g.astype(int)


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


def _quantile_shape(q: npt.ArrayLike) -> tuple[np.ndarray, bool]:
    qa = np.asarray(q, dtype=float)
    if qa.ndim > 1:
        raise ValueError(f"q must be a float or a 1-D array, got shape {qa.shape}")
    if not np.all((qa > 0.0) & (qa < 1.0)):
        raise ValueError(f"q must lie strictly inside (0, 1), got {qa.tolist()!r}")
    return np.atleast_1d(qa), qa.ndim == 0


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
    """Split-conformal central intervals around a fitted model.

    Parameters
    ----------
    model : object with ``predict_dist(X)``, or None
        The fitted forward model (not refitted).  ``None``: the caller hands
        predictive objects to :meth:`fit_predictive` and :meth:`interval_of`.
    levels : float or sequence of float
        Levels computed at :meth:`fit` (others are computed on demand from the
        stored scores' inputs).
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
        model: Any,
        levels: float | Sequence[float] = DEFAULT_LEVELS,
        score: str = "cqr",
    ) -> None:
        if score not in ("cqr", "normalized"):
            raise ValueError(f"score must be 'cqr' or 'normalized', got {score!r}")
        self.model = model
        self.levels = levels
        self.score = score

    def _levels(self) -> list[float]:
        lv = self.levels
        seq = [lv] if isinstance(lv, int | float) else list(lv)
        return [_check_level(v) for v in seq]

    def fit(self, X_cal: npt.ArrayLike, y_cal: npt.ArrayLike) -> ConformalCalibrator:
        """Compute the conformal margins on a held-out calibration block.

        Parameters
        ----------
        X_cal : array (n_cal, n_features)
            Feature rows the model did not see in training.
        y_cal : array (n_cal,)
            Their observed targets.

        Returns
        -------
        self
        """
        return self.fit_predictive(_model_of(self).predict_dist(X_cal), y_cal)

    def fit_predictive(
        self, dist: Any, y_cal: npt.ArrayLike, groups: npt.ArrayLike | None = None
    ) -> ConformalCalibrator:
        """Compute the margins from the model's predictive of the calibration rows.

        What :meth:`fit` does after predicting; for a caller that already has
        the predictive (:class:`~bayes_ccr.calibration.RecalibratedPredictive`).

        Parameters
        ----------
        dist : predictive object of the n_cal calibration rows
        y_cal : array (n_cal,)
        groups : ignored here (the regimes of :class:`MondrianCalibrator`)

        Returns
        -------
        self
        """
        y = _check_y(y_cal, len(dist))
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
            raise RuntimeError("call fit(X_cal, y_cal) first")
        lv = _check_level(level)
        if lv not in self.margins_:
            s = _scores(self.score, self._dist_cal, self._y_cal, lv)
            self.margins_[lv] = conformal_margin(s, lv)
        return self.margins_[lv]

    def interval(
        self, X: npt.ArrayLike, level: float = 0.9
    ) -> tuple[np.ndarray, np.ndarray]:
        """Conformal central interval at ``level``: (lower (n,), upper (n,))."""
        return self.interval_of(_model_of(self).predict_dist(X), level)

    def interval_of(
        self, dist: Any, level: float = 0.9, groups: npt.ArrayLike | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Conformal interval at ``level`` around the model's predictive ``dist``.

        ``groups`` is ignored here (see :class:`MondrianCalibrator`).
        """
        q = np.full(len(dist), self.margin(level))
        return _apply(self.score, dist, _check_level(level), q)


def gate_taxonomy(model: Any) -> Callable[[Any], np.ndarray]:
    """Regime of each row: the argmax of the estimator's gate probabilities.

    Parameters
    ----------
    model : BayesianCCR, or an object holding one as ``estimator``
        (:class:`~bayes_ccr.control.DynamicModel`).

    Returns
    -------
    callable
        ``X -> labels (n,)`` in ``0..n_clusters - 1``.
    """
    est = gate_taxonomy_source(model)

    def labels(X: Any) -> np.ndarray:
        return np.asarray(np.argmax(est.gate_proba(X), axis=1), dtype=int)

    return labels


class MondrianCalibrator(ConformalCalibrator):
    """Mondrian (per-regime) split-conformal intervals.

    Each regime (by default the gate argmax of a BayesianCCR) gets its own q̂
    from its own calibration rows, so a well-predicted regime keeps narrow
    intervals and a badly predicted one is widened; marginal coverage holds in
    every regime separately.

    Parameters
    ----------
    model : object with ``predict_dist(X)``
    levels, score :
        As in :class:`ConformalCalibrator`.
    taxonomy : callable ``X -> labels (n,)``, optional
        Default: :func:`gate_taxonomy` of ``model``.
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
        model: Any,
        levels: float | Sequence[float] = DEFAULT_LEVELS,
        score: str = "cqr",
        taxonomy: Callable[[Any], np.ndarray] | None = None,
        min_samples: int = 30,
    ) -> None:
        super().__init__(model, levels, score)
        self.taxonomy = taxonomy
        self.min_samples = min_samples

    def _labels(self, X: Any) -> np.ndarray:
        tax = self.taxonomy if self.taxonomy is not None else gate_taxonomy(self.model)
        return np.asarray(tax(X), dtype=int)

    def fit(self, X_cal: npt.ArrayLike, y_cal: npt.ArrayLike) -> MondrianCalibrator:
        """Global and per-regime margins on a held-out calibration block.

        Parameters
        ----------
        X_cal : array (n_cal, n_features)
        y_cal : array (n_cal,)

        Returns
        -------
        self
        """
        dist = _model_of(self).predict_dist(X_cal)
        return self.fit_predictive(dist, y_cal, self._labels(X_cal))

    def fit_predictive(
        self, dist: Any, y_cal: npt.ArrayLike, groups: npt.ArrayLike | None = None
    ) -> MondrianCalibrator:
        """Margins from the predictive of the calibration rows and their regimes.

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
        super().fit_predictive(dist, y_cal)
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
        self, X: npt.ArrayLike, level: float = 0.9
    ) -> tuple[np.ndarray, np.ndarray]:
        """Per-regime conformal interval at ``level``: (lower (n,), upper (n,)).

        Rows of a regime unseen in calibration (or with too few rows) use the
        global margin.
        """
        return self.interval_of(_model_of(self).predict_dist(X), level, self._labels(X))

    def interval_of(
        self, dist: Any, level: float = 0.9, groups: npt.ArrayLike | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Per-regime interval around the predictive ``dist`` of rows in ``groups``.

        ``groups`` (int array (n,), required) is the regime of each row.
        """
        lv = _check_level(level)
        q_global = self.margin(lv)
        g = _check_groups(groups, len(dist))
        q = np.full(len(dist), q_global)
        for (grp, glv), val in self.group_margins_.items():
            if glv == lv:
                q[g == grp] = val
        return _apply(self.score, dist, lv, q)


class IsotonicCalibrator:
    """Isotonic recalibration of the predictive CDF (Kuleshov et al. 2018).

    R is fitted by :class:`sklearn.isotonic.IsotonicRegression` on the pairs
    (p_i, P̂(p_i)) of the calibration block, with p_i = F_i(y_i) the PIT values
    and P̂ their empirical CDF, anchored at (0, 0) and (1, 1).  Quantiles invert
    R on a fine grid (linear interpolation, made strictly increasing by a
    1e-9 slope so flat steps of R invert to their left end).

    Parameters
    ----------
    model : object with ``predict_dist(X)`` whose result has ``cdf`` and
        ``quantile``, or None (then use :meth:`fit_predictive`, :meth:`cdf_of`,
        :meth:`quantile_of`, :meth:`interval_of`).
    grid_size : int
        Points of the grid on [0, 1] on which R is inverted.

    Attributes
    ----------
    isotonic_ : sklearn.isotonic.IsotonicRegression
    n_calibration_ : int
    """

    def __init__(self, model: Any, grid_size: int = 4001) -> None:
        self.model = model
        self.grid_size = grid_size

    def fit(self, X_cal: npt.ArrayLike, y_cal: npt.ArrayLike) -> IsotonicCalibrator:
        """Fit R on the PIT values of a held-out calibration block.

        Parameters
        ----------
        X_cal : array (n_cal, n_features)
        y_cal : array (n_cal,)

        Returns
        -------
        self
        """
        return self.fit_predictive(_model_of(self).predict_dist(X_cal), y_cal)

    def fit_predictive(
        self, dist: Any, y_cal: npt.ArrayLike, groups: npt.ArrayLike | None = None
    ) -> IsotonicCalibrator:
        """Fit R on the PIT values of the predictive ``dist`` of the calibration rows.

        ``groups`` is ignored (the map is one for all rows).

        Returns
        -------
        self
        """
        from sklearn.isotonic import IsotonicRegression

        y = _check_y(y_cal, len(dist))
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
            raise RuntimeError("call fit(X_cal, y_cal) first")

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

    def cdf(self, X: npt.ArrayLike, y: npt.ArrayLike) -> np.ndarray:
        """Recalibrated CDF R(F(y)) at y (n,) for the rows of X."""
        return self.cdf_of(_model_of(self).predict_dist(X), y)

    def cdf_of(self, dist: Any, y: npt.ArrayLike) -> np.ndarray:
        """R(F(y)) for the model's predictive ``dist``; y shaped (..., n)."""
        return self.recalibrate_probability(dist.cdf(y))

    def quantile(self, X: npt.ArrayLike, q: npt.ArrayLike) -> np.ndarray:
        """Recalibrated quantiles F^{-1}(R^{-1}(q)): q float -> (n,); (k,) -> (k, n)."""
        self._check_fitted()
        return self.quantile_of(_model_of(self).predict_dist(X), q)

    def quantile_of(self, dist: Any, q: npt.ArrayLike) -> np.ndarray:
        """F^{-1}(R^{-1}(q)) of the predictive ``dist`` (shapes as :meth:`quantile`)."""
        self._check_fitted()
        qa, scalar = _quantile_shape(q)
        out = np.asarray(dist.quantile(self.inverse_probability(qa)), dtype=float)
        out = out.reshape(qa.size, len(dist))
        return out[0] if scalar else out

    def interval(
        self, X: npt.ArrayLike, level: float = 0.9
    ) -> tuple[np.ndarray, np.ndarray]:
        """Recalibrated central interval at ``level``: (lower (n,), upper (n,))."""
        return self.interval_of(_model_of(self).predict_dist(X), level)

    def interval_of(
        self, dist: Any, level: float = 0.9, groups: npt.ArrayLike | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Recalibrated central interval of ``dist`` (``groups`` is unused)."""
        lv = _check_level(level)
        a = 0.5 * (1.0 - lv)
        qs = self.quantile_of(dist, np.array([a, 1.0 - a]))
        return qs[0], qs[1]


class LeadTimeConformal:
    """One split-conformal margin per lead time, on precomputed intervals.

    For multi-step rollouts: a k-step-ahead interval's error grows with k, so
    each lead is calibrated on its own residuals (CQR score
    s = max(lo - y, y - hi) of the interval at that lead).

    Parameters
    ----------
    level : float
        Nominal level of the intervals given (e.g. 0.9 for ``lead4_lo90``).

    Attributes
    ----------
    margins_ : dict of int to float
        q̂ per lead time (in the target's units).
    """

    def __init__(self, level: float = 0.9) -> None:
        self.level = level

    def fit(
        self,
        intervals: Mapping[int, tuple[npt.ArrayLike, npt.ArrayLike, npt.ArrayLike]],
    ) -> LeadTimeConformal:
        """Fit one margin per lead.

        Parameters
        ----------
        intervals : mapping lead -> (lower (n,), upper (n,), realised y (n,))
            Calibration intervals at each lead time with what happened.

        Returns
        -------
        self
        """
        lv = _check_level(self.level)
        self.margins_: dict[int, float] = {}
        for lead, (lo, hi, y) in intervals.items():
            lo_a, hi_a = np.asarray(lo, float), np.asarray(hi, float)
            ya = _check_y(y, lo_a.size)
            ok = np.isfinite(lo_a) & np.isfinite(hi_a)
            s = np.maximum(lo_a[ok] - ya[ok], ya[ok] - hi_a[ok])
            self.margins_[int(lead)] = conformal_margin(s, lv)
        return self

    def apply(
        self, lead: int, lower: npt.ArrayLike, upper: npt.ArrayLike
    ) -> tuple[np.ndarray, np.ndarray]:
        """Calibrated (lower, upper) of intervals at ``lead``."""
        if not hasattr(self, "margins_"):
            raise RuntimeError("call fit(intervals) first")
        if int(lead) not in self.margins_:
            raise KeyError(
                f"lead {lead} was not calibrated; have {sorted(self.margins_)}"
            )
        lo, hi = np.asarray(lower, float), np.asarray(upper, float)
        q = np.maximum(self.margins_[int(lead)], -0.5 * (hi - lo))
        return lo - q, hi + q

    @staticmethod
    def from_records(
        records: Sequence[Mapping[str, Any]],
        realised: npt.ArrayLike,
        leads: Sequence[int] = (1, 4, 24, 96),
        level: float = 0.9,
    ) -> dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """Intervals per lead from receding-horizon records (``CCRMPC.records``).

        Parameters
        ----------
        records : sequence of dict
            One per control step, with ``lead{k}_lo{L}`` / ``lead{k}_hi{L}``
            (L = 100·level) predicted at that step for k steps ahead, and the
            step index ``k`` (default: the record's position).
        realised : array (n_steps + 1,)
            Measured target at each step: the interval for lead k made at step
            s is scored against ``realised[s + k]`` (as the closed loop's
            ``coverage_90``).
        leads : sequence of int
        level : float

        Returns
        -------
        dict lead -> (lower, upper, y)
            Only the steps whose target k steps ahead was measured, and whose
            record holds that lead.
        """
        y = np.asarray(realised, dtype=float)
        tag = round(100 * _check_level(level))
        out = {}
        for k in leads:
            lo, hi, yy = [], [], []
            for i, rec in enumerate(records):
                key_lo, key_hi = f"lead{k}_lo{tag}", f"lead{k}_hi{tag}"
                step = int(rec.get("k", i))
                if key_lo not in rec or step + k >= y.size:
                    continue
                lo.append(rec[key_lo])
                hi.append(rec[key_hi])
                yy.append(y[step + k])
            if lo:
                out[int(k)] = (np.array(lo), np.array(hi), np.array(yy))
        return out


class ScaledVariance:
    """A model whose predictive variances are multiplied by ``factor``.

    ``factor < 1`` makes an overconfident model, ``> 1`` an underconfident one
    (negative controls of the calibration tests); a factor chosen on held-out
    data is the one-parameter recalibration ``BayesianCCR(calibration=
    "blocked_cv")`` also performs.  Mixture weights and means are unchanged.

    Parameters
    ----------
    model : object with ``predict_dist(X)``
    factor : float
        Positive multiplier of every component variance.
    """

    def __init__(self, model: Any, factor: float) -> None:
        if not (np.isfinite(factor) and factor > 0):
            raise ValueError(f"factor must be positive and finite, got {factor}")
        self.model = model
        self.factor = float(factor)

    def predict_dist(self, X: npt.ArrayLike) -> MixturePredictive | GaussianPredictive:
        """The wrapped model's predictive with variances × ``factor``."""
        d = self.model.predict_dist(X)
        if isinstance(d, MixturePredictive):
            return MixturePredictive(d.weights, d.means, d.variances * self.factor)
        return GaussianPredictive(d.mean, d.var * self.factor)

    def gate_proba(self, X: npt.ArrayLike) -> np.ndarray:
        """The wrapped model's gate probabilities (for the Mondrian taxonomy)."""
        return gate_taxonomy_source(self.model).gate_proba(X)

    def __getattr__(self, name: str) -> Any:
        # Everything else (spec, n_features_in_, ...) is the wrapped model's.
        if name == "model":
            raise AttributeError(name)
        return getattr(self.model, name)


def gate_taxonomy_source(model: Any) -> Any:
    """The object carrying ``gate_proba``: ``model`` itself or its ``estimator``."""
    if hasattr(model, "gate_proba"):
        return model
    est = getattr(model, "estimator", None)
    if est is None or not hasattr(est, "gate_proba"):
        raise TypeError(f"{type(model).__name__} has no gate_proba")
    return est
