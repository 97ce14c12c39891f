"""The fleet report page: distributions over the houses, per controller."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from bayes_ccr.report.html import KPI_LABELS, write_report

__all__ = ["plot_fleet_distributions", "write_fleet_report"]


def plot_fleet_distributions(fleet: dict[str, Any], path: str | Path) -> Path:
    """One panel per fleet metric: every house as a dot, 10/50/90 % as bars.

    Parameters
    ----------
    fleet : dict
        The contents of ``fleet.json``.
    path : str or Path
        PNG file to write.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    metrics = fleet["metrics"]
    names = list(fleet["controllers"])
    fig, axes = plt.subplots(1, len(metrics), figsize=(3.2 * len(metrics), 3.4))
    axes = np.atleast_1d(axes)
    rng = np.random.default_rng(0)  # horizontal jitter of the dots only
    for ax, m in zip(axes, metrics, strict=True):
        for j, c in enumerate(names):
            vals = [
                h["results"][c][m]
                for h in fleet["houses"]
                if isinstance(h["results"].get(c), dict)
                and h["results"][c].get(m) is not None
            ]
            if vals:
                ax.scatter(
                    j + rng.uniform(-0.15, 0.15, len(vals)),
                    vals,
                    s=12,
                    alpha=0.6,
                    color="#4477aa",
                )
            q = fleet["controllers"][c][m]
            if q["q50"] is not None:
                ax.vlines(j + 0.3, q["q10"], q["q90"], color="#222", lw=2)
                ax.plot(j + 0.3, q["q50"], "o", color="#cc3311", ms=5)
        ax.set_xticks(range(len(names)), names, rotation=30, ha="right")
        ax.set_title(KPI_LABELS.get(m, m), fontsize=9)
        ax.grid(axis="y", alpha=0.3)
    fig.suptitle("houses (dots); 10-90 % range (bar) and median (red)", fontsize=9)
    fig.tight_layout()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def write_fleet_report(fleet: dict[str, Any], out_dir: str | Path) -> Path:
    """``out_dir/index.html``: configuration, per-controller table, figure, houses.

    Parameters
    ----------
    fleet : dict
        The contents of ``fleet.json``.
    out_dir : str or Path

    Returns
    -------
    Path
        The page.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    metrics = fleet["metrics"]
    kpis = {
        c: {m: e[m]["mean"] for m in metrics} | {"houses": e["n_houses"]}
        for c, e in fleet["controllers"].items()
    }
    quant = [
        {
            "controller": c,
            "metric": KPI_LABELS.get(m, m),
            "houses": e["n_houses"],
            **{k: e[m][k] for k in ("mean", "q10", "q50", "q90")},
        }
        for c, e in fleet["controllers"].items()
        for m in metrics
    ]
    houses = []
    for h in fleet["houses"]:
        row: dict[str, Any] = {
            "house": h["house_id"],
            "heat pump": h["heat_pump"],
            "size [kW el]": h["heat_pump_size"],
            "UA [kW/K]": h["ua_kw_per_k"],
            "window [m²]": h["building"].get("window_area"),
            "floor [m²]": h["building"].get("floor_area"),
        }
        for c, r in h["results"].items():
            row[f"{c} K·h"] = r["discomfort_kh"] if isinstance(r, dict) else r
        houses.append(row)
    figures = []
    if any(e["n_houses"] for e in fleet["controllers"].values()):
        plot_fleet_distributions(fleet, out / "fleet_distributions.png")
        figures.append(
            (
                "Distributions over the houses",
                "fleet_distributions.png",
                "Each dot is a house; the bar spans the 10 and 90 % quantiles and "
                "the red dot is the median (fleet.json).",
            )
        )
    tables: list[tuple[str, Any]] = [
        ("Per-controller quantiles over the houses", quant),
        ("Houses", houses),
    ]
    if fleet["failures"]:
        tables.append(
            (
                "Failed tasks",
                [
                    {k: f[k] for k in ("house_id", "controller", "attempts", "error")}
                    for f in fleet["failures"]
                ],
            )
        )
    eng = fleet["engine"]
    notes = [
        f"{fleet['n_tasks']} tasks ({fleet['config']['n_houses']} houses × "
        f"{len(fleet['config']['controllers'])} controllers): {fleet['n_run']} run "
        f"here, {fleet['n_resumed']} resumed, {fleet['n_failed']} failed.",
        f"Engine {eng['scheduler']} with {eng['n_workers']} worker(s): "
        f"{eng['wall_s']:.1f} s for the tasks run here.",
    ]
    if fleet["failures"]:
        notes.append(
            f"Skipped in the distributions: {fleet['n_failed']} failed task(s), "
            "listed under Failed tasks."
        )
    return write_report(
        out,
        title="Fleet closed-loop report",
        config=fleet["config"],
        kpis=kpis,
        figures=figures,
        tables=tables,
        notes=notes,
    )
