"""The lean experts: fitted experts as plain arrays, stacked where they can be.

GP experts (exact ``gp``, sparse ``sparse_gp``, and an exact GP that delegated
to the sparse one) of one kernel and kind are stacked into one
:class:`GPBlock`: their training / inducing points are padded to a common
size, so one batched product serves all of them. Padding points sit 10⁶
lengthscales away (their kernel values are exactly 0) with weight 0. A
polynomial or a BNN expert is one block each. Every block has ``forward(p, Xs,
xp, want_var)`` (numpy or torch by ``xp``) and ``mean_grad(Xs)`` (numpy, the
gradient by hand); the formulas are those of each expert module, whose numpy
caches ``_np`` are reused (:func:`expert_spec`).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from bayes_ccr.ccr.experts.bnn import BNNExpert
from bayes_ccr.ccr.experts.gp import GPExpert
from bayes_ccr.ccr.experts.poly import PolyExpert
from bayes_ccr.ccr.experts.sparse_gp import SparseGPExpert
from bayes_ccr.ccr.lean.ops import NP, cast, to_torch

__all__ = [
    "ArrayBlock",
    "BNNBlock",
    "Block",
    "GPBlock",
    "PolyBlock",
    "expert_spec",
    "gp_block",
    "scaled_kernel",
]

# Padding points of a GP block, in lengthscales from everything: k = 0 exactly.
_FAR = 1e6
_SQRT5 = math.sqrt(5.0)


def scaled_kernel(
    kernel: str, A: Any, Bt: Any, b_sq: Any, os_: Any, xp: Any
) -> tuple[Any, Any]:
    """k(A, B) (..., n, M) of points already centred and divided by the
    lengthscales, with ``Bt`` B's transpose (..., d, M) and ``b_sq`` its squared
    row norms (..., M); also (e^{−r}, r) for the Matérn's gradient (RBF: (K,
    None)). numpy or torch by ``xp``.
    """
    d2 = xp.clamp0((A * A).sum(-1)[..., None] + b_sq[..., None, :] - 2.0 * (A @ Bt))
    if kernel == "rbf":
        K = os_ * xp.exp(-0.5 * d2)
        return K, (K, None)
    r = xp.sqrt(5.0 * d2)
    e = xp.exp(-r)
    K = os_ * (1.0 + r + (5.0 / 3.0) * d2) * e
    return K, (e, r)


@dataclass(frozen=True, eq=False)
class ArrayBlock:
    """An expert block: the mixture components it gives (``cols``), its arrays."""

    cols: tuple[int, ...]
    arrays: dict[str, np.ndarray]

    @functools.cached_property
    def tensors(self) -> dict[str, Any]:
        """The arrays as tensors, for the torch twin (built once)."""
        return to_torch(self.arrays)


@dataclass(frozen=True, eq=False)
class GPBlock(ArrayBlock):
    """GP experts of one kernel and kind (exact or sparse), stacked (G of them).

    Arrays: ``center``, ``ls`` (G, d); ``B`` (G, M, d) points scaled by the
    lengthscales, ``Bt`` its transpose, ``b_sq`` (G, M); ``alpha`` (G, M);
    ``const``, ``os``, ``noise``, ``y_mean``, ``y_scale`` (G,); exact:
    ``chol`` (G, M, M); sparse: ``L_inv_T``, ``S`` (G, M, M), ``jitter`` (G,).
    """

    kernel: str
    sparse: bool

    def _kernel(self, p: dict[str, Any], A: Any, xp: Any) -> tuple[Any, Any]:
        """K(x, Z) (G, n, M) for scaled inputs A (G, n, d), and what makes it."""
        return scaled_kernel(
            self.kernel, A, p["Bt"], p["b_sq"], p["os"][:, None, None], xp
        )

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
        w = (p["os"][:, None] * p["alpha"])[..., None]  # (G, M, 1)
        ys = p["y_scale"][:, None, None]
        # mean_grad's constants, in y units: [w f b | w] (G, M, d + 1) gives
        # Σ_m q_m w_m f b_m and Σ_m q_m w_m in one product; the Matérn's
        # r² e^{−r} / 3 term; the gradient's factor c / (ℓ f), c = −5/3 or −1.
        c = -5.0 / 3.0 if self.kernel == "matern52" else -1.0
        return {
            "aug": aug,
            "inv_ls": (f / p["ls"])[:, None],
            "center": p["center"][:, None],
            "weights": w,
            "wb_y": ys * np.concatenate([w * B, w], axis=-1),
            "w3_y": ys * w / 3.0,
            "mu0": (p["y_mean"] + p["y_scale"] * p["const"])[:, None],
            "gcoef": (c / f) / p["ls"][:, None],
        }

    def _distances(self, Xs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Squared distances (G, n, M) in :attr:`_fast`'s units, and ``f·a``."""
        q = self._fast
        G, n, d = q["center"].shape[0], Xs.shape[0], Xs.shape[1]
        A = np.empty((G, n, d + 2), dtype=Xs.dtype)
        a = A[..., :d]
        np.subtract(Xs[None], q["center"], out=a)
        a *= q["inv_ls"]
        np.einsum("gnd,gnd->gn", a, a, out=A[..., d])
        A[..., d + 1] = 1.0
        return A @ q["aug"], a

    def mean_np(self, Xs: np.ndarray) -> np.ndarray:
        """Means (n, G): :meth:`forward`'s without variances, in fewer passes."""
        q, p = self._fast, self.arrays
        D, _ = self._distances(Xs)  # squared distances (G, n, M)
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
        """Means (n, G) and their gradients in the scaled inputs (n, G, d).

        :meth:`mean_grad_reference`'s formulas in fewer passes over (G, n, M):
        the distances as one product (:meth:`_distances`), the Matérn's
        polynomial fused, and both reductions of the gradient as one product
        with ``[w b | w]``. With a = (x − c)/ℓ, w = s·alpha, q_m = e^{−r}(1 + r):
        Matérn 5/2 ∂μ_z/∂a = −(5/3) (a Σ q w − Σ q w b) and μ_z = const +
        Σ (q + r² e^{−r}/3) w (r² = 5|a − b|²); RBF with q = e^{−|a−b|²/2}:
        ∂μ_z/∂a = −(a Σ q w − Σ q w b), μ_z = const + Σ q w.
        """
        q = self._fast
        D, af = self._distances(Xs)  # D = |f a − f b|², af = f a
        d = Xs.shape[1]
        if self.kernel == "rbf":
            D *= -0.5
            np.minimum(D, 0.0, out=D)
            Q = np.exp(D, out=D)
            S = Q @ q["wb_y"]  # (G, n, d + 1): y_scale [Σ q w b | Σ q w]
            mean = S[..., d] + q["mu0"]
        else:
            np.maximum(D, 0.0, out=D)
            r = np.sqrt(D)
            e = np.negative(r)
            np.exp(e, out=e)
            D *= e  # r² e^{−r}
            r += 1.0
            r *= e  # q = e^{−r}(1 + r)
            S = r @ q["wb_y"]
            mean = (D @ q["w3_y"])[..., 0]
            mean += S[..., d]
            mean += q["mu0"]
        # y_scale ∂μ_z/∂x = c/(ℓ f) (f a Σ q w − Σ q w f b), per scaled input.
        dA = af * S[..., d : d + 1]
        dA -= S[..., :d]
        dA *= q["gcoef"]
        return mean.T, dA.transpose(1, 0, 2)

    def mean_grad_reference(self, Xs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`mean_grad` by the shared kernel formula (the reference for tests)."""
        p = self.arrays
        A = (Xs[None] - p["center"][:, None]) / p["ls"][:, None]
        K, (e, r) = self._kernel(p, A, NP)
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
class PolyBlock(ArrayBlock):
    """One Bayesian polynomial expert: design exponents, coefficients, covariance.

    Arrays: ``powers`` (p, d) int, ``coef`` (p,), ``cov`` (p, p), ``scalars``
    (3,) = (y_mean, y_scale, var_factor) with var_factor = (b_n/a_n)·ν/(ν − 2).
    """

    @functools.cached_property
    def tensors(self) -> dict[str, Any]:
        t = to_torch(self.arrays)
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
        if xp is NP:
            return np.stack(cols, axis=-1)
        return xp.torch.stack(cols, dim=-1)

    def forward(
        self, p: dict[str, Any], Xs: Any, xp: Any, want_var: bool
    ) -> tuple[Any, Any]:
        deg = int(self.arrays["powers"].max(initial=0))
        xpow = self._powers(Xs, deg, xp)
        if xp is NP:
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
        xpow = self._powers(Xs, deg, NP)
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
class BNNBlock(ArrayBlock):
    """One BNN expert: its posterior draws, first layers stacked.

    Arrays: ``W1`` (d, S·H), ``b1`` (S·H,), ``W2`` (S, H), ``b2`` (S,),
    ``scalars`` (3,) = (y_mean, y_scale, mean noise variance in y units).
    """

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
        means, hidden = self._draws(p, Xs, NP)
        s = p["W2"].shape[0]
        # d mean/dx = (y_scale / S) Σ_s W1_s diag(1 − h_s²) W2_s.
        g = (1.0 - hidden * hidden) * p["W2"].reshape(-1)
        dmu = (p["scalars"][1] / s) * (g @ p["W1"].T)
        return means.mean(-1)[:, None], dmu[:, None, :]


Block = GPBlock | PolyBlock | BNNBlock


def expert_spec(e: Any) -> tuple[Any, ...]:
    """("gp", kernel, sparse, arrays) | ("poly", arrays) | ("bnn", arrays)."""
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


def gp_block(
    kernel: str, sparse: bool, members: list[tuple[int, dict[str, Any]]], dtype: str
) -> GPBlock:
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
    return GPBlock(
        cols=tuple(c for c, _ in members),
        arrays=cast(arrays, dtype),
        kernel=kernel,
        sparse=sparse,
    )
