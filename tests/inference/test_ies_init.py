"""LM-IES warm start: the same target from a better start, in fewer iterations."""

from __future__ import annotations

import numpy as np
import pytest

from inference import InverseProblem, lm_ies
from inference.testing import linear_gaussian_case
from tests.seeds import seeded


def _nonlinear_problem() -> InverseProblem:
    # A smooth, bounded, nonlinear forward over 24 parameters (like a control
    # trajectory through a saturating actuator), where ensemble linearisation
    # needs several iterations.
    rng = np.random.default_rng(seeded(0))
    G = np.tril(np.ones((24, 24))) * 0.3 + 0.05 * rng.standard_normal((24, 24))

    def forward(x):
        return np.tanh(x @ G.T) + 0.2 * x**2

    truth = rng.uniform(-0.8, 0.8, 24)
    d = forward(truth[None])[0] + 0.05 * rng.standard_normal(24)
    return InverseProblem(
        forward, d, noise_std=0.05, lower=np.full(24, -2.0), upper=np.full(24, 2.0)
    )


def test_warm_start_reaches_the_same_posterior_with_fewer_evaluations():
    prob = _nonlinear_problem()
    cold = lm_ies(prob, n_members=100, seed=seeded(1), max_iter=40)
    # Distinct members, as CCRMPC's warm start takes them (resampling with
    # replacement duplicates a third of them: a rank-deficient start on which
    # LM-IES was seen to stall, lambda -> 1e13, for some seeds).
    rows = np.random.default_rng(seeded(2)).choice(
        cold.draws.shape[1], 100, replace=False
    )
    warm = lm_ies(
        prob, n_members=100, seed=seeded(3), max_iter=40, init=cold.draws[0][rows]
    )
    # Same target: the means agree within the posterior spread.
    assert np.all(np.abs(warm.mean() - cold.mean()) < 2 * cold.std() + 1e-3)
    # Cheaper than a cold start: than the mean of two cold runs, one of them
    # with the warm run's own seed (so the seed is not what makes it cheap). A
    # single cold run sometimes stops early: measured over 16 base seeds, cold
    # 800-4100 evaluations (one below 2200), warm 700-2000.
    cold2 = lm_ies(prob, n_members=100, seed=seeded(3), max_iter=40)
    assert warm.n_forward_evals < (cold.n_forward_evals + cold2.n_forward_evals) / 2


def test_init_shape_and_bounds_are_checked():
    case = linear_gaussian_case(horizon=4)
    with pytest.raises(ValueError, match="init must have shape"):
        lm_ies(case.problem, n_members=10, seed=0, init=np.zeros((3, 2)))
    prob = _nonlinear_problem()
    with pytest.raises(ValueError, match="outside the bounds"):
        lm_ies(prob, n_members=10, seed=0, init=np.full((10, 24), 3.0))
