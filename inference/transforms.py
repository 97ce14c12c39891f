"""The bijection between box-bounded parameters ``x`` and free coordinates ``z``.

Per parameter, by which bounds are finite:

* two finite bounds, by the problem's ``transform``:

  - ``"logit"`` (default): ``x = lower + (upper - lower) * sigmoid(z)``,
  - ``"probit"``: ``x = lower + (upper - lower) * Phi(z)``, ``Phi`` the standard
    normal CDF,

* only a lower bound: ``x = lower + exp(z)``,
* only an upper bound: ``x = upper - exp(-z)``,
* no bound: ``x = z``.

Both two-sided maps give the same posterior over ``x``; they differ in the shape the
density has in ``z``. Where a posterior density is bounded and non-zero at a bound,
its free-space tail towards that bound is exponential under the logit
(``|dx/dz| ~ e^{-|z|}``) and Gaussian under the probit (``|dx/dz| = span phi(z)``).
HMC with one step size mixes a Gaussian tail better; the probit saturates sooner in
floating point (``Phi(z)`` is 1 to double precision for ``z > 8.3``; the sigmoid
for ``z > 37``), which the callers' clipping to the closed box absorbs, as for the
logit. The probit is evaluated from the nearer bound
(``upper - span Phi(-z)`` for ``z > 0``), so both ends keep their precision.

:func:`to_bounded` and :func:`log_det_jacobian` are written once over a backend ``xp``
(:mod:`inference.backend`), so numpy numbers and the torch graph come from one formula;
they read the constants of :func:`box_constants` (bounds with infinities replaced by
0, so that no branch of a ``where`` carries ``inf * 0`` into a gradient, and the masks
of each kind). :func:`to_free`, :func:`derivatives` and :func:`curvature` are numpy
only. Every consumer of the transform (the problem's densities, the potential's
gradient, the Gauss-Newton Hessian) reads it from here.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy import special

from inference.backend import sigmoid

Array = npt.NDArray[np.floating[Any]]
IntArray = npt.NDArray[np.int_]

TWO_SIDED, LOWER, UPPER, FREE = 0, 1, 2, 3
TRANSFORMS = ("logit", "probit")
_HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)

__all__ = [
    "FREE",
    "LOWER",
    "TRANSFORMS",
    "TWO_SIDED",
    "UPPER",
    "box_constants",
    "check_transform",
    "curvature",
    "derivatives",
    "kinds",
    "log_det_jacobian",
    "log_jacobian_terms",
    "to_bounded",
    "to_free",
]


def check_transform(transform: Any) -> str:
    """``transform`` if it names a two-sided map, else a ``ValueError``."""
    if not isinstance(transform, str) or transform not in TRANSFORMS:
        raise ValueError(
            f"transform must be one of {', '.join(map(repr, TRANSFORMS))} (the map "
            f"of two-sided bounds to free space); got {transform!r}"
        )
    return transform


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


def _two_sided(z: Any, lo: Any, hi: Any, transform: str, xp: Any) -> Any:
    """``lo + (hi - lo) F(z)``, ``F`` the sigmoid or ``Phi``."""
    if transform == "logit":
        return lo + (hi - lo) * xp.sigmoid(z)
    # Phi from the nearer end: 1 - Phi(z) = Phi(-z) keeps hi - x exact for z > 0.
    pos = z > 0
    return xp.where(pos, hi - (hi - lo) * xp.ndtr(-z), lo + (hi - lo) * xp.ndtr(z))


def to_bounded(z: Any, c: dict[str, Any], xp: Any, transform: str = "logit") -> Any:
    """Free ``z`` (..., n_params) to the bounded space, in backend ``xp``.

    ``c`` is :func:`box_constants` in that backend. No clipping: the numpy caller
    clips to the closed box (floating-point saturation of the sigmoid or ``Phi``).
    """
    lo, hi = c["lo0"], c["hi0"]
    zero = xp.zeros_like(z)
    two = _two_sided(z, lo, hi, transform, xp)
    low = lo + xp.exp(xp.where(c["low"], z, zero))
    up = hi - xp.exp(xp.where(c["up"], -z, zero))
    return xp.where(c["two"], two, xp.where(c["low"], low, xp.where(c["up"], up, z)))


def log_det_jacobian(
    z: Any, c: dict[str, Any], xp: Any, transform: str = "logit"
) -> Any:
    """``sum_i log |dx_i / dz_i|`` for free ``z`` (..., n_params) -> (...)."""
    return log_jacobian_terms(z, c, xp, transform).sum(-1)


def log_jacobian_terms(
    z: Any, c: dict[str, Any], xp: Any, transform: str = "logit"
) -> Any:
    """Each coordinate's ``log |dx_i / dz_i|`` for free ``z`` (..., n_params)."""
    # A span of 1 where unused keeps its log finite.
    span = xp.where(c["two"], c["hi0"] - c["lo0"], c["ones"])
    if transform == "logit":
        # log sigmoid(z) + log sigmoid(-z) = -softplus(-z) - softplus(z)
        two = xp.log(span) - xp.softplus(-z) - xp.softplus(z)
    else:  # log phi(z) = -z^2 / 2 - log sqrt(2 pi)
        two = xp.log(span) - 0.5 * z**2 - _HALF_LOG_2PI
    one_sided = xp.where(c["low"], z, xp.where(c["up"], -z, xp.zeros_like(z)))
    return xp.where(c["two"], two, one_sided)


