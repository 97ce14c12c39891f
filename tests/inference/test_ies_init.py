"""LM-IES warm start: the same target from a better start, in fewer iterations."""

from __future__ import annotations

import numpy as np
import pytest

from inference import InverseProblem, lm_ies
from inference.testing import linear_gaussian_case


def _nonlinear_problem() -> InverseProblem:
    # A smooth, bounded, nonlinear forward over 24 parameters (like a control
    # trajectory through a saturating actuator), where ensemble linearisation
    # needs several iterations.
    rng = np.random.default_rng(0)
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
    cold = lm_ies(prob, n_members=100, seed=1, max_iter=40)
    rows = np.random.default_rng(2).choice(cold.draws.shape[1], 100)
    warm = lm_ies(prob, n_members=100, seed=3, max_iter=40, init=cold.draws[0][rows])
    assert warm.n_forward_evals < cold.n_forward_evals
    # Same target: the means agree within the posterior spread.
    assert np.all(np.abs(warm.mean() - cold.mean()) < 2 * cold.std() + 1e-3)
    # Negative control: a cold run with a different seed is not what makes it cheap.
    cold2 = lm_ies(prob, n_members=100, seed=3, max_iter=40)
    assert warm.n_forward_evals < cold2.n_forward_evals


def test_init_shape_and_bounds_are_checked():
    case = linear_gaussian_case(horizon=4)
    with pytest.raises(ValueError, match="init must have shape"):
        lm_ies(case.problem, n_members=10, seed=0, init=np.zeros((3, 2)))
    prob = _nonlinear_problem()
    with pytest.raises(ValueError, match="outside the bounds"):
        lm_ies(prob, n_members=10, seed=0, init=np.full((10, 24), 3.0))
