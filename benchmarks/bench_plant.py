"""Plant emulator speed: ``python -m benchmarks.bench_plant``.

Target (issue 3): ``bayes-ccr simulate --weather greensboro --days 60`` writes
its 15-minute dataset in under 10 s on 2 cores. Measured here in-process
(weather, simulation, writing) and end to end as a subprocess, which adds the
interpreter start and imports.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

TARGET_S = 10.0


def _best(fn, repeat: int = 3) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main() -> None:
    """Print the timing table."""
    from bayes_ccr.data.weather import load_weather
    from bayes_ccr.plant import (
        HeatPump,
        Plant,
        RCBuilding,
        Thermostat,
        generate_dataset,
        run_closed_loop,
        write_dataset,
    )

    rows = []
    rows.append(
        ("load_weather greensboro 15min", _best(lambda: load_weather("greensboro")))
    )
    weather = load_weather("greensboro")
    rows.append(
        (
            "generate_dataset 60 d (5760 steps)",
            _best(lambda: generate_dataset(weather, days=60, seed=0)),
        )
    )
    data = generate_dataset(weather, days=60, seed=0)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "data.csv"
        rows.append(("write CSV 60 d", _best(lambda: write_dataset(data, out))))

        def year() -> None:
            p = Plant(RCBuilding(), HeatPump.gshp(), weather, seed=0)
            run_closed_loop(p, Thermostat.for_plant(p), len(weather))

        t_year = _best(year, repeat=1)
        rows.append(("closed loop 1 year thermostat (35040 steps)", t_year))

        def cli() -> None:
            subprocess.run(
                [
                    sys.executable,
                    "-m",
                    "bayes_ccr.cli",
                    "simulate",
                    "--weather",
                    "greensboro",
                    "--days",
                    "60",
                    "--out",
                    str(out),
                ],
                check=True,
                capture_output=True,
            )

        t_cli = _best(cli)
        rows.append(("bayes-ccr simulate --days 60 (subprocess)", t_cli))
    width = max(len(r[0]) for r in rows)
    for name, sec in rows:
        print(f"{name:<{width}}  {sec:8.3f} s")
    print(f"{'per closed-loop step':<{width}}  {1e6 * t_year / len(weather):8.1f} µs")
    verdict = "OK" if t_cli < TARGET_S else "SLOW"
    print(f"target: simulate 60 d under {TARGET_S:.0f} s -> {verdict}")


if __name__ == "__main__":
    main()
