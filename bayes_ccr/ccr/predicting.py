"""Prediction of a fitted :class:`~bayes_ccr.ccr.estimator.BayesianCCR`.

``predict_dist`` is the calibrated mixture Σ_l w_l(x) N(μ_l(x), c_l σ_l²(x)),
``predict`` its mean, ``lean`` the same numbers over plain arrays.

Torch path: :meth:`_Predicting.predict_moments_torch` returns the mixture mean
and variance as tensors differentiable with respect to raw inputs (through the
scaler).  With the softmax gate, gradients flow through gate and experts; the
tree gates (xgboost, forest) are piecewise constant in x, so their
probabilities are computed in numpy and enter as constants: gradients then flow
only through the experts' means and variances.  That is still the exact
gradient almost everywhere (the gate's derivative is zero between tree
splits), which is what a gradient sampler needs inside a regime.

Speed (issue 15, ``benchmarks/bench_ccr.py``): the experts' numpy moments are
evaluated in blocks of :data:`BLOCK_ROWS` rows (the sparse GP by two
triangular products, :mod:`~bayes_ccr.ccr.experts.sparse_gp`), the gate once
on all rows (the forest through scikit-learn's compiled trees, the rows
ordered by its most used split feature,
:func:`~bayes_ccr.ccr.gates.trees.forest_predict`).  Rows whose gate weight is
exactly 0 still get every expert's moments: ``predict_dist`` keeps all
components (consumers read them, and the lean form is compared with them), and
the default model's tempered forest weights are never exactly 0 (smallest
0.004 on the benchmark), so skipping them would save nothing there.
The lean form (:mod:`bayes_ccr.ccr.lean`) gives the same numbers and is the
faster one for the small batches of a rollout, but on 10,000 rows its stacked
expert blocks took about twice the CPU time of the experts' own blocked calls
(measured on the benchmark's model), so ``predict_dist`` keeps the latter.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
from sklearn.utils.validation import check_is_fitted, validate_data

from bayes_ccr.ccr.gates import SoftmaxGate
from bayes_ccr.ccr.options import _Options
from bayes_ccr.ccr.predictive import MixturePredictive, mixture_moments
from bayes_ccr.ccr.structure import tempered

if TYPE_CHECKING:
    import numpy.typing as npt
    import torch

    from bayes_ccr.data.scaling import RangeScaler

__all__ = ["BLOCK_ROWS"]

#: Rows per block in which the experts are evaluated.  A sparse GP's
#: (rows, 128) kernel and projection matrices then stay in cache: on the
#: benchmark's model (``benchmarks/bench_ccr.py``) 512-row blocks took 22 ms of
#: CPU per 10,000 rows and expert where 1,024 to 10,000 took 32-34 ms.
BLOCK_ROWS = 512


class _Predicting(_Options):
    """The predictive of the fitted parts, calibration applied."""

    n_features_in_: int
    scaler_: RangeScaler
    gate_: Any
    experts_: list[Any]
    variance_scales_: np.ndarray
    gate_temperature_: float

    def _scaled(self, X: npt.ArrayLike) -> np.ndarray:
        check_is_fitted(self, "experts_")
        Xa = validate_data(self, X, reset=False, dtype=np.float64)
        return self.scaler_.transform(Xa)

    def _moments(self, Xs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Experts' predictive means and variances (n, L), in row blocks.

        Each expert is evaluated on :data:`BLOCK_ROWS` rows at a time, so its
        (rows, points) kernel matrices stay in cache (module docstring).
        """
        n, L = Xs.shape[0], len(self.experts_)
        M, V = np.empty((n, L)), np.empty((n, L))
        for start in range(0, n, BLOCK_ROWS):
            rows = slice(start, start + BLOCK_ROWS)
            for col, e in enumerate(self.experts_):
                M[rows, col], V[rows, col] = e.predict_moments(Xs[rows])
        return M, V

    def _expert_means(self, Xs: np.ndarray) -> np.ndarray:
        """Experts' predictive means (n, L), in row blocks: experts with a
        ``predict_mean`` (the GPs: no variance solve) skip their variances."""
        n, L = Xs.shape[0], len(self.experts_)
        M = np.empty((n, L))
        for start in range(0, n, BLOCK_ROWS):
            rows = slice(start, start + BLOCK_ROWS)
            for col, e in enumerate(self.experts_):
                mean_only = getattr(e, "predict_mean", None)
                M[rows, col] = (
                    mean_only(Xs[rows]) if mean_only else e.predict_moments(Xs[rows])[0]
                )
        return M

    def _gate_weights(
        self, Xs: np.ndarray, *, calibrated: bool
    ) -> tuple[np.ndarray, np.ndarray]:
        """Gate probabilities G and the mixture weights W (τ applied if asked).

        The softmax gate tempers its logits, softmax(z/τ), as the lean form
        does (the same numbers, not just the same mathematics); a tree gate's
        probabilities are raised to 1/τ and renormalised.
        """
        G = self.gate_.predict_proba(Xs)
        return G, self._mixture_weights(Xs, calibrated=calibrated, proba=G)

    def _mixture_weights(
        self, Xs: np.ndarray, *, calibrated: bool, proba: np.ndarray | None = None
    ) -> np.ndarray:
        """The mixture weights W of :meth:`_gate_weights` (``proba``: G if known).

        The tempered softmax gate is evaluated once, at its temperature.
        """
        tau = float(getattr(self, "gate_temperature_", 1.0))
        tempered_gate = self.gating != "hard" and calibrated and tau != 1.0
        if tempered_gate and isinstance(self.gate_, SoftmaxGate):
            return self.gate_.predict_proba(Xs, temperature=tau)
        G = self.gate_.predict_proba(Xs) if proba is None else proba
        return tempered(G, tau) if tempered_gate else self._weights(G)

    def gate_proba(self, X: npt.ArrayLike) -> np.ndarray:
        """Gate probabilities g_l(x), shape (n_samples, n_clusters_) (τ not applied)."""
        return self.gate_.predict_proba(self._scaled(X))

    def predict_dist(
        self, X: npt.ArrayLike, *, calibrated: bool = True
    ) -> MixturePredictive:
        """Mixture predictive Σ_l w_l(x) N(μ_l(x), c_l σ_l²(x)), noise included.

        ``w`` are the gate probabilities tempered by ``gate_temperature_``
        (``gating="soft"``) or one-hot on the argmax (``"hard"``), c the
        ``variance_scales_``.  ``calibrated=False``: c = τ = 1, the mixture
        before calibration (for a before/after report).
        """
        Xs = self._scaled(X)
        W = self._mixture_weights(Xs, calibrated=calibrated)
        M, V = self._moments(Xs)
        if calibrated:
            V *= self.variance_scales_
        return MixturePredictive(W, M, V)

    def predict(self, X: npt.ArrayLike) -> np.ndarray:
        """Predictive mean, shape (n_samples,).

        Computes only what the mean needs: experts with a ``predict_mean``
        (the GPs: no variance solve) skip their variances.
        """
        Xs = self._scaled(X)
        W = self._mixture_weights(Xs, calibrated=True)
        return np.sum(W * self._expert_means(Xs), axis=1)

    def predict_moments_torch(
        self, X: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Mixture mean and variance as float64 tensors, differentiable in raw X.

        Parameters
        ----------
        X : torch.Tensor (n_samples, n_features), float64
            Raw (unscaled) inputs; build it from a fixed part and the columns to
            differentiate (e.g. the controls) with ``requires_grad``.

        Returns
        -------
        mean, var : torch.Tensor (n_samples,)
            Equal to ``predict_dist(X).mean`` / ``.var`` to about 1e-6.  With a tree
            gate the gate probabilities are constants (see the module docstring).
        """
        import torch

        check_is_fitted(self, "experts_")
        if not isinstance(X, torch.Tensor):
            raise TypeError(f"X must be a torch.Tensor, got {type(X).__name__}")
        if X.ndim != 2 or X.shape[1] != self.n_features_in_:
            raise ValueError(
                f"X must be (n_samples, {self.n_features_in_}), got {tuple(X.shape)}"
            )
        if not all(getattr(e, "supports_torch", False) for e in self.experts_):
            raise NotImplementedError("an expert of this model has no torch path")
        Xt = X.to(torch.float64)
        lo = torch.as_tensor(self.scaler_.min_, dtype=torch.float64, device=X.device)
        sc = torch.as_tensor(self.scaler_.range_, dtype=torch.float64, device=X.device)
        Xs = (Xt - lo) / sc
        tau = float(self.gate_temperature_)
        if self.gating == "hard" or not self.gate_.supports_torch:
            with torch.no_grad():
                _, Wn = self._gate_weights(Xs.detach().cpu().numpy(), calibrated=True)
            W = torch.as_tensor(Wn, dtype=torch.float64, device=X.device)
        else:
            # softmax(z/τ): the logits divided by the gate temperature.
            W = self.gate_.predict_proba_torch(Xs, temperature=tau)
        mv = [e.predict_moments_torch(Xs) for e in self.experts_]
        M = torch.stack([m for m, _ in mv], dim=1)
        scales = torch.as_tensor(self.variance_scales_, dtype=torch.float64)
        V = torch.stack([v for _, v in mv], dim=1) * scales
        mean, var = mixture_moments(W, M, V)
        return mean, var
