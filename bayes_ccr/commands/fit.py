"""``bayes-ccr fit``: fit BayesianCCR on any CSV and save it as data."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from bayes_ccr.commands.common import (
    Config,
    check_choice,
    check_count,
    check_out_dir,
    fail,
    limit_threads,
    staged_dir,
)
from bayes_ccr.commands.data import (
    DateFormat,
    DropInvalid,
    TimeColumn,
    read_or_fail,
    require_rows,
)

__all__ = ["EXPERTS", "EXPERT_NAMES", "GATE_NAMES", "fit"]

#: The expert and gate registries' names (tests keep them equal), known here
#: without importing torch, so that a bad name fails at once.
EXPERT_NAMES = ("gp", "sparse_gp", "bnn", "poly", "trend_gp")
GATE_NAMES = ("xgboost", "forest", "softmax")
#: What ``--expert`` takes (fit, closed-loop, fleet): auto picks by blocked CV.
EXPERTS = ("auto", *EXPERT_NAMES)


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
    expert: Annotated[
        str,
        typer.Option(
            help="auto | gp | sparse_gp | bnn | poly (auto: chosen by blocked CV)."
        ),
    ] = "auto",
    gate: Annotated[
        str,
        typer.Option(
            help="auto | xgboost | forest | softmax (auto: chosen by blocked CV)."
        ),
    ] = "auto",
    clusters: Annotated[
        int | None,
        typer.Option(help="Number of clusters (default: chosen by blocked CV)."),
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
    time_column: TimeColumn = None,
    date_format: DateFormat = None,
    drop_invalid: DropInvalid = False,
    config: Config = None,
) -> None:
    """Fit a BayesianCCR forward model (dynamic with lags, or static) and save it.

    The rows must be evenly spaced in time; the model records their step, and
    `control`, `closed-loop` and `calibrate` refuse data of another step. The
    saved directory holds JSON and npz files only (no pickle), written under a
    temporary name and renamed at the end; `control` and `closed-loop` reuse it
    with --model.
    """
    check_choice("--expert", expert, EXPERTS)
    check_choice("--gate", gate, ("auto", *GATE_NAMES))
    check_count("--clusters", clusters)
    check_count("--y-lags", y_lags, 0)
    check_count("--u-lags", u_lags, 0)
    check_count("--delay", delay, 0)
    check_count("--seed", seed, 0)
    check_out_dir(out)

    from bayes_ccr.data import DataError

    ds, notes = read_or_fail(
        data,
        target=target,
        inputs=inputs,
        controls=controls,
        time_column=time_column,
        date_format=date_format,
        drop_invalid=drop_invalid,
    )
    from bayes_ccr.control.lags import LagSpec

    spec = LagSpec(
        exogenous=ds.inputs,
        controls=ds.controls,
        target=ds.target,
        y_lags=y_lags,
        u_lags=u_lags if ds.controls else 0,
        control_delay=delay if ds.controls else 0,
    )
    lags = "a model with lags (--y-lags, --u-lags, --delay)"
    require_rows(ds, spec.max_lag, 20, "fitting", lags)
    for note in notes:
        typer.echo(f"note: {note}", err=True)

    from bayes_ccr.ccr import BayesianCCR
    from bayes_ccr.control.model import DynamicModel

    limit_threads()
    try:
        est = BayesianCCR(
            gate=gate, expert=expert, n_clusters=clusters, random_state=seed
        )
        model = DynamicModel(est, spec).fit(ds.frame, step=ds.step)
        with staged_dir(out) as tmp:
            model.save(tmp)
    except (DataError, ValueError, OSError) as exc:
        fail(str(exc))
    est = model.estimator
    typer.echo(
        f"fitted {est.expert_key_} experts ({est.structure_['chosen']}) on "
        f"{len(ds)} rows ({len(spec.feature_names())} features, {est.n_clusters_} "
        f"clusters, calibration {est.calibration}); saved to {out}"
    )
