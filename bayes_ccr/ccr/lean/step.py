"""One GP expert's mean and gradient on a rollout's step rows, in raw inputs.

A gradient sampler calls the lean model once per rollout step, on a few dozen
rows (one per chain), thousands of times per plan. At that size numpy's cost
is per call, not per element: on 16 rows of a 128-point sparse GP (13 inputs)
allocating the (16, 128) results took as long as computing them, and the
batched (G = 1) products were twice as slow as the 2-D ones. :class:`GPStep`
is :meth:`GPBlock.mean_grad <bayes_ccr.ccr.lean.experts.GPBlock.mean_grad>`
for one GP (G = 1) with the model's input scaling folded into its centre and
lengthscales, 2-D products and its work arrays kept between calls (per thread,
per row count). Same formulas; equal to the general path to rounding (tested):
a rollout's mean and gradient call took 25 µs instead of 34-39 µs.
"""

from __future__ import annotations

import threading
from typing import Any

import numpy as np

__all__ = ["GPStep"]

#: Row counts whose work arrays a thread keeps (oldest dropped first).
_KEEP = 4


class GPStep:
    """Mean (n,) and gradient (n, d) in raw inputs of a one-GP lean block.

    Parameters
    ----------
    block : GPBlock
        A block of exactly one GP expert.
    x_min, x_scale : arrays (d,)
        The model's input scaling, ``Xs = (X - x_min) / x_scale``.
    """

    def __init__(self, block: Any, x_min: np.ndarray, x_scale: np.ndarray) -> None:
        q = block._fast
        if q["aug"].shape[0] != 1:
            raise ValueError(f"GPStep needs a block of one GP, got {q['aug'].shape[0]}")
        self.rbf = block.kernel == "rbf"
        dtype = q["aug"].dtype
        x_min = np.asarray(x_min, dtype=dtype)
        x_scale = np.asarray(x_scale, dtype=dtype)
        # (Xs - c) f / ℓ = (X - (x_min + c x_scale)) f / (ℓ x_scale)
        self.center = x_min + q["center"][0, 0] * x_scale
        self.inv_ls = q["inv_ls"][0, 0] / x_scale
        self.aug = np.ascontiguousarray(q["aug"][0])  # (d + 2, M)
        self.wb_y = np.ascontiguousarray(q["wb_y"][0])  # (M, d + 1)
        self.w3_y = np.ascontiguousarray(q["w3_y"][0, :, 0])  # (M,)
        self.mu0 = q["mu0"][0, 0]
        self.gcoef = q["gcoef"][0, 0] / x_scale
        self.dtype = dtype
        self.d, self.m = self.aug.shape[0] - 2, self.aug.shape[1]
        self._local = threading.local()

    def __getstate__(self) -> dict[str, Any]:
        """Pickle and copy the constants, not the work arrays."""
        return {k: v for k, v in self.__dict__.items() if k != "_local"}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._local = threading.local()

    def _work(self, n: int) -> dict[str, np.ndarray]:
        """This thread's work arrays for n rows (the last few row counts kept:
        a rollout's dead members change n, which must not grow the cache)."""
        cache = self._local.__dict__.setdefault("by_rows", {})
        w = cache.get(n)
        if w is None:
            if len(cache) >= _KEEP:
                del cache[next(iter(cache))]  # the oldest row count
            d, m, dt = self.d, self.m, self.dtype
            w = {
                "A": np.empty((n, d + 2), dtype=dt),
                "D": np.empty((n, m), dtype=dt),
                "R": np.empty((n, m), dtype=dt),
                "E": np.empty((n, m), dtype=dt),
                "S": np.empty((n, d + 1), dtype=dt),
            }
            w["A"][:, d + 1] = 1.0  # never written again
            cache[n] = w
        return w

    def mean_grad(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Mean (n,) and d mean / d X (n, d) at raw rows ``X`` (n, d).

        The results are new arrays; only the intermediates are reused.
        """
        n = X.shape[0]
        mean, grad = np.empty(n, dtype=self.dtype), np.empty((n, self.d), self.dtype)
        self.mean_grad_into(X, mean, grad)
        return mean, grad

    def mean_grad_into(self, X: np.ndarray, mean: np.ndarray, grad: np.ndarray) -> None:
        """:meth:`mean_grad` written into ``mean`` (n,) and ``grad`` (n, d).

        A rollout passes the rows of its own result arrays, so a step allocates
        and copies nothing.
        """
        d = self.d
        w = self._work(X.shape[0])
        A, D, S = w["A"], w["D"], w["S"]
        a = A[:, :d]
        np.subtract(X, self.center, out=a)
        np.multiply(a, self.inv_ls, out=a)
        np.vecdot(a, a, out=A[:, d])
        np.matmul(A, self.aug, out=D)  # |f a - f b|²
        if self.rbf:
            np.multiply(D, -0.5, out=D)
            np.minimum(D, 0.0, out=D)
            np.exp(D, out=D)
            np.matmul(D, self.wb_y, out=S)
            np.add(S[:, d], self.mu0, out=mean)
        else:
            R, E = w["R"], w["E"]
            np.maximum(D, 0.0, out=D)
            np.sqrt(D, out=R)
            np.negative(R, out=E)
            np.exp(E, out=E)
            np.multiply(D, E, out=D)  # r² e^{−r}
            np.add(R, 1.0, out=R)
            np.multiply(R, E, out=R)  # q = e^{−r}(1 + r)
            np.matmul(R, self.wb_y, out=S)
            np.matmul(D, self.w3_y, out=mean)
            mean += S[:, d]
            mean += self.mu0
        np.multiply(a, S[:, d : d + 1], out=grad)
        grad -= S[:, :d]
        grad *= self.gcoef
