"""The mode and the Gauss-Newton Hessian of the free-space posterior, for Laplace.

Used by :mod:`inference.laplace` (its docstring gives the formulas and the choices):
the mode search (L-BFGS-B, handing over to batched Levenberg-Marquardt steps once
it gains little), the Gauss-Newton Hessian ``H`` in free space, the forward's
Jacobian by one batched call (numpy vjp, torch forward or reverse mode) and the
Cholesky factor of ``H`` with diagonal jitter when it is not positive definite.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy import optimize
from scipy.linalg import solve_triangular

from inference import transforms
from inference.errors import InferenceWarning, NonFiniteForwardError
from inference.potential import log_density_and_grad
from inference.problem import InverseProblem

Array = npt.NDArray[np.floating[Any]]

__all__ = [
    "chol_solve",
    "cholesky",
    "find_mode",
    "gauss_newton_hessian",
    "jacobian",
    "log_density_batched",
]

# Damping ladder of the batched Levenberg-Marquardt step, relative to mean(diag H).
_DAMPING = (0.0, 1e-3, 1e-2, 1e-1, 1.0, 10.0)
# L-BFGS hands over to Gauss-Newton once an iteration gains less than this (nats):
# on the 24 h control problem every iteration after about the 30th of 111 gained
# less than 1e-4, and from the hand-over two Gauss-Newton steps reach the mode.
_HANDOVER_GAIN = 1e-5


def find_mode(
    problem: InverseProblem,
    z0: Array,
    counter: dict[str, int],
    jac_route: str,
    optimizer: str,
    max_iter: int,
    tol: float,
    max_jitter: float,
) -> dict[str, Any]:
    """Mode of the free-space density and the Cholesky factor of H there."""

    def value_and_grad(z: Array) -> tuple[float, Array]:
        counter["n"] += 1
        with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
            lp, g, bad = log_density_and_grad(problem, z[None])
        return (-np.inf, np.zeros_like(z)) if bad[0] else (float(lp[0]), g[0])

    lp, g = value_and_grad(z0)
    if not np.isfinite(lp):
        raise NonFiniteForwardError(
            "laplace: the log density is not finite at init; pass init= inside the "
            "region where the forward is finite"
        )
    z = z0
    if optimizer == "lbfgs":

        def f(zz: Array) -> tuple[float, Array]:
            val, grad = value_and_grad(zz)
            return (
                (np.inf, np.zeros_like(zz)) if not np.isfinite(val) else (-val, -grad)
            )

        state = {"f": -lp}

        def hand_over(intermediate_result: optimize.OptimizeResult) -> None:
            # Gauss-Newton converges fast from here: stop once an iteration
            # gains less than _HANDOVER_GAIN nats.
            gain = state["f"] - float(intermediate_result.fun)
            state["f"] = float(intermediate_result.fun)
            if gain < _HANDOVER_GAIN:
                raise StopIteration

        res = optimize.minimize(
            f,
            z0,
            jac=True,
            method="L-BFGS-B",
            callback=hand_over,
            options={"maxiter": int(max_iter), "gtol": 1e-8, "ftol": 1e-15},
        )
        if np.isfinite(res.fun) and -res.fun >= lp:
            # L-BFGS-B's result carries the gradient at its final point.
            z = np.asarray(res.x, dtype=float)
            lp, g = -float(res.fun), -np.asarray(res.jac, dtype=float)

    converged, decrement, it = False, np.inf, 0
    jac_x, stale = None, True
    for it in range(1, max_iter + 1):  # noqa: B007 (it is reported)
        jac_x, stale = jacobian(problem, z, jac_route, counter), False
        hess = gauss_newton_hessian(problem, z, jac_x, g)
        # Away from the mode the transform term can make H indefinite: the step
        # only needs some positive definite model, so allow any jitter here.
        chol, _ = cholesky(hess, 1e6, warn=False)
        step = chol_solve(chol, g)
        decrement = float(g @ step)
        if decrement <= tol:
            converged = True
            # A last Newton step, at most sqrt(tol) sds long, costs one forward row
            # and one gradient; J is not refreshed for it. Its gain (at most tol / 2)
            # can be below the round-off of lp, so only a loss beyond tol refuses it.
            cand = z + step
            if log_density_batched(problem, cand[None], 1, counter)[0] >= lp - tol:
                z = cand
                lp, g = value_and_grad(z)
                decrement = float(g @ chol_solve(chol, g))
            break
        cand = z + _damped_steps(hess, g, step)
        lp_c = log_density_batched(problem, cand, cand.shape[0], counter)
        best = int(np.argmax(lp_c))
        if not lp_c[best] > lp:
            break  # no step up: round-off level, or stuck (reported by converged)
        z, stale = cand[best], True
        lp, g = value_and_grad(z)
    if stale:
        jac_x = jacobian(problem, z, jac_route, counter)
    assert jac_x is not None
    hess = gauss_newton_hessian(problem, z, jac_x, g)
    chol, jitter = cholesky(hess, max_jitter, warn=True)
    if not converged:
        decrement = float(g @ chol_solve(chol, g))
        converged = decrement <= tol
    return {
        "z": z,
        "chol": chol,
        "jitter": jitter,
        "n_iterations": it,
        "converged": bool(converged),
        "decrement": decrement,
    }


def _damped_steps(hess: Array, g: Array, newton: Array) -> Array:
    """Levenberg-Marquardt steps ``(H + mu I)^{-1} g`` for the damping ladder."""
    scale = max(float(np.mean(np.abs(np.diag(hess)))), 1e-300)
    steps = [newton]
    eye = np.eye(hess.shape[0])
    for mu in _DAMPING[1:]:
        try:
            c = np.linalg.cholesky(hess + mu * scale * eye)
        except np.linalg.LinAlgError:
            continue
        steps.append(chol_solve(c, g))
    return np.asarray(steps)


def chol_solve(chol: Array, b: Array) -> Array:
    return solve_triangular(
        chol, solve_triangular(chol, b, lower=True), lower=True, trans="T"
    )


def cholesky(hess: Array, max_jitter: float, *, warn: bool) -> tuple[Array, float]:
    """Cholesky factor of ``hess``, adding diagonal jitter up to ``max_jitter``."""
    try:
        return np.linalg.cholesky(hess), 0.0
    except np.linalg.LinAlgError:
        pass
    scale = max(float(np.mean(np.abs(np.diag(hess)))), 1e-300)
    eye = np.eye(hess.shape[0])
    tau = 1e-12
    while tau <= max_jitter * (1 + 1e-9):
        try:
            chol = np.linalg.cholesky(hess + tau * scale * eye)
        except np.linalg.LinAlgError:
            tau *= 10
            continue
        if warn:
            warnings.warn(
                f"laplace: the Gauss-Newton Hessian is not positive definite at the "
                f"mode; added {tau:.0e} * mean(diag H) to its diagonal",
                InferenceWarning,
                stacklevel=4,
            )
        return chol, tau
    eig = float(np.linalg.eigvalsh(0.5 * (hess + hess.T))[0])
    raise ValueError(
        "laplace: the Gauss-Newton Hessian is not positive definite (smallest "
        f"eigenvalue {eig:.3g}, mean diagonal {scale:.3g}) even with a relative "
        f"jitter of max_jitter={max_jitter:g}: the point found is not a maximum, or "
        "the posterior is flat in some direction; raise max_jitter, pass another "
        "init=, or use a sampler"
    )


# -------------------------------------------------------------- the Hessian
def gauss_newton_hessian(
    problem: InverseProblem, z: npt.ArrayLike, jac_x: npt.ArrayLike, grad: npt.ArrayLike
) -> Array:
    """Gauss-Newton Hessian of ``-log p(z | d)`` in free space (module docstring).

    Parameters
    ----------
    problem : InverseProblem
    z : array, shape (n_params,)
        Free-space point.
    jac_x : array, shape (n_obs, n_params)
        Jacobian of the forward at ``x = to_bounded(z)``, in the bounded space.
    grad : array, shape (n_params,)
        Gradient of the free-space log density at ``z`` (for the transform's
        curvature; zero at the mode).

    Returns
    -------
    array, shape (n_params, n_params)
        Symmetric; positive semi-definite at the mode.
    """
    z = np.asarray(z, dtype=float)
    jac_x = np.asarray(jac_x, dtype=float)
    grad = np.asarray(grad, dtype=float)
    t1, dlogj, ratio, d2logj = _transform_terms(problem, z)
    jw = problem.whiten(jac_x.T).T * t1  # L^{-1} J_x D
    hess = jw.T @ jw
    if problem._mean is not None:
        if problem._prior_chol is None:
            prec = np.diag(1.0 / problem._prior_sd**2)
        else:
            inv_l = solve_triangular(
                problem._prior_chol, np.eye(problem.n_params), lower=True
            )
            prec = inv_l.T @ inv_l
        hess += t1[:, None] * prec * t1[None, :]
    if problem.log_penalty is not None:
        hess -= t1[:, None] * _penalty_hessian(problem, problem.to_bounded(z)) * t1
    hess += np.diag(ratio * (dlogj - grad) - d2logj)
    return 0.5 * (hess + hess.T)


def _transform_terms(
    problem: InverseProblem, z: Array
) -> tuple[Array, Array, Array, Array]:
    """``T'``, ``d log J/dz``, ``T''/T'`` and ``d² log J/dz²`` per coordinate."""
    return transforms.curvature(
        z, problem._lo, problem._hi, problem._kind, problem.transform
    )


def _penalty_hessian(problem: InverseProblem, x: Array) -> Array:
    """Hessian of ``log_penalty`` at ``x`` by torch autograd (the penalty alone)."""
    import torch

    assert problem.log_penalty is not None
    penalty = problem.log_penalty

    def pen(xx: Any) -> Any:
        out = penalty(xx[None])
        if not isinstance(out, torch.Tensor):
            raise TypeError(
                "log_penalty must return a torch tensor when called with one (its "
                "Hessian comes from torch autograd)"
            )
        return out.sum()

    xt = torch.as_tensor(x, dtype=torch.float64)
    return np.asarray(torch.autograd.functional.hessian(pen, xt).numpy(), dtype=float)


def jacobian(
    problem: InverseProblem, z: Array, route: str, counter: dict[str, int]
) -> Array:
    """``dF/dx`` at ``x = to_bounded(z)``, shape (n_obs, n_params), one batched call."""
    x = problem.to_bounded(z)
    p, m = problem.n_params, problem.n_obs
    if route == "vjp":
        assert problem.forward_vjp is not None
        y, vjp = problem.forward_vjp(np.tile(x, (m, 1)))
        jac = np.asarray(vjp(np.eye(m)), dtype=float)
        counter["n"] += m
        y = np.asarray(y, dtype=float)
    else:
        import torch

        assert problem.torch_forward is not None
        fwd: Callable[[Any], Any] = problem.torch_forward
        xt = torch.as_tensor(x, dtype=torch.float64)
        if route == "jacfwd":
            # Forward mode: row i of the batch carries the tangent e_i.
            batch = xt.expand(p, p).clone()
            tangents = torch.eye(p, dtype=torch.float64)
            out = torch.func.jvp(fwd, (batch,), (tangents,))
            yt, jt = out[0], out[1]
            jac = jt.detach().numpy().T
            counter["n"] += p
        else:
            batch = xt.expand(m, p).clone().requires_grad_(True)
            yt = fwd(batch)
            (jt,) = torch.autograd.grad(yt, batch, torch.eye(m, dtype=torch.float64))
            jac = jt.detach().numpy()
            counter["n"] += m
        y = yt.detach().numpy()
    if jac.shape != (m, p):
        raise ValueError(f"the Jacobian has shape {jac.shape}; expected ({m}, {p})")
    if not (np.all(np.isfinite(y)) and np.all(np.isfinite(jac))):
        raise NonFiniteForwardError(
            "laplace: the forward or its Jacobian is not finite at the current point "
            "of the mode search"
        )
    return np.asarray(jac, dtype=float)


def log_density_batched(
    problem: InverseProblem, z: Array, batch_size: int, counter: dict[str, int]
) -> Array:
    """Free-space log densities, one forward call per ``batch_size`` rows."""
    out = np.empty(z.shape[0])
    for a in range(0, z.shape[0], batch_size):
        with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
            out[a : a + batch_size] = problem.log_density_free(z[a : a + batch_size])
        counter["n"] += min(batch_size, z.shape[0] - a)
    return np.where(np.isfinite(out), out, -np.inf)
