"""``bayes-ccr report``: one HTML report from closed-loop runs already on disk."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

from bayes_ccr.commands.common import check_out_dir, fail, staged_dir

if TYPE_CHECKING:
    import pandas as pd

__all__ = ["report"]

#: Columns of trajectories.csv the report draws.
_TRAJECTORY_COLUMNS = ("room_temperature", "power")


def _read_results(path: Path) -> dict[str, Any]:
    """A run's results.json: a JSON object whose numbers are numbers."""
    try:
        res = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError) as exc:
        fail(f"{path}: cannot read ({exc})")
    except json.JSONDecodeError as exc:
        fail(f"{path}: not valid JSON ({exc})")
    if not isinstance(res, dict) or not res:
        what = "an empty object" if res == {} else f"a JSON {type(res).__name__}"
        fail(f"{path}: holds {what}, not the results of a closed-loop run")
    from bayes_ccr.report.html import KPI_LABELS

    for key in KPI_LABELS:
        v = res.get(key)
        if v is not None and (
            isinstance(v, bool) or not isinstance(v, int | float) or math.isnan(v)
        ):
            fail(f"{path}: {key} is {v!r}, not a number")
    return res


def _read_trajectories(path: Path) -> pd.DataFrame:
    """A run's trajectories.csv: a time index and numeric temperature and power."""
    import pandas as pd

    try:
        frame = pd.read_csv(path, index_col=0)
    except (OSError, UnicodeDecodeError, ValueError, pd.errors.ParserError) as exc:
        fail(f"{path}: not a readable CSV file ({exc})")
    missing = [c for c in _TRAJECTORY_COLUMNS if c not in frame.columns]
    if missing:
        fail(f"{path}: no column(s) {', '.join(missing)} (a closed-loop run has them)")
    if frame.empty:
        fail(f"{path}: no rows")
    try:
        frame.index = pd.DatetimeIndex(pd.to_datetime(frame.index, format="ISO8601"))
    except (ValueError, TypeError):
        fail(f"{path}: the first column does not hold ISO 8601 times")
    for c in _TRAJECTORY_COLUMNS:
        values = pd.to_numeric(frame[c], errors="coerce")
        bad = values.isna().to_numpy()
        if bad.any():
            i = int(bad.argmax())
            cell = frame[c].iloc[i]
            fail(f"{path}: column {c!r}, row {i + 1}: {cell!r} is not a number")
        frame[c] = values
    return frame


def report(
    runs: Annotated[
        list[Path],
        typer.Argument(help="Directories written by `bayes-ccr closed-loop`."),
    ],
    out: Annotated[Path, typer.Option("--out", help="Report directory.")],
    title: Annotated[
        str, typer.Option(help="Page title.")
    ] = "bayes-ccr closed-loop report",
) -> None:
    """Compare closed-loop runs: KPI table, temperatures and powers, one-step intervals.

    Each RUN directory must hold results.json and trajectories.csv; the
    controller name in results.json labels it. Every run is read and checked
    before anything is drawn, and the report is written under a temporary name
    and renamed into OUT at the end.
    """
    check_out_dir(out)
    kpis, trajectories, configs = {}, {}, {}
    for run in runs:
        res_path, traj_path = run / "results.json", run / "trajectories.csv"
        if not res_path.is_file() or not traj_path.is_file():
            fail(f"{run}: needs results.json and trajectories.csv (a closed-loop run)")
        res = _read_results(res_path)
        name = str(res.get("controller", run.name))
        if name in kpis:
            name = f"{name} ({run.name})"
        kpis[name] = res
        trajectories[name] = _read_trajectories(traj_path)
        configs[name] = json.dumps(res.get("config", {}), sort_keys=True)

    from bayes_ccr.report import build_report

    with staged_dir(out) as tmp:
        build_report(
            tmp,
            config={"runs": ", ".join(map(str, runs)), **configs},
            kpis=kpis,
            trajectories=trajectories,
            title=title,
        )
    typer.echo(f"report: {out / 'index.html'}")
