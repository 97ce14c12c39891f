"""Gauss-Newton Laplace posterior: exactness, the PSIS check, corrections, failures."""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np
import pytest
import torch
from scipy import stats

from inference import InferenceWarning, InverseProblem, NonFiniteForwardWarning
from inference.laplace import laplace
from inference.potential import log_density_and_grad
from inference.testing import banana_problem, linear_gaussian_case, moment_check
from tests.inference.problems import scalar_problem
from tests.inference.test_contract import bounded_nonlinear, check_inverse_method
from tests.seeds import seeded
from tests.tolerance import ALPHA, z_crit


@pytest.mark.parametrize("optimizer", ["lbfgs", "gauss_newton"])
def test_exact_on_192_parameter_linear_gaussian(optimizer: str) -> None:
    """Linear forward, Gaussian prior, no bounds: the Laplace Gaussian is the posterior."""
    case = linear_gaussian_case()
    post = laplace(
        case.problem,
        n_draws=1000,
        seed=seeded(0),
        correction=None,
        optimizer=optimizer,
    )
    np.testing.assert_allclose(
        post.info["mode_free"], case.posterior_mean, rtol=0, atol=1e-8
    )
    np.testing.assert_allclose(
        post.info["cov_free"], case.posterior_cov, rtol=0, atol=1e-8
    )
    np.testing.assert_allclose(post.map, case.posterior_mean, rtol=0, atol=1e-8)
    assert post.info["khat"] < 0.5
    assert post.info["trusted"]
    assert post.info["converged"]
    assert post.info["ess_weights"] > 0.99 * 1000
    assert post.kind == "ensemble"
    check = moment_check(post.draws, case.posterior_mean, case.posterior_std)
    assert check.ok, check.worst


def test_shrunk_hessian_is_caught_negative_control() -> None:
    """H scaled by 4 (proposal_scale 0.5): k-hat flags it and the moments fail."""
    case = linear_gaussian_case()
    with pytest.warns(InferenceWarning, match="k-hat"):
        post = laplace(
            case.problem,
            n_draws=1000,
            seed=seeded(0),
            correction=None,
            proposal_scale=0.5,
        )
    assert post.info["khat"] > post.info["khat_threshold"]
    assert not post.info["trusted"]
    assert post.info["khat_verdict"] == "bad"
    check = moment_check(post.draws, case.posterior_mean, case.posterior_std)
    assert not check.ok


def test_imh_on_linear_gaussian_accepts_almost_everything() -> None:
    """The defensive mixture proposal of an exact Gaussian: ratios at most 1/(1-0.1)."""
    case = linear_gaussian_case()
    post = laplace(case.problem, n_draws=1000, n_chains=4, seed=seeded(1))
    assert post.kind == "mcmc"
    assert post.draws.shape == (4, 250, 192)
    assert post.info["acceptance_rate"] > 0.8
    diag = post.diagnostics()
    assert np.all(diag["r_hat"] < 1.05)
    check = moment_check(post.draws, case.posterior_mean, case.posterior_std)
    assert check.ok, check.worst


# --------------------------------------------------------------- bounded
def bounded_linear(with_vjp: bool = True, transform: str = "logit") -> InverseProblem:
    """Linear forward with every kind of bound, full prior and noise covariances and
    a quadratic penalty: the Gauss-Newton Hessian is the exact one here."""
    rng = np.random.default_rng(5)
    g = rng.normal(size=(5, 4))
    gt = torch.as_tensor(g)
    a = rng.normal(size=(4, 4))
    prior_cov = 0.5 * np.eye(4) + 0.1 * a @ a.T
    b = rng.normal(size=(5, 5))
    noise_cov = 0.2 * np.eye(5) + 0.02 * b @ b.T

    def forward_vjp(x: np.ndarray) -> tuple[np.ndarray, Any]:
        return x @ g.T, lambda cot: np.asarray(cot) @ g

    return InverseProblem(
        forward=lambda x: x @ g.T,
        observations=[0.4, -0.2, 0.9, 1.5, 0.1],
        noise_cov=noise_cov,
        prior_mean=[0.0, 0.5, 0.0, 0.2],
        prior_cov=prior_cov,
        lower=[-0.5, 0.0, -np.inf, -np.inf],
        upper=[0.5, np.inf, 0.3, np.inf],
        torch_forward=lambda x: x @ gt.T,
        forward_vjp=forward_vjp if with_vjp else None,
        log_penalty=lambda x: -0.3 * (x[..., 0] - x[..., 3]) ** 2,
        transform=transform,
    )


def _numerical_hessian(problem: InverseProblem, z: np.ndarray) -> np.ndarray:
    """Central differences of the exact free-space gradient."""
    p, h = z.size, 1e-5
    pts = np.concatenate([z + h * np.eye(p), z - h * np.eye(p)])
    _, grad, bad = log_density_and_grad(problem, pts)
    assert not bad.any()
    hess = -(grad[:p] - grad[p:]) / (2 * h)
    return 0.5 * (hess + hess.T)


