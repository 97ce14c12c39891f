"""The lean predictive form against the estimator's object path, in one process.

Run: ``OMP_NUM_THREADS=1 python -m benchmarks.bench_lean``

The default closed-loop model (``fit_default_model``: 28 days of Greensboro
emulator data, softmax gate, GP experts, which are sparse GPs of 128 inducing
points at this size), 100 members, a 96-step horizon (24 h at 15 min), the
emulator's own weather and a random plan.  Timed single-threaded, best of
several repeats of each, wall clock and the CPU time of the process (the robust
one on a shared machine, see ``_best2``):

- the mean rollout a planner's numpy forward makes (``sample=False,
  with_var=False``): object path (``lean=False``) against the lean form
  (target: at most 15 ms);
- the mean rollout with its per-step variance, and the sampled rollout;
- the torch rollout (``rollout_torch``) forward, and forward + backward;
- one ``LeanCCR`` call on 100 rows: ``mean`` (float64 and float32),
  ``moments`` and ``mean_and_grad``;
- ``lean(n_inducing=m)`` (each GP's posterior carried by m of its 128
  points): the mean rollout's time and the change of the mean CRPS on three
  held-out days of emulator data after the training window (target: at most
  1 %).

Each pair also prints the largest difference of its outputs.  The machine is
shared: the load average is printed beside the numbers, and the ratios (both
sides measured in the same run) are what carries over.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import pandas as pd

N_MEMBERS, HORIZON = 100, 96
TARGET_MS = 15.0


def _best(f: Callable[[], Any], repeats: int) -> tuple[float, Any]:
    """Smallest CPU time of ``repeats`` calls (seconds) and the last result."""
    _, cpu, out = _best2(f, repeats)
    return cpu, out


def _best2(f: Callable[[], Any], repeats: int) -> tuple[float, float, Any]:
    """Smallest wall and CPU times of ``repeats`` calls (seconds), last result.

    On a shared machine the wall clock of a 96-step loop includes the
    scheduler's preemptions (single steps of 0.13 ms were seen taking 8 to
    15 ms at a load of 7 on 2 cores); the process's CPU time does not.
    """
    wall, cpu, out = np.inf, np.inf, None
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        out = f()
        cpu = min(cpu, time.process_time() - c)
        wall = min(wall, time.perf_counter() - t)
    return wall, cpu, out


class _WithLean:
    """A model whose ``lean()`` is a given lean form (to time the options)."""

    def __init__(self, model: Any, lean: Any) -> None:
        self._model, self._lean = model, lean

    @property
    def n_features_in_(self) -> int:
        return int(self._model.n_features_in_)

    def predict_dist(self, X: Any) -> Any:
        return self._model.predict_dist(X)

    def lean(self) -> Any:
        return self._lean

    def training_range(self) -> Any:
        return self._model.training_range()


def _held_out(model: Any) -> tuple[np.ndarray, np.ndarray]:
    """Three emulator days after the training window (the model never saw them)."""
    from bayes_ccr.control.lags import make_lagged
    from bayes_ccr.data.weather import load_weather
    from bayes_ccr.plant.generator import generate_dataset

    wx = load_weather("greensboro")
    frame = generate_dataset(wx, days=3, start=pd.Timestamp("2021-01-20"), seed=5)
    X, y, _ = make_lagged(frame.set_index("time"), model.spec)
    return X, y


def _setup() -> tuple[Any, Any, np.ndarray, np.ndarray]:
    from bayes_ccr.control.closed_loop import fit_default_model, with_previous_year
    from bayes_ccr.control.rollout import History
    from bayes_ccr.data.weather import load_weather
    from bayes_ccr.plant.generator import generate_dataset

    wx = load_weather("greensboro")
    origin = pd.Timestamp("2021-01-20")
    t = time.perf_counter()
    model, _ = fit_default_model(wx, origin, 28.0, expert="gp", seed=0)
    print(f"fit_default_model (28 days): {time.perf_counter() - t:.1f} s")
    spec = model.spec
    start = origin - pd.Timedelta(days=1) + pd.Timedelta("15min")
    frame = generate_dataset(with_previous_year(wx), days=2, start=start, seed=3)
    frame = frame.set_index("time")
    past = frame[frame.index <= origin]
    hist = History.from_frame(past, spec)
    exog = frame[frame.index > origin][list(spec.exogenous)].to_numpy()[:HORIZON]
    rng = np.random.default_rng(0)
    U = rng.uniform(0.0, 1.5, size=(N_MEMBERS, HORIZON, spec.n_controls))
    return model, hist, exog, U


def main() -> None:
    import torch

    from bayes_ccr.control.rollout import rollout, rollout_torch

    torch.set_num_threads(1)
    model, hist, exog, U = _setup()
    spec = model.spec
    est = model.estimator
    print(
        f"model: {est.n_clusters_} clusters, experts "
        f"{[type(getattr(e, 'delegate_', None) or e).__name__ for e in est.experts_]}"
        f", {spec.n_features} inputs; {N_MEMBERS} members x {HORIZON} steps"
    )
    lean = model.lean()
    rows: list[tuple[str, float, float, float, float, float]] = []

    def pair(name: str, run: Callable[[bool], Any], diff: Callable, k: int) -> None:
        w_old, c_old, a = _best2(lambda: run(False), k)
        w_new, c_new, b = _best2(lambda: run(True), k)
        ms = [1e3 * v for v in (w_old, c_old, w_new, c_new)]
        rows.append((name, ms[0], ms[1], ms[2], ms[3], float(diff(a, b))))

    def np_diff(a: Any, b: Any) -> float:
        d = np.abs(a.y - b.y)
        if a.var is not None:
            d = np.maximum(d, np.abs(a.var - b.var))
        return float(np.nanmax(d))

    pair(
        "mean rollout (planning forward)",
        lambda lf: rollout(
            model, spec, hist, exog, U, sample=False, with_var=False, lean=lf
        ),
        np_diff,
        7,
    )
    pair(
        "mean + variance rollout",
        lambda lf: rollout(model, spec, hist, exog, U, sample=False, lean=lf),
        np_diff,
        3,
    )
    pair(
        "sampled rollout (seed 1)",
        lambda lf: rollout(model, spec, hist, exog, U, sample=True, seed=1, lean=lf),
        np_diff,
        3,
    )
    Ut = torch.tensor(U)

    def torch_fwd(lf: bool) -> Any:
        with torch.no_grad():
            return rollout_torch(model, spec, hist, exog, Ut, lean=lf)

    def torch_fwd_bwd(lf: bool) -> Any:
        u = Ut.clone().requires_grad_(True)
        mean, var = rollout_torch(model, spec, hist, exog, u, lean=lf)
        (mean.sum() + var.sum()).backward()
        return u.grad

    pair(
        "torch rollout, forward",
        torch_fwd,
        lambda a, b: (a[0] - b[0]).abs().max().item(),
        3,
    )
    pair(
        "torch rollout, forward + backward",
        torch_fwd_bwd,
        lambda a, b: (a - b).abs().max().item(),
        3,
    )

    load = os.getloadavg()[0]
    print(f"\nload average {load:.1f} on {os.cpu_count()} cores; best of k, ms")
    print(
        f"{'':34s} {'object':>15s} {'lean':>15s} {'ratio':>6s} {'max diff':>9s}\n"
        f"{'':34s} {'wall':>7s} {'cpu':>7s} {'wall':>7s} {'cpu':>7s} {'(cpu)':>6s}"
    )
    for name, w_old, c_old, w_new, c_new, d in rows:
        print(
            f"{name:34s} {w_old:7.1f} {c_old:7.1f} {w_new:7.1f} {c_new:7.1f} "
            f"{c_old / c_new:5.1f}x {d:9.1e}"
        )
    t_mean = rows[0][4]
    verdict = "met" if t_mean <= TARGET_MS else "NOT met"
    print(
        f"target: lean mean rollout <= {TARGET_MS:g} ms (cpu): {verdict} "
        f"({t_mean:.1f} ms)"
    )

    lo, hi = model.training_range()
    X = np.random.default_rng(1).uniform(lo, hi, size=(N_MEMBERS, spec.n_features))
    lean32 = model.lean(dtype="float32")
    Xt = torch.tensor(X)
    calls = {
        "mean (float64)": lambda: lean.mean(X),
        "mean (float32)": lambda: lean32.mean(X),
        "moments": lambda: lean.moments(X),
        "mean_and_grad": lambda: lean.mean_and_grad(X),
        "components": lambda: lean.components(X),
        "mean_torch (no grad)": lambda: _no_grad(lean.mean_torch, Xt),
        "moments_torch (no grad)": lambda: _no_grad(lean.moments_torch, Xt),
    }
    print(f"\nLeanCCR per call on {N_MEMBERS} rows (best of 50, cpu µs)")
    for name, f in calls.items():
        print(f"  {name:26s} {_best(f, 50)[0] * 1e6:8.1f}")
    err32 = np.abs(lean32.mean(X) - lean.mean(X)).max()
    print(f"  float32 mean: largest |error| {err32:.1e} (y in °C)")

    from bayes_ccr.metrics import crps_mixture

    Xh, yh = _held_out(model)
    base = float(np.mean(est.predict_dist(Xh).crps(yh)))
    print(
        f"\nlean options on {len(yh)} held-out rows (full model's CRPS {base:.4f} K;"
        " m = n_inducing, f32 = dtype float32)"
    )
    print(
        f"  {'m':>5s} {'rollout cpu ms':>15s} {'CRPS change':>12s} {'|mean diff|':>12s}"
    )
    options: list[tuple[str, dict[str, Any]]] = [
        ("all", {}),
        ("64", {"n_inducing": 64}),
        ("32", {"n_inducing": 32}),
        ("16", {"n_inducing": 16}),
        ("f32", {"dtype": "float32"}),
    ]
    for label, opts in options:
        lf = model.lean(**opts)
        crps = float(np.mean(crps_mixture(yh, *lf.components(Xh))))
        wrapped = _WithLean(model, lf)

        def run(m: Any = wrapped) -> Any:
            return rollout(m, spec, hist, exog, U, sample=False, with_var=False)

        t, _ = _best(run, 5)
        dm = np.abs(lf.mean(Xh) - lean.mean(Xh)).max()
        print(
            f"  {label:>5} {t * 1e3:15.1f} {100 * (crps / base - 1):+11.3f}% {dm:12.1e}"
        )


def _no_grad(f: Callable[[Any], Any], x: Any) -> Any:
    import torch

    with torch.no_grad():
        return f(x)


if __name__ == "__main__":
    main()
