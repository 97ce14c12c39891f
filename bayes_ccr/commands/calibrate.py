"""``bayes-ccr calibrate``: forward calibration report of a saved model on a file."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from bayes_ccr.commands.common import (
    Config,
    check_choice,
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
    recalibrate: Annotated[
        str | None,
        typer.Option(
            "--recalibrate",
            help=(
                "Recalibrate on the first --calibration-fraction of the rows "
                "(conformal or mondrian), score the rest."
            ),
        ),
    ] = None,
    calibration_fraction: Annotated[
        float | None,
        typer.Option(
            "--calibration-fraction",
            help="Share of the rows (the earliest) --recalibrate fits on [0.5].",
        ),
    ] = None,
    time_column: TimeColumn = None,
    date_format: DateFormat = None,
    drop_invalid: DropInvalid = False,
    config: Config = None,
) -> None:
    """Score a saved model's one-step predictive intervals on a data file.

    Builds the model's lagged features from the file, predicts every row after
    the first max-lag rows, and writes DIR/calibration.json (coverage of the 50,
    80, 90 and 95 % central intervals keyed "0.5" ... "0.95", widths, PIT
    statistic and p-value, CRPS, 90 % interval score, n), reliability.png,
    pit.png and calibration.md.  Use rows the model was not fitted on: a
    later block in time.

    With --recalibrate METHOD the model (not refitted) is recalibrated on the
    earliest --calibration-fraction of those rows, max-lag rows are skipped,
    and the report scores the later rest; calibration.json then holds the
    recalibrated numbers, and "recalibration" the method, the row counts and
    the model's own numbers on the same scored rows ("before").  Either
    method gives the model a conformal variance factor, so every number (PIT
    and CRPS too) is the recalibrated mixture's.  A model saved with a
    calibration uses it as is.

    The file's rows must be evenly spaced, consecutive (rows dropped by
    --drop-invalid would be bridged by the lags) and of the model's time step
    (a model saved before steps were recorded is not checked). The report is
    written under a temporary name and renamed into OUT at the end.
    """
    from bayes_ccr.calibration.report import (
        calibration_summary,
        write_calibration_report,
    )
    from bayes_ccr.ccr.estimator import RECALIBRATION_METHODS
    from bayes_ccr.ccr.io import ModelFormatError
    from bayes_ccr.control.lags import make_lagged
    from bayes_ccr.control.model import DynamicModel
    from bayes_ccr.data import DataError

    check_choice("--recalibrate", recalibrate, RECALIBRATION_METHODS)
    if calibration_fraction is not None and recalibrate is None:
        fail("--calibration-fraction needs --recalibrate METHOD")
    fraction = 0.5 if calibration_fraction is None else calibration_fraction
    if not 0.0 < fraction < 1.0:
        fail(f"--calibration-fraction must lie in (0, 1), got {fraction}")
    check_out_dir(out)
    if not model.is_dir():
        fail(f"--model {model}: not a model directory")
    from bayes_ccr.commands.planning import check_model_step

    try:
        dyn = DynamicModel.load(model)
    except (ModelFormatError, ValueError, OSError) as exc:
        fail(f"--model {model}: {exc}")
    spec = dyn.spec
    ds, notes = read_or_fail(
        data,
        target=target or spec.target,
        inputs=list(spec.exogenous),
        controls=list(spec.controls),
        time_column=time_column,
        date_format=date_format,
        drop_invalid=drop_invalid,
    )
    purpose = "calibration (25 scored rows)"
    require_rows(ds, spec.max_lag, 25, purpose, "the model's lagged features")
    if ds.step is not None:
        check_model_step(dyn, ds.step, str(data))
    for note in notes:
        typer.echo(f"note: {note}", err=True)
    limit_threads()
    try:
        frame = ds.frame.rename(columns={ds.target: spec.target})
        X, y, _ = make_lagged(frame, spec)
        extra: dict[str, Any] = {
            "model": str(model),
            "data": str(data),
            "target": spec.target,
        }
        est = dyn.estimator
        if recalibrate is not None:
            n_cal = round(fraction * len(y))
            start = n_cal + spec.max_lag
            if len(y) - start < 25:
                raise ValueError(
                    f"--calibration-fraction {fraction} of {len(y)} "
                    f"rows leaves {max(len(y) - start, 0)} to score; 25 are needed"
                )
            est.set_params(calibration=recalibrate).recalibrate(X[:n_cal], y[:n_cal])
            X, y = X[start:], y[start:]
            before = calibration_summary(y, est.predict_dist(X, calibrated=False))
            extra["recalibration"] = {
                "method": recalibrate,
                "n_calibration": int(n_cal),
                "n_gap": int(spec.max_lag),
                "before": before,
            }
        elif getattr(est, "calibration", None) in RECALIBRATION_METHODS:
            extra["recalibration"] = {
                "method": est.calibration,
                "from_model": True,
                "n_calibration": int(est.calibration_["rows"]),
            }
        dist = dyn.predict_dist(X)
        with staged_dir(out) as tmp:
            summary = write_calibration_report(y, dist, tmp, extra=extra)
    except (DataError, ModelFormatError, ValueError, OSError, KeyError) as exc:
        fail(str(exc))
    cov = ", ".join(f"{k}: {v:.3f}" for k, v in summary["coverage"].items())
    how = f" after {recalibrate} recalibration" if recalibrate else ""
    typer.echo(
        f"{summary['n']} rows; coverage{how} {cov}; PIT p = "
        f"{summary['pit_pvalue']:.3g}; CRPS {summary['crps']:.4g}; report in {out}"
    )
