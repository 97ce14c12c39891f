"""The lean predictor: a fitted BayesianCCR's mixture over plain arrays.

See :mod:`bayes_ccr.ccr.lean` for the mixture it evaluates; the experts are in
:mod:`bayes_ccr.ccr.lean.experts`, the gate in :mod:`bayes_ccr.ccr.lean.gates`.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from bayes_ccr.ccr.experts.trend_gp import TrendGPExpert
from bayes_ccr.ccr.lean.experts import (
    Block,
    BNNBlock,
    GPBlock,
    PolyBlock,
    expert_spec,
    gp_block,
)
from bayes_ccr.ccr.lean.gates import NETWORK_KINDS, LeanGate, gate_arrays
from bayes_ccr.ccr.lean.ops import NP, cast, to_torch, torch_ops
from bayes_ccr.ccr.lean.reduce import reduce_gp
from bayes_ccr.ccr.lean.step import GPStep
from bayes_ccr.ccr.lean.trend_gp import trend_gp_block
from bayes_ccr.ccr.predictive import mixture_moments

if TYPE_CHECKING:
    import numpy.typing as npt
    import torch

    from bayes_ccr.ccr.estimator import BayesianCCR

__all__ = ["BLOCK_ROWS", "DTYPES", "LeanCCR", "lean_ccr"]

#: Values of ``dtype``.
DTYPES = ("float64", "float32")
#: Rows per block in which the numpy twin evaluates its experts (the gate sees
#: all rows at once).  Two stacked 128-point GP experts then make (2, 256, 128)
#: float64 kernel matrices, 512 KiB, that stay in cache: on the benchmark's
#: model (``benchmarks/bench_ccr.py``) 10,000 rows went from 109k to 202k rows
#: per CPU second (512-row blocks: 136k).  Smaller batches (a rollout's
#: members) are one block, as before.
BLOCK_ROWS = 256


@dataclass(frozen=True, eq=False)
class LeanCCR:
    """A fitted BayesianCCR's predictive mixture over plain arrays (module doc).

    Build it with ``BayesianCCR.lean()`` (cached) or :func:`lean_ccr`.

    Attributes
    ----------
    n_features : int
        Inputs per row (the last dimension of X).
    n_components : int
        L, the mixture components (clusters).
    gating : {"soft", "hard"}
        Gate probabilities, or one-hot on their argmax.
    gate_kind : {"softmax", "linear", "forest", "xgboost", "constant"}
        The gate's form ("linear": softmax with ``hidden=0``; "constant": a gate
        fitted on one class).
    dtype : {"float64", "float32"}
    calibration : str or None
        The estimator's ``calibration`` (informative: the numbers below are it).
    variance_scale : ndarray (n_components,)
        Factor on each component's variances (``variance_scales_``).
    gate_temperature : float
        τ of the gate (``gate_temperature_``; 1: the gate as fitted).
    x_min, x_scale : ndarray (n_features,)
        The input scaling x_s = (x − x_min) / x_scale.
    gate_arrays : dict of ndarray
        The gate's parameters (weights, node arrays or booster JSON bytes).
    blocks : tuple
        Expert blocks (GP experts stacked, one block per poly / BNN expert).
    order : ndarray (n_components,) of int
        Component l is column ``order[l]`` of the blocks' concatenated outputs.
    """

    n_features: int
    n_components: int
    gating: str
    gate_kind: str
    dtype: str
    calibration: str | None
    variance_scale: np.ndarray
    gate_temperature: float
    x_min: np.ndarray
    x_scale: np.ndarray
    gate_arrays: dict[str, np.ndarray]
    blocks: tuple[Block, ...]
    order: np.ndarray

    # -------------------------------------------------------------- plumbing
    @functools.cached_property
    def _identity_order(self) -> bool:
        return bool(np.array_equal(self.order, np.arange(self.n_components)))

    @functools.cached_property
    def _torch(self) -> dict[str, Any]:
        t = to_torch(
            {
                "x_min": self.x_min,
                "x_scale": self.x_scale,
                "vscale": self.variance_scale,
            }
        )
        t["order"] = to_torch({"o": self.order})["o"]
        return t

    @functools.cached_property
    def _gate(self) -> LeanGate:
        return LeanGate(
            self.gate_kind,
            self.gating,
            self.gate_temperature,
            self.gate_arrays,
            self.n_components,
            self.n_features,
        )

    def _flat(self, X: npt.ArrayLike) -> tuple[np.ndarray, tuple[int, ...]]:
        x = np.asarray(X, dtype=self.dtype)
        if x.ndim < 1 or x.shape[-1] != self.n_features:
            raise ValueError(
                f"X must be shaped (..., {self.n_features}), got {np.shape(X)}"
            )
        return x.reshape(-1, self.n_features), x.shape[:-1]

    def _flat_torch(self, X: torch.Tensor) -> tuple[Any, tuple[int, ...]]:
        import torch

        if not isinstance(X, torch.Tensor):
            raise TypeError(f"X must be a torch.Tensor, got {type(X).__name__}")
        if X.ndim < 1 or X.shape[-1] != self.n_features:
            raise ValueError(
                f"X must be shaped (..., {self.n_features}), got {tuple(X.shape)}"
            )
        dt = torch.float64 if self.dtype == "float64" else torch.float32
        return X.to(dt).reshape(-1, self.n_features), tuple(X.shape[:-1])

    # --------------------------------------------------------------- experts
    def _experts(
        self, Xs: Any, xp: Any, want_var: bool, torch_side: bool
    ) -> tuple[Any, Any]:
        n = Xs.shape[0]
        if not torch_side and n > BLOCK_ROWS:
            parts = [
                self._experts(Xs[s : s + BLOCK_ROWS], xp, want_var, False)
                for s in range(0, n, BLOCK_ROWS)
            ]
            M = np.concatenate([m for m, _ in parts])
            return M, np.concatenate([v for _, v in parts]) if want_var else None
        mus, vs = [], []
        for b in self.blocks:
            p = b.tensors if torch_side else b.arrays
            m, v = b.forward(p, Xs, xp, want_var)
            mus.append(m)
            vs.append(v)
        M = xp.cat(mus)
        V = xp.cat(vs) if want_var else None
        if not self._identity_order:
            o = self._torch["order"] if torch_side else self.order
            M = M[:, o]
            V = V[:, o] if V is not None else None
        if V is not None and not self._unit_scale:
            V = V * (self._torch["vscale"] if torch_side else self.variance_scale)
        return M, V

    @functools.cached_property
    def _unit_scale(self) -> bool:
        return bool(np.all(self.variance_scale == 1.0))

    # ----------------------------------------------------------- numpy twin
    def _scaled(self, X: npt.ArrayLike) -> tuple[np.ndarray, tuple[int, ...]]:
        x, lead = self._flat(X)
        return (x - self.x_min) / self.x_scale, lead

    def components(self, X: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Mixture weights, component means and variances, each (..., L).

        Variances are predictive (noise included) and include
        ``variance_scale``, weights the gate temperature:
        ``predict_dist(X).weights/.means/.variances``.
        """
        Xs, lead = self._scaled(X)
        W, _ = self._gate.weights(Xs)
        M, V = self._experts(Xs, NP, True, False)
        shape = (*lead, self.n_components)
        return W.reshape(shape), M.reshape(shape), V.reshape(shape)

    def moments(self, X: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Mixture mean and variance (law of total variance), each (...)."""
        Xs, lead = self._scaled(X)
        W, _ = self._gate.weights(Xs)
        M, V = self._experts(Xs, NP, True, False)
        mean, var = mixture_moments(W, M, V)
        return mean.reshape(lead), var.reshape(lead)

    def mean(self, X: npt.ArrayLike) -> np.ndarray:
        """Mixture mean (...): the experts' means only, no variance solve.

        GP blocks take a numpy-only route with fewer passes over the
        cross-covariance (``GPBlock.mean_np``); it equals the shared formula
        to rounding (tested), and the planning rollout spends its time here.
        """
        Xs, lead = self._scaled(X)
        W, _ = self._gate.weights(Xs)
        return (W * self._means_np(Xs)).sum(-1).reshape(lead)

    def _means_np(self, Xs: np.ndarray) -> np.ndarray:
        """Component means (n, L) by the numpy-only routes, in row blocks."""
        n = Xs.shape[0]
        if n > BLOCK_ROWS:
            return np.concatenate(
                [
                    self._means_np(Xs[s : s + BLOCK_ROWS])
                    for s in range(0, n, BLOCK_ROWS)
                ]
            )
        mus = [
            b.mean_np(Xs)
            if isinstance(b, GPBlock)
            else b.forward(b.arrays, Xs, NP, False)[0]
            for b in self.blocks
        ]
        M = NP.cat(mus)
        return M if self._identity_order else M[:, self.order]

    def mean_and_grad(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Mixture mean (...) and its gradient in the raw inputs (..., n_features).

        Derived by hand: d mean/dx = [Σ_l w_l ∂μ_l/∂x_s + Σ_l μ_l ∂w_l/∂x_s] /
        scale.  The gate term is that of the softmax network, Σ_l w_l (μ_l −
        mean) ∂z_l/∂x_s with z the logits; tree gates and hard gating have none
        (piecewise constant); a gate temperature τ divides the logits, so
        ∂z_l/∂x_s carries 1/τ.  Equal to autograd of :meth:`mean_torch`
        (tested).

        One component in one block (the default closed-loop model: one sparse
        GP, a constant gate) takes :meth:`_direct_mean_and_grad`: its weight is
        1 and its gate term 0 for every gate, so the block's own mean and
        gradient are the result, without the gate's and the mixture's calls (a
        rollout calls this once per step). A GP block takes
        :class:`~bayes_ccr.ccr.lean.step.GPStep` on up to ``BLOCK_ROWS`` rows:
        the input scaling folded into the kernel, equal to rounding (tested).
        """
        if self._direct_block is not None:
            return self._direct_mean_and_grad(X)
        return self._general_mean_and_grad(X)

    @functools.cached_property
    def _direct_block(self) -> Block | None:
        """The only block where the mixture is one component, else None."""
        if self.n_components == 1 and len(self.blocks) == 1:
            return self.blocks[0]
        return None

    def _direct_mean_and_grad(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`mean_and_grad` of a one-component model: the block alone."""
        if (
            type(X) is np.ndarray
            and X.ndim == 2
            and X.dtype == self.dtype
            and X.shape[1] == self.n_features
        ):  # a rollout's step rows: no copy, no reshape
            if X.shape[0] <= BLOCK_ROWS:
                if self._direct_step is not None:
                    return self._direct_step.mean_grad(X)
                block = self._direct_block
                assert block is not None
                m, dm = block.mean_grad((X - self.x_min) / self.x_scale)
            else:
                m, dm = self._mean_grads((X - self.x_min) / self.x_scale)
            return m[:, 0], dm[:, 0] / self.x_scale
        return self._general_mean_and_grad(X)

    def step_kernel(
        self, n_rows: int, dtype: Any
    ) -> Callable[[np.ndarray, np.ndarray, np.ndarray], None] | None:
        """``f(X, mean, grad)`` writing :meth:`mean_and_grad` of ``n_rows`` rows
        of ``dtype`` into ``mean`` and ``grad``, where the one-GP step kernel
        applies (else None); what a rollout calls once per step."""
        step = self._direct_step  # None unless one GP is the whole model
        if step is None or n_rows > BLOCK_ROWS or np.dtype(dtype) != self.dtype:
            return None
        return step.mean_grad_into

    @functools.cached_property
    def _direct_step(self) -> GPStep | None:
        """The one-GP block's step kernel in raw inputs (a GP of one expert)."""
        b = self._direct_block  # one component: a GP block of one GP
        return GPStep(b, self.x_min, self.x_scale) if isinstance(b, GPBlock) else None

    def _general_mean_and_grad(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`mean_and_grad` through the gate and the mixture (any model)."""
        Xs, lead = self._scaled(X)
        W, hidden = self._gate.weights(Xs)
        M, dM = self._mean_grads(Xs)
        mean = (W * M).sum(-1)
        grad = np.matmul(W[:, None, :], dM)[:, 0]  # Σ_l w_l ∂μ_l/∂x_s
        gate_grad = self._gate.mean_grad(W, M, mean, hidden)
        if gate_grad is not None:
            grad += gate_grad
        grad /= self.x_scale
        return mean.reshape(lead), grad.reshape(*lead, self.n_features)

    def _mean_grads(self, Xs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Component means (n, L) and their gradients (n, L, d), in row blocks."""
        n = Xs.shape[0]
        if n > BLOCK_ROWS:
            parts = [
                self._mean_grads(Xs[s : s + BLOCK_ROWS])
                for s in range(0, n, BLOCK_ROWS)
            ]
            return (
                np.concatenate([m for m, _ in parts]),
                np.concatenate([g for _, g in parts]),
            )
        mus, dmus = [], []
        for b in self.blocks:
            m, dm = b.mean_grad(Xs)
            mus.append(m)
            dmus.append(dm)
        M = NP.cat(mus)
        dM = dmus[0] if len(dmus) == 1 else np.concatenate(dmus, axis=1)
        if not self._identity_order:
            M, dM = M[:, self.order], dM[:, self.order]
        return M, dM

    # ----------------------------------------------------------- torch twin
    def moments_torch(self, X: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Mixture mean and variance as tensors (...), differentiable in raw X.

        The numpy twin's formulas in plain torch (float64 by default); tree
        gates and hard gating enter as constants.
        """
        x, lead = self._flat_torch(X)
        t = self._torch
        Xs = (x - t["x_min"]) / t["x_scale"]
        W = self._gate.weights_torch(Xs)
        M, V = self._experts(Xs, torch_ops(), True, True)
        mean, var = mixture_moments(W, M, V)
        return mean.reshape(lead), var.reshape(lead)

    def mean_torch(self, X: torch.Tensor) -> torch.Tensor:
        """Mixture mean as a tensor (...), differentiable in raw X."""
        x, lead = self._flat_torch(X)
        t = self._torch
        Xs = (x - t["x_min"]) / t["x_scale"]
        W = self._gate.weights_torch(Xs)
        M, _ = self._experts(Xs, torch_ops(), False, True)
        return (W * M).sum(-1).reshape(lead)

    # -------------------------------------------------------------- builder
    @classmethod
    def from_estimator(
        cls,
        est: BayesianCCR,
        *,
        dtype: str = "float64",
        n_inducing: int | None = None,
    ) -> LeanCCR:
        """Build the lean form of a fitted estimator (prefer ``est.lean()``).

        Parameters
        ----------
        est : BayesianCCR
            Fitted, with the built-in gates and experts.
        dtype : {"float64", "float32"}
        n_inducing : int or None
            At most this many points per GP expert (``None``: the fit's).  A GP
            with more (an exact GP's training rows, a sparse GP's inducing
            points) is replaced by a sparse GP on a subset of its points: see
            :func:`reduce_gp`.  An approximation; the benchmark measures what
            it costs in held-out CRPS.

        Raises
        ------
        NotImplementedError
            For an expert or gate without a lean form (a callable expert).
        """
        from sklearn.utils.validation import check_is_fitted

        check_is_fitted(est, "experts_")
        if dtype not in DTYPES:
            raise ValueError(f"dtype must be one of {DTYPES}, got {dtype!r}")
        if n_inducing is not None and (
            isinstance(n_inducing, bool)
            or not isinstance(n_inducing, int | np.integer)
            or n_inducing < 1
        ):
            raise ValueError(
                f"n_inducing must be a positive integer or None, got {n_inducing!r}"
            )
        kind, g_arrays = gate_arrays(est.gate_)
        groups: dict[tuple[str, bool], list[tuple[int, dict[str, Any]]]] = {}
        singles: list[Block] = []
        for col, e in enumerate(est.experts_):
            if isinstance(e, TrendGPExpert):  # its own block type (lean.trend_gp)
                singles.append(trend_gp_block(col, e, dtype))  # type: ignore[arg-type]
                continue
            spec = expert_spec(e)
            if spec[0] == "gp":
                _, kernel, sparse, arrays = spec
                if n_inducing is not None and len(arrays["B"]) > n_inducing:
                    arrays = reduce_gp(kernel, sparse, arrays, int(n_inducing))
                    sparse = True
                groups.setdefault((kernel, sparse), []).append((col, arrays))
            elif spec[0] == "poly":
                singles.append(PolyBlock((col,), cast(spec[1], dtype)))
            else:
                singles.append(BNNBlock((col,), cast(spec[1], dtype)))
        blocks: list[Block] = [
            gp_block(kernel, sparse, members, dtype)
            for (kernel, sparse), members in groups.items()
        ]
        blocks += singles
        cols = [c for b in blocks for c in b.cols]
        L = int(est.n_clusters_)
        if sorted(cols) != list(range(L)):
            raise ValueError(f"experts cover components {sorted(cols)}, not 0..{L - 1}")
        order = np.argsort(np.asarray(cols, dtype=np.int64))
        scaler = est.scaler_
        return cls(
            n_features=int(est.n_features_in_),
            n_components=L,
            gating=str(est.gating),
            gate_kind=kind,
            dtype=dtype,
            calibration=getattr(est, "calibration", None),
            variance_scale=np.asarray(est.variance_scales_, dtype=dtype).copy(),
            gate_temperature=float(est.gate_temperature_),
            x_min=np.asarray(scaler.min_, dtype=dtype).copy(),
            x_scale=np.asarray(scaler.range_, dtype=dtype).copy(),
            # Tree gates keep float64: their split tests are scikit-learn's.
            gate_arrays=cast(g_arrays, dtype) if kind in NETWORK_KINDS else g_arrays,
            blocks=tuple(blocks),
            order=order,
        )


def lean_ccr(
    est: BayesianCCR, *, dtype: str = "float64", n_inducing: int | None = None
) -> LeanCCR:
    """``est``'s lean form, cached on the estimator until it is refitted.

    The cache is keyed by the options and remembers the fitted parts it was
    built from (scaler, gate, experts, variance factors, gate temperature,
    gating): a refit, a recalibration or ``set_params(gating=...)`` rebuilds
    it. An
    expert refitted in place, behind the estimator's back, is not noticed.
    """
    from sklearn.utils.validation import check_is_fitted

    check_is_fitted(est, "experts_")
    token = (
        est.scaler_,
        est.gate_,
        *est.experts_,
        est.variance_scales_,
        float(est.gate_temperature_),
        est.gating,
    )
    cache = est.__dict__.get("_lean_cache")
    if cache is None or not _same(cache[0], token):
        cache = (token, {})
        est.__dict__["_lean_cache"] = cache
    store: dict[tuple[str, int | None], LeanCCR] = cache[1]
    key = (dtype, n_inducing)
    if key not in store:
        store[key] = LeanCCR.from_estimator(est, dtype=dtype, n_inducing=n_inducing)
    return store[key]


def _same(a: tuple[Any, ...], b: tuple[Any, ...]) -> bool:
    if len(a) != len(b):
        return False
    for x, y in zip(a, b, strict=True):
        if x is None or isinstance(x, float | str):
            if x != y:
                return False
        elif x is not y:
            return False
    return True
