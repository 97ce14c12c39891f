"""pyro NUTS on the numpy adjoint: the same density as the torch path, sampled."""

from __future__ import annotations

import dataclasses

import numpy as np

from inference import InverseProblem, nuts
from inference.mcmc import _torch_log_density
from inference.testing import moment_check
from tests.inference.problems import small_gaussian
from tests.seeds import seeded


def _problem(with_torch: bool) -> tuple[InverseProblem, np.ndarray, np.ndarray]:
    """The small Gaussian with a numpy adjoint; its exact mean and marginal sds."""
    pb, mean, cov = small_gaussian(vjp=True, torch_forward=with_torch)
    return pb, mean, np.sqrt(np.diag(cov))


def test_adjoint_node_equals_torch_autograd() -> None:
    import torch

    pb, _, _ = _problem(with_torch=True)
    bare = dataclasses.replace(pb, forward_vjp=None)
    for z0 in np.random.default_rng(seeded(5)).normal(size=(4, 3)):
        grads = []
        for problem in (pb, bare):
            z = torch.tensor(z0, dtype=torch.float64, requires_grad=True)
            lp = _torch_log_density(problem)(z)
            lp.backward()
            grads.append((float(lp.detach()), z.grad.numpy().copy()))
        assert np.isclose(grads[0][0], grads[1][0], rtol=1e-12)
        np.testing.assert_allclose(grads[0][1], grads[1][1], rtol=1e-10, atol=1e-12)


def test_nuts_samples_a_problem_with_only_a_numpy_adjoint() -> None:
    pb, mean, sd = _problem(with_torch=False)
    post = nuts(pb, n_chains=2, n_draws=300, n_warmup=150, seed=seeded(0))
    check = moment_check(post.draws, mean, sd)
    assert check.ess_bulk.min() > 100
    assert check.ok, f"worst |z| {check.worst:.2f} > {check.z_crit:.2f}"
    centre = post.draws.mean(axis=(0, 1))
    shrunk = centre + 0.7 * (post.draws - centre)
    assert not moment_check(shrunk, mean, sd).ok


def test_nuts_on_the_adjoint_with_a_log_penalty() -> None:
    """The penalty's autograd runs inside the adjoint node's forward (no-grad mode)."""
    pb, _, _ = _problem(with_torch=False)
    pen = dataclasses.replace(pb, log_penalty=lambda x: -0.5 * (x**2).sum(-1))
    post = nuts(pen, n_chains=1, n_draws=20, n_warmup=20, seed=seeded(1))
    lp = pen.log_density_free(pen.to_free(post.flat_draws()))
    np.testing.assert_allclose(post.sample_stats["lp"][0], lp, rtol=1e-10)
