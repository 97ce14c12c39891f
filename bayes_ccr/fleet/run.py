"""Fleet runs: every house × controller in closed loop, through an engine.

The tasks (:mod:`bayes_ccr.fleet.tasks`) go to an engine; the client writes
each payload under ``DIR/houses/<house_id>/<controller>/`` as soon as it
arrives (:mod:`bayes_ccr.fleet.results`), then ``DIR/fleet.json``
(:func:`~bayes_ccr.fleet.results.summarize`) and the report page.

Resume: a task whose ``results.json`` exists and records the same task (house,
controller, site, window, seed and closed-loop options) is not run again; its
results are read back into ``fleet.json``. A file written with other options
is replaced.
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from bayes_ccr.fleet.engine import Engine, Outcome
from bayes_ccr.fleet.houses import House
from bayes_ccr.fleet.results import (
    FLEET_METRICS,
    QUANTILES,
    atomic_write,
    read_finished,
    summarize,
    write_task_result,
)
from bayes_ccr.fleet.tasks import FleetConfig, HouseTask, fleet_tasks, run_house
from bayes_ccr.jsonsafe import jsonable

__all__ = ["FORMAT_VERSION", "run_fleet"]

#: Version of the fleet.json layout.
FORMAT_VERSION = 1


class _Bar:
    """A rich progress bar with ETA over tasks, on stderr (or nothing)."""

    def __init__(self, total: int, label: str, enabled: bool) -> None:
        self._p: Any = None
        if not enabled or total == 0:
            return
        from rich.console import Console
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,
            TimeRemainingColumn,
        )

        self._p = Progress(
            TextColumn("{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("tasks"),
            TimeElapsedColumn(),
            TextColumn("ETA"),
            TimeRemainingColumn(),
            TextColumn("{task.fields[failed]} failed"),
            console=Console(stderr=True),
        )
        self._p.start()
        self._id = self._p.add_task(label, total=total, failed=0)
        self._failed = 0

    def advance(self, ok: bool) -> None:
        if self._p is None:
            return
        self._failed += not ok
        self._p.update(self._id, advance=1, failed=self._failed)

    def log(self, text: str) -> None:
        if self._p is None:
            sys.stderr.write(text + "\n")
        else:
            self._p.console.print(text, markup=False, highlight=False)

    def close(self) -> None:
        if self._p is not None:
            self._p.stop()


def run_fleet(
    houses: Sequence[House],
    config: FleetConfig,
    out_dir: str | Path,
    engine: Engine,
    *,
    resume: bool = True,
    progress: bool = True,
    report: bool = True,
) -> dict[str, Any]:
    """Run every house under every controller; write results, fleet.json, report.

    Parameters
    ----------
    houses : list of House
        E.g. :func:`~bayes_ccr.fleet.draw_houses` or
        :func:`~bayes_ccr.fleet.load_houses`; house ``i`` is seeded by index.
    config : FleetConfig
    out_dir : str or Path
        ``houses/<id>/<controller>/`` per task, ``houses.json``, ``fleet.json``
        and ``report/index.html``.
    engine : Engine
        :func:`~bayes_ccr.fleet.make_engine`'s; not closed here.
    resume : bool
        Skip tasks whose ``results.json`` records the same task.
    progress : bool
        A progress bar with ETA on stderr (and the dashboard link, if any).
    report : bool
        Write the HTML report page.

    Returns
    -------
    dict
        The contents of ``fleet.json``: ``n_failed`` failed tasks are listed in
        ``failures`` with house id, controller, error and attempts; the others'
        results are kept.

    Raises
    ------
    ValueError
        When a ``results.json`` a resume would read holds what no fleet run
        writes (before any task runs; see
        :func:`~bayes_ccr.fleet.results.result_problem`).
    """
    out = Path(out_dir)
    tasks = fleet_tasks(houses, config)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write(
        out / "houses.json",
        json.dumps(jsonable([h.to_dict() for h in houses]), indent=2),
    )
    results: dict[str, dict[str, Any]] = {}
    todo: list[HouseTask] = []
    n_stale = 0
    for t in tasks:
        path = out / "houses" / t.key / "results.json"
        done = read_finished(path, t.identity()) if resume else None
        if done is not None:
            results[t.key] = done
        else:
            n_stale += path.exists()
            todo.append(t)
    bar = _Bar(len(todo), f"fleet ({engine.scheduler})", progress)
    if progress and engine.dashboard_link:
        bar.log(f"dask dashboard: {engine.dashboard_link}")
    if progress and len(results):
        bar.log(f"resuming: {len(results)} of {len(tasks)} tasks already in {out}")
    failures: list[dict[str, Any]] = []
    outcomes: list[Outcome] = []
    tic = time.perf_counter()
    try:
        for o in engine.run(run_house, todo, keys=[t.key for t in todo]):
            t = todo[o.index]
            outcomes.append(o)
            if o.ok:
                extra = {
                    "task": t.identity(),
                    "attempts": o.attempts,
                    "compute_s": o.compute_s,
                    "cpu_s": o.cpu_s,
                    "started_at": o.started_at,
                    "worker": o.worker,
                    "warnings": o.value["warnings"],
                }
                write_task_result(out / "houses" / t.key, o.value, extra)
                results[t.key] = o.value["results"] | {"run_info": extra}
            else:
                failures.append(
                    {
                        "house_id": t.house.house_id,
                        "controller": t.controller,
                        "error": o.error,
                        "attempts": o.attempts,
                        "traceback": o.traceback,
                    }
                )
                bar.log(f"failed after {o.attempts} attempts: {t.key}: {o.error}")
            bar.advance(o.ok)
    finally:
        bar.close()
    wall = time.perf_counter() - tic
    failures.sort(key=lambda f: (f["house_id"], f["controller"]))
    fleet = {
        "format_version": FORMAT_VERSION,
        "config": jsonable(
            {
                "weather": config.weather,
                "start": config.start,
                "days": config.days,
                "controllers": list(config.controllers),
                "seed": config.seed,
                "loop": config.loop,
                "method_settings": config.method_settings,
                "n_houses": len(houses),
            }
        ),
        "n_tasks": len(tasks),
        "n_run": len(todo),
        "n_resumed": len(tasks) - len(todo),
        "n_replaced": n_stale,
        "n_failed": len(failures),
        "metrics": list(FLEET_METRICS),
        "quantiles": list(QUANTILES),
        **summarize(tasks, results, failures),
        "failures": failures,
        "engine": _scaling(engine, outcomes, wall),
    }
    atomic_write(
        out / "fleet.json", json.dumps(jsonable(fleet), indent=2, allow_nan=False)
    )
    if report:
        from bayes_ccr.fleet.report import write_fleet_report

        write_fleet_report(fleet, out / "report")
    return fleet


def _scaling(
    engine: Engine, outcomes: Sequence[Outcome], wall: float
) -> dict[str, Any]:
    """The numbers that size a cluster: throughput per worker, bytes per task."""
    n = len(outcomes)
    ok = [o for o in outcomes if o.ok]
    return {
        "scheduler": engine.scheduler,
        "n_workers": engine.n_workers,
        "dashboard_link": engine.dashboard_link,
        "wall_s": wall,
        "tasks_run": n,
        "attempts": sum(o.attempts for o in outcomes),
        "tasks_per_s_per_worker": n / wall / engine.n_workers
        if n and wall > 0
        else None,
        "compute_s_mean": float(np.mean([o.compute_s for o in ok])) if ok else None,
        # CPU seconds per task: the load-independent cost for sizing a cluster.
        "cpu_s_mean": float(np.mean([o.cpu_s for o in ok])) if ok else None,
        "bytes_sent_mean": float(np.mean([o.bytes_sent for o in outcomes]))
        if n
        else None,
        "bytes_returned_mean": (
            float(np.mean([o.bytes_returned for o in ok])) if ok else None
        ),
    }
