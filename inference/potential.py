"""Batched log density and gradient in free space, for gradient samplers.

:func:`log_density_and_grad` evaluates ``log p(z | d)`` (log-Jacobian of the
free-to-bounded map included, see :mod:`inference.problem`) and its gradient for a
batch of free-space points ``z`` shaped (n_chains, n_params), in one forward call,
numpy in and out. Two routes, chosen by what the problem provides:

1. ``problem.forward_vjp`` (a numpy forward with its hand-derived adjoint): the
   whitened residual ``r_w = L^{-1}(g(x) - d)`` gives the cotangent
   ``dlogL/dy = -L^{-T} r_w``, the adjoint maps it to ``dlogL/dx``, and the chain
   rule through the bounded transform (``dx/dz`` per coordinate) and the gradients of
   the prior and of the log-Jacobian, written out by hand, complete it. A
   ``log_penalty`` is differentiated by torch autograd on its own (it is written with
   operations numpy and torch share), which costs a few tensor operations, not a
   rollout.
2. otherwise ``problem.torch_forward``: torch autograd of
   ``problem.torch_log_density_free(z).sum()``; rows are independent, so the gradient
   of the sum holds every chain's own gradient.

With ``bounded`` (a mask of coordinates), those coordinates of ``z`` are given in
the bounded space itself, with no Jacobian term: a sampler that reflects at their
walls (:mod:`inference.walls`) works in such mixed coordinates (``forward_vjp``
route only).

Rows whose forward (or gradient) is NaN or inf are reported in ``bad``: their log
density is ``-inf`` and their gradient zero, so a sampler can reject exactly those
proposals by index and count them; they are never averaged into anything.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from inference import transforms
from inference.backend import NUMPY, torch_ops
from inference.problem import InverseProblem

Array = npt.NDArray[np.floating[Any]]
BoolArray = npt.NDArray[np.bool_]

__all__ = ["gradient_route", "log_density_and_grad"]


def gradient_route(problem: InverseProblem) -> str:
    """Which gradient :func:`log_density_and_grad` uses: ``"vjp"`` or ``"torch"``.

    Raises
    ------
    ValueError
        When the problem has neither ``forward_vjp`` nor ``torch_forward``; the
        message names the gradient-free methods.
    """
    if problem.forward_vjp is not None:
        return "vjp"
    if problem.torch_forward is not None:
        return "torch"
    raise ValueError(
        "this method needs gradients of the forward: build the InverseProblem with "
        "forward_vjp=... (numpy adjoint) or torch_forward=... (torch autograd), or "
        "use a gradient-free method: random_walk, lm_ies or esmda"
    )


def log_density_and_grad(
    problem: InverseProblem,
    z: npt.ArrayLike,
    bounded: npt.NDArray[np.bool_] | None = None,
) -> tuple[Array, Array, BoolArray]:
    """Free-space log posterior and its gradient for a batch, in one forward call.

    Parameters
    ----------
    problem : InverseProblem
        Needs ``forward_vjp`` (used when given) or ``torch_forward``.
    z : array_like, shape (n_chains, n_params) or (n_params,)
        Points in free space.
    bounded : bool array (n_params,), optional
        Coordinates of ``z`` given in the bounded space instead (identity map, no
        Jacobian term), for a sampler that reflects at their walls
        (:mod:`inference.walls`); they must lie in the closed box. Needs
        ``forward_vjp``.

    Returns
    -------
    lp : array, shape (n_chains,)
        ``log p(z | d)`` up to a constant, Jacobian included
        (equals ``problem.log_density_free(z)``); ``-inf`` on bad rows.
    grad : array, shape (n_chains, n_params)
        ``d lp / d z``; zero on bad rows.
    bad : bool array, shape (n_chains,)
        Rows whose forward, log density or gradient is NaN or inf.
    """
    route = gradient_route(problem)
    zz = np.atleast_2d(np.asarray(z, dtype=float))
    if zz.ndim != 2 or zz.shape[1] != problem.n_params:
        raise ValueError(
            f"z must have shape (n_chains, {problem.n_params}); got {np.shape(z)}"
        )
    mask = None
    if bounded is not None and np.any(bounded):
        mask = np.asarray(bounded, dtype=bool)
        if mask.shape != (problem.n_params,):
            raise ValueError(
                f"bounded must have shape ({problem.n_params},); got {mask.shape}"
            )
        if route != "vjp":
            raise ValueError(
                "bounded coordinates (reflection at the walls) need the problem's "
                "forward_vjp; this problem has only torch_forward"
            )
    if route == "vjp":
        lp, grad = _vjp_route(problem, zz, mask)
    else:
        lp, grad = _torch_route(problem, zz)
    bad = ~(np.isfinite(lp) & np.all(np.isfinite(grad), axis=1))
    lp = np.where(bad, -np.inf, lp)
    grad[bad] = 0.0
    return lp, grad, bad


def _vjp_route(
    problem: InverseProblem, z: Array, bounded: npt.NDArray[np.bool_] | None = None
) -> tuple[Array, Array]:
    """numpy forward + adjoint, prior, penalty and Jacobian gradients by hand."""
    assert problem.forward_vjp is not None
    x = problem.to_bounded(z)
    if bounded is not None:
        x[:, bounded] = z[:, bounded]
    y, vjp = problem.forward_vjp(x)
    y = np.asarray(y, dtype=float)
    if y.shape != (x.shape[0], problem.n_obs):
        raise ValueError(
            f"forward_vjp returned predictions of shape {y.shape}; expected "
            f"({x.shape[0]}, {problem.n_obs})"
        )
    ok = np.all(np.isfinite(y), axis=1)
    with np.errstate(invalid="ignore", over="ignore"):
        rw = problem.whiten(np.where(ok[:, None], y, problem._d) - problem._d)
        lp = -0.5 * np.sum(rw**2, axis=1)
        # dlogL/dy = -C_D^{-1} (y - d) = -L^{-T} r_w
        if problem._noise_diag:
            cot = -rw / problem._noise_sd
        else:
            from scipy.linalg import solve_triangular

            cot = -solve_triangular(problem._noise_chol, rw.T, lower=True, trans="T").T
        gx = np.asarray(vjp(cot), dtype=float)
    if gx.shape != x.shape:
        raise ValueError(
            f"forward_vjp's vjp returned shape {gx.shape}; expected {x.shape}"
        )
    lp_prior, g_prior = _gaussian_prior(problem, x)
    lp = lp + lp_prior
    gx = gx + g_prior
    if problem.log_penalty is not None:
        pen, g_pen = _penalty_and_grad(problem, x)
        lp = lp + pen
        gx = gx + g_pen
    lp = np.where(ok, lp, -np.inf)
    if not problem.has_bounds:
        return lp, gx
    if bounded is None:
        dxdz, dlogj = transforms.derivatives(
            z, problem._lo, problem._hi, problem._kind, problem.transform
        )
        return lp + problem.log_det_jacobian(z), gx * dxdz + dlogj
    # Bounded coordinates map by the identity: no Jacobian term, dx/dz = 1.
    free = ~bounded
    zf, lo, hi = z[:, free], problem._lo[free], problem._hi[free]
    kind = problem._kind[free]
    dxdz, dlogj = transforms.derivatives(zf, lo, hi, kind, problem.transform)
    terms = transforms.log_jacobian_terms(
        zf, transforms.box_constants(lo, hi, kind), NUMPY, problem.transform
    )
    gx[:, free] = gx[:, free] * dxdz + dlogj
    return lp + terms.sum(-1), gx


def _gaussian_prior(problem: InverseProblem, x: Array) -> tuple[Array, Array]:
    """Log Gaussian prior (bounded space, constant dropped) and its gradient.

    Inside the box the truncation adds only a constant; without a Gaussian the prior
    is uniform on the box (zero here). ``x`` from ``to_bounded`` never leaves the box.
    """
    if problem._mean is None:
        return np.zeros(x.shape[0]), np.zeros_like(x)
    w = problem._whiten_prior(x - problem._mean, problem._consts, NUMPY)
    # d/dx of -0.5 |w|^2 = -C^{-1} (x - m) = -L_p^{-T} w
    if problem._prior_chol is None:
        grad = -w / problem._prior_sd
    else:
        from scipy.linalg import solve_triangular

        grad = -solve_triangular(problem._prior_chol, w.T, lower=True, trans="T").T
    return -0.5 * np.sum(w**2, axis=1), grad


def _penalty_and_grad(problem: InverseProblem, x: Array) -> tuple[Array, Array]:
    """``log_penalty`` and its gradient by torch autograd (the penalty alone)."""
    import torch

    assert problem.log_penalty is not None
    xt = torch.as_tensor(x, dtype=torch.float64).requires_grad_(True)
    # Grad mode on: nuts calls this inside an autograd Function's forward.
    with torch.enable_grad():
        pen = problem._log_penalty(xt, x.shape[0], torch_ops(xt))
        (g,) = torch.autograd.grad(pen.sum(), xt, allow_unused=True)
    grad = np.zeros_like(x) if g is None else g.detach().numpy()
    return pen.detach().numpy(), grad


def _torch_route(problem: InverseProblem, z: Array) -> tuple[Array, Array]:
    """One batched torch autograd call on ``torch_log_density_free``."""
    import torch

    zt = torch.as_tensor(z, dtype=torch.float64).clone().requires_grad_(True)
    lp_t = problem.torch_log_density_free(zt)
    finite = torch.isfinite(lp_t)
    # Rows are independent, so one backward of the sum gives each row's gradient;
    # non-finite rows are masked out of the sum so they cannot poison it.
    total = torch.where(finite, lp_t, torch.zeros_like(lp_t)).sum()
    if total.requires_grad:
        (g,) = torch.autograd.grad(total, zt, allow_unused=True)
    else:  # a forward that does not depend on z
        g = None
    lp = lp_t.detach().numpy().astype(float)
    lp = np.where(np.isnan(lp), -np.inf, lp)
    grad = np.zeros_like(z) if g is None else g.detach().numpy().astype(float)
    return lp, grad
