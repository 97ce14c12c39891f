"""The softmax gate: a small torch network, differentiable in x."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import torch

from bayes_ccr.ccr.cluster import _seed_int
from bayes_ccr.ccr.gates.base import Gate, check_X

__all__ = ["SoftmaxGate", "softmax_logits"]


def softmax_logits(
    params: Sequence[Any], X: Any, tanh: Callable[[Any], Any]
) -> tuple[Any, Any]:
    """Logits z (n, L) of the softmax gate and its hidden layer (None if linear).

    ``params`` are [W1 (d, H), b1, W2 (H, L), b2] (tanh hidden layer) or
    [W (d, L), b]; numpy arrays or torch tensors, with the matching ``tanh``.
    """
    if len(params) == 2:
        return X @ params[0] + params[1], None
    hidden = tanh(X @ params[0] + params[1])
    return hidden @ params[2] + params[3], hidden


class SoftmaxGate(Gate):
    """Softmax network gate in torch, differentiable in x.

    ``p(l | x) = softmax(W2 tanh(W1 x + b1) + b2)`` (or ``softmax(W x + b)`` with
    ``hidden=0``), float64, weights initialised from ``torch.Generator`` seeded by
    ``random_state``, trained by full-batch L-BFGS on the (soft-target)
    cross-entropy plus ``weight_decay``·||W||².

    Parameters
    ----------
    hidden : int
        Hidden units (0: linear softmax).
    weight_decay : float
        L2 penalty on weights (not biases), per row of data.
    max_iter : int
        L-BFGS iterations (100: gate probabilities within about 1e-3 of 200
        iterations' on the step data, at half the cost; the estimator fits a
        gate per fold and candidate when it chooses its structure).
    random_state : int, Generator or None
    """

    name = "softmax"
    supports_torch = True

    def __init__(
        self,
        random_state: int | np.random.Generator | None = None,
        *,
        hidden: int = 16,
        weight_decay: float = 1e-4,
        max_iter: int = 100,
    ) -> None:
        super().__init__(random_state)
        self.hidden = hidden
        self.weight_decay = weight_decay
        self.max_iter = max_iter
        self._params_t: list[torch.Tensor] | None = None

    def _init_params(self, d: int, L: int) -> list[torch.Tensor]:
        g = torch.Generator().manual_seed(_seed_int(self.random_state))
        h = int(self.hidden)
        if h < 0:
            raise ValueError(f"hidden must be >= 0, got {h}")
        if h == 0:
            return [
                torch.randn(d, L, generator=g, dtype=torch.float64) * 0.1,
                torch.zeros(L, dtype=torch.float64),
            ]
        return [
            torch.randn(d, h, generator=g, dtype=torch.float64) / np.sqrt(d),
            torch.randn(h, generator=g, dtype=torch.float64) * 0.1,
            torch.randn(h, L, generator=g, dtype=torch.float64) / np.sqrt(h),
            torch.zeros(L, dtype=torch.float64),
        ]

    @staticmethod
    def _logits(params: list[torch.Tensor], X: torch.Tensor) -> torch.Tensor:
        return softmax_logits(params, X, torch.tanh)[0]

    def fit(
        self, X: np.ndarray, labels: np.ndarray, n_classes: int | None = None
    ) -> SoftmaxGate:
        """Fit on hard (n,) or soft (n, L) labels by L-BFGS."""
        x, R = self._prepare(X, labels, n_classes)
        assert self.classes_ is not None
        assert self.n_classes_ is not None
        self._params_t = None
        if self.classes_.size < 2:
            return self
        xt = torch.as_tensor(x, dtype=torch.float64)
        rt = torch.as_tensor(R, dtype=torch.float64)
        params = [
            p.requires_grad_(True) for p in self._init_params(x.shape[1], R.shape[1])
        ]
        weights = params[0::2]
        opt = torch.optim.LBFGS(
            params,
            lr=1.0,
            max_iter=int(self.max_iter),
            tolerance_grad=1e-9,
            tolerance_change=1e-12,
            history_size=20,
            line_search_fn="strong_wolfe",
        )
        wd = float(self.weight_decay)

        def closure() -> torch.Tensor:
            opt.zero_grad()
            logp = torch.log_softmax(self._logits(params, xt), dim=1)
            loss = -(rt * logp).sum(dim=1).mean()
            loss = loss + wd * sum((w**2).sum() for w in weights)
            loss.backward()
            return loss

        opt.step(closure)
        self._params_t = [p.detach().clone() for p in params]
        return self

    def predict_proba_torch(
        self, X: torch.Tensor, temperature: float = 1.0
    ) -> torch.Tensor:
        """Gate probabilities as a float64 tensor, differentiable in ``X``.

        ``temperature`` τ: softmax(z/τ) of the logits z (the estimator's
        calibrated gate; equal to the probabilities to the power 1/τ,
        renormalised).
        """
        self._check_fitted()
        if X.ndim != 2 or X.shape[1] != self.n_features_:
            raise ValueError(
                f"X must be (n, {self.n_features_}), got shape {tuple(X.shape)}"
            )
        if self._params_t is None:
            P = torch.as_tensor(self._constant(X.shape[0]), dtype=torch.float64)
            return P + 0.0 * X.sum()
        assert self.n_classes_ is not None
        logits = self._logits(self._params_t, X.to(torch.float64))
        if temperature != 1.0:
            logits = logits / float(temperature)
        return torch.softmax(logits, dim=1)

    def predict_proba(self, X: np.ndarray, temperature: float = 1.0) -> np.ndarray:
        """Gate probabilities g_l(x), shape (n_samples, n_classes), rows sum to 1.

        ``temperature`` τ: softmax(z/τ) of the logits (see
        :meth:`predict_proba_torch`).
        """
        self._check_fitted()
        x = check_X(X, self.n_features_)
        if self._params_t is None:
            return self._constant(x.shape[0])
        with torch.no_grad():
            P = self.predict_proba_torch(
                torch.as_tensor(x, dtype=torch.float64), temperature
            )
        return P.numpy().astype(np.float64)

    def get_state(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        """JSON-safe meta and the network weights."""
        self._check_fitted()
        arrays = {}
        if self._params_t is not None:
            arrays = {f"p{i}": p.numpy().copy() for i, p in enumerate(self._params_t)}
        return self._base_meta(), arrays

    @classmethod
    def from_state(
        cls, meta: dict[str, Any], arrays: dict[str, np.ndarray]
    ) -> SoftmaxGate:
        """Rebuild a gate saved by :meth:`get_state`."""
        gate = cls._unfitted_from(meta)
        if arrays:
            n = len(arrays)
            if n not in (2, 4) or any(f"p{i}" not in arrays for i in range(n)):
                raise ValueError("softmax gate state has wrong weight arrays")
            gate._params_t = [
                torch.as_tensor(np.asarray(arrays[f"p{i}"], dtype=np.float64))
                for i in range(n)
            ]
        return gate
