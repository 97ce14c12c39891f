"""What the exact and the sparse GP expert share besides the kernel.

The weighted Gaussian likelihood (noise σ²·w̄/w_i on row i), the shared prior
around another GP's hyper-parameters (``prior_center`` / ``prior_width``), the
checks of the settings both experts take, and the standardised training
tensors. See :mod:`bayes_ccr.ccr.experts.gp` for the model.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

from bayes_ccr.ccr.experts.base import check_at_least, check_positive
from bayes_ccr.ccr.experts.kernels import build_kernel, check_kernel

if TYPE_CHECKING:
    import torch

__all__ = [
    "center_json",
    "check_gp_params",
    "check_prior_center",
    "hyperparameter_dict",
    "prior_forward",
    "prior_iterations",
    "prior_modules",
    "standardised_center",
    "training_tensors",
    "weighted_likelihood",
]


def prior_modules(
    kernel: str, n_inputs: int, center: dict[str, Any] | None, width: float
) -> tuple[Any, Any]:
    """The GP prior's mean and covariance modules: ``ConstantMean`` and
    :func:`~bayes_ccr.ccr.experts.kernels.build_kernel` (both GP experts)."""
    import gpytorch

    return gpytorch.means.ConstantMean(), build_kernel(kernel, n_inputs, center, width)


def prior_forward(model: Any, x: torch.Tensor) -> Any:
    """The prior f(x) ~ N(m(x), k(x, x)) of a model with :func:`prior_modules`."""
    import gpytorch

    return gpytorch.distributions.MultivariateNormal(
        model.mean_module(x), model.covar_module(x)
    )


def weighted_likelihood(
    noise_floor: float, center: float | None = None, width: float = 0.5
) -> Any:
    """Gaussian likelihood with noise σ²/w on rows given ``weights=`` (else σ²).

    ``center``: a log-normal prior of log-sd ``width`` on σ² centred there (and
    the start value), instead of the default Gamma(1.1, 0.05).
    """
    import gpytorch
    from linear_operator.operators import DiagLinearOperator

    class WeightedGaussianLikelihood(gpytorch.likelihoods.GaussianLikelihood):
        def _shaped_noise_covar(
            self, base_shape: Any, *params: Any, weights: Any = None, **kwargs: Any
        ) -> Any:
            noise = super()._shaped_noise_covar(base_shape, *params, **kwargs)
            if weights is None:
                return noise
            return DiagLinearOperator(noise.diagonal(dim1=-1, dim2=-2) / weights)

    if center is not None:
        start = max(float(center), 2.0 * noise_floor)
        prior: Any = gpytorch.priors.LogNormalPrior(math.log(start), float(width))
    else:
        start, prior = (
            max(0.1, 2.0 * noise_floor),
            gpytorch.priors.GammaPrior(1.1, 0.05),
        )
    lik = WeightedGaussianLikelihood(
        noise_prior=prior,
        noise_constraint=gpytorch.constraints.GreaterThan(noise_floor),
    )
    lik.noise = start
    return lik.double()


def check_prior_center(center: Any, width: float) -> None:
    """Validate a GP's ``prior_center`` / ``prior_width`` (None is fine)."""
    if not (np.isfinite(width) and width > 0):
        raise ValueError(f"prior_width must be positive, got {width!r}")
    if center is None:
        return
    if not isinstance(center, dict) or set(center) != {
        "lengthscale",
        "outputscale",
        "noise",
    }:
        raise ValueError(
            "prior_center must be None or a dict with keys 'lengthscale', "
            f"'outputscale' and 'noise', got {center!r}"
        )
    vals = [*np.ravel(center["lengthscale"]), center["outputscale"], center["noise"]]
    if not all(np.isfinite(v) and v > 0 for v in vals):
        raise ValueError(f"prior_center values must be positive, got {center!r}")


def check_gp_params(est: Any) -> None:
    """The settings both GP experts take: kernel, noise floor, iterations, prior."""
    check_kernel(est.kernel)
    check_positive("noise_floor", est.noise_floor)
    check_at_least("max_iter", est.max_iter, 1)
    check_at_least("hyper_subset", est.hyper_subset, est.min_samples)
    check_prior_center(est.prior_center, est.prior_width)
    check_at_least("warm_max_iter", est.warm_max_iter, 1)


def standardised_center(
    center: dict[str, Any] | None, y_scale: float
) -> tuple[dict[str, Any] | None, float | None]:
    """``prior_center`` in the units of the standardised y the GP is fitted on."""
    if center is None:
        return None, None
    s2 = float(y_scale) ** 2
    kc = {
        "lengthscale": np.asarray(center["lengthscale"], dtype=np.float64),
        "outputscale": float(center["outputscale"]) / s2,
    }
    return kc, float(center["noise"]) / s2


def prior_iterations(max_iter: int, warm: int, center: Any) -> int:
    """L-BFGS iterations: fewer when warm-started at a prior centre."""
    return int(max_iter) if center is None else min(int(max_iter), int(warm))


def center_json(center: dict[str, Any] | None) -> dict[str, Any] | None:
    """``prior_center`` as plain JSON values (lengthscale a list of floats)."""
    if center is None:
        return None
    return {
        "lengthscale": [float(v) for v in np.ravel(center["lengthscale"])],
        "outputscale": float(center["outputscale"]),
        "noise": float(center["noise"]),
    }


def hyperparameter_dict(
    lengthscale: np.ndarray, outputscale: float, y_scale: float, noise: float
) -> dict[str, Any]:
    """Fitted hyper-parameters in the units of y (``outputscale`` given in
    standardised units), the form ``prior_center`` takes."""
    return {
        "lengthscale": [float(v) for v in lengthscale],
        "outputscale": outputscale * y_scale**2,
        "noise": float(noise),
    }


def training_tensors(
    X: np.ndarray, y: np.ndarray, w: np.ndarray, y_mean: float, y_scale: float
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Inputs, standardised targets z and weights w/w̄ (mean one) as tensors."""
    import torch

    return (
        torch.as_tensor(X),
        torch.as_tensor((y - y_mean) / y_scale),
        torch.as_tensor(w / w.mean()),
    )
