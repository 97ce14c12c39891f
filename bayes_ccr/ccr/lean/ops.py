"""Array shims of the lean form: one set of formulas, evaluated in numpy or torch.

The lean experts and gates are written against ``xp``, either :class:`NP` or
:func:`torch_ops`, so that the numpy and the torch twin cannot drift apart.
"""

from __future__ import annotations

import functools
from typing import Any

import numpy as np
from scipy.linalg import solve_triangular

__all__ = ["NP", "TorchOps", "cast", "to_torch", "torch_ops"]


class NP:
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


class TorchOps:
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
def torch_ops() -> TorchOps:
    """The torch shim (built once; imports torch)."""
    return TorchOps()


def to_torch(arrays: dict[str, np.ndarray]) -> dict[str, Any]:
    """Arrays as tensors (integer arrays as torch.long)."""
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


def cast(arrays: dict[str, Any], dtype: str) -> dict[str, np.ndarray]:
    """Float arrays to ``dtype``, integer arrays kept, all contiguous copies."""
    out = {}
    for k, v in arrays.items():
        a = np.asarray(v)
        if np.issubdtype(a.dtype, np.floating):
            a = a.astype(dtype)
        out[k] = np.ascontiguousarray(a).copy()
    return out
