"""Figures of one plan over the horizon: posterior control bands, temperature intervals.

Conventions (canvas, quantile keys, time axes): :mod:`bayes_ccr.report.canvas`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import numpy.typing as npt

from bayes_ccr.report.canvas import (
    BAND_COLOR,
    COMFORT_COLOR,
    POWER_LABEL,
    TEMP_LABEL,
    as_times,
    draw_bands,
    edges,
    held,
    new_figure,
    outside_legend,
    quantile_of,
    save_png,
    time_axis,
)

__all__ = [
    "plot_control_bands",
    "plot_temperature_intervals",
]


def plot_control_bands(
    times: npt.ArrayLike,
    quantiles: Mapping[str, npt.ArrayLike],
    path: str | Path,
    *,
    applied: npt.ArrayLike | None = None,
    bounds: tuple[npt.ArrayLike, npt.ArrayLike] | None = None,
    xlabel: str | None = None,
    control_names: Sequence[str] | None = None,
) -> Path:
    """Posterior control bands (50% and 90%) over the horizon, as held steps.

    Parameters
    ----------
    times : array of shape (horizon,)
        Start of each control step (hours ahead, or datetimes).
    quantiles : dict of str to array of shape (horizon,) or (horizon, n_controls)
        Per-step control quantiles keyed ``"0.05"`` ... ``"0.95"``.
    path : str or Path
        PNG to write.
    applied : array of shape (n_applied,) or (n_applied, n_controls), optional
        The control actually applied over the first ``n_applied <= horizon`` steps
        (one step in a receding-horizon loop), drawn in black.
    bounds : (lower, upper), optional
        Control bounds (scalars or one per control), drawn dashed.
    xlabel : str, optional
        x-axis label (default "time ahead [h]" or "time").
    control_names : sequence of str, optional
        Panel titles when there are several controls.

    Returns
    -------
    Path
        ``path``.
    """
    t = as_times(times)
    q = {lv: quantile_of(quantiles, lv) for lv in (0.05, 0.25, 0.5, 0.75, 0.95)}
    q = {lv: v.reshape(len(t), -1) for lv, v in q.items()}
    n_controls = q[0.5].shape[1]
    app = None
    if applied is not None:
        flat = np.asarray(applied, dtype=float).ravel()
        if flat.size % n_controls:
            raise ValueError(
                f"applied has {flat.size} values, not a multiple of the "
                f"{n_controls} controls"
            )
        # A receding-horizon loop applies only the first step(s) of the plan.
        app = flat.reshape(-1, n_controls)[: len(t)]
    fig, axes = new_figure(
        n_controls, 1, size=(9.0, 3.2 + 1.8 * (n_controls - 1)), sharex=True
    )
    e = edges(t)
    for c in range(n_controls):
        ax = axes[c, 0]
        draw_bands(ax, e, {lv: held(v[:, c]) for lv, v in q.items()}, "band", "post")
        ax.step(
            e,
            held(q[0.5][:, c]),
            where="post",
            color=BAND_COLOR,
            lw=1.6,
            label="posterior median",
        )
        if app is not None:
            ax.step(
                e[: len(app) + 1],
                held(app[:, c]),
                where="post",
                color="black",
                lw=1.8,
                label="applied control",
            )
        if bounds is not None:
            lo = np.broadcast_to(np.asarray(bounds[0], dtype=float), (n_controls,))
            hi = np.broadcast_to(np.asarray(bounds[1], dtype=float), (n_controls,))
            for v, name in ((lo[c], "lower bound"), (hi[c], "upper bound")):
                ax.axhline(v, color="0.35", ls="--", lw=1.0, label=name)
            pad = 0.05 * max(hi[c] - lo[c], 1e-9)
            ax.set_ylim(lo[c] - pad, hi[c] + pad)
        ax.set_ylabel(POWER_LABEL if n_controls == 1 else "power [kW]")
        if control_names is not None and n_controls > 1:
            ax.set_title(control_names[c], fontsize="medium")
        outside_legend(ax)
        ax.grid(alpha=0.3)
    if n_controls > 1:
        fig.supylabel(POWER_LABEL)
    time_axis(axes[-1, 0], t, xlabel)
    fig.suptitle("Posterior of the planned control over the horizon")
    return save_png(fig, path)


def plot_temperature_intervals(
    times: npt.ArrayLike,
    quantiles: Mapping[str, npt.ArrayLike],
    setpoint: npt.ArrayLike,
    band_lower: npt.ArrayLike,
    band_upper: npt.ArrayLike,
    path: str | Path,
    *,
    realised: npt.ArrayLike | None = None,
    xlabel: str | None = None,
) -> Path:
    """Predicted room-temperature intervals against setpoint and comfort band.

    Parameters
    ----------
    times : array of shape (horizon,)
    quantiles : dict of str to array of shape (horizon,)
        Predictive temperature quantiles keyed ``"0.05"`` ... ``"0.95"``.
    setpoint, band_lower, band_upper : array of shape (horizon,)
        Setpoint and comfort band per step (°C), drawn as held steps.
    path : str or Path
    realised : array of shape (horizon,), optional
        What the plant's room temperature did.
    xlabel : str, optional

    Returns
    -------
    Path
    """
    t = as_times(times)
    q = {lv: quantile_of(quantiles, lv).ravel() for lv in (0.05, 0.25, 0.5, 0.75, 0.95)}
    e = edges(t)
    fig, axes = new_figure()
    ax = axes[0, 0]
    ax.fill_between(
        e,
        held(np.asarray(band_lower, float)),
        held(np.asarray(band_upper, float)),
        step="post",
        color=COMFORT_COLOR,
        alpha=0.12,
        lw=0,
        label="comfort band",
    )
    ax.step(
        e,
        held(np.asarray(setpoint, float)),
        where="post",
        color=COMFORT_COLOR,
        lw=1.4,
        ls="--",
        label="setpoint",
    )
    draw_bands(ax, t, q, "interval")
    ax.plot(t, q[0.5], color=BAND_COLOR, lw=1.6, label="predictive median")
    if realised is not None:
        ax.plot(
            t,
            np.asarray(realised, float).ravel(),
            color="black",
            lw=1.2,
            marker=".",
            ms=4,
            label="realised (plant)",
        )
    ax.set_ylabel(TEMP_LABEL)
    time_axis(ax, t, xlabel)
    outside_legend(ax)
    ax.set_title("Predicted room temperature over the horizon")
    return save_png(fig, path)
