"""Calibration of a fitted :class:`~bayes_ccr.ccr.estimator.BayesianCCR`.

The variance factors c_l and the gate temperature τ of step 9 of the
estimator's module docstring, their record ``calibration_`` (one shape for
every method, :func:`calibration_record`), and the conformal calibrations
fitted on held-out rows (:meth:`_Calibrating.recalibrate`).
"""

from __future__ import annotations

import warnings
from typing import TYPE_CHECKING, Any, Self

import numpy as np
from sklearn.utils.validation import check_is_fitted, validate_data

from bayes_ccr.ccr.options import (
    MIN_RECALIBRATION_ROWS,
    MONDRIAN_MIN_ROWS,
    RECALIBRATION_METHODS,
)
from bayes_ccr.ccr.predicting import _Predicting
from bayes_ccr.ccr.split_conformal import CalibrationWarning
from bayes_ccr.ccr.structure import conformal_scale, mondrian_scales

if TYPE_CHECKING:
    import numpy.typing as npt

__all__ = ["calibration_record"]


def calibration_record(
    c: float,
    scales: np.ndarray,
    tau: float,
    *,
    method: str | None,
    rows: int,
    level: float,
    note: str = "",
    fallbacks: list[int] | None = None,
    block: tuple[int, int] | None = None,
) -> dict[str, Any]:
    """The ``calibration_`` dict of a fitted model (see ``BayesianCCR``).

    ``level`` is recorded for the conformal methods and ``"blocked_cv"``
    (whose variance factor is the conformal one of the out-of-fold rows).
    """
    return {
        "method": method,
        "variance_scale": float(c),
        "variance_scales": [float(v) for v in np.asarray(scales, dtype=np.float64)],
        "gate_temperature": float(tau),
        "rows": int(rows),
        "block": block,
        "level": (
            float(level) if method in (*RECALIBRATION_METHODS, "blocked_cv") else None
        ),
        "fallbacks": list(fallbacks or []),
        "note": note,
    }


class _Calibrating(_Predicting):
    """Set and refit the calibration of the mixture."""

    variance_scale_: float
    calibration_: dict[str, Any]
    n_clusters_: int

    def _set_calibration(
        self,
        c: float,
        scales: np.ndarray,
        tau: float,
        *,
        method: str | None,
        rows: int,
        note: str = "",
        fallbacks: list[int] | None = None,
        block: tuple[int, int] | None = None,
    ) -> None:
        self.variance_scale_ = float(c)
        self.variance_scales_ = np.asarray(scales, dtype=np.float64).copy()
        self.gate_temperature_ = float(tau)
        self.calibration_ = calibration_record(
            c,
            self.variance_scales_,
            tau,
            method=method,
            rows=rows,
            level=self.calibration_level,
            note=note,
            fallbacks=fallbacks,
            block=block,
        )

    def recalibrate(self, X_cal: npt.ArrayLike, y_cal: npt.ArrayLike) -> Self:
        """Refit a conformal calibration on held-out rows (model unchanged).

        ``fit`` calls it on its last block for ``calibration="conformal"`` or
        ``"mondrian"``; call it directly to recalibrate a fitted (or loaded)
        model on rows of your choice, e.g. after
        ``set_params(calibration="conformal")``.  The gate temperature is kept;
        the variance factors are replaced.

        Parameters
        ----------
        X_cal : array-like (n_cal, n_features)
            Rows the model was not fitted on (a later block in time).
        y_cal : array-like (n_cal,)

        Returns
        -------
        self
        """
        check_is_fitted(self, "experts_")
        self._validate_params_ccr()
        if self.calibration not in RECALIBRATION_METHODS:
            raise ValueError(
                f"recalibrate needs calibration 'conformal' or 'mondrian', got "
                f"{self.calibration!r}: set_params(calibration='conformal') first"
            )
        self._fit_conformal(X_cal, y_cal)
        return self

    def _fit_conformal(self, X_cal: npt.ArrayLike, y_cal: npt.ArrayLike) -> None:
        Xa = validate_data(self, X_cal, reset=False, dtype=np.float64)
        ya = np.asarray(y_cal, dtype=np.float64)
        if ya.shape != (Xa.shape[0],) or not np.all(np.isfinite(ya)):
            raise ValueError(
                f"y_cal must be finite with shape ({Xa.shape[0]},), got {ya.shape}"
            )
        if Xa.shape[0] < MIN_RECALIBRATION_ROWS:
            raise ValueError(
                f"a conformal calibration needs at least {MIN_RECALIBRATION_ROWS} "
                f"held-out rows, got {Xa.shape[0]}"
            )
        Xs = self.scaler_.transform(Xa)
        G, W = self._gate_weights(Xs, calibrated=True)
        M, V = self._moments(Xs)
        level = float(self.calibration_level)
        tau = self.gate_temperature_
        if self.calibration == "mondrian":
            groups = np.argmax(G, axis=1).astype(np.int64)
            c, scales, fb = mondrian_scales(
                W, M, V, ya, groups, level, MONDRIAN_MIN_ROWS
            )
            if fb:
                warnings.warn(
                    f"Mondrian calibration: regime(s) {fb} have fewer than "
                    f"{MONDRIAN_MIN_ROWS} held-out rows; they use the global "
                    f"factor {c:.4g}",
                    CalibrationWarning,
                    stacklevel=3,
                )
            self._set_calibration(
                c, scales, tau, method="mondrian", rows=ya.size, fallbacks=fb
            )
        else:
            c = conformal_scale(W, M, V, ya, level)
            self._set_calibration(
                c, np.full(self.n_clusters_, c), tau, method="conformal", rows=ya.size
            )
