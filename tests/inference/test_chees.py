"""ChEES-HMC (inference.chees) and nested R-hat (inference.diagnostics).

Moments are checked against exact answers in units of the draws' own Monte Carlo
standard errors with a Bonferroni threshold (``inference.testing.moment_check``),
with a minimum ESS so that a sticky sampler cannot pass on huge MCSEs, and a
shrunk copy of the same draws as the negative control. SBC of the banana problem
runs once on the stacked product of its simulations (``inference.sbc``).
"""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np
import pytest
from scipy import stats

from inference import (
    InverseProblem,
    NonFiniteForwardWarning,
    Posterior,
    chees,
    nested_rhat,
    sbc,
)
from inference.diagnostics import rank_rhat
from inference.testing import banana_problem, linear_gaussian_case, moment_check
from tests.inference.problems import (
    assert_recovers_linear_gaussian,
    scalar_problem,
    small_gaussian,
)
from tests.seeds import seeded


def _shrunk(draws: np.ndarray, factor: float = 0.85) -> np.ndarray:
    centre = draws.mean(axis=(0, 1))
    return centre + factor * (draws - centre)


def _banana_vjp(x: np.ndarray):  # type: ignore[no-untyped-def]
    y = (x[:, 0] + x[:, 1] ** 2)[:, None]
    return y, lambda c: c * np.stack([np.ones(len(x)), 2 * x[:, 1]], axis=1)


def banana_moments() -> tuple[np.ndarray, np.ndarray]:
    """Exact posterior means and sds of ``banana_problem()``.

    Given theta_1, theta_0 is Gaussian (prior N(0, 1), datum 1 - theta_1^2 with
    noise 0.5): N(0.8 (1 - theta_1^2), 0.2); theta_1's marginal is its truncated
    prior times N(1 - theta_1^2; 0, 1.25), integrated on a fine grid.
    """
    t1 = np.linspace(-1.0, 2.0, 200_001)
    w = stats.norm.pdf(t1, 0.5, 1.0) * stats.norm.pdf(1 - t1**2, 0.0, np.sqrt(1.25))
    w /= w.sum()
    m0 = 0.8 * (1 - t1**2)
    mean = np.array([w @ m0, w @ t1])
    var = np.array([0.2 + w @ m0**2 - mean[0] ** 2, w @ t1**2 - mean[1] ** 2])
    return mean, np.sqrt(var)


# ------------------------------------------------------------- posteriors
def test_small_correlated_gaussian() -> None:
    pb, mean, cov = small_gaussian(vjp=True)
    post = chees(pb, n_chains=32, n_draws=200, n_warmup=200, seed=seeded(0))
    sd = np.sqrt(np.diag(cov))
    check = moment_check(post.draws, mean, sd)
    assert check.ess_bulk.min() > 500
    assert check.ok, f"worst |z| {check.worst:.2f} > {check.z_crit:.2f}"
    assert not moment_check(_shrunk(post.draws), mean, sd).ok
    assert post.kind == "mcmc"
    assert post.method == "chees"
    assert post.draws.shape == (32, 200, 3)
    assert set(post.sample_stats) >= {
        "lp",
        "acceptance_rate",
        "diverging",
        "step_size",
        "n_steps",
    }
    assert post.sample_stats["diverging"].dtype == bool
    info = post.info
    assert info["gradient"] == "vjp"
    assert info["init"] == "lm_ies"
    assert info["metric"] == "dense"  # 32 chains >= 10 x 3 parameters
    # One gradient per chain per leapfrog step, plus the starting ensemble.
    n_leapfrog = post.sample_stats["n_steps"][0].sum()
    assert info["n_grad_evals"] >= 32 * n_leapfrog
    assert post.n_forward_evals == info["n_grad_evals"] + info["n_init_forward_evals"]
    diag = post.diagnostics()
    assert diag["nested_r_hat"].shape == (3,)
    assert len(post.iterations["trajectory_length"]) == 200
    post.to_arviz()


