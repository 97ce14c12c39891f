"""Options several commands share, defined once (name, type and help).

Each alias is a parameter type for a command's signature; the default stays
with the command (``days: WindowDays = 2.0``), so commands can differ there.
Options whose help differs between commands (``--seed``, the one-plan
``--draws`` of ``control``) stay with each command.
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
    "StepChains",
    "StepDraws",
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
#: The per-step sampler overrides of ``closed-loop`` and ``fleet`` (defaults:
#: ``control.methods.LOOP_SETTINGS``, named in the help).
StepDraws = Annotated[
    int | None,
    typer.Option(
        help="Draws (and warm-up) per chain of ccr-chees / ccr-nuts "
        "(default: their per-step settings, 30 + 10 and 50 + 50)."
    ),
]
StepChains = Annotated[
    int | None,
    typer.Option(help="Chains (ccr-chees 32, ccr-nuts 1 unless given)."),
]
Forecast = Annotated[str, typer.Option(help="xgboost | persistence | perfect.")]
