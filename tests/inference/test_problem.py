"""InverseProblem: validation, transforms, densities, prior sampling."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
from scipy import stats

from inference import InverseProblem
from inference.testing import banana_problem


def identity(x: np.ndarray) -> np.ndarray:
    return x.copy()


def bounded_problem(**kw: object) -> InverseProblem:
    args: dict[str, object] = {
        "forward": identity,
        "observations": [0.5, 1.0, -2.0, 0.0],
        "noise_std": 0.3,
        "prior_mean": [0.0, 1.0, 0.0, 0.0],
        "prior_std": [1.0, 2.0, 1.0, 1.0],
        "lower": [-1.0, 0.0, -np.inf, -np.inf],
        "upper": [2.0, np.inf, 1.0, np.inf],
        "torch_forward": lambda x: x * 1.0,
    }
    args.update(kw)
    return InverseProblem(**args)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"noise_std": None}, "noise_std or noise_cov"),
        ({"noise_cov": np.eye(4)}, "noise_std or noise_cov"),
        ({"noise_std": -1.0}, "noise_std"),
        (
            {"noise_std": None, "noise_cov": np.ones((4, 4))},
            "noise_cov must be positive",
        ),
        ({"noise_std": None, "noise_cov": np.eye(3)}, "noise_cov must have shape"),
        ({"observations": [1.0, np.nan, 0.0, 0.0]}, "observations"),
        ({"prior_std": None}, "prior_std or prior_cov"),
        ({"prior_std": [1.0, 1.0]}, "prior_std"),
        ({"prior_std": None, "prior_cov": -np.eye(4)}, "prior_cov"),
        ({"lower": [3.0, 0.0, 0.0, 0.0]}, r"lower must be < upper.*\[0\]"),
        ({"prior_mean": None, "prior_std": None}, "uniform on the box"),
        ({"lower": [np.nan, 0, 0, 0]}, "NaN"),
        ({"forward": 3}, "forward must be callable"),
    ],
)
def test_invalid_construction_names_the_parameter(kwargs: dict, match: str) -> None:
    with pytest.raises((ValueError, TypeError), match=match):
        bounded_problem(**kwargs)


def test_sizes_and_frozen() -> None:
    pb = bounded_problem()
    assert (pb.n_params, pb.n_obs) == (4, 4)
    with pytest.raises(dataclasses.FrozenInstanceError):
        pb.noise_std = 1.0  # type: ignore[misc]


@pytest.mark.parametrize("transform", ["logit", "probit"])
def test_transform_round_trip_and_bounds(transform: str) -> None:
    pb = bounded_problem(transform=transform)
    rng = np.random.default_rng(0)
    # Within the range where the two-sided map keeps ~1e-9 relative precision.
    scale = 3.0 if transform == "logit" else 1.5
    z = rng.normal(scale=scale, size=(500, 4))
    x = pb.to_bounded(z)
    lo, hi = pb.bounds
    assert np.all(x >= lo)
    assert np.all(x <= hi)
    np.testing.assert_allclose(pb.to_free(x), z, atol=1e-8)
    # Extreme free values saturate at the bound, never beyond it.
    far = pb.to_bounded(np.full((1, 4), 1e3))
    assert np.all(far <= hi)
    assert np.all(far >= lo)


@pytest.mark.parametrize("transform", ["logit", "probit"])
def test_round_trip_near_saturation_of_the_two_sided_map(transform: str) -> None:
    """Up to where the map saturates in double precision (``z`` about 37 for the
    logit, 8.2 for the probit), a point and its round trip agree to the rounding
    of ``x`` amplified by ``1 / (dx/dz)``; beyond it ``x`` is the bound itself
    (clipped, never outside) and ``to_free`` of a bound is +-inf."""
    edge = 36.0 if transform == "logit" else 8.2
    z1 = np.linspace(-edge, edge, 401)
    pb = bounded_problem(transform=transform)
    z = np.zeros((z1.size, 4))
    z[:, 0] = z1  # parameter 0 is two-sided on [-1, 2]
    x = pb.to_bounded(z)
    assert np.all((x[:, 0] > -1.0) & (x[:, 0] < 2.0))
    back = pb.to_free(x)[:, 0]
    dxdz = np.exp(pb.log_det_jacobian(z) - pb.log_det_jacobian(np.zeros((1, 4))))
    dxdz *= 3.0 * (0.25 if transform == "logit" else 1 / np.sqrt(2 * np.pi))
    tol = 4 * np.finfo(float).eps * 2.0 / dxdz + 1e-12
    assert np.all(np.abs(back - z1) <= tol)
    np.testing.assert_allclose(back[np.abs(z1) < 5], z1[np.abs(z1) < 5], atol=1e-9)
    sat = np.zeros((2, 4))
    sat[:, 0] = [-1e3, 1e3]
    xs = pb.to_bounded(sat)
    np.testing.assert_array_equal(xs[:, 0], [-1.0, 2.0])
    np.testing.assert_array_equal(pb.to_free(xs)[:, 0], [-np.inf, np.inf])


def test_probit_is_the_normal_cdf_and_an_unknown_transform_is_named() -> None:
    pb = bounded_problem(transform="probit")
    z = np.random.default_rng(3).normal(size=(50, 4))
    np.testing.assert_allclose(
        pb.to_bounded(z)[:, 0], -1.0 + 3.0 * stats.norm.cdf(z[:, 0]), rtol=1e-13
    )
    # Only two-sided parameters change with the transform.
    np.testing.assert_array_equal(
        pb.to_bounded(z)[:, 1:], bounded_problem().to_bounded(z)[:, 1:]
    )
    with pytest.raises(
        ValueError, match=r"transform must be one of 'logit', 'probit'.*'tanh'"
    ):
        bounded_problem(transform="tanh")
    with pytest.raises(ValueError, match="transform must be one of"):
        bounded_problem(transform=None)


@pytest.mark.parametrize("transform", ["logit", "probit"])
def test_log_jacobian_matches_finite_differences(transform: str) -> None:
    pb = bounded_problem(transform=transform)
    z = np.random.default_rng(1).normal(size=(20, 4))
    h = 1e-6
    numeric = np.zeros(20)
    for i in range(4):
        dz = np.zeros(4)
        dz[i] = h
        deriv = (pb.to_bounded(z + dz)[:, i] - pb.to_bounded(z - dz)[:, i]) / (2 * h)
        numeric += np.log(deriv)
    np.testing.assert_allclose(pb.log_det_jacobian(z), numeric, rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("transform", ["logit", "probit"])
def test_torch_density_equals_numpy_density(transform: str) -> None:
    pb = bounded_problem(
        log_penalty=lambda x: -0.1 * (x**2).sum(-1), transform=transform
    )
    z = np.random.default_rng(2).normal(size=(7, 4))
    ref = pb.log_density_free(z)
    got = pb.torch_log_density_free(torch.as_tensor(z)).numpy()
    np.testing.assert_allclose(got, ref, rtol=1e-10)
    x_t = pb.torch_to_bounded(torch.as_tensor(z)).numpy()
    np.testing.assert_allclose(x_t, pb.to_bounded(z), rtol=1e-12)


def test_full_noise_cov_equals_diagonal_std() -> None:
    a = bounded_problem()
    b = bounded_problem(noise_std=None, noise_cov=0.09 * np.eye(4))
    x = np.random.default_rng(3).normal(size=(5, 4)) * 0.5
    np.testing.assert_allclose(a.log_posterior(x), b.log_posterior(x))


def test_diagonal_noise_keeps_no_dense_factor_and_the_same_numbers() -> None:
    """A kept problem (every CCR-MPC plan holds one) must not carry an
    (n_obs, n_obs) matrix for a diagonal noise; what is computed from the
    factor is the same as from the dense diagonal it replaced."""
    sd = np.linspace(0.1, 2.0, 288)
    pb = InverseProblem(
        forward=lambda x: np.repeat(x, 144, axis=1),
        observations=np.zeros(288),
        noise_std=sd,
        prior_mean=np.zeros(2),
        prior_std=1.0,
    )
    dense = np.diag(sd)
    held = [v for v in vars(pb).values() if isinstance(v, np.ndarray)]
    held += list(pb._consts.values())  # the arrays the formulas read
    assert max(a.size for a in held) < 288**2
    np.testing.assert_array_equal(pb.noise_chol, dense)
    np.testing.assert_array_equal(pb.noise_covariance, dense @ dense.T)
    z = np.random.default_rng(4).standard_normal((50, 288))
    np.testing.assert_array_equal(pb.sample_noise(50, seed=4), z @ dense.T)
    pb.torch_to_bounded(torch.zeros((3, 2), dtype=torch.float64))
    assert all("noise_chol" not in c for c in pb._torch_cache.values())


def test_log_penalty_enters_the_posterior() -> None:
    pen = bounded_problem(log_penalty=lambda x: -2.0 * np.abs(x).sum(-1))
    plain = bounded_problem()
    x = np.array([[0.5, 0.5, 0.5, 0.5]])
    assert pen.log_posterior(x)[0] == pytest.approx(plain.log_posterior(x)[0] - 4.0)


def test_nonfinite_forward_gives_minus_inf_density() -> None:
    pb = bounded_problem(forward=lambda x: np.where(x[:, :1] > 0, np.nan, x))
    lp = pb.log_posterior(np.array([[0.5, 1, 0, 0], [-0.5, 1, 0, 0]]))
    assert lp[0] == -np.inf
    assert np.isfinite(lp[1])


def test_truncated_prior_sampling_matches_scipy() -> None:
    from scipy import stats

    pb = bounded_problem()
    x = pb.sample_prior(20000, seed=4)
    lo, hi = pb.bounds
    assert np.all(x >= lo)
    assert np.all(x <= hi)
    # Parameter 0: N(0, 1) truncated to [-1, 2]; its mean within 4 standard errors.
    ref = stats.truncnorm(-1, 2)
    se = ref.std() / np.sqrt(x.shape[0])
    assert abs(x[:, 0].mean() - ref.mean()) < 4 * se


def test_full_cov_truncated_prior_by_rejection() -> None:
    cov = np.array([[1.0, 0.8], [0.8, 1.0]])
    pb = InverseProblem(
        forward=identity,
        observations=[0.0, 0.0],
        noise_std=1.0,
        prior_mean=[0.0, 0.0],
        prior_cov=cov,
        lower=[0.0, -np.inf],
    )
    x = pb.sample_prior(1000, seed=5)
    assert x.shape == (1000, 2)
    assert np.all(x[:, 0] >= 0)
    assert np.corrcoef(x.T)[0, 1] > 0.4  # correlation survives truncation


def test_uniform_prior_when_only_bounds() -> None:
    pb = InverseProblem(
        forward=identity, observations=[0.0], noise_std=1.0, lower=[1.0], upper=[3.0]
    )
    x = pb.sample_prior(5000, seed=6)
    assert x.min() >= 1
    assert x.max() <= 3
    assert abs(x.mean() - 2.0) < 4 * (2 / np.sqrt(12)) / np.sqrt(5000)
    assert np.all(pb.log_prior(x) == 0.0)


def test_forward_shape_is_checked() -> None:
    pb = bounded_problem(forward=lambda x: x[:, :2])
    with pytest.raises(ValueError, match="forward returned shape"):
        pb.evaluate(np.zeros((3, 4)))


def test_banana_problem_is_valid() -> None:
    pb = banana_problem()
    assert pb.n_params == 2
    assert pb.n_obs == 1
    assert pb.has_bounds
