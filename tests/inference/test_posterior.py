"""Posterior summaries, arviz conversion and the NetCDF round trip."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from inference import Posterior, esmda, lm_ies, random_walk
from inference.testing import banana_problem


@pytest.fixture(scope="module")
def mcmc_post() -> Posterior:
    return random_walk(banana_problem(), n_chains=2, n_draws=200, n_warmup=200, seed=0)


def test_shapes_and_bands(mcmc_post: Posterior) -> None:
    assert mcmc_post.draws.shape == (2, 200, 2)
    bands = mcmc_post.bands([0.5, 0.9])
    lo5, hi5 = bands[0.5]
    lo9, hi9 = bands[0.9]
    assert np.all(lo9 <= lo5)
    assert np.all(lo5 <= hi5)
    assert np.all(hi5 <= hi9)
    with pytest.raises(ValueError, match="levels"):
        mcmc_post.bands(1.5)


def test_posterior_predictive_on_request(mcmc_post: Posterior) -> None:
    latent = mcmc_post.posterior_predictive(include_noise=False)
    x = mcmc_post.draws
    np.testing.assert_allclose(latent[..., 0], x[..., 0] + x[..., 1] ** 2)
    noisy = mcmc_post.posterior_predictive(seed=0)
    assert noisy.shape == (2, 200, 1)
    assert not np.allclose(noisy, latent)


def test_diagnostics(mcmc_post: Posterior) -> None:
    diag = mcmc_post.diagnostics()
    assert set(diag) >= {
        "r_hat",
        "ess_bulk",
        "ess_tail",
        "n_forward_evals",
        "wall_time_s",
    }
    assert diag["n_forward_evals"] == 2 * 400 + 2
    ens = esmda(banana_problem(), n_members=50, seed=0).diagnostics()
    assert "r_hat" not in ens
    assert ens["n_forward_evals"] == 50 * 5


def test_to_arviz_groups_names_and_attrs(mcmc_post: Posterior) -> None:
    mcmc_post.posterior_predictive(seed=1)
    idata = mcmc_post.to_arviz()
    assert {
        "posterior",
        "posterior_predictive",
        "observed_data",
        "sample_stats",
    } <= set(idata.groups())
    assert idata.posterior["theta"].dims == ("chain", "draw", "param")
    assert {"lp", "acceptance_rate", "step_size"} <= set(idata.sample_stats.data_vars)
    assert idata.attrs["method"] == "random_walk"
    assert idata.attrs["seed"] == 0
    assert idata.attrs["n_forward_evals"] == mcmc_post.n_forward_evals


def test_netcdf_round_trip(tmp_path: Path) -> None:
    post = lm_ies(banana_problem(), n_members=30, seed=5)
    post.posterior_predictive(seed=0)
    path = post.to_netcdf(tmp_path / "post.nc")
    back = Posterior.from_netcdf(path)
    np.testing.assert_array_equal(back.draws, post.draws)
    np.testing.assert_array_equal(back.predictive, post.predictive)
    np.testing.assert_array_equal(back.observations, post.observations)
    for k, v in post.iterations.items():
        np.testing.assert_array_equal(back.iterations[k], v)
    assert (back.method, back.kind, back.seed, back.n_forward_evals) == (
        "lm_ies",
        "ensemble",
        5,
        post.n_forward_evals,
    )
    assert back.info["stop_reason"] == post.info["stop_reason"]
    assert back.wall_time_s == pytest.approx(post.wall_time_s)


def test_map_round_trip(tmp_path: Path) -> None:
    post = Posterior(
        draws=np.ones((1, 1, 3)), method="x", kind="optimum", map=np.ones(3)
    )
    back = Posterior.from_netcdf(post.to_netcdf(tmp_path / "m.nc"))
    np.testing.assert_array_equal(back.map, post.map)
    assert back.seed is None


def test_bad_draws_shape() -> None:
    with pytest.raises(ValueError, match="draws must have shape"):
        Posterior(draws=np.ones((3, 2)), method="x")
