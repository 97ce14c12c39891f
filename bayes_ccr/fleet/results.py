"""A fleet's results on disk and their summary over the houses.

Each task's payload lands under ``DIR/houses/<house_id>/<controller>/``
(:func:`write_task_result`: ``trajectories.csv`` first, ``results.json`` last
and by rename, so a killed run never leaves a half-written ``results.json``).
A resume reads a ``results.json`` back (:func:`read_finished`) when it records
the same task; :func:`result_problem` is the one rule for what such a file
must hold, used here and by ``bayes-ccr fleet`` before a run starts.
:func:`summarize` gives the per-controller distributions of ``fleet.json``.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from bayes_ccr.fleet.tasks import HouseTask
from bayes_ccr.jsonsafe import jsonable

__all__ = [
    "FLEET_METRICS",
    "QUANTILES",
    "read_finished",
    "result_problem",
    "summarize",
    "write_task_result",
]

#: results.json keys whose distribution over the houses fleet.json reports.
FLEET_METRICS = ("discomfort_kh", "energy_kwh", "energy_cost", "total_cost")

#: Quantiles of each metric in fleet.json (keys q10, q50, q90).
QUANTILES = (0.1, 0.5, 0.9)


def atomic_write(path: Path, text: str) -> None:
    """Write ``text`` under a temporary name beside ``path``, then rename it."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def write_task_result(
    out_dir: str | Path, payload: dict[str, Any], extra: dict[str, Any] | None = None
) -> Path:
    """Write a task's ``trajectories.csv``, then ``results.json`` (by rename).

    ``extra`` goes under ``results["run_info"]`` (the task's identity, attempts,
    warnings) so that resume can recognise the run.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write(out / "trajectories.csv", payload["trajectories_csv"])
    results = dict(payload["results"])
    if extra is not None:
        results["run_info"] = extra
    atomic_write(
        out / "results.json",
        json.dumps(jsonable(results), indent=2, allow_nan=False),
    )
    return out / "results.json"


def result_problem(data: Any, *, require_task: bool = True) -> str | None:
    """Why ``data`` (a parsed ``results.json``) is not one a fleet run wrote.

    Parameters
    ----------
    data : Any
        The file's JSON value.
    require_task : bool
        Whether a ``run_info.task`` object (what a resume compares) must be
        there; when False only the entries present are checked.

    Returns
    -------
    str or None
        The reason, naming the key (None when the file is fine).
    """
    if not isinstance(data, dict):
        return f"holds a JSON {type(data).__name__}, not an object"
    info = data.get("run_info")
    if require_task:
        if not isinstance(info, dict) or not isinstance(info.get("task"), dict):
            return "has no run_info.task object"
    elif info is not None and not isinstance(info, dict):
        return f"run_info is a JSON {type(info).__name__}, not an object"
    for key in FLEET_METRICS:
        v = data.get(key)
        if v is not None and (
            isinstance(v, bool)
            or not isinstance(v, int | float)
            or not math.isfinite(v)
        ):
            return f"{key} is {v!r}, not a number"
    return None


def read_finished(path: Path, identity: dict[str, Any]) -> dict[str, Any] | None:
    """The results at ``path`` when they record this very task, else None.

    A missing or unreadable file, or one that records another task, gives None
    (the task is run again and the file replaced).

    Raises
    ------
    ValueError
        Naming the file and the key, when the file holds JSON that no fleet run
        writes (see :func:`result_problem`).
    """
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return None
    bad = result_problem(data, require_task=False)
    if bad is not None:
        raise ValueError(f"{path} is not a result a fleet run wrote ({bad})")
    if data.get("run_info", {}).get("task") != identity:
        return None
    return data


def _quantiles(values: Sequence[float | None]) -> dict[str, float | None]:
    x = np.asarray([v for v in values if v is not None], dtype=float)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return {"mean": None, **{f"q{round(q * 100)}": None for q in QUANTILES}}
    qs = np.quantile(x, QUANTILES)
    return {
        "mean": float(x.mean()),
        **{f"q{round(q * 100)}": float(v) for q, v in zip(QUANTILES, qs, strict=True)},
    }


def summarize(
    tasks: Sequence[HouseTask],
    results: dict[str, dict[str, Any]],
    failures: Sequence[dict[str, Any]],
) -> dict[str, Any]:
    """Per-controller distributions over the houses, and the house table.

    Parameters
    ----------
    tasks : list of HouseTask
    results : dict of task key to results dictionary
        Finished tasks (fresh or resumed).
    failures : list of dict
        ``house_id``, ``controller``, ``error``, ``attempts`` of failed tasks.

    Returns
    -------
    dict
        ``controllers``: name -> ``n_houses``, ``n_failed`` and, for each of
        :data:`FLEET_METRICS`, ``mean``, ``q10``, ``q50``, ``q90`` (linear
        interpolation, ``numpy.quantile``'s default) over its finished houses;
        ``houses``: one row per house with its parameters and, per controller,
        the metrics or ``"failed"``.
    """
    failed = {(f["house_id"], f["controller"]) for f in failures}
    controllers: dict[str, Any] = {}
    names = list(dict.fromkeys(t.controller for t in tasks))
    for c in names:
        rows = [results[t.key] for t in tasks if t.controller == c and t.key in results]
        entry: dict[str, Any] = {
            "n_houses": len(rows),
            "n_failed": sum(
                1 for t in tasks if t.controller == c and t.key not in results
            ),
        }
        for m in FLEET_METRICS:
            entry[m] = _quantiles([r.get(m) for r in rows])
        controllers[c] = entry
    houses: dict[str, dict[str, Any]] = {}
    for t in tasks:
        h = t.house
        row = houses.setdefault(
            h.house_id,
            {
                **h.to_dict(),
                "ua_kw_per_k": h.ua,
                "seed": t.seed,
                "results": {},
            },
        )
        if t.key in results:
            r = results[t.key]
            row["results"][t.controller] = {m: r.get(m) for m in FLEET_METRICS}
        else:
            status = "failed" if (h.house_id, t.controller) in failed else "not run"
            row["results"][t.controller] = status
    return {"controllers": controllers, "houses": list(houses.values())}
