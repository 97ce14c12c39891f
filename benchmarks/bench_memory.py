"""Memory of a long CCR-MPC closed loop: what each step leaves behind.

Run: ``OMP_NUM_THREADS=1 python -m benchmarks.bench_memory [--steps N]``

Target: a 7-day closed loop (672 steps at 15 min) within 1.5 GB peak RSS.
A 7-day CCR-MPC run takes about an hour on 2 cores, so this runs ``N``
planned steps (default 24) of the same loop and measures, after every step,
the Python-heap memory still held (``tracemalloc``, after a garbage
collection; numpy's arrays are traced) and the process RSS. The growth per
planned step, fitted by least squares over the steps, is extrapolated to 672
steps on top of the memory the loop starts with:

    peak_7d ~ RSS at the start of the loop + 672 x (retained growth per step)

which is honest as long as nothing else grows (the per-step records, a few
hundred bytes each, are in the measured growth).

What is kept per step depends on ``keep_plans`` (``MPCSettings`` /
``ClosedLoopConfig``): ``False`` (the default) keeps the per-step records
only; ``True`` keeps every full plan (posterior, predictive paths, problem).
Before ``keep_plans`` existed every plan was kept, and each plan's
``InverseProblem`` also held a dense ``(3 H)^2`` noise Cholesky factor
(0.66 MB at H = 96) although the noise is diagonal; that factor is no longer
built (its size at this horizon is printed for reference).

Settings, sized to run in minutes: the default house, horizon 96 (24 h, the
size that sets the memory of a plan), blocking 4, LM-IES with 30 members
and 3 iterations (the default is 100 members, 10 iterations: more members
mean larger posterior arrays per kept plan, not more retained memory with
``keep_plans=False``), 200 predictive paths (the default), the default
model (softmax gate, GP experts) fitted on 7 days instead of 28 (the model is
shared by every step, so its size is part of the starting RSS, not of the
growth; polynomial experts diverge over a 96-step horizon), perfect weather.
"""

from __future__ import annotations

import argparse
import gc
import resource
import time
import tracemalloc
from typing import Any

import numpy as np
import pandas as pd

STEPS_7D = 7 * 96
TARGET_GB = 1.5


def _rss_mb() -> float:
    """Current resident set size (MB) from /proc (Linux)."""
    with open("/proc/self/statm") as f:
        pages = int(f.read().split()[1])
    return pages * resource.getpagesize() / 2**20


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _run(model: Any, keep_plans: bool, steps: int, members: int) -> dict[str, Any]:
    from bayes_ccr.control import ClosedLoopConfig, run_closed_loop_experiment

    n_fallback = model.spec.max_lag + 1
    days = (steps + n_fallback) / 96
    cfg = ClosedLoopConfig(
        start="01-20",
        days=days,
        controller="ccr-ies",
        horizon=96,
        blocking=4,
        train_days=7.0,
        forecast="perfect",
        method_settings={"n_members": members, "max_iter": 3},
        keep_plans=keep_plans,
    )
    heap: list[float] = []
    rss: list[float] = []
    keep: dict[str, Any] = {}

    def sample(done: int, total: int) -> None:
        gc.collect()
        heap.append(tracemalloc.get_traced_memory()[0] / 2**20)
        rss.append(_rss_mb())

    gc.collect()
    tracemalloc.start()
    heap0, rss0 = tracemalloc.get_traced_memory()[0] / 2**20, _rss_mb()
    tic = time.perf_counter()
    run_closed_loop_experiment(cfg, model=model, progress=sample, keep=keep)
    wall = time.perf_counter() - tic
    tracemalloc.stop()
    ctl = keep["controller"]
    planned = [r["k"] for r in ctl.records if r["mode"] == "lm_ies"]
    if ctl._last is None:
        raise RuntimeError("no plan succeeded: nothing to measure")
    k = np.array(planned)
    h = np.asarray(heap)[k]
    slope = float(np.polyfit(np.arange(k.size), h, 1)[0]) if k.size > 2 else np.nan
    plan = ctl._last
    chol_mb = plan.problem.to_inverse_problem().noise_chol.nbytes / 2**20
    return {
        "keep_plans": keep_plans,
        "planned_steps": k.size,
        "plans_kept": len(ctl.plans),
        "s_per_step": wall / len(ctl.records),
        "heap_start_mb": heap0,
        "heap_end_mb": heap[-1],
        "growth_mb_per_step": slope,
        "rss_start_mb": rss0,
        "rss_end_mb": rss[-1],
        "dense_chol_mb": chol_mb,
        "n_obs": plan.problem.to_inverse_problem().n_obs,
    }


def main(argv: list[str] | None = None) -> None:
    import torch

    from bayes_ccr.control.closed_loop import fit_default_model
    from bayes_ccr.data.weather import load_weather

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=24, help="planned steps per run")
    ap.add_argument("--members", type=int, default=30, help="LM-IES members")
    args = ap.parse_args([] if argv is None else argv)
    torch.set_num_threads(1)
    wx = load_weather("greensboro")
    model, _ = fit_default_model(
        wx, pd.Timestamp("2021-01-20"), 7.0, expert="gp", n_clusters=2, seed=0
    )
    print(
        f"CCR-MPC (LM-IES, {args.members} members, 3 iterations), horizon 96, "
        f"{args.steps} planned steps per run; extrapolated to {STEPS_7D} steps"
    )
    print(
        "| keep_plans | plans kept | s/step | heap growth MB/step | "
        "RSS start MB | RSS end MB | 7-day peak MB (extrapolated) | target |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    rows = []
    for keep in (False, True):
        r = _run(model, keep, args.steps, args.members)
        rows.append(r)
        growth = max(r["growth_mb_per_step"], 0.0)
        peak7 = max(r["rss_start_mb"], r["rss_end_mb"]) + STEPS_7D * growth
        ok = "ok" if peak7 <= TARGET_GB * 1024 else "OVER"
        print(
            f"| {keep} | {r['plans_kept']} | {r['s_per_step']:.2f} | "
            f"{r['growth_mb_per_step']:.4f} | {r['rss_start_mb']:.0f} | "
            f"{r['rss_end_mb']:.0f} | {peak7:.0f} | {ok} (<= {TARGET_GB} GB) |",
            flush=True,
        )
    r = rows[0]
    print(
        f"the dense noise Cholesky a plan used to hold: {r['n_obs']} x {r['n_obs']} "
        f"= {r['dense_chol_mb']:.2f} MB, x {STEPS_7D} steps = "
        f"{r['dense_chol_mb'] * STEPS_7D:.0f} MB over 7 days"
    )
    print(f"peak RSS of this process: {_peak_rss_mb():.0f} MB")


if __name__ == "__main__":
    import sys

    main(sys.argv[1:])