@pytest.mark.filterwarnings("ignore::inference.errors.InferenceWarning")
@pytest.mark.parametrize(
    ("jacobian", "transform"),
    [("vjp", "logit"), ("jacfwd", "logit"), ("jacrev", "logit"), ("vjp", "probit")],
)
def test_bounded_hessian_is_exact_at_the_free_space_mode(
    jacobian: str, transform: str
) -> None:
    pb = bounded_linear(transform=transform)
    post = laplace(
        pb, n_draws=1000, seed=seeded(2), correction=None, jacobian=jacobian, tol=1e-20
    )
    z_star = post.info["mode_free"]
    _, grad, _ = log_density_and_grad(pb, z_star[None])
    assert np.max(np.abs(grad)) < 1e-9
    hess = np.linalg.inv(post.info["cov_free"])
    np.testing.assert_allclose(
        hess, _numerical_hessian(pb, z_star), rtol=1e-5, atol=1e-5
    )
    np.testing.assert_array_equal(post.map, pb.to_bounded(z_star))
    assert post.info["jacobian"] == jacobian


@pytest.mark.filterwarnings("ignore::inference.errors.InferenceWarning")
def test_bounded_draws_are_the_free_space_gaussian_mapped_back() -> None:
    pb = bounded_linear()
    n = 4000
    post = laplace(pb, n_draws=n, seed=seeded(3), correction=None)
    x = post.flat_draws()
    lo, hi = pb.bounds
    assert np.all((x >= lo) & (x <= hi))
    z = pb.to_free(x)
    z_star, cov = post.info["mode_free"], post.info["cov_free"]
    # Whitened draws w = L^T (z - z*) with H = L L^T are iid N(0, I).
    w = (z - z_star) @ np.linalg.cholesky(np.linalg.inv(cov))
    p = pb.n_params
    hotelling = n * float(np.sum(w.mean(0) ** 2))
    assert hotelling < stats.chi2.ppf(1 - ALPHA / 2, p)
    # Mean squared radius / p is 1 with sd sqrt(2 / (n p)).
    z_r = (np.mean(np.sum(w**2, 1)) / p - 1) / np.sqrt(2 / (n * p))
    assert abs(z_r) < z_crit(2)


# -------------------------------------------------------- non-Gaussian
def mildly_skewed() -> InverseProblem:
    """Two unbounded parameters, a weakly quadratic forward: Laplace is close, not exact."""

    def fwd(x: Any) -> Any:
        stack = torch.stack if isinstance(x, torch.Tensor) else np.stack
        return stack(
            [x[:, 0] + 0.1 * x[:, 0] ** 2, x[:, 1] + 0.1 * x[:, 0] * x[:, 1]], 1
        )

    return InverseProblem(
        forward=fwd,
        torch_forward=fwd,
        observations=[0.8, -0.5],
        noise_std=0.6,
        prior_mean=[0.0, 0.0],
        prior_std=1.0,
    )


def _quadrature_moments(
    problem: InverseProblem, lo: tuple[float, float], hi: tuple[float, float]
) -> tuple[np.ndarray, np.ndarray]:
    """Posterior means and sds on a fine grid (error far below any MCSE here)."""
    a = np.linspace(lo[0], hi[0], 1601)
    b = np.linspace(lo[1], hi[1], 1201)
    ga, gb = np.meshgrid(a, b, indexing="ij")
    lp = problem.log_posterior(np.stack([ga.ravel(), gb.ravel()], 1)).reshape(ga.shape)
    w = np.exp(lp - lp.max())
    w /= w.sum()
    mean = np.array([(w * ga).sum(), (w * gb).sum()])
    var = np.array([(w * (ga - mean[0]) ** 2).sum(), (w * (gb - mean[1]) ** 2).sum()])
    return mean, np.sqrt(var)


def test_imh_corrects_the_moments_of_a_mildly_skewed_posterior() -> None:
    """Raw Laplace draws miss the quadrature moments; IMH with a good k-hat hits them.

    Over 40 seeds (4000 draws): the raw draws' worst z-score was at least 7.3 (the
    threshold is 3.7), while IMH's was at most 2.6, its k-hat at most 0.28 and its
    smallest bulk ESS 2059.
    """
    pb = mildly_skewed()
    mean, sd = _quadrature_moments(pb, (-8.0, -8.0), (8.0, 8.0))
    raw = laplace(pb, n_draws=4000, seed=seeded(4), correction=None)
    assert not moment_check(raw.draws, mean, sd).ok
    post = laplace(pb, n_draws=4000, n_chains=4, seed=seeded(4), correction="imh")
    assert post.info["khat"] < 0.5
    check = moment_check(post.draws, mean, sd)
    assert check.ok, check.worst
    assert np.min(check.ess_bulk) > 1000  # cannot pass by being too sticky to judge
    assert np.all(post.diagnostics()["r_hat"] < 1.05)
    imp = laplace(pb, n_draws=4000, seed=seeded(5), correction="importance")
    assert imp.kind == "ensemble"
    assert imp.info["ess_weights"] > 1000


