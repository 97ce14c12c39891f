"""The batched free-space log density and gradient (inference.potential).

The numpy-adjoint route (``forward_vjp``) is checked against the torch route
(autograd of ``torch_log_density_free``) and both against central finite
differences of ``log_density_free``, on bounded and unbounded problems, Gaussian
and uniform-box priors, diagonal and full noise, with and without a log-penalty.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from inference import InverseProblem, log_density_and_grad
from inference.testing import banana_problem, linear_gaussian_case
from tests.inference.problems import scalar_problem


def _linear_vjp(g: np.ndarray):  # type: ignore[no-untyped-def]
    return lambda x: (x @ g.T, lambda cot: cot @ g)


def _banana_vjp(x: np.ndarray):  # type: ignore[no-untyped-def]
    y = (x[:, 0] + x[:, 1] ** 2)[:, None]
    return y, lambda cot: cot * np.stack([np.ones(len(x)), 2 * x[:, 1]], axis=1)


def _tanh_problem(**kw) -> InverseProblem:  # type: ignore[no-untyped-def]
    """Two-sided, lower-only, upper-only and free parameters; tanh forward."""
    g = np.array([[1.0, 0.5, 0.0, 0.2], [0.0, 1.0, -0.5, 0.1], [0.3, 0.0, 1.0, -0.4]])
    gt = torch.as_tensor(g)

    def vjp(x: np.ndarray):  # type: ignore[no-untyped-def]
        t = np.tanh(x)
        return t @ g.T, lambda cot: (cot @ g) * (1 - t**2)

    args = {
        "forward": lambda x: np.tanh(x) @ g.T,
        "observations": [0.4, -0.2, 0.9],
        "noise_std": 0.3,
        "prior_mean": [0.0, 0.5, 0.0, 0.1],
        "prior_std": [1.0, 1.0, 0.5, 2.0],
        "lower": [-0.5, 0.0, -np.inf, -np.inf],
        "upper": [0.5, np.inf, 0.3, np.inf],
        "torch_forward": lambda x: torch.tanh(x) @ gt.T,
        "forward_vjp": vjp,
    }
    args.update(kw)
    return InverseProblem(**args)


def _full_cov(n: int, seed: int) -> np.ndarray:
    a = np.random.default_rng(seed).normal(size=(n, n))
    return a @ a.T / n + 0.5 * np.eye(n)


def _cases() -> dict[str, InverseProblem]:
    lin = linear_gaussian_case(horizon=6, n_controls=2)
    lin_p = dataclasses.replace(lin.problem, forward_vjp=_linear_vjp(lin.G))
    ban = dataclasses.replace(banana_problem(), forward_vjp=_banana_vjp)
    return {
        "linear, Gaussian prior, diagonal noise": lin_p,
        "linear, full prior and noise covariances": dataclasses.replace(
            lin_p,
            noise_std=None,
            noise_cov=0.25 * _full_cov(lin_p.n_obs, 1),
            prior_std=None,
            prior_cov=_full_cov(lin_p.n_params, 2),
        ),
        "banana, truncated Gaussian": ban,
        "banana, uniform box prior": dataclasses.replace(
            ban, prior_mean=None, prior_std=None, lower=[-3.0, -1.0], upper=[3.0, 2.0]
        ),
        "tanh, all bound kinds": _tanh_problem(),
        "tanh, all bound kinds, probit": _tanh_problem(transform="probit"),
        "banana, uniform box prior, probit": dataclasses.replace(
            ban,
            prior_mean=None,
            prior_std=None,
            lower=[-3.0, -1.0],
            upper=[3.0, 2.0],
            transform="probit",
        ),
        "tanh, full noise and a log-penalty": _tanh_problem(
            noise_std=None,
            noise_cov=0.09 * _full_cov(3, 3),
            log_penalty=lambda x: -0.3 * (x**2).sum(-1) + 0.1 * x[:, 0],
        ),
    }


CASES = _cases()


def _points(problem: InverseProblem, n: int, seed: int) -> np.ndarray:
    x = problem.sample_prior(n, np.random.default_rng(seed))
    lo, hi = problem.bounds
    span = np.where(np.isfinite(hi - lo), hi - lo, 1.0)
    return problem.to_free(np.clip(x, lo + 0.02 * span, hi - 0.02 * span))


def _finite_difference(problem: InverseProblem, z: np.ndarray, h: float = 1e-5):  # type: ignore[no-untyped-def]
    out = np.empty_like(z)
    for j in range(z.shape[1]):
        e = np.zeros(z.shape[1])
        e[j] = h
        out[:, j] = (
            problem.log_density_free(z + e) - problem.log_density_free(z - e)
        ) / (2 * h)
    return out


@pytest.mark.parametrize("name", CASES)
def test_vjp_route_matches_torch_and_finite_differences(name: str) -> None:
    problem = CASES[name]
    z = _points(problem, 7, seed=4)
    lp, grad, bad = log_density_and_grad(problem, z)
    assert not bad.any()
    np.testing.assert_allclose(lp, problem.log_density_free(z), rtol=1e-12, atol=1e-9)
    torch_only = dataclasses.replace(problem, forward_vjp=None)
    lp_t, grad_t, bad_t = log_density_and_grad(torch_only, z)
    assert not bad_t.any()
    np.testing.assert_allclose(lp_t, lp, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(grad, grad_t, rtol=1e-9, atol=1e-9)
    fd = _finite_difference(problem, z)
    np.testing.assert_allclose(grad, fd, rtol=1e-5, atol=1e-5 * np.abs(fd).max())


@pytest.mark.parametrize("route", ["vjp", "torch"])
def test_nonfinite_rows_are_reported_by_index(route: str) -> None:
    """Rows whose forward is NaN get lp = -inf and a zero gradient; others are exact."""

    def fwd(x: np.ndarray) -> np.ndarray:
        return np.where(x[:, :1] > 0.5, np.nan, x[:, :1] + x[:, 1:] ** 2)

    def vjp(x: np.ndarray):  # type: ignore[no-untyped-def]
        return fwd(x), lambda cot: cot * np.stack([np.ones(len(x)), 2 * x[:, 1]], 1)

    def tf(x: torch.Tensor) -> torch.Tensor:
        y = x[:, :1] + x[:, 1:] ** 2
        return torch.where(x[:, :1] > 0.5, torch.full_like(y, float("nan")), y)

    problem = InverseProblem(
        forward=fwd,
        observations=[0.3],
        noise_std=0.5,
        prior_mean=[0.0, 0.0],
        prior_std=1.0,
        torch_forward=tf,
        forward_vjp=vjp if route == "vjp" else None,
    )
    z = np.array([[0.0, 0.1], [0.9, 0.2], [-0.3, 0.4], [2.0, -1.0]])
    lp, grad, bad = log_density_and_grad(problem, z)
    assert bad.tolist() == [False, True, False, True]
    assert np.all(lp[bad] == -np.inf)
    assert np.all(grad[bad] == 0.0)
    good = ~bad
    np.testing.assert_allclose(lp[good], problem.log_density_free(z[good]))
    np.testing.assert_allclose(
        grad[good], _finite_difference(problem, z[good]), rtol=1e-6
    )


def test_no_gradient_names_the_gradient_free_methods() -> None:
    with pytest.raises(ValueError, match="random_walk, lm_ies or esmda"):
        log_density_and_grad(scalar_problem(), np.zeros((2, 1)))


def test_bad_shapes_are_named() -> None:
    problem = CASES["banana, truncated Gaussian"]
    with pytest.raises(ValueError, match="z must have shape"):
        log_density_and_grad(problem, np.zeros((2, 3)))
    broken = dataclasses.replace(
        problem, forward_vjp=lambda x: (np.zeros((len(x), 2)), lambda g: g)
    )
    with pytest.raises(ValueError, match="forward_vjp returned"):
        log_density_and_grad(broken, np.zeros((2, 2)))
