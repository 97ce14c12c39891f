"""Shared helpers of the fleet tests: short runs, a counting engine, result comparison."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pandas as pd
import pytest

from bayes_ccr.fleet import FleetConfig, SerialEngine

#: Six hours of closed loop on a cold January day: cheap controllers, seconds per house.
FAST_LOOP = {"horizon": 16, "train_days": 3.0, "forecast": "perfect"}

#: results.json entries that are wall-clock times (they differ run to run).
TIMING = ("step_time_median_s",)


def _fast_config(**kw: Any) -> FleetConfig:
    args: dict[str, Any] = {
        "start": "01-20",
        "days": 0.25,
        "controllers": ("thermostat", "pi"),
        "seed": 5,
        "loop": dict(FAST_LOOP),
    }
    args.update(kw)
    return FleetConfig(**args)


class CountingEngine(SerialEngine):
    """The serial engine, counting how often each task's function ran."""

    def __init__(self) -> None:
        self.calls: list[str] = []

    def run(self, fn, items, *, retries=1, keys=None):  # type: ignore[no-untyped-def]
        names = list(keys) if keys is not None else [str(i) for i in range(len(items))]
        lookup = {id(x): k for x, k in zip(items, names, strict=True)}

        def counted(item):  # type: ignore[no-untyped-def]
            self.calls.append(lookup[id(item)])
            return fn(item)

        return super().run(counted, items, retries=retries, keys=keys)


def _comparable(run_dir: Path) -> dict[str, Any]:
    """Every task's results (timings dropped) and trajectories under a fleet run."""
    out: dict[str, Any] = {}
    for res in sorted((run_dir / "houses").glob("*/*/results.json")):
        key = f"{res.parent.parent.name}/{res.parent.name}"
        data = json.loads(res.read_text())
        for k in TIMING:
            data.pop(k)
        data.get("fit", {}).pop("fit_time_s", None)
        for k in ("compute_s", "cpu_s", "started_at", "worker"):
            data["run_info"].pop(k)
        traj = pd.read_csv(res.parent / "trajectories.csv", index_col=0)
        traj = traj.drop(columns=[c for c in traj.columns if c.endswith("time_s")])
        out[key] = (data, traj.to_csv())
    return out


@pytest.fixture
def fast_config() -> Any:
    """``fast_config(**overrides)``: a FleetConfig of short, cheap runs."""
    return _fast_config


@pytest.fixture
def counting_engine() -> Any:
    """The CountingEngine class (make one per run to count that run's calls)."""
    return CountingEngine


@pytest.fixture
def comparable() -> Any:
    """``comparable(run_dir)``: results without timings, and trajectories."""
    return _comparable
