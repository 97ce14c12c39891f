"""The blocked-CV variance factor widens, never narrows (``structure.C_GRID``).

``calibration="blocked_cv"`` takes its factor from out-of-fold (OOF) rows,
predicted by models fitted on fewer rows than the model it calibrates.  Their
parameter uncertainty is larger, so a split-conformal factor below 1 computed
from them does not carry over to the refitted model (measured on the emulator,
``bayes_ccr.ccr.structure``'s module docstring).  The factor is therefore
floored at 1, as the CRPS factor always was; ``calibration="conformal"``
(the model's own held-out rows) is not floored.
"""

from __future__ import annotations

import numpy as np

from bayes_ccr.ccr import MixturePredictive
from bayes_ccr.ccr.structure import conformal_scale, fit_blocked_cv
from tests.seeds import seeded


def _mixture(n: int, seed: int, spread: float) -> tuple[np.ndarray, ...]:
    """Two components of predicted variance 1; the truth has sd ``spread``."""
    rng = np.random.default_rng(seeded(seed))
    g = rng.random(n)
    G = np.column_stack([g, 1.0 - g])
    M = np.column_stack([np.zeros(n), np.full(n, 4.0)])
    V = np.ones((n, 2))
    comp = rng.random(n) < g
    y = np.where(comp, 0.0, 4.0) + spread * rng.standard_normal(n)
    return G, M, V, y


def test_underconfident_oof_rows_give_factor_one_not_less():
    G, M, V, y = _mixture(400, 81, spread=0.5)
    raw = conformal_scale(G, M, V, y, 0.9)
    assert raw < 0.5  # the OOF rows alone would narrow the variances 2x or more
    r = fit_blocked_cv(G, M, V, y, temperatures=(1.0,), level=0.9)
    assert r.coverage_scale == 1.0
    # A larger factor than the conformal one keeps its guarantee on these rows
    # (at least ⌈(n + 1)·0.9⌉ covered), and the floored intervals are the
    # model's own.
    lo, hi = MixturePredictive(G, M, V * r.coverage_scale).interval(0.9)
    assert np.sum((y >= lo) & (y <= hi)) >= int(np.ceil(401 * 0.9))
    np.testing.assert_array_equal(
        np.array([lo, hi]), np.array(MixturePredictive(G, M, V).interval(0.9))
    )


def test_overconfident_oof_rows_keep_the_conformal_factor():
    """Above the floor the factor is the split-conformal one, unchanged."""
    G, M, V, y = _mixture(400, 82, spread=2.0)
    r = fit_blocked_cv(G, M, V, y, temperatures=(1.0,), level=0.9)
    assert r.coverage_scale > 2.0
    assert r.coverage_scale == conformal_scale(G, M, V, y, 0.9)
