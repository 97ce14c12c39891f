"""``bayes-ccr data inspect``: print a file's parsed schema and its problems."""

from __future__ import annotations

import json
import warnings
from pathlib import Path
from typing import Annotated

import typer

from bayes_ccr.commands.common import fail
from bayes_ccr.data.dataset import Dataset
from bayes_ccr.data.errors import DataError, DataWarning
from bayes_ccr.data.loaders import load_csv
from bayes_ccr.data.timeindex import format_timedelta

__all__ = [
    "DateFormat",
    "DropInvalid",
    "TimeColumn",
    "inspect",
    "read_or_fail",
    "require_rows",
]

_TIME_COLUMN_HELP = (
    "Time column (default: looked up by name: Date/Time, time, timestamp, "
    "datetime, date); 'none' for a file without one."
)
_DATE_FORMAT_HELP = (
    "strptime format of the time column, e.g. '%d/%m/%Y %H:%M' (default: ISO 8601 "
    "and EnergyPlus MM/DD are recognised; day/month order is never guessed)."
)
_DROP_HELP = "Drop rows with empty, non-numeric or non-finite cells (and say how many)."
# The options of every command that reads a data file.
TimeColumn = Annotated[str | None, typer.Option(help=_TIME_COLUMN_HELP)]
DateFormat = Annotated[str | None, typer.Option(help=_DATE_FORMAT_HELP)]
DropInvalid = Annotated[bool, typer.Option(help=_DROP_HELP)]
#: Rows of the inspect table; wider files show the first inputs and say so.
MAX_TABLE_ROWS = 200


def read_or_fail(
    path: Path,
    *,
    target: str | None,
    inputs: list[str] | None = None,
    controls: list[str] | None = None,
    time_column: str | None = None,
    date_format: str | None = None,
    drop_invalid: bool = False,
    regular: bool = True,
) -> tuple[Dataset, list[str]]:
    """``load_csv`` with the command line's conventions, or fail saying why not.

    ``time_column="none"`` means no time column, the target defaults to the
    last column, and a drop warning becomes a note. Returns the Dataset and
    the notes; a DataError fails the command with its message.
    """
    tcol: str | bool | None = (
        False
        if time_column is not None and time_column.lower() == "none"
        else time_column
    )
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", DataWarning)
        try:
            ds = load_csv(
                path,
                target=target,
                inputs=inputs,
                controls=controls,
                time_column=tcol,
                drop_invalid=drop_invalid,
                date_format=date_format,
                regular=regular,
            )
        except DataError as exc:
            fail(str(exc))
    notes = [
        str(w.message).replace("(drop_invalid=True)", "(--drop-invalid)")
        for w in caught
        if issubclass(w.category, DataWarning)
    ]
    return ds, notes


def require_rows(
    ds: Dataset, max_lag: int, n_rows: int, purpose: str, lags: str
) -> None:
    """``max_lag + n_rows`` rows, consecutive when there are lags, or fail.

    ``purpose`` and ``lags`` name, in the message, what needs the rows and what
    needs them consecutive.
    """
    try:
        ds.require_rows(max_lag + n_rows, purpose)
        if max_lag:
            ds.require_consecutive(lags)
    except DataError as exc:
        fail(str(exc))


def inspect(
    path: Annotated[Path, typer.Argument(help="CSV or Parquet file to inspect.")],
    target: Annotated[
        str | None,
        typer.Option(
            help="Target column (default: the last column, as in the paper's files)."
        ),
    ] = None,
    controls: Annotated[
        list[str] | None,
        typer.Option("--control", help="A control column (repeat for several)."),
    ] = None,
    time_column: TimeColumn = None,
    date_format: DateFormat = None,
    drop_invalid: DropInvalid = False,
    as_json: Annotated[
        bool, typer.Option("--json", help="Print JSON instead of a table.")
    ] = False,
) -> None:
    """Print inputs, controls, target, units, ranges, step and row count of a file.

    Exits with status 2 and a one-line reason when the file is not usable: bad
    cells, unordered, duplicated, ambiguous or unevenly spaced times among them.
    """
    ds, dropped = read_or_fail(
        path,
        target=target,
        controls=controls,
        time_column=time_column,
        date_format=date_format,
        drop_invalid=drop_invalid,
    )
    info = ds.summary()
    info["notes"] = [*dropped, *info["notes"]]
    if as_json:
        typer.echo(json.dumps(info, indent=2))
        return
    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table

    step = f", step {format_timedelta(ds.step)}" if ds.step is not None else ""
    table = Table(
        title=escape(
            f"{info['source']}: {info['n_rows']} rows, "
            f"{info['time_start']} .. {info['time_end']}{step}"
        )
    )
    for col in ("role", "name", "unit", "min", "max", "mean"):
        table.add_column(
            col, justify="right" if col in {"min", "max", "mean"} else "left"
        )
    columns = info["columns"]
    hidden = 0
    if len(columns) > MAX_TABLE_ROWS:  # a 20,000-row table helps nobody
        shown = [c for c in columns if c["role"] != "input"]
        keep = [c for c in columns if c["role"] == "input"][: MAX_TABLE_ROWS // 2]
        hidden = len(columns) - len(shown) - len(keep)
        columns = keep + shown
    for c in columns:
        table.add_row(
            c["role"],
            escape(c["name"]),
            escape(c["unit"] or "-"),
            f"{c['min']:.4g}",
            f"{c['max']:.4g}",
            f"{c['mean']:.4g}",
        )
    console = Console(width=160)
    console.print(table)
    if hidden:
        console.print(f"({hidden} more inputs not shown; --json lists every column)")
    n_in = sum(c["role"] == "input" for c in info["columns"])
    n_ctl = sum(c["role"] == "control" for c in info["columns"])
    console.print(escape(f"{n_in} inputs, {n_ctl} controls, target {ds.target!r}"))
    for note in info["notes"]:
        console.print(escape(f"note: {note}"))
    if not info["notes"]:
        console.print("no problems found")
