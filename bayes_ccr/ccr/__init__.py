"""Cluster-Classify-Regress forward models with calibrated predictive distributions.

- :class:`BayesianCCR` — the estimator (cluster, gate, one expert per cluster,
  mixture predictive, optional EM); its module docstring is the developer
  contract between estimator, gates, experts and predictive objects.
- Gates: :func:`make_gate` ("xgboost", "forest", "softmax") and their classes.
- Experts: :func:`make_expert` ("poly", "gp", "sparse_gp", "bnn").
- Predictive objects: :class:`GaussianPredictive`, :class:`MixturePredictive`.
"""

from bayes_ccr.ccr.cluster import ClusterResult, SmallClusterWarning, fit_clusters
from bayes_ccr.ccr.estimator import BayesianCCR, ExpertFitWarning
from bayes_ccr.ccr.experts import EXPERTS, Expert, expert_from_state, make_expert
from bayes_ccr.ccr.gates import ForestGate, SoftmaxGate, XGBoostGate, make_gate
from bayes_ccr.ccr.io import ModelFormatError
from bayes_ccr.ccr.predictive import GaussianPredictive, MixturePredictive

__all__ = [
    "EXPERTS",
    "BayesianCCR",
    "ClusterResult",
    "Expert",
    "ExpertFitWarning",
    "ForestGate",
    "GaussianPredictive",
    "MixturePredictive",
    "ModelFormatError",
    "SmallClusterWarning",
    "SoftmaxGate",
    "XGBoostGate",
    "expert_from_state",
    "fit_clusters",
    "make_expert",
    "make_gate",
]
