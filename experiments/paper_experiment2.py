"""The paper's experiment 2 on the emulator: forward models in a 500-step loop.

Issue 7 (b).

Run: ``OMP_NUM_THREADS=1 python -m experiments.paper_experiment2``
(options: ``--site greensboro --models dnn poly2 forest knn ccr-paper ccr-poly
ccr-gp --modes batch sequential``; ``--quick`` for a 96-step smoke run)

The paper's Tables 1 and 2 compare forward models (DNN, polynomial, random
forest, nearest neighbours, CCR) first by how well they predict (Table 1), then
by the discomfort of the controller built on each (Table 2). Here every model is
fitted on the same 28 days of 15-minute emulator data before the window (PRBS and
thermostat excitation, the experiment-2 columns), and:

- **Table 1**, forward skill on the 500 steps after training, which no model saw
  (new excitation, same house): one-step R², RMSE, CRPS and 90 % coverage, and a
  500-step free run (the model fed its own predictions, true weather and the
  recorded powers) with R² of its median and 90 % coverage of its sampled band.
- **Table 2**, control over the same 500 steps with LM-IES (100 members), on the
  plant: *batch* is the paper's §3.3.1, one open-loop plan over all 500 steps
  applied in turn; *sequential* is the receding horizon of §3.3.2, a 24 h plan
  re-made every ``--replan`` steps (default 8 = 2 h, two control blocks, so
  that seven models fit the compute budget of 2 cores: a plan through the
  forest or the nearest-neighbour model takes 10-12 s). The plant's room decides the
  discomfort (K·h outside the comfort band, and Eqn 49's mean squared deviation
  from the setpoint); beside it is the discomfort the surrogate believed it
  achieved: the same measures on the plan's predicted median temperature for
  each applied control (lead 1 at a fresh plan, lead j+1 j steps after it).
  Thermostat, PI and the oracle run the same window for reference. Every
  controller sees the true weather (a 500-step plan is beyond the XGBoost
  forecaster's 96 leads, and the table is about forward models, not forecasts;
  ``experiments.closed_loop_weeks`` plans on forecasts).

Writes ``reports/paper_experiment2/`` (table1.json/.md, table2.json/.md, one
folder per run with results.json and trajectories.csv, and table2.png).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

N_STEPS = 500
MODELS = ("dnn", "poly2", "forest", "knn", "ccr-paper", "ccr-poly", "ccr-gp")
MODES = ("batch", "sequential")
REFERENCES = ("thermostat", "pi", "oracle")


def make_estimator(name: str, seed: int) -> Any:
    """The forward model ``name`` (see the module docstring)."""
    from sklearn.ensemble import RandomForestRegressor

    from bayes_ccr.ccr import BayesianCCR
    from bayes_ccr.ccr.baselines import ResidualGaussianRegressor, make_baseline

    if name == "dnn":
        return make_baseline("mlp", random_state=seed)
    if name == "poly2":
        return make_baseline("poly2", random_state=seed)
    if name == "forest":
        # 50 trees instead of the baseline's 200: the same fit quality on this
        # data (Table 1), four times cheaper inside a 500-step rollout.
        forest = RandomForestRegressor(
            n_estimators=50,
            min_samples_leaf=2,
            max_features=0.5,
            random_state=seed,
            n_jobs=1,
        )
        return ResidualGaussianRegressor(forest)
    if name == "knn":
        return make_baseline("knn", random_state=seed)
    if name == "ccr-paper":
        # The paper's CCR: XGBoost gate, hard assignment, polynomial experts.
        return BayesianCCR(
            gate="xgboost", expert="poly", gating="hard", random_state=seed
        )
    if name == "ccr-poly":
        # Quadratic experts: the default degree 5 runs away once a plan heats the
        # room past the training range (ccr-paper shows it).
        return BayesianCCR(
            gate="softmax",
            expert="poly",
            n_clusters=2,
            random_state=seed,
            expert_params={"degree": 2},
        )
    if name == "ccr-gp":
        return BayesianCCR(
            gate="softmax",
            expert="gp",
            n_clusters=2,
            random_state=seed,
        )
    raise ValueError(f"unknown model {name!r}; choose from {', '.join(MODELS)}")


def forward_skill(model: Any, test: pd.DataFrame, seed: int) -> dict[str, float]:
    """Table 1 row: one-step and free-run skill on unseen data."""
    from bayes_ccr.control import History, make_lagged
    from bayes_ccr.control.rollout import rollout
    from bayes_ccr.metrics import coverage, crps_sample, r2, rmse

    spec = model.spec
    X, y, _ = make_lagged(test, spec)
    dist = model.predict_dist(X)
    lo, hi = dist.interval(0.9)
    rng = np.random.default_rng(seed)
    one = {
        "r2_1step": r2(y, dist.mean),
        "rmse_1step": rmse(y, dist.mean),
        "crps_1step": float(np.mean(dist.crps(y))),
        "coverage90_1step": coverage(y, lo, hi),
    }
    m, d = spec.max_lag, spec.control_delay
    Y = test[spec.target].to_numpy(dtype=float)
    C = test[list(spec.controls)].to_numpy(dtype=float)
    # Target row m + j is driven by the control of row m + j - d; the history
    # holds the u_lags controls before the first of those.
    hist = History(y=Y[m - spec.y_lags : m], u=C[m - d - spec.u_lags : m - d])
    future = test.iloc[m:]
    exog = future[list(spec.exogenous)].to_numpy(dtype=float)
    U = C[m - d : len(test) - d]
    n = 100
    res = rollout(model, spec, hist, exog, np.broadcast_to(U, (n, *U.shape)), seed=rng)
    paths = res.y
    ok = np.all(np.isfinite(paths), axis=1)
    truth = future[spec.target].to_numpy(dtype=float)
    if not ok.any():
        free = {"r2_free": float("nan"), "rmse_free": float("nan")}
        free |= {"coverage90_free": float("nan"), "crps_free": float("nan")}
    else:
        p = paths[ok]
        med = np.median(p, axis=0)
        flo, fhi = np.quantile(p, [0.05, 0.95], axis=0)
        free = {
            "r2_free": r2(truth, med),
            "rmse_free": rmse(truth, med),
            "coverage90_free": coverage(truth, flo, fhi),
            "crps_free": float(np.mean(crps_sample(truth, p))),
        }
    return one | free | {"diverged_members": int((~ok).sum()), "n_free": len(truth)}


def surrogate_view(controller: Any, n_steps: int) -> np.ndarray:
    """What the surrogate predicted after each applied control, (n_steps, 3).

    For step k applied from the plan made at step k0 <= k: the plan's median,
    5 % and 95 % temperature at offset k - k0 (the measurement k + 1). NaN where
    no plan stood behind the control (fallback steps).
    """
    pred = np.full((n_steps, 3), np.nan)
    plan_k = [r["k"] for r in controller.records if r["mode"] not in _NOT_PLANNED]
    starts = dict(zip(plan_k, controller.plans, strict=True))
    current = None
    for rec in controller.records:
        k = rec["k"]
        if k in starts:
            current = (k, starts[k])
        if rec["mode"] in ("fallback", "plan_failed"):
            current = None
        if current is None:
            continue
        k0, p = current
        j = k - k0
        if j < p.temperature.shape[1]:
            pred[k] = np.quantile(p.temperature[:, j], [0.5, 0.05, 0.95])
    return pred


def score_surrogate(
    pred: np.ndarray, history: pd.DataFrame, scenario: Any, step_hours: float
) -> dict[str, float]:
    """K·h and Eqn 49 on the surrogate's predicted temperatures, and how often
    the measurement fell inside the band it predicted for it."""
    from bayes_ccr.metrics import coverage, discomfort, kelvin_hours

    # pred[k] is the prediction of the measurement after step k.
    times = pd.DatetimeIndex(history.index) + pd.Timedelta(hours=step_hours)
    ok = np.isfinite(pred[:, 0])
    lo, hi = scenario.comfort_bounds(times)
    sp = scenario.setpoint(times)
    # Fallback steps: the plant's own values, so both columns cover the same steps.
    room = history["room_temperature"].to_numpy(dtype=float)
    after = np.r_[room[1:], np.nan]
    full = np.where(ok, pred[:, 0], np.r_[room[1:], room[-1]])
    meas = np.r_[history["measured_temperature"].to_numpy(dtype=float)[1:], np.nan]
    hit = ok & np.isfinite(meas)
    if not hit.any():  # every plan failed: the fallback ran the whole window
        return {
            "surrogate_discomfort_kh": None,
            "surrogate_discomfort_mse": None,
            "surrogate_rmse_vs_room": None,
            "coverage90_as_applied": None,
            "n_planned_steps": 0,
        }
    return {
        "surrogate_discomfort_kh": kelvin_hours(full, lo, hi, step_hours),
        "surrogate_discomfort_mse": discomfort(full, sp),
        "surrogate_rmse_vs_room": float(
            np.sqrt(np.nanmean((pred[ok, 0] - after[ok]) ** 2))
        ),
        "coverage90_as_applied": coverage(meas[hit], pred[hit, 1], pred[hit, 2]),
        "n_planned_steps": int(ok.sum()),
    }


def _markdown(rows: list[dict[str, Any]], cols: list[tuple[str, str, str]]) -> str:
    head = "| " + " | ".join(c[1] for c in cols) + " |"
    sep = "|" + "---|" * len(cols)
    lines = [head, sep]
    for r in rows:
        cells = []
        for key, _, fmt in cols:
            v = r.get(key)
            cells.append("-" if v is None else (format(v, fmt) if fmt else str(v)))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _figure(rows: list[dict[str, Any]], path: Path) -> None:
    import matplotlib.pyplot as plt

    ccr = [r for r in rows if r.get("mode") in MODES]
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    for ax, mode in zip(axes, MODES, strict=True):
        rs = [r for r in ccr if r["mode"] == mode]
        x = np.arange(len(rs))
        ax.bar(x - 0.2, [r["discomfort_kh"] for r in rs], 0.4, label="plant")
        belief = [r["surrogate_discomfort_kh"] for r in rs]
        ax.bar(
            x + 0.2,
            [np.nan if b is None else b for b in belief],
            0.4,
            label="surrogate's belief",
        )
        for i, b in enumerate(belief):
            if b is None:  # every plan diverged: the thermostat ran the window
                ax.annotate("no plan", (i + 0.2, 0), rotation=90, fontsize=7)
        ax.set_xticks(x, [r["model"] for r in rs], rotation=30, ha="right")
        ax.set_title(f"{mode}: discomfort over {N_STEPS} steps")
        for ref in (r for r in rows if r.get("mode") == "reference"):
            ax.axhline(ref["discomfort_kh"], lw=0.8, ls="--", color="grey")
            ax.annotate(ref["model"], (len(rs) - 0.5, ref["discomfort_kh"]), fontsize=7)
    axes[0].set_ylabel("K·h outside the comfort band")
    axes[0].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    import torch

    from bayes_ccr.control import DynamicModel
    from bayes_ccr.control.closed_loop import (
        ClosedLoopConfig,
        default_spec,
        run_closed_loop_experiment,
        start_time,
        with_previous_year,
    )
    from bayes_ccr.data.weather import load_weather
    from bayes_ccr.plant import HeatPump, Scenario, heating_windows
    from bayes_ccr.plant.generator import generate_dataset

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--site", default="greensboro")
    ap.add_argument("--models", nargs="+", default=list(MODELS), choices=MODELS)
    ap.add_argument("--modes", nargs="+", default=list(MODES), choices=MODES)
    ap.add_argument("--references", nargs="*", default=list(REFERENCES))
    ap.add_argument("--steps", type=int, default=N_STEPS)
    ap.add_argument("--replan", type=int, default=8)
    ap.add_argument("--members", type=int, default=100)
    ap.add_argument("--train-days", type=float, default=28.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=Path("reports/paper_experiment2"))
    args = ap.parse_args(argv)
    torch.set_num_threads(1)

    weather = load_weather(args.site)
    start = f"{heating_windows(weather)['peak_heating'].start:%m-%d}"
    t0 = start_time(start, weather)
    step = weather.index[1] - weather.index[0]
    step_hours = step / pd.Timedelta(hours=1)
    days = args.steps * step_hours / 24
    hp = HeatPump.default("gshp")
    train = generate_dataset(
        with_previous_year(weather),
        days=args.train_days,
        start=t0 - pd.Timedelta(days=args.train_days),
        heat_pump=hp,
        seed=args.seed,
    ).set_index("time")
    test = generate_dataset(
        weather, days=days, start=t0, heat_pump=hp, seed=args.seed + 100
    ).set_index("time")
    assert train.index[-1] < t0 <= test.index[0]
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    print(f"{args.site}: window {t0} + {args.steps} steps; train {len(train)} rows")

    table1, table2 = [], []
    for name in args.models:
        tic = time.perf_counter()
        model = DynamicModel(make_estimator(name, args.seed), default_spec())
        model.fit(train)
        fit_s = time.perf_counter() - tic
        row = {"model": name, "fit_s": fit_s} | forward_skill(model, test, args.seed)
        table1.append(row)
        print(
            f"[table 1] {name:10s} R2 1-step {row['r2_1step']:.3f} "
            f"free {row['r2_free']:.3f} cov90 {row['coverage90_1step']:.2f}/"
            f"{row['coverage90_free']:.2f} (fit {fit_s:.0f} s)",
            flush=True,
        )
        for mode in args.modes:
            batch = mode == "batch"
            cfg = ClosedLoopConfig(
                weather=args.site,
                start=start,
                days=days,
                controller="ccr-ies",
                horizon=args.steps if batch else 96,
                replan_every=args.steps if batch else args.replan,
                method_settings={"n_members": args.members, "max_iter": 10},
                forecast="perfect",
                seed=args.seed,
                keep_plans=True,  # surrogate_view reads every plan's paths
            )
            keep: dict[str, Any] = {}
            tic = time.perf_counter()
            res = run_closed_loop_experiment(
                cfg, model=model, out_dir=out / mode / name, keep=keep
            )
            pred = surrogate_view(keep["controller"], res["n_steps"])
            sur = score_surrogate(pred, keep["history"], Scenario(), step_hours)
            plan_s = [
                r["step_time_s"]
                for r in keep["controller"].records
                if r["mode"] not in _NOT_PLANNED
            ]
            r2 = (
                {
                    "model": name,
                    "mode": mode,
                    "wall_s": time.perf_counter() - tic,
                    "n_plans": len(plan_s),
                    "plan_time_median_s": float(np.median(plan_s)) if plan_s else None,
                }
                | {k: res[k] for k in _RESULT_KEYS}
                | sur
            )
            table2.append(r2)
            print(
                f"[table 2] {name:10s} {mode:10s} plant {res['discomfort_kh']:.2f} K·h"
                f" (mse {res['discomfort_mse']:.2f}), surrogate "
                f"{sur['surrogate_discomfort_kh']} K·h, "
                f"failed plans {res['n_plan_failures']}, "
                f"{res['energy_kwh']:.1f} kWh, total {res['total_cost']:.2f} "
                f"({r2['wall_s']:.0f} s)",
                flush=True,
            )
            _write(out, table1, table2)
    for ref in args.references:
        cfg = ClosedLoopConfig(
            weather=args.site, start=start, days=days, controller=ref
        )
        res = run_closed_loop_experiment(cfg, out_dir=out / "reference" / ref)
        table2.append(
            {"model": ref, "mode": "reference"} | {k: res[k] for k in _RESULT_KEYS}
        )
        print(f"[table 2] {ref:10s} plant {res['discomfort_kh']:.2f} K·h", flush=True)
    _write(out, table1, table2)
    if any(r.get("mode") in MODES for r in table2):
        _figure(table2, out / "table2.png")
    print((out / "table1.md").read_text())
    print((out / "table2.md").read_text())
    print("rerun: OMP_NUM_THREADS=1 python -m experiments.paper_experiment2")
    return 0


_NOT_PLANNED = ("fallback", "replay", "plan_failed")
_RESULT_KEYS = (
    "discomfort_kh",
    "discomfort_mse",
    "energy_kwh",
    "energy_cost",
    "total_cost",
    "coverage_90",
    "step_time_median_s",
    "n_steps",
    "n_plan_failures",
)


def _write(out: Path, table1: list[dict], table2: list[dict]) -> None:
    from bayes_ccr.jsonsafe import jsonable

    (out / "table1.json").write_text(json.dumps(jsonable(table1), indent=2))
    (out / "table2.json").write_text(json.dumps(jsonable(table2), indent=2))
    (out / "table1.md").write_text(
        _markdown(
            table1,
            [
                ("model", "model", ""),
                ("r2_1step", "R² 1-step", ".3f"),
                ("rmse_1step", "RMSE 1-step (K)", ".3f"),
                ("crps_1step", "CRPS 1-step", ".3f"),
                ("coverage90_1step", "cov90 1-step", ".2f"),
                ("r2_free", f"R² {N_STEPS}-step free run", ".3f"),
                ("rmse_free", "RMSE free run (K)", ".2f"),
                ("coverage90_free", "cov90 free run", ".2f"),
                ("fit_s", "fit (s)", ".0f"),
            ],
        )
    )
    (out / "table2.md").write_text(
        _markdown(
            table2,
            [
                ("model", "forward model", ""),
                ("mode", "mode", ""),
                ("discomfort_kh", "plant K·h", ".2f"),
                ("surrogate_discomfort_kh", "surrogate K·h", ".2f"),
                ("discomfort_mse", "plant Eqn 49 (K²)", ".2f"),
                ("surrogate_discomfort_mse", "surrogate Eqn 49 (K²)", ".2f"),
                ("energy_kwh", "kWh", ".1f"),
                ("total_cost", "total cost", ".2f"),
                ("coverage90_as_applied", "cov90 as applied", ".2f"),
                ("surrogate_rmse_vs_room", "surrogate RMSE (K)", ".2f"),
                ("n_plans", "plans", "d"),
                ("n_plan_failures", "failed plans", "d"),
                ("plan_time_median_s", "s/plan (median)", ".2f"),
            ],
        )
    )


if __name__ == "__main__":
    raise SystemExit(main())