def test_192_parameter_linear_gaussian() -> None:
    """The 192-parameter posterior, for any seed (as the NUTS test, test_mcmc.py).

    With the numpy adjoint of ``x @ G.T`` (the torch route gives the same
    gradients, test_potential.py, at several times the cost). 64 chains start at
    an LM-IES ensemble; the metric is diagonal from it, then dense from the
    pooled warm-up chains (3840 > 10 x 192 points in the last window).
    """
    case = linear_gaussian_case()
    g = case.G
    problem = dataclasses.replace(
        case.problem, forward_vjp=lambda x: (x @ g.T, lambda c: c @ g)
    )
    post = chees(problem, n_chains=64, n_draws=200, n_warmup=200, seed=seeded(0))
    assert post.info["gradient"] == "vjp"
    assert post.info["metric"] == "dense"
    assert_recovers_linear_gaussian(post, case, min_ess=1000)
    assert post.diagnostics()["nested_r_hat"].max() < 1.05


def test_bounded_banana() -> None:
    """Curved, two-lobed, bounded: the exact moments by quadrature (torch route)."""
    problem = banana_problem()
    post = chees(problem, n_chains=32, n_draws=300, n_warmup=200, seed=seeded(1))
    mean, sd = banana_moments()
    check = moment_check(post.draws, mean, sd)
    assert check.ess_bulk.min() > 300
    assert check.ok, f"worst |z| {check.worst:.2f} > {check.z_crit:.2f}"
    assert not moment_check(_shrunk(post.draws), mean, sd).ok
    lo, hi = problem.bounds
    assert np.all((post.draws >= lo) & (post.draws <= hi))
    assert post.info["gradient"] == "torch"
    # Both lobes of theta_1 (+- sqrt(1 - theta_0)) are visited by most chains.
    frac_neg = (post.draws[..., 1] < 0).mean(axis=1)
    assert np.mean((frac_neg > 0) & (frac_neg < 1)) > 0.5


def _against_a_bound(transform: str) -> tuple[InverseProblem, np.ndarray, np.ndarray]:
    """Uniform prior on [0, 1]^2, identity forward: the posterior is a product of
    normals truncated to the box, with density far from zero at the bounds (most
    mass within 0.2 of 0 for the first parameter, half beyond 1 cut off for the
    second), the case where the two transforms shape free space differently."""
    m, s = np.array([0.05, 0.9]), np.array([0.2, 0.3])
    pb = InverseProblem(
        forward=lambda x: x.copy(),
        observations=m,
        noise_std=s,
        lower=[0.0, 0.0],
        upper=[1.0, 1.0],
        forward_vjp=lambda x: (x.copy(), lambda c: c),
        transform=transform,
    )
    exact = stats.truncnorm((0.0 - m) / s, (1.0 - m) / s, loc=m, scale=s)
    return pb, exact.mean(), exact.std()


@pytest.mark.parametrize("transform", ["logit", "probit"])
def test_logit_and_probit_target_the_same_posterior(transform: str) -> None:
    """The probit is another parametrisation of the same posterior over ``x``:
    both give the exact truncated-normal moments; the shrunk draws fail."""
    pb, mean, sd = _against_a_bound(transform)
    seed = seeded(3 if transform == "logit" else 4)
    post = chees(pb, n_chains=32, n_draws=200, n_warmup=150, seed=seed)
    check = moment_check(post.draws, mean, sd)
    assert check.ess_bulk.min() > 300
    assert check.ok, f"worst |z| {check.worst:.2f} > {check.z_crit:.2f}"
    assert not moment_check(_shrunk(post.draws), mean, sd).ok
    assert np.all((post.draws >= 0.0) & (post.draws <= 1.0))


