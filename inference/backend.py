"""The few array operations the problem's formulas need, in numpy and torch spellings.

:class:`~inference.problem.InverseProblem` writes its log-likelihood, prior, bounded
transform and log-Jacobian once, over an ``xp`` argument: :data:`NUMPY` gives numbers
(the ensemble smoothers, random walk, Nelder-Mead), :func:`torch_ops` a differentiable
graph (NUTS, L-BFGS). Each backend keeps its own numerically stable spelling (numpy's
``logaddexp`` and a split sigmoid, torch's ``softplus`` and ``sigmoid``); arithmetic,
``**`` and ``.sum(-1)`` are shared by both array types and need no shim.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

Array = npt.NDArray[np.floating[Any]]

__all__ = ["NUMPY", "NumpyOps", "TorchOps", "torch_ops"]


class NumpyOps:
    """numpy spellings."""

    name = "numpy"

    @staticmethod
    def constants(arrays: dict[str, Array], cache: dict[Any, Any]) -> dict[str, Any]:
        """The problem's constant arrays in this backend (numpy: as they are)."""
        return arrays

    @staticmethod
    def result(value: Any, what: str) -> Any:
        """What a user callable returned, as a float array."""
        return np.asarray(value, dtype=float)

    @staticmethod
    def where(cond: Any, a: Any, b: Any) -> Any:
        return np.where(cond, a, b)

    @staticmethod
    def exp(a: Any) -> Any:
        return np.exp(a)

    @staticmethod
    def log(a: Any) -> Any:
        return np.log(a)

    @staticmethod
    def sigmoid(z: Any) -> Any:
        return sigmoid(np.asarray(z, dtype=float))

    @staticmethod
    def softplus(a: Any) -> Any:
        return np.logaddexp(0, a)

    @staticmethod
    def ndtr(a: Any) -> Any:
        from scipy.special import ndtr

        return ndtr(a)

    @staticmethod
    def zeros_like(a: Any) -> Any:
        return np.zeros_like(a)

    @staticmethod
    def solve_lower(chol: Array, rows: Any) -> Any:
        """``L^{-1} r`` for each row ``r`` of ``rows`` (..., n), ``L`` lower (n, n)."""
        from scipy.linalg import solve_triangular

        flat = rows.reshape(-1, chol.shape[0])
        return solve_triangular(chol, flat.T, lower=True).T.reshape(rows.shape)


class TorchOps:
    """torch spellings, with constants converted to the dtype and device of ``like``."""

    name = "torch"

    def __init__(self, like: Any) -> None:
        import torch

        self.torch = torch
        self.dtype = like.dtype
        self.device = like.device

    def constants(
        self, arrays: dict[str, Array], cache: dict[Any, Any]
    ) -> dict[str, Any]:
        """``arrays`` as tensors, converted once per dtype and device (``cache``)."""
        key = (self.dtype, self.device)
        got = cache.get(key)
        if got is None:
            t = self.torch
            got = {
                k: t.as_tensor(v, device=self.device)
                if v.dtype == bool
                else t.as_tensor(v, dtype=self.dtype, device=self.device)
                for k, v in arrays.items()
            }
            cache[key] = got  # a cache, not state: the arrays never change
        return got

    def result(self, value: Any, what: str) -> Any:
        """What a user callable returned; it must be a tensor to keep the graph."""
        if not isinstance(value, self.torch.Tensor):
            raise TypeError(
                f"{what} must return a torch tensor when called with one (it is "
                "used on the torch path)"
            )
        return value

    def where(self, cond: Any, a: Any, b: Any) -> Any:
        return self.torch.where(cond, a, b)

    def exp(self, a: Any) -> Any:
        return self.torch.exp(a)

    def log(self, a: Any) -> Any:
        return self.torch.log(a)

    def sigmoid(self, z: Any) -> Any:
        return self.torch.sigmoid(z)

    def softplus(self, a: Any) -> Any:
        return self.torch.nn.functional.softplus(a)

    def ndtr(self, a: Any) -> Any:
        return self.torch.special.ndtr(a)

    def zeros_like(self, a: Any) -> Any:
        return self.torch.zeros_like(a)

    def solve_lower(self, chol: Any, rows: Any) -> Any:
        """``L^{-1} r`` for each row ``r`` of ``rows`` (..., n), ``L`` lower (n, n)."""
        flat = rows.reshape(-1, chol.shape[0])
        out = self.torch.linalg.solve_triangular(chol, flat.T, upper=False).T
        return out.reshape(rows.shape)


NUMPY = NumpyOps()


def torch_ops(like: Any) -> TorchOps:
    """The torch backend for tensors like ``like`` (its dtype and device)."""
    return TorchOps(like)


def sigmoid(z: Array) -> Array:
    """Logistic function without overflow for large ``|z|`` (numpy)."""
    out = np.empty_like(z)
    pos = z >= 0
    out[pos] = 1.0 / (1.0 + np.exp(-z[pos]))
    ez = np.exp(z[~pos])
    out[~pos] = ez / (1.0 + ez)
    return out
