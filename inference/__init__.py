"""inference: model-agnostic inverse uncertainty quantification.

Build an :class:`InverseProblem` (batched forward, observations, Gaussian noise,
Gaussian prior and/or box bounds, optional torch forward and log-penalty), run a
method, get a :class:`Posterior` (draws in the bounded space, bands, diagnostics,
arviz output).

Methods
-------
lm_ies        Levenberg-Marquardt iterative ensemble smoother (Chen & Oliver 2013).
esmda         Ensemble smoother, multiple data assimilation (Emerick & Reynolds 2013).
nuts          pyro's No-U-Turn sampler on the torch forward.
chees         ChEES-HMC: many chains in lock-step, one batched gradient per leapfrog
              step (Hoffman, Radul & Sountsov 2021).
random_walk   Adaptive Metropolis, batched over chains, for black-box forwards.
nelder_mead   MAP by Nelder-Mead (the paper's baseline).
lbfgs         MAP by L-BFGS-B with torch gradients.
laplace       Gauss-Newton Laplace Gaussian in free space, checked by PSIS k-hat and
              corrected by independence Metropolis-Hastings or importance resampling.

Tools
-----
Localization  covariance-localisation tapers (``Localization.horizon`` for time).
sbc           simulation-based calibration (Talts et al. 2018).
log_density_and_grad
              batched free-space log density and gradient (numpy adjoint or torch).
nested_rhat   nested R-hat for many short chains (Margossian et al. 2024).

This package never imports ``bayes_ccr``.
"""

from inference.chees import chees
from inference.diagnostics import nested_rhat
from inference.errors import (
    InferenceWarning,
    NonFiniteForwardError,
    NonFiniteForwardWarning,
)
from inference.esmda import esmda
from inference.ies import lm_ies
from inference.laplace import laplace
from inference.linalg import Localization, gaspari_cohn, horizon_taper
from inference.mcmc import nuts, random_walk
from inference.optimize import lbfgs, nelder_mead
from inference.posterior import Posterior
from inference.potential import log_density_and_grad
from inference.problem import InverseProblem
from inference.sbc import SBCResult, sbc

__all__ = [
    "InferenceWarning",
    "InverseProblem",
    "Localization",
    "NonFiniteForwardError",
    "NonFiniteForwardWarning",
    "Posterior",
    "SBCResult",
    "chees",
    "esmda",
    "gaspari_cohn",
    "horizon_taper",
    "laplace",
    "lbfgs",
    "lm_ies",
    "log_density_and_grad",
    "nelder_mead",
    "nested_rhat",
    "nuts",
    "random_walk",
    "sbc",
]
