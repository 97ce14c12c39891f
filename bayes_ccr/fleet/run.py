"""Fleet runs: every house × controller in closed loop, through an engine.

One task is one (house, controller) pair: :class:`HouseTask` -> :func:`run_house`
-> a payload of plain data (the ``results.json`` dictionary, the trajectories as
CSV text, a summary of the warnings), pure and picklable, with no shared state.
The client writes each payload under ``DIR/houses/<house_id>/<controller>/`` as
soon as it arrives (``trajectories.csv`` first, ``results.json`` last and by
rename, so a killed run never leaves a half-written ``results.json``), then
``DIR/fleet.json`` (:func:`summarize`) and the report page.

Seeds: house ``i`` runs with the second child of
``SeedSequence(seed).spawn(n)[i]`` (its first child drew the house, see
:mod:`bayes_ccr.fleet.houses`), the same for every controller, so controllers
meet the same training data and sensor noise on a house, and no number depends
on the engine, the number of workers or the order the tasks finish in.

Resume: a task whose ``results.json`` exists and records the same task (house,
controller, site, window, seed and closed-loop options) is not run again; its
results are read back into ``fleet.json``. A file written with other options
is replaced.
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
import time
import warnings
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from bayes_ccr.fleet.engine import Engine, Outcome
from bayes_ccr.fleet.houses import House, house_seeds
from bayes_ccr.jsonsafe import jsonable

__all__ = [
    "FLEET_METRICS",
    "FORMAT_VERSION",
    "QUANTILES",
    "FleetConfig",
    "HouseTask",
    "fleet_tasks",
    "run_closed_loop_task",
    "run_fleet",
    "run_house",
    "summarize",
    "task_seed",
    "write_task_result",
]

FORMAT_VERSION = 1

#: results.json keys whose distribution over the houses fleet.json reports.
FLEET_METRICS = ("discomfort_kh", "energy_kwh", "energy_cost", "total_cost")

#: Quantiles of each metric in fleet.json (keys q10, q50, q90).
QUANTILES = (0.1, 0.5, 0.9)

# ClosedLoopConfig fields a fleet sets per task; the rest may go in ``loop``.
_PER_TASK = (
    "weather",
    "start",
    "days",
    "controller",
    "heat_pump",
    "building",
    "heat_pump_size",
    "seed",
    "method_settings",
)


def task_seed(seed: int, n_houses: int, index: int) -> int:
    """The closed-loop seed of house ``index`` (second child of its sequence).

    Below 2**31, because a run also uses ``seed + 1`` and ``seed + 2``.
    """
    ss = house_seeds(seed, n_houses)[index].spawn(2)[1]
    return int(ss.generate_state(1, dtype=np.uint32)[0] >> 1)


@dataclass(frozen=True)
class HouseTask:
    """One house under one controller: everything its run depends on.

    Parameters
    ----------
    house : House
    controller : str
    weather, start : str
        Site (or weather CSV path) and first day ``MM-DD``.
    days : float
    seed : int
        The run's seed (:func:`task_seed`).
    loop : dict
        Further :class:`~bayes_ccr.control.ClosedLoopConfig` keywords (horizon,
        train_days, forecast, expert, ...), the same for every house.
    method_settings : dict
        The controller's inverse-method keywords (CCR controllers).
    """

    house: House
    controller: str
    weather: str
    start: str
    days: float
    seed: int
    loop: dict[str, Any] = field(default_factory=dict)
    method_settings: dict[str, Any] = field(default_factory=dict)

    @property
    def key(self) -> str:
        """``house_id/controller``: the task's name and its result folder."""
        return f"{self.house.house_id}/{self.controller}"

    def config(self) -> Any:
        """The :class:`~bayes_ccr.control.ClosedLoopConfig` of this task."""
        from bayes_ccr.control.closed_loop import ClosedLoopConfig

        return ClosedLoopConfig(
            weather=self.weather,
            start=self.start,
            days=self.days,
            controller=self.controller,
            heat_pump=self.house.heat_pump,
            building=dict(self.house.building) or None,
            heat_pump_size=self.house.heat_pump_size,
            seed=self.seed,
            method_settings=dict(self.method_settings),
            **self.loop,
        )

    def identity(self) -> dict[str, Any]:
        """The task as plain JSON (what resume compares)."""
        return jsonable(
            {
                "house": self.house.to_dict(),
                "controller": self.controller,
                "weather": self.weather,
                "start": self.start,
                "days": self.days,
                "seed": self.seed,
                "loop": self.loop,
                "method_settings": self.method_settings,
            }
        )


