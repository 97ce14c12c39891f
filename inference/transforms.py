"""The bijection between box-bounded parameters ``x`` and free coordinates ``z``.

Per parameter, by which bounds are finite:

* two finite bounds: ``x = lower + (upper - lower) * sigmoid(z)`` (scaled logit),
* only a lower bound: ``x = lower + exp(z)``,
* only an upper bound: ``x = upper - exp(-z)``,
* no bound: ``x = z``.

:func:`to_bounded` and :func:`log_det_jacobian` are written once over a backend ``xp``
(:mod:`inference.backend`), so numpy numbers and the torch graph come from one formula;
they read the constants of :func:`box_constants` (bounds with infinities replaced by
0, so that no branch of a ``where`` carries ``inf * 0`` into a gradient, and the masks
of each kind). :func:`to_free` and :func:`derivatives` are numpy only.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from inference.backend import sigmoid

Array = npt.NDArray[np.floating[Any]]
IntArray = npt.NDArray[np.int_]

TWO_SIDED, LOWER, UPPER, FREE = 0, 1, 2, 3

__all__ = [
    "FREE",
    "LOWER",
    "TWO_SIDED",
    "UPPER",
    "box_constants",
    "derivatives",
    "kinds",
    "log_det_jacobian",
    "to_bounded",
    "to_free",
]


def kinds(lo: Array, hi: Array) -> IntArray:
    """Each parameter's transform: ``TWO_SIDED``, ``LOWER``, ``UPPER`` or ``FREE``."""
    kind = np.full(lo.shape, FREE)
    fl, fh = np.isfinite(lo), np.isfinite(hi)
    kind[fl & fh] = TWO_SIDED
    kind[fl & ~fh] = LOWER
    kind[~fl & fh] = UPPER
    return kind


def box_constants(lo: Array, hi: Array, kind: IntArray) -> dict[str, Array]:
    """The arrays :func:`to_bounded` and :func:`log_det_jacobian` read, numpy."""
    return {
        "lo0": np.where(np.isfinite(lo), lo, 0.0),
        "hi0": np.where(np.isfinite(hi), hi, 0.0),
        "two": kind == TWO_SIDED,
        "low": kind == LOWER,
        "up": kind == UPPER,
        "ones": np.ones(lo.shape),
    }


def to_bounded(z: Any, c: dict[str, Any], xp: Any) -> Any:
    """Free ``z`` (..., n_params) to the bounded space, in backend ``xp``.

    ``c`` is :func:`box_constants` in that backend. No clipping: the numpy caller
    clips to the closed box (floating-point saturation of the sigmoid).
    """
    lo, hi = c["lo0"], c["hi0"]
    zero = xp.zeros_like(z)
    two = lo + (hi - lo) * xp.sigmoid(z)
    low = lo + xp.exp(xp.where(c["low"], z, zero))
    up = hi - xp.exp(xp.where(c["up"], -z, zero))
    return xp.where(c["two"], two, xp.where(c["low"], low, xp.where(c["up"], up, z)))


def log_det_jacobian(z: Any, c: dict[str, Any], xp: Any) -> Any:
    """``sum_i log |dx_i / dz_i|`` for free ``z`` (..., n_params) -> (...)."""
    # A span of 1 where unused keeps its log finite; and
    # log sigmoid(z) + log sigmoid(-z) = -softplus(-z) - softplus(z).
    span = xp.where(c["two"], c["hi0"] - c["lo0"], c["ones"])
    two = xp.log(span) - xp.softplus(-z) - xp.softplus(z)
    one_sided = xp.where(c["low"], z, xp.where(c["up"], -z, xp.zeros_like(z)))
    return xp.where(c["two"], two, one_sided).sum(-1)


def to_free(x: Array, lo: Array, hi: Array, kind: IntArray) -> Array:
    """Bounded ``x`` (..., n_params) to free space (numpy)."""
    z = x.copy()
    with np.errstate(divide="ignore", invalid="ignore"):
        m = kind == TWO_SIDED
        if np.any(m):
            u = (x[..., m] - lo[m]) / (hi[m] - lo[m])
            z[..., m] = np.log(u) - np.log1p(-u)
        m = kind == LOWER
        if np.any(m):
            z[..., m] = np.log(x[..., m] - lo[m])
        m = kind == UPPER
        if np.any(m):
            z[..., m] = -np.log(hi[m] - x[..., m])
    return z


def derivatives(z: Array, lo: Array, hi: Array, kind: IntArray) -> tuple[Array, Array]:
    """``dx/dz`` per coordinate and the gradient of ``log |dx/dz|`` in ``z`` (numpy).

    Parameters
    ----------
    z : array, shape (n, n_params)
    """
    dxdz = np.ones_like(z)
    dlogj = np.zeros_like(z)
    m = kind == TWO_SIDED
    if np.any(m):
        s = sigmoid(z[:, m])
        dxdz[:, m] = (hi[m] - lo[m]) * s * (1.0 - s)
        dlogj[:, m] = 1.0 - 2.0 * s  # d/dz [log s + log(1 - s)]
    with np.errstate(over="ignore"):
        m = kind == LOWER
        if np.any(m):
            dxdz[:, m] = np.exp(z[:, m])
            dlogj[:, m] = 1.0
        m = kind == UPPER
        if np.any(m):
            dxdz[:, m] = np.exp(-z[:, m])
            dlogj[:, m] = -1.0
    return dxdz, dlogj
