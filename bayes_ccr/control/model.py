"""A fitted one-step model together with the lags it was fitted on."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from bayes_ccr.control.lags import LagSpec, make_lagged

__all__ = ["DynamicModel"]

FORMAT_VERSION = 1


class DynamicModel:
    """A forward model y_t = f(exogenous_t, u_t, lags) with its :class:`LagSpec`.

    Parameters
    ----------
    estimator : object with ``fit``, ``predict_dist`` (and optionally
        ``predict_moments_torch``, ``save``/``load``), e.g. ``BayesianCCR``.
    spec : LagSpec
    """

    def __init__(self, estimator: Any, spec: LagSpec) -> None:
        self.estimator = estimator
        self.spec = spec

    def fit(self, frame: pd.DataFrame) -> DynamicModel:
        """Build lagged features from consecutive rows of ``frame`` and fit."""
        X, y, _ = make_lagged(frame, self.spec)
        self.estimator.fit(X, y)
        # Kept for estimators without a scaler (baselines): the guard needs it.
        self.feature_range_ = (np.min(X, axis=0), np.max(X, axis=0))
        return self

    @property
    def n_features_in_(self) -> int:
        return int(self.estimator.n_features_in_)

    def predict_dist(self, X: Any) -> Any:
        """Predictive distribution of y_t for feature rows X (n, n_features)."""
        return self.estimator.predict_dist(X)

    def predict_mean(self, X: Any) -> Any:
        """Predictive mean only (cheaper than the full distribution for GP experts)."""
        return self.estimator.predict(X)

    def predict_moments_torch(self, X: Any) -> Any:
        """Differentiable predictive mean and variance (torch path of the estimator)."""
        return self.estimator.predict_moments_torch(X)

    def lean(self, **options: Any) -> Any:
        """The estimator's lean predictive (``BayesianCCR.lean``), for rollouts.

        Raises NotImplementedError when the estimator has none (baselines).
        """
        get = getattr(self.estimator, "lean", None)
        if get is None:
            raise NotImplementedError(
                f"{type(self.estimator).__name__} has no lean predictive form"
            )
        return get(**options)

    @property
    def supports_torch(self) -> bool:
        """Whether the estimator's torch path is available for this fit."""
        est = self.estimator
        if not hasattr(est, "predict_moments_torch"):
            return False
        experts = getattr(est, "experts_", None)
        if experts is None:
            return True
        return all(getattr(e, "supports_torch", False) for e in experts)

    def training_range(self) -> tuple[np.ndarray, np.ndarray]:
        """Per-feature (min, max) of the training inputs.

        From the estimator's scaler when it has one (it survives save/load),
        else from the rows ``fit`` saw.
        """
        scaler = getattr(self.estimator, "scaler_", None)
        if scaler is None or scaler.min_ is None:
            rng = getattr(self, "feature_range_", None)
            if rng is None:
                raise ValueError(
                    "the estimator exposes no fitted scaler_ with the input range, "
                    "and this DynamicModel was not fitted here"
                )
            return np.asarray(rng[0], dtype=float), np.asarray(rng[1], dtype=float)
        lo = np.asarray(scaler.min_, dtype=float)
        return lo, lo + np.where(scaler.constant_, 0.0, scaler.scale_)

    def save(self, path: str | Path) -> Path:
        """Save into directory ``path``: the estimator's files plus ``dynamic.json``."""
        path = Path(path)
        self.estimator.save(path)
        meta = {"format_version": FORMAT_VERSION, "spec": self.spec.to_dict()}
        (path / "dynamic.json").write_text(json.dumps(meta, indent=2))
        return path

    @classmethod
    def load(cls, path: str | Path) -> DynamicModel:
        """Load a model saved by :meth:`save` (data only, never code)."""
        from bayes_ccr.ccr import BayesianCCR

        path = Path(path)
        meta_path = path / "dynamic.json"
        if not meta_path.exists():
            raise FileNotFoundError(
                f"{path}: no dynamic.json; not a saved DynamicModel"
            )
        try:
            meta = json.loads(meta_path.read_text())
        except json.JSONDecodeError as exc:
            raise ValueError(f"{meta_path}: not valid JSON ({exc})") from exc
        if meta.get("format_version") != FORMAT_VERSION:
            raise ValueError(
                f"{meta_path}: format version {meta.get('format_version')!r}, "
                f"this bayes-ccr reads {FORMAT_VERSION}"
            )
        return cls(BayesianCCR.load(path), LagSpec.from_dict(meta["spec"]))
