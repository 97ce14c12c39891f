"""``bayes-ccr simulate``: write a dataset from the plant emulator."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from bayes_ccr.commands.common import (
    check_count,
    check_out_file,
    check_span,
    check_start,
    fail,
    staged_file,
)
from bayes_ccr.data.errors import DataError

__all__ = ["simulate"]


def simulate(
    out: Annotated[Path, typer.Option("--out", help="Output file, .csv or .parquet.")],
    weather: Annotated[
        str, typer.Option(help="'greensboro', 'sandpoint' or a weather CSV.")
    ] = "greensboro",
    days: Annotated[float, typer.Option(help="Length of the run in days.")] = 60.0,
    start: Annotated[
        str | None,
        typer.Option(
            help="First day as MM-DD, e.g. 01-15 (default: the weather's first row)."
        ),
    ] = None,
    step: Annotated[str, typer.Option(help="Time step; must divide 1 h.")] = "15min",
    seed: Annotated[int, typer.Option(help="Seed of the excitation and noise.")] = 0,
    heat_pump: Annotated[
        str, typer.Option("--heat-pump", help="'gshp' or 'ashp'.")
    ] = "gshp",
) -> None:
    """Simulate the default house under exciting inputs; write the experiment-2 table.

    Exits with status 2 and a one-line reason on bad input, before simulating;
    the file is written under a temporary name and renamed at the end.
    """
    from bayes_ccr.data.weather import load_weather, parse_step
    from bayes_ccr.plant.generator import generate_dataset, write_dataset
    from bayes_ccr.plant.heat_pump import HeatPump

    check_out_file(out, (".csv", ".parquet", ".pq"))
    check_span("--days", days)
    check_count("--seed", seed, 0)
    if start is not None:
        start = check_start(start)
    if heat_pump not in ("gshp", "ashp"):
        fail(f"--heat-pump must be 'gshp' or 'ashp', got {heat_pump!r}")
    try:
        parse_step(step)
        wx = load_weather(weather, step=step)
        data = generate_dataset(
            wx, days=days, start=start, heat_pump=HeatPump.default(heat_pump), seed=seed
        )
        with staged_file(out) as tmp:
            write_dataset(data, tmp)
    except (DataError, ValueError, OSError) as exc:
        fail(str(exc))
    typer.echo(f"wrote {len(data)} rows to {out}")
