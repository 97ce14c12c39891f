"""Simulation-based calibration on the 2-parameter non-Gaussian (banana) problem.

Positive control: sampling-importance-resampling from many prior draws, a consistent
sampler, must pass. Negative control: the same posterior shrunk to half its spread
around its mean (overconfident) must fail. Then the MCMC samplers, whose SBC p-values
must exceed the Bonferroni threshold and whose 90% bands must cover the truth within
the binomial tolerance of the number of simulations. Ensemble coverage on this
problem is measured and reported (printed), not asserted.

Thresholds (``tests.tolerance``): a family-wise false-alarm rate of 1e-3 per test,
shared by its checks (two parameters' rank tests, their coverages).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np
import pytest

from inference import (
    InverseProblem,
    Posterior,
    SBCResult,
    esmda,
    lm_ies,
    nuts,
    random_walk,
    sbc,
)
from inference.testing import banana_problem
from tests.seeds import seeded
from tests.tolerance import fitted_coverage_sd, p_crit, z_crit

P_RANKS = p_crit(2)  # both parameters' rank tests


def sir(
    problem: InverseProblem,
    rng: np.random.Generator,
    n_prior: int = 4000,
    n_out: int = 400,
) -> Posterior:
    """Sampling-importance-resampling: prior draws weighted by the likelihood."""
    x = problem.sample_prior(n_prior, rng)
    logw = problem.log_likelihood_from_pred(problem.evaluate(x))
    w = np.exp(logw - logw.max())
    idx = rng.choice(n_prior, size=n_out, p=w / w.sum())
    return Posterior(draws=x[idx][None], method="sir", kind="ensemble")


def shrunk(problem: InverseProblem, rng: np.random.Generator) -> Posterior:
    post = sir(problem, rng)
    m = post.mean()
    return Posterior(
        draws=m + 0.5 * (post.draws - m), method="overconfident", kind="ensemble"
    )


def sampler_sbc(
    problem: InverseProblem,
    sampler: Callable[..., Posterior],
    *,
    n_sims: int,
    n_bins: int,
    stacked: bool = False,
    n_chains: int,
    n_draws: int,
) -> SBCResult:
    """SBC of an MCMC sampler, as many warm-up steps as draws, 19 rank draws."""
    return sbc(
        problem,
        lambda p, rng: sampler(
            p, n_chains=n_chains, n_draws=n_draws, n_warmup=n_draws, seed=rng
        ),
        n_sims=n_sims,
        n_rank_draws=19,
        n_bins=n_bins,
        seed=seeded(1),
        stacked=stacked,
    )


@pytest.fixture(scope="module")
def problem() -> InverseProblem:
    return banana_problem()


def test_sbc_positive_control_passes(problem) -> None:  # type: ignore[no-untyped-def]
    res = sbc(problem, sir, n_sims=200, n_rank_draws=19, n_bins=10, seed=seeded(2))
    assert res.min_p_value > P_RANKS
    assert res.ranks.shape == (200, 2)
    assert res.histogram.sum(0).tolist() == [200, 200]


def test_sbc_negative_control_fails(problem) -> None:  # type: ignore[no-untyped-def]
    res = sbc(problem, shrunk, n_sims=200, n_rank_draws=19, n_bins=10, seed=seeded(2))
    assert res.min_p_value < P_RANKS  # fails the positive control's check
    assert np.all(res.coverage[0.9] < 0.9 - z_crit(2) * fitted_coverage_sd(0.9, 200))


def test_sbc_stacked_equals_per_simulation_for_a_blockwise_method(problem) -> None:  # type: ignore[no-untyped-def]
    """Stacking changes only how the method is called: for the prior itself (a method
    that ignores the data, drawn blockwise) ranks are the same uniform statistic."""

    def prior_method(p: InverseProblem, rng: np.random.Generator) -> Posterior:
        return Posterior(
            draws=p.sample_prior(100, rng)[None], method="prior", kind="ensemble"
        )

    res = sbc(
        problem,
        prior_method,
        n_sims=200,
        n_rank_draws=19,
        n_bins=5,
        seed=seeded(3),
        stacked=True,
    )
    assert res.ranks.shape == (200, 2)
    assert res.min_p_value > P_RANKS


@pytest.mark.parametrize("transform", ["logit", "probit"])
def test_stacked_problem_keeps_the_transform(problem, transform) -> None:  # type: ignore[no-untyped-def]
    """The stacked problem's free space is the copies' (it once fell back to the
    logit, so an SBC of a probit sampler tested the logit one)."""
    from inference.sbc import stack_problems

    one = dataclasses.replace(problem, transform=transform)
    data = np.stack([one.observations, one.observations])
    stacked = stack_problems(one, data)
    assert stacked.transform == transform
    x = one.sample_prior(5, np.random.default_rng(seeded(4)))
    np.testing.assert_allclose(
        stacked.to_free(np.tile(x, 2)), np.tile(one.to_free(x), 2), rtol=1e-12
    )


@pytest.mark.slow
def test_random_walk_sbc(problem) -> None:  # type: ignore[no-untyped-def]
    res = sampler_sbc(
        problem, random_walk, n_sims=200, n_bins=10, n_chains=2, n_draws=250
    )
    # Two rank tests and two coverages (200 simulations each).
    assert res.min_p_value > p_crit(4)
    tol = z_crit(4) * fitted_coverage_sd(0.9, 200)
    assert np.all(np.abs(res.coverage[0.9] - 0.9) <= tol), res.coverage[0.9]


@pytest.mark.slow
def test_nuts_sbc_stacked(problem) -> None:  # type: ignore[no-untyped-def]
    """NUTS on all 60 simulations at once (120 parameters): pyro's per-step overhead
    makes 60 separate runs several times slower (see inference.sbc)."""
    res = sampler_sbc(
        problem, nuts, n_sims=60, n_bins=5, stacked=True, n_chains=1, n_draws=200
    )
    assert res.min_p_value > p_crit(3)  # two rank tests and the coverage
    # 90% coverage pooled over both parameters: 120 indicators, two per
    # simulation (correlated at most fully), so n_eff >= 60 simulations.
    tol = z_crit(3) * fitted_coverage_sd(0.9, 60)
    assert abs(float(np.mean(res.coverage[0.9])) - 0.9) <= tol


def test_ensemble_coverage_is_measured(problem, capsys) -> None:  # type: ignore[no-untyped-def]
    out = {}
    for name, fn in {"esmda": esmda, "lm_ies": lm_ies}.items():
        res = sbc(
            problem,
            lambda p, rng, fn=fn: fn(p, n_members=100, seed=rng),
            n_sims=40,
            n_rank_draws=19,
            n_bins=5,
            seed=seeded(4),
        )
        out[name] = res.coverage[0.9]
        # What is asserted is that SBC ran on every simulation (the coverage
        # itself is reported: 40 simulations give a tolerance of about 0.17).
        assert res.ranks.shape == (40, 2)
        assert res.histogram.sum(0).tolist() == [40, 40]
    with capsys.disabled():
        print(
            "\nensemble 90% coverage on the banana problem:",
            {k: v.round(2).tolist() for k, v in out.items()},
        )
