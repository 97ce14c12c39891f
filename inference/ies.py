"""LM-IES: the Levenberg-Marquardt iterative ensemble smoother of Chen & Oliver (2013).

Chen, Y. & Oliver, D. S. (2013), "Levenberg-Marquardt forms of the iterative ensemble
smoother for efficient history matching and uncertainty quantification", Computational
Geosciences 17:689-703. Each member ``j`` minimises its randomised-maximum-likelihood
objective

    O_j(z) = (z - z_j^pr)^T C_M^{-1} (z - z_j^pr)
             + (g(z) - d_j)^T C_D^{-1} (g(z) - d_j),

``z_j^pr`` a prior draw and ``d_j = d + e_j`` perturbed data, by Levenberg-Marquardt
steps in which the prior term of the Gauss-Newton Hessian is scaled by ``1 + lambda``
(their Eqn 10). In gain form (their Eqn 11):

    dz_j = -(z_j - z_j^pr - K G (z_j - z_j^pr)) / (1 + lambda) - K (g(z_j) - d_j),
    K = C_M G^T ((1 + lambda) C_D + G C_M G^T)^{-1}.

Ensemble approximations (how the work is split per iteration):

1. once: the prior ensemble ``Z_pr``, its anomalies ``A`` (so ``C_M ~ A^T A``) and the
   perturbed data ``d_j``; one batched forward call.
2. per iteration: the average sensitivity from the current ensemble by least squares,
   ``G ~ dD dZ^+`` (anomalies of the predictions and of the parameters), giving
   ``S = A G^T`` and ``G (z_j - z_j^pr)`` (with localisation the secant
   ``g(z_j) - g(z_j^pr)`` instead, since a localised ensemble leaves the span of its
   anomalies); the gain from a truncated SVD of ``S``
   (:func:`inference.linalg.gain`, in whitened data space) or, with localisation, from
   tapered covariances (:func:`inference.linalg.localized_gain`); one batched forward
   call for the trial ensemble.
3. adaptive lambda (Chen & Oliver 2013, section 3): start at
   ``10^floor(log10(O / (2 n_obs)))``; a trial that lowers the mean objective is
   accepted and lambda divided by ``lambda_factor``; otherwise it is rejected and lambda
   multiplied by it.

The objective's prior term is measured in the prior ensemble's subspace,
``|A^{+T} (z - z^pr)|^2``, which is what the unlocalised update minimises; with
localisation the update leaves that subspace and the term uses the free-space Gaussian
prior (the problem's own when Gaussian without bounds, else a diagonal Gaussian with the
prior ensemble's variances). In the
linear-Gaussian case the minimisers are exact posterior draws up to ensemble sampling
error. With bounds the ensemble lives in the free space of :class:`InverseProblem`: the
prior ensemble is the bounded prior mapped through the bijection, so the Gaussian prior
the smoother sees there is that transformed ensemble's empirical Gaussian.

Stopping rules, checked after each accepted step: relative decrease of the mean
objective below ``objective_tol``; largest step below ``step_tol`` prior standard
deviations; mean normalised data mismatch below ``data_mismatch_tol`` (off by default:
at the RML solution the mismatch is problem dependent); and always ``max_iter`` trial
iterations (each costs one batched forward call, accepted or not) or lambda beyond
``lambda_max``.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np
import numpy.typing as npt

from inference._common import (
    SeedLike,
    as_rng,
    blas_limit,
    evaluate_and_drop,
    nonfinite_rows,
    warn_rejected,
)
from inference.ensemble import (
    check_penalty,
    data_mismatch,
    perturbations,
    prior_ensemble,
)
from inference.linalg import (
    Localization,
    anomalies,
    as_localization,
    gain,
    localized_gain,
)
from inference.posterior import Posterior
from inference.problem import InverseProblem

Array = npt.NDArray[np.floating[Any]]


def lm_ies(
    problem: InverseProblem,
    n_members: int = 100,
    max_iter: int = 30,
    seed: SeedLike = None,
    localization: Localization | npt.ArrayLike | None = None,
    *,
    init: npt.ArrayLike | None = None,
    truncation: float = 0.99,
    lambda_init: float | None = None,
    lambda_factor: float = 10.0,
    lambda_max: float = 1e12,
    objective_tol: float = 1e-3,
    step_tol: float = 1e-3,
    data_mismatch_tol: float | None = None,
    center: bool = True,
    blas_threads: int | None = 1,
    ignore_log_penalty: bool = False,
) -> Posterior:
    """Run LM-IES and return the final ensemble as a :class:`Posterior`.

    Parameters
    ----------
    problem : InverseProblem
    n_members : int
        Ensemble size.
    max_iter : int
        Maximum number of trial iterations (accepted or rejected).
    seed : int, Generator or None
    localization : Localization or array_like (n_params, n_obs), optional
        Covariance localisation of the gain (:class:`inference.linalg.Localization`).
    init : array_like (n_members, n_params), optional
        Starting ensemble in the bounded space (a warm start, e.g. the previous
        control step's posterior shifted by one step). The prior term of each
        member's objective still uses a fresh prior draw, so the target is
        unchanged; only the iterations start nearer to it.
    truncation : float in (0, 1]
        Energy fraction kept in the SVD of the whitened sensitivity (unlocalised gain).
    lambda_init : float, optional
        Initial Levenberg-Marquardt lambda; default per Chen & Oliver (2013).
    lambda_factor : float
        Factor lambda is divided by after an accepted step and multiplied by after a
        rejected one.
    lambda_max : float
        Stop when lambda exceeds this.
    objective_tol : float
        Stop when an accepted step lowers the mean objective by less than this fraction.
    step_tol : float
        Stop when the largest parameter change is below this many prior std.
    data_mismatch_tol : float, optional
        Stop when the mean normalised data mismatch
        ``|L^{-1}(g(x) - d)|^2 / n_obs`` falls below this.
    center : bool
        Centre perturbations (and a Gaussian unbounded prior ensemble), as in
        :func:`inference.esmda`.
    blas_threads : int or None
        BLAS threads for the ensemble algebra (None: leave as set).
    ignore_log_penalty : bool
        As in :func:`inference.esmda`.

    Returns
    -------
    Posterior
        ``kind="ensemble"``, draws (1, n_members_kept, n_params). ``iterations`` holds,
        per iteration (0 is the prior ensemble): ``objective`` (mean of ``O_j`` for the
        current ensemble), ``data_mismatch``, ``lam`` (lambda of the trial) and
        ``accepted``. ``info["stop_reason"]`` names the rule that stopped it and
        ``info["n_iterations"]`` the trial iterations used.
    """
    t0 = time.perf_counter()
    check_penalty(problem, ignore_log_penalty, "lm_ies")
    if int(n_members) != n_members or n_members < 2:
        raise ValueError(f"n_members must be an int >= 2; got {n_members}")
    if int(max_iter) != max_iter or max_iter < 1:
        raise ValueError(f"max_iter must be a positive int; got {max_iter}")
    if not lambda_factor > 1:
        raise ValueError(f"lambda_factor must be > 1; got {lambda_factor}")
    loc = as_localization(localization, problem.n_params, problem.n_obs)
    rng, seed_record = as_rng(seed)
    chol = problem.noise_chol
    noise_cov = problem.noise_covariance
    m = problem.n_obs

    z_pr = prior_ensemble(problem, int(n_members), rng, center)
    e = perturbations(problem, int(n_members), rng, center)
    ids = np.arange(int(n_members))
    z_start = None
    if init is not None:
        start = np.asarray(init, dtype=float)
        if start.shape != z_pr.shape:
            raise ValueError(
                f"init must have shape (n_members, n_params) = {z_pr.shape}; "
                f"got {start.shape}"
            )
        lo, hi = problem.bounds
        if np.any(start < lo) or np.any(start > hi):
            raise ValueError("init has members outside the bounds")
        # Strictly inside, so the free-space transform stays finite.
        span = np.where(np.isfinite(hi - lo), hi - lo, 1.0)
        start = np.clip(start, lo + 1e-9 * span, hi - 1e-9 * span)
        z_start = problem.to_free(start)
    need_prior_eval = z_start is None or loc is not None
    first = z_pr if z_start is None else z_start
    y, keep = evaluate_and_drop(problem, "lm_ies", problem.to_bounded(first), ids)
    n_evals = int(n_members)
    z_pr, e, ids, y = z_pr[keep], e[keep], ids[keep], y[keep]
    if z_start is not None:
        z_start = z_start[keep]
    y_pr = y
    if z_start is not None and need_prior_eval:
        y_pr = problem.evaluate(problem.to_bounded(z_pr))
        n_evals += z_pr.shape[0]
        if nonfinite_rows(y_pr).size:
            raise ValueError(
                "lm_ies: the forward fails on prior members "
                f"{ids[nonfinite_rows(y_pr)].tolist()} needed for localisation"
            )
    d_white = problem.whiten(problem.d)
    d_pert = d_white + e  # whitened perturbed data, fixed over the iterations
    a = anomalies(z_pr)
    prior_sd = np.sqrt(np.sum(a**2, axis=0))
    prior_sd = np.where(prior_sd > 0, prior_sd, 1.0)
    with blas_limit(blas_threads):
        a_pinv = np.linalg.pinv(a)

    whiten_prior = _prior_whitener(problem, a, a_pinv, loc is not None)

    def objective(z: Array, y_white: Array) -> Array:
        w = whiten_prior(z - z_pr)
        return np.sum(w**2, axis=1) + np.sum((y_white - d_pert) ** 2, axis=1)

    z = z_pr.copy() if z_start is None else z_start
    y_white = problem.whiten(y)
    y_pr_white = problem.whiten(y_pr)
    obj = objective(z, y_white)
    lam = (
        float(lambda_init)
        if lambda_init is not None
        else 10.0 ** np.floor(np.log10(max(obj.mean(), 1e-300) / (2 * m)))
    )
    rec: dict[str, list[float]] = {
        "objective": [float(obj.mean())],
        "data_mismatch": [data_mismatch(y_white, d_white)],
        "lam": [np.nan],
        "accepted": [True],
    }
    stop_reason = "max_iter"
    n_iter = 0
    rejected_members: set[int] = set()
    while n_iter < max_iter:
        n_iter += 1
        with blas_limit(blas_threads):
            dz_pinv = np.linalg.pinv(anomalies(z))  # (n_params, n_members)
            proj = dz_pinv @ anomalies(y_white)  # G^T ~ dZ^+ dD, whitened
            s = a @ proj  # S = A G^T
            g_dev = (z - z_pr) @ proj  # G (z_j - z_j^pr)
            resid = y_white - d_pert
            if loc is None:
                k = gain(a, s, 1.0 + lam, truncation)
            else:
                k = localized_gain(a, s @ chol.T, 1.0 + lam, noise_cov, loc)
                # A localised ensemble leaves the span of its anomalies, which the
                # projection above cannot see: use the secant g(z) - g(z_pr) instead
                # (exact for a linear forward).
                g_dev = (y_white - y_pr_white) @ chol.T
                resid = resid @ chol.T
            # Chen & Oliver (2013) Eqn 11 in ensemble form.
            step = -((z - z_pr) - g_dev @ k.T) / (1.0 + lam) - resid @ k.T
        z_try = z + step
        y_try = problem.evaluate(problem.to_bounded(z_try))
        n_evals += z_try.shape[0]
        bad = nonfinite_rows(y_try)
        if bad.size:
            warn_rejected(
                "lm_ies",
                ids[bad],
                "their trial steps are rejected (previous state kept)",
            )
            rejected_members.update(ids[bad].tolist())
            z_try[bad] = z[bad]
            y_try[bad] = 0.0  # replaced by the kept state's predictions below
        y_try_white = problem.whiten(y_try)
        if bad.size:
            y_try_white[bad] = y_white[bad]
        obj_try = objective(z_try, y_try_white)
        accepted = bool(obj_try.mean() < obj.mean())
        rec["lam"].append(lam)
        rec["accepted"].append(accepted)
        if accepted:
            rel_change = (obj.mean() - obj_try.mean()) / max(obj.mean(), 1e-300)
            max_step = float(np.max(np.abs(z_try - z) / prior_sd))
            z, y_white, obj = z_try, y_try_white, obj_try
            lam = lam / lambda_factor
        else:
            lam = lam * lambda_factor
        rec["objective"].append(float(obj.mean()))
        rec["data_mismatch"].append(data_mismatch(y_white, d_white))
        if accepted:
            if rel_change < objective_tol:
                stop_reason = "objective"
                break
            if max_step < step_tol:
                stop_reason = "step"
                break
            if (
                data_mismatch_tol is not None
                and rec["data_mismatch"][-1] <= data_mismatch_tol
            ):
                stop_reason = "data_mismatch"
                break
        elif lam > lambda_max:
            stop_reason = "lambda"
            break

    return Posterior(
        draws=problem.to_bounded(z)[None],
        method="lm_ies",
        kind="ensemble",
        seed=seed_record,
        n_forward_evals=n_evals,
        wall_time_s=time.perf_counter() - t0,
        iterations={k: np.asarray(v, dtype=float) for k, v in rec.items()},
        observations=problem.d,
        info={
            "n_members": int(n_members),
            "n_members_kept": int(ids.size),
            "rejected_members": sorted(set(range(int(n_members))) - set(ids.tolist())),
            "members_with_rejected_steps": sorted(rejected_members),
            "n_iterations": n_iter,
            "stop_reason": stop_reason,
            "final_lambda": lam,
            "localized": loc is not None,
        },
        problem=problem,
    )


def _prior_whitener(
    problem: InverseProblem, a: Array, a_pinv: Array, localized: bool
) -> Callable[[Array], Array]:
    """Map ``z - z_pr`` rows to coordinates whose squared norm is the prior term.

    Without localisation the update stays in the prior ensemble's subspace and the
    term is ``|(z - z_pr) A^+|^2``. A localised update leaves that subspace, so the
    prior term uses the free-space Gaussian prior instead: the problem's own when it
    is Gaussian without bounds, else a diagonal Gaussian with the prior ensemble's
    variances.
    """
    if not localized:
        return lambda dev: dev @ a_pinv
    if problem.has_gaussian_prior and not problem.has_bounds:
        cov = np.asarray(
            problem.prior_cov
            if problem.prior_cov is not None
            else np.diag(np.broadcast_to(problem.prior_std, (problem.n_params,)) ** 2),
            dtype=float,
        )
        chol = np.linalg.cholesky(cov)
        from scipy.linalg import solve_triangular

        return lambda dev: solve_triangular(chol, dev.T, lower=True).T
    sd = np.sqrt(np.sum(a**2, axis=0))
    sd = np.where(sd > 0, sd, 1.0)
    return lambda dev: dev / sd
