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
random_walk   Adaptive Metropolis, batched over chains, for black-box forwards.
nelder_mead   MAP by Nelder-Mead (the paper's baseline).
lbfgs         MAP by L-BFGS-B with torch gradients.

Tools
-----
Localization  covariance-localisation tapers (``Localization.horizon`` for time).
sbc           simulation-based calibration (Talts et al. 2018).

This package never imports ``bayes_ccr``.
"""

from inference.errors import (
    InferenceWarning,
    NonFiniteForwardError,
    NonFiniteForwardWarning,
)
from inference.esmda import esmda
from inference.ies import lm_ies
from inference.linalg import Localization, gaspari_cohn, horizon_taper
from inference.mcmc import nuts, random_walk
from inference.optimize import lbfgs, nelder_mead
from inference.posterior import Posterior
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
    "esmda",
    "gaspari_cohn",
    "horizon_taper",
    "lbfgs",
    "lm_ies",
    "nelder_mead",
    "nuts",
    "random_walk",
    "sbc",
]
