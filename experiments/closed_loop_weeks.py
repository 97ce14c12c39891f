"""Closed-loop heating-season weeks, every controller, on the plant (issue 7 (c)).

Run: ``OMP_NUM_THREADS=1 python -m experiments.closed_loop_weeks``
(options: ``--sites greensboro sandpoint --days 7 --controllers thermostat pi
oracle ccr-ies ccr-esmda`` (also ccr-chees, ccr-laplace, ccr-nuts, ccr-nm, with
the settings of :data:`SETTINGS`); ``--replan-every K`` plans every K steps;
``--seeds N`` repeats every run with N seeds and reports means;
``--scheduler local|ADDRESS`` spreads the runs over a dask cluster,
``--workers K``, default ``none``: one after the other here)

For each site the week starts at the first day of its BOPTEST-style peak-heating
window (coldest 14 days of the TMY year after a 7-day warm-up). Each CCR
controller fits its own model on 28 days of emulator data before the week and
plans on XGBoost weather forecasts; the oracle sees the true weather. Writes
``reports/closed_loop_weeks/<site>/<controller>/`` (results.json, trajectories.csv)
and ``reports/closed_loop_weeks/summary.md`` / ``summary.json``. With
``--seeds N`` (N > 1) the seeds are spawned from ``SeedSequence(--seed)``
(:func:`bayes_ccr.fleet.spawn_seeds`), each run lands in ``.../<controller>/
seed-<s>/`` and the summary holds the mean over the seeds and every seed's run.
A run that fails is retried once, then reported; the exit status is the number
of failed runs.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from bayes_ccr.control.loop_config import _METHOD
from bayes_ccr.control.methods import LOOP_SETTINGS

#: Inverse-method settings per controller: the per-step settings every loop
#: command uses (:data:`bayes_ccr.control.methods.LOOP_SETTINGS`).
SETTINGS: dict[str, dict[str, int]] = {
    c: dict(LOOP_SETTINGS[_METHOD[c]])
    for c in ("ccr-ies", "ccr-esmda", "ccr-chees", "ccr-laplace", "ccr-nuts", "ccr-nm")
}


def main(argv: list[str] | None = None) -> int:
    import torch

    from bayes_ccr.control.closed_loop import SUMMARY_KEYS, ClosedLoopConfig
    from bayes_ccr.data.weather import load_weather
    from bayes_ccr.fleet import (
        make_engine,
        run_closed_loop_task,
        spawn_seeds,
        write_task_result,
    )
    from bayes_ccr.plant import heating_windows

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sites", nargs="+", default=["greensboro", "sandpoint"])
    ap.add_argument("--days", type=float, default=7.0)
    ap.add_argument(
        "--controllers",
        nargs="+",
        default=["thermostat", "pi", "oracle", "ccr-ies", "ccr-esmda"],
    )
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--seeds", type=int, default=1, help="repetitions per run (default 1)"
    )
    ap.add_argument(
        "--scheduler", default="none", help="none (default), local or an address"
    )
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument(
        "--replan-every",
        type=int,
        default=1,
        help="steps between plans (1: receding horizon; default 1)",
    )
    ap.add_argument("--out", type=Path, default=Path("reports/closed_loop_weeks"))
    args = ap.parse_args(argv)
    if args.replan_every < 1:
        ap.error(f"--replan-every must be >= 1, got {args.replan_every}")
    if args.seeds < 1:
        ap.error(f"--seeds must be >= 1, got {args.seeds}")
    torch.set_num_threads(1)
    seeds = [args.seed] if args.seeds == 1 else spawn_seeds(args.seed, args.seeds)
    runs: list[tuple[str, str, str, int]] = []  # site, start, controller, seed
    configs = []
    for site in args.sites:
        win = heating_windows(load_weather(site))["peak_heating"]
        start = f"{win.start:%m-%d}"
        for name in args.controllers:
            settings = dict(SETTINGS.get(name, {}))
            for s in seeds:
                runs.append((site, start, name, s))
                configs.append(
                    ClosedLoopConfig(
                        weather=site,
                        start=start,
                        days=args.days,
                        controller=name,
                        method_settings=settings,
                        replan_every=args.replan_every,
                        seed=s,
                    )
                )
    try:
        engine = make_engine(args.scheduler, args.workers)
    except ValueError as exc:
        ap.error(str(exc))
    done: dict[tuple[str, str], list[dict]] = {}
    failures = []
    keys = [f"{site}-{name}-{s}" for site, _, name, s in runs]
    tic = time.perf_counter()
    with engine:
        if engine.dashboard_link:
            print(f"dask dashboard: {engine.dashboard_link}", flush=True)
        for o in engine.run(run_closed_loop_task, configs, keys=keys):
            site, start, name, s = runs[o.index]
            if not o.ok:
                failures.append({"run": keys[o.index], "error": o.error})
                print(f"{site:10s} {name:11s} seed {s} FAILED: {o.error}", flush=True)
                continue
            out = args.out / site / name
            info = {
                "attempts": o.attempts,
                "compute_s": o.compute_s,
                "warnings": o.value["warnings"],
            }
            write_task_result(
                out if len(seeds) == 1 else out / f"seed-{s}", o.value, info
            )
            res = o.value["results"]
            done.setdefault((site, name), []).append(
                {k: res[k] for k in SUMMARY_KEYS} | {"seed": s}
            )
            print(
                f"{site:10s} {name:11s} "
                + "  ".join(
                    f"{k}={res[k]:.3f}"
                    if isinstance(res[k], float)
                    else f"{k}={res[k]}"
                    for k in SUMMARY_KEYS
                )
                + f"  ({o.compute_s:.0f} s)",
                flush=True,
            )
    print(f"{len(runs)} runs in {time.perf_counter() - tic:.0f} s", flush=True)
    summary: dict[str, dict[str, dict]] = {}
    for site, start, name, _ in runs:
        per_seed = sorted(
            done.get((site, name), []), key=lambda r: seeds.index(r["seed"])
        )
        if not per_seed or name in summary.get(site, {}):
            continue
        row = {k: _mean([r[k] for r in per_seed]) for k in SUMMARY_KEYS} | {
            "start": start
        }
        if len(seeds) > 1:
            row |= {"n_seeds": len(per_seed), "runs": per_seed}
        summary.setdefault(site, {})[name] = row
    args.out.mkdir(parents=True, exist_ok=True)
    blob: dict = dict(summary)
    if failures:
        blob["failures"] = failures
    (args.out / "summary.json").write_text(json.dumps(blob, indent=2))
    lines = [
        "| site | controller | K·h | kWh | energy cost | total cost | cov90 | s/step |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for site, rows in summary.items():
        for name, r in rows.items():
            cov = "-" if r["coverage_90"] is None else f"{r['coverage_90']:.2f}"
            lines.append(
                f"| {site} (from {r['start']}) | {name} | {r['discomfort_kh']:.2f} | "
                f"{r['energy_kwh']:.1f} | {r['energy_cost']:.2f} | "
                f"{r['total_cost']:.2f} | {cov} | {r['step_time_median_s']:.2f} |"
            )
    if len(seeds) > 1:
        lines.append(f"\nMeans over {len(seeds)} seeds {seeds}.")
    (args.out / "summary.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    print("rerun: OMP_NUM_THREADS=1 python -m experiments.closed_loop_weeks")
    return min(len(failures), 125)


def _mean(values: list) -> float | None:
    """Mean of the values that are numbers (None when there are none)."""
    nums = [v for v in values if v is not None]
    return sum(nums) / len(nums) if nums else None


if __name__ == "__main__":
    raise SystemExit(main())
