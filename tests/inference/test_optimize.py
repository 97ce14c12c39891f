"""Nelder-Mead and L-BFGS MAP on problems with a known MAP."""

from __future__ import annotations

import numpy as np
import pytest

from inference import InverseProblem, lbfgs, nelder_mead
from inference.testing import linear_gaussian_case
from tests.inference.problems import scalar_problem


def bounded_linear() -> tuple[InverseProblem, np.ndarray]:
    """MAP known: the unconstrained optimum (1.0, -0.5) lies inside the box for p0,
    and outside it for p1, whose MAP is then its bound -0.2 (separable problem)."""
    import torch

    pb = InverseProblem(
        forward=lambda x: x.copy(),
        observations=[1.0, -0.5],
        noise_std=0.1,
        prior_mean=[0.0, 0.0],
        prior_std=10.0,
        lower=[-2.0, -0.2],
        upper=[2.0, 1.0],
        torch_forward=lambda x: x * torch.ones(2, dtype=x.dtype),
    )
    # Gaussian posterior without bounds: mean = d / (1 + s^2/prior^2)
    shrink = 1 / (1 + 0.1**2 / 10.0**2)
    return pb, np.array([1.0 * shrink, -0.2])


@pytest.mark.parametrize("method", [nelder_mead, lbfgs])
def test_map_of_small_problem(method) -> None:  # type: ignore[no-untyped-def]
    pb, expected = bounded_linear()
    post = method(pb, seed=0)
    assert post.kind == "optimum"
    assert post.draws.shape == (1, 1, 2)
    np.testing.assert_allclose(post.map[0], expected[0], atol=1e-4)
    # The bound is approached from inside, never crossed.
    assert -0.2 <= post.map[1] < -0.2 + 5e-3
    np.testing.assert_array_equal(post.mean(), post.map)


def test_lbfgs_reaches_exact_map_of_192_parameter_problem() -> None:
    case = linear_gaussian_case()
    post = lbfgs(case.problem, seed=0)
    assert post.n_forward_evals < 100
    assert case.relative_error(post.map) < 1e-5


def test_lbfgs_needs_torch_forward() -> None:
    with pytest.raises(ValueError, match="torch_forward"):
        lbfgs(scalar_problem())


def test_nelder_mead_init_prior_uses_seed() -> None:
    pb, _ = bounded_linear()
    a = nelder_mead(pb, seed=1, init="prior", max_evals=30)
    b = nelder_mead(pb, seed=1, init="prior", max_evals=30)
    c = nelder_mead(pb, seed=2, init="prior", max_evals=30)
    np.testing.assert_array_equal(a.map, b.map)
    assert not np.allclose(a.map, c.map)
    assert a.n_forward_evals <= 32
