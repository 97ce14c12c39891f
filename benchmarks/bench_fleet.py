"""Fleet scale-out: 8 houses × 1 day of CCR-MPC, serial vs a LocalCluster (issue 10).

Run: ``OMP_NUM_THREADS=1 python -m benchmarks.bench_fleet``
(options: ``--houses 8 --days 1 --workers 2``)

Each house fits its own GP CCR model on 7 days of its emulator data, fits the
XGBoost weather forecaster and runs LM-IES CCR-MPC (30 members, 3 iterations,
6 h horizon in 1 h blocks) for every 15-minute step of the day: compute
dominates, as in a real fleet. The same fleet runs with ``--scheduler none``
and on a ``LocalCluster`` of ``--workers`` processes; the results must be
identical (timings aside). Target: a speed-up of at least 1.7 on 2 cores.

Printed and written to ``reports/bench/fleet.json``: wall times (serial; the
cluster's start and worker warm-up; the cluster's run), the speed-up with and
without the start-up, and the scaling model for sizing a real cluster: tasks
per second per worker, mean compute per task, bytes shipped per task (the
task out, the results and trajectories back) and the engine overhead per task
(``wall × workers − Σ compute`` over the tasks). CPU seconds per task and the
share of a core each task got (CPU / wall) are recorded with the load average
at the start and end: other jobs on a shared machine slow the cluster run
(which wants every core) more than the serial one, and the CPU share shows by
how much. So does the machine ceiling measured before and after the cluster
run: the speed-up two copies of a fixed CPU job get on the machine right then.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

LOOP = {
    "horizon": 24,
    "blocking": 4,
    "train_days": 7.0,
    "forecast": "xgboost",
    "expert": "gp",
}
SETTINGS = {"ccr-ies": {"n_members": 30, "max_iter": 3}}


def _warm() -> None:
    """Import what a task needs, so worker start-up is not timed as compute."""
    import bayes_ccr.ccr
    import bayes_ccr.control.closed_loop
    import bayes_ccr.forecast
    import bayes_ccr.plant  # noqa: F401


def _spin(n: int = 3_000_000) -> float:
    """A fixed pure-Python CPU job; returns its wall time."""
    tic = time.perf_counter()
    acc = 0
    for i in range(n):
        acc += i * i
    return time.perf_counter() - tic


def machine_ceiling(workers: int) -> float:
    """Speed-up the machine gives ``workers`` copies of a CPU job right now.

    ``workers × t(one job alone) / t(the copies run at once)``: 2.0 on 2 idle
    cores, less when other jobs share them. It calibrates the fleet speed-up
    measured beside it on a shared machine.
    """
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(workers) as pool:
        list(pool.map(_spin, [10_000] * workers))  # start the processes
        alone = min(pool.submit(_spin).result() for _ in range(2))
        tic = time.perf_counter()
        list(pool.map(_spin, [3_000_000] * workers))
        together = time.perf_counter() - tic
    return workers * alone / together


def list_schedule(times: list[float], workers: int) -> float:
    """Makespan of tasks taken in order by whichever worker frees up first."""
    free = [0.0] * workers
    for t in times:
        i = free.index(min(free))
        free[i] += t
    return max(free)


def _run_infos(run_dir: Path, houses: list[Any]) -> list[dict[str, Any]]:
    """Per-task run_info (compute_s, started_at, worker), in submission order."""
    return [
        json.loads(
            (run_dir / "houses" / h.house_id / "ccr-ies" / "results.json").read_text()
        )["run_info"]
        for h in houses
    ]


def _comparable(run_dir: Path) -> dict[str, Any]:
    import pandas as pd

    out = {}
    for res in sorted((run_dir / "houses").glob("*/*/results.json")):
        data = json.loads(res.read_text())
        data.pop("step_time_median_s")
        data["fit"].pop("fit_time_s", None)
        data.pop("run_info")
        traj = pd.read_csv(res.parent / "trajectories.csv", index_col=0)
        traj = traj.drop(columns=[c for c in traj.columns if c.endswith("time_s")])
        out[str(res.relative_to(run_dir))] = (data, traj.to_csv())
    return out


def main(argv: list[str] | None = None) -> dict[str, Any]:
    import torch

    from bayes_ccr.fleet import (
        FleetConfig,
        SerialEngine,
        available_cores,
        draw_houses,
        make_engine,
        run_fleet,
    )

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--houses", type=int, default=8)
    ap.add_argument("--days", type=float, default=1.0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path, default=Path("reports/bench/fleet.json"))
    args = ap.parse_args([] if argv is None else argv)
    torch.set_num_threads(1)
    _warm()
    houses = draw_houses(args.houses, seed=0)
    cfg = FleetConfig(
        start="01-20",
        days=args.days,
        controllers=("ccr-ies",),
        seed=0,
        loop=dict(LOOP),
        method_settings=SETTINGS,
    )
    load_start = os.getloadavg()
    print(
        f"{args.houses} houses × {args.days:g} day, ccr-ies {SETTINGS['ccr-ies']}, "
        f"{LOOP}; {available_cores()} cores, load average {load_start}",
        flush=True,
    )
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        tic = time.perf_counter()
        serial = run_fleet(
            houses, cfg, root / "none", SerialEngine(), progress=False, report=False
        )
        t_serial = time.perf_counter() - tic
        print(f"serial:          {t_serial:7.1f} s", flush=True)

        ceiling = machine_ceiling(args.workers)
        print(f"machine ceiling: {ceiling:.2f}x for {args.workers} CPU jobs now")
        tic = time.perf_counter()
        engine = make_engine("local", args.workers)
        engine.client.run(_warm)
        t_start = time.perf_counter() - tic
        try:
            tic, t_wall0 = time.perf_counter(), time.time()
            local = run_fleet(
                houses, cfg, root / "local", engine, progress=False, report=False
            )
            t_local = time.perf_counter() - tic
        finally:
            engine.close()
        ceiling_after = machine_ceiling(args.workers)
        infos = _run_infos(root / "local", houses)
        times = [r["compute_s"] for r in infos]
        makespan = list_schedule(times, args.workers)
        timeline = [
            {
                "worker": r["worker"],
                "start_s": r["started_at"] - t_wall0,
                "end_s": r["started_at"] - t_wall0 + r["compute_s"],
            }
            for r in infos
        ]
        identical = _comparable(root / "none") == _comparable(root / "local")
    load_end = os.getloadavg()
    eng = local["engine"]
    n = eng["tasks_run"]
    overhead = (t_local * args.workers - eng["compute_s_mean"] * n) / n
    result = {
        "houses": args.houses,
        "days": args.days,
        "workers": args.workers,
        "cores": available_cores(),
        "controller": "ccr-ies",
        "loop": LOOP,
        "method_settings": SETTINGS,
        "serial_s": t_serial,
        "cluster_start_s": t_start,
        "cluster_run_s": t_local,
        "speedup": t_serial / t_local,
        "speedup_with_start": t_serial / (t_local + t_start),
        "task_compute_s": times,
        "list_schedule_makespan_s": makespan,
        "timeline": timeline,
        "best_speedup_for_these_tasks": t_serial / makespan,
        "machine_ceiling_before": ceiling,
        "machine_ceiling_after": ceiling_after,
        "identical_results": identical,
        "n_failed": serial["n_failed"] + local["n_failed"],
        "tasks_per_s_per_worker": eng["tasks_per_s_per_worker"],
        "compute_s_per_task_cluster": eng["compute_s_mean"],
        "compute_s_per_task_serial": serial["engine"]["compute_s_mean"],
        "cpu_s_per_task_cluster": eng["cpu_s_mean"],
        "cpu_s_per_task_serial": serial["engine"]["cpu_s_mean"],
        "cpu_share_cluster": eng["cpu_s_mean"] / eng["compute_s_mean"],
        "cpu_share_serial": serial["engine"]["cpu_s_mean"]
        / serial["engine"]["compute_s_mean"],
        "bytes_sent_per_task": eng["bytes_sent_mean"],
        "bytes_returned_per_task": eng["bytes_returned_mean"],
        "overhead_s_per_task": overhead,
        "load_average_start": load_start,
        "load_average_end": load_end,
        "python": sys.version.split()[0],
        "machine": platform.machine(),
    }
    print(
        f"local cluster:   {t_local:7.1f} s on {args.workers} workers "
        f"(+ {t_start:.1f} s to start and warm up)\n"
        f"speed-up:        {result['speedup']:.2f}x "
        f"({result['speedup_with_start']:.2f}x with the start-up; target >= 1.7)\n"
        f"machine ceiling: {ceiling:.2f}x before, {ceiling_after:.2f}x after "
        f"the cluster run (2 CPU jobs at once vs one alone)\n"
        f"identical:       {identical}\n"
        f"per worker:      {eng['tasks_per_s_per_worker']:.4f} tasks/s "
        f"({eng['compute_s_mean']:.1f} s compute per task on the cluster, "
        f"{serial['engine']['compute_s_mean']:.1f} s serial)\n"
        f"CPU per task:    {eng['cpu_s_mean']:.1f} s on the cluster "
        f"({result['cpu_share_cluster']:.2f} of a core), "
        f"{serial['engine']['cpu_s_mean']:.1f} s serial "
        f"({result['cpu_share_serial']:.2f} of a core)\n"
        f"shipped:         {eng['bytes_sent_mean']:.0f} B out, "
        f"{eng['bytes_returned_mean']:.0f} B back per task\n"
        f"engine overhead: {overhead:.2f} s per task (idle workers included)\n"
        f"task times:      {', '.join(f'{t:.1f}' for t in times)} s; taken in "
        f"order by {args.workers} workers they need {makespan:.1f} s "
        f"(best speed-up {t_serial / makespan:.2f}x)\n"
        "timeline (s after the cluster run began): "
        + "; ".join(
            f"{r['worker'].rsplit(':', 1)[-1]} {r['start_s']:.1f}-{r['end_s']:.1f}"
            for r in timeline
        )
        + f"\nload average:    {load_start} at start, {load_end} at end",
        flush=True,
    )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2))
    print(f"wrote {args.out}")
    return result


if __name__ == "__main__":
    main(sys.argv[1:])
