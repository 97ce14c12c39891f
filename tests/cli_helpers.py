"""What the CLI tests share: the runner, simulated data, a saved model, error checks."""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from typer.testing import CliRunner

from bayes_ccr.cli import app

runner = CliRunner()

#: The plant emulator's columns a dynamic model is fitted on.
TARGET = "internal_temperature [C]"
INPUTS = ("ambient_temperature [C]", "global_irradiance [W/m2]")
CONTROL = "electrical_load [kW]"
#: The same columns without their units (the loader matches them too).
SHORT_NAMES = {
    "target": "internal_temperature",
    "inputs": ("ambient_temperature", "global_irradiance"),
    "control": "electrical_load",
}


def invoke_ok(args: Sequence[str]) -> Any:
    """Run ``bayes-ccr ARGS``; it must succeed."""
    res = runner.invoke(app, list(args))
    assert res.exit_code == 0, res.output
    return res


def simulate(path: Path, days: str, start: str, *extra: str) -> Path:
    """``bayes-ccr simulate`` of ``days`` from ``start`` (MM-DD) into ``path``."""
    invoke_ok(
        ["simulate", "--days", days, "--start", start, *extra, "--out", str(path)]
    )
    return path


def fit_plant_model(
    data: Path,
    out: Path,
    *,
    target: str = TARGET,
    inputs: Sequence[str] = INPUTS,
    control: str = CONTROL,
) -> Path:
    """``bayes-ccr fit``: a poly-expert, two-cluster model on the plant's columns."""
    args = ["fit", str(data), "--target", target, "--control", control]
    for c in inputs:
        args += ["--input", c]
    invoke_ok([*args, "--expert", "poly", "--clusters", "2", "--out", str(out)])
    return out


def is_one_line_error(res: Any) -> bool:
    """Exit status 2 and a single ``error: ...`` line, as every bad input gives."""
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    return res.exit_code == 2 and len(lines) == 1 and lines[0].startswith("error:")


def thermostat_half_day(out: Path, *extra: str) -> tuple[Any, dict[str, Any]]:
    """``closed-loop`` with the thermostat for half a day: the result, results.json."""
    args = ["closed-loop", "--controller", "thermostat", "--days", "0.5", *extra]
    res = invoke_ok([*args, "--out", str(out)])
    return res, json.loads((out / "results.json").read_text())
