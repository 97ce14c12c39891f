"""CCR experts: probabilistic regressors fitted one per cluster.

- :class:`PolyExpert` ("poly"): Bayesian polynomial, conjugate NIG prior.
- :class:`GPExpert` ("gp"): exact GP (gpytorch), marginal-likelihood fit;
  switches to the sparse GP above ``max_exact_samples`` rows.
- :class:`SparseGPExpert` ("sparse_gp"): SVGP (gpytorch), k-means inducing
  points, minibatch ELBO.
- :class:`BNNExpert` ("bnn"): one-hidden-layer Bayesian network (pyro),
  SVI with an AutoNormal guide; predictive over stored posterior draws.
- :class:`TrendGPExpert` ("trend_gp"): a GP on the residuals of a Bayesian
  quadratic trend (interpolates like the GP, extrapolates like the trend).
- :func:`make_expert` builds one by name; :func:`expert_from_state` rebuilds a
  saved one; :class:`Expert` is the shared interface.
"""

from bayes_ccr.ccr.experts.base import Expert
from bayes_ccr.ccr.experts.bnn import BNNExpert
from bayes_ccr.ccr.experts.gp import GPExpert, LargeClusterWarning
from bayes_ccr.ccr.experts.poly import PolyExpert
from bayes_ccr.ccr.experts.registry import (
    EXPERT_NAMES,
    EXPERTS,
    expert_from_state,
    make_expert,
)
from bayes_ccr.ccr.experts.sparse_gp import SparseGPExpert
from bayes_ccr.ccr.experts.trend_gp import TrendGPExpert

__all__ = [
    "EXPERTS",
    "EXPERT_NAMES",
    "BNNExpert",
    "Expert",
    "GPExpert",
    "LargeClusterWarning",
    "PolyExpert",
    "SparseGPExpert",
    "TrendGPExpert",
    "expert_from_state",
    "make_expert",
]
