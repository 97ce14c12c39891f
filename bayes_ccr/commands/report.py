"""``bayes-ccr report``: one HTML report from closed-loop runs already on disk."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from bayes_ccr.commands.common import fail

__all__ = ["report"]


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
    controller name in results.json labels it.
    """
    import pandas as pd

    from bayes_ccr.report import build_report

    kpis, trajectories, configs = {}, {}, {}
    for run in runs:
        res_path, traj_path = run / "results.json", run / "trajectories.csv"
        if not res_path.exists() or not traj_path.exists():
            fail(f"{run}: needs results.json and trajectories.csv (a closed-loop run)")
            return
        try:
            res = json.loads(res_path.read_text())
        except json.JSONDecodeError as exc:
            fail(f"{res_path}: not valid JSON ({exc})")
            return
        name = str(res.get("controller", run.name))
        if name in kpis:
            name = f"{name} ({run.name})"
        kpis[name] = res
        trajectories[name] = pd.read_csv(traj_path, index_col=0, parse_dates=True)
        configs[name] = json.dumps(res.get("config", {}), sort_keys=True)
    path = build_report(
        out,
        config={"runs": ", ".join(map(str, runs)), **configs},
        kpis=kpis,
        trajectories=trajectories,
        title=title,
    )
    typer.echo(f"report: {path}")
