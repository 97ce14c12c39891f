"""bayes-ccr: Bayesian uncertainty quantification for CCR model predictive control.

Subpackages: ``data`` (loaders, scaling, splits, weather), ``plant`` (RC house and
heat pump emulator), ``ccr`` (``BayesianCCR``), ``forecast`` (weather
forecasters), ``control`` (rollout, control problem, MPC, closed loop), ``report``.
``BayesianCCR`` is importable from here; it is loaded on first use so that
commands that do not need torch start quickly.
"""

from __future__ import annotations

from typing import Any

__all__ = ["BayesianCCR"]
__version__ = "0.1.0"


def __getattr__(name: str) -> Any:
    if name == "BayesianCCR":
        from bayes_ccr.ccr import BayesianCCR

        return BayesianCCR
    raise AttributeError(f"module 'bayes_ccr' has no attribute {name!r}")
