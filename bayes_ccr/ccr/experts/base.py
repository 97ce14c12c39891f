"""What every CCR expert shares: the interface, input checks and state helpers.

An expert is a single-output probabilistic regressor fitted on one cluster.
The estimator relies on this interface (bayes_ccr/ccr/CONTRACT.md):

- ``fit(X, y, sample_weight=None) -> self``; ``sample_weight`` are EM
  responsibilities (each expert documents how it uses them). The base class
  validates the data and calls the expert's ``_fit``;
- ``predict_moments(X) -> (mean, var)``: *predictive* moments, observation
  noise included, numpy float64 arrays (n,);
- ``supports_torch`` and ``predict_moments_torch(X)``: the same numbers as
  float64 tensors differentiable in ``X``;
- ``min_samples``: the fewest rows the expert can be fitted on;
- ``get_state() -> (meta, arrays)`` and ``from_state(meta, arrays)``: the save
  format (JSON-safe dict + dict of numpy arrays, no pickle).

The built-in experts are dataclasses of their hyper-parameters (``__init__``
stores them and nothing else, as scikit-learn asks), so :meth:`Expert.get_params`
reads them from the fields.
"""

from __future__ import annotations

import dataclasses
from abc import ABC, abstractmethod
from typing import TYPE_CHECKING, Any, ClassVar, Self

import numpy as np
from sklearn.exceptions import NotFittedError

from bayes_ccr.ccr.predictive import GaussianPredictive

if TYPE_CHECKING:
    import numpy.typing as npt
    import torch

__all__ = [
    "MIN_WEIGHT",
    "STATE_VERSION",
    "Expert",
    "check_X",
    "check_X_torch",
    "check_at_least",
    "check_positive",
    "check_state",
    "check_training_data",
    "weighted_standardisation",
]

STATE_VERSION = 1
#: Rows with a smaller weight are dropped by the GP and BNN experts: their
#: noise σ²/w would be huge and only cost time.
MIN_WEIGHT = 1e-3
# How get_params turns a field into JSON, by its declared type.
_JSON_BY_TYPE: dict[str, Any] = {
    "int": int,
    "float": float,
    "float | None": lambda v: None if v is None else float(v),
}


