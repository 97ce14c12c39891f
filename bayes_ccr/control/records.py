"""The per-step records of the receding-horizon loop: the control step, lead keys.

At every plan :class:`~bayes_ccr.control.mpc.CCRMPC` records central intervals
of its planned room temperature ``k`` steps ahead under the keys
``lead{k}_lo{L}`` / ``lead{k}_hi{L}`` (L = 100 · level) and ``lead{k}_median``.
Whoever writes or reads those keys (the controller, the closed-loop scores,
the calibration, the report) builds them here.
"""

from __future__ import annotations

import re
from typing import Any

import numpy as np
import pandas as pd

__all__ = [
    "CONTROL_STEP",
    "LEAD_LEVELS",
    "LEAD_STEPS",
    "interval_keys",
    "lead_intervals",
    "lead_minutes",
    "median_key",
    "parse_key",
]

#: The control step of the loop (and of the plant's default weather).
CONTROL_STEP = "15min"

#: Lead times (steps at 15 min: 1 step, 1 h, 6 h, 24 h) whose intervals are kept.
LEAD_STEPS = (1, 4, 24, 96)

#: Central interval levels kept per lead time.
LEAD_LEVELS = (0.5, 0.9)

_KEY = re.compile(r"^lead(?P<lead>\d+)_(?:(?P<side>lo|hi)(?P<tag>\d+)|median)$")


def _tag(level: float) -> int:
    return round(100 * float(level))


def interval_keys(lead: int, level: float) -> tuple[str, str]:
    """``(lead{k}_lo{L}, lead{k}_hi{L})``: the record keys of one interval."""
    tag = _tag(level)
    return f"lead{int(lead)}_lo{tag}", f"lead{int(lead)}_hi{tag}"


def median_key(lead: int) -> str:
    """``lead{k}_median``: the record key of the planned median ``k`` steps ahead."""
    return f"lead{int(lead)}_median"


def parse_key(key: str) -> tuple[int, str, float | None] | None:
    """``(lead, part, level)`` of a lead key, part ``lo``/``hi``/``median``; else None.

    >>> parse_key("lead4_lo90")
    (4, 'lo', 0.9)
    """
    m = _KEY.match(key)
    if m is None:
        return None
    if m["side"] is None:
        return int(m["lead"]), "median", None
    return int(m["lead"]), m["side"], int(m["tag"]) / 100


def lead_minutes(lead: int, step: str | pd.Timedelta = CONTROL_STEP) -> int:
    """Minutes ahead of a lead of ``lead`` control steps."""
    return int(lead) * int(pd.Timedelta(step).total_seconds() // 60)


def lead_intervals(
    temperature: np.ndarray,
    leads: tuple[int, ...] = LEAD_STEPS,
    levels: tuple[float, ...] = LEAD_LEVELS,
) -> dict[str, Any]:
    """The lead-time record entries of sampled temperature paths (n_paths, horizon).

    Leads beyond the horizon are left out.
    """
    rec: dict[str, Any] = {}
    for lead in leads:
        if lead <= temperature.shape[1]:
            col = temperature[:, lead - 1]
            for level in levels:
                a = 0.5 * (1 - level)
                lo, hi = np.quantile(col, [a, 1 - a])
                key_lo, key_hi = interval_keys(lead, level)
                rec[key_lo] = float(lo)
                rec[key_hi] = float(hi)
            rec[median_key(lead)] = float(np.median(col))
    return rec
