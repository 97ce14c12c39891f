"""Predictive distributions returned by ``predict_dist``.

Two classes, one interface (DESIGN.md, "Interfaces"):

- :class:`GaussianPredictive` — independent N(mean_i, var_i) per row.
- :class:`MixturePredictive` — per row a Gaussian mixture
  Σ_l w_il N(μ_il, σ²_il): the soft-gated CCR predictive of Eqn 29
  (w = gate probabilities g_l(x), μ, σ² = expert predictive moments), or an
  equal-weight mixture over posterior draws (a BNN).

Both are *predictive* distributions of an observation y: the variances include
observation noise. Both keep their parameters, so nothing is lost by
collapsing a mixture to a Gaussian (:meth:`MixturePredictive.to_gaussian` is
the moment-matched one and must be asked for).

Methods shared by both: ``mean``, ``var``, ``std`` (arrays (n,)),
``quantile(q)``, ``interval(level)``, ``cdf(y)``, ``sample(n_draws, seed)``,
``log_prob(y)``, ``crps(y)``, ``len()`` and row slicing ``dist[rows]``.
Mixture quantiles invert the mixture CDF with a vectorised safeguarded Newton
solver on the exact bracket [min_l Q_l(q), max_l Q_l(q)] (Q_l the component
quantiles), accurate to 1e-10 in y.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
from scipy import special

from bayes_ccr.metrics import crps_gaussian, crps_mixture

if TYPE_CHECKING:
    import numpy.typing as npt

__all__ = ["GaussianPredictive", "MixturePredictive", "mixture_moments"]

_LOG_2PI = float(np.log(2.0 * np.pi))


def mixture_moments(weights: Any, means: Any, variances: Any) -> tuple[Any, Any]:
    """Mean and variance of Gaussian mixtures, row by row.

    Works on numpy arrays and on torch tensors alike (only ``*``, ``-`` and
    ``.sum`` are used), so the estimator's torch path shares the formula.

    Parameters
    ----------
    weights, means, variances : arrays of shape (n, n_components)
        Mixture weights (rows sum to one), component means and variances.

    Returns
    -------
    mean, var : arrays of shape (n,)
        ``mean = Σ w μ`` and ``var = Σ w (σ² + (μ - mean)²)`` (law of total
        variance, written with centred means so it stays non-negative).
    """
    mean = (weights * means).sum(-1)
    dev = means - mean[..., None]
    var = (weights * (variances + dev * dev)).sum(-1)
    return mean, var


def _as_rng(seed: int | np.random.Generator | None) -> np.random.Generator:
    return np.random.default_rng(seed)


def _check_q(q: npt.ArrayLike) -> tuple[np.ndarray, bool]:
    qa = np.asarray(q, dtype=float)
    if qa.ndim > 1:
        raise ValueError(f"q must be a float or a 1-D array, got shape {qa.shape}")
    if not np.all((qa > 0.0) & (qa < 1.0)):
        raise ValueError(f"q must lie strictly inside (0, 1), got {qa.tolist()!r}")
    return qa, qa.ndim == 0


def _check_level(level: float) -> float:
    lv = float(level)
    if not 0.0 < lv < 1.0:
        raise ValueError(f"level must lie strictly inside (0, 1), got {level}")
    return lv


def _row_index(key: Any) -> Any:
    """Turn an integer row key into a slice so that rows keep their axis."""
    if isinstance(key, (int, np.integer)):
        return slice(int(key), int(key) + 1 if int(key) != -1 else None)
    return key


class _RowPredictive:
    """What both predictive classes share: moments, row checks, intervals."""

    _mean: np.ndarray
    _var: np.ndarray

    @property
    def mean(self) -> np.ndarray:
        """Predictive means, shape (n,)."""
        return self._mean

    @property
    def var(self) -> np.ndarray:
        """Predictive variances (with observation noise), shape (n,)."""
        return self._var

    @property
    def std(self) -> np.ndarray:
        """Predictive standard deviations, shape (n,)."""
        return np.sqrt(self._var)

    def __len__(self) -> int:
        return int(self._mean.shape[0])

    def _check_y(self, y: npt.ArrayLike, *, one_d: bool = False) -> np.ndarray:
        ya = np.asarray(y, dtype=float)
        if ya.ndim == 0 or ya.shape[-1] != len(self):
            raise ValueError(
                f"y must have a last axis of length {len(self)}, got {ya.shape}"
            )
        if one_d and ya.ndim != 1:
            raise ValueError(f"y must be 1-D (n,), got shape {ya.shape}")
        return ya

    def quantile(self, q: npt.ArrayLike) -> np.ndarray:  # pragma: no cover
        raise NotImplementedError

    def interval(self, level: float = 0.9) -> tuple[np.ndarray, np.ndarray]:
        """Central interval of probability ``level``: (lower (n,), upper (n,))."""
        lv = _check_level(level)
        a = 0.5 * (1.0 - lv)
        qs = self.quantile(np.array([a, 1.0 - a]))
        return qs[0], qs[1]


def _n_draws(n_draws: int) -> int:
    if int(n_draws) != n_draws or n_draws < 1:
        raise ValueError(f"n_draws must be a positive integer, got {n_draws}")
    return int(n_draws)


class GaussianPredictive(_RowPredictive):
    """Independent Gaussian predictive distributions N(mean_i, var_i), one a row.

    Predictive: ``var`` includes observation noise.

    Parameters
    ----------
    mean : array of shape (n,)
        Predictive means.
    var : array of shape (n,)
        Predictive variances, all strictly positive and finite.
    """

    def __init__(self, mean: npt.ArrayLike, var: npt.ArrayLike) -> None:
        m = np.array(mean, dtype=float)
        v = np.array(var, dtype=float)
        if m.ndim != 1:
            raise ValueError(f"mean must be 1-D (n,), got shape {m.shape}")
        if v.shape != m.shape:
            raise ValueError(
                f"var must have the shape of mean {m.shape}, got {v.shape}"
            )
        if not np.all(np.isfinite(m)):
            raise ValueError("mean must be finite")
        if not np.all(np.isfinite(v)) or np.any(v <= 0):
            raise ValueError("var must be finite and strictly positive")
        self._mean = m
        self._var = v

    def __getitem__(self, key: Any) -> GaussianPredictive:
        k = _row_index(key)
        return GaussianPredictive(self._mean[k], self._var[k])

    def __repr__(self) -> str:
        return f"GaussianPredictive(n={len(self)})"

    def quantile(self, q: npt.ArrayLike) -> np.ndarray:
        """Quantiles: q float -> (n,); q 1-D of length k -> (k, n)."""
        qa, scalar = _check_q(q)
        z = special.ndtri(np.atleast_1d(qa))[:, None]
        out = self._mean[None, :] + z * self.std[None, :]
        return out[0] if scalar else out

    def cdf(self, y: npt.ArrayLike) -> np.ndarray:
        """P(Y <= y) for y of shape (..., n)."""
        ya = self._check_y(y)
        return special.ndtr((ya - self._mean) / self.std)

    def log_prob(self, y: npt.ArrayLike) -> np.ndarray:
        """Log predictive density at y of shape (..., n)."""
        ya = self._check_y(y)
        return -0.5 * (
            _LOG_2PI + np.log(self._var) + (ya - self._mean) ** 2 / self._var
        )

    def sample(
        self, n_draws: int, seed: int | np.random.Generator | None = None
    ) -> np.ndarray:
        """Draws from the predictive, shape (n_draws, n)."""
        rng = _as_rng(seed)
        z = rng.standard_normal((_n_draws(n_draws), len(self)))
        return self._mean + z * self.std

    def crps(self, y: npt.ArrayLike) -> np.ndarray:
        """CRPS at y (n,), closed form (:func:`bayes_ccr.metrics.crps_gaussian`)."""
        ya = self._check_y(y, one_d=True)
        return crps_gaussian(ya, self._mean, self.std)

    def to_gaussian(self) -> GaussianPredictive:
        """Itself (already Gaussian); for symmetry with the mixture."""
        return self


class MixturePredictive(_RowPredictive):
    """Gaussian-mixture predictive distributions, one mixture a row.

    p(y_i) = Σ_l w_il N(y_i; μ_il, σ²_il). Predictive: the component
    variances include observation noise. The components are kept.

    Parameters
    ----------
    weights : array of shape (n, n_components)
        Non-negative, every row summing to one (to 1e-6; then renormalised).
    means : array of shape (n, n_components)
        Component means.
    variances : array of shape (n, n_components)
        Component variances, strictly positive and finite.
    """

    def __init__(
        self, weights: npt.ArrayLike, means: npt.ArrayLike, variances: npt.ArrayLike
    ) -> None:
        w = np.array(weights, dtype=float)
        m = np.array(means, dtype=float)
        v = np.array(variances, dtype=float)
        if w.ndim != 2:
            raise ValueError(
                f"weights must be 2-D (n, n_components), got shape {w.shape}"
            )
        if m.shape != w.shape:
            raise ValueError(
                f"means must have the shape of weights {w.shape}, got {m.shape}"
            )
        if v.shape != w.shape:
            raise ValueError(
                f"variances must have the shape of weights {w.shape}, got {v.shape}"
            )
        if w.shape[1] < 1:
            raise ValueError("weights must have at least one component")
        if not np.all(np.isfinite(w)) or np.any(w < 0):
            raise ValueError("weights must be finite and non-negative")
        total = w.sum(axis=1, keepdims=True)  # once: the check and the division
        if not np.all(np.abs(total - 1.0) <= 1e-6):
            raise ValueError("weights must sum to one in every row")
        if not np.all(np.isfinite(m)):
            raise ValueError("means must be finite")
        if not np.all(np.isfinite(v)) or np.any(v <= 0):
            raise ValueError("variances must be finite and strictly positive")
        w = w / total
        self._w, self._m, self._v = w, m, v
        mean, var = mixture_moments(w, m, v)
        self._mean, self._var = mean, var

    @classmethod
    def equal_weights(
        cls, means: npt.ArrayLike, variances: npt.ArrayLike
    ) -> MixturePredictive:
        """Equal-weight mixture, e.g. over posterior draws (arrays (n, n_draws))."""
        m = np.asarray(means, dtype=float)
        if m.ndim != 2:
            raise ValueError(
                f"means must be 2-D (n, n_components), got shape {m.shape}"
            )
        w = np.full(m.shape, 1.0 / m.shape[1])
        return cls(w, m, variances)

    @property
    def weights(self) -> np.ndarray:
        """Mixture weights, shape (n, n_components)."""
        return self._w

    @property
    def means(self) -> np.ndarray:
        """Component means, shape (n, n_components)."""
        return self._m

    @property
    def variances(self) -> np.ndarray:
        """Component predictive variances, shape (n, n_components)."""
        return self._v

    @property
    def n_components(self) -> int:
        """Number of mixture components."""
        return int(self._w.shape[1])

    def __getitem__(self, key: Any) -> MixturePredictive:
        k = _row_index(key)
        return MixturePredictive(self._w[k], self._m[k], self._v[k])

    def __repr__(self) -> str:
        return f"MixturePredictive(n={len(self)}, n_components={self.n_components})"

    def cdf(self, y: npt.ArrayLike) -> np.ndarray:
        """P(Y <= y) = Σ_l w_l Φ((y - μ_l)/σ_l) for y of shape (..., n)."""
        ya = self._check_y(y)
        z = (ya[..., None] - self._m) / np.sqrt(self._v)
        return np.sum(self._w * special.ndtr(z), axis=-1)

    def log_prob(self, y: npt.ArrayLike) -> np.ndarray:
        """Log predictive density at y of shape (..., n), by log-sum-exp."""
        ya = self._check_y(y)
        with np.errstate(divide="ignore"):
            logw = np.log(self._w)
        comp = -0.5 * (
            _LOG_2PI + np.log(self._v) + (ya[..., None] - self._m) ** 2 / self._v
        )
        return special.logsumexp(logw + comp, axis=-1)

    def quantile(self, q: npt.ArrayLike) -> np.ndarray:
        """Quantiles by inverting the mixture CDF: q float -> (n,); (k,) -> (k, n).

        Solved per (q, row) on the bracket [min_l Q_l(q), max_l Q_l(q)], which
        contains the answer because the mixture CDF is a convex combination of
        the component CDFs. Newton steps are kept inside the bracket (bisection
        otherwise), until |F(x) - q| <= 1e-13 or x is pinned to machine
        precision.
        """
        qa, scalar = _check_q(q)
        qq = np.atleast_1d(qa)[:, None]  # (k, 1)
        sd = np.sqrt(self._v)
        comp_q = self._m[None] + special.ndtri(qq)[..., None] * sd[None]  # (k, n, L)
        lo = comp_q.min(axis=-1)
        hi = comp_q.max(axis=-1)
        x = 0.5 * (lo + hi)
        eps = np.finfo(float).eps
        for _ in range(300):
            z = (x[..., None] - self._m) / sd
            f = np.sum(self._w * special.ndtr(z), axis=-1) - qq
            xtol = 4 * eps * np.maximum(1.0, np.abs(x))
            conv = (np.abs(f) <= 1e-13) | (hi - lo <= xtol)
            if np.all(conv):
                break
            dens = np.sum(
                self._w * np.exp(-0.5 * z * z) / (np.sqrt(2 * np.pi) * sd), axis=-1
            )
            lo = np.where(f < 0, x, lo)
            hi = np.where(f > 0, x, hi)
            with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
                newton = x - f / dens
            ok = np.isfinite(newton) & (newton >= lo) & (newton <= hi)
            x_new = np.where(ok, newton, 0.5 * (lo + hi))
            # A Newton step below machine precision is as good as it gets.
            stalled = np.abs(x_new - x) <= xtol
            x = np.where(conv, x, x_new)
            if np.all(conv | stalled):
                break
        return x[0] if scalar else x

    def sample(
        self, n_draws: int, seed: int | np.random.Generator | None = None
    ) -> np.ndarray:
        """Draws from the mixtures, shape (n_draws, n): component, then Gaussian."""
        nd = _n_draws(n_draws)
        rng = _as_rng(seed)
        cum = np.cumsum(self._w, axis=1)
        u = rng.random((nd, len(self)))
        # Component index = number of cumulative weights below u (inverse CDF).
        idx = np.sum(u[..., None] >= cum[None], axis=-1)
        idx = np.minimum(idx, self.n_components - 1)
        rows = np.arange(len(self))[None, :]
        z = rng.standard_normal((nd, len(self)))
        return self._m[rows, idx] + z * np.sqrt(self._v[rows, idx])

    def crps(self, y: npt.ArrayLike) -> np.ndarray:
        """CRPS at y (n,), closed form (:func:`bayes_ccr.metrics.crps_mixture`)."""
        ya = self._check_y(y, one_d=True)
        return crps_mixture(ya, self._w, self._m, self._v)

    def to_gaussian(self) -> GaussianPredictive:
        """Moment-matched Gaussian N(mean, var) (loses multimodality)."""
        return GaussianPredictive(self._mean, self._var)

    def hard(self) -> GaussianPredictive:
        """Hard gating, the paper's CCR: the component of largest weight per row.

        Ties go to the lowest component index (``np.argmax``).
        """
        idx = np.argmax(self._w, axis=1)
        rows = np.arange(len(self))
        return GaussianPredictive(self._m[rows, idx], self._v[rows, idx])
