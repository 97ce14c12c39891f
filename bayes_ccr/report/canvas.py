"""Figure plumbing shared by the report's figures: canvas, PNG, time axes, bands.

Every figure draws on its own ``matplotlib.figure.Figure`` with the Agg canvas
(no pyplot state, no display needed), labels its axes with units, and writes a
PNG at 110 dpi with constrained layout (about 9 x 4 inches unless a figure
needs another shape).  Times on the x axis may be numbers (hours ahead, say;
pass ``xlabel``) or datetimes (a concise date axis is used then).

Quantile dictionaries use the keys of :meth:`bayes_ccr.control.Plan.control_quantiles`:
``"0.05"``, ``"0.25"``, ``"0.5"``, ``"0.75"``, ``"0.95"``; the 50% band is
0.25-0.75 and the 90% band 0.05-0.95.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import matplotlib.dates as mdates
import numpy as np
import pandas as pd
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

if TYPE_CHECKING:
    from matplotlib.axes import Axes

__all__ = [
    "BAND_COLOR",
    "COMFORT_COLOR",
    "DPI",
    "POWER_LABEL",
    "SIZE",
    "TEMP_LABEL",
    "as_times",
    "draw_bands",
    "edges",
    "held",
    "is_datetime",
    "new_figure",
    "outside_legend",
    "quantile_of",
    "save_png",
    "time_axis",
]

DPI = 110
SIZE = (9.0, 4.0)
POWER_LABEL = "heat-pump electrical power [kW]"
TEMP_LABEL = "room temperature [°C]"
BAND_COLOR = "tab:blue"
COMFORT_COLOR = "tab:green"


def new_figure(
    nrows: int = 1, ncols: int = 1, size: tuple[float, float] = SIZE, **kw: Any
) -> tuple[Figure, Any]:
    """A Figure on the Agg canvas (no pyplot state) and its axes, never squeezed."""
    fig = Figure(figsize=size, dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, ncols, squeeze=False, **kw)
    return fig, axes


def save_png(fig: Figure, path: str | Path) -> Path:
    """Write ``fig`` as a PNG at :data:`DPI` (folders created); returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=DPI, format="png")
    return path


def as_times(times: Any) -> np.ndarray:
    """Times as a 1-D array: numbers, or datetime64 (object dates converted)."""
    t = np.asarray(times)
    if t.ndim != 1 or t.size == 0:
        raise ValueError(f"times must be a non-empty 1-D array, got shape {t.shape}")
    if t.dtype == object:
        t = pd.to_datetime(t).to_numpy()
    return t


def is_datetime(t: np.ndarray) -> bool:
    """Whether the times are datetimes (a date axis) rather than numbers."""
    return np.issubdtype(t.dtype, np.datetime64)


def edges(t: np.ndarray) -> np.ndarray:
    """Step edges: the times plus one more step, so the last value is drawn held."""
    step = (
        t[-1] - t[-2]
        if t.size > 1
        else (np.timedelta64(1, "h") if is_datetime(t) else 1.0)
    )
    return np.concatenate([t, [t[-1] + step]])


def held(values: np.ndarray) -> np.ndarray:
    """The values plus the last once more, to match :func:`edges`."""
    return np.concatenate([values, values[-1:]])


def time_axis(ax: Axes, t: np.ndarray, xlabel: str | None) -> None:
    """Label and tick the x axis for hours ahead or for dates, with a grid."""
    if is_datetime(t):
        loc = mdates.AutoDateLocator(minticks=3, maxticks=8)
        ax.xaxis.set_major_locator(loc)
        ax.xaxis.set_major_formatter(mdates.ConciseDateFormatter(loc))
        ax.set_xlabel(xlabel or "time")
    else:
        ax.set_xlabel(xlabel or "time ahead [h]")
    ax.grid(alpha=0.3)


def quantile_of(q: Mapping[str, Any], level: float) -> np.ndarray:
    """The quantile at ``level`` from a dict keyed ``"0.05"`` (or 0.05)."""
    for key in (f"{level:g}", str(level), level):
        if key in q:
            return np.asarray(q[key], dtype=float)  # type: ignore[index]
    raise KeyError(f"quantile {level:g} missing; have {sorted(map(str, q))}")


def outside_legend(ax: Axes, **kw: Any) -> None:
    """Legend to the right of the axes, so it never covers data."""
    ax.legend(
        loc="upper left",
        bbox_to_anchor=(1.01, 1.0),
        fontsize="small",
        frameon=False,
        **kw,
    )


def draw_bands(
    ax: Axes,
    x: np.ndarray,
    q: Mapping[float, np.ndarray],
    noun: str,
    step: Literal["pre", "post", "mid"] | None = None,
) -> None:
    """The 90% (light) and 50% (darker) bands of quantiles ``q`` keyed by level.

    ``noun`` names them in the legend ("band", "interval"); ``step="post"``
    draws held steps (then ``x`` are the :func:`edges` and ``q`` the
    :func:`held` values).
    """
    for lo, hi, alpha in ((0.05, 0.95, 0.2), (0.25, 0.75, 0.45)):
        ax.fill_between(
            x,
            q[lo],
            q[hi],
            step=step,
            color=BAND_COLOR,
            alpha=alpha,
            lw=0,
            label=f"{round(100 * (hi - lo))}% {noun}",
        )
