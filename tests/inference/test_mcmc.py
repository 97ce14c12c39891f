"""NUTS and the adaptive-Metropolis sampler."""

from __future__ import annotations

import numpy as np
import pytest

from inference import InverseProblem, lbfgs, nuts, random_walk
from inference.testing import linear_gaussian_case
from tests.inference.problems import (
    assert_recovers_linear_gaussian,
    scalar_problem,
    small_gaussian,
)
from tests.seeds import seeded


def test_random_walk_recovers_small_gaussian_posterior() -> None:
    pb, mean, cov = small_gaussian(seeded(21), torch_forward=True)
    post = random_walk(pb, n_chains=4, n_draws=2000, n_warmup=1000, seed=seeded(0))
    diag = post.diagnostics()
    ess = diag["ess_bulk"]
    sd = np.sqrt(np.diag(cov))
    # Mean within 4 Monte Carlo standard errors; std within 4 of its own (6
    # checks: 4 is above their Bonferroni threshold at 1e-3, 3.76).
    assert np.all(np.abs(post.mean() - mean) < 4 * sd / np.sqrt(ess))
    assert np.all(np.abs(post.std() / sd - 1) < 4 / np.sqrt(2 * ess))
    assert np.all(diag["r_hat"] < 1.05)
    assert 0.1 < post.sample_stats["acceptance_rate"].mean() < 0.5
    # Negative control: the same draws shrunk by 20 % about their mean fail.
    centre = post.draws.mean(axis=(0, 1))
    shrunk = centre + 0.8 * (post.draws - centre)
    std = shrunk.reshape(-1, 3).std(axis=0)
    assert not np.all(np.abs(std / sd - 1) < 4 / np.sqrt(2 * ess))


def test_nuts_small_gaussian_and_stats_names() -> None:
    pb, mean, cov = small_gaussian(seeded(21), torch_forward=True)
    post = nuts(pb, n_chains=2, n_draws=100, n_warmup=60, seed=seeded(0))
    ess = post.diagnostics()["ess_bulk"]
    sd = np.sqrt(np.diag(cov))
    assert np.all(np.abs(post.mean() - mean) < 4 * sd / np.sqrt(ess))
    assert set(post.sample_stats) >= {
        "lp",
        "acceptance_rate",
        "diverging",
        "step_size",
        "tree_depth",
    }
    assert post.sample_stats["diverging"].dtype == bool
    assert post.n_forward_evals > 320


def test_nuts_needs_torch_forward() -> None:
    with pytest.raises(ValueError, match="torch_forward"):
        nuts(scalar_problem(), seed=0)


def test_nuts_restores_global_rng_state() -> None:  # the legacy global RNG on purpose
    import torch

    pb, _, _ = small_gaussian(seeded(21), torch_forward=True)
    np.random.seed(123)  # noqa: NPY002
    torch.manual_seed(123)
    nuts(pb, n_chains=1, n_draws=5, n_warmup=5, seed=0)
    after = (np.random.random(), torch.rand(1).item())  # noqa: NPY002
    np.random.seed(123)  # noqa: NPY002
    torch.manual_seed(123)
    assert after == (np.random.random(), torch.rand(1).item())  # noqa: NPY002


def test_random_walk_rejects_nonfinite_region() -> None:
    """Proposals where the forward is NaN have zero density and are never accepted."""

    def forward(x: np.ndarray) -> np.ndarray:
        y = x.copy()
        y[x[:, 0] > 0.5] = np.nan
        return y

    pb = InverseProblem(
        forward=forward,
        observations=[0.0],
        noise_std=1.0,
        prior_mean=[0.0],
        prior_std=1.0,
    )
    post = random_walk(pb, n_chains=2, n_draws=500, n_warmup=300, seed=1, init=[0.0])
    assert post.draws.max() <= 0.5
    assert post.info["n_nonfinite"] > 0


def test_nuts_never_moves_where_the_forward_is_nan() -> None:
    import torch

    def tf(x: torch.Tensor) -> torch.Tensor:
        return torch.where(x > 0.5, torch.full_like(x, float("nan")), x)

    pb = InverseProblem(
        forward=lambda x: np.where(x > 0.5, np.nan, x),
        observations=[0.0],
        noise_std=1.0,
        prior_mean=[0.0],
        prior_std=1.0,
        torch_forward=tf,
    )
    post = nuts(pb, n_chains=1, n_draws=150, n_warmup=100, seed=2, init=[0.0])
    assert post.draws.max() <= 0.5
    assert np.isfinite(post.sample_stats["lp"]).all()
    assert post.draws.max() > 0.0  # it did explore up to the edge
    # Trajectories that ran into the NaN region ended as divergent leaves.
    assert post.sample_stats["diverging"].any()


def test_nuts_stats_agree_with_the_draws() -> None:
    """lp is the free-space density at each draw; a draw that stayed is not accepted."""
    pb, _, _ = small_gaussian(seeded(21), torch_forward=True)
    post = nuts(pb, n_chains=2, n_draws=50, n_warmup=50, seed=seeded(3))
    lp = pb.log_density_free(pb.to_free(post.flat_draws()))
    np.testing.assert_allclose(post.sample_stats["lp"].reshape(-1), lp, rtol=1e-10)
    stayed = np.all(post.draws[:, 1:] == post.draws[:, :-1], axis=2)
    assert np.all(post.sample_stats["acceptance_rate"][:, 1:][stayed] == 0.0)
    assert np.all(post.sample_stats["acceptance_rate"][:, 1:][~stayed] == 1.0)


@pytest.mark.slow
def test_nuts_192_parameter_linear_gaussian() -> None:
    """NUTS recovers the 192-parameter Gaussian posterior, for any seed.

    Each mean and sd is compared with the exact one in units of its own Monte
    Carlo standard error (measured from the draws), with a Bonferroni threshold
    over all 384 scores at a family-wise rate of 1e-3 (|z| < 4.2): a fixed ratio
    window such as [0.85, 1.15] sits at about 3 sigma of the worst of 192
    parameters, which is how this test once failed on a fresh machine. The
    relative error of the mean is bounded by what its MCSEs allow (its square
    is a sum of 192 squared errors, so 1.5x its expectation is far out in the
    chi-square tail). The negative control, the same draws shrunk by 15 % about
    their mean, must fail the same check.
    """
    case = linear_gaussian_case()
    start = lbfgs(case.problem, seed=0).map
    post = nuts(
        case.problem, n_chains=4, n_draws=150, n_warmup=100, seed=seeded(0), init=start
    )
    # Enough draws that the tolerances are tight (sd MCSE about 3 %).
    assert_recovers_linear_gaussian(post, case, min_ess=200)
