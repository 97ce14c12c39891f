"""Predictive distribution objects: known answers, identities and invariants."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats

from bayes_ccr.ccr.predictive import (
    GaussianPredictive,
    MixturePredictive,
    mixture_moments,
)
from bayes_ccr.metrics import crps_gaussian, crps_mixture
from tests.seeds import seeded
from tests.tolerance import p_crit, z_crit


def _random_mixture(seed: int, n: int = 7, n_components: int = 3) -> MixturePredictive:
    rng = np.random.default_rng(seed)
    w = rng.dirichlet(np.ones(n_components), size=n)
    m = rng.normal(0.0, 3.0, size=(n, n_components))
    v = rng.uniform(0.05, 2.0, size=(n, n_components))
    return MixturePredictive(w, m, v)


def test_gaussian_known_answers() -> None:
    d = GaussianPredictive([1.0, -2.0], [4.0, 0.25])
    np.testing.assert_allclose(d.std, [2.0, 0.5])
    np.testing.assert_allclose(d.quantile(0.5), [1.0, -2.0])
    np.testing.assert_allclose(
        d.quantile(0.975), [1.0 + 1.959963985 * 2, -2 + 0.979982]
    )
    lo, hi = d.interval(0.9)
    np.testing.assert_allclose(d.cdf(lo), 0.05, atol=1e-12)
    np.testing.assert_allclose(d.cdf(hi), 0.95, atol=1e-12)
    np.testing.assert_allclose(
        d.log_prob([0.0, 0.0]), stats.norm.logpdf([0.0, 0.0], [1, -2], [2, 0.5])
    )
    assert d.quantile([0.1, 0.9]).shape == (2, 2)


def test_mixture_known_moments() -> None:
    d = MixturePredictive([[0.3, 0.7]], [[0.0, 2.0]], [[1.0, 0.5]])
    np.testing.assert_allclose(d.mean, [1.4])
    # Σ w (σ² + (μ - mean)²) = 0.3 (1 + 1.96) + 0.7 (0.5 + 0.36)
    np.testing.assert_allclose(d.var, [0.3 * 2.96 + 0.7 * 0.86])
    g = d.to_gaussian()
    np.testing.assert_allclose(g.mean, d.mean)
    np.testing.assert_allclose(g.var, d.var)


def test_mixture_of_identical_components_equals_the_component() -> None:
    rng = np.random.default_rng(3)
    n, n_components = 6, 4
    mu = rng.normal(size=n)
    var = rng.uniform(0.1, 3.0, size=n)
    w = rng.dirichlet(np.ones(n_components), size=n)
    mix = MixturePredictive(
        w, np.repeat(mu[:, None], n_components, 1), np.repeat(var[:, None], 4, 1)
    )
    g = GaussianPredictive(mu, var)
    y = rng.normal(size=n)
    q = np.array([0.01, 0.2, 0.5, 0.77, 0.999])
    np.testing.assert_allclose(mix.mean, g.mean, atol=1e-12)
    np.testing.assert_allclose(mix.var, g.var, rtol=1e-12)
    np.testing.assert_allclose(mix.std, g.std, rtol=1e-12)
    np.testing.assert_allclose(mix.quantile(q), g.quantile(q), atol=1e-9)
    for a, b in zip(mix.interval(0.8), g.interval(0.8), strict=True):
        np.testing.assert_allclose(a, b, atol=1e-9)
    np.testing.assert_allclose(mix.cdf(y), g.cdf(y), atol=1e-12)
    np.testing.assert_allclose(mix.log_prob(y), g.log_prob(y), atol=1e-12)
    np.testing.assert_allclose(mix.crps(y), g.crps(y), atol=1e-12)
    np.testing.assert_allclose(mix.hard().mean, g.mean)
    np.testing.assert_allclose(mix.hard().var, g.var)
    np.testing.assert_allclose(mix.to_gaussian().var, g.var, rtol=1e-12)
    # Same draws too: the component choice cannot matter.
    s_mix = mix.sample(2000, seed=seeded(5))
    assert s_mix.shape == (2000, n)
    z = z_crit(n)  # one check per row
    np.testing.assert_array_less(np.abs(s_mix.mean(0) - mu), z * np.sqrt(var / 2000))


mixture_params = st.integers(min_value=0, max_value=10_000)


@settings(max_examples=60, deadline=None)
@given(seed=mixture_params, q=st.floats(1e-6, 1 - 1e-6))
def test_mixture_cdf_inverts_quantile(seed: int, q: float) -> None:
    d = _random_mixture(seed)
    x = d.quantile(q)
    np.testing.assert_allclose(d.cdf(x), q, rtol=0, atol=1e-9)


@settings(max_examples=40, deadline=None)
@given(
    seed=mixture_params,
    qs=st.lists(st.floats(1e-4, 1 - 1e-4), min_size=2, max_size=8, unique=True),
)
def test_mixture_quantile_monotone_and_variance_positive(
    seed: int, qs: list[float]
) -> None:
    d = _random_mixture(seed)
    qa = np.sort(np.array(qs))
    x = d.quantile(qa)
    assert x.shape == (qa.size, len(d))
    assert np.all(np.diff(x, axis=0) >= -1e-9)
    assert np.all(d.var > 0)
    assert np.all(d.var >= np.min(d.variances, axis=1) * (1 - 1e-12))


@settings(max_examples=30, deadline=None)
@given(
    spread=st.floats(0.0, 1e3),
    small=st.floats(1e-8, 1.0),
    q=st.floats(1e-9, 1 - 1e-9),
)
def test_quantile_inverts_cdf_on_hard_mixtures(
    spread: float, small: float, q: float
) -> None:
    """Far-apart components and tiny variances: the solver must not stall."""
    d = MixturePredictive(
        [[0.5, 0.5], [1e-6, 1 - 1e-6]],
        [[0.0, spread], [-spread, spread]],
        [[small, 1.0], [small, small]],
    )
    x = d.quantile(q)
    np.testing.assert_allclose(d.cdf(x), q, rtol=0, atol=1e-8)


def test_interval_is_central() -> None:
    d = _random_mixture(11)
    lo, hi = d.interval(0.9)
    np.testing.assert_allclose(d.cdf(lo), 0.05, atol=1e-10)
    np.testing.assert_allclose(d.cdf(hi), 0.95, atol=1e-10)
    assert np.all(lo < d.quantile(0.5))
    assert np.all(hi > d.quantile(0.5))


def test_sample_moments_and_distribution_match() -> None:
    d = _random_mixture(21, n=4)
    n_draws = 40_000
    s = d.sample(n_draws, seed=np.random.default_rng(seeded(8)))
    # Monte Carlo tolerances from the draws themselves; 3 checks per row
    # (mean, variance, KS) share a family-wise false-alarm rate of 1e-3.
    n_checks = 3 * len(d)
    z = z_crit(n_checks)
    np.testing.assert_array_less(
        np.abs(s.mean(0) - d.mean), z * d.std / np.sqrt(n_draws)
    )
    dev2 = (s - d.mean) ** 2
    se_var = dev2.std(0) / np.sqrt(n_draws)
    np.testing.assert_array_less(np.abs(dev2.mean(0) - d.var), z * se_var)
    for i in range(len(d)):
        p = stats.kstest(s[:, i], lambda y, i=i: d[i].cdf(np.asarray(y)[:, None])[:, 0])
        assert p.pvalue > p_crit(n_checks)
    np.testing.assert_array_equal(
        s, d.sample(n_draws, seed=np.random.default_rng(seeded(8)))
    )


def test_sample_negative_control_fails_ks() -> None:
    """A mixture with one weight swapped must be rejected by the same KS check."""
    d = MixturePredictive([[0.2, 0.8]], [[0.0, 3.0]], [[1.0, 1.0]])
    wrong = MixturePredictive([[0.8, 0.2]], [[0.0, 3.0]], [[1.0, 1.0]])
    s = wrong.sample(40_000, seed=1)[:, 0]
    p = stats.kstest(s, lambda y: d.cdf(np.asarray(y)[:, None])[:, 0])
    assert p.pvalue < 1e-3


def test_log_prob_integrates_to_one() -> None:
    for dist in (_random_mixture(4, n=3), GaussianPredictive([0.0, 5.0], [1.0, 0.01])):
        grid = np.linspace(-40, 40, 400_001)
        dens = np.exp(dist.log_prob(np.repeat(grid[:, None], len(dist), 1)))
        np.testing.assert_allclose(np.trapezoid(dens, grid, axis=0), 1.0, atol=1e-6)


def test_crps_equals_metrics() -> None:
    d = _random_mixture(5)
    y = np.random.default_rng(6).normal(size=len(d))
    np.testing.assert_array_equal(
        d.crps(y), crps_mixture(y, d.weights, d.means, d.variances)
    )
    g = d.to_gaussian()
    np.testing.assert_array_equal(g.crps(y), crps_gaussian(y, g.mean, g.std))


def test_hard_picks_argmax() -> None:
    d = MixturePredictive(
        [[0.1, 0.6, 0.3], [0.5, 0.2, 0.3]],
        [[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]],
        [[0.1, 0.2, 0.3], [0.4, 0.5, 0.6]],
    )
    h = d.hard()
    np.testing.assert_array_equal(h.mean, [2.0, 4.0])
    np.testing.assert_array_equal(h.var, [0.2, 0.4])


def test_row_slicing_and_len() -> None:
    d = _random_mixture(9, n=5)
    assert len(d) == 5
    assert len(d[1]) == 1
    assert len(d[-1]) == 1
    assert len(d[1:4]) == 3
    np.testing.assert_array_equal(d[[0, 3]].mean, d.mean[[0, 3]])
    np.testing.assert_array_equal(d[-1].means, d.means[-1:])
    g = d.to_gaussian()
    np.testing.assert_array_equal(g[2].var, g.var[2:3])


def test_equal_weights_is_a_mixture_over_draws() -> None:
    m = np.array([[0.0, 2.0, 4.0]])
    d = MixturePredictive.equal_weights(m, np.ones_like(m))
    np.testing.assert_allclose(d.weights, 1 / 3)
    np.testing.assert_allclose(d.mean, [2.0])
    np.testing.assert_allclose(d.var, [1.0 + 8.0 / 3.0])


def test_mixture_moments_torch_equals_numpy() -> None:
    d = _random_mixture(13)
    mean_t, var_t = mixture_moments(
        torch.as_tensor(d.weights),
        torch.as_tensor(d.means),
        torch.as_tensor(d.variances),
    )
    np.testing.assert_allclose(mean_t.numpy(), d.mean, rtol=1e-14)
    np.testing.assert_allclose(var_t.numpy(), d.var, rtol=1e-12)


@pytest.mark.parametrize(
    ("args", "match"),
    [
        (([[0.5, 0.4]], [[0.0, 1.0]], [[1.0, 1.0]]), "sum to one"),
        (([[1.5, -0.5]], [[0.0, 1.0]], [[1.0, 1.0]]), "non-negative"),
        (([[0.5, 0.5]], [[0.0, 1.0]], [[1.0, 0.0]]), "variances"),
        (([[0.5, 0.5]], [[0.0]], [[1.0, 1.0]]), "means"),
        (([0.5, 0.5], [0.0, 1.0], [1.0, 1.0]), "weights must be 2-D"),
        (([[0.5, 0.5]], [[np.nan, 1.0]], [[1.0, 1.0]]), "means must be finite"),
    ],
)
def test_mixture_bad_input(args: tuple, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        MixturePredictive(*args)


def test_bad_arguments_raise_clear_errors() -> None:
    g = GaussianPredictive([0.0], [1.0])
    with pytest.raises(ValueError, match="var"):
        GaussianPredictive([0.0], [-1.0])
    with pytest.raises(ValueError, match="mean"):
        GaussianPredictive([[0.0]], [[1.0]])
    d = _random_mixture(1)
    for obj in (g, d):
        with pytest.raises(ValueError, match="q must"):
            obj.quantile(1.0)
        with pytest.raises(ValueError, match="level"):
            obj.interval(1.2)
        with pytest.raises(ValueError, match="n_draws"):
            obj.sample(0)
        with pytest.raises(ValueError, match="y must"):
            obj.cdf(np.zeros(len(obj) + 1))