@dataclass(frozen=True)
class FleetConfig:
    """What every house of a fleet shares (the ``bayes-ccr fleet`` options).

    Parameters
    ----------
    weather : str
        "greensboro", "sandpoint" or a weather CSV path (readable by the workers).
    start : str
        First day ``MM-DD`` of the evaluation window.
    days : float
    controllers : tuple of str
        Each house runs under each of them (one task per pair).
    seed : int
        Fleet seed (houses and runs, see the module docstring).
    loop : dict
        :class:`~bayes_ccr.control.ClosedLoopConfig` keywords for every run,
        other than the ones a fleet sets per task.
    method_settings : dict of str to dict
        Inverse-method keywords per controller (e.g. ``{"ccr-ies":
        {"n_members": 100}}``); controllers left out use the method's defaults.
    """

    weather: str = "greensboro"
    start: str = "01-15"
    days: float = 1.0
    controllers: tuple[str, ...] = ("thermostat",)
    seed: int = 0
    loop: dict[str, Any] = field(default_factory=dict)
    method_settings: dict[str, dict[str, Any]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        from bayes_ccr.control.closed_loop import CONTROLLERS, ClosedLoopConfig

        if not self.controllers:
            raise ValueError("give at least one controller")
        bad = [c for c in self.controllers if c not in CONTROLLERS]
        if bad:
            raise ValueError(
                f"unknown controller(s) {', '.join(map(repr, bad))}; "
                f"choose from {', '.join(CONTROLLERS)}"
            )
        dup = sorted({c for c in self.controllers if self.controllers.count(c) > 1})
        if dup:
            raise ValueError(f"controller(s) given twice: {', '.join(dup)}")
        known = {f.name for f in fields(ClosedLoopConfig)} - set(_PER_TASK)
        unknown = sorted(set(self.loop) - known)
        if unknown:
            raise ValueError(
                f"unknown closed-loop option(s) {', '.join(unknown)}; "
                f"a fleet passes on {', '.join(sorted(known))}"
            )
        stray = sorted(set(self.method_settings) - set(self.controllers))
        if stray:
            raise ValueError(
                "method settings for controller(s) not in the fleet: "
                f"{', '.join(stray)}"
            )
        if isinstance(self.seed, bool) or not isinstance(self.seed, int):
            raise ValueError(f"seed must be an integer, got {self.seed!r}")
        # The shared options on the default house: a bad option fails here, once,
        # rather than in every task.
        for c in self.controllers:
            ClosedLoopConfig(
                weather=self.weather,
                start=self.start,
                days=self.days,
                controller=c,
                seed=self.seed,
                method_settings=dict(self.method_settings.get(c, {})),
                **self.loop,
            )


def fleet_tasks(houses: Sequence[House], config: FleetConfig) -> list[HouseTask]:
    """One task per house and controller, houses first (``h0/c0, h0/c1, ...``)."""
    ids = [h.house_id for h in houses]
    dup = sorted({i for i in ids if ids.count(i) > 1})
    if dup:
        raise ValueError(f"duplicate house_id(s) {', '.join(dup)}")
    seeds = [task_seed(config.seed, len(houses), i) for i in range(len(houses))]
    return [
        HouseTask(
            house=h,
            controller=c,
            weather=config.weather,
            start=config.start,
            days=config.days,
            seed=s,
            loop=dict(config.loop),
            method_settings=dict(config.method_settings.get(c, {})),
        )
        for h, s in zip(houses, seeds, strict=True)
        for c in config.controllers
    ]


def _warning_summary(caught: list[warnings.WarningMessage]) -> list[dict[str, Any]]:
    """Warnings of a run by category: count and the first message (shortened)."""
    counts: Counter[str] = Counter()
    first: dict[str, str] = {}
    for w in caught:
        name = w.category.__name__
        counts[name] += 1
        first.setdefault(name, " ".join(str(w.message).split())[:300])
    return [
        {"category": k, "count": n, "first_message": first[k]}
        for k, n in sorted(counts.items())
    ]


def run_closed_loop_task(config: Any) -> dict[str, Any]:
    """Run one closed loop and return it as plain data (a pure, picklable task).

    Parameters
    ----------
    config : ClosedLoopConfig

    Returns
    -------
    dict
        ``results`` (the results.json dictionary), ``trajectories_csv`` (text)
        and ``warnings`` (category, count, first message), nothing written.
    """
    from bayes_ccr.control.closed_loop import run_closed_loop_experiment

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with tempfile.TemporaryDirectory(prefix="bayes-ccr-task-") as tmp:
            results = run_closed_loop_experiment(config, out_dir=tmp)
            traj = (Path(tmp) / "trajectories.csv").read_text()
    return {
        "results": jsonable(results),
        "trajectories_csv": traj,
        "warnings": _warning_summary(caught),
    }


def run_house(task: HouseTask) -> dict[str, Any]:
    """The engine's task: one house under one controller (see the module doc)."""
    payload = run_closed_loop_task(task.config())
    payload["task"] = task.identity()
    return payload


def _atomic_write(path: Path, text: str) -> None:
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
    _atomic_write(out / "trajectories.csv", payload["trajectories_csv"])
    results = dict(payload["results"])
    if extra is not None:
        results["run_info"] = extra
    _atomic_write(
        out / "results.json",
        json.dumps(jsonable(results), indent=2, allow_nan=False),
    )
    return out / "results.json"


def _finished(path: Path, identity: dict[str, Any]) -> dict[str, Any] | None:
    """The results at ``path`` when they record this very task, else None."""
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None
    if not isinstance(data, dict) or data.get("run_info", {}).get("task") != identity:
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
    """
    out = Path(out_dir)
    tasks = fleet_tasks(houses, config)
    out.mkdir(parents=True, exist_ok=True)
    _atomic_write(
        out / "houses.json",
        json.dumps(jsonable([h.to_dict() for h in houses]), indent=2),
    )
    results: dict[str, dict[str, Any]] = {}
    todo: list[HouseTask] = []
    n_stale = 0
    for t in tasks:
        path = out / "houses" / t.key / "results.json"
        done = _finished(path, t.identity()) if resume else None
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
    _atomic_write(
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
