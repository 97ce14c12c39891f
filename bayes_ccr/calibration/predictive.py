"""A model's predictive with intervals from a fitted calibrator, for any model.

(``BayesianCCR`` no longer returns it: its ``calibration`` acts inside the
mixture, which keeps a density and a sampler; this wrapper is for other
models and for comparing the calibrators of
:mod:`bayes_ccr.calibration.conformal` and :mod:`bayes_ccr.calibration.isotonic`
on one predictive.)

:class:`RecalibratedPredictive` keeps the model's own (uncalibrated) mixture as
``base`` and a fitted calibrator, and answers the predictive interface through
the calibrator where the method defines an answer.  What each method gives:

============  =====================================  ==================================
member        conformal / mondrian                   isotonic (Kuleshov et al. 2018)
============  =====================================  ==================================
interval      split-conformal (CQR) interval         F^{-1}(R^{-1}(a)), a = (1 ± l)/2
quantile      end of the conformal central interval  F^{-1}(R^{-1}(q))
              of level |2q - 1| (q = 0.5: the base
              median)
cdf           NotImplementedError                    R(F(y))
sample        NotImplementedError                    inverse transform of R∘F
crps          NotImplementedError                    numerical, from 400 quantiles
log_prob      NotImplementedError                    NotImplementedError
mean/var/std  the base mixture's                     the base mixture's
============  =====================================  ==================================

Conformal prediction calibrates a set of central intervals, not a
distribution: there is no recalibrated density, CDF or sampler to give, and
returning the base mixture's would silently drop the recalibration the user
asked for, so those raise with a pointer to ``.base``.  The isotonic map R is
piecewise linear with flat steps, so R∘F has no usable density either.
``mean``/``var``/``std`` stay the base mixture's moments (the point forecast and
the scale a rollout propagates); the recalibration acts on intervals and
quantiles.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt
from scipy import special

from bayes_ccr.ccr.predictive import _check_q, _row_index

__all__ = ["RECALIBRATIONS", "RecalibratedPredictive", "crps_from_quantiles"]

#: Methods :class:`RecalibratedPredictive` wraps.
RECALIBRATIONS = ("conformal", "mondrian", "isotonic")

_CRPS_QUANTILES = 400


def crps_from_quantiles(
    quantile: Any, y: npt.ArrayLike, n_quantiles: int = _CRPS_QUANTILES
) -> np.ndarray:
    """CRPS from a quantile function: 2 ∫_0^1 ρ_τ(y - Q(τ)) dτ (midpoint rule).

    Parameters
    ----------
    quantile : callable ``q (k,) -> (k, n)``
        Quantile function of the n predictive distributions.
    y : array (n,)
    n_quantiles : int
        Midpoints τ_j = (j + 1/2)/k of the rule.

    Returns
    -------
    array (n,)
        CRPS per row (Gneiting & Raftery 2007, eq. 21, quantile-score form).
    """
    ya = np.asarray(y, dtype=float)
    tau = (np.arange(int(n_quantiles)) + 0.5) / int(n_quantiles)
    Q = np.asarray(quantile(tau), dtype=float)
    u = ya[None, :] - Q
    pinball = u * (tau[:, None] - (u < 0))
    return 2.0 * np.mean(pinball, axis=0)


def _components(dist: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    if hasattr(dist, "weights"):
        return dist.weights, dist.means, dist.variances
    m = np.asarray(dist.mean, dtype=float)[:, None]
    return np.ones_like(m), m, np.asarray(dist.var, dtype=float)[:, None]


def _ppf_elementwise(dist: Any, p: np.ndarray) -> np.ndarray:
    """Base quantiles at per-element probabilities p (k, n), by bisection.

    The answer lies between the smallest and largest component quantile at p
    (the mixture CDF is a convex combination of the component CDFs); 80
    halvings pin it to machine precision.
    """
    W, M, V = _components(dist)
    sd = np.sqrt(V)
    comp = M[None] + special.ndtri(p)[..., None] * sd[None]  # (k, n, L)
    lo, hi = comp.min(axis=-1), comp.max(axis=-1)
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        f = np.sum(W * special.ndtr((mid[..., None] - M) / sd), axis=-1)
        below = f < p
        lo = np.where(below, mid, lo)
        hi = np.where(below, hi, mid)
    return 0.5 * (lo + hi)


class RecalibratedPredictive:
    """A model's predictive with recalibrated intervals (see the module table).

    Predictive: for an observation y, observation noise included.

    Parameters
    ----------
    base : MixturePredictive or GaussianPredictive
        The model's own predictive of the n rows.
    method : {"conformal", "mondrian", "isotonic"}
    calibrator : fitted ConformalCalibrator, MondrianCalibrator or
        IsotonicCalibrator.
    groups : int array (n,), optional
        Regime of each row (required for ``"mondrian"``).
    """

    def __init__(
        self,
        base: Any,
        method: str,
        calibrator: Any,
        groups: npt.ArrayLike | None = None,
    ) -> None:
        if method not in RECALIBRATIONS:
            raise ValueError(
                f"method must be one of {list(RECALIBRATIONS)}, got {method!r}"
            )
        if method == "mondrian" and groups is None:
            raise ValueError("mondrian recalibration needs the regime of every row")
        self.base = base
        self.method = method
        self.calibrator = calibrator
        self.groups = None if groups is None else np.asarray(groups, dtype=int)

    # ------------------------------------------------------------ base moments
    @property
    def mean(self) -> np.ndarray:
        """Base mixture means, shape (n,) (recalibration leaves them)."""
        return np.asarray(self.base.mean)

    @property
    def var(self) -> np.ndarray:
        """Base mixture variances, shape (n,) (not recalibrated)."""
        return np.asarray(self.base.var)

    @property
    def std(self) -> np.ndarray:
        """Base mixture standard deviations, shape (n,) (not recalibrated)."""
        return np.asarray(self.base.std)

    @property
    def weights(self) -> np.ndarray:
        """Base mixture weights (n, n_components)."""
        return _components(self.base)[0]

    @property
    def means(self) -> np.ndarray:
        """Base component means (n, n_components)."""
        return _components(self.base)[1]

    @property
    def variances(self) -> np.ndarray:
        """Base component variances (n, n_components) (not recalibrated)."""
        return _components(self.base)[2]

    @property
    def n_components(self) -> int:
        """Components of the base mixture."""
        return int(self.weights.shape[1])

    def __len__(self) -> int:
        return len(self.base)

    def __getitem__(self, key: Any) -> RecalibratedPredictive:
        key = _row_index(key)
        g = None if self.groups is None else self.groups[key]
        return RecalibratedPredictive(self.base[key], self.method, self.calibrator, g)

    def __repr__(self) -> str:
        return f"RecalibratedPredictive(n={len(self)}, method={self.method!r})"

    # --------------------------------------------------------- recalibrated
    def interval(self, level: float = 0.9) -> tuple[np.ndarray, np.ndarray]:
        """Recalibrated central interval of ``level``: (lower (n,), upper (n,))."""
        return self.calibrator.interval(self.base, level, self.groups)

    def quantile(self, q: npt.ArrayLike) -> np.ndarray:
        """Recalibrated quantiles: q float -> (n,); q 1-D of length k -> (k, n).

        Conformal: the lower end of the level-(1 - 2q) interval for q < 0.5, the
        upper end of the level-(2q - 1) interval for q > 0.5, the base median
        at 0.5 (each level needs enough calibration rows for its margin).
        """
        qa, scalar = _check_q(q)
        if self.method == "isotonic":
            return np.asarray(self.calibrator.quantile(self.base, qa))
        rows = []
        for v in np.atleast_1d(qa):
            if np.isclose(v, 0.5, rtol=0.0, atol=1e-12):
                rows.append(np.asarray(self.base.quantile(0.5)))
                continue
            lo, hi = self.interval(abs(2.0 * float(v) - 1.0))
            rows.append(lo if v < 0.5 else hi)
        out = np.stack(rows)
        return out[0] if scalar else out

    def cdf(self, y: npt.ArrayLike) -> np.ndarray:
        """Isotonic: R(F(y)) for y shaped (..., n)."""
        self._needs_isotonic("cdf")
        return np.asarray(self.calibrator.cdf(self.base, y))

    def sample(
        self, n_draws: int, seed: int | np.random.Generator | None = None
    ) -> np.ndarray:
        """Isotonic: draws (n_draws, n) of R∘F by inverse transform."""
        self._needs_isotonic("sample")
        if int(n_draws) != n_draws or n_draws < 1:
            raise ValueError(f"n_draws must be a positive integer, got {n_draws}")
        u = np.random.default_rng(seed).random((int(n_draws), len(self)))
        return _ppf_elementwise(self.base, self.calibrator.inverse_probability(u))

    def crps(self, y: npt.ArrayLike) -> np.ndarray:
        """Isotonic: CRPS of R∘F at y (n,), from 400 quantiles (midpoint rule)."""
        self._needs_isotonic("crps")
        ya = np.asarray(y, dtype=float)
        if ya.shape != (len(self),):
            raise ValueError(f"y must be 1-D ({len(self)},), got shape {ya.shape}")
        return crps_from_quantiles(self.quantile, ya)

    def log_prob(self, y: npt.ArrayLike) -> np.ndarray:
        """Not defined for a recalibrated predictive (see the module docstring)."""
        raise NotImplementedError(
            f"{self.method} recalibration defines no predictive density: the "
            + (
                "isotonic map is piecewise linear with flat steps"
                if self.method == "isotonic"
                else "conformal method calibrates intervals only"
            )
            + "; use .base.log_prob(y) for the uncalibrated mixture's"
        )

    def _needs_isotonic(self, what: str) -> None:
        if self.method != "isotonic":
            raise NotImplementedError(
                f"{what} is not defined under {self.method} recalibration, which "
                "calibrates central intervals only; use .base."
                f"{what}(...) for the uncalibrated mixture, or "
                "the isotonic method for a recalibrated CDF"
            )
