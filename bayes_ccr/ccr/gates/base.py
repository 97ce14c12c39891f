"""What every gate shares: labels, input checks, the classes present, probabilities.

A gate g_l(x) gives the probability of each of L classes (clusters) at x.
Labels are hard (n,) ints in 0..L-1 or soft (n, L) probabilities (the EM
responsibilities). A class absent from the labels (possible after EM) gets
probability 0; if only one class is present, the gate is constant (that class
with probability 1).
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
import torch

from bayes_ccr.ccr.cluster import _seed_int

__all__ = ["Gate", "check_X", "constant_proba", "soft_labels", "spread_proba"]


def check_X(X: np.ndarray, n_features: int | None = None) -> np.ndarray:
    """Validate gate inputs: float64 (n, d), finite, d = ``n_features`` if given."""
    x = np.asarray(X, dtype=np.float64)
    if x.ndim != 2:
        raise ValueError(f"X must be 2-D (n_samples, n_features), got shape {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError("X contains NaN or infinite values")
    if n_features is not None and x.shape[1] != n_features:
        raise ValueError(
            f"X has {x.shape[1]} features, the gate was fitted on {n_features}"
        )
    return x


def soft_labels(labels: np.ndarray, n_rows: int, n_classes: int | None) -> np.ndarray:
    """Turn hard labels (n,) or soft labels (n, L) into an (n, L) probability array."""
    lab = np.asarray(labels)
    if lab.ndim == 1:
        if lab.shape[0] != n_rows:
            raise ValueError(f"labels has {lab.shape[0]} rows, X has {n_rows}")
        if lab.size and not np.issubdtype(lab.dtype, np.integer):
            if not np.all(lab == np.round(lab)):
                raise ValueError("hard labels must be integers")
            lab = lab.astype(np.int64)
        if lab.size and lab.min() < 0:
            raise ValueError("labels must be >= 0")
        L = int(lab.max()) + 1 if n_classes is None else int(n_classes)
        if lab.size and lab.max() >= L:
            raise ValueError(f"label {int(lab.max())} >= n_classes={L}")
        R = np.zeros((n_rows, L))
        R[np.arange(n_rows), lab] = 1.0
        return R
    if lab.ndim != 2 or lab.shape[0] != n_rows:
        raise ValueError(
            f"labels must be (n_samples,) or (n_samples, n_classes), got {lab.shape}"
        )
    R = np.asarray(lab, dtype=np.float64)
    if not np.all(np.isfinite(R)) or np.any(R < 0):
        raise ValueError("soft labels must be finite and non-negative")
    s = R.sum(axis=1)
    if np.any(np.abs(s - 1.0) > 1e-6):
        raise ValueError("soft label rows must sum to 1")
    return R / s[:, None]


def spread_proba(
    P: np.ndarray, classes: np.ndarray, n_classes: int, dtype: Any = np.float64
) -> np.ndarray:
    """Probabilities over the present ``classes`` put into all ``n_classes``
    columns (absent classes 0), clipped at 0 and renormalised row by row."""
    out = np.zeros((P.shape[0], n_classes), dtype=dtype)
    out[:, classes] = P
    out = np.clip(out, 0.0, None)
    return out / out.sum(axis=1, keepdims=True)


def constant_proba(
    n: int, classes: np.ndarray, n_classes: int, dtype: Any = np.float64
) -> np.ndarray:
    """The gate fitted on one class: probability 1 for ``classes[0]``, (n, L)."""
    P = np.zeros((n, n_classes), dtype=dtype)
    P[:, classes[0]] = 1.0
    return P


class Gate:
    """Shared bookkeeping: classes present, constant single-class case, state."""

    name: ClassVar[str] = ""
    supports_torch: ClassVar[bool] = False

    def __init__(self, random_state: int | np.random.Generator | None = None) -> None:
        # One integer seed, drawn once, so a Generator gives a reproducible gate.
        self.random_state = None if random_state is None else _seed_int(random_state)
        self.n_classes_: int | None = None
        self.n_features_: int | None = None
        self.classes_: np.ndarray | None = None  # classes with nonzero mass

    @classmethod
    def hyperparameter_names(cls) -> tuple[str, ...]:
        """The keyword arguments of the gate's constructor, ``random_state`` aside."""
        import inspect

        params = inspect.signature(cls.__init__).parameters
        return tuple(k for k in params if k not in ("self", "random_state"))

    def _prepare(
        self, X: np.ndarray, labels: np.ndarray, n_classes: int | None
    ) -> tuple[np.ndarray, np.ndarray]:
        x = check_X(X)
        if x.shape[0] == 0:
            raise ValueError("cannot fit a gate on zero rows")
        R = soft_labels(labels, x.shape[0], n_classes)
        self.n_classes_ = R.shape[1]
        self.n_features_ = x.shape[1]
        self.classes_ = np.flatnonzero(R.sum(axis=0) > 0)
        return x, R

    def _check_fitted(self) -> None:
        if self.n_classes_ is None:
            from sklearn.exceptions import NotFittedError

            raise NotFittedError(f"{type(self).__name__} is not fitted; call fit first")

    def _constant(self, n: int) -> np.ndarray:
        assert self.n_classes_ is not None
        assert self.classes_ is not None
        return constant_proba(n, self.classes_, self.n_classes_)

    def _expand(self, P: np.ndarray) -> np.ndarray:
        """Put probabilities over present classes into all n_classes columns."""
        assert self.n_classes_ is not None
        assert self.classes_ is not None
        return spread_proba(P, self.classes_, self.n_classes_)

    def _base_meta(self) -> dict[str, Any]:
        """``get_state``'s meta: name, classes, features and the hyper-parameters."""
        assert self.n_classes_ is not None
        assert self.classes_ is not None
        params: dict[str, Any] = {
            k: getattr(self, k) for k in self.hyperparameter_names()
        }
        params["random_state"] = self.random_state
        return {
            "name": self.name,
            "n_classes": int(self.n_classes_),
            "n_features": int(self.n_features_ or 0),
            "classes": [int(c) for c in self.classes_],
            "params": params,
        }

    @classmethod
    def _unfitted_from(cls, meta: dict[str, Any]) -> Any:
        """A gate with the hyper-parameters and classes of a saved ``meta``."""
        gate = cls(**meta["params"])
        gate.n_classes_ = int(meta["n_classes"])
        gate.n_features_ = int(meta["n_features"])
        gate.classes_ = np.asarray(meta["classes"], dtype=np.int64)
        return gate

    def predict_proba_torch(self, X: torch.Tensor) -> torch.Tensor:
        """Probabilities as a float64 tensor (constant in X for tree gates)."""
        P = self.predict_proba(X.detach().cpu().numpy())  # type: ignore[attr-defined]
        return torch.as_tensor(P, dtype=torch.float64, device=X.device)
