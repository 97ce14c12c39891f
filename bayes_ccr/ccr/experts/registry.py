"""Build experts by name, and rebuild them from a saved state."""

from __future__ import annotations

from typing import Any

import numpy as np

from bayes_ccr.ccr.experts.base import Expert
from bayes_ccr.ccr.experts.bnn import BNNExpert
from bayes_ccr.ccr.experts.gp import GPExpert
from bayes_ccr.ccr.experts.poly import PolyExpert
from bayes_ccr.ccr.experts.sparse_gp import SparseGPExpert
from bayes_ccr.ccr.experts.trend_gp import TrendGPExpert

__all__ = ["EXPERTS", "EXPERT_NAMES", "expert_from_state", "make_expert"]

EXPERTS: dict[str, type[Expert]] = {
    cls.name: cls
    for cls in (GPExpert, SparseGPExpert, BNNExpert, PolyExpert, TrendGPExpert)
}
#: The registry's names, in the order messages list them.
EXPERT_NAMES: tuple[str, ...] = tuple(EXPERTS)


def make_expert(name: str, **params: Any) -> Expert:
    """A new, unfitted expert.

    Parameters
    ----------
    name : {"poly", "gp", "sparse_gp", "bnn", "trend_gp"}
        Which expert.
    **params
        Keyword arguments of that expert's class (e.g. ``degree`` for "poly",
        ``random_state`` for all).
    """
    if name not in EXPERTS:
        raise ValueError(
            f"unknown expert name {name!r}; choose one of {sorted(EXPERTS)}"
        )
    return EXPERTS[name](**params)


def expert_from_state(meta: dict[str, Any], arrays: dict[str, np.ndarray]) -> Expert:
    """Rebuild a fitted expert of any kind from ``get_state()`` output."""
    name = meta.get("expert") if isinstance(meta, dict) else None
    if name not in EXPERTS:
        raise ValueError(f"state names unknown expert {name!r}")
    return EXPERTS[name].from_state(meta, arrays)
