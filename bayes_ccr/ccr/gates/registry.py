"""Build gates by name, and rebuild them from a saved state."""

from __future__ import annotations

from typing import Any

import numpy as np

from bayes_ccr.ccr.gates.base import Gate
from bayes_ccr.ccr.gates.softmax import SoftmaxGate
from bayes_ccr.ccr.gates.trees import ForestGate, XGBoostGate

__all__ = ["GATES", "gate_from_state", "make_gate"]

GATES: dict[str, type[Gate]] = {
    cls.name: cls for cls in (XGBoostGate, ForestGate, SoftmaxGate)
}


def make_gate(
    name: str, random_state: int | np.random.Generator | None = None, **params: Any
) -> XGBoostGate | ForestGate | SoftmaxGate:
    """Build a gate by name: ``"xgboost"``, ``"forest"`` or ``"softmax"``.

    Raises
    ------
    ValueError
        On an unknown name or an unknown parameter for that gate.
    """
    if name not in GATES:
        raise ValueError(f"unknown gate {name!r}; choose one of {sorted(GATES)}")
    allowed = GATES[name].hyperparameter_names()
    unknown = set(params) - set(allowed)
    if unknown:
        raise ValueError(
            f"unknown gate_params {sorted(unknown)} for gate {name!r}; "
            f"allowed: {list(allowed)}"
        )
    return GATES[name](random_state, **params)  # type: ignore[return-value]


def gate_from_state(
    meta: dict[str, Any], arrays: dict[str, np.ndarray]
) -> XGBoostGate | ForestGate | SoftmaxGate:
    """Rebuild any gate from :meth:`get_state` output."""
    name = meta.get("name")
    if name not in GATES:
        raise ValueError(f"unknown gate {name!r} in saved state")
    return GATES[name].from_state(meta, arrays)  # type: ignore[attr-defined]
