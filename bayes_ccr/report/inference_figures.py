"""Figures of the inverse methods: the smoother's objective, MCMC trace and rank plots.

Conventions (canvas): :mod:`bayes_ccr.report.canvas`.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

if TYPE_CHECKING:
    import arviz

from bayes_ccr.report.canvas import (
    new_figure,
    outside_legend,
    save_png,
)

__all__ = [
    "plot_ies_objective",
    "plot_mcmc_diagnostics",
]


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
    fig, axes = new_figure(size=(8.0, 4.0))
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
    outside_legend(ax)
    ax.set_title(f"{method} convergence")
    return save_png(fig, path)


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
    fig, axes = new_figure(k, 2, size=(9.0, 1.0 + 1.6 * k))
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
    return save_png(fig, path)
