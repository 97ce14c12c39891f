"""``bayes-ccr data inspect``: print a file's parsed schema and its problems."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from bayes_ccr.data.errors import DataError
from bayes_ccr.data.loaders import data_columns, load_csv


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
    time_column: Annotated[
        str | None, typer.Option(help="Time column (default: looked up by name).")
    ] = None,
    as_json: Annotated[
        bool, typer.Option("--json", help="Print JSON instead of a table.")
    ] = False,
) -> None:
    """Print inputs, controls, target, units, ranges and row count of a data file.

    Exits with status 2 and a one-line reason when the file is not usable.
    """
    from bayes_ccr.cli import fail

    try:
        if target is None:
            others = data_columns(path, time_column)
            if not others:
                raise DataError(f"{path}: no columns besides the time column")
            target = others[-1]
        ds = load_csv(path, target=target, controls=controls, time_column=time_column)
    except DataError as exc:
        fail(str(exc))
        return
    info = ds.summary()
    if as_json:
        typer.echo(json.dumps(info, indent=2))
        return
    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table

    table = Table(
        title=escape(
            f"{info['source']}: {info['n_rows']} rows, "
            f"{info['time_start']} .. {info['time_end']}"
        )
    )
    for col in ("role", "name", "unit", "min", "max", "mean"):
        table.add_column(
            col, justify="right" if col in {"min", "max", "mean"} else "left"
        )
    for c in info["columns"]:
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
    n_in = sum(c["role"] == "input" for c in info["columns"])
    n_ctl = sum(c["role"] == "control" for c in info["columns"])
    console.print(escape(f"{n_in} inputs, {n_ctl} controls, target {ds.target!r}"))
    for note in info["notes"]:
        console.print(escape(f"note: {note}"))
    if not info["notes"]:
        console.print("no problems found")
