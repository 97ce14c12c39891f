"""What a risk-aware plan costs against today's mean-rollout plan (issue 16).

Run: ``OMP_NUM_THREADS=1 python -m benchmarks.bench_risk``

On the default house (GP experts, softmax gate; 21 days of data), one origin,
XGBoost forecast paths, blocks of 4 steps, the same process:

- mean-rollout plan: LM-IES, 32 members, 10 iterations (the baseline);
- chance-constrained plan, S = 12 scenarios (forecast paths x model noise),
  by LM-IES with the ``risk`` rule (one rollout call per iteration for the
  32 x 13 rows), and by Laplace (L-BFGS mode on the numpy adjoint, 32
  IMH-corrected draws) with the MAP applied;

at horizons of 48 and 96 steps: wall and CPU seconds per plan (median of 3)
and their ratio to the baseline of the same horizon. Target: a risk-aware
plan within a few seconds per step. The machine is shared, so CPU time is the
load-independent figure.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable
from typing import Any

import numpy as np


def _median_s(fn: Callable[[], Any], reps: int = 3) -> tuple[float, float]:
    fn()
    wall, cpu = [], []
    for _ in range(reps):
        t, c = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    return float(np.median(wall)), float(np.median(cpu))


def main() -> None:
    from bayes_ccr.control import ControlWeights, MPCSettings, RiskSpec, plan
    from bayes_ccr.plant import Scenario
    from benchmarks.bench_control import fitted_problem

    warnings.simplefilter("ignore")
    risk = RiskSpec(epsilon=0.05, n_scenarios=12, sensor_noise_std=0.1)
    cases = {
        "mean rollout, LM-IES": (MPCSettings(), "lm_ies", {"n_members": 32}),
        "chance, LM-IES + risk rule": (
            MPCSettings(weights=ControlWeights(energy=30.0), risk=risk, summary="risk"),
            "lm_ies",
            {"n_members": 32},
        ),
        "chance, Laplace + MAP": (
            MPCSettings(weights=ControlWeights(energy=30.0), risk=risk, summary="map"),
            "laplace",
            {"n_draws": 32, "n_chains": 4},
        ),
    }
    print(f"{'case':32s} {'horizon':>7s} {'wall s':>7s} {'cpu s':>7s} {'x base':>7s}")
    for horizon in (48, 96):
        base = None
        for name, (st, method, kw) in cases.items():
            st = MPCSettings(
                horizon=horizon,
                blocking=4,
                weights=st.weights,
                risk=st.risk,
                summary=st.summary,
                method=method,
            )

            def one(st: MPCSettings = st, method: str = method, kw: dict = kw) -> Any:
                prob = fitted_problem(st, Scenario())
                return plan(prob, method, seed=1, **kw)

            wall, cpu = _median_s(one)
            base = cpu if base is None else base
            print(
                f"{name:32s} {horizon:7d} {wall:7.2f} {cpu:7.2f} {cpu / base:7.1f}",
                flush=True,
            )


if __name__ == "__main__":
    main()
