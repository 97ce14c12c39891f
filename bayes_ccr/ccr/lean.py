"""The lean predictive form of a fitted :class:`~bayes_ccr.ccr.estimator.BayesianCCR`.

A fitted estimator answers through objects: input validation, the gate and
expert classes, gpytorch / pyro modules, one Python call per expert. A rollout
calls the model once per step of a 96-step horizon for all members at once, so
that machinery is paid 96 times per forward. :class:`LeanCCR` is the same
mixture written over plain arrays, built once from the fitted estimator
(``BayesianCCR.lean()``):

    p(y | x) = Σ_l w_l(x) N(y; μ_l(x), c_l·σ_l²(x)),   x_s = (x − min) / scale,

w the gate probabilities tempered by the estimator's ``gate_temperature_`` τ
(w ∝ g^{1/τ}; for the softmax gate softmax(z/τ), z the logits), or one-hot on
their argmax (``gating="hard"``), μ_l, σ_l² the experts' predictive moments
(noise included) and c_l the estimator's ``variance_scales_``: the calibrated
mixture ``predict_dist`` returns, whatever the calibration.  It has

* a numpy twin: :meth:`LeanCCR.moments`, :meth:`LeanCCR.mean` (no variance
  solve: what a planning rollout needs), :meth:`LeanCCR.components`
  (weights, means, variances for sampling) and :meth:`LeanCCR.mean_and_grad`
  (the mixture mean and its gradient in the raw inputs, derived by hand);
* a torch twin: :meth:`LeanCCR.moments_torch`, :meth:`LeanCCR.mean_torch`,
  differentiable in X, with no gpytorch or pyro module calls.

Both twins evaluate one set of formulas written against a small shim of array
operations (``_NP`` / ``_TORCH``), so they cannot drift apart.  Every method
is batched over any leading dimensions: X ``(..., n_features)`` gives
``(...)`` (or ``(..., n_components)``).

Experts, as arrays (the formulas of each expert module, whose numpy caches
``_np`` are reused):

* GP experts (exact ``gp``, sparse ``sparse_gp``, and an exact GP that
  delegated to the sparse one) of one kernel and kind are stacked into one
  block: their training / inducing points are padded to a common size, so one
  batched product serves all of them.  Padding points sit 10⁶ lengthscales
  away (their kernel values are exactly 0) with weight 0.  Mean:
  ``c + k(x, Z) α`` (sparse: α = L⁻ᵀ m of the whitened strategy).  Variance:
  exact ``k(x, x) − |L⁻¹ k(x, Z)|² + σ²`` by the cached Cholesky factor L
  (padded with the identity); sparse ``k(x, x) + jitter + rowsum((T S) ∘ T) −
  rowsum(T ∘ T) + σ²``, T = k(x, Z) L⁻ᵀ.  Kernels: Matérn 5/2 and RBF, ARD.
* ``poly``: the polynomial design, coefficients and their covariance; the
  Student-t predictive's moments.
* ``bnn``: the stored posterior draws (first layers stacked); the moments of
  the equal-weight mixture over draws (one component of the CCR mixture, as in
  ``predict_dist``).

Gates: the softmax network (tanh hidden layer or linear) in both twins; the
random forest by its node arrays (:func:`~bayes_ccr.ccr.gates._forest_predict`)
and XGBoost by its own booster (rebuilt from the booster's JSON bytes), both in
numpy only: tree gates and hard gating are piecewise constant in x, so the
torch twin takes their probabilities as constants and :meth:`mean_and_grad`
gives them zero gradient, as the estimator's torch path does.

What it does not do: validate beyond the last dimension of X (NaN in gives NaN
out, or an arbitrary tree branch), or fit a calibration (it evaluates the one
the estimator fitted; ``calibration`` records the method).

``dtype="float32"`` stores every array in float32 and computes in it (both
twins); default float64 agrees with ``predict_dist`` to rounding.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from scipy.linalg import solve_triangular

from bayes_ccr.ccr.gates import _forest_predict

if TYPE_CHECKING:
    import numpy.typing as npt
    import torch

    from bayes_ccr.ccr.estimator import BayesianCCR

__all__ = ["DTYPES", "LeanCCR", "lean_ccr", "reduce_gp"]

#: Values of ``dtype``.
DTYPES = ("float64", "float32")
# Padding points of a GP block, in lengthscales from everything: k = 0 exactly.
_FAR = 1e6
_SQRT5 = math.sqrt(5.0)


# ------------------------------------------------------------------ array shims
class _NP:
    """numpy side of the shared formulas."""

    exp = staticmethod(np.exp)
    tanh = staticmethod(np.tanh)
    sqrt = staticmethod(np.sqrt)  # sqrt(0) = 0: no gradient to guard here

    @staticmethod
    def clamp0(x: Any) -> Any:
        return np.maximum(x, 0.0)

    @staticmethod
    def cat(parts: list[Any]) -> Any:
        return parts[0] if len(parts) == 1 else np.concatenate(parts, axis=1)

    @staticmethod
    def swap(x: Any) -> Any:
        return np.swapaxes(x, -1, -2)

    @staticmethod
    def softmax(z: Any) -> Any:
        e = np.exp(z - z.max(axis=-1, keepdims=True))
        return e / e.sum(axis=-1, keepdims=True)

    @staticmethod
    def solve_lower(L: Any, B: Any) -> Any:
        """L⁻¹ B for stacked lower-triangular L (G, M, M) and B (G, M, n)."""
        return np.stack(
            [
                solve_triangular(L[g], B[g], lower=True, check_finite=False)
                for g in range(L.shape[0])
            ]
        )


class _Torch:
    """torch side of the shared formulas (imported lazily)."""

    def __init__(self) -> None:
        import torch

        self.torch = torch
        self.exp = torch.exp
        self.tanh = torch.tanh

    def sqrt(self, x: Any) -> Any:
        # sqrt'(0) is infinite: a floor below rounding keeps gradients finite.
        return self.torch.sqrt(x + self.torch.finfo(x.dtype).tiny)

    def clamp0(self, x: Any) -> Any:
        return x.clamp_min(0.0)

    def cat(self, parts: list[Any]) -> Any:
        return parts[0] if len(parts) == 1 else self.torch.cat(parts, dim=1)

    def swap(self, x: Any) -> Any:
        return x.transpose(-1, -2)

    def softmax(self, z: Any) -> Any:
        return self.torch.softmax(z, dim=-1)

    def solve_lower(self, L: Any, B: Any) -> Any:
        return self.torch.linalg.solve_triangular(L, B, upper=False)


@functools.cache
def _torch_ops() -> _Torch:
    return _Torch()


def _to_torch(arrays: dict[str, np.ndarray]) -> dict[str, Any]:
    import torch

    out = {}
    for k, v in arrays.items():
        a = np.asarray(v)
        out[k] = (
            torch.as_tensor(a, dtype=torch.long)
            if np.issubdtype(a.dtype, np.integer)
            else torch.as_tensor(a)
        )
    return out


def _cast(arrays: dict[str, Any], dtype: str) -> dict[str, np.ndarray]:
    """Float arrays to ``dtype``, integer arrays kept, all contiguous copies."""
    out = {}
    for k, v in arrays.items():
        a = np.asarray(v)
        if np.issubdtype(a.dtype, np.floating):
            a = a.astype(dtype)
        out[k] = np.ascontiguousarray(a).copy()
    return out


# ---------------------------------------------------------------------- experts
@dataclass(frozen=True, eq=False)
class _GPBlock:
    """GP experts of one kernel and kind (exact or sparse), stacked (G of them).

    Arrays: ``center``, ``ls`` (G, d); ``B`` (G, M, d) points scaled by the
    lengthscales, ``Bt`` its transpose, ``b_sq`` (G, M); ``alpha`` (G, M);
    ``const``, ``os``, ``noise``, ``y_mean``, ``y_scale`` (G,); exact:
    ``chol`` (G, M, M); sparse: ``L_inv_T``, ``S`` (G, M, M), ``jitter`` (G,).
    """

    kernel: str
    sparse: bool
    cols: tuple[int, ...]
    arrays: dict[str, np.ndarray]

    @functools.cached_property
    def tensors(self) -> dict[str, Any]:
        return _to_torch(self.arrays)

    def _kernel(self, p: dict[str, Any], A: Any, xp: Any) -> tuple[Any, Any]:
        """K(x, Z) (G, n, M) for scaled inputs A (G, n, d), and what makes it."""
        d2 = xp.clamp0(
            (A * A).sum(-1)[..., None] + p["b_sq"][:, None] - 2.0 * (A @ p["Bt"])
        )
        os_ = p["os"][:, None, None]
        if self.kernel == "rbf":
            K = os_ * xp.exp(-0.5 * d2)
            return K, (K, None)
        r = xp.sqrt(5.0 * d2)
        e = xp.exp(-r)
        K = os_ * (1.0 + r + (5.0 / 3.0) * d2) * e
        return K, (e, r)

    def forward(
        self, p: dict[str, Any], Xs: Any, xp: Any, want_var: bool
    ) -> tuple[Any, Any]:
        """Means and variances (n, G) (variances None without ``want_var``)."""
        A = (Xs[None] - p["center"][:, None]) / p["ls"][:, None]
        K, _ = self._kernel(p, A, xp)
        mean_z = p["const"][:, None] + (K @ p["alpha"][..., None])[..., 0]
        mu = (p["y_mean"][:, None] + p["y_scale"][:, None] * mean_z).T
        if not want_var:
            return mu, None
        if self.sparse:
            T = K @ p["L_inv_T"]
            quad = ((T @ p["S"]) * T).sum(-1) - (T * T).sum(-1)
            var_z = (p["os"] + p["jitter"] + p["noise"])[:, None] + quad
        else:
            v = xp.solve_lower(p["chol"], xp.swap(K))  # (G, M, n)
            latent = xp.clamp0(p["os"][:, None] - (v * v).sum(-2))
            var_z = latent + p["noise"][:, None]
        return mu, ((p["y_scale"] ** 2)[:, None] * var_z).T

    @functools.cached_property
    def _fast(self) -> dict[str, np.ndarray]:
        """What :meth:`mean_np` needs: the squared distances as one product.

        With a = (x − c)·f/ℓ and b likewise (f = √5 for the Matérn, so that
        r = |a − b|), d² = [a, |a|², 1] · [−2b; 1; |b|²]: one (n, d + 2) x
        (d + 2, M) product per expert instead of four passes over (n, M).
        """
        p = self.arrays
        f = _SQRT5 if self.kernel == "matern52" else 1.0
        B = p["B"] * f
        G, M, d = B.shape
        aug = np.empty((G, d + 2, M), dtype=B.dtype)
        aug[:, :d] = -2.0 * B.transpose(0, 2, 1)
        aug[:, d] = 1.0
        aug[:, d + 1] = np.einsum("gmd,gmd->gm", B, B)
        return {
            "aug": aug,
            "inv_ls": (f / p["ls"])[:, None],
            "center": p["center"][:, None],
            "weights": (p["os"][:, None] * p["alpha"])[..., None],  # (G, M, 1)
        }

    def mean_np(self, Xs: np.ndarray) -> np.ndarray:
        """Means (n, G): :meth:`forward`'s without variances, in fewer passes."""
        q, p = self._fast, self.arrays
        G, n, d = q["center"].shape[0], Xs.shape[0], Xs.shape[1]
        A = np.empty((G, n, d + 2), dtype=Xs.dtype)
        a = A[..., :d]
        np.subtract(Xs[None], q["center"], out=a)
        a *= q["inv_ls"]
        np.einsum("gnd,gnd->gn", a, a, out=A[..., d])
        A[..., d + 1] = 1.0
        D = A @ q["aug"]  # squared distances (G, n, M)
        if self.kernel == "rbf":
            D *= -0.5
            np.minimum(D, 0.0, out=D)
            np.exp(D, out=D)
            kw = D
        else:
            np.maximum(D, 0.0, out=D)
            r = np.sqrt(D, out=D)
            e = np.negative(r)
            np.exp(e, out=e)
            # (1 + r + r²/3) e^{−r}, Horner in r.
            kw = r * (1.0 / 3.0)
            kw += 1.0
            kw *= r
            kw += 1.0
            kw *= e
        mean_z = (kw @ q["weights"])[..., 0]
        mean_z += p["const"][:, None]
        return (p["y_mean"][:, None] + p["y_scale"][:, None] * mean_z).T

    def mean_grad(self, Xs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Means (n, G) and their gradients in the scaled inputs (n, G, d)."""
        p = self.arrays
        A = (Xs[None] - p["center"][:, None]) / p["ls"][:, None]
        K, (e, r) = self._kernel(p, A, _NP)
        alpha = p["alpha"][:, None, :]
        mean_z = p["const"][:, None] + (K * alpha).sum(-1)
        mu = (p["y_mean"][:, None] + p["y_scale"][:, None] * mean_z).T
        # dk/da = c(r)·(a − b): RBF c = −k; Matérn 5/2 c = −(5/3)·s·e^{−r}(1 + r).
        if self.kernel == "rbf":
            c = -K
        else:
            c = (-5.0 / 3.0) * p["os"][:, None, None] * e * (1.0 + r)
        ca = c * alpha  # (G, n, M)
        dA = A * ca.sum(-1)[..., None] - ca @ p["B"]  # (G, n, d)
        dmu = (p["y_scale"][:, None, None] / p["ls"][:, None]) * dA
        return mu, dmu.transpose(1, 0, 2)


@dataclass(frozen=True, eq=False)
class _PolyBlock:
    """One Bayesian polynomial expert: design exponents, coefficients, covariance.

    Arrays: ``powers`` (p, d) int, ``coef`` (p,), ``cov`` (p, p), ``scalars``
    (3,) = (y_mean, y_scale, var_factor) with var_factor = (b_n/a_n)·ν/(ν − 2).
    """

    cols: tuple[int, ...]
    arrays: dict[str, np.ndarray]

    @functools.cached_property
    def tensors(self) -> dict[str, Any]:
        t = _to_torch(self.arrays)
        t["index"] = t["powers"].T  # (d, p)
        return t

    @functools.cached_property
    def _index(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        P = self.arrays["powers"]
        d = P.shape[1]
        return np.arange(d)[:, None], P.T, np.maximum(P.T - 1, 0)

    @staticmethod
    def _powers(X: Any, deg: int, xp: Any) -> Any:
        """X^k for k = 0..deg, stacked on a new last axis: (n, d, deg + 1)."""
        cols = [X * 0.0 + 1.0]
        for _ in range(deg):
            cols.append(cols[-1] * X)
        if xp is _NP:
            return np.stack(cols, axis=-1)
        return xp.torch.stack(cols, dim=-1)

    def forward(
        self, p: dict[str, Any], Xs: Any, xp: Any, want_var: bool
    ) -> tuple[Any, Any]:
        deg = int(self.arrays["powers"].max(initial=0))
        xpow = self._powers(Xs, deg, xp)
        if xp is _NP:
            rows, idx, _ = self._index
            phi = xpow[:, rows, idx].prod(1)  # (n, p)
        else:
            d = Xs.shape[-1]
            rows_t = xp.torch.arange(d)[:, None]
            phi = xpow[:, rows_t, p["index"]].prod(1)
        y_mean, y_scale, var_factor = p["scalars"][0], p["scalars"][1], p["scalars"][2]
        mu = (y_mean + y_scale * (phi @ p["coef"]))[:, None]
        if not want_var:
            return mu, None
        lev = ((phi @ p["cov"]) * phi).sum(-1)
        var = (y_scale * y_scale * var_factor) * (1.0 + lev)
        return mu, var[:, None]

    def mean_grad(self, Xs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        p = self.arrays
        deg = int(p["powers"].max(initial=0))
        xpow = self._powers(Xs, deg, _NP)
        rows, idx, idx_m1 = self._index
        F = xpow[:, rows, idx]  # (n, d, p): x_j^{P_kj}
        # ∂φ_k/∂x_j = P_kj x_j^{P_kj − 1} Π_{i≠j} x_i^{P_ki}: prefix·suffix products.
        ones = np.ones_like(F[:, :1])
        pre = np.cumprod(np.concatenate([ones, F[:, :-1]], axis=1), axis=1)
        suf = np.cumprod(np.concatenate([ones, F[:, :0:-1]], axis=1), axis=1)[:, ::-1]
        dF = p["powers"].T * xpow[:, rows, idx_m1]
        dphi = dF * pre * suf  # (n, d, p)
        phi = F.prod(1)
        y_mean, y_scale = p["scalars"][0], p["scalars"][1]
        mu = y_mean + y_scale * (phi @ p["coef"])
        dmu = y_scale * (dphi @ p["coef"])  # (n, d)
        return mu[:, None], dmu[:, None, :]


@dataclass(frozen=True, eq=False)
class _BNNBlock:
    """One BNN expert: its posterior draws, first layers stacked.

    Arrays: ``W1`` (d, S·H), ``b1`` (S·H,), ``W2`` (S, H), ``b2`` (S,),
    ``scalars`` (3,) = (y_mean, y_scale, mean noise variance in y units).
    """

    cols: tuple[int, ...]
    arrays: dict[str, np.ndarray]

    @functools.cached_property
    def tensors(self) -> dict[str, Any]:
        return _to_torch(self.arrays)

    def _draws(self, p: dict[str, Any], Xs: Any, xp: Any) -> tuple[Any, Any]:
        hidden = xp.tanh(Xs @ p["W1"] + p["b1"])  # (n, S·H)
        s, h = self.arrays["W2"].shape
        f = (hidden.reshape(Xs.shape[0], s, h) * p["W2"]).sum(-1) + p["b2"]
        return p["scalars"][0] + p["scalars"][1] * f, hidden  # (n, S)

    def forward(
        self, p: dict[str, Any], Xs: Any, xp: Any, want_var: bool
    ) -> tuple[Any, Any]:
        means, _ = self._draws(p, Xs, xp)
        mu = means.mean(-1)
        if not want_var:
            return mu[:, None], None
        dev = means - mu[:, None]
        return mu[:, None], (p["scalars"][2] + (dev * dev).mean(-1))[:, None]

    def mean_grad(self, Xs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        p = self.arrays
        means, hidden = self._draws(p, Xs, _NP)
        s = p["W2"].shape[0]
        # d mean/dx = (y_scale / S) Σ_s W1_s diag(1 − h_s²) W2_s.
        g = (1.0 - hidden * hidden) * p["W2"].reshape(-1)
        dmu = (p["scalars"][1] / s) * (g @ p["W1"].T)
        return means.mean(-1)[:, None], dmu[:, None, :]


_Block = _GPBlock | _PolyBlock | _BNNBlock


# ------------------------------------------------------------------------ lean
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
    blocks: tuple[_Block, ...]
    order: np.ndarray

    # -------------------------------------------------------------- plumbing
    @functools.cached_property
    def _identity_order(self) -> bool:
        return bool(np.array_equal(self.order, np.arange(self.n_components)))

    @functools.cached_property
    def _torch(self) -> dict[str, Any]:
        t = _to_torch(
            {
                "x_min": self.x_min,
                "x_scale": self.x_scale,
                "vscale": self.variance_scale,
            }
        )
        t["gate"] = _to_torch(self.gate_arrays)
        t["order"] = _to_torch({"o": self.order})["o"]
        return t

    @functools.cached_property
    def _booster(self) -> Any:
        import xgboost as xgb

        booster = xgb.Booster(params={"nthread": 1})
        booster.load_model(bytearray(self.gate_arrays["xgboost_json"].tobytes()))
        return booster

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

    # ------------------------------------------------------------------ gate
    def _gate_np(self, Xs: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """Mixture weights (n, L), and the softmax gate's hidden layer if any."""
        g, kind = self.gate_arrays, self.gate_kind
        hidden = None
        if self.gating == "hard":
            if kind == "softmax":
                z = np.tanh(Xs @ g["W1"] + g["b1"]) @ g["W2"] + g["b2"]
                return _one_hot(_NP.softmax(z)), None
            if kind == "linear":
                return _one_hot(_NP.softmax(Xs @ g["W"] + g["b"])), None
            return _one_hot(self._tree_proba(Xs)), None
        tau = self.gate_temperature
        if kind == "softmax":
            hidden = np.tanh(Xs @ g["W1"] + g["b1"])
            z = hidden @ g["W2"] + g["b2"]
            P = _NP.softmax(z if tau == 1.0 else z / tau)
        elif kind == "linear":
            z = Xs @ g["W"] + g["b"]
            P = _NP.softmax(z if tau == 1.0 else z / tau)
        else:
            P = self._tree_proba(Xs)
            if tau != 1.0:
                P = _tempered(P, tau)
        return P, hidden

    def _tree_proba(self, Xs: np.ndarray) -> np.ndarray:
        """Tree / constant gate probabilities, as the gate objects give them."""
        g, n = self.gate_arrays, Xs.shape[0]
        out = np.zeros((n, self.n_components), dtype=Xs.dtype)
        classes = g["classes"]
        if self.gate_kind == "constant":
            out[:, classes[0]] = 1.0
            return out
        x = np.asarray(Xs, dtype=np.float64)
        if self.gate_kind == "forest":
            P = _forest_predict(g, x)
        else:
            import xgboost as xgb

            P = np.asarray(
                self._booster.predict(xgb.DMatrix(x, nthread=1)), dtype=np.float64
            ).reshape(n, -1)
        out[:, classes] = P
        out = np.clip(out, 0.0, None)
        return out / out.sum(axis=1, keepdims=True)

    def _gate_torch(self, Xs: Any) -> Any:
        import torch

        kind, g = self.gate_kind, self._torch["gate"]
        if self.gating == "hard" or kind not in ("softmax", "linear"):
            # Piecewise constant in x: the probabilities enter as constants.
            P, _ = self._gate_np(Xs.detach().cpu().numpy())
            return torch.as_tensor(P, dtype=Xs.dtype, device=Xs.device)
        if kind == "softmax":
            z = torch.tanh(Xs @ g["W1"] + g["b1"]) @ g["W2"] + g["b2"]
        else:
            z = Xs @ g["W"] + g["b"]
        tau = self.gate_temperature
        return torch.softmax(z if tau == 1.0 else z / tau, dim=-1)

    # --------------------------------------------------------------- experts
    def _experts(
        self, Xs: Any, xp: Any, want_var: bool, torch_side: bool
    ) -> tuple[Any, Any]:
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
        W, _ = self._gate_np(Xs)
        M, V = self._experts(Xs, _NP, True, False)
        shape = (*lead, self.n_components)
        return W.reshape(shape), M.reshape(shape), V.reshape(shape)

    def moments(self, X: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Mixture mean and variance (law of total variance), each (...)."""
        Xs, lead = self._scaled(X)
        W, _ = self._gate_np(Xs)
        M, V = self._experts(Xs, _NP, True, False)
        mean, var = _mixture(W, M, V)
        return mean.reshape(lead), var.reshape(lead)

    def mean(self, X: npt.ArrayLike) -> np.ndarray:
        """Mixture mean (...): the experts' means only, no variance solve.

        GP blocks take a numpy-only route with fewer passes over the
        cross-covariance (``_GPBlock.mean_np``); it equals the shared formula
        to rounding (tested), and the planning rollout spends its time here.
        """
        Xs, lead = self._scaled(X)
        W, _ = self._gate_np(Xs)
        mus = [
            b.mean_np(Xs)
            if isinstance(b, _GPBlock)
            else b.forward(b.arrays, Xs, _NP, False)[0]
            for b in self.blocks
        ]
        M = _NP.cat(mus)
        if not self._identity_order:
            M = M[:, self.order]
        return (W * M).sum(-1).reshape(lead)

    def mean_and_grad(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Mixture mean (...) and its gradient in the raw inputs (..., n_features).

        Derived by hand: d mean/dx = [Σ_l w_l ∂μ_l/∂x_s + Σ_l μ_l ∂w_l/∂x_s] /
        scale.  The gate term is that of the softmax network, Σ_l w_l (μ_l −
        mean) ∂z_l/∂x_s with z the logits; tree gates and hard gating have none
        (piecewise constant); a gate temperature τ divides the logits, so
        ∂z_l/∂x_s carries 1/τ.  Equal to autograd of :meth:`mean_torch`
        (tested).
        """
        Xs, lead = self._scaled(X)
        W, hidden = self._gate_np(Xs)
        mus, dmus = [], []
        for b in self.blocks:
            m, dm = b.mean_grad(Xs)
            mus.append(m)
            dmus.append(dm)
        M = _NP.cat(mus)
        dM = dmus[0] if len(dmus) == 1 else np.concatenate(dmus, axis=1)
        if not self._identity_order:
            M, dM = M[:, self.order], dM[:, self.order]
        mean = (W * M).sum(-1)
        grad = np.matmul(W[:, None, :], dM)[:, 0]  # Σ_l w_l ∂μ_l/∂x_s
        if self.gating == "soft" and self.gate_kind in ("softmax", "linear"):
            g = self.gate_arrays
            wd = W * (M - mean[:, None])  # (n, L)
            if self.gate_temperature != 1.0:
                wd /= self.gate_temperature
            if self.gate_kind == "softmax":
                assert hidden is not None
                grad += ((1.0 - hidden * hidden) * (wd @ g["W2"].T)) @ g["W1"].T
            else:
                grad += wd @ g["W"].T
        grad /= self.x_scale
        return mean.reshape(lead), grad.reshape(*lead, self.n_features)

    # ----------------------------------------------------------- torch twin
    def moments_torch(self, X: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Mixture mean and variance as tensors (...), differentiable in raw X.

        The numpy twin's formulas in plain torch (float64 by default); tree
        gates and hard gating enter as constants.
        """
        x, lead = self._flat_torch(X)
        t = self._torch
        Xs = (x - t["x_min"]) / t["x_scale"]
        W = self._gate_torch(Xs)
        M, V = self._experts(Xs, _torch_ops(), True, True)
        mean, var = _mixture(W, M, V)
        return mean.reshape(lead), var.reshape(lead)

    def mean_torch(self, X: torch.Tensor) -> torch.Tensor:
        """Mixture mean as a tensor (...), differentiable in raw X."""
        x, lead = self._flat_torch(X)
        t = self._torch
        Xs = (x - t["x_min"]) / t["x_scale"]
        W = self._gate_torch(Xs)
        M, _ = self._experts(Xs, _torch_ops(), False, True)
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
        kind, gate_arrays = _gate_arrays(est.gate_)
        groups: dict[tuple[str, bool], list[tuple[int, dict[str, Any]]]] = {}
        singles: list[_Block] = []
        for col, e in enumerate(est.experts_):
            spec = _expert_spec(e)
            if spec[0] == "gp":
                _, kernel, sparse, arrays = spec
                if n_inducing is not None and len(arrays["B"]) > n_inducing:
                    arrays = reduce_gp(kernel, sparse, arrays, int(n_inducing))
                    sparse = True
                groups.setdefault((kernel, sparse), []).append((col, arrays))
            elif spec[0] == "poly":
                singles.append(_PolyBlock((col,), _cast(spec[1], dtype)))
            else:
                singles.append(_BNNBlock((col,), _cast(spec[1], dtype)))
        blocks: list[_Block] = [
            _gp_block(kernel, sparse, members, dtype)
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
            x_scale=np.asarray(scaler.scale_, dtype=dtype).copy(),
            # Tree gates keep float64: their split tests are scikit-learn's.
            gate_arrays=_cast(gate_arrays, dtype)
            if kind in ("softmax", "linear")
            else gate_arrays,
            blocks=tuple(blocks),
            order=order,
        )


# ----------------------------------------------------------------- helpers
def _one_hot(P: np.ndarray) -> np.ndarray:
    H = np.zeros_like(P)
    H[np.arange(P.shape[0]), np.argmax(P, axis=1)] = 1.0
    return H


def _tempered(P: np.ndarray, tau: float) -> np.ndarray:
    """P^{1/τ} row-normalised (``bayes_ccr.ccr.structure.tempered``)."""
    logp = np.log(np.maximum(P, np.finfo(P.dtype).tiny)) / tau
    logp -= logp.max(axis=-1, keepdims=True)
    W = np.exp(logp)
    return W / W.sum(axis=-1, keepdims=True)


def _mixture(W: Any, M: Any, V: Any) -> tuple[Any, Any]:
    mean = (W * M).sum(-1)
    dev = M - mean[:, None]
    return mean, (W * (V + dev * dev)).sum(-1)


def _gate_arrays(gate: Any) -> tuple[str, dict[str, np.ndarray]]:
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
    if name == "forest":
        if gate._nodes is None:
            return "constant", {"classes": classes}
        return "forest", {**gate._nodes, "classes": classes}
    if name == "xgboost":
        if gate._booster is None:
            return "constant", {"classes": classes}
        raw = gate._booster.save_raw(raw_format="json")
        return "xgboost", {
            "xgboost_json": np.frombuffer(bytes(raw), dtype=np.uint8).copy(),
            "classes": classes,
        }
    raise NotImplementedError(f"gate {type(gate).__name__} has no lean form")


def _expert_spec(e: Any) -> tuple[Any, ...]:
    """("gp", kernel, sparse, arrays) | ("poly", arrays) | ("bnn", arrays)."""
    from bayes_ccr.ccr.experts.bnn import BNNExpert
    from bayes_ccr.ccr.experts.gp import GPExpert
    from bayes_ccr.ccr.experts.poly import PolyExpert
    from bayes_ccr.ccr.experts.sparse_gp import SparseGPExpert

    if isinstance(e, GPExpert) and e.delegate_ is not None:
        e = e.delegate_
    if isinstance(e, GPExpert):
        c = e._np
        return (
            "gp",
            e.kernel,
            False,
            {
                "center": c["center"],
                "ls": e.lengthscale_,
                "B": c["scaled"],
                "alpha": c["alpha"],
                "chol": c["chol"],
                "const": c["const"],
                "os": c["outputscale"],
                "noise": c["noise"],
                "y_mean": e.y_mean_,
                "y_scale": e.y_scale_,
            },
        )
    if isinstance(e, SparseGPExpert):
        c = e._np
        return (
            "gp",
            e.kernel,
            True,
            {
                "center": c["center"],
                "ls": c["lengthscale"],
                "B": (c["inducing"] - c["center"]) / c["lengthscale"],
                "alpha": c["L_inv_T"] @ c["m"],
                "L_inv_T": c["L_inv_T"],
                "S": c["S"],
                "jitter": c["jitter"],
                "const": c["const"],
                "os": c["outputscale"],
                "noise": c["noise"],
                "y_mean": e.y_mean_,
                "y_scale": e.y_scale_,
            },
        )
    if isinstance(e, PolyExpert):
        df = 2.0 * e.a_n_
        return "poly", {
            "powers": np.asarray(e.powers_, dtype=np.int64),
            "coef": e.coef_,
            "cov": e.coef_cov_,
            "scalars": np.array(
                [e.y_mean_, e.y_scale_, (e.b_n_ / e.a_n_) * df / (df - 2.0)]
            ),
        }
    if isinstance(e, BNNExpert):
        c = e._np
        return "bnn", {
            "W1": c["W1"],
            "b1": c["b1"],
            "W2": c["W2"],
            "b2": c["b2"],
            "scalars": np.array([e.y_mean_, e.y_scale_, float(np.mean(c["noise"]))]),
        }
    raise NotImplementedError(
        f"expert {type(e).__name__} has no lean form (a callable expert?); "
        "use predict_dist"
    )


def _gp_block(
    kernel: str, sparse: bool, members: list[tuple[int, dict[str, Any]]], dtype: str
) -> _GPBlock:
    """Stack GP experts, padding their points to a common count (module doc)."""
    G = len(members)
    M = max(np.shape(a["B"])[0] for _, a in members)
    d = np.shape(members[0][1]["B"])[1]
    B = np.zeros((G, M, d))
    B[:, :, 0] = _FAR  # padding: far from everything, weight 0
    alpha = np.zeros((G, M))
    square = np.zeros((G, M, M))
    eye_pad = np.zeros((G, M, M))
    S = np.zeros((G, M, M))
    scal = {k: np.zeros(G) for k in ("const", "os", "noise", "y_mean", "y_scale")}
    jitter = np.zeros(G)
    center, ls = np.zeros((G, d)), np.zeros((G, d))
    for g, (_, a) in enumerate(members):
        m = np.shape(a["B"])[0]
        B[g, :m] = a["B"]
        alpha[g, :m] = a["alpha"]
        center[g], ls[g] = a["center"], a["ls"]
        for k in scal:
            scal[k][g] = float(a[k])
        if sparse:
            square[g, :m, :m] = a["L_inv_T"]
            S[g, :m, :m] = a["S"]
            jitter[g] = float(a["jitter"])
        else:
            square[g, :m, :m] = a["chol"]
            eye_pad[g, m:, m:] = np.eye(M - m)
    arrays: dict[str, Any] = {
        "center": center,
        "ls": ls,
        "B": B,
        "Bt": B.transpose(0, 2, 1),
        "b_sq": np.einsum("gmd,gmd->gm", B, B),
        "alpha": alpha,
        **scal,
    }
    if sparse:
        arrays.update({"L_inv_T": square, "S": S, "jitter": jitter})
    else:
        arrays["chol"] = square + eye_pad
    return _GPBlock(kernel, sparse, tuple(c for c, _ in members), _cast(arrays, dtype))


def _kernel_matrix(kernel: str, A: np.ndarray, B: np.ndarray, os_: float) -> np.ndarray:
    """k(A, B) for points already centred and divided by the lengthscales."""
    d2 = np.maximum(
        (A * A).sum(-1)[:, None] + (B * B).sum(-1)[None, :] - 2.0 * (A @ B.T), 0.0
    )
    if kernel == "rbf":
        return os_ * np.exp(-0.5 * d2)
    r = np.sqrt(5.0 * d2)
    return os_ * (1.0 + r + (5.0 / 3.0) * d2) * np.exp(-r)


def _greedy_subset(K: np.ndarray, m: int) -> np.ndarray:
    """At most m indices by pivoted Cholesky of K: each the point the chosen
    ones explain least (largest residual prior variance); deterministic.  Stops
    early once every point is explained to 1e-10 of its prior variance (more
    would only make k(Z', Z') singular)."""
    n = K.shape[0]
    resid = np.diag(K).astype(np.float64).copy()
    floor = 1e-10 * float(resid.max())
    F = np.zeros((n, m))
    chosen: list[int] = []
    for i in range(m):
        j = int(np.argmax(resid))
        if resid[j] <= floor:
            break
        chosen.append(j)
        col = (K[:, j] - F[:, :i] @ F[j, :i]) / math.sqrt(resid[j])
        F[:, i] = col
        resid = np.maximum(resid - col * col, 0.0)
        resid[chosen] = -np.inf
    return np.sort(np.asarray(chosen, dtype=np.int64))


def reduce_gp(
    kernel: str, sparse: bool, arrays: dict[str, Any], m: int
) -> dict[str, Any]:
    """A GP expert's posterior carried by ``m`` of its points, as a sparse GP.

    The points Z' are chosen from the expert's own (training rows of an exact
    GP, inducing points of a sparse one) by pivoted Cholesky of their prior
    covariance.  The expert's posterior of f(Z') (mean μ', covariance Σ') then
    becomes the variational distribution of a whitened sparse GP on Z'
    (m' = L'⁻¹μ', S' = L'⁻¹Σ'L'⁻ᵀ, L' = chol(k(Z', Z') + jitter)): its
    predictive mean k(x, Z')K'⁻¹μ' is the projection of the expert's mean on
    the span of k(·, Z').  Exact when Z' holds every point (tested); with
    fewer, an approximation, and not a cheap one on the default closed-loop
    model: 64 of its 128 inducing points raised the held-out CRPS by about
    20 % (``benchmarks/bench_lean.py``).

    Parameters
    ----------
    kernel : {"matern52", "rbf"}
    sparse : bool
        Whether ``arrays`` describe a sparse (True) or exact GP.
    arrays : dict
        The expert's arrays as :class:`LeanCCR` collects them.
    m : int
        Points to keep (at most the expert's).

    Returns
    -------
    dict
        Arrays of a sparse GP expert, in the same form.
    """
    B = np.asarray(arrays["B"], dtype=np.float64)
    os_ = float(arrays["os"])
    K = _kernel_matrix(kernel, B, B, os_)
    idx = _greedy_subset(K, min(int(m), B.shape[0]))
    m = idx.size
    alpha = np.asarray(arrays["alpha"])
    if sparse:
        # u = L v with L Lᵀ = k(Z, Z) + jitter: q(u) = N(L m, L S Lᵀ), and
        # L m = (k(Z, Z) + jitter) α.  Its marginal on Z' keeps the jitter, so
        # keeping every point gives the expert back exactly.
        jitter = float(arrays["jitter"])
        L = solve_triangular(
            arrays["L_inv_T"].T, np.eye(B.shape[0]), lower=True, check_finite=False
        )
        mu = ((K + jitter * np.eye(B.shape[0])) @ alpha)[idx]
        cov = (L @ arrays["S"] @ L.T)[np.ix_(idx, idx)]
    else:
        # The exact posterior of f(Z'): mean k(Z', X) α, covariance
        # k(Z', Z') − V ᵀV with V = L⁻¹ k(X, Z').
        jitter = 1e-6  # gpytorch's variational jitter in float64
        mu = K[idx] @ alpha
        V = solve_triangular(arrays["chol"], K[idx].T, lower=True, check_finite=False)
        cov = K[np.ix_(idx, idx)] - V.T @ V
    cov = 0.5 * (cov + cov.T)
    Lp = np.linalg.cholesky(K[np.ix_(idx, idx)] + jitter * np.eye(m))
    L_inv = solve_triangular(Lp, np.eye(m), lower=True, check_finite=False)
    m_w = L_inv @ mu
    return {
        "center": arrays["center"],
        "ls": arrays["ls"],
        "B": B[idx],
        "alpha": L_inv.T @ m_w,
        "L_inv_T": L_inv.T.copy(),
        "S": L_inv @ cov @ L_inv.T,
        "jitter": jitter,
        "const": arrays["const"],
        "os": os_,
        "noise": arrays["noise"],
        "y_mean": arrays["y_mean"],
        "y_scale": arrays["y_scale"],
    }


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
