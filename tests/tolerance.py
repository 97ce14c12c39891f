"""Tolerances of the statistical tests, derived from their sample sizes.

Every statistical test compares an estimate with what theory says it should be,
in units of the estimate's own standard error, at a family-wise false-alarm rate
:data:`ALPHA` per test: a test making ``m`` comparisons (levels, parameters,
lead times) uses the two-sided Bonferroni threshold :func:`z_crit` ``(m)``, so a
correct method fails it with probability at most ``ALPHA`` whatever the base
seed (``tests.seeds``). About 60 tests are statistical, so a base seed flips
one of them by chance with probability about 6 %; a test that flips more often
than that has a tolerance that is not derived.

Negative controls (a shrunk or biased method) must fail the same check; they
are typically tens of standard errors away, so the threshold costs no power.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np
from scipy import stats

__all__ = [
    "ALPHA",
    "coverage_within",
    "fitted_coverage_sd",
    "fitted_pit_pvalue",
    "p_crit",
    "z_crit",
]

#: Family-wise false-alarm rate of one statistical test (the lead's
#: ``inference.testing.moment_check`` uses the same).
ALPHA = 1e-3


def z_crit(n_checks: int = 1, alpha: float = ALPHA) -> float:
    """Two-sided Bonferroni threshold for ``n_checks`` z-scores at rate ``alpha``.

    1 check: 3.29; 4 (coverage levels): 3.66; 96 (lead times): 4.41.
    """
    if n_checks < 1:
        raise ValueError(f"n_checks must be >= 1, got {n_checks}")
    return float(stats.norm.ppf(1.0 - alpha / (2.0 * n_checks)))


def fitted_coverage_sd(level: float, n_test: int, n_train: int | None = None) -> float:
    """Standard deviation of a fitted model's empirical coverage at ``level``.

    Two independent parts: the binomial scatter of ``n_test`` held-out values,
    ``level (1 - level) / n_test``, and, when the model was fitted on
    ``n_train`` rows of the same seeded data, the scatter of its noise scale:
    a scale off by a relative ``e`` moves a Gaussian central interval's
    coverage by ``2 z phi(z) e`` (``z`` its half-width in sds), and a scale
    estimated from ``n_train`` residuals has ``sd(e) = 1 / sqrt(2 n_train)``.
    Errors of the fitted mean add only to second order and are left out.
    """
    if not 0.0 < level < 1.0:
        raise ValueError(f"level must lie in (0, 1), got {level}")
    if n_test < 1:
        raise ValueError(f"n_test must be >= 1, got {n_test}")
    var = level * (1.0 - level) / n_test
    if n_train is not None:
        z = float(stats.norm.ppf(0.5 + level / 2.0))
        slope = 2.0 * z * float(stats.norm.pdf(z))
        var += slope**2 / (2.0 * n_train)
    return math.sqrt(var)


def p_crit(n_checks: int = 1, alpha: float = ALPHA) -> float:
    """Bonferroni p-value threshold: reject below ``alpha / n_checks``."""
    if n_checks < 1:
        raise ValueError(f"n_checks must be >= 1, got {n_checks}")
    return alpha / n_checks


def coverage_within(
    summary: Mapping[str, Any],
    n_test: int,
    n_train: int | None = None,
    n_checks: int | None = None,
    alpha: float = ALPHA,
) -> dict[str, bool]:
    """Whether each level's coverage in ``summary`` is within its tolerance.

    The tolerance of level ``l`` is ``z_crit(n_checks) * fitted_coverage_sd(l,
    n_test, n_train)``; ``n_checks`` defaults to the number of levels (pass
    more when the same test makes other checks in its family).
    """
    cov = summary["coverage"]
    z = z_crit(len(cov) if n_checks is None else n_checks, alpha)
    return {
        k: abs(float(v) - float(k)) <= z * fitted_coverage_sd(float(k), n_test, n_train)
        for k, v in cov.items()
    }


def fitted_pit_pvalue(
    statistic: float, n_test: int, n_train: int, n_bins: int | None = None
) -> float:
    """P-value of the PIT chi-square statistic of a model fitted on ``n_train`` rows.

    For the true predictive the statistic of ``n_test`` PIT values in
    ``n_bins`` bins is chi-square with ``n_bins - 1`` degrees of freedom. A
    fitted model's noise scale is off by a relative ``e`` with ``sd(e) = 1 /
    sqrt(2 n_train)``, which moves bin ``j``'s probability by ``g_j e`` (``g_j``
    the change of ``Phi((1 + e) Phi^-1(u))`` across the bin), adding ``lam
    chi2_1`` with ``lam = n_test / (2 n_train) sum_j g_j^2 B``. The sum is
    matched to a scaled chi-square by its mean and variance (Satterthwaite).
    ``n_bins`` defaults to the rule of ``bayes_ccr.metrics.pit_uniformity``.
    """
    if n_bins is None:
        n_bins = int(np.clip(n_test // 20, 5, 20))
    edges = np.linspace(0.0, 1.0, n_bins + 1)
    z = stats.norm.ppf(np.clip(edges, 1e-12, 1 - 1e-12))
    h = np.where((edges > 0) & (edges < 1), stats.norm.pdf(z) * z, 0.0)
    g = np.diff(h)
    lam = n_test / (2.0 * n_train) * float(np.sum(g**2) * n_bins)
    dof = n_bins - 1
    mean, var = dof + lam, 2.0 * dof + 2.0 * lam**2
    scale, nu = var / (2.0 * mean), 2.0 * mean**2 / var
    return float(stats.chi2.sf(statistic / scale, nu))
