"""MAP estimation: Nelder-Mead (the paper's deterministic baseline) and L-BFGS-B.

Both maximise the posterior density in the bounded space,
``log p(x | d) = log-likelihood + log prior + log_penalty`` (no Jacobian: the MAP is a
property of the bounded-space density), over free-space coordinates ``z`` with
``x = to_bounded(z)``, so the bounds hold by construction. Each returns a
:class:`Posterior` with one draw, the MAP, and ``map`` set.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy import optimize

from inference._common import SeedLike, as_rng
from inference.errors import NonFiniteForwardError
from inference.posterior import Posterior
from inference.problem import InverseProblem

Array = npt.NDArray[np.floating[Any]]


def _start(
    problem: InverseProblem, init: npt.ArrayLike | str | None, rng: np.random.Generator
) -> Array:
    if init is None:
        return problem.initial_free()
    if isinstance(init, str):
        if init != "prior":
            raise ValueError(f"init must be None, 'prior' or an array; got {init!r}")
        return problem.to_free(problem.sample_prior(1, rng))[0]
    x0 = np.asarray(init, dtype=float)
    if x0.shape != (problem.n_params,):
        raise ValueError(f"init must have shape ({problem.n_params},); got {x0.shape}")
    lo, hi = problem.bounds
    if np.any(x0 <= lo) or np.any(x0 >= hi):
        raise ValueError("init must lie strictly inside the bounds")
    return problem.to_free(x0)


def nelder_mead(
    problem: InverseProblem,
    seed: SeedLike = None,
    max_evals: int = 20000,
    *,
    init: npt.ArrayLike | str | None = None,
    xatol: float = 1e-6,
    fatol: float = 1e-8,
) -> Posterior:
    """MAP by scipy's Nelder-Mead (adaptive parameters) in free space.

    Parameters
    ----------
    problem : InverseProblem
    seed : int, Generator or None
        Used only for ``init="prior"``; recorded.
    max_evals : int
        Forward evaluations allowed (scipy's ``maxfev``).
    init : None, "prior" or array (n_params,)
        Start: the prior mean (box centre for a uniform prior), a prior draw, or a point
        in the bounded space.
    xatol, fatol : float
        scipy's convergence tolerances.

    Notes
    -----
    Gradient-free and one point per call; the simplex method scales badly with the
    dimension (on the 192-parameter test problem it stops far from the MAP after 20,000
    evaluations). A forward returning NaN/inf counts as an infinitely bad point.
    """
    t0 = time.perf_counter()
    rng, seed_record = as_rng(seed)
    z0 = _start(problem, init, rng)
    counter = {"n": 0}

    def f(z: Array) -> float:
        counter["n"] += 1
        val = float(problem.log_posterior(problem.to_bounded(z[None]))[0])
        return -val if np.isfinite(val) else np.inf

    if not np.isfinite(f(z0)):
        raise NonFiniteForwardError(
            "nelder_mead: the log posterior is not finite at init"
        )
    res = optimize.minimize(
        f,
        z0,
        method="Nelder-Mead",
        options={
            "maxfev": int(max_evals),
            "maxiter": 10 * int(max_evals),
            "xatol": xatol,
            "fatol": fatol,
            "adaptive": True,
        },
    )
    return _map_posterior(problem, "nelder_mead", res, counter["n"], seed_record, t0)


def lbfgs(
    problem: InverseProblem,
    seed: SeedLike = None,
    *,
    init: npt.ArrayLike | str | None = None,
    max_iter: int = 1000,
    gtol: float = 1e-8,
) -> Posterior:
    """MAP by scipy's L-BFGS-B with gradients of the torch forward (autograd).

    Parameters
    ----------
    problem : InverseProblem
        Must have ``torch_forward``.
    seed : int, Generator or None
        Used only for ``init="prior"``; recorded.
    init : None, "prior" or array (n_params,)
        As in :func:`nelder_mead`.
    max_iter : int
    gtol : float
        Projected-gradient tolerance.
    """
    if problem.torch_forward is None:
        raise ValueError(
            "lbfgs needs gradients: build the InverseProblem with torch_forward=..., "
            "or "
            "use nelder_mead"
        )
    import torch

    t0 = time.perf_counter()
    rng, seed_record = as_rng(seed)
    z0 = _start(problem, init, rng)
    counter = {"n": 0}

    def f(z: Array) -> tuple[float, Array]:
        counter["n"] += 1
        zt = torch.as_tensor(z, dtype=torch.float64).requires_grad_(True)
        # MAP in the bounded space: no Jacobian.
        val = -problem.torch_log_density_free(zt, jacobian=False)
        if not torch.isfinite(val):
            return np.inf, np.zeros_like(z)
        (grad,) = torch.autograd.grad(val, zt)
        return float(val.detach()), grad.numpy().astype(float)

    if not np.isfinite(f(z0)[0]):
        raise NonFiniteForwardError("lbfgs: the log posterior is not finite at init")
    res = optimize.minimize(
        f,
        z0,
        jac=True,
        method="L-BFGS-B",
        options={"maxiter": int(max_iter), "gtol": gtol, "ftol": 1e-15},
    )
    return _map_posterior(problem, "lbfgs", res, counter["n"], seed_record, t0)


def _map_posterior(
    problem: InverseProblem,
    method: str,
    res: Any,
    n_evals: int,
    seed_record: int | None,
    t0: float,
) -> Posterior:
    x = problem.to_bounded(np.asarray(res.x, dtype=float))
    return Posterior(
        draws=x[None, None],
        method=method,
        kind="optimum",
        seed=seed_record,
        n_forward_evals=int(n_evals),
        wall_time_s=time.perf_counter() - t0,
        map=x,
        sample_stats={"lp": np.array([[-float(res.fun)]])},
        observations=problem.d,
        info={
            "success": bool(res.success),
            "message": str(res.message),
            "n_iterations": int(getattr(res, "nit", -1)),
        },
        problem=problem,
    )
