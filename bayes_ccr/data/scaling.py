"""Min-max scaling of Eqn 28 (Etienam et al.) and the weighted pair used for clustering.

Each input column is mapped to [0, 1] by its training minimum and maximum. For
clustering, the target enters K-means scaled the same way and multiplied by a
weight C, so the jumps in y dominate the cluster geometry: the paper uses
C = 10·d (d = number of inputs) for clustering and C = 1 for regression.

A constant column has no range; it is mapped to 0 (its range is set to 1) so
nothing divides by zero, and ``inverse_transform`` still restores it exactly.

:class:`RangeScaler` is not scikit-learn's ``MinMaxScaler``: its ``range_`` is
max − min (scikit-learn's ``scale_`` is 1/range) and its ``min_`` the data
minimum (scikit-learn's ``data_min_``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

__all__ = ["RangeScaler", "cluster_features", "cluster_weight"]


@dataclass
class RangeScaler:
    """Per-column min-max scaling to [0, 1], z = (x - min_) / range_.

    Invertible and serialisable.

    Attributes
    ----------
    min_ : ndarray of shape (n_features,)
        Training minimum of each column.
    range_ : ndarray of shape (n_features,)
        max - min, or 1 where a column is constant.
    constant_ : ndarray of bool, shape (n_features,)
        Columns that had no range in the training data.
    """

    min_: np.ndarray | None = None
    range_: np.ndarray | None = None
    constant_: np.ndarray | None = None

    def fit(self, X: npt.ArrayLike) -> RangeScaler:
        """Learn per-column minimum and range from ``X`` (n_samples, n_features)."""
        x = _as_2d(X)
        if x.shape[0] == 0:
            raise ValueError("cannot fit a scaler on zero rows")
        if not np.all(np.isfinite(x)):
            raise ValueError("cannot fit a scaler on NaN or infinite values")
        lo = x.min(axis=0)
        rng = x.max(axis=0) - lo
        const = rng <= 1e-12 * np.maximum(1.0, np.abs(lo))
        self.min_ = lo
        self.range_ = np.where(const, 1.0, rng)
        self.constant_ = const
        return self

    def _check(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if self.min_ is None or self.range_ is None:
            from sklearn.exceptions import NotFittedError

            raise NotFittedError("RangeScaler is not fitted; call fit(X) first")
        if x.shape[1] != self.min_.shape[0]:
            raise ValueError(
                f"X has {x.shape[1]} columns, the scaler was fitted on "
                f"{self.min_.shape[0]}"
            )
        return self.min_, self.range_

    def transform(self, X: npt.ArrayLike) -> np.ndarray:
        """Scale ``X``; values outside the training range map outside [0, 1]."""
        x = _as_2d(X)
        lo, sc = self._check(x)
        return (x - lo) / sc

    def fit_transform(self, X: npt.ArrayLike) -> np.ndarray:
        """Fit, then transform ``X``."""
        return self.fit(X).transform(X)

    def inverse_transform(self, Z: npt.ArrayLike) -> np.ndarray:
        """Undo :meth:`transform`."""
        z = _as_2d(Z)
        lo, sc = self._check(z)
        return z * sc + lo

    def to_dict(self) -> dict[str, Any]:
        """Plain-data form for saving with a model (JSON-safe lists).

        The range is stored under ``"scale"``, its name in saved models.
        """
        if self.min_ is None or self.range_ is None or self.constant_ is None:
            from sklearn.exceptions import NotFittedError

            raise NotFittedError("RangeScaler is not fitted; call fit(X) first")
        return {
            "min": self.min_.tolist(),
            "scale": self.range_.tolist(),
            "constant": self.constant_.tolist(),
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> RangeScaler:
        """Rebuild a scaler saved by :meth:`to_dict`, validating its content."""
        try:
            lo = np.asarray(data["min"], dtype=float)
            sc = np.asarray(data["scale"], dtype=float)
            const = np.asarray(data["constant"], dtype=bool)
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"invalid scaler data: {exc}") from exc
        if not (lo.ndim == 1 and lo.shape == sc.shape == const.shape):
            raise ValueError(
                "invalid scaler data: min, scale, constant differ in shape"
            )
        if not np.all(np.isfinite(lo)) or not np.all(sc > 0):
            raise ValueError(
                "invalid scaler data: non-finite min or non-positive range"
            )
        return cls(min_=lo, range_=sc, constant_=const)


def cluster_weight(n_features: int) -> float:
    """The paper's weight on the scaled target for clustering: C = 10·d."""
    if n_features < 1:
        raise ValueError(f"n_features must be >= 1, got {n_features}")
    return 10.0 * n_features


def cluster_features(
    X_scaled: npt.ArrayLike, y_scaled: npt.ArrayLike, weight: float | None = None
) -> np.ndarray:
    """Stack scaled inputs and C·(scaled target) for K-means (Eqn 28).

    ``weight`` defaults to :func:`cluster_weight` of the number of inputs.
    """
    x = _as_2d(X_scaled)
    y = np.asarray(y_scaled, dtype=float).reshape(-1)
    if y.shape[0] != x.shape[0]:
        raise ValueError(f"X has {x.shape[0]} rows but y has {y.shape[0]}")
    c = cluster_weight(x.shape[1]) if weight is None else float(weight)
    if c <= 0:
        raise ValueError(f"weight must be positive, got {c}")
    return np.hstack([x, c * y[:, None]])


def _as_2d(X: npt.ArrayLike) -> np.ndarray:
    x = np.asarray(X, dtype=float)
    if x.ndim == 1:
        x = x[:, None]
    if x.ndim != 2:
        raise ValueError(f"expected a 2-D array, got shape {x.shape}")
    return x