def test_nan_region_is_rejected_by_index_and_counted() -> None:
    """Where the forward is NaN the density is zero: the posterior is truncated."""

    def forward(x: np.ndarray) -> np.ndarray:
        return np.where(x > 0.5, np.nan, x)

    pb = InverseProblem(
        forward=forward,
        observations=[0.0],
        noise_std=1.0,
        prior_mean=[0.0],
        prior_std=1.0,
        forward_vjp=lambda x: (forward(x), lambda c: c),
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", NonFiniteForwardWarning)  # from lm_ies
        post = chees(pb, n_chains=16, n_draws=300, n_warmup=150, seed=seeded(2))
    assert post.draws.max() <= 0.5
    flags = post.sample_stats["nonfinite"]
    assert post.info["n_nonfinite"] >= flags.sum() > 0
    assert np.all(post.sample_stats["acceptance_rate"][flags] == 0)
    # A rejected proposal leaves its chain where it was.
    c, k = np.nonzero(flags[:, 1:])
    np.testing.assert_array_equal(post.draws[c, k + 1], post.draws[c, k])
    assert np.isfinite(post.sample_stats["lp"]).all()
    s = np.sqrt(0.5)  # posterior N(0, 1/2) truncated at 0.5
    exact = stats.truncnorm(-np.inf, 0.5 / s, scale=s)
    check = moment_check(post.draws, [exact.mean()], [exact.std()])
    assert check.ess_bulk.min() > 300
    assert check.ok, f"worst |z| {check.worst:.2f} > {check.z_crit:.2f}"


def test_no_gradient_is_a_clear_error() -> None:
    pb = scalar_problem()
    with pytest.raises(ValueError, match="random_walk, lm_ies or esmda"):
        chees(pb, seed=0)


def test_stop_rule_ends_sampling_once_converged() -> None:
    """With ``stop_rhat`` the run ends at the first check that passes: the kept
    draws then meet the rule, a multiple of ``stop_every`` of them, and the
    draws before the stop are those of the run without the rule (same seed)."""
    pb, mean, cov = small_gaussian(vjp=True)
    kw = {"n_chains": 16, "n_warmup": 100, "seed": seeded(6)}
    full = chees(pb, n_draws=400, **kw)
    post = chees(pb, n_draws=400, stop_rhat=1.01, stop_ess=400, stop_every=20, **kw)
    n = post.n_draws
    assert post.info["stopped_early"]
    assert n % 20 == 0
    assert n < 400
    diag = post.diagnostics()
    assert diag["r_hat"].max() < 1.01
    assert diag["ess_bulk"].min() >= 400
    np.testing.assert_array_equal(post.draws, full.draws[:, :n])
    assert post.sample_stats["lp"].shape == (16, n)
    check = moment_check(post.draws, mean, np.sqrt(np.diag(cov)))
    assert check.ok, f"worst |z| {check.worst:.2f} > {check.z_crit:.2f}"
    with pytest.raises(ValueError, match="stop_rhat"):
        chees(pb, n_draws=10, stop_rhat=0.9, **kw)


def test_same_seed_same_numbers() -> None:
    pb, _, _ = small_gaussian(vjp=True)
    run = lambda s: chees(pb, n_chains=8, n_draws=20, n_warmup=30, seed=s)  # noqa: E731
    a, b, c = run(5), run(5), run(6)
    np.testing.assert_array_equal(a.draws, b.draws)
    np.testing.assert_array_equal(
        a.sample_stats["step_size"], b.sample_stats["step_size"]
    )
    assert a.seed == 5
    assert not np.array_equal(a.draws, c.draws)


def test_starting_points_and_superchains() -> None:
    pb, mean, cov = small_gaussian(vjp=True)
    kw = {"n_draws": 10, "n_warmup": 20, "seed": 0}
    starts = np.repeat(mean[None] + np.eye(3)[[0, 1]] * 0.1, 4, axis=0)  # 2 x 4
    post = chees(pb, n_chains=8, init=starts, n_superchains=2, **kw)
    assert post.info["n_superchains"] == 2
    assert post.info["init"] == "array"
    with pytest.raises(ValueError, match="same point"):
        chees(pb, n_chains=8, init=starts, n_superchains=1, **kw)
    with pytest.raises(ValueError, match="must divide"):
        chees(pb, n_chains=8, n_superchains=3, **kw)
    one = chees(pb, n_chains=8, init=mean, init_cov=np.diag(cov), **kw)
    assert one.info["n_superchains"] == 1
    assert "nested_r_hat" not in one.diagnostics()
    dense = chees(pb, n_chains=8, init=mean, init_cov=cov, adapt_mass=False, **kw)
    assert dense.info["metric"] == "dense"
    with pytest.raises(ValueError, match="init_cov"):
        chees(pb, n_chains=8, init=mean, init_cov=np.ones(2), **kw)
    prev = Posterior(draws=post.draws, method="x")
    again = chees(pb, n_chains=8, init=prev, **kw)
    assert again.info["init"] == "posterior"
    assert again.info["n_superchains"] == 2
    with pytest.raises(ValueError, match="n_chains"):
        chees(pb, n_chains=1, **kw)


# ------------------------------------------------------------ nested R-hat
def test_nested_rhat_of_well_mixed_chains_is_near_one() -> None:
    """iid draws: B_ν / W_ν is (1 / (M N)) chi2(K - 1) / (K - 1) in distribution
    (superchain means of M N draws against a unit within-superchain variance),
    so nR-hat stays below sqrt(1 + q / (M N)), q that quantile at rate 1e-3 / 4."""
    k, m, n, p = 16, 4, 50, 4
    x = np.random.default_rng(seeded(3)).standard_normal((k * m, n, p))
    nr = nested_rhat(x, k)
    assert nr.shape == (p,)
    q = stats.chi2.ppf(1 - 1e-3 / p, k - 1) / (k - 1)
    assert np.all(nr < np.sqrt(1 + q / (m * n)))
    assert np.all(nr >= 1.0)


def test_nested_rhat_flags_stuck_superchains() -> None:
    k, m, n = 8, 4, 50
    x = np.random.default_rng(seeded(4)).standard_normal((k * m, n))
    stuck = x + np.repeat(np.arange(k), m)[:, None]  # each superchain in its own mode
    assert nested_rhat(stuck, k) > 2.0
    # The same chains regrouped so that every superchain holds every mode: ~1.
    mixed = stuck.reshape(k, m, n).transpose(1, 0, 2).reshape(k * m, n)
    assert nested_rhat(mixed, m) < nested_rhat(stuck, k)


def test_nested_rhat_by_hand() -> None:
    """2 superchains x 2 chains x 2 draws, Margossian et al. Eqns 15-19."""
    x = np.array([[0.0, 2.0], [2.0, 4.0], [5.0, 7.0], [7.0, 9.0]])
    # chain means 1, 3, 6, 8; superchain means 2, 7; overall 4.5
    b_nu = ((2 - 4.5) ** 2 + (7 - 4.5) ** 2) / 1
    b_tilde = 2.0  # var(1, 3) = var(6, 8) = 2
    w_tilde = 2.0  # every chain's variance
    expect = np.sqrt(1 + b_nu / (b_tilde + w_tilde))
    assert nested_rhat(x, 2) == pytest.approx(expect)
    with pytest.raises(ValueError, match="divide"):
        nested_rhat(x, 3)
    with pytest.raises(ValueError, match=">= 2"):
        nested_rhat(x, 1)


@pytest.mark.parametrize("n_draws", [4, 57, 220])
def test_rank_rhat_equals_arviz(n_draws: int) -> None:
    """The stop rule's vectorised R-hat is arviz's, bulk and tail, with ties
    (rejections repeat a state), odd draw counts and one chain stuck apart."""
    import arviz as az

    rng = np.random.default_rng(seeded(5))
    x = rng.standard_t(3, size=(16, n_draws, 6))
    x[:, n_draws // 3 : n_draws // 2] = x[:, n_draws // 3 - 1 : n_draws // 3]
    x[3, :, 0] += 10.0  # bulk R-hat large on parameter 0
    x[5, :, 1] *= 20.0  # same median, wider: the tail R-hat is the larger one
    x[:, :, 2] = np.round(x[:, :, 2])  # heavy ties across chains
    ours = rank_rhat(x)
    theirs = np.array([float(az.rhat(x[:, :, j])) for j in range(x.shape[2])])
    np.testing.assert_allclose(ours, theirs, rtol=1e-12)
    assert ours[0] > 1.05
    assert ours[1] > 1.05


def test_rank_rhat_nan_and_bad_shape() -> None:
    x = np.random.default_rng(seeded(6)).standard_normal((4, 20, 3))
    x[1, 7, 2] = np.nan
    out = rank_rhat(x)
    assert np.isnan(out[2])
    assert np.all(np.isfinite(out[:2]))
    with pytest.raises(ValueError, match="n_chains >= 2"):
        rank_rhat(x[:1])
    with pytest.raises(ValueError, match="n_draws >= 4"):
        rank_rhat(x[:, :3])


# -------------------------------------------------------------------- SBC
N_SIMS = 100


def test_banana_sbc_stacked(capsys) -> None:  # type: ignore[no-untyped-def]
    """Calibration of ChEES on the banana problem; shrunk draws must fail.

    One run on the product of 100 simulations (200 parameters). Pooled over both
    parameters the band coverage is a mean of 200 indicators, correlated at most
    fully within a simulation (n_eff >= 100): tolerance z sqrt(l (1 - l) / 100).
    Four checks (two levels, two rank tests) share a family-wise false-alarm rate
    of 1e-3 (Bonferroni): z for 1e-3 / 4 two-sided, rank p-values above 1e-3 / 4.
    """
    problem = dataclasses.replace(banana_problem(), forward_vjp=_banana_vjp)
    cache: dict[bytes, Posterior] = {}

    def method(p: InverseProblem, rng: np.random.Generator) -> Posterior:
        key = p.d.tobytes()
        if key not in cache:
            cache[key] = chees(p, n_chains=32, n_draws=100, n_warmup=200, seed=rng)
        return cache[key]

    def shrunk(p: InverseProblem, rng: np.random.Generator) -> Posterior:
        post = method(p, rng)
        blocks = post.draws.reshape(post.n_chains, post.n_draws, N_SIMS, 2)
        centre = blocks.mean(axis=(0, 1))
        draws = (centre + 0.5 * (blocks - centre)).reshape(post.draws.shape)
        return Posterior(draws=draws, method="overconfident")

    kw = {"n_sims": N_SIMS, "n_rank_draws": 19, "n_bins": 5, "stacked": True}
    res = sbc(problem, method, seed=seeded(5), **kw)
    bad = sbc(problem, shrunk, seed=seeded(5), **kw)
    z, p_min = stats.norm.ppf(1 - 1e-3 / 8), 1e-3 / 4

    def passes(r) -> bool:  # type: ignore[no-untyped-def]
        return (
            all(
                abs(float(np.mean(r.coverage[lv])) - lv)
                <= z * np.sqrt(lv * (1 - lv) / N_SIMS)
                for lv in (0.5, 0.9)
            )
            and r.min_p_value > p_min
        )

    with capsys.disabled():
        for name, r in (("chees", res), ("shrunk", bad)):
            print(
                f"\nbanana SBC {name}: 50 % coverage {r.coverage[0.5].round(2)}, "
                f"90 % {r.coverage[0.9].round(2)}, rank p {r.p_values.round(3)}"
            )
    assert passes(res)
    assert not passes(bad)
