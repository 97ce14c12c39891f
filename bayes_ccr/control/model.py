"""A fitted one-step model together with the lags it was fitted on.

Saved as the estimator's files plus ``dynamic.json``. Format version 2 holds
the :class:`LagSpec`, the time step of the rows the model was fitted on
(``step_seconds``; null when they had no time index) and the digest of the
estimator's files beside it, all covered by a sha256 of its own: an edited
spec (inputs reordered, target renamed) or a ``dynamic.json`` copied from
another model is refused on load. Version 1 files (spec only, no digest)
still load; their step is unknown (``step_`` None) and is then checked
against nothing, and their spec only against the estimator's feature count.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from bayes_ccr.control.lags import LagSpec, make_lagged

__all__ = ["DynamicModel"]

FORMAT_NAME = "bayes_ccr.DynamicModel"
FORMAT_VERSION = 2
#: dynamic.json versions this module reads (1: before steps and digests).
READ_VERSIONS = (1, 2)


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

    def fit(
        self, frame: pd.DataFrame, *, step: pd.Timedelta | str | None = None
    ) -> DynamicModel:
        """Build lagged features from consecutive rows of ``frame`` and fit.

        Parameters
        ----------
        frame : DataFrame
            Rows in time order; with a DatetimeIndex they must be evenly
            spaced when the spec has lags (a gap would be bridged as one step).
        step : Timedelta or str, optional
            The rows' time step, recorded as ``step_`` and saved. Default: the
            spacing of a DatetimeIndex (None for other indexes).

        Raises
        ------
        ValueError
            When the rows of a DatetimeIndex are unevenly spaced and the spec
            has lags, or disagree with ``step``.
        """
        self.step_ = _frame_step(frame, self.spec, step)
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
        return lo, lo + np.where(scaler.constant_, 0.0, scaler.range_)

    def save(self, path: str | Path) -> Path:
        """Save into directory ``path``: the estimator's files plus ``dynamic.json``.

        ``dynamic.json`` is written last, under a temporary name renamed into
        place, and records the estimator files' digest.
        """
        from bayes_ccr.ccr.io import saved_digest

        path = Path(path)
        self.estimator.save(path)
        step = getattr(self, "step_", None)
        meta = {
            "spec": self.spec.to_dict(),
            "step_seconds": None if step is None else step.total_seconds(),
            "estimator_sha256": saved_digest(path),
        }
        doc = {
            "format": FORMAT_NAME,
            "format_version": FORMAT_VERSION,
            "meta": meta,
            "meta_sha256": _digest(meta),
        }
        tmp = path / ".dynamic.json.tmp"
        try:
            tmp.write_text(json.dumps(doc, indent=2, allow_nan=False))
            os.replace(tmp, path / "dynamic.json")
        finally:
            tmp.unlink(missing_ok=True)
        return path

    @classmethod
    def load(cls, path: str | Path) -> DynamicModel:
        """Load a model saved by :meth:`save` (data only, never code).

        Raises
        ------
        FileNotFoundError
            Without ``dynamic.json``.
        ModelFormatError
            A file that is not JSON or not an object, another format or
            version, a digest that does not match (edited, or from another
            model), or a spec that does not fit the estimator.
        """
        from bayes_ccr.ccr import BayesianCCR
        from bayes_ccr.ccr.io import ModelFormatError, saved_digest

        path = Path(path)
        meta_path = path / "dynamic.json"
        if not meta_path.is_file():
            raise FileNotFoundError(
                f"{path}: no dynamic.json; not a saved DynamicModel"
            )
        try:
            doc = json.loads(meta_path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise ModelFormatError(f"{meta_path}: not valid JSON ({exc})") from exc
        if not isinstance(doc, dict):
            raise ModelFormatError(
                f"{meta_path}: holds a JSON {type(doc).__name__}, not the object "
                "a saved DynamicModel writes"
            )
        version = doc.get("format_version")
        if version not in READ_VERSIONS:
            raise ModelFormatError(
                f"{meta_path}: format version {version!r}, this bayes-ccr reads "
                f"{', '.join(map(str, READ_VERSIONS))}"
            )
        step = None
        if version == 1:
            spec_data = doc.get("spec")
        else:
            meta = doc.get("meta")
            if doc.get("format") != FORMAT_NAME or not isinstance(meta, dict):
                raise ModelFormatError(f"{meta_path}: not a saved {FORMAT_NAME}")
            if _digest(meta) != doc.get("meta_sha256"):
                raise ModelFormatError(
                    f"{meta_path} was modified after saving (sha256 does not match)"
                )
            if meta.get("estimator_sha256") != saved_digest(path):
                raise ModelFormatError(
                    f"{meta_path} belongs to another model than the files beside "
                    "it (estimator digest does not match)"
                )
            spec_data = meta.get("spec")
            seconds = meta.get("step_seconds")
            if seconds is not None:
                if isinstance(seconds, bool) or not isinstance(seconds, int | float):
                    raise ModelFormatError(f"{meta_path}: step_seconds {seconds!r}")
                step = pd.Timedelta(seconds=seconds)
        if not isinstance(spec_data, dict):
            raise ModelFormatError(f"{meta_path}: no spec object")
        try:
            spec = LagSpec.from_dict(spec_data)
        except ValueError as exc:
            raise ModelFormatError(f"{meta_path}: {exc}") from exc
        estimator = BayesianCCR.load(path)
        n_in = int(estimator.n_features_in_)
        if spec.n_features != n_in:
            raise ModelFormatError(
                f"{meta_path}: the spec makes {spec.n_features} features but the "
                f"estimator was fitted on {n_in}"
            )
        model = cls(estimator, spec)
        model.step_ = step
        return model


def _digest(meta: dict[str, Any]) -> str:
    return hashlib.sha256(
        json.dumps(meta, sort_keys=True, allow_nan=False).encode()
    ).hexdigest()


def _frame_step(
    frame: pd.DataFrame, spec: LagSpec, step: pd.Timedelta | str | None
) -> pd.Timedelta | None:
    """The rows' time step, checked even where lags would bridge a gap."""
    given = None if step is None else pd.Timedelta(step)
    if given is not None and not given > pd.Timedelta(0):
        raise ValueError(f"step must be a positive time span, got {step!r}")
    index = frame.index
    if not isinstance(index, pd.DatetimeIndex) or len(index) < 2:
        return given
    ns = index.to_numpy().astype("datetime64[ns]").astype(np.int64)
    deltas = np.diff(ns)
    values, counts = np.unique(deltas, return_counts=True)
    common = pd.Timedelta(int(values[np.argmax(counts)]), unit="ns")
    uneven = np.flatnonzero(deltas != common.value)
    if uneven.size:
        if spec.max_lag > 0:
            k = int(uneven[0]) + 1
            raise ValueError(
                f"rows are not evenly spaced: {index[k]} is "
                f"{pd.Timedelta(int(deltas[k - 1]), unit='ns')} after the row "
                f"before, the others {common}; lagged features need consecutive "
                "rows"
            )
        return given
    if given is not None and given != common:
        raise ValueError(f"step {given} given, but the rows are {common} apart")
    return common
