"""Figures of risk-aware planning and of the scenario campaign.

* :func:`plot_scenario_fan`: a plan's scenarios, the weather paths (ambient
  temperature) and the room temperature paths they give under the applied
  controls, against the comfort band, with the per-step share of scenarios
  outside it.
* :func:`plot_kpi_distributions`: the distribution of each KPI over the
  campaign's house-windows, one box per controller.
* :func:`plot_calibration`: the realised frequency of leaving the comfort band
  against the ε each chance-constrained controller promised, with its
  binomial tolerance (effective number of independent steps).

Same conventions as the other figures (:mod:`bayes_ccr.report.canvas`: own
Figure on the Agg canvas, PNG at 110 dpi, units on the axes).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from bayes_ccr.report.canvas import new_figure, save_png

__all__ = ["plot_calibration", "plot_kpi_distributions", "plot_scenario_fan"]

KPI_LABELS = {
    "discomfort_kh": "discomfort [K·h]",
    "energy_kwh": "energy [kWh]",
    "energy_cost": "energy cost [currency]",
    "total_cost": "total cost [currency]",
}


def plot_scenario_fan(
    fan: Mapping[str, Any],
    path: str | Path,
    *,
    step_hours: float = 0.25,
    weather_column: int = 0,
    weather_label: str = "ambient temperature [°C]",
) -> Path:
    """Weather paths and the temperature paths they give, beside the band.

    Parameters
    ----------
    fan : dict
        :func:`bayes_ccr.control.risk.scenario_fan`'s output.
    path : str or Path
        PNG to write.
    step_hours : float
        Step length (x axis in hours ahead).
    weather_column : int
        Which exogenous input to draw (the first: ambient temperature).
    """
    w = np.asarray(fan["weather"])[..., weather_column]
    T = np.asarray(fan["temperature"])
    h = T.shape[1]
    t = np.arange(1, h + 1) * step_hours
    fig, ax = new_figure(3, 1, (9.0, 7.0))
    a0, a1, a2 = ax[:, 0]
    a0.plot(t, w.T, color="tab:gray", lw=0.8, alpha=0.6)
    a0.set_ylabel(weather_label)
    a0.set_title(f"{T.shape[0]} scenarios: weather paths (top), room temperature")
    a1.plot(t, T.T, color="tab:blue", lw=0.8, alpha=0.5)
    a1.plot(t, np.asarray(fan["mean_temperature"]), color="k", lw=1.5, label="mean")
    a1.step(t, fan["lower"], where="pre", color="tab:green", ls="--", label="band")
    a1.step(t, fan["upper"], where="pre", color="tab:green", ls="--")
    a1.set_ylabel("room temperature [°C]")
    a1.legend(loc="upper right", fontsize=8)
    a2.bar(t, np.asarray(fan["violation"]), width=step_hours, color="tab:red")
    a2.set_ylabel("share outside band")
    a2.set_xlabel("time ahead [h]")
    a2.set_ylim(0, 1)
    return save_png(fig, path)


def plot_kpi_distributions(
    values: Mapping[str, Mapping[str, Sequence[float]]],
    path: str | Path,
    kpis: Sequence[str] = tuple(KPI_LABELS),
) -> Path:
    """One panel per KPI, one box (quartiles, 5-95 % whiskers) per controller.

    Parameters
    ----------
    values : dict
        Controller -> KPI -> values over the house-windows.
    path : str or Path
    kpis : KPI names to draw.
    """
    names = list(values)
    fig, ax = new_figure(1, len(kpis), (3.2 * len(kpis), 4.2))
    for j, k in enumerate(kpis):
        a = ax[0, j]
        data = [np.asarray(values[n].get(k, []), dtype=float) for n in names]
        data = [d[np.isfinite(d)] for d in data]
        a.boxplot(data, whis=(5, 95), showmeans=True, widths=0.6)
        a.set_xticks(range(1, len(names) + 1), names, rotation=60, fontsize=8)
        a.set_ylabel(KPI_LABELS.get(k, k))
        a.grid(axis="y", alpha=0.3)
    return save_png(fig, path)


def plot_calibration(
    rows: Sequence[Mapping[str, float]],
    path: str | Path,
) -> Path:
    """Realised violation frequency against the promised ε.

    Parameters
    ----------
    rows : sequence of dict
        ``epsilon``, ``frequency`` and ``tolerance`` per chance-constrained
        controller (pooled over the campaign).
    path : str or Path
    """
    fig, ax = new_figure(1, 1, (5.0, 4.5))
    a = ax[0, 0]
    eps = np.array([r["epsilon"] for r in rows], dtype=float)
    freq = np.array([r["frequency"] for r in rows], dtype=float)
    tol = np.array([r["tolerance"] for r in rows], dtype=float)
    top = max(
        float(np.max(eps + tol)) if len(eps) else 0.3, float(np.max(freq, initial=0))
    )
    grid = np.linspace(0, 1.1 * top, 50)
    a.plot(grid, grid, color="k", lw=1, label="realised = promised")
    a.errorbar(
        eps,
        eps,
        yerr=tol,
        fmt="none",
        ecolor="tab:gray",
        capsize=6,
        label="tolerance (±2 pp or 2 s.e.)",
    )
    a.plot(eps, freq, "o", color="tab:red", ms=7, label="realised (plant)")
    a.set_xlabel("promised ε = P(outside the comfort band) per step")
    a.set_ylabel("realised frequency of steps outside the band")
    a.set_xlim(0, 1.1 * top)
    a.set_ylim(0, 1.1 * top)
    a.legend(fontsize=8, loc="upper left")
    a.grid(alpha=0.3)
    return save_png(fig, path)
