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
logit, ``1 + z²`` for the probit, 1 for the exponentials).

How the work is split:

1. the mode, by scipy's L-BFGS-B on the free-space density (one gradient per
   iteration, :func:`inference.potential.log_density_and_grad`: ``forward_vjp`` when
   given, else torch autograd) until an iteration gains less than 1e-5 nats (far
   from the optimum L-BFGS is cheap per step; near it Gauss-Newton converges in a few
   steps where L-BFGS takes many of round-off size), polished by damped
   Gauss-Newton (Levenberg-Marquardt) steps: per iteration one Jacobian (one
   batched call, below), then the steps
   ``(H + mu I)^{-1} grad`` for a ladder of damping values ``mu``, evaluated together
   in one batched forward call, keeping the best; it stops when the Newton decrement
   ``grad^T H^{-1} grad`` is at most ``tol`` (after one last Newton step).
   ``optimizer="gauss_newton"`` skips L-BFGS. On the 24 h control problem
   (``benchmarks/bench_laplace.py``; CPU time, one thread) about 30 L-BFGS
   iterations (5 ms each) and two polishing steps (a 55 ms Jacobian each) find the
   mode in 0.3 s, where L-BFGS to its own tolerance took 111 iterations and one
   step 0.55 s, to the same mode (1e-8); the 1000 proposals' log densities (one
   100 ms forward call) are most of the rest. The mode search and the Hessian live
   in :mod:`inference.gauss_newton`, the proposals, PSIS and IMH in
   :mod:`inference.importance`.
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
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy.linalg import solve_triangular

from inference._common import SeedLike, as_rng, warn_rejected
from inference.errors import InferenceWarning, NonFiniteForwardError
from inference.gauss_newton import find_mode, log_density_batched
from inference.importance import imh, psis, sample_proposal
from inference.optimize import _start
from inference.posterior import Posterior
from inference.potential import gradient_route
from inference.problem import InverseProblem

Array = npt.NDArray[np.floating[Any]]

CORRECTIONS = ("imh", "importance", None)
JACOBIANS = ("auto", "vjp", "jacfwd", "jacrev")
OPTIMIZERS = ("lbfgs", "gauss_newton")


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
    mode = find_mode(
        problem, z0, counter, jac_route, optimizer, max_iter, tol, max_jitter
    )
    z_star, chol, jitter = mode["z"], mode["chol"], mode["jitter"]
    t_mode = time.perf_counter() - t0

    # 3. Proposals, their log densities and the PSIS diagnostic.
    # Raw draws are the Gaussian's own, so their check is of the Gaussian alone.
    mix = 0.0 if correction is None else defensive
    u, log_q = sample_proposal(rng, n_draws, p, mix, df)
    # z = z* + s L^{-T} u, so that the Gaussian part has covariance s² H^{-1}.
    dz = solve_triangular(chol, u.T, lower=True, trans="T").T
    z = z_star + proposal_scale * dz
    lp = log_density_batched(problem, z, batch_size, counter)
    ok = np.isfinite(lp)
    n_bad = int(np.sum(~ok))
    if int(ok.sum()) < 10:
        raise NonFiniteForwardError(
            f"laplace: the forward returned NaN/inf for {n_bad} of {n_draws} "
            "proposals; too few left for importance ratios"
        )
    log_w = np.where(ok, lp - log_q, -np.inf)
    check = psis(log_w, ok)
    trusted = check["khat"] <= check["khat_threshold"]
    if not trusted:
        warnings.warn(
            f"laplace: Pareto k-hat = {check['khat']:.2f} > "
            f"{check['khat_threshold']:.2f}: the Laplace approximation cannot be "
            "trusted (nor its importance or IMH correction); use a sampler "
            "(chees, nuts or random_walk)",
            InferenceWarning,
            stacklevel=2,
        )

    # 4. Correction.
    info: dict[str, Any] = {
        "khat": check["khat"],
        "khat_threshold": check["khat_threshold"],
        "khat_verdict": (
            "good" if check["khat"] <= 0.5 else ("marginal" if trusted else "bad")
        ),
        "trusted": bool(trusted),
        "ess_weights": check["ess"],
        "n_nonfinite": n_bad,
    }
    sample_stats: dict[str, npt.NDArray[Any]]
    if correction == "imh":
        zs, lps, acc = imh(z, lp, log_w, check["weights"], n_chains, rng)
        kind = "mcmc"
        sample_stats = {"lp": lps, "acceptance_rate": acc}
        info["acceptance_rate"] = float(acc.mean())
    elif correction == "importance":
        idx = rng.choice(n_draws, size=n_draws, p=check["weights"])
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