def test_banana_is_flagged() -> None:
    """Truncated, two-lobed: the free-space Gaussian is wrong and k-hat says so.

    With 32000 proposals the Pareto fit uses ~540 tail ratios; across 40 seeds at
    16000 proposals k-hat ranged 0.85-1.16 (threshold 0.7), its scatter shrinking
    with the tail size, so the flag holds for any seed.
    """
    pb = banana_problem()
    with pytest.warns(InferenceWarning, match="k-hat"):
        post = laplace(pb, n_draws=32000, seed=seeded(6), correction="importance")
    assert not post.info["trusted"]
    assert post.info["khat"] > 0.7
    # And the raw Gaussian is far from the quadrature moments (~40 MCSE in theta_1),
    # whether or not 4000 draws suffice for its own k-hat to flag it.
    mean, sd = _quadrature_moments(pb, (-8.0, -1.0), (8.0, 2.0))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", InferenceWarning)
        raw = laplace(pb, n_draws=4000, seed=seeded(7), correction=None)
    assert not moment_check(raw.draws, mean, sd).ok


# -------------------------------------------------------------- failures
def nan_region() -> InverseProblem:
    """Gaussian posterior whose forward fails for x0 > 1.2 (about 1 in 8 draws)."""

    def fwd(x: Any) -> Any:
        y = 1.0 * x
        if isinstance(x, torch.Tensor):
            return torch.where(x[:, :1] > 1.2, torch.nan, y)
        return np.where(x[:, :1] > 1.2, np.nan, y)

    return InverseProblem(
        forward=fwd,
        torch_forward=fwd,
        observations=[0.0, 0.0],
        noise_std=1.0,
        prior_mean=[0.0, 0.0],
        prior_std=1.0,
    )


@pytest.mark.parametrize("correction", ["imh", "importance", None])
def test_nonfinite_rows_are_rejected_and_counted(correction: str | None) -> None:
    pb = nan_region()
    if correction is None:
        with pytest.warns(NonFiniteForwardWarning, match="laplace"):
            post = laplace(pb, n_draws=2000, seed=seeded(8), correction=None)
    else:
        post = laplace(pb, n_draws=2000, seed=seeded(8), correction=correction)
    n_bad = post.info["n_nonfinite"]
    # x0 ~ N(0, 1/2) under the Laplace Gaussian: P(x0 > 1.2) = 0.045.
    assert 0 < n_bad < 2000 * 0.2
    x = post.flat_draws()
    assert np.all(np.isfinite(x))
    assert np.all(x[:, 0] <= 1.2)
    if correction is None:
        assert x.shape[0] == 2000 - n_bad


def test_no_gradient_names_gradient_free_methods() -> None:
    pb = scalar_problem()
    with pytest.raises(ValueError, match="random_walk"):
        laplace(pb)


def test_bad_settings_are_named() -> None:
    pb = mildly_skewed()
    with pytest.raises(ValueError, match="n_chains"):
        laplace(pb, n_draws=10, n_chains=3)
    with pytest.raises(ValueError, match="correction"):
        laplace(pb, correction="smc")
    with pytest.raises(ValueError, match="defensive"):
        laplace(pb, defensive=1.5)
    with pytest.raises(ValueError, match="forward_vjp"):
        laplace(pb, jacobian="vjp")


def test_hessian_jitter_fallback_and_clear_error() -> None:
    """Singular H: small diagonal jitter with a warning; indefinite H: a clear error."""
    from inference.gauss_newton import cholesky

    singular = np.array([[1.0, 1.0], [1.0, 1.0]])
    with pytest.warns(InferenceWarning, match="not positive definite"):
        chol, jitter = cholesky(singular, 1e-6, warn=True)
    assert 0 < jitter <= 1e-6
    np.testing.assert_allclose(chol @ chol.T, singular, atol=1e-5)
    with pytest.raises(ValueError, match=r"not positive definite.*max_jitter"):
        cholesky(np.diag([1.0, -0.5]), 1e-6, warn=True)
    with pytest.raises(ValueError, match="not positive definite"):
        cholesky(singular, 0.0, warn=True)


def test_same_seed_same_numbers() -> None:
    pb = mildly_skewed()
    a = laplace(pb, n_draws=400, seed=seeded(9))
    b = laplace(pb, n_draws=400, seed=seeded(9))
    c = laplace(pb, n_draws=400, seed=seeded(9) + 1)
    np.testing.assert_array_equal(a.draws, b.draws)
    assert a.info["khat"] == b.info["khat"]
    assert not np.array_equal(a.draws, c.draws)


@pytest.mark.filterwarnings("ignore::inference.errors.InferenceWarning")
@pytest.mark.parametrize("correction", ["imh", "importance", None])
def test_contract(correction: str | None) -> None:
    check_inverse_method(
        lambda p, seed: laplace(p, n_draws=200, seed=seed, correction=correction),
        bounded_nonlinear(),
    )
