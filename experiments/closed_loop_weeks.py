"""Closed-loop heating-season weeks, every controller, on the plant (issue 7 (c)).

Run: ``OMP_NUM_THREADS=1 python -m experiments.closed_loop_weeks``
(options: ``--sites greensboro sandpoint --days 7 --controllers thermostat pi
oracle ccr-ies ccr-esmda``)

For each site the week starts at the first day of its BOPTEST-style peak-heating
window (coldest 14 days of the TMY year after a 7-day warm-up). Each CCR
controller fits its own model on 28 days of emulator data before the week and
plans on XGBoost weather forecasts; the oracle sees the true weather. Writes
``reports/closed_loop_weeks/<site>/<controller>/`` (results.json, trajectories.csv)
and ``reports/closed_loop_weeks/summary.md`` / ``summary.json``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

COLUMNS = (
    "discomfort_kh",
    "energy_kwh",
    "energy_cost",
    "total_cost",
    "coverage_90",
    "step_time_median_s",
)


def main(argv: list[str] | None = None) -> int:
    import torch

    from bayes_ccr.control.closed_loop import (
        ClosedLoopConfig,
        run_closed_loop_experiment,
    )
    from bayes_ccr.data.weather import load_weather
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
    ap.add_argument("--out", type=Path, default=Path("reports/closed_loop_weeks"))
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    summary: dict[str, dict[str, dict]] = {}
    for site in args.sites:
        win = heating_windows(load_weather(site))["peak_heating"]
        start = f"{win.start:%m-%d}"
        summary[site] = {}
        for name in args.controllers:
            settings = (
                {"n_members": 100, "max_iter": 10}
                if name == "ccr-ies"
                else ({"n_members": 100} if name == "ccr-esmda" else {})
            )
            cfg = ClosedLoopConfig(
                weather=site,
                start=start,
                days=args.days,
                controller=name,
                method_settings=settings,
                seed=args.seed,
            )
            tic = time.perf_counter()
            res = run_closed_loop_experiment(cfg, out_dir=args.out / site / name)
            summary[site][name] = {k: res[k] for k in COLUMNS} | {"start": start}
            print(
                f"{site:10s} {name:11s} "
                + "  ".join(
                    f"{k}={res[k]:.3f}"
                    if isinstance(res[k], float)
                    else f"{k}={res[k]}"
                    for k in COLUMNS
                )
                + f"  ({time.perf_counter() - tic:.0f} s)",
                flush=True,
            )
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "summary.json").write_text(json.dumps(summary, indent=2))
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
    (args.out / "summary.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    print("rerun: OMP_NUM_THREADS=1 python -m experiments.closed_loop_weeks")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
