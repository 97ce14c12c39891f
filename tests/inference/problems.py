"""Small inverse problems the inference tests share, and one shared check.

:func:`scalar_problem` is the smallest valid problem (one parameter, one observation,
numpy forward only), for argument and error checks; :func:`small_gaussian` is a
3-parameter linear-Gaussian problem with its exact posterior, for samplers;
:func:`assert_recovers_linear_gaussian` is the check every sampler passes on the
192-parameter case of :func:`inference.testing.linear_gaussian_case`.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from inference import InverseProblem, Posterior
from inference.arviz_io import mcse_mean_sd
from inference.testing import LinearGaussianCase, moment_check

__all__ = ["assert_recovers_linear_gaussian", "scalar_problem", "small_gaussian"]


def scalar_problem(**overrides: Any) -> InverseProblem:
    """``y = x``, one observation 0, unit noise, prior ``N(0, 1)``, no gradient route.

    ``overrides`` replace or add :class:`InverseProblem` arguments (``log_penalty``,
    ``torch_forward``, ...).
    """
    args: dict[str, Any] = {
        "forward": lambda x: x,
        "observations": [0.0],
        "noise_std": 1.0,
        "prior_mean": [0.0],
        "prior_std": 1.0,
    }
    args.update(overrides)
    return InverseProblem(**args)


def small_gaussian(
    seed: int = 21, *, torch_forward: bool = False, vjp: bool = False
) -> tuple[InverseProblem, np.ndarray, np.ndarray]:
    """3 correlated parameters, 4 observations; the exact posterior too.

    Forward ``x @ G.T`` with ``G`` (4, 3) and the data drawn from ``seed``, prior
    ``N(0, I)``, noise sd 0.5, no bounds.

    Parameters
    ----------
    seed : int
        Seed of ``G`` and the data.
    torch_forward, vjp : bool
        Give the problem a torch forward and / or a numpy adjoint (``forward_vjp``).

    Returns
    -------
    problem, posterior mean (3,), posterior covariance (3, 3)
    """
    rng = np.random.default_rng(seed)
    g = rng.normal(size=(4, 3))
    d = rng.normal(size=4)
    sd = 0.5
    cov = np.linalg.inv(np.eye(3) + g.T @ g / sd**2)
    mean = cov @ g.T @ d / sd**2
    tf = None
    if torch_forward:
        import torch

        gt = torch.as_tensor(g)

        def tf(x: Any) -> Any:
            return x @ gt.T

    pb = InverseProblem(
        forward=lambda x: x @ g.T,
        observations=d,
        noise_std=sd,
        prior_mean=np.zeros(3),
        prior_std=1.0,
        torch_forward=tf,
        forward_vjp=(lambda x: (x @ g.T, lambda c: np.asarray(c) @ g)) if vjp else None,
    )
    return pb, mean, cov


def assert_recovers_linear_gaussian(
    post: Posterior, case: LinearGaussianCase, *, min_ess: float
) -> None:
    """The draws match the exact posterior of ``case``; their shrunk copy does not.

    Each mean and sd is compared with the exact one in units of its own Monte Carlo
    standard error (:func:`inference.testing.moment_check`, Bonferroni over all
    scores), after a minimum bulk ESS so that a sticky sampler cannot pass on huge
    MCSEs. The relative error of the mean is bounded by what its MCSEs allow (its
    square is a sum of squared errors, so 1.5x its expectation is far out in the
    chi-square tail); R-hat below 1.05. Negative control: the same draws shrunk by
    15 % about their mean must fail the moment check.
    """
    check = moment_check(post.draws, case.posterior_mean, case.posterior_std)
    assert check.ess_bulk.min() > min_ess
    assert check.ok, f"worst |z| {check.worst:.2f} > {check.z_crit:.2f}"
    mcse = mcse_mean_sd(post.draws)["mcse_mean"]
    prior_mean = np.asarray(case.problem.prior_mean, dtype=float)
    allowed = (
        1.5 * np.linalg.norm(mcse) / np.linalg.norm(case.posterior_mean - prior_mean)
    )
    assert case.relative_error(post.mean()) < allowed
    assert post.diagnostics()["r_hat"].max() < 1.05
    centre = post.draws.mean(axis=(0, 1))
    shrunk = centre + 0.85 * (post.draws - centre)
    assert not moment_check(shrunk, case.posterior_mean, case.posterior_std).ok
