"""``bayes-ccr calibrate``: forward calibration report of a saved model on a file."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from bayes_ccr.commands.common import ConfigOption, fail, limit_threads

__all__ = ["calibrate"]


def calibrate(
    model: Annotated[
        Path, typer.Option("--model", help="Directory saved by `bayes-ccr fit`.")
    ],
    data: Annotated[
        Path,
        typer.Option(
            "--data", help="CSV or Parquet file with held-out rows (time order)."
        ),
    ],
    out: Annotated[Path, typer.Option("--out", help="Directory for the report.")],
    target: Annotated[
        str | None,
        typer.Option(help="Target column in the file (default: the model's)."),
    ] = None,
    config: Annotated[Path | None, ConfigOption()] = None,
) -> None:
    """Score a saved model's one-step predictive intervals on a data file.

    Builds the model's lagged features from the file, predicts every row after
    the first max-lag rows, and writes DIR/calibration.json (coverage of the 50,
    80, 90 and 95 % central intervals keyed "0.5" ... "0.95", widths, PIT
    statistic and p-value, CRPS, 90 % interval score, n), reliability.png,
    pit.png and calibration.md.  Use rows the model was not fitted on: a
    later block in time.
    """
    from bayes_ccr.calibration.report import write_calibration_report
    from bayes_ccr.ccr.io import ModelFormatError
    from bayes_ccr.control.lags import make_lagged
    from bayes_ccr.control.model import DynamicModel
    from bayes_ccr.data import DataError, load_csv

    limit_threads()
    try:
        if not model.is_dir():
            raise FileNotFoundError(f"{model}: not a model directory")
        dyn = DynamicModel.load(model)
        spec = dyn.spec
        ds = load_csv(
            data,
            target=target or spec.target,
            inputs=list(spec.exogenous),
            controls=list(spec.controls),
        )
        frame = ds.frame.rename(columns={ds.target: spec.target})
        ds.require_rows(spec.max_lag + 25, "calibration (25 scored rows)")
        X, y, _ = make_lagged(frame, spec)
        dist = dyn.predict_dist(X)
        summary = write_calibration_report(
            y,
            dist,
            out,
            extra={"model": str(model), "data": str(data), "target": spec.target},
        )
    except (DataError, ModelFormatError, ValueError, OSError, KeyError) as exc:
        fail(str(exc))
        return
    cov = ", ".join(f"{k}: {v:.3f}" for k, v in summary["coverage"].items())
    typer.echo(
        f"{summary['n']} rows; coverage {cov}; PIT p = {summary['pit_pvalue']:.3g}; "
        f"CRPS {summary['crps']:.4g}; report in {out}"
    )
