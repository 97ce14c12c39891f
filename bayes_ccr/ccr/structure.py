"""Structure by predictive skill, and the calibration of a BayesianCCR's mixture.

The estimator (:mod:`bayes_ccr.ccr.estimator`) chooses its structure — the
number of experts L (L = 1: one expert on all rows), the expert family and the
gate — by an **out-of-sample score on contiguous folds in time**, never by a
clustering criterion: each candidate is fitted on K − 1 contiguous blocks of
the training rows and predicts the block left out, so every training row gets
an out-of-fold (OOF) predictive from a model that did not see its block.  The
same OOF predictives calibrate the mixture:

    p(y | x) = Σ_l w_l(x; τ) N(y; μ_l(x), c_l σ_l²(x)),
    w_l(x; τ) ∝ g_l(x)^{1/τ}   (softmax gate: softmax(z(x)/τ)),

with g the gate probabilities, τ the gate temperature (τ > 1 softens the gate,
so the mixture widens to cover several experts where the gate is unsure) and
c_l the variance factors.  This module holds the numerics, as pure functions
of arrays:

* :func:`tempered` — the weights w(τ) from gate probabilities.
* :func:`fit_blocked_cv` — (c, τ) minimising the mean OOF CRPS (τ on a grid
  in [1/2, 4], log c by bounded Brent in [1, 256] around the best of a
  coarse grid: it widens, never narrows, see :data:`C_GRID`); the score of a
  candidate is that minimum (or the CRPS at c = τ = 1 when the model is not
  calibrated).  It also gives the split-conformal factor of those OOF rows
  at the chosen τ (``coverage_scale``), the c the estimator applies, with the
  same floor of 1: the OOF models are fitted on fewer rows than the model it
  calibrates, so their predictive variances carry more parameter uncertainty
  (measured on the 15-min emulator: median OOF sd 0.20-0.24 K against the
  refitted model's 0.17-0.18 K, at the same RMSE), and a factor below 1 from
  them does not carry over: over 30 seeds of the emulator test
  (``tests/calibration/test_forward.py``, poly experts), the 16 with ĉ < 1
  covered 0.915 of a later block with c = 1 and 0.879 with ĉ.
* :func:`conformal_scale` — split conformal prediction of one variance factor:
  the score of a held-out row is the smallest c (on a fine log grid, taken
  where the row enters the central ``level`` interval for good) at which the
  mixture with variances × c covers it; ĉ is the ⌈(n + 1)·level⌉-th smallest
  score, so on exchangeable rows P(y ∈ interval) ≥ level (Vovk et al. 2005,
  Lei et al. 2018; the score is monotone by construction).
* :func:`mondrian_scales` — one such factor per regime (gate argmax), applied
  to that regime's component (Mondrian conformal prediction); regimes with too
  few held-out rows get the global factor.

Every calibrated predictive is again a Gaussian mixture: it has a density, a
CDF, a sampler and a closed-form CRPS, and the lean form
(:mod:`bayes_ccr.ccr.lean`) evaluates it with the same two numbers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from bayes_ccr.ccr.split_conformal import conformal_margin, min_calibration_size
from bayes_ccr.metrics import crps_mixture

__all__ = [
    "C_GRID",
    "TAU_GRID",
    "CVResult",
    "Candidate",
    "conformal_scale",
    "fit_blocked_cv",
    "mondrian_scales",
    "select",
    "tempered",
]

#: Range of the variance factor of the blocked-CV calibration (its ends).  It
#: never narrows the experts' own predictive (c >= 1): the in-sample posterior
#: already carries the noise; what the blocked CV adds is the error of an
#: unseen block of time, which it cannot see.  On the EnergyPlus data the inner
#: folds asked for c ~ 0.5 where the next season needed c > 1.
C_GRID = np.geomspace(1.0, 256.0, 41)
#: Gate temperatures tried (1: the gate as fitted).
TAU_GRID = (0.5, 1.0, 2.0, 4.0)
# Scores of the conformal scale: a fine log grid of variance factors.
_CONFORMAL_GRID = np.geomspace(1e-3, 1e4, 281)


@dataclass(frozen=True)
class Candidate:
    """One structure the estimator may choose.

    Attributes
    ----------
    n_clusters : int
        L, the number of experts (1: one expert on all rows).
    expert : str
        Key of the expert family ("gp", "poly2", a registry name, "custom").
    gate : str
        Gate name; "-" when L = 1 (the gate is constant).
    """

    n_clusters: int
    expert: str
    gate: str

    @property
    def key(self) -> str:
        """``"L=2/gp/softmax"``: the name in ``cv_scores_``."""
        return f"L={self.n_clusters}/{self.expert}/{self.gate}"


@dataclass
class CVResult:
    """Calibration of one candidate on its out-of-fold predictive.

    Attributes
    ----------
    score : float
        Mean OOF CRPS at the chosen (c, τ).
    variance_scale : float
        c.
    temperature : float
        τ.
    uncalibrated : float
        Mean OOF CRPS at c = τ = 1.
    crps_rows : ndarray
        Per-row OOF CRPS at the chosen (c, τ) (for paired comparisons).
    coverage_scale : float
        The split-conformal variance factor at ``level`` of the OOF rows at
        the chosen τ (:func:`conformal_scale`), at least ``C_GRID[0]`` = 1
        (module docstring; NaN when not asked for or too few rows): the factor
        ``calibration="blocked_cv"`` applies.
    """

    score: float
    variance_scale: float
    temperature: float
    uncalibrated: float
    crps_rows: np.ndarray = field(repr=False)
    coverage_scale: float = math.nan


def tempered(G: np.ndarray, tau: float) -> np.ndarray:
    """Mixture weights w ∝ g^{1/τ}, row-normalised (τ = 1 returns ``G``).

    For a softmax gate g = softmax(z) this is softmax(z/τ) exactly.
    """
    if tau == 1.0:
        return G
    logp = np.log(np.maximum(G, np.finfo(G.dtype).tiny)) / float(tau)
    logp -= logp.max(axis=-1, keepdims=True)
    W = np.exp(logp)
    return W / W.sum(axis=-1, keepdims=True)


def fit_blocked_cv(
    G: np.ndarray,
    M: np.ndarray,
    V: np.ndarray,
    y: np.ndarray,
    *,
    calibrate: bool = True,
    temperatures: tuple[float, ...] = TAU_GRID,
    level: float | None = None,
) -> CVResult:
    """Variance factor c and gate temperature τ minimising the mean OOF CRPS.

    With ``level``, also the split-conformal factor of the OOF rows at the
    chosen τ (``CVResult.coverage_scale``).

    Parameters
    ----------
    G : ndarray (n, L)
        Out-of-fold gate probabilities (one-hot for hard gating).
    M, V : ndarray (n, L)
        Out-of-fold component means and predictive variances.
    y : ndarray (n,)
        The held-out targets.
    calibrate : bool
        False: score at c = τ = 1 only (an uncalibrated model).
    temperatures : tuple of float
        τ tried (only 1 when L = 1 or the gate is one-hot).
    level : float or None
        Central-interval level of ``coverage_scale`` (None: not computed).

    Returns
    -------
    CVResult
    """
    hard = bool(np.all((G == 0.0) | (G == 1.0)))
    base_rows = crps_mixture(y, G, M, V)
    base = float(np.mean(base_rows))
    if not calibrate:
        return CVResult(base, 1.0, 1.0, base, base_rows)
    from scipy.optimize import minimize_scalar

    taus = (1.0,) if G.shape[1] == 1 or hard else tuple(temperatures)
    lo, hi = math.log(C_GRID[0]), math.log(C_GRID[-1])
    best = (math.inf, 1.0, 1.0)
    for tau in taus:
        W = tempered(G, tau)

        def score(log_c: float, W: np.ndarray = W) -> float:
            return float(np.mean(crps_mixture(y, W, M, V * math.exp(log_c))))

        # Bounded Brent on log c, started from the best of a coarse grid so a
        # second, shallower minimum of a mixture's CRPS cannot trap it.
        coarse = np.linspace(lo, hi, 7)
        vals = [score(v) for v in coarse]
        i = int(np.argmin(vals))
        a, b = coarse[max(i - 1, 0)], coarse[min(i + 1, coarse.size - 1)]
        r = minimize_scalar(
            score, bounds=(a, b), method="bounded", options={"xatol": 0.01}
        )
        s_t, c_t = (float(r.fun), math.exp(float(r.x)))
        if vals[i] < s_t:
            s_t, c_t = vals[i], math.exp(float(coarse[i]))
        if s_t < best[0]:
            best = (s_t, c_t, float(tau))
    s, c, tau = best
    W = tempered(G, tau)
    rows = crps_mixture(y, W, M, V * c)
    cover = math.nan
    if level is not None and y.size >= min_calibration_size(level):
        # Never below 1, as c (module docstring: OOF models know less).
        cover = max(conformal_scale(W, M, V, y, level), float(C_GRID[0]))
    return CVResult(s, c, tau, base, rows, cover)


def select(
    results: dict[str, CVResult],
    n_clusters: dict[str, int],
    *,
    rule: str = "one_se",
    block: int = 10,
) -> tuple[str, dict[str, float]]:
    """The candidate to refit: the best score, or the simplest one within noise.

    ``rule="one_se"`` (Breiman et al. 1984's one-standard-error rule): among the
    candidates whose mean OOF CRPS exceeds the best by at most one standard
    error of the paired difference, the one with the fewest experts (then the
    lowest score).  The standard error is that of the mean over contiguous
    blocks of ``block`` OOF rows (the estimator passes the fold length: the
    scatter between blocks of time, seasons, is what a new block will see,
    and autocorrelated rows do not shrink it).  ``rule="best"``: the lowest
    score.

    Returns
    -------
    key : str
        The chosen candidate.
    se : dict
        Standard error of each candidate's difference to the best.
    """
    best = min(results, key=lambda k: (results[k].score, n_clusters[k]))
    ref = results[best].crps_rows
    se: dict[str, float] = {}
    for k, r in results.items():
        d = r.crps_rows - ref
        nb = max(d.size // int(block), 1)
        means = np.array([c.mean() for c in np.array_split(d, nb)])
        se[k] = float(means.std(ddof=1) / math.sqrt(nb)) if nb > 1 else 0.0
    if rule == "best":
        return best, se
    ok = [k for k, r in results.items() if r.score <= results[best].score + se[k]]
    return min(ok, key=lambda k: (n_clusters[k], results[k].score)), se


def _mixture_cdf(W: np.ndarray, M: np.ndarray, V: np.ndarray, y: np.ndarray) -> Any:
    from scipy import special

    return np.sum(W * special.ndtr((y[..., None] - M) / np.sqrt(V)), axis=-1)


def _scores(
    W: np.ndarray, M: np.ndarray, V: np.ndarray, y: np.ndarray, level: float
) -> np.ndarray:
    """Per row: the grid factor from which on the row stays inside the interval."""
    half = 0.5 * float(level)
    grid = _CONFORMAL_GRID
    # inside[k, i]: y_i lies in the central level-interval at factor grid[k]
    # (|F(y) − ½| ≤ level/2 with the variances scaled by grid[k]).
    F = np.stack([_mixture_cdf(W, M, V * c, y) for c in grid])
    inside = np.abs(F - 0.5) <= half
    # The last grid factor at which the row is outside, plus one: "for good".
    outside = ~inside
    last_out = np.where(
        outside.any(axis=0), grid.size - 1 - np.argmax(outside[::-1], axis=0), -1
    )
    idx = np.minimum(last_out + 1, grid.size - 1)
    return grid[idx]


def conformal_scale(
    W: np.ndarray, M: np.ndarray, V: np.ndarray, y: np.ndarray, level: float = 0.9
) -> float:
    """Split-conformal variance factor ĉ at ``level`` (module docstring).

    Parameters
    ----------
    W, M, V : ndarray (n, L)
        The (uncalibrated) mixture of n held-out rows.
    y : ndarray (n,)
    level : float
        Central-interval coverage aimed at.

    Returns
    -------
    float
        ĉ: with the variances multiplied by it, at least ``level`` of
        exchangeable new rows fall in the central ``level`` interval.

    Raises
    ------
    ValueError
        If n is too small for ``level`` (⌈(n + 1)·level⌉ > n).
    """
    return conformal_margin(_scores(W, M, V, y, level), level)


def mondrian_scales(
    W: np.ndarray,
    M: np.ndarray,
    V: np.ndarray,
    y: np.ndarray,
    groups: np.ndarray,
    level: float = 0.9,
    min_rows: int = 30,
) -> tuple[float, np.ndarray, list[int]]:
    """One conformal variance factor per regime (component), global fallback.

    Parameters
    ----------
    W, M, V : ndarray (n, L)
    y : ndarray (n,)
    groups : int ndarray (n,)
        Regime of each held-out row (the gate argmax), in 0..L−1.
    level : float
    min_rows : int
        Regimes with fewer held-out rows use the global factor.

    Returns
    -------
    global_scale : float
    scales : ndarray (L,)
        Factor of each component's variances.
    fallbacks : list of int
        Components that got the global factor.
    """
    s = _scores(W, M, V, y, level)
    q = conformal_margin(s, level)
    L = W.shape[1]
    scales = np.full(L, q)
    need = max(int(min_rows), min_calibration_size(level))
    fallbacks = []
    for g in range(L):
        rows = groups == g
        if int(rows.sum()) < need:
            fallbacks.append(g)
            continue
        scales[g] = conformal_margin(s[rows], level)
    return q, scales, fallbacks