def check_training_data(
    X: npt.ArrayLike, y: npt.ArrayLike, sample_weight: npt.ArrayLike | None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Validate a training set; returns float64 copies (X (n, d), y (n,), w (n,)).

    ``sample_weight`` defaults to ones; it must be finite, non-negative and not
    all zero.
    """
    Xa = np.array(X, dtype=np.float64)
    ya = np.array(y, dtype=np.float64)
    if Xa.ndim != 2:
        raise ValueError(f"X must be 2-D (n_samples, n_features), got shape {Xa.shape}")
    if Xa.shape[1] < 1:
        raise ValueError("X must have at least one feature column")
    if ya.ndim != 1 or ya.shape[0] != Xa.shape[0]:
        raise ValueError(
            f"y must be 1-D with one value per row of X ({Xa.shape[0]}), "
            f"got shape {ya.shape}"
        )
    if Xa.shape[0] == 0:
        raise ValueError("X and y are empty")
    if not np.all(np.isfinite(Xa)):
        raise ValueError("X contains NaN or infinite values")
    if not np.all(np.isfinite(ya)):
        raise ValueError("y contains NaN or infinite values")
    if sample_weight is None:
        wa = np.ones(Xa.shape[0])
    else:
        wa = np.array(sample_weight, dtype=np.float64)
        if wa.shape != ya.shape:
            raise ValueError(
                f"sample_weight must have shape {ya.shape} (one per row), "
                f"got {wa.shape}"
            )
        if not np.all(np.isfinite(wa)) or np.any(wa < 0):
            raise ValueError("sample_weight must be finite and non-negative")
        if not np.any(wa > 0):
            raise ValueError("sample_weight is zero for every row")
    return Xa, ya, wa


def check_X(X: npt.ArrayLike, n_features: int) -> np.ndarray:
    """Validate prediction inputs: float64 (n, n_features), finite."""
    Xa = np.asarray(X, dtype=np.float64)
    if Xa.ndim != 2 or Xa.shape[1] != n_features:
        raise ValueError(
            f"X must be 2-D with {n_features} feature columns, got shape {Xa.shape}"
        )
    if not np.all(np.isfinite(Xa)):
        raise ValueError("X contains NaN or infinite values")
    return Xa


def check_X_torch(X: torch.Tensor, n_features: int) -> torch.Tensor:
    """Validate a torch input: float64 tensor (n, n_features)."""
    import torch

    if not isinstance(X, torch.Tensor):
        raise TypeError(f"X must be a torch.Tensor, got {type(X).__name__}")
    if X.ndim != 2 or X.shape[1] != n_features:
        raise ValueError(
            f"X must be 2-D with {n_features} feature columns, got shape "
            f"{tuple(X.shape)}"
        )
    if X.dtype != torch.float64:
        raise ValueError(f"X must be float64 (torch.float64), got {X.dtype}")
    return X


def check_at_least(name: str, value: Any, low: int) -> None:
    """Raise a ValueError unless ``int(value) >= low`` (a count setting)."""
    if int(value) < low:
        raise ValueError(f"{name} must be >= {low}, got {value!r}")


def check_positive(name: str, value: Any) -> None:
    """Raise a ValueError unless ``value > 0``."""
    if not value > 0:
        raise ValueError(f"{name} must be positive, got {value!r}")


def weighted_standardisation(y: np.ndarray, w: np.ndarray) -> tuple[float, float]:
    """Weighted mean and standard deviation of y (scale 1.0 if y is constant).

    Weights enter as frequencies, so 0/1 weights give the subset's numbers.
    """
    total = float(np.sum(w))
    mean = float(np.sum(w * y) / total)
    var = float(np.sum(w * (y - mean) ** 2) / total)
    scale = float(np.sqrt(var)) if var > 1e-24 * max(1.0, mean * mean) else 1.0
    return mean, scale


def check_state(meta: dict[str, Any], name: str) -> None:
    """Check that ``meta`` was written by ``get_state`` of expert ``name``."""
    if not isinstance(meta, dict):
        raise TypeError(f"meta must be a dict, got {type(meta).__name__}")
    if meta.get("expert") != name:
        raise ValueError(f"state is for expert {meta.get('expert')!r}, not {name!r}")
    if meta.get("state_version") != STATE_VERSION:
        raise ValueError(
            f"expert state version {meta.get('state_version')!r} is not the "
            f"supported version {STATE_VERSION}"
        )


class Expert(ABC):
    """Base class of the CCR experts (see the module docstring for the contract)."""

    name: ClassVar[str]
    supports_torch: ClassVar[bool] = True

    @property
    @abstractmethod
    def min_samples(self) -> int:
        """Fewest training rows (with positive weight) the expert accepts."""

    def fit(
        self,
        X: npt.ArrayLike,
        y: npt.ArrayLike,
        sample_weight: npt.ArrayLike | None = None,
    ) -> Self:
        """Fit on X (n, d) and y (n,); returns self.

        ``sample_weight`` (n,), finite and non-negative (default ones), are EM
        responsibilities; the class docstring says how the expert uses them.
        """
        self._check_params()
        Xa, ya, w = check_training_data(X, y, sample_weight)
        self._fit(Xa, ya, w)
        self.n_features_in_ = Xa.shape[1]
        return self

    @abstractmethod
    def _check_params(self) -> None:
        """Raise a ValueError on an invalid hyper-parameter."""

    @abstractmethod
    def _fit(self, X: np.ndarray, y: np.ndarray, w: np.ndarray) -> None:
        """Fit on validated float64 data: X (n, d), y (n,), weights w (n,)."""

    @abstractmethod
    def predict_moments(self, X: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Predictive mean and variance (noise included), arrays (n,)."""

    @abstractmethod
    def predict_moments_torch(
        self, X: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Predictive mean and variance as float64 tensors differentiable in X."""

    @abstractmethod
    def get_state(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        """(meta, arrays): a JSON-safe dict and a dict of numpy arrays."""

    @classmethod
    @abstractmethod
    def from_state(cls, meta: dict[str, Any], arrays: dict[str, np.ndarray]) -> Self:
        """Rebuild a fitted expert from :meth:`get_state`'s output."""

    def get_params(self) -> dict[str, Any]:
        """Constructor arguments, JSON-safe (``random_state`` is not kept).

        Read from the dataclass fields: ints and floats converted by their
        declared type, a field's ``metadata["json"]`` function where it has one.
        """
        out = {}
        for f in dataclasses.fields(self):  # type: ignore[arg-type]
            if f.name == "random_state":
                continue
            to_json = f.metadata.get("json", _JSON_BY_TYPE.get(str(f.type)))
            value = getattr(self, f.name)
            out[f.name] = value if to_json is None else to_json(value)
        return out

    def _state_meta(self, **rest: Any) -> dict[str, Any]:
        """The head of ``get_state``'s meta (expert, version, params), then ``rest``."""
        return {
            "expert": self.name,
            "state_version": STATE_VERSION,
            "params": self.get_params(),
            **rest,
        }

    def _scaling_meta(self, **rest: Any) -> dict[str, Any]:
        """``y_mean_`` and ``y_scale_`` for a saved state, then ``rest``."""
        return {"y_mean": self.y_mean_, "y_scale": self.y_scale_, **rest}

    def _set_scaling(self, fitted: dict[str, Any]) -> None:
        """Inverse of :meth:`_scaling_meta` (the y standardisation only)."""
        self.y_mean_, self.y_scale_ = float(fitted["y_mean"]), float(fitted["y_scale"])

    @classmethod
    def _unfitted_from(cls, meta: dict[str, Any]) -> Self:
        """A new expert with the params of a checked ``get_state`` meta."""
        check_state(meta, cls.name)
        return cls(**meta["params"])

    @property
    def is_fitted(self) -> bool:
        """Whether :meth:`fit` (or :meth:`from_state`) has run."""
        return hasattr(self, "n_features_in_")

    def _check_fitted(self) -> None:
        if not self.is_fitted:
            raise NotFittedError(
                f"this {type(self).__name__} is not fitted yet; call fit(X, y) first"
            )

    def _check_min_samples(self, w: np.ndarray) -> None:
        n_pos = int(np.count_nonzero(w > 0))
        if n_pos < self.min_samples:
            raise ValueError(
                f"{type(self).__name__} needs at least {self.min_samples} rows with "
                f"positive sample_weight, got {n_pos}"
            )

    def _kept_rows(
        self, X: np.ndarray, y: np.ndarray, w: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The rows of weight >= :data:`MIN_WEIGHT`, checked against min_samples."""
        keep = w >= MIN_WEIGHT
        self._check_min_samples(np.where(keep, w, 0.0))
        return X[keep], y[keep], w[keep]

    def predict(self, X: npt.ArrayLike) -> np.ndarray:
        """Predictive mean, shape (n,)."""
        return self.predict_moments(X)[0]

    def predict_dist(self, X: npt.ArrayLike) -> GaussianPredictive:
        """Gaussian predictive (moments of :meth:`predict_moments`), noise included."""
        mean, var = self.predict_moments(X)
        return GaussianPredictive(mean, var)
