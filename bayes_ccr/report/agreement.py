"""The agreement section of a report: every inverse method beside the NUTS reference.

:func:`agreement_table` turns an :class:`inference.agreement.Agreement` into the
rows the HTML page shows, and :func:`plot_agreement` draws each method's posterior
mean and 5-95 % band per control block beside the reference's, with the
standardised mean differences underneath.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from bayes_ccr.report.canvas import new_figure, outside_legend, save_png

__all__ = ["METHOD_LABELS", "agreement_table", "method_label", "plot_agreement"]

#: How an inverse method is named on a report page.
METHOD_LABELS = {
    "nuts": "NUTS (pyro)",
    "chees": "ChEES-HMC",
    "laplace": "Laplace",
    "lm_ies": "LM-IES",
    "esmda": "ES-MDA",
    "random_walk": "random walk",
}


def method_label(name: str) -> str:
    """The report's name of inverse method ``name`` (the name itself if unknown)."""
    return METHOD_LABELS.get(name, name)


def agreement_table(agr: Any) -> list[dict[str, Any]]:
    """One row per method: cost, largest |SMD| and sd-ratio range vs the reference."""
    noise = (
        float(np.nanmax(agr.smd_noise)) if np.isfinite(agr.smd_noise).any() else None
    )
    rows = []
    for r in agr.rows:
        row: dict[str, Any] = {
            "method": method_label(r["method"]),
            "wall time [s]": r["wall_time_s"],
            "forward evals": r["n_forward_evals"],
            "max |SMD|": r["max_abs_smd"],
            "sd ratio min": r["sd_ratio_min"],
            "sd ratio max": r["sd_ratio_max"],
            "min bulk ESS": r.get("min_ess_bulk"),
            "max R-hat": r.get("max_r_hat"),
            "ESS / s": r.get("ess_per_s"),
            f"speed vs {method_label(agr.reference)}": r.get("speed_vs_reference"),
        }
        rows.append(row)
    if noise is not None:
        rows.append(
            {
                "method": "reference MC noise",
                "max |SMD|": noise,
            }
        )
    return rows


def plot_agreement(
    agr: Any, path: str | Path, *, unit: str = "kW", param_label: str = "block"
) -> Path:
    """Per-parameter means and 5-95 % bands of every method, and their SMDs."""
    methods = list(agr.per_param)
    p = len(agr.per_param[agr.reference]["mean"])
    fig, axes = new_figure(2, 1, size=(9.0, 5.5), sharex=True)
    top, bottom = axes[0, 0], axes[1, 0]
    width = 0.8 / max(len(methods), 1)
    x = np.arange(p, dtype=float)
    colors = [f"C{i % 10}" for i in range(len(methods))]
    for i, name in enumerate(methods):
        d = agr.per_param[name]
        off = x - 0.4 + width * (i + 0.5)
        err = np.vstack([d["mean"] - d["q05"], d["q95"] - d["mean"]])
        top.errorbar(
            off,
            d["mean"],
            yerr=np.maximum(err, 0.0),
            fmt="o",
            ms=3,
            lw=1,
            capsize=0,
            color=colors[i],
            label=method_label(name),
        )
        if name != agr.reference:
            bottom.plot(
                off, d["smd"], "o", ms=3, color=colors[i], label=method_label(name)
            )
    noise = agr.smd_noise
    if np.isfinite(noise).any():
        # One grey box per block, as wide as the block's group of points.
        edges = np.arange(p + 1, dtype=float) - 0.5
        bottom.stairs(
            2 * noise,
            edges,
            baseline=-2 * noise,
            fill=True,
            color="0.85",
            label=f"±2 MCSE of {method_label(agr.reference)}",
        )
    bottom.axhline(0.0, color="k", lw=0.8)
    top.set_ylabel(f"posterior mean, 5-95 % [{unit}]")
    bottom.set_ylabel("(mean − ref) / sd_ref")
    bottom.set_xlabel(f"control {param_label}")
    bottom.set_xticks(x if p <= 30 else x[:: int(np.ceil(p / 30))])
    for ax in (top, bottom):
        ax.grid(alpha=0.3)
    outside_legend(top)
    outside_legend(bottom)
    return save_png(fig, path)
