"""The GP experts' kernels: one list of names, the gpytorch module and its numpy twin.

Both GP experts (exact and sparse) use ``ScaleKernel(Matern 5/2 or RBF, ARD)``
with the priors of :mod:`bayes_ccr.ccr.experts.gp` (lengthscale LogNormal(√2 +
½ log d, √3), outputscale Gamma(2, 0.15), or log-normal priors around a
``prior_center``). :func:`build_kernel` makes the gpytorch module that is
fitted; :func:`kernel_numpy` evaluates the fitted kernel in numpy for the fast
prediction paths.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = [
    "KERNELS",
    "build_kernel",
    "check_kernel",
    "cross_kernel_points",
    "kernel_numpy",
    "kernel_scaled",
    "unit_cross_kernel",
]

#: Kernel names the GP experts accept.
KERNELS = ("matern52", "rbf")

#: Input scale s of :func:`unit_cross_kernel`: with a = s (x − c)/ℓ the squared
#: distance D = |a − b|² gives the kernel without a further product: Matérn 5/2
#: (1 + √D + D/3) e^{−√D} (D = 5 r²), RBF e^{−D} (D = r²/2).
_DISTANCE_SCALE = {"matern52": math.sqrt(5.0), "rbf": math.sqrt(0.5)}


def check_kernel(kernel: str) -> None:
    """Raise a ValueError unless ``kernel`` is one of :data:`KERNELS`."""
    if kernel not in KERNELS:
        raise ValueError(f"kernel must be one of {KERNELS}, got {kernel!r}")


def build_kernel(
    kernel: str,
    n_inputs: int,
    center: dict[str, Any] | None = None,
    width: float = 0.5,
) -> Any:
    """``ScaleKernel(Matern 5/2 or RBF, ARD)`` with the GP experts' priors.

    ``center`` (``"lengthscale"`` (d,), ``"outputscale"`` in the units the
    kernel sees) replaces them by log-normal priors of log-sd ``width``
    centred there, and starts the hyper-parameters at the centre: the shared
    (hierarchical) prior of a cluster's GP around the GP of all rows.
    """
    import gpytorch
    import torch

    check_kernel(kernel)
    if center is not None:
        ls_c = np.broadcast_to(
            np.asarray(center["lengthscale"], dtype=np.float64), (n_inputs,)
        )
        prior = gpytorch.priors.LogNormalPrior(
            torch.as_tensor(np.log(ls_c)), torch.full((n_inputs,), float(width))
        )
    else:
        prior = gpytorch.priors.LogNormalPrior(
            math.sqrt(2.0) + 0.5 * math.log(n_inputs), math.sqrt(3.0)
        )
    if kernel == "matern52":
        base = gpytorch.kernels.MaternKernel(
            nu=2.5, ard_num_dims=n_inputs, lengthscale_prior=prior
        )
    else:
        base = gpytorch.kernels.RBFKernel(
            ard_num_dims=n_inputs, lengthscale_prior=prior
        )
    if center is not None:
        base.lengthscale = torch.as_tensor(ls_c.copy()).reshape(1, n_inputs)
        os_c = float(center["outputscale"])
        os_prior: Any = gpytorch.priors.LogNormalPrior(math.log(os_c), float(width))
    else:
        base.lengthscale = torch.full(
            (1, n_inputs), float(np.clip(0.5 * math.sqrt(n_inputs), 0.2, 2.0))
        )
        os_c, os_prior = 1.0, gpytorch.priors.GammaPrior(2.0, 0.15)
    scaled = gpytorch.kernels.ScaleKernel(base, outputscale_prior=os_prior)
    scaled.outputscale = os_c
    return scaled.double()


def kernel_numpy(
    kernel: str,
    X1: np.ndarray,
    X2: np.ndarray,
    lengthscale: np.ndarray,
    outputscale: float,
    center: np.ndarray | None = None,
) -> np.ndarray:
    """The kernel of :func:`build_kernel` in numpy: K(X1, X2), shape (n1, n2).

    ``lengthscale`` (d,) and ``outputscale`` are the fitted values; inputs are
    shifted by ``center`` (default the mean of X1, as gpytorch's Matérn does)
    before the squared distances |a|² + |b|² − 2a·b, which keeps their
    rounding error small. Matches gpytorch to rounding (about 1e-15).
    """
    c = X1.mean(axis=0) if center is None else center
    A = (X1 - c) / lengthscale
    B = (X2 - c) / lengthscale
    return kernel_scaled(kernel, A, B, np.einsum("ij,ij->i", B, B), outputscale)


def kernel_scaled(
    kernel: str, A: np.ndarray, B: np.ndarray, b_sq: np.ndarray, outputscale: float
) -> np.ndarray:
    """Kernel on inputs already centred and divided by the lengthscales.

    ``b_sq`` holds the squared norms of B's rows (cached by callers that
    evaluate against the same points many times).
    """
    d2 = A @ B.T
    d2 *= -2.0
    d2 += np.einsum("ij,ij->i", A, A)[:, None]
    d2 += b_sq[None, :]
    np.maximum(d2, 0.0, out=d2)
    if kernel == "rbf":
        d2 *= -0.5
        np.exp(d2, out=d2)
        d2 *= outputscale
        return d2
    # Matérn 5/2: (1 + √5 r + 5/3 r²) exp(−√5 r).
    r = np.sqrt(d2)
    r *= math.sqrt(5.0)
    out = np.exp(-r)
    d2 *= 5.0 / 3.0
    d2 += r
    d2 += 1.0
    out *= d2
    out *= outputscale
    return out


def cross_kernel_points(
    kernel: str, Z: np.ndarray, lengthscale: np.ndarray, center: np.ndarray
) -> np.ndarray:
    """Fixed points Z prepared for :func:`unit_cross_kernel`, shape (M, d + 2).

    Rows [−2 b, |b|², 1] with b = s (z − c)/ℓ (s of ``_DISTANCE_SCALE``), so
    that one product with the rows [a, 1, |a|²] of the inputs gives the squared
    distances |a|² + |b|² − 2 a·b.
    """
    B = (np.asarray(Z, dtype=np.float64) - center) * (
        _DISTANCE_SCALE[kernel] / lengthscale
    )
    d = B.shape[1]
    P = np.empty((B.shape[0], d + 2))
    P[:, :d] = -2.0 * B
    P[:, d] = np.einsum("ij,ij->i", B, B)
    P[:, d + 1] = 1.0
    return P


def unit_cross_kernel(
    kernel: str,
    X: np.ndarray,
    points: np.ndarray,
    lengthscale: np.ndarray,
    center: np.ndarray,
) -> np.ndarray:
    """K(X, Z) / outputscale, shape (n, M), Fortran-ordered (Kᵀ is C-contiguous).

    ``points`` from :func:`cross_kernel_points` with the same ``lengthscale``
    and ``center``.  The squared distances come from one (M, d + 2) x (d + 2, n)
    product and the kernel from few elementwise passes (the scale of
    ``_DISTANCE_SCALE`` is folded into the inputs), written into that product's
    output: about half the time of :func:`kernel_numpy`, equal to it to
    rounding (the distances summed in another order).  Fortran order is what a
    BLAS product from the right (``dtrmm(side=1)``) takes without a copy.
    """
    n, d = X.shape
    Aug = np.empty((n, d + 2))
    A = Aug[:, :d]
    np.subtract(X, center, out=A)
    A *= _DISTANCE_SCALE[kernel] / lengthscale
    Aug[:, d] = 1.0
    Aug[:, d + 1] = np.einsum("ij,ij->i", A, A)
    D = points @ Aug.T  # (M, n): D[j, i] = |a_i − b_j|²
    np.maximum(D, 0.0, out=D)
    if kernel == "rbf":
        np.negative(D, out=D)
        np.exp(D, out=D)
        return D.T
    r = np.sqrt(D)
    D *= 1.0 / 3.0
    D += r
    D += 1.0  # 1 + r + r²/3
    np.negative(r, out=r)
    np.exp(r, out=r)
    r *= D  # two (M, n) buffers in all: a block stays in cache
    return r.T
