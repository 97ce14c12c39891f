"""Problems with known answers, shared by the tests and the benchmark.

:func:`linear_gaussian_case` builds the 192-parameter linear-Gaussian problem of the
inference issue (96 steps x 2 controls, 96 observations): observation ``t`` depends on
both controls at steps ``t`` and ``t - 1`` plus a weak dense part, so the exact
posterior is Gaussian and known in closed form.

:func:`banana_problem` is a 2-parameter, 1-observation non-Gaussian problem with a
bounded, truncated-Gaussian parameter, for simulation-based calibration.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from inference.problem import InverseProblem

Array = npt.NDArray[np.floating[Any]]


@dataclass(frozen=True, eq=False)
class LinearGaussianCase:
    """A linear-Gaussian inverse problem and its exact posterior.

    Attributes
    ----------
    problem : InverseProblem
        Forward ``X @ G.T`` (numpy and torch), Gaussian prior and noise, no bounds.
    G : array, shape (n_obs, n_params)
    truth : array, shape (n_params,)
        The parameters the data were simulated from (a prior draw).
    posterior_mean, posterior_cov : arrays
        Exact posterior ``N(m_post, C_post)``.
    param_positions, obs_positions : arrays
        Time step of each parameter and observation (for localisation tapers).
    """

    problem: InverseProblem
    G: Array
    truth: Array
    posterior_mean: Array
    posterior_cov: Array
    param_positions: Array
    obs_positions: Array

    @property
    def posterior_std(self) -> Array:
        """Exact marginal posterior standard deviations."""
        return np.sqrt(np.diag(self.posterior_cov))

    def relative_error(self, mean: npt.ArrayLike) -> float:
        """``||mean - m_post|| / ||m_post - m_prior||``."""
        prior_mean = np.asarray(self.problem.prior_mean, dtype=float)
        num = np.linalg.norm(np.asarray(mean) - self.posterior_mean)
        return float(num / np.linalg.norm(self.posterior_mean - prior_mean))

    def std_ratios(self, std: npt.ArrayLike) -> Array:
        """Estimated over exact marginal posterior standard deviations."""
        return np.asarray(std, dtype=float) / self.posterior_std


def linear_gaussian_case(
    horizon: int = 96,
    n_controls: int = 2,
    *,
    noise_std: float = 0.5,
    dense_scale: float = 0.02,
    seed: int = 0,
) -> LinearGaussianCase:
    """Build the linear-Gaussian test problem (default 96 x 2 = 192 parameters).

    Parameter ``k = n_controls * t + c`` is control ``c`` at step ``t``. Observation
    ``t`` is ``sum_c a_c u[t, c] + b_c u[t - 1, c]`` plus a dense part with entries
    ``N(0, dense_scale^2)``; prior ``N(0, I)``; noise ``N(0, noise_std^2 I)``; data
    simulated from a prior draw. Everything is fixed by ``seed``.
    """
    rng = np.random.default_rng(seed)
    n_params = horizon * n_controls
    a = np.linspace(1.0, 0.6, n_controls)
    b = np.linspace(0.5, 0.3, n_controls)
    G = dense_scale * rng.standard_normal((horizon, n_params))
    for t in range(horizon):
        for c in range(n_controls):
            G[t, n_controls * t + c] += a[c]
            if t > 0:
                G[t, n_controls * (t - 1) + c] += b[c]
    prior_mean = np.zeros(n_params)
    prior_std = np.ones(n_params)
    truth = prior_mean + prior_std * rng.standard_normal(n_params)
    d = G @ truth + noise_std * rng.standard_normal(horizon)
    precision = np.diag(1 / prior_std**2) + G.T @ G / noise_std**2
    cov = np.linalg.inv(precision)
    cov = 0.5 * (cov + cov.T)
    mean = cov @ (G.T @ d / noise_std**2 + prior_mean / prior_std**2)

    def forward(x: Array) -> Array:
        return x @ G.T

    g_torch = None

    def torch_forward(x: Any) -> Any:
        nonlocal g_torch
        import torch

        if g_torch is None or g_torch.dtype != x.dtype:
            g_torch = torch.as_tensor(G, dtype=x.dtype)
        return x @ g_torch.T

    problem = InverseProblem(
        forward=forward,
        observations=d,
        noise_std=noise_std,
        prior_mean=prior_mean,
        prior_std=prior_std,
        torch_forward=torch_forward,
    )
    return LinearGaussianCase(
        problem=problem,
        G=G,
        truth=truth,
        posterior_mean=mean,
        posterior_cov=cov,
        param_positions=np.repeat(np.arange(horizon, dtype=float), n_controls),
        obs_positions=np.arange(horizon, dtype=float),
    )


def banana_problem(observation: float = 1.0, noise_std: float = 0.5) -> InverseProblem:
    """Two parameters, one observation ``y = theta_0 + theta_1**2 + noise``.

    ``theta_0 ~ N(0, 1)`` is unbounded; ``theta_1 ~ N(0.5, 1)`` truncated to [-1, 2], so
    the posterior is non-Gaussian (curved, two-lobed in ``theta_1``) and the bounded
    transform and its Jacobian are exercised.
    """

    def forward(x: Array) -> Array:
        return (x[:, 0] + x[:, 1] ** 2)[:, None]

    def torch_forward(x: Any) -> Any:
        return (x[:, 0] + x[:, 1] ** 2)[:, None]

    return InverseProblem(
        forward=forward,
        observations=[observation],
        noise_std=noise_std,
        prior_mean=[0.0, 0.5],
        prior_std=[1.0, 1.0],
        lower=[-np.inf, -1.0],
        upper=[np.inf, 2.0],
        torch_forward=torch_forward,
    )


@dataclass(frozen=True)
class MomentCheck:
    """Per-parameter z-scores of estimated against exact means and sds.

    Attributes
    ----------
    z_mean, z_sd : arrays (n_params,)
        ``(estimate - exact) / mcse``, the Monte Carlo standard error measured from
        the draws themselves (arviz ``mcse``, autocorrelation included).
    z_crit : float
        Two-sided Bonferroni threshold over all ``2 * n_params`` scores at the
        family-wise false-alarm rate ``alpha``: a correct sampler fails with
        probability at most ``alpha`` whatever its seed.
    ess_bulk : array (n_params,)
    """

    z_mean: Array
    z_sd: Array
    z_crit: float
    ess_bulk: Array

    @property
    def worst(self) -> float:
        """The largest absolute z-score."""
        return float(max(np.max(np.abs(self.z_mean)), np.max(np.abs(self.z_sd))))

    @property
    def ok(self) -> bool:
        """Whether every score lies within ``z_crit``."""
        return self.worst <= self.z_crit


def moment_check(
    draws: npt.ArrayLike,
    mean: npt.ArrayLike,
    sd: npt.ArrayLike,
    alpha: float = 1e-3,
) -> MomentCheck:
    """Compare MCMC draws (chain, draw, param) with exact marginal means and sds.

    Tolerances come from the draws' own Monte Carlo standard errors, per parameter,
    so a test built on this passes for any seed with probability ``1 - alpha`` and
    needs no hand-tuned ratio window. A sampler that is too narrow or biased by more
    than a few MCSE fails it (pair it with a minimum-ESS assertion so that a
    sampler cannot pass by being so sticky that its MCSE is huge).
    """
    from scipy import stats as _stats

    from inference.arviz_io import mcmc_diagnostics, mcse_mean_sd

    x = np.asarray(draws, dtype=float)
    flat = x.reshape(-1, x.shape[-1])
    mc = mcse_mean_sd(x)
    z_mean = (flat.mean(0) - np.asarray(mean)) / mc["mcse_mean"]
    z_sd = (flat.std(0, ddof=1) - np.asarray(sd)) / mc["mcse_sd"]
    n_tests = 2 * x.shape[-1]
    z_crit = float(_stats.norm.ppf(1.0 - alpha / (2.0 * n_tests)))
    return MomentCheck(
        z_mean=z_mean,
        z_sd=z_sd,
        z_crit=z_crit,
        ess_bulk=mcmc_diagnostics(x)["ess_bulk"],
    )
