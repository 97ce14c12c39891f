"""A model whose predictive variances are multiplied by one factor.

The over/underconfident negative controls of the calibration tests, and the
simplest recalibration (one variance factor, what ``BayesianCCR(calibration=
"blocked_cv")`` also fits).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from bayes_ccr.calibration.conformal import gate_taxonomy_source
from bayes_ccr.ccr.predictive import GaussianPredictive, MixturePredictive

__all__ = ["ScaledVariance"]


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
