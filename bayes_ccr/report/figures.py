"""The report's figures: one function per figure, plain arrays in, a PNG out.

Every function draws on its own ``matplotlib.figure.Figure`` with the Agg canvas
(no pyplot state, no display needed), labels its axes with units, and writes a PNG
of about 9 x 4 inches at 110 dpi with constrained layout. Times on the x axis may
be numbers (hours ahead, say; pass ``xlabel``) or datetimes (a concise date axis is
used then).

Quantile dictionaries use the keys of :meth:`bayes_ccr.control.Plan.control_quantiles`:
``"0.05"``, ``"0.25"``, ``"0.5"``, ``"0.75"``, ``"0.95"``; the 50% band is
0.25-0.75 and the 90% band 0.05-0.95.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import matplotlib.dates as mdates
import numpy as np
import numpy.typing as npt
import pandas as pd
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from scipy import stats

from bayes_ccr.control.records import interval_keys, median_key

if TYPE_CHECKING:
    import arviz
    from matplotlib.axes import Axes

__all__ = [
    "plot_closed_loop",
    "plot_control_bands",
    "plot_ies_objective",
    "plot_mcmc_diagnostics",
    "plot_one_step_intervals",
    "plot_pit",
    "plot_reliability",
    "plot_temperature_intervals",
]

DPI = 110
SIZE = (9.0, 4.0)
POWER_LABEL = "heat-pump electrical power [kW]"
TEMP_LABEL = "room temperature [°C]"
BAND_COLOR = "tab:blue"
COMFORT_COLOR = "tab:green"


# ----------------------------------------------------------------------- helpers
def _figure(
    nrows: int = 1, ncols: int = 1, size: tuple[float, float] = SIZE, **kw: Any
) -> tuple[Figure, Any]:
    fig = Figure(figsize=size, dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, ncols, squeeze=False, **kw)
    return fig, axes


def _save(fig: Figure, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=DPI, format="png")
    return path


def _as_times(times: Any) -> np.ndarray:
    t = np.asarray(times)
    if t.ndim != 1 or t.size == 0:
        raise ValueError(f"times must be a non-empty 1-D array, got shape {t.shape}")
    if t.dtype == object:
        t = pd.to_datetime(t).to_numpy()
    return t


def _is_datetime(t: np.ndarray) -> bool:
    return np.issubdtype(t.dtype, np.datetime64)


def _edges(t: np.ndarray) -> np.ndarray:
    """Step edges: the times plus one more step, so the last value is drawn held."""
    step = (
        t[-1] - t[-2]
        if t.size > 1
        else (np.timedelta64(1, "h") if _is_datetime(t) else 1.0)
    )
    return np.concatenate([t, [t[-1] + step]])


def _held(values: np.ndarray) -> np.ndarray:
    return np.concatenate([values, values[-1:]])


def _time_axis(ax: Axes, t: np.ndarray, xlabel: str | None) -> None:
    if _is_datetime(t):
        loc = mdates.AutoDateLocator(minticks=3, maxticks=8)
        ax.xaxis.set_major_locator(loc)
        ax.xaxis.set_major_formatter(mdates.ConciseDateFormatter(loc))
        ax.set_xlabel(xlabel or "time")
    else:
        ax.set_xlabel(xlabel or "time ahead [h]")
    ax.grid(alpha=0.3)


def _quantile(q: Mapping[str, Any], level: float) -> np.ndarray:
    for key in (f"{level:g}", str(level), level):
        if key in q:
            return np.asarray(q[key], dtype=float)  # type: ignore[index]
    raise KeyError(f"quantile {level:g} missing; have {sorted(map(str, q))}")


def _outside_legend(ax: Axes, **kw: Any) -> None:
    """Legend to the right of the axes, so it never covers data."""
    ax.legend(
        loc="upper left",
        bbox_to_anchor=(1.01, 1.0),
        fontsize="small",
        frameon=False,
        **kw,
    )


# ----------------------------------------------------------------------- figures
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
    t = _as_times(times)
    q = {lv: _quantile(quantiles, lv) for lv in (0.05, 0.25, 0.5, 0.75, 0.95)}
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
    fig, axes = _figure(
        n_controls, 1, size=(9.0, 3.2 + 1.8 * (n_controls - 1)), sharex=True
    )
    e = _edges(t)
    for c in range(n_controls):
        ax = axes[c, 0]
        ax.fill_between(
            e,
            _held(q[0.05][:, c]),
            _held(q[0.95][:, c]),
            step="post",
            color=BAND_COLOR,
            alpha=0.2,
            lw=0,
            label="90% band",
        )
        ax.fill_between(
            e,
            _held(q[0.25][:, c]),
            _held(q[0.75][:, c]),
            step="post",
            color=BAND_COLOR,
            alpha=0.45,
            lw=0,
            label="50% band",
        )
        ax.step(
            e,
            _held(q[0.5][:, c]),
            where="post",
            color=BAND_COLOR,
            lw=1.6,
            label="posterior median",
        )
        if app is not None:
            ax.step(
                e[: len(app) + 1],
                _held(app[:, c]),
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
        _outside_legend(ax)
        ax.grid(alpha=0.3)
    if n_controls > 1:
        fig.supylabel(POWER_LABEL)
    _time_axis(axes[-1, 0], t, xlabel)
    fig.suptitle("Posterior of the planned control over the horizon")
    return _save(fig, path)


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
    t = _as_times(times)
    q = {lv: _quantile(quantiles, lv).ravel() for lv in (0.05, 0.25, 0.5, 0.75, 0.95)}
    e = _edges(t)
    fig, axes = _figure()
    ax = axes[0, 0]
    ax.fill_between(
        e,
        _held(np.asarray(band_lower, float)),
        _held(np.asarray(band_upper, float)),
        step="post",
        color=COMFORT_COLOR,
        alpha=0.12,
        lw=0,
        label="comfort band",
    )
    ax.step(
        e,
        _held(np.asarray(setpoint, float)),
        where="post",
        color=COMFORT_COLOR,
        lw=1.4,
        ls="--",
        label="setpoint",
    )
    ax.fill_between(
        t, q[0.05], q[0.95], color=BAND_COLOR, alpha=0.2, lw=0, label="90% interval"
    )
    ax.fill_between(
        t, q[0.25], q[0.75], color=BAND_COLOR, alpha=0.45, lw=0, label="50% interval"
    )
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
    _time_axis(ax, t, xlabel)
    _outside_legend(ax)
    ax.set_title("Predicted room temperature over the horizon")
    return _save(fig, path)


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
    fig, axes = _figure(
        2, 1, size=(9.0, 6.0), sharex=True, gridspec_kw={"height_ratios": [3, 2]}
    )
    top, bottom = axes[0, 0], axes[1, 0]
    first = next(iter(trajectories.values()))
    t = _as_times(first.index)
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
        ti = _as_times(df.index)
        col = colors[i % len(colors)]
        top.plot(ti, df["room_temperature"], color=col, lw=1.2, label=name)
        bottom.step(
            ti, df["power"], where="post", color=col, lw=1.0, label=name, alpha=0.85
        )
    top.set_ylabel(TEMP_LABEL)
    bottom.set_ylabel("power [kW]")
    top.grid(alpha=0.3)
    _time_axis(bottom, t, None)
    _outside_legend(top)
    _outside_legend(bottom)
    top.set_title("Closed loop on the plant emulator")
    return _save(fig, path)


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
    t = _as_times(traj.index)
    shifted = traj[[c for c in (lo90, hi90, lo50, hi50, med) if c in traj]].shift(1)
    y = traj["measured_temperature"].to_numpy(float)
    lo, hi = (
        shifted[lo90].to_numpy(float),
        shifted[hi90].to_numpy(float),
    )
    ok = np.isfinite(lo) & np.isfinite(hi)
    inside = ok & (y >= lo) & (y <= hi)
    cover = inside.sum() / max(ok.sum(), 1)
    fig, axes = _figure(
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
    _outside_legend(ax)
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
    _time_axis(res, t, None)
    ax.set_title(
        f"One-step-ahead predictive intervals: 90% coverage {cover:.0%} "
        f"over {int(ok.sum())} steps"
    )
    return _save(fig, path)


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
    fig, axes = _figure(size=(5.4, 4.9))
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
    return _save(fig, path)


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
        :func:`bayes_ccr.metrics.pit_uniformity`).

    Returns
    -------
    Path
    """
    p = np.asarray(pit, dtype=float).ravel()
    p = p[np.isfinite(p)]
    if p.size == 0:
        raise ValueError("no finite PIT values")
    if n_bins is None:
        n_bins = int(np.clip(p.size // 20, 5, 20))
    width = 1.0 / n_bins
    lo, hi = stats.binom.interval(0.95, p.size, width)
    scale = 1.0 / (p.size * width)
    title = f"PIT histogram (n = {p.size})"
    if p.size >= 25:
        from bayes_ccr.metrics import pit_uniformity

        _, pval = pit_uniformity(np.clip(p, 0, 1), n_bins=n_bins)
        title += f", chi-square uniformity p = {pval:.2g}"
    fig, axes = _figure(size=(7.5, 4.0))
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
    _outside_legend(ax)
    ax.set_title(title)
    return _save(fig, path)


def plot_ies_objective(
    iterations: Mapping[str, npt.ArrayLike],
    path: str | Path,
    *,
    method: str = "LM-IES",
) -> Path:
    """The ensemble smoother's objective (and data mismatch) per iteration, log y.

    Parameters
    ----------
    iterations : dict of str to array of shape (n_iterations,)
        ``Posterior.iterations``: ``objective`` and/or ``data_mismatch``; when
        ``accepted`` is there, rejected trial steps are marked.
    path : str or Path
    method : str
        Name of the smoother, for the title.

    Returns
    -------
    Path
    """
    series = {
        k: np.asarray(iterations[k], dtype=float)
        for k in ("objective", "data_mismatch")
        if k in iterations
    }
    if not series:
        raise ValueError(
            f"iterations hold neither 'objective' nor 'data_mismatch': "
            f"{sorted(iterations)}"
        )
    accepted = None
    if "accepted" in iterations:
        accepted = np.asarray(iterations["accepted"], dtype=bool)
    labels = {
        "objective": "objective (mean over members)",
        "data_mismatch": "normalised data mismatch",
    }
    fig, axes = _figure(size=(8.0, 4.0))
    ax = axes[0, 0]
    for i, (k, v) in enumerate(series.items()):
        it = np.arange(v.size)
        ok = np.isfinite(v) & (v > 0)
        ax.plot(it[ok], v[ok], marker="o", ms=4, lw=1.4, color=f"C{i}", label=labels[k])
        if accepted is not None and accepted.size == v.size:
            rej = ok & ~accepted
            if rej.any():
                ax.plot(
                    it[rej],
                    v[rej],
                    ls="none",
                    marker="x",
                    ms=8,
                    mew=2,
                    color="tab:red",
                    label="rejected step" if i == 0 else None,
                )
    ax.set_yscale("log")
    ax.set_xlabel("iteration (0 = prior ensemble) [-]")
    ax.set_ylabel("value [-] (log scale)")
    ax.xaxis.get_major_locator().set_params(integer=True)
    ax.grid(alpha=0.3, which="both")
    _outside_legend(ax)
    ax.set_title(f"{method} convergence")
    return _save(fig, path)


def plot_mcmc_diagnostics(
    idata: arviz.InferenceData,
    path: str | Path,
    *,
    var_name: str = "theta",
    max_params: int = 4,
    unit: str | None = None,
) -> Path:
    """Trace and rank plots (arviz) for the first few parameters.

    Parameters
    ----------
    idata : arviz.InferenceData
        With a ``posterior`` group holding ``var_name`` (chain, draw, param).
    path : str or Path
    var_name : str
        Posterior variable to plot.
    max_params : int
        At most this many parameters (the first ones) are drawn, one row each:
        trace on the left, rank histogram per chain on the right.
    unit : str, optional
        Unit of the parameters, for the trace axes (``"kW"`` for control blocks).

    Returns
    -------
    Path
    """
    import arviz as az

    da = idata.posterior[var_name]  # type: ignore[attr-defined]
    extra = [d for d in da.dims if d not in ("chain", "draw")]
    n_params = int(np.prod([da.sizes[d] for d in extra])) if extra else 1
    k = max(1, min(max_params, n_params))
    coords = {extra[0]: list(range(k))} if extra else {}
    fig, axes = _figure(k, 2, size=(9.0, 1.0 + 1.6 * k))
    draws = da.transpose("chain", "draw", *extra).values.reshape(
        da.sizes["chain"], da.sizes["draw"], -1
    )
    for i in range(k):
        ax = axes[i, 0]
        if i:
            ax.sharex(axes[0, 0])
        for c in range(draws.shape[0]):
            ax.plot(draws[c, :, i], lw=0.7, alpha=0.8, color=f"C{c}")
        ax.set_ylabel(f"{var_name}[{i}]" + (f" [{unit}]" if unit else ""))
        ax.grid(alpha=0.3)
        if i == 0:
            # No legend over the traces: colours match the rank plot's chains.
            ax.set_title("trace (colour = chain, as on the right)")
        if i == k - 1:
            ax.set_xlabel("draw [-]")
        else:
            ax.tick_params(labelbottom=False)
    az.plot_rank(idata, var_names=[var_name], coords=coords, ax=axes[:, 1], kind="bars")
    for i in range(k):
        ax = axes[i, 1]
        ax.set_title("rank per chain" if i == 0 else "")
        ax.set_ylabel("chain", fontsize="medium")
        ax.tick_params(labelsize="medium")
        if i < k - 1:
            ax.set_xlabel("")
        else:
            ax.set_xlabel("rank of all draws [-]", fontsize="medium")
    fig.suptitle(
        f"MCMC diagnostics ({da.sizes['chain']} chains x "
        f"{da.sizes['draw']} draws; first {k} of {n_params} parameters)"
    )
    return _save(fig, path)
