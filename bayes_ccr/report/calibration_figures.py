"""Figures of forward calibration on held-out data: reliability diagram, PIT histogram.

Conventions (canvas): :mod:`bayes_ccr.report.canvas`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import numpy.typing as npt
from scipy import stats

from bayes_ccr.metrics import pit_bins, pit_uniformity
from bayes_ccr.report.canvas import (
    new_figure,
    outside_legend,
    save_png,
)

__all__ = [
    "plot_pit",
    "plot_reliability",
]


def plot_reliability(
    nominal: npt.ArrayLike, empirical: npt.ArrayLike, n: int, path: str | Path
) -> Path:
    """Reliability diagram: empirical against nominal coverage of central intervals.

    Parameters
    ----------
    nominal, empirical : array of shape (n_levels,)
        Nominal levels and the fraction of held-out values inside each interval.
    n : int
        Number of held-out values; sets the binomial 95% band around the diagonal
        (what a calibrated model's coverage scatters within).
    path : str or Path

    Returns
    -------
    Path
    """
    nom = np.asarray(nominal, dtype=float).ravel()
    emp = np.asarray(empirical, dtype=float).ravel()
    if nom.shape != emp.shape:
        raise ValueError(f"nominal {nom.shape} and empirical {emp.shape} differ")
    if n < 1:
        raise ValueError(f"n must be positive, got {n}")
    grid = np.linspace(0.0, 1.0, 201)
    lo, hi = stats.binom.interval(0.95, n, grid)
    fig, axes = new_figure(size=(5.4, 4.9))
    ax = axes[0, 0]
    ax.fill_between(
        grid,
        lo / n,
        hi / n,
        color="0.6",
        alpha=0.3,
        lw=0,
        label=f"binomial 95% band (n = {n})",
    )
    ax.plot([0, 1], [0, 1], color="0.3", ls="--", lw=1.0, label="perfect calibration")
    ax.plot(nom, emp, color="tab:red", marker="o", lw=1.4, label="forward model")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    ax.set_aspect("equal")
    ax.set_xlabel("nominal coverage of central interval [-]")
    ax.set_ylabel("empirical coverage [-]")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left", fontsize="small")
    ax.set_title("Reliability on held-out data")
    return save_png(fig, path)


def plot_pit(
    pit: npt.ArrayLike, path: str | Path, *, n_bins: int | None = None
) -> Path:
    """PIT histogram with the uniform density and its binomial 95% band.

    Parameters
    ----------
    pit : array
        Probability integral transform values in [0, 1].
    path : str or Path
    n_bins : int, optional
        Default: about n/20, between 5 and 20 (as
        :func:`bayes_ccr.metrics.pit_bins`).

    Returns
    -------
    Path
    """
    p = np.asarray(pit, dtype=float).ravel()
    p = p[np.isfinite(p)]
    if p.size == 0:
        raise ValueError("no finite PIT values")
    if n_bins is None:
        n_bins = pit_bins(p.size)
    width = 1.0 / n_bins
    lo, hi = stats.binom.interval(0.95, p.size, width)
    scale = 1.0 / (p.size * width)
    title = f"PIT histogram (n = {p.size})"
    if p.size >= 25:
        _, pval = pit_uniformity(np.clip(p, 0, 1), n_bins=n_bins)
        title += f", chi-square uniformity p = {pval:.2g}"
    fig, axes = new_figure(size=(7.5, 4.0))
    ax = axes[0, 0]
    ax.axhspan(
        lo * scale, hi * scale, color="0.6", alpha=0.3, lw=0, label="binomial 95% band"
    )
    ax.hist(
        p,
        bins=n_bins,
        range=(0, 1),
        density=True,
        color="tab:blue",
        alpha=0.75,
        edgecolor="white",
        label="PIT",
    )
    ax.axhline(1.0, color="0.2", ls="--", lw=1.0, label="uniform")
    ax.set_xlim(0, 1)
    ax.set_xlabel("PIT value [-]")
    ax.set_ylabel("density [-]")
    ax.grid(alpha=0.3, axis="y")
    outside_legend(ax)
    ax.set_title(title)
    return save_png(fig, path)
