"""Options several commands share, defined once (name, type and help).

Each alias is a parameter type for a command's signature; the default stays
with the command (``days: WindowDays = 2.0``), so commands can differ there.
Options whose help differs between commands (``--draws``, ``--seed``) stay
with each command.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

__all__ = [
    "Blocking",
    "Forecast",
    "Horizon",
    "MaxIter",
    "Members",
    "OutDir",
    "SavedModel",
    "Weather",
    "WindowDays",
    "WindowStart",
]

OutDir = Annotated[Path, typer.Option("--out", help="Output directory.")]
Weather = Annotated[str, typer.Option(help="greensboro, sandpoint or a weather CSV.")]
WindowStart = Annotated[
    str,
    typer.Option(help="First day of the evaluation window, MM-DD (e.g. 01-15)."),
]
WindowDays = Annotated[float, typer.Option(help="Days in the evaluation window.")]
SavedModel = Annotated[
    Path | None,
    typer.Option(help="A model saved by `bayes-ccr fit` (default: fit one here)."),
]
Horizon = Annotated[int, typer.Option(help="Planning horizon in steps.")]
Blocking = Annotated[int, typer.Option(help="Steps per control block.")]
Members = Annotated[int, typer.Option(help="Ensemble size (ES-MDA, LM-IES).")]
MaxIter = Annotated[int, typer.Option(help="LM-IES iterations per step.")]
Forecast = Annotated[str, typer.Option(help="xgboost | persistence | perfect.")]
