"""Figures of a closed-loop run: the controllers on the plant, one-step intervals.

Conventions (canvas, time axes): :mod:`bayes_ccr.report.canvas`.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np
import pandas as pd

from bayes_ccr.control.records import interval_keys, median_key
from bayes_ccr.report.canvas import (
    BAND_COLOR,
    COMFORT_COLOR,
    TEMP_LABEL,
    as_times,
    new_figure,
    outside_legend,
    save_png,
    time_axis,
)

__all__ = [
    "plot_closed_loop",
    "plot_one_step_intervals",
]


def plot_closed_loop(
    trajectories: Mapping[str, pd.DataFrame], path: str | Path
) -> Path:
    """Room temperature (top) and power (bottom) of each controller over the run.

    Parameters
    ----------
    trajectories : dict of str to DataFrame
        Controller name -> ``trajectories.csv`` frame indexed by time with columns
        ``room_temperature``, ``power``, and (from any one frame) ``setpoint``,
        ``comfort_lower``, ``comfort_upper``.
    path : str or Path

    Returns
    -------
    Path
    """
    if not trajectories:
        raise ValueError("no trajectories to plot")
    fig, axes = new_figure(
        2, 1, size=(9.0, 6.0), sharex=True, gridspec_kw={"height_ratios": [3, 2]}
    )
    top, bottom = axes[0, 0], axes[1, 0]
    first = next(iter(trajectories.values()))
    t = as_times(first.index)
    if {"comfort_lower", "comfort_upper"} <= set(first.columns):
        top.fill_between(
            t,
            first["comfort_lower"],
            first["comfort_upper"],
            step="post",
            color=COMFORT_COLOR,
            alpha=0.12,
            lw=0,
            label="comfort band",
        )
    if "setpoint" in first.columns:
        top.step(
            t,
            first["setpoint"],
            where="post",
            color=COMFORT_COLOR,
            ls="--",
            lw=1.2,
            label="setpoint",
        )
    colors = [f"C{i}" for i in (0, 1, 3, 4, 5, 6, 7, 8, 9)]
    for i, (name, df) in enumerate(trajectories.items()):
        ti = as_times(df.index)
        col = colors[i % len(colors)]
        top.plot(ti, df["room_temperature"], color=col, lw=1.2, label=name)
        bottom.step(
            ti, df["power"], where="post", color=col, lw=1.0, label=name, alpha=0.85
        )
    top.set_ylabel(TEMP_LABEL)
    bottom.set_ylabel("power [kW]")
    top.grid(alpha=0.3)
    time_axis(bottom, t, None)
    outside_legend(top)
    outside_legend(bottom)
    top.set_title("Closed loop on the plant emulator")
    return save_png(fig, path)


def plot_one_step_intervals(traj: pd.DataFrame, path: str | Path) -> Path:
    """CCR-MPC's one-step-ahead 90% interval against the realised measurement.

    The interval recorded at step ``k`` (``lead1_lo90`` / ``lead1_hi90``) predicts
    the measurement read at step ``k + 1``, so it is drawn one row later.

    Parameters
    ----------
    traj : DataFrame
        A CCR-MPC ``trajectories.csv`` frame with ``measured_temperature`` and
        ``lead1_lo90``, ``lead1_hi90`` (``lead1_lo50``, ``lead1_hi50``,
        ``lead1_median`` are drawn when present).
    path : str or Path

    Returns
    -------
    Path
    """
    lo90, hi90 = interval_keys(1, 0.9)
    lo50, hi50 = interval_keys(1, 0.5)
    med = median_key(1)
    need = {"measured_temperature", lo90, hi90}
    missing = need - set(traj.columns)
    if missing:
        raise ValueError(f"trajectories lack columns {sorted(missing)}")
    t = as_times(traj.index)
    shifted = traj[[c for c in (lo90, hi90, lo50, hi50, med) if c in traj]].shift(1)
    y = traj["measured_temperature"].to_numpy(float)
    lo, hi = (
        shifted[lo90].to_numpy(float),
        shifted[hi90].to_numpy(float),
    )
    ok = np.isfinite(lo) & np.isfinite(hi)
    inside = ok & (y >= lo) & (y <= hi)
    cover = inside.sum() / max(ok.sum(), 1)
    fig, axes = new_figure(
        2, 1, size=(9.0, 5.6), sharex=True, gridspec_kw={"height_ratios": [3, 2]}
    )
    ax, res = axes[0, 0], axes[1, 0]
    ax.fill_between(
        t, lo, hi, color=BAND_COLOR, alpha=0.25, lw=0, label="90% one-step interval"
    )
    has50 = {lo50, hi50} <= set(shifted.columns)
    if has50:
        ax.fill_between(
            t,
            shifted[lo50],
            shifted[hi50],
            color=BAND_COLOR,
            alpha=0.4,
            lw=0,
            label="50% interval",
        )
    centre = shifted[med].to_numpy(float) if med in shifted.columns else 0.5 * (lo + hi)
    if med in shifted.columns:
        ax.plot(t, centre, color=BAND_COLOR, lw=1.0, label="predictive median")
    ax.plot(t, y, color="black", lw=0.8, label="measured")
    miss = ok & ~inside
    for a, yy in ((ax, y), (res, y - centre)):
        a.plot(
            t[miss],
            yy[miss],
            ls="none",
            marker="o",
            ms=3.5,
            color="tab:red",
            label="outside the 90% interval",
        )
    ax.set_ylabel("measured room\ntemperature [°C]")
    ax.grid(alpha=0.3)
    outside_legend(ax)
    # The intervals are narrow next to the setpoint steps: show them centred too.
    res.fill_between(
        t,
        lo - centre,
        hi - centre,
        color=BAND_COLOR,
        alpha=0.25,
        lw=0,
        label="90% interval",
    )
    if has50:
        res.fill_between(
            t,
            shifted[lo50] - centre,
            shifted[hi50] - centre,
            color=BAND_COLOR,
            alpha=0.4,
            lw=0,
            label="50% interval",
        )
    res.axhline(0.0, color=BAND_COLOR, lw=1.0)
    res.plot(t, y - centre, color="black", lw=0.8, label="measured - median")
    res.set_ylabel("measured minus\nmedian [K]")
    time_axis(res, t, None)
    ax.set_title(
        f"One-step-ahead predictive intervals: 90% coverage {cover:.0%} "
        f"over {int(ok.sum())} steps"
    )
    return save_png(fig, path)
