"""Reducing a GP expert to fewer points: the lean form's ``n_inducing`` option."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from scipy.linalg import solve_triangular

from bayes_ccr.ccr.lean.experts import scaled_kernel
from bayes_ccr.ccr.lean.ops import NP

__all__ = ["reduce_gp"]


def _greedy_subset(K: np.ndarray, m: int) -> np.ndarray:
    """At most m indices by pivoted Cholesky of K: each the point the chosen
    ones explain least (largest residual prior variance); deterministic.  Stops
    early once every point is explained to 1e-10 of its prior variance (more
    would only make k(Z', Z') singular)."""
    n = K.shape[0]
    resid = np.diag(K).astype(np.float64).copy()
    floor = 1e-10 * float(resid.max())
    F = np.zeros((n, m))
    chosen: list[int] = []
    for i in range(m):
        j = int(np.argmax(resid))
        if resid[j] <= floor:
            break
        chosen.append(j)
        col = (K[:, j] - F[:, :i] @ F[j, :i]) / math.sqrt(resid[j])
        F[:, i] = col
        resid = np.maximum(resid - col * col, 0.0)
        resid[chosen] = -np.inf
    return np.sort(np.asarray(chosen, dtype=np.int64))


def reduce_gp(
    kernel: str, sparse: bool, arrays: dict[str, Any], m: int
) -> dict[str, Any]:
    """A GP expert's posterior carried by ``m`` of its points, as a sparse GP.

    The points Z' are chosen from the expert's own (training rows of an exact
    GP, inducing points of a sparse one) by pivoted Cholesky of their prior
    covariance.  The expert's posterior of f(Z') (mean μ', covariance Σ') then
    becomes the variational distribution of a whitened sparse GP on Z'
    (m' = L'⁻¹μ', S' = L'⁻¹Σ'L'⁻ᵀ, L' = chol(k(Z', Z') + jitter)): its
    predictive mean k(x, Z')K'⁻¹μ' is the projection of the expert's mean on
    the span of k(·, Z').  Exact when Z' holds every point (tested); with
    fewer, an approximation, and not a cheap one on the default closed-loop
    model: 64 of its 128 inducing points raised the held-out CRPS by about
    20 % (``benchmarks/bench_lean.py``).

    Parameters
    ----------
    kernel : {"matern52", "rbf"}
    sparse : bool
        Whether ``arrays`` describe a sparse (True) or exact GP.
    arrays : dict
        The expert's arrays as :class:`LeanCCR` collects them.
    m : int
        Points to keep (at most the expert's).

    Returns
    -------
    dict
        Arrays of a sparse GP expert, in the same form.
    """
    B = np.asarray(arrays["B"], dtype=np.float64)
    os_ = float(arrays["os"])
    K, _ = scaled_kernel(kernel, B, B.T, (B * B).sum(-1), os_, NP)
    idx = _greedy_subset(K, min(int(m), B.shape[0]))
    m = idx.size
    alpha = np.asarray(arrays["alpha"])
    if sparse:
        # u = L v with L Lᵀ = k(Z, Z) + jitter: q(u) = N(L m, L S Lᵀ), and
        # L m = (k(Z, Z) + jitter) α.  Its marginal on Z' keeps the jitter, so
        # keeping every point gives the expert back exactly.
        jitter = float(arrays["jitter"])
        L = solve_triangular(
            arrays["L_inv_T"].T, np.eye(B.shape[0]), lower=True, check_finite=False
        )
        mu = ((K + jitter * np.eye(B.shape[0])) @ alpha)[idx]
        cov = (L @ arrays["S"] @ L.T)[np.ix_(idx, idx)]
    else:
        # The exact posterior of f(Z'): mean k(Z', X) α, covariance
        # k(Z', Z') − V ᵀV with V = L⁻¹ k(X, Z').
        jitter = 1e-6  # gpytorch's variational jitter in float64
        mu = K[idx] @ alpha
        V = solve_triangular(arrays["chol"], K[idx].T, lower=True, check_finite=False)
        cov = K[np.ix_(idx, idx)] - V.T @ V
    cov = 0.5 * (cov + cov.T)
    Lp = np.linalg.cholesky(K[np.ix_(idx, idx)] + jitter * np.eye(m))
    L_inv = solve_triangular(Lp, np.eye(m), lower=True, check_finite=False)
    m_w = L_inv @ mu
    return {
        "center": arrays["center"],
        "ls": arrays["ls"],
        "B": B[idx],
        "alpha": L_inv.T @ m_w,
        "L_inv_T": L_inv.T.copy(),
        "S": L_inv @ cov @ L_inv.T,
        "jitter": jitter,
        "const": arrays["const"],
        "os": os_,
        "noise": arrays["noise"],
        "y_mean": arrays["y_mean"],
        "y_scale": arrays["y_scale"],
    }
