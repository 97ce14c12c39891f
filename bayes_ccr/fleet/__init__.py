"""Fleets of houses and other independent runs, serial or on dask.distributed.

* :func:`draw_houses` / :func:`load_houses`: houses from documented ranges
  (:data:`HOUSE_RANGES`) or from a JSON file; :func:`house_seeds` spawns the
  per-house ``SeedSequence``.
* :func:`make_engine`: the ``--scheduler`` switch (``none``, ``local``, an
  address) -> :class:`SerialEngine` or :class:`DaskEngine`, with thread
  pinning and retry-once per task (dask's own retries on a cluster);
  :meth:`Engine.map` also drives SBC sweeps (``inference.sbc(...,
  mapper=engine.map)``) and experiment repetitions.
* :func:`run_fleet`: every house × controller in closed loop, resumable,
  writing per-task results, ``fleet.json`` (:func:`summarize`) and a report.
"""

from bayes_ccr.fleet.cluster import (
    DaskEngine,
    make_engine,
    parse_scheduler,
    tune_malloc,
)
from bayes_ccr.fleet.engine import (
    Engine,
    Outcome,
    SerialEngine,
    TaskFailedError,
    available_cores,
    spawn_seeds,
)
from bayes_ccr.fleet.houses import (
    ASHP_SHARE,
    HOUSE_RANGES,
    House,
    draw_houses,
    house_seeds,
    load_houses,
)
from bayes_ccr.fleet.report import write_fleet_report
from bayes_ccr.fleet.results import (
    FLEET_METRICS,
    QUANTILES,
    summarize,
    write_task_result,
)
from bayes_ccr.fleet.run import run_fleet
from bayes_ccr.fleet.tasks import (
    FleetConfig,
    HouseTask,
    fleet_tasks,
    run_closed_loop_task,
    run_house,
    task_seed,
)

__all__ = [
    "ASHP_SHARE",
    "FLEET_METRICS",
    "HOUSE_RANGES",
    "QUANTILES",
    "DaskEngine",
    "Engine",
    "FleetConfig",
    "House",
    "HouseTask",
    "Outcome",
    "SerialEngine",
    "TaskFailedError",
    "available_cores",
    "draw_houses",
    "fleet_tasks",
    "house_seeds",
    "load_houses",
    "make_engine",
    "parse_scheduler",
    "run_closed_loop_task",
    "run_fleet",
    "run_house",
    "spawn_seeds",
    "summarize",
    "task_seed",
    "tune_malloc",
    "write_fleet_report",
    "write_task_result",
]
