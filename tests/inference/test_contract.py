"""One contract run over every inverse method (check_inverse_method)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest
import torch

from inference import (
    InverseProblem,
    Posterior,
    chees,
    esmda,
    lbfgs,
    lm_ies,
    nelder_mead,
    nuts,
    random_walk,
)

METHODS: dict[str, Callable[..., Posterior]] = {
    "esmda": lambda p, seed: esmda(p, n_members=30, seed=seed),
    "lm_ies": lambda p, seed: lm_ies(p, n_members=30, seed=seed),
    "nuts": lambda p, seed: nuts(p, n_chains=2, n_draws=10, n_warmup=10, seed=seed),
    "chees": lambda p, seed: chees(p, n_chains=8, n_draws=20, n_warmup=30, seed=seed),
    "random_walk": lambda p, seed: random_walk(
        p, n_chains=2, n_draws=100, n_warmup=100, seed=seed
    ),
    "nelder_mead": lambda p, seed: nelder_mead(p, seed=seed, max_evals=500),
    "lbfgs": lambda p, seed: lbfgs(p, seed=seed),
}


def bounded_nonlinear(transform: str = "logit") -> InverseProblem:
    g = np.array([[1.0, 0.5, 0.0], [0.0, 1.0, -0.5], [0.3, 0.0, 1.0], [1.0, 1.0, 1.0]])
    gt = torch.as_tensor(g)
    return InverseProblem(
        forward=lambda x: np.tanh(x) @ g.T,
        observations=[0.4, -0.2, 0.9, 1.5],
        noise_std=0.2,
        prior_mean=[0.0, 0.5, 0.0],
        prior_std=[1.0, 1.0, 0.5],
        lower=[-0.5, 0.0, -np.inf],
        upper=[0.5, np.inf, 0.3],
        torch_forward=lambda x: torch.tanh(x) @ gt.T,
        transform=transform,
    )


def check_inverse_method(
    method: Callable[..., Posterior], problem: InverseProblem
) -> None:
    post = method(problem, 3)
    assert isinstance(post, Posterior)
    assert post.draws.ndim == 3
    assert post.n_params == problem.n_params
    lo, hi = problem.bounds
    assert np.all(np.isfinite(post.draws))
    assert np.all(post.draws >= lo)
    assert np.all(post.draws <= hi)
    assert post.n_forward_evals > 0
    assert post.wall_time_s > 0
    assert post.seed == 3
    np.testing.assert_array_equal(post.observations, problem.d)
    again = method(problem, 3)
    np.testing.assert_array_equal(again.draws, post.draws)
    if post.kind == "optimum":
        assert post.map is not None
    post.to_arviz()


@pytest.mark.parametrize("transform", ["logit", "probit"])
@pytest.mark.parametrize("name", METHODS)
def test_contract(name: str, transform: str) -> None:
    check_inverse_method(METHODS[name], bounded_nonlinear(transform))


def test_seed_type_is_checked() -> None:
    with pytest.raises(TypeError, match="seed"):
        esmda(bounded_nonlinear(), n_members=10, seed=1.5)  # type: ignore[arg-type]
