"""Closed-loop calibration: realised temperatures inside CCR-MPC's planned intervals.

At every control step the receding-horizon controller records central
intervals of its planned room temperature ``k`` steps ahead (``lead{k}_lo90``
...; :data:`bayes_ccr.control.records.LEAD_STEPS` = 1 step, 1 h, 6 h, 24 h at
15 min).  :func:`lead_coverage` scores them against what the plant's sensor
then read, per lead and level.  :class:`LeadTimeConformal` recalibrates them
with one conformal margin per lead, because the error of a k-step rollout grows
with k and one margin for all leads would be too wide at short leads and too
narrow at long ones.

Effective sample size.  The coverage indicators of successive steps are not
independent: the lead-k intervals made at successive origins forecast
overlapping stretches of the same future, so their errors share k - 1 steps
of unknown disturbances (the errors of a k-step forecast form an MA(k - 1)
series, Box & Jenkins), and model bias that persists over hours correlates
them further.  The binomial tolerance therefore uses

    n_eff = min(n / k, ESS),

with ESS the arviz effective sample size of the indicator series
(``method="mean"``, Geyer's initial monotone sequence) and n / k the sample
size of the canonical case, a k-step sum of independent shocks, whose
variance of the mean is k times the independent one.  At 24 h on a few days
of closed loop n_eff is a handful: those numbers are reported, not tested.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import numpy.typing as npt

from bayes_ccr.calibration.conformal import check_y, conformal_margin
from bayes_ccr.calibration.report import coverage_tolerance
from bayes_ccr.ccr.predictive import _check_level
from bayes_ccr.control.records import (
    LEAD_LEVELS,
    LEAD_STEPS,
    interval_keys,
    lead_minutes,
)

__all__ = [
    "LeadTimeConformal",
    "effective_sample_size",
    "lead_coverage",
    "lead_table",
]


class LeadTimeConformal:
    """One split-conformal margin per lead time, on precomputed intervals.

    For multi-step rollouts: a k-step-ahead interval's error grows with k, so
    each lead is calibrated on its own residuals (CQR score
    s = max(lo - y, y - hi) of the interval at that lead).

    Parameters
    ----------
    level : float
        Nominal level of the intervals given (e.g. 0.9 for ``lead4_lo90``).

    Attributes
    ----------
    margins_ : dict of int to float
        q̂ per lead time (in the target's units).
    """

    def __init__(self, level: float = 0.9) -> None:
        self.level = level

    def fit(
        self,
        intervals: Mapping[int, tuple[npt.ArrayLike, npt.ArrayLike, npt.ArrayLike]],
    ) -> LeadTimeConformal:
        """Fit one margin per lead.

        Parameters
        ----------
        intervals : mapping lead -> (lower (n,), upper (n,), realised y (n,))
            Calibration intervals at each lead time with what happened.

        Returns
        -------
        self
        """
        lv = _check_level(self.level)
        self.margins_: dict[int, float] = {}
        for lead, (lo, hi, y) in intervals.items():
            lo_a, hi_a = np.asarray(lo, float), np.asarray(hi, float)
            ya = check_y(y, lo_a.size)
            ok = np.isfinite(lo_a) & np.isfinite(hi_a)
            s = np.maximum(lo_a[ok] - ya[ok], ya[ok] - hi_a[ok])
            self.margins_[int(lead)] = conformal_margin(s, lv)
        return self

    def apply(
        self, lead: int, lower: npt.ArrayLike, upper: npt.ArrayLike
    ) -> tuple[np.ndarray, np.ndarray]:
        """Calibrated (lower, upper) of intervals at ``lead``."""
        if not hasattr(self, "margins_"):
            raise RuntimeError("call fit(intervals) first")
        if int(lead) not in self.margins_:
            raise KeyError(
                f"lead {lead} was not calibrated; have {sorted(self.margins_)}"
            )
        lo, hi = np.asarray(lower, float), np.asarray(upper, float)
        q = np.maximum(self.margins_[int(lead)], -0.5 * (hi - lo))
        return lo - q, hi + q

    @staticmethod
    def from_records(
        records: Sequence[Mapping[str, Any]],
        realised: npt.ArrayLike,
        leads: Sequence[int] = LEAD_STEPS,
        level: float = 0.9,
    ) -> dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """Intervals per lead from receding-horizon records (``CCRMPC.records``).

        Parameters
        ----------
        records : sequence of dict
            One per control step, with ``lead{k}_lo{L}`` / ``lead{k}_hi{L}``
            (L = 100·level) predicted at that step for k steps ahead, and the
            step index ``k`` (default: the record's position).
        realised : array (n_steps + 1,)
            Measured target at each step: the interval for lead k made at step
            s is scored against ``realised[s + k]`` (as the closed loop's
            ``coverage_90``).
        leads : sequence of int
        level : float

        Returns
        -------
        dict lead -> (lower, upper, y)
            Only the steps whose target k steps ahead was measured, and whose
            record holds that lead.
        """
        y = np.asarray(realised, dtype=float)
        _check_level(level)
        out = {}
        for k in leads:
            lo, hi, yy = [], [], []
            for i, rec in enumerate(records):
                key_lo, key_hi = interval_keys(k, level)
                step = int(rec.get("k", i))
                if key_lo not in rec or step + k >= y.size:
                    continue
                lo.append(rec[key_lo])
                hi.append(rec[key_hi])
                yy.append(y[step + k])
            if lo:
                out[int(k)] = (np.array(lo), np.array(hi), np.array(yy))
        return out


def effective_sample_size(indicators: npt.ArrayLike, lead: int) -> float:
    """n_eff = min(n / lead, arviz ESS) of a series of coverage indicators.

    Parameters
    ----------
    indicators : array (n,)
        1 where the realised value fell inside the interval, in step order.
    lead : int
        Steps ahead the intervals were made for (>= 1).

    Returns
    -------
    float
        At least 1.
    """
    import arviz as az

    h = np.asarray(indicators, dtype=float).ravel()
    if h.size == 0:
        raise ValueError("no indicators")
    if int(lead) < 1:
        raise ValueError(f"lead must be >= 1, got {lead}")
    bound = h.size / int(lead)
    if h.size < 4 or np.all(h == h[0]):
        return float(max(1.0, bound))
    ess = float(az.ess(h[None, :], method="mean"))
    if not np.isfinite(ess):
        ess = bound
    return float(max(1.0, min(bound, ess)))


def lead_coverage(
    records: Sequence[Mapping[str, Any]],
    realised: npt.ArrayLike,
    leads: Sequence[int] = LEAD_STEPS,
    levels: Sequence[float] = LEAD_LEVELS,
    z: float = 3.0,
) -> list[dict[str, Any]]:
    """Coverage of the controller's planned intervals per lead time and level.

    Parameters
    ----------
    records : sequence of dict
        ``CCRMPC.records`` (``lead{k}_lo{L}`` / ``lead{k}_hi{L}`` and ``k``).
    realised : array (n_steps + 1,)
        Measured temperature at every step (the loop's history plus the last
        reading); the lead-k interval of step s is scored against
        ``realised[s + k]``.
    leads, levels : sequences
    z : float
        Sigmas of the binomial tolerance.

    Returns
    -------
    list of dict
        One row per (lead, level) with matured intervals: ``lead``,
        ``minutes`` (15-min steps), ``level``, ``n``, ``coverage``, ``width``
        (mean), ``n_eff`` (see the module docstring), ``tolerance``
        (:func:`coverage_tolerance` at ``n_eff``) and ``within`` (coverage
        within it of the level).
    """
    rows = []
    for level in levels:
        ints = LeadTimeConformal.from_records(records, realised, leads, level)
        for lead in leads:
            if lead not in ints:
                continue
            lo, hi, y = ints[lead]
            hits = (y >= lo) & (y <= hi)
            n_eff = effective_sample_size(hits, lead)
            tol = coverage_tolerance(max(1, int(n_eff)), float(level), z)
            cov = float(np.mean(hits))
            rows.append(
                {
                    "lead": int(lead),
                    "minutes": lead_minutes(lead),
                    "level": float(level),
                    "n": int(hits.size),
                    "coverage": cov,
                    "width": float(np.mean(hi - lo)),
                    "n_eff": n_eff,
                    "tolerance": tol,
                    "within": bool(abs(cov - float(level)) <= tol),
                }
            )
    return rows


def lead_table(rows: Sequence[Mapping[str, Any]]) -> str:
    """Markdown table of :func:`lead_coverage` rows."""
    lines = [
        "| lead | level | n | n_eff | coverage | tolerance | mean width (K) |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    lines += [
        f"| {r['lead']} ({r['minutes']} min) | {r['level']:g} | {r['n']} | "
        f"{r['n_eff']:.0f} | {r['coverage']:.3f} | ±{r['tolerance']:.3f} | "
        f"{r['width']:.3f} |"
        for r in rows
    ]
    return "\n".join(lines) + "\n"