def to_free(
    x: Array, lo: Array, hi: Array, kind: IntArray, transform: str = "logit"
) -> Array:
    """Bounded ``x`` (..., n_params) to free space (numpy); a bound maps to +-inf."""
    z = x.copy()
    with np.errstate(divide="ignore", invalid="ignore"):
        m = kind == TWO_SIDED
        if np.any(m):
            span = hi[m] - lo[m]
            u = (x[..., m] - lo[m]) / span
            if transform == "logit":
                z[..., m] = np.log(u) - np.log1p(-u)
            else:  # from the nearer end, as in to_bounded
                v = (hi[m] - x[..., m]) / span
                z[..., m] = np.where(u < 0.5, special.ndtri(u), -special.ndtri(v))
        m = kind == LOWER
        if np.any(m):
            z[..., m] = np.log(x[..., m] - lo[m])
        m = kind == UPPER
        if np.any(m):
            z[..., m] = -np.log(hi[m] - x[..., m])
    return z


def curvature(
    z: Array, lo: Array, hi: Array, kind: IntArray, transform: str = "logit"
) -> tuple[Array, Array, Array, Array]:
    """Per coordinate of ``z`` (..., n_params), numpy: ``T'``, ``(log T')'``,
    ``T''/T'`` and ``(log T')''`` of the map ``x = T(z)``.

    ``T' = dx/dz``; ``log T'`` is the coordinate's log-Jacobian, so
    ``(log T')' = T''/T'`` (both returned, as the Gauss-Newton Hessian names them).
    """
    t1 = np.ones_like(z)
    dlogj = np.zeros_like(z)
    d2logj = np.zeros_like(z)
    m = kind == TWO_SIDED
    if np.any(m):
        zm = z[..., m]
        span = hi[m] - lo[m]
        if transform == "logit":
            s = sigmoid(zm)
            t1[..., m] = span * s * (1.0 - s)
            dlogj[..., m] = 1.0 - 2.0 * s  # d/dz [log s + log(1 - s)]
            d2logj[..., m] = -2.0 * s * (1.0 - s)
        else:
            t1[..., m] = span * np.exp(-0.5 * zm**2 - _HALF_LOG_2PI)
            dlogj[..., m] = -zm  # d/dz log phi(z)
            d2logj[..., m] = -1.0
    with np.errstate(over="ignore"):
        m = kind == LOWER
        if np.any(m):
            t1[..., m] = np.exp(z[..., m])
            dlogj[..., m] = 1.0
        m = kind == UPPER
        if np.any(m):
            t1[..., m] = np.exp(-z[..., m])
            dlogj[..., m] = -1.0
    return t1, dlogj, dlogj.copy(), d2logj


def derivatives(
    z: Array, lo: Array, hi: Array, kind: IntArray, transform: str = "logit"
) -> tuple[Array, Array]:
    """``dx/dz`` per coordinate and the gradient of ``log |dx/dz|`` in ``z`` (numpy).

    Parameters
    ----------
    z : array, shape (n, n_params)
    """
    t1, dlogj, _, _ = curvature(z, lo, hi, kind, transform)
    return t1, dlogj
