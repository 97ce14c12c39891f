"""Gates g_l(x) of CCR (Etienam et al. Eqn 26, 29e): classifiers giving probabilities.

Three gates, all with one interface (``make_gate(name, random_state, **params)``):

* ``"xgboost"`` (:class:`XGBoostGate`): gradient-boosted trees, the paper's choice.
* ``"forest"`` (:class:`ForestGate`): a scikit-learn random forest kept as plain
  node arrays, so a saved gate predicts exactly what the fitted one did.
* ``"softmax"`` (:class:`SoftmaxGate`): a small torch network (one tanh hidden
  layer, or linear softmax with ``hidden=0``), float64, differentiable in x,
  initialised from a seeded ``torch.Generator`` and trained by full-batch L-BFGS.

Labels are hard (n,) ints in 0..L-1 or soft (n, L) probabilities (the EM
responsibilities); the tree gates train on soft labels by row duplication, the
softmax gate by cross-entropy with soft targets. Modules: ``base`` (labels,
classes present, state), ``trees``, ``softmax``, ``registry``.
"""

from bayes_ccr.ccr.gates.base import Gate, soft_labels
from bayes_ccr.ccr.gates.registry import GATES, gate_from_state, make_gate
from bayes_ccr.ccr.gates.softmax import SoftmaxGate
from bayes_ccr.ccr.gates.trees import ForestGate, XGBoostGate

__all__ = [
    "GATES",
    "ForestGate",
    "Gate",
    "SoftmaxGate",
    "XGBoostGate",
    "gate_from_state",
    "make_gate",
    "soft_labels",
]
