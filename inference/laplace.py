"""Gauss-Newton Laplace posterior, checked by PSIS and optionally corrected.

The posterior density of :class:`~inference.problem.InverseProblem` in free space
``z`` (log-Jacobian of the free-to-bounded map ``x = T(z)`` included, so bounded
controls are unconstrained there) is approximated by the Gaussian
``q(z) = N(z*, H^{-1})`` at its mode ``z*`` (Laplace; e.g. Bishop 2006, section 4.4),
with the Gauss-Newton Hessian of ``-log p(z | d)``

    H = J_z^T C_D^{-1} J_z                         likelihood, Gauss-Newton
        + D P D - D (d² penalty / dx²) D           prior precision, penalty
        + diag((T''/T') (dlogJ/dz - dlp/dz) - d²logJ/dz²)   transform, log-Jacobian

where ``J_z = J_x D`` is the Jacobian of the forward in free space, ``J_x`` the
forward's Jacobian at ``x* = T(z*)``, ``D = diag(T'(z*))`` and ``P`` the Gaussian
prior's precision (zero for a uniform prior). Only the forward's own curvature
``sum_i r_i d²f_i`` is dropped: the terms of the transform, the prior, the penalty and
the log-Jacobian are exact, so on a linear forward the Hessian is the exact one (and
the approximation exact without bounds). The transform term is non-negative at the
mode for every transform of :mod:`inference.problem` (``1 - 2s + 2s²`` for the scaled
logit, 1 for the exponentials).

How the work is split:

1. the mode, by scipy's L-BFGS-B on the free-space density (one gradient per
   iteration, :func:`inference.potential.log_density_and_grad`: ``forward_vjp`` when
   given, else torch autograd), polished by damped Gauss-Newton (Levenberg-Marquardt)
   steps: per iteration one Jacobian (one batched call, below), then the steps
   ``(H + mu I)^{-1} grad`` for a ladder of damping values ``mu``, evaluated together
   in one batched forward call, keeping the best; it stops when the Newton decrement
   ``grad^T H^{-1} grad`` is at most ``tol`` (after one last Newton step).
   ``optimizer="gauss_newton"`` skips L-BFGS. On the 24 h control problem
   (``benchmarks/bench_laplace.py``) L-BFGS then one polishing step took 1.8 s, the
   Gauss-Newton iterations alone 13 Jacobians and 5.8 s, to the same mode.
2. ``J_x`` at a point, by one batched call: the vjp of ``forward_vjp`` with the
   identity rows as cotangents (width ``n_obs``), or torch forward mode
   (``torch.func.jvp`` with identity tangents over the batch of ``n_params`` copies
   of ``x*``, width ``n_params``), or torch reverse mode (width ``n_obs``).
3. ``n_draws`` proposals (below), their log densities in batches of ``batch_size``
   rows (one forward call per batch), and the log importance ratios
   ``log p(z | d) - log q(z)``, Pareto-smoothed by arviz
   (``az.psislw``; Vehtari, Simpson, Gelman, Yao & Gabry 2024, JMLR 25(72)). The
   shape estimate ``k̂`` says whether ``q`` can be trusted: ``k̂ <= 0.5`` good,
   up to ``min(0.7, 1 - 1/log10(S))`` (S proposals; the paper's sample-size-aware
   threshold, 0.667 for 1000) marginal, above it not trusted (an
   :class:`~inference.errors.InferenceWarning` names ``k̂`` and suggests a sampler).
4. the correction, from the same proposals (no more forward calls):
   ``"imh"`` independence Metropolis-Hastings (Tierney 1994) with ``q`` as proposal,
   ``n_chains`` chains each taking its own consecutive block of proposals and
   starting from a PSIS-weighted draw of the pool; acceptance
   ``min(1, w(z') / w(z))`` with the raw ratios ``w``. ``"importance"``: multinomial
   resampling with the PSIS-smoothed weights. ``None``: the proposals themselves.

Choices, and where this departs from the textbook
-------------------------------------------------
* Proposal of the corrections: the defensive mixture (Hesterberg 1995)
  ``(1 - b) N(z*, H^{-1}) + b t_df(z*, H^{-1})`` with ``b = defensive = 0.1`` and
  ``df = 3``. Its ratios are at most ``1 / (1 - b)`` times the Gaussian's, and bounded
  in tails that are heavier than the Gaussian's but lighter than the t's (a bounded
  parameter whose posterior has mass at a bound has exponential tails in free
  space). A pure t (``defensive=1``) does as much for the tails but costs efficiency
  in many dimensions, where its radius spreads far more than a Gaussian's: on an
  exact Gaussian, measured ESS of the weights per draw 0.16 (t_3) against 0.93 (the
  mixture) in 192 dimensions, 0.43 against 0.96 in 24. ``correction=None`` returns
  the Laplace Gaussian's own draws, so its ``k̂`` is that of the Gaussian alone.
* The mode is the free-space mode (Jacobian included), mapped back as ``map``; it is
  not the bounded-space MAP that :func:`inference.lbfgs` returns.
* ``H`` not positive definite: a multiple ``tau * mean(diag H) * I`` is added with
  ``tau`` from 1e-12 up to ``max_jitter`` (default 1e-6) and an
  :class:`~inference.errors.InferenceWarning` says so; beyond that a ``ValueError``.
* Non-finite forward rows: a proposal whose forward is NaN/inf has density zero: it is
  rejected by index (weight zero, never accepted, dropped from raw draws) and counted
  in ``info["n_nonfinite"]``.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy import optimize
from scipy.linalg import solve_triangular

from inference._common import SeedLike, as_rng, warn_rejected
from inference.errors import InferenceWarning, NonFiniteForwardError
from inference.optimize import _start
from inference.posterior import Posterior
from inference.potential import gradient_route, log_density_and_grad
from inference.problem import _LOWER, _TWO_SIDED, _UPPER, InverseProblem, _sigmoid

Array = npt.NDArray[np.floating[Any]]

CORRECTIONS = ("imh", "importance", None)
JACOBIANS = ("auto", "vjp", "jacfwd", "jacrev")
OPTIMIZERS = ("lbfgs", "gauss_newton")
# Damping ladder of the batched Levenberg-Marquardt step, relative to mean(diag H).
_DAMPING = (0.0, 1e-3, 1e-2, 1e-1, 1.0, 10.0)
# L-BFGS hands over to Gauss-Newton once an iteration gains less than this (nats):
# on the 24 h control problem the last 80 of 111 iterations gained < 1e-3 in all.
_HANDOVER_GAIN = 1e-5


def laplace(
    problem: InverseProblem,
    n_draws: int = 1000,
    seed: SeedLike = None,
    *,
    init: npt.ArrayLike | str | None = None,
    correction: str | None = "imh",
    n_chains: int = 4,
    defensive: float = 0.1,
    df: float = 3.0,
    proposal_scale: float = 1.0,
    jacobian: str = "auto",
    optimizer: str = "lbfgs",
    max_iter: int = 200,
    tol: float = 1e-8,
    max_jitter: float = 1e-6,
    batch_size: int = 1000,
) -> Posterior:
    """Laplace approximation with a Gauss-Newton Hessian, a PSIS check and a correction.

    Parameters
    ----------
    problem : InverseProblem
        Needs gradients: ``forward_vjp`` (numpy adjoint, used when given) or
        ``torch_forward``.
    n_draws : int
        Proposals drawn, and draws returned (for ``"imh"`` split
        into ``n_chains`` chains of ``n_draws // n_chains``; it must divide).
    seed : int, Generator or None
    init : None, "prior" or array (n_params,)
        Start of the mode search: the prior mean (box centre), a prior draw, or a
        point in the bounded space (e.g. a previous plan).
    correction : {"imh", "importance", None}
        ``"imh"``: independence Metropolis-Hastings with the Laplace proposal
        (``kind="mcmc"``, so ``diagnostics()`` gives R-hat and ESS). ``"importance"``:
        PSIS-weighted resampling (``kind="ensemble"``). None: the Gaussian draws
        themselves (``kind="ensemble"``).
    n_chains : int
        IMH chains.
    defensive : float in [0, 1]
        Weight of the multivariate t component in the proposal of the corrections
        (0: the Gaussian alone; ignored for ``correction=None``).
    df : float
        Degrees of freedom of that t component.
    proposal_scale : float
        Proposal covariance ``proposal_scale**2 * H^{-1}`` (1: the Laplace Gaussian).
        A value below 1 is a shrunk approximation, for negative controls.
    jacobian : {"auto", "vjp", "jacfwd", "jacrev"}
        How ``J_x`` is computed: ``"vjp"`` with ``forward_vjp`` and identity
        cotangents (one call of ``n_obs`` rows); ``"jacfwd"`` torch forward mode (one
        batched call of ``n_params`` rows); ``"jacrev"`` torch reverse mode (``n_obs``
        rows). ``"auto"``: ``"vjp"`` when ``forward_vjp`` is given, else
        ``"jacfwd"`` if ``n_params <= n_obs``, else ``"jacrev"``. Eager torch's
        forward mode is slow per operation: on the 24 h control problem (288 x 24)
        one Jacobian took 1.4 s by ``"jacfwd"``, 0.96 s by ``"jacrev"`` and 0.22 s by
        ``"vjp"``.
    optimizer : {"lbfgs", "gauss_newton"}
        Mode search: scipy's L-BFGS-B followed by Levenberg-Marquardt polishing, or
        the batched Levenberg-Marquardt iterations alone.
    max_iter : int
        Most L-BFGS iterations, and most Gauss-Newton iterations.
    tol : float
        Stop when the Newton decrement ``grad^T H^{-1} grad`` (squared distance to the
        predicted mode, in posterior standard deviations) is at most ``tol``.
    max_jitter : float
        Largest relative diagonal jitter tried when ``H`` is not positive definite
        (0: none, raise at once).
    batch_size : int
        Rows per forward call when evaluating the proposals.

    Returns
    -------
    Posterior
        Draws in the bounded space; ``map`` the free-space mode mapped back.
        ``sample_stats``: ``lp`` (free-space log density) and, for ``"imh"``,
        ``acceptance_rate``. ``info``: ``khat``, ``khat_threshold``, ``khat_verdict``
        (``"good"``, ``"marginal"``, ``"bad"``), ``trusted``, ``ess_weights`` (``1 /
        sum w²`` of the PSIS-smoothed normalised weights), ``acceptance_rate``
        (``"imh"``), ``mode_free`` and ``cov_free`` (the Gaussian ``N(z*, H^{-1})``),
        ``n_nonfinite``, ``n_iterations``, ``converged``, ``newton_decrement``,
        ``jitter``, ``jacobian``, ``gradient``, ``optimizer``, ``correction``,
        ``defensive``, ``df``, ``proposal_scale``, ``mode_wall_time_s``.

    Raises
    ------
    ValueError
        Without gradients (the message names the gradient-free methods), for bad
        settings, or when ``H`` is not positive definite even with ``max_jitter``.
    NonFiniteForwardError
        When the forward is not finite at the start or at the mode, or for too few
        proposals.
    """
    try:
        grad_route = gradient_route(problem)
    except ValueError as err:
        raise ValueError(f"laplace: {err}") from None
    _check_settings(
        n_draws=n_draws,
        correction=correction,
        n_chains=n_chains,
        defensive=defensive,
        df=df,
        proposal_scale=proposal_scale,
        jacobian=jacobian,
        optimizer=optimizer,
        max_iter=max_iter,
        tol=tol,
        max_jitter=max_jitter,
        batch_size=batch_size,
    )
    jac_route = _jacobian_route(problem, jacobian)
    t0 = time.perf_counter()
    rng, seed_record = as_rng(seed)
    p = problem.n_params
    counter = {"n": 0}

    # 1-2. Mode and Hessian.
    z0 = _start(problem, init, rng)
    mode = _find_mode(
        problem, z0, counter, jac_route, optimizer, max_iter, tol, max_jitter
    )
    z_star, chol, jitter = mode["z"], mode["chol"], mode["jitter"]
    t_mode = time.perf_counter() - t0

    # 3. Proposals, their log densities and the PSIS diagnostic.
    # Raw draws are the Gaussian's own, so their check is of the Gaussian alone.
    mix = 0.0 if correction is None else defensive
    u, log_q = _sample_proposal(rng, n_draws, p, mix, df)
    # z = z* + s L^{-T} u, so that the Gaussian part has covariance s² H^{-1}.
    dz = solve_triangular(chol, u.T, lower=True, trans="T").T
    z = z_star + proposal_scale * dz
    lp = _log_density_batched(problem, z, batch_size, counter)
    ok = np.isfinite(lp)
    n_bad = int(np.sum(~ok))
    if int(ok.sum()) < 10:
        raise NonFiniteForwardError(
            f"laplace: the forward returned NaN/inf for {n_bad} of {n_draws} "
            "proposals; too few left for importance ratios"
        )
    log_w = np.where(ok, lp - log_q, -np.inf)
    psis = _psis(log_w, ok)
    trusted = psis["khat"] <= psis["khat_threshold"]
    if not trusted:
        warnings.warn(
            f"laplace: Pareto k-hat = {psis['khat']:.2f} > "
            f"{psis['khat_threshold']:.2f}: the Laplace approximation cannot be "
            "trusted (nor its importance or IMH correction); use a sampler "
            "(chees, nuts or random_walk)",
            InferenceWarning,
            stacklevel=2,
        )

    # 4. Correction.
    info: dict[str, Any] = {
        "khat": psis["khat"],
        "khat_threshold": psis["khat_threshold"],
        "khat_verdict": (
            "good" if psis["khat"] <= 0.5 else ("marginal" if trusted else "bad")
        ),
        "trusted": bool(trusted),
        "ess_weights": psis["ess"],
        "n_nonfinite": n_bad,
    }
    sample_stats: dict[str, npt.NDArray[Any]]
    if correction == "imh":
        zs, lps, acc = _imh(z, lp, log_w, psis["weights"], n_chains, rng)
        kind = "mcmc"
        sample_stats = {"lp": lps, "acceptance_rate": acc}
        info["acceptance_rate"] = float(acc.mean())
    elif correction == "importance":
        idx = rng.choice(n_draws, size=n_draws, p=psis["weights"])
        zs = z[idx][None]
        kind = "ensemble"
        sample_stats = {"lp": lp[idx][None]}
    else:
        if n_bad:
            warn_rejected(
                "laplace", np.flatnonzero(~ok), "those Gaussian draws are dropped"
            )
        zs = z[ok][None]
        kind = "ensemble"
        sample_stats = {"lp": lp[ok][None]}
    cov = solve_triangular(chol, np.linalg.inv(chol), lower=True, trans="T")
    info.update(
        {
            "mode_free": z_star,
            "cov_free": 0.5 * (cov + cov.T),
            "n_iterations": mode["n_iterations"],
            "converged": mode["converged"],
            "newton_decrement": mode["decrement"],
            "jitter": jitter,
            "jacobian": jac_route,
            "gradient": grad_route,
            "optimizer": optimizer,
            "correction": correction,
            "defensive": float(defensive),
            "df": float(df),
            "proposal_scale": float(proposal_scale),
            "mode_wall_time_s": t_mode,
        }
    )
    return Posterior(
        draws=problem.to_bounded(zs),
        method="laplace",
        kind=kind,
        seed=seed_record,
        n_forward_evals=int(counter["n"]),
        wall_time_s=time.perf_counter() - t0,
        map=problem.to_bounded(z_star),
        sample_stats=sample_stats,
        observations=problem.d,
        info=info,
        problem=problem,
    )


# ------------------------------------------------------------------ settings
def _check_settings(**s: Any) -> None:
    for name in ("n_draws", "n_chains", "max_iter", "batch_size"):
        v = s[name]
        if isinstance(v, bool) or int(v) != v or v < 1:
            raise ValueError(f"{name} must be a positive int; got {v!r}")
    if s["correction"] not in CORRECTIONS:
        raise ValueError(
            f"correction must be one of {CORRECTIONS}; got {s['correction']!r}"
        )
    if s["correction"] == "imh" and s["n_draws"] % s["n_chains"]:
        raise ValueError(
            f"n_draws ({s['n_draws']}) must be a multiple of n_chains "
            f"({s['n_chains']}) for correction='imh'"
        )
    if not 0 <= s["defensive"] <= 1:
        raise ValueError(f"defensive must lie in [0, 1]; got {s['defensive']!r}")
    if not (np.isfinite(s["df"]) and s["df"] > 0):
        raise ValueError(f"df must be finite and > 0; got {s['df']!r}")
    if not (np.isfinite(s["proposal_scale"]) and s["proposal_scale"] > 0):
        raise ValueError(f"proposal_scale must be > 0; got {s['proposal_scale']!r}")
    if s["jacobian"] not in JACOBIANS:
        raise ValueError(f"jacobian must be one of {JACOBIANS}; got {s['jacobian']!r}")
    if s["optimizer"] not in OPTIMIZERS:
        raise ValueError(
            f"optimizer must be one of {OPTIMIZERS}; got {s['optimizer']!r}"
        )
    if not s["tol"] > 0:
        raise ValueError(f"tol must be > 0; got {s['tol']!r}")
    if not s["max_jitter"] >= 0:
        raise ValueError(f"max_jitter must be >= 0; got {s['max_jitter']!r}")


def _jacobian_route(problem: InverseProblem, jacobian: str) -> str:
    if jacobian == "auto":
        if problem.forward_vjp is not None:
            return "vjp"
        return "jacfwd" if problem.n_params <= problem.n_obs else "jacrev"
    if jacobian == "vjp" and problem.forward_vjp is None:
        raise ValueError("jacobian='vjp' needs InverseProblem(forward_vjp=...)")
    if jacobian in ("jacfwd", "jacrev") and problem.torch_forward is None:
        raise ValueError(
            f"jacobian={jacobian!r} needs InverseProblem(torch_forward=...)"
        )
    return jacobian


# ---------------------------------------------------------------- the mode
def _find_mode(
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
        jac_x, stale = _jacobian(problem, z, jac_route, counter), False
        hess = gauss_newton_hessian(problem, z, jac_x, g)
        # Away from the mode the transform term can make H indefinite: the step
        # only needs some positive definite model, so allow any jitter here.
        chol, _ = _cholesky(hess, 1e6, warn=False)
        step = _chol_solve(chol, g)
        decrement = float(g @ step)
        if decrement <= tol:
            converged = True
            # A last Newton step, at most sqrt(tol) sds long, costs one forward row
            # and one gradient; J is not refreshed for it. Its gain (at most tol / 2)
            # can be below the round-off of lp, so only a loss beyond tol refuses it.
            cand = z + step
            if _log_density_batched(problem, cand[None], 1, counter)[0] >= lp - tol:
                z = cand
                lp, g = value_and_grad(z)
                decrement = float(g @ _chol_solve(chol, g))
            break
        cand = z + _damped_steps(hess, g, step)
        lp_c = _log_density_batched(problem, cand, cand.shape[0], counter)
        best = int(np.argmax(lp_c))
        if not lp_c[best] > lp:
            break  # no step up: round-off level, or stuck (reported by converged)
        z, stale = cand[best], True
        lp, g = value_and_grad(z)
    if stale:
        jac_x = _jacobian(problem, z, jac_route, counter)
    assert jac_x is not None
    hess = gauss_newton_hessian(problem, z, jac_x, g)
    chol, jitter = _cholesky(hess, max_jitter, warn=True)
    if not converged:
        decrement = float(g @ _chol_solve(chol, g))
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
        steps.append(_chol_solve(c, g))
    return np.asarray(steps)


def _chol_solve(chol: Array, b: Array) -> Array:
    return solve_triangular(
        chol, solve_triangular(chol, b, lower=True), lower=True, trans="T"
    )


def _cholesky(hess: Array, max_jitter: float, *, warn: bool) -> tuple[Array, float]:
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
    lo, hi, k = problem._lo, problem._hi, problem._kind
    t1 = np.ones_like(z)
    dlogj = np.zeros_like(z)
    ratio = np.zeros_like(z)
    d2logj = np.zeros_like(z)
    m = k == _TWO_SIDED
    if np.any(m):
        s = _sigmoid(z[m])
        t1[m] = (hi[m] - lo[m]) * s * (1.0 - s)
        dlogj[m] = ratio[m] = 1.0 - 2.0 * s
        d2logj[m] = -2.0 * s * (1.0 - s)
    with np.errstate(over="ignore"):
        m = k == _LOWER
        t1[m] = np.exp(z[m])
        dlogj[m] = ratio[m] = 1.0
        m = k == _UPPER
        t1[m] = np.exp(-z[m])
        dlogj[m] = ratio[m] = -1.0
    return t1, dlogj, ratio, d2logj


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


# -------------------------------------------------------------- Jacobians
def _jacobian(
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


# ------------------------------------------------------------ proposals
def _sample_proposal(
    rng: np.random.Generator, n: int, p: int, defensive: float, df: float
) -> tuple[Array, Array]:
    """Whitened draws ``u`` of ``(1 - b) N(0, I) + b t_df(0, I)`` and ``log q(u)``."""
    from scipy.special import gammaln, logsumexp

    eps = rng.standard_normal((n, p))
    is_t = rng.random(n) < defensive
    radius = np.ones(n)
    radius[is_t] = np.sqrt(df / rng.chisquare(df, int(is_t.sum())))
    u = eps * radius[:, None]
    u2 = np.sum(u**2, axis=1)
    log_n = -0.5 * p * np.log(2 * np.pi) - 0.5 * u2
    log_t = (
        gammaln(0.5 * (df + p))
        - gammaln(0.5 * df)
        - 0.5 * p * np.log(df * np.pi)
        - 0.5 * (df + p) * np.log1p(u2 / df)
    )
    if defensive == 0:
        return u, log_n
    if defensive == 1:
        return u, log_t
    parts = np.stack([np.log1p(-defensive) + log_n, np.log(defensive) + log_t])
    return u, logsumexp(parts, axis=0)


def _log_density_batched(
    problem: InverseProblem, z: Array, batch_size: int, counter: dict[str, int]
) -> Array:
    """Free-space log densities, one forward call per ``batch_size`` rows."""
    out = np.empty(z.shape[0])
    for a in range(0, z.shape[0], batch_size):
        with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
            out[a : a + batch_size] = problem.log_density_free(z[a : a + batch_size])
        counter["n"] += min(batch_size, z.shape[0] - a)
    return np.where(np.isfinite(out), out, -np.inf)


def _psis(log_w: Array, ok: npt.NDArray[np.bool_]) -> dict[str, Any]:
    """PSIS of the finite log ratios: k-hat, threshold, smoothed weights, ESS."""
    import arviz as az

    lw = log_w[ok] - np.max(log_w[ok])
    if np.ptp(lw) < 1e-9:
        # Equal ratios (q is the posterior up to round-off): there is no tail to fit,
        # and the Pareto fit of round-off is meaningless.
        lw_s, khat = lw, -np.inf
    else:
        with warnings.catch_warnings():
            # arviz warns itself when k-hat is large; laplace's warning says more.
            warnings.simplefilter("ignore", UserWarning)
            warnings.simplefilter("ignore", RuntimeWarning)
            lw_s, khat = az.psislw(lw, reff=1.0)
    w_ok = np.exp(lw_s - np.max(lw_s))
    w_ok /= w_ok.sum()
    weights = np.zeros(log_w.shape[0])
    weights[ok] = w_ok
    n_ok = int(ok.sum())
    return {
        "khat": float(khat),
        "khat_threshold": float(min(0.7, 1.0 - 1.0 / np.log10(n_ok))),
        "weights": weights,
        "ess": float(1.0 / np.sum(w_ok**2)),
    }


def _imh(
    z: Array,
    lp: Array,
    log_w: Array,
    weights: Array,
    n_chains: int,
    rng: np.random.Generator,
) -> tuple[Array, Array, Array]:
    """Independence Metropolis-Hastings over the proposals, chains in lock-step.

    Chain ``c`` proposes rows ``c * m .. (c + 1) * m - 1`` in turn; it starts from a
    PSIS-weighted draw of the pool, so it begins close to stationarity.
    """
    n, p = z.shape
    m = n // n_chains
    prop = z.reshape(n_chains, m, p)
    prop_lw = log_w.reshape(n_chains, m)
    prop_lp = lp.reshape(n_chains, m)
    start = rng.choice(n, size=n_chains, p=weights)
    cur, cur_lw, cur_lp = z[start].copy(), log_w[start].copy(), lp[start].copy()
    out = np.empty((n_chains, m, p))
    out_lp = np.empty((n_chains, m))
    out_acc = np.empty((n_chains, m))
    u = rng.random((n_chains, m))
    for t in range(m):
        with np.errstate(over="ignore", invalid="ignore"):
            acc = np.where(
                np.isfinite(prop_lw[:, t]),
                np.minimum(1.0, np.exp(prop_lw[:, t] - cur_lw)),
                0.0,
            )
        move = u[:, t] < acc
        cur = np.where(move[:, None], prop[:, t], cur)
        cur_lw = np.where(move, prop_lw[:, t], cur_lw)
        cur_lp = np.where(move, prop_lp[:, t], cur_lp)
        out[:, t], out_lp[:, t], out_acc[:, t] = cur, cur_lp, acc
    return out, out_lp, out_acc
