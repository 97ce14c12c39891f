"""``bayes-ccr fit``: fit BayesianCCR on any CSV and save it as data."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from bayes_ccr.commands.common import ConfigOption, fail, limit_threads

__all__ = ["fit"]


def fit(
    data: Annotated[
        Path, typer.Argument(help="CSV or Parquet file with a time column.")
    ],
    target: Annotated[str, typer.Option(help="Target column (room temperature).")],
    out: Annotated[Path, typer.Option("--out", help="Directory to save the model in.")],
    inputs: Annotated[
        list[str] | None,
        typer.Option(
            "--input", help="Exogenous input column (repeat; default: all others)."
        ),
    ] = None,
    controls: Annotated[
        list[str] | None, typer.Option("--control", help="Control column (repeat).")
    ] = None,
    expert: Annotated[str, typer.Option(help="gp | sparse_gp | bnn | poly.")] = "gp",
    gate: Annotated[str, typer.Option(help="xgboost | forest | softmax.")] = "softmax",
    clusters: Annotated[
        int | None,
        typer.Option(help="Number of clusters (default: chosen by silhouette)."),
    ] = None,
    y_lags: Annotated[
        int, typer.Option(help="Lagged targets (0 = the paper's static map).")
    ] = 2,
    u_lags: Annotated[int, typer.Option(help="Control lags beyond the first.")] = 8,
    delay: Annotated[
        int, typer.Option(help="Steps before a control shows in the target.")
    ] = 1,
    seed: Annotated[
        int, typer.Option(help="Seed of clustering, gate and experts.")
    ] = 0,
    config: Annotated[Path | None, ConfigOption()] = None,
) -> None:
    """Fit a BayesianCCR forward model (dynamic with lags, or static) and save it.

    The saved directory holds JSON and npz files only (no pickle); `control` and
    `closed-loop` reuse it with --model.
    """
    from bayes_ccr.ccr import BayesianCCR
    from bayes_ccr.control.lags import LagSpec
    from bayes_ccr.control.model import DynamicModel
    from bayes_ccr.data import DataError, load_csv

    limit_threads()
    try:
        ds = load_csv(data, target=target, inputs=inputs, controls=controls)
        spec = LagSpec(
            exogenous=ds.inputs,
            controls=ds.controls,
            target=ds.target,
            y_lags=y_lags,
            u_lags=u_lags if ds.controls else 0,
            control_delay=delay if ds.controls else 0,
        )
        ds.require_rows(spec.max_lag + 20, "fitting")
        est = BayesianCCR(
            gate=gate, expert=expert, n_clusters=clusters, random_state=seed
        )
        model = DynamicModel(est, spec).fit(ds.frame)
        model.save(out)
    except (DataError, ValueError, OSError) as exc:
        fail(str(exc))
        return
    typer.echo(
        f"fitted {expert} experts on {len(ds)} rows "
        f"({len(spec.feature_names())} features, {model.estimator.n_clusters_} "
        f"clusters); saved to {out}"
    )
