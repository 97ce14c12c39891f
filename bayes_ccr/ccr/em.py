"""EM refinement of the CCR mixture: the CCR-MM of Etienam, Law & Wade.

The joint model is the mixture of experts of Eqn 29,

    p(y | x) = Σ_l g_l(x) N(y; μ_l(x), σ_l²(x)),

started from the hard CCR fit (K-means labels, gate on labels, one expert per
cluster).  One EM iteration:

* **E-step** — responsibilities r_il ∝ g_l(x_i) N(y_i; μ_l(x_i), σ_l²(x_i)),
  with the experts' *predictive* moments (noise included);
* **M-step** — the gate is refitted on the soft labels r (weighted
  cross-entropy) and expert l on all rows with r_il >= ``min_weight``, using
  ``sample_weight = r_il``.

The training log-likelihood ℓ = Σ_i log Σ_l g_l(x_i) N(y_i; μ_l, σ_l²) is
recorded after every iteration.  An exact M-step cannot lower ℓ, but ours are
approximate (boosted trees, a polynomial's evidence-tuned prior, GP
hyper-parameters re-optimised, a BNN's SVI), and on the step data a full M-step
does lower ℓ by about one nat.  So the M-step is split into conditional
maximisation steps, as in ECM (Meng & Rubin 1993): first the gate, then each
expert in turn, each evaluated on ℓ with the other parts held fixed and
**accepted only if ℓ does not decrease**; a refused step keeps the previous
part and is listed in ``rejected_steps``.  ``loglik_history`` is therefore
non-decreasing by construction.  EM stops with status ``"rejected"`` when no
step of an iteration was accepted, ``"converged"`` when the gain of an
iteration is below ``tol`` (relative), or ``"max_iter"``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.special import logsumexp

__all__ = ["EMResult", "log_likelihood", "responsibilities", "run_em"]

_LOG_2PI = float(np.log(2.0 * np.pi))


def _log_joint(
    G: np.ndarray, means: np.ndarray, variances: np.ndarray, y: np.ndarray
) -> np.ndarray:
    """log g_l(x_i) + log N(y_i; μ_il, σ²_il), shape (n, L)."""
    with np.errstate(divide="ignore"):
        log_g = np.log(G)
    log_n = -0.5 * (
        _LOG_2PI + np.log(variances) + (y[:, None] - means) ** 2 / variances
    )
    return log_g + log_n


def log_likelihood(
    G: np.ndarray, means: np.ndarray, variances: np.ndarray, y: np.ndarray
) -> float:
    """Mixture log-likelihood Σ_i log Σ_l g_il N(y_i; μ_il, σ²_il)."""
    return float(np.sum(logsumexp(_log_joint(G, means, variances, y), axis=1)))


def responsibilities(
    G: np.ndarray, means: np.ndarray, variances: np.ndarray, y: np.ndarray
) -> np.ndarray:
    """E-step: r_il ∝ g_il N(y_i; μ_il, σ²_il), rows summing to 1, shape (n, L)."""
    lj = _log_joint(G, means, variances, y)
    R = np.exp(lj - logsumexp(lj, axis=1, keepdims=True))
    return R / R.sum(axis=1, keepdims=True)


@dataclass
class EMResult:
    """What :func:`run_em` returns.

    Attributes
    ----------
    gate, experts
        The accepted parameters (the last ones that did not lower ℓ).
    loglik_history : list of float
        ℓ before EM, then after each accepted iteration; non-decreasing.
    status : str
        ``"converged"``, ``"max_iter"`` or ``"rejected"`` (an M-step lowered ℓ
        and was undone), or ``"skipped"`` with a single cluster.
    rejected_loglik : float or None
        ℓ of the undone M-step, if any.
    responsibilities : ndarray (n, L)
        Responsibilities under the accepted parameters.
    kept_experts : list of int
        Clusters whose expert was not refitted in some iteration because fewer
        than its ``min_samples`` rows had weight >= ``min_weight``.
    rejected_steps : list of str
        The conditional-maximisation steps that were undone ("iteration 2:
        expert 0", ...).
    """

    gate: Any
    experts: list[Any]
    loglik_history: list[float]
    status: str
    rejected_loglik: float | None = None
    responsibilities: np.ndarray | None = None
    kept_experts: list[int] = field(default_factory=list)
    rejected_steps: list[str] = field(default_factory=list)


def _moments(experts: Sequence[Any], X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    mv = [e.predict_moments(X) for e in experts]
    return np.column_stack([m for m, _ in mv]), np.column_stack([v for _, v in mv])


def run_em(
    X: np.ndarray,
    y: np.ndarray,
    gate: Any,
    experts: list[Any],
    *,
    new_gate: Callable[[], Any],
    new_expert: Callable[[int], Any],
    max_iter: int,
    tol: float = 1e-6,
    min_weight: float = 1e-3,
) -> EMResult:
    """Run EM from a fitted gate and experts (see the module docstring).

    Parameters
    ----------
    X : ndarray (n, d)
        Scaled training inputs (the space gate and experts work in).
    y : ndarray (n,)
        Training targets.
    gate, experts
        Fitted starting point; they are not modified.
    new_gate : callable () -> unfitted gate
    new_expert : callable (l) -> unfitted expert for cluster l
    max_iter : int
        Maximum number of EM iterations.
    tol : float
        Stop when (ℓ_new - ℓ_old) <= tol · max(1, |ℓ_old|).
    min_weight : float
        Rows with r_il below it are left out of expert l's refit.
    """
    L = len(experts)
    experts = list(experts)
    G = gate.predict_proba(X)
    M, V = _moments(experts, X)
    ll = log_likelihood(G, M, V, y)
    history = [ll]
    R = responsibilities(G, M, V, y)
    if L < 2 or max_iter < 1:
        status = "skipped" if L < 2 else "max_iter"
        return EMResult(gate, experts, history, status, responsibilities=R)
    kept: list[int] = []
    rejected_steps: list[str] = []
    status = "max_iter"
    rejected = None
    for it in range(int(max_iter)):
        ll_start = ll
        accepted = 0
        best_rejected = -np.inf
        # CM-step 1: the gate on the soft labels.
        g_new = new_gate().fit(X, R, n_classes=L)
        G_n = g_new.predict_proba(X)
        ll_g = log_likelihood(G_n, M, V, y)
        if np.isfinite(ll_g) and ll_g >= ll:
            gate, G, ll = g_new, G_n, ll_g
            accepted += 1
        else:
            rejected_steps.append(f"iteration {it + 1}: gate")
            best_rejected = max(best_rejected, ll_g)
        # CM-steps 2..L+1: each expert on its responsibilities.
        for l_idx in range(L):
            w = R[:, l_idx]
            rows = w >= min_weight
            e = new_expert(l_idx)
            if np.count_nonzero(rows) < e.min_samples:
                kept.append(l_idx)
                continue
            try:
                e = e.fit(X[rows], y[rows], sample_weight=w[rows])
            except (RuntimeError, np.linalg.LinAlgError, FloatingPointError):
                rejected_steps.append(f"iteration {it + 1}: expert {l_idx} (failed)")
                continue
            m_l, v_l = e.predict_moments(X)
            M_n, V_n = M.copy(), V.copy()
            M_n[:, l_idx], V_n[:, l_idx] = m_l, v_l
            ll_e = log_likelihood(G, M_n, V_n, y)
            if np.isfinite(ll_e) and ll_e >= ll:
                experts[l_idx], M, V, ll = e, M_n, V_n, ll_e
                accepted += 1
            else:
                rejected_steps.append(f"iteration {it + 1}: expert {l_idx}")
                best_rejected = max(best_rejected, ll_e)
        if accepted == 0:
            status = "rejected"
            rejected = float(best_rejected)
            break
        history.append(ll)
        R = responsibilities(G, M, V, y)
        if ll - ll_start <= tol * max(1.0, abs(ll_start)):
            status = "converged"
            break
    return EMResult(
        gate,
        experts,
        history,
        status,
        rejected_loglik=rejected,
        responsibilities=R,
        kept_experts=sorted(set(kept)),
        rejected_steps=rejected_steps,
    )
