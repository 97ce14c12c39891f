"""The lean gate: a fitted gate's probabilities from plain arrays.

The softmax network (tanh hidden layer or linear) in both twins; the random
forest by its node arrays and XGBoost by its own booster (rebuilt from the
booster's JSON bytes), both in numpy only: tree gates and hard gating are
piecewise constant in x, so the torch twin takes their probabilities as
constants and the hand-derived gradient gives them none, as the estimator's
torch path does. A gate temperature τ tempers the probabilities (w ∝ g^{1/τ};
softmax(z/τ) for the softmax gate, z the logits).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any

import numpy as np

from bayes_ccr.ccr.gates.base import constant_proba, spread_proba
from bayes_ccr.ccr.gates.softmax import softmax_logits
from bayes_ccr.ccr.gates.trees import (
    booster_from_bytes,
    booster_to_bytes,
    forest_predict,
    forest_trees,
    xgboost_proba,
)
from bayes_ccr.ccr.lean.ops import NP, to_torch
from bayes_ccr.ccr.structure import tempered

__all__ = ["NETWORK_KINDS", "LeanGate", "gate_arrays"]

#: Gate kinds that are smooth in x (differentiable in both twins).
NETWORK_KINDS = ("softmax", "linear")


def gate_arrays(gate: Any) -> tuple[str, dict[str, np.ndarray]]:
    """The gate's kind and parameters as arrays."""
    name = getattr(gate, "name", None)
    classes = np.asarray(gate.classes_, dtype=np.int64)
    if name == "softmax":
        params = gate._params_t
        if params is None:
            return "constant", {"classes": classes}
        arrs = [p.detach().cpu().numpy().astype(np.float64) for p in params]
        if len(arrs) == 2:
            return "linear", {"W": arrs[0], "b": arrs[1]}
        return "softmax", dict(zip(("W1", "b1", "W2", "b2"), arrs, strict=True))
    if name in ("forest", "xgboost"):
        if gate._model is None:
            return "constant", {"classes": classes}
        if name == "forest":
            return "forest", {**gate._model, "classes": classes}
        return "xgboost", {
            "xgboost_json": booster_to_bytes(gate._model),
            "classes": classes,
        }
    raise NotImplementedError(f"gate {type(gate).__name__} has no lean form")


def _one_hot(P: np.ndarray) -> np.ndarray:
    H = np.zeros_like(P)
    H[np.arange(P.shape[0]), np.argmax(P, axis=1)] = 1.0
    return H


@dataclass(frozen=True, eq=False)
class LeanGate:
    """Mixture weights of a lean predictor (see the module docstring).

    ``arrays`` are :func:`gate_arrays`' for ``kind``; ``gating`` is "soft" or
    "hard" (one-hot on the argmax); ``temperature`` is τ; ``n_features`` the
    inputs per row.
    """

    kind: str
    gating: str
    temperature: float
    arrays: dict[str, np.ndarray]
    n_components: int
    n_features: int

    @functools.cached_property
    def tensors(self) -> dict[str, Any]:
        return to_torch(self.arrays)

    @functools.cached_property
    def _booster(self) -> Any:
        return booster_from_bytes(self.arrays["xgboost_json"])

    @functools.cached_property
    def _forest(self) -> Any:
        return forest_trees(self.arrays, self.n_features)

    @property
    def smooth(self) -> bool:
        """Whether the weights depend smoothly on x (soft gating of a network)."""
        return self.gating == "soft" and self.kind in NETWORK_KINDS

    def _params(self, p: dict[str, Any]) -> list[Any]:
        if self.kind == "linear":
            return [p["W"], p["b"]]
        return [p["W1"], p["b1"], p["W2"], p["b2"]]

    def weights(self, Xs: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """Mixture weights (n, L), and the softmax gate's hidden layer if any."""
        tau = self.temperature
        if self.kind in NETWORK_KINDS:
            z, hidden = softmax_logits(self._params(self.arrays), Xs, np.tanh)
            if self.gating == "hard":
                return _one_hot(NP.softmax(z)), None
            return NP.softmax(z if tau == 1.0 else z / tau), hidden
        P = self._tree_proba(Xs)
        if self.gating == "hard":
            return _one_hot(P), None
        return (P if tau == 1.0 else tempered(P, tau)), None

    def _tree_proba(self, Xs: np.ndarray) -> np.ndarray:
        """Tree / constant gate probabilities, as the gate objects give them."""
        g, n = self.arrays, Xs.shape[0]
        classes = g["classes"]
        if self.kind == "constant":
            return constant_proba(n, classes, self.n_components, Xs.dtype)
        x = np.asarray(Xs, dtype=np.float64)
        if self.kind == "forest":
            P = forest_predict(g, x, self._forest)
        else:
            P = xgboost_proba(self._booster, x)
        return spread_proba(P, classes, self.n_components, Xs.dtype)

    def weights_torch(self, Xs: Any) -> Any:
        """Mixture weights as a tensor; constants unless :attr:`smooth`."""
        import torch

        if not self.smooth:
            # Piecewise constant in x: the probabilities enter as constants.
            P, _ = self.weights(Xs.detach().cpu().numpy())
            return torch.as_tensor(P, dtype=Xs.dtype, device=Xs.device)
        z, _ = softmax_logits(self._params(self.tensors), Xs, torch.tanh)
        tau = self.temperature
        return torch.softmax(z if tau == 1.0 else z / tau, dim=-1)

    def mean_grad(
        self, W: np.ndarray, M: np.ndarray, mean: np.ndarray, hidden: Any
    ) -> np.ndarray | None:
        """Σ_l μ_l ∂w_l/∂x_s (n, d) of the weights W at mixture ``mean``.

        Softmax network: Σ_l w_l (μ_l − mean) ∂z_l/∂x_s with z the logits (1/τ
        with a temperature); None where the weights are piecewise constant.
        """
        if not self.smooth:
            return None
        g = self.arrays
        wd = W * (M - mean[:, None])  # (n, L)
        if self.temperature != 1.0:
            wd /= self.temperature
        if self.kind == "softmax":
            assert hidden is not None
            return ((1.0 - hidden * hidden) * (wd @ g["W2"].T)) @ g["W1"].T
        return wd @ g["W"].T
