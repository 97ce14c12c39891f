"""The paper's numerical experiment 1 on its EnergyPlus data (issue 7 (a)).

Run: ``OMP_NUM_THREADS=1 python -m experiments.paper_experiment1``
(options: ``--blocks 14 300 --days 35 --methods nelder_mead lm_ies --modes batch
sequential --setpoints paper reachable``)

The paper (§3.1, its MATLAB ``DD_MPC.m`` / ``DD_MPC_SEQUENTIAL_2.m``) chains two
learned machines over a 35-day horizon of daily data:

1. **Box machine** (weather -> zone temperature of the non-excited box): the
   forecast weather states of the horizon are corrected so that the Box machine
   reproduces the measured Box temperature (an inverse problem per horizon in
   *batch*, per day in *sequential* mode).
2. **GSHP machine** (weather + 4 heat-pump signals -> zone temperature): given the
   corrected states, the 4 signals of every day are chosen so that the machine's
   temperature follows a set-point; the paper's set-point is a staircase sine,
   21 + 4 sin, between 17 and 25 °C.

Both machines are BayesianCCR (forest gate, GP experts: the best CRPS in
``experiments.forward_models``), fitted on year-1 days outside the 35-day block
with a 7-day gap each side (year 2 repeats year 1's weather and is never used;
see ../shared/data/README.md). The forecast the Box step corrects is the mean of
the 7 days before the block repeated (a crude forecast, so the correction has
something to do), with a prior spread equal to that forecast's error on the
training days. Inverse methods: Nelder–Mead (the paper's deterministic optimiser
here in place of L-BFGS, for the gradient-free comparison) and LM-IES (the
paper's I-ES), each in batch (35 days at once) and sequential (one day at a
time, warm-started from the day before) mode.

Reported as the paper does: R² (Eqn 48) and discomfort (Eqn 49, the mean squared
deviation from the set-point) of the GSHP machine's temperature under the chosen
controls; and the error of the corrected states against the true weather (RMSE
in units of each variable's training spread, averaged: "states nRMSE"), with the
Box machine's R² on the measured Box temperature. These are **surrogate-only
numbers**: there is no EnergyPlus here to apply the controls to, so nothing says
the real zone would follow (the closed-loop experiments judge on a plant). Two
more columns keep that honest: the fraction of set-point days inside the
machine's own 90 % predictive interval, and the fraction of chosen signals at a
bound of the training range (the bounds keep every control inside it; a signal
pinned there is the optimiser asking for more than the data show). The paper's
set-point rises to 25 °C where year 1's zone never exceeded 21.1 °C, so a
*reachable* staircase (16-20 °C, the same shape) is run beside it.

Writes ``reports/paper_experiment1/`` (results.json, table.md, one PNG per block).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DATA_DIR = ROOT.parent / "shared" / "data"
TARGET = "THERMAL ZONE: BOX:Zone Mean Air Temperature [C](Daily)"
CONTROLS = (
    "GSHPCLG:Heat Pump Electric Power [W](Daily)",
    "GSHPCLG:Heat Pump Source Side Inlet Temperature [C](Daily)",
    "GSHPHEATING:Heat Pump Electric Power [W](Daily)",
    "GSHPHEATING:Heat Pump Source Side Inlet Temperature [C](Daily)",
)
ALIASES = {  # GSHP.csv name -> Box.csv name of the same series
    "Environment:Site Outdoor Air Wetbulb Temperature [C](Daily)": (
        "THERMAL ZONE: BOX:Zone Outdoor Air Wetbulb Temperature [C](Daily)"
    ),
}
N_YEAR = 365
GAP = 7
LEVEL = 0.9
METHODS = ("nelder_mead", "lm_ies")
MODES = ("batch", "sequential")


def staircase(n: int, kind: str) -> np.ndarray:
    """The paper's set-point: a staircase of sin over [0, 4π] in ``n`` days.

    ``"paper"`` is ``21 + 4 sin`` (17-25 °C, as in DD_MPC.m); ``"reachable"`` is
    ``18 + 2 sin`` (16-20 °C, inside year 1's zone temperatures).
    """
    s = np.sin(np.linspace(0.0, 4.0 * np.pi, n))
    if kind == "paper":
        return 21.0 + 4.0 * s
    if kind == "reachable":
        return 18.0 + 2.0 * s
    raise ValueError(f"set-point must be 'paper' or 'reachable', got {kind!r}")


def load(name: str) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """Year 1 of ``<name>.csv``: inputs (by name, never by position), target."""
    from bayes_ccr.data import load_csv

    path = DATA_DIR / f"{name}.csv"
    if not path.exists():
        raise SystemExit(f"{path} not found (the paper's data lives in ../shared/data)")
    ds = load_csv(path, target=TARGET)
    X = ds.X.to_numpy(dtype=float)[:N_YEAR]
    y = np.asarray(ds.y, dtype=float)[:N_YEAR]
    return X, y, list(ds.features)


def machine(X: np.ndarray, y: np.ndarray, seed: int) -> Any:
    from bayes_ccr.ccr import BayesianCCR

    return BayesianCCR(gate="forest", expert="gp", random_state=seed).fit(X, y)


def solve(problem: Any, method: str, seed: int, init: Any = None) -> np.ndarray:
    """The solution the method hands on: LM-IES's ensemble mean, NM's optimum."""
    from inference import lm_ies, nelder_mead

    if method == "lm_ies":
        post = lm_ies(problem, n_members=100, max_iter=20, seed=seed)
        return np.asarray(post.mean(), dtype=float)
    if method == "nelder_mead":
        # Enough for the 4- and 9-parameter daily problems to converge; in the
        # 140- and 315-parameter batch problems it stops at the cap (reported).
        n = problem.n_params
        post = nelder_mead(
            problem, seed=seed, max_evals=min(200 * n + 200, 20000), init=init
        )
        return np.asarray(post.map, dtype=float)
    raise ValueError(f"unknown method {method!r}")


def correct_states(
    box: Any,
    prior: np.ndarray,
    prior_std: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    t_box: np.ndarray,
    noise: float,
    method: str,
    mode: str,
    seed: int,
) -> np.ndarray:
    """Weather states (days, 9) that make the Box machine give ``t_box``."""
    from inference import InverseProblem

    days, d = prior.shape

    def problem(rows: slice) -> Any:
        k = rows.stop - rows.start

        def forward(P: np.ndarray) -> np.ndarray:
            Z = np.asarray(P).reshape(-1, d)
            return box.predict(Z).reshape(len(P), k)

        return InverseProblem(
            forward=forward,
            observations=t_box[rows],
            noise_std=noise,
            prior_mean=prior[rows].ravel(),
            prior_std=prior_std[rows].ravel(),
            lower=np.tile(lo, k),
            upper=np.tile(hi, k),
        )

    if mode == "batch":
        return solve(problem(slice(0, days)), method, seed).reshape(days, d)
    out = np.empty_like(prior)
    for t in range(days):
        out[t] = solve(problem(slice(t, t + 1)), method, seed + t)
    return out


def choose_controls(
    gshp: Any,
    states: np.ndarray,
    setpoint: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    noise: float,
    method: str,
    mode: str,
    seed: int,
) -> np.ndarray:
    """Heat-pump signals (days, 4) that make the GSHP machine follow ``setpoint``."""
    from inference import InverseProblem

    days = len(setpoint)
    c = len(lo)

    def problem(rows: slice) -> Any:
        k = rows.stop - rows.start
        S = states[rows]

        def forward(P: np.ndarray) -> np.ndarray:
            n = len(P)
            U = np.asarray(P).reshape(n, k, c)
            Z = np.concatenate([np.broadcast_to(S, (n, k, S.shape[1])), U], axis=2)
            return gshp.predict(Z.reshape(n * k, -1)).reshape(n, k)

        # Uniform prior on the training range of the signals.
        return InverseProblem(
            forward=forward,
            observations=setpoint[rows],
            noise_std=noise,
            lower=np.tile(lo, k),
            upper=np.tile(hi, k),
        )

    if mode == "batch":
        return solve(problem(slice(0, days)), method, seed).reshape(days, c)
    out = np.empty((days, c))
    prev = None
    for t in range(days):
        out[t] = solve(problem(slice(t, t + 1)), method, seed + t, init=prev)
        # Warm start: yesterday's signals, nudged off the bounds (NM starts inside).
        prev = lo + np.clip((out[t] - lo) / (hi - lo), 1e-3, 1 - 1e-3) * (hi - lo)
    return out


def run_block(start: int, n_days: int, args: argparse.Namespace) -> dict[str, Any]:
    from bayes_ccr.metrics import coverage, discomfort, r2

    Xb, yb, fb = load("Box")
    Xg, yg, fg = load("GSHP")
    ctrl_idx = [fg.index(c) for c in CONTROLS]
    weather_idx = [i for i in range(len(fg)) if i not in ctrl_idx]
    # The GSHP weather columns, in Box.csv's own order (matched by name; one
    # column has another key in Box.csv, and the assert below checks the values).
    box_order = [fb.index(ALIASES.get(fg[i], fg[i])) for i in weather_idx]
    test = np.arange(start, start + n_days)
    train = np.array(
        [i for i in range(N_YEAR) if i < start - GAP or i >= start + n_days + GAP]
    )
    box = machine(Xb[train], yb[train], args.seed)
    gshp = machine(Xg[train], yg[train], args.seed)
    W_box = Xb[:, box_order]  # Box weather in GSHP's column order
    assert np.allclose(W_box, Xg[:, weather_idx])
    truth = W_box[test]
    # Crude forecast: the week before the block, held; its error sets the prior.
    forecast = np.tile(W_box[start - 7 : start].mean(axis=0), (n_days, 1))
    errs = [
        W_box[i : i + n_days] - W_box[i - 7 : i].mean(axis=0)
        for i in train
        if i >= 7 and all(j in set(train) for j in range(i - 7, i + n_days))
    ]
    prior_std = np.maximum(np.std(np.concatenate(errs), axis=0), 1e-3)
    prior_std = np.tile(prior_std, (n_days, 1))
    w_lo, w_hi = W_box[train].min(axis=0), W_box[train].max(axis=0)
    u_lo, u_hi = Xg[train][:, ctrl_idx].min(axis=0), Xg[train][:, ctrl_idx].max(axis=0)
    box_inv = np.argsort(box_order)  # GSHP-order states -> Box column order

    def box_predict(states: np.ndarray) -> np.ndarray:
        return box.predict(states[:, box_inv])

    class _Box:
        def predict(self, Z: np.ndarray) -> np.ndarray:
            return box_predict(Z)

    w_std = np.maximum(W_box[train].std(axis=0), 1e-9)

    def states_error(S: np.ndarray) -> float:
        # RMSE per weather variable in units of its training spread, averaged
        # (an R² per variable blows up on variables nearly constant in a block).
        return float(np.mean(np.sqrt(np.mean((S - truth) ** 2, axis=0)) / w_std))

    t_box = yb[test]
    res: dict[str, Any] = {
        "block_start_day": int(start),
        "n_days": n_days,
        "n_train": len(train),
        "forecast_states_nrmse": states_error(forecast),
        "box_r2_true_states": r2(t_box, box_predict(truth)),
        "runs": [],
    }
    gshp_rows = np.empty((n_days, len(fg)))
    for method in args.methods:
        for mode in args.modes:
            tic = time.perf_counter()
            S = correct_states(
                _Box(),
                forecast,
                prior_std,
                w_lo,
                w_hi,
                t_box,
                0.5,
                method,
                mode,
                args.seed,
            )
            t_states = time.perf_counter() - tic
            for kind in args.setpoints:
                sp = staircase(n_days, kind)
                tic = time.perf_counter()
                U = choose_controls(
                    gshp, S, sp, u_lo, u_hi, 0.5, method, mode, args.seed
                )
                gshp_rows[:, weather_idx] = S
                gshp_rows[:, ctrl_idx] = U
                dist = gshp.predict_dist(gshp_rows)
                lo90, hi90 = dist.interval(LEVEL)
                # Within 1 % of the range's edge: the optimiser pushed a signal
                # as far as the training data reach (the bounds forbid beyond).
                edge = 0.01 * (u_hi - u_lo)
                at_bounds = (u_lo + edge >= U) | (u_hi - edge <= U)
                run = {
                    "method": method,
                    "mode": mode,
                    "setpoint": kind,
                    "r2": r2(sp, dist.mean),
                    "discomfort_eqn49": discomfort(dist.mean, sp),
                    "setpoint_in_90": coverage(sp, lo90, hi90),
                    "controls_at_bounds": float(at_bounds.mean()),
                    "states_nrmse": states_error(S),
                    "box_r2_corrected": r2(t_box, box_predict(S)),
                    "seconds_states": t_states,
                    "seconds_controls": time.perf_counter() - tic,
                    "temperature": dist.mean.tolist(),
                    "setpoint_path": sp.tolist(),
                    "controls": U.tolist(),
                }
                res["runs"].append(run)
                print(
                    f"day {start:3d} {method:11s} {mode:10s} {kind:9s} "
                    f"R2 {run['r2']:7.3f} Eqn49 {run['discomfort_eqn49']:6.2f} "
                    f"in90 {run['setpoint_in_90']:.2f} states nRMSE "
                    f"{res['forecast_states_nrmse']:.2f}->{run['states_nrmse']:.2f} "
                    f"({run['seconds_states']:.0f}+{run['seconds_controls']:.0f} s)",
                    flush=True,
                )
    return res


def _figure(block: dict[str, Any], path: Path) -> None:
    import matplotlib.pyplot as plt

    kinds = sorted({r["setpoint"] for r in block["runs"]})
    fig, axes = plt.subplots(1, len(kinds), figsize=(6 * len(kinds), 3.6))
    axes = np.atleast_1d(axes)
    for ax, kind in zip(axes, kinds, strict=True):
        runs = [r for r in block["runs"] if r["setpoint"] == kind]
        ax.step(
            range(block["n_days"]),
            runs[0]["setpoint_path"],
            "k",
            where="mid",
            label="set-point",
        )
        for r in runs:
            ax.plot(r["temperature"], label=f"{r['method']} {r['mode']}", lw=1)
        ax.set_title(f"day {block['block_start_day']}: {kind} set-point")
        ax.set_xlabel("day of the block")
        ax.set_ylabel("GSHP machine's zone temperature (°C)")
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def to_markdown(results: list[dict[str, Any]]) -> str:
    lines = [
        "Surrogate-only numbers (no plant: see the module docstring).",
        "",
        "| block (day) | method | mode | set-point | R² | Eqn 49 (K²) | "
        "set-point in 90 % | controls at a bound | states nRMSE "
        "(forecast → corrected) | Box R² (true → corrected states) | s |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    lines += [
        f"| {b['block_start_day']} | {r['method']} | {r['mode']} | "
        f"{r['setpoint']} | {r['r2']:.3f} | {r['discomfort_eqn49']:.2f} | "
        f"{r['setpoint_in_90']:.2f} | {r['controls_at_bounds']:.2f} | "
        f"{b['forecast_states_nrmse']:.2f} → {r['states_nrmse']:.2f} | "
        f"{b['box_r2_true_states']:.2f} → {r['box_r2_corrected']:.2f} | "
        f"{r['seconds_states'] + r['seconds_controls']:.0f} |"
        for b in results
        for r in b["runs"]
    ]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    import torch

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--blocks", nargs="+", type=int, default=[14, 300])
    ap.add_argument("--days", type=int, default=35)
    ap.add_argument("--methods", nargs="+", default=list(METHODS), choices=METHODS)
    ap.add_argument("--modes", nargs="+", default=list(MODES), choices=MODES)
    ap.add_argument(
        "--setpoints",
        nargs="+",
        default=["paper", "reachable"],
        choices=["paper", "reachable"],
    )
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=ROOT / "reports" / "paper_experiment1")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    for s in args.blocks:
        if not (s >= GAP + 7 and s + args.days + GAP <= N_YEAR):
            raise SystemExit(
                f"block start {s} leaves no room for the week before it and the "
                f"{GAP}-day gaps inside year 1 (0..{N_YEAR - 1})"
            )
    args.out.mkdir(parents=True, exist_ok=True)
    results = []
    for s in args.blocks:
        block = run_block(s, args.days, args)
        results.append(block)
        _figure(block, args.out / f"block_{s}.png")
        (args.out / "results.json").write_text(json.dumps(results, indent=1))
    md = to_markdown(results)
    (args.out / "table.md").write_text(md)
    print(md)
    print("rerun: OMP_NUM_THREADS=1 python -m experiments.paper_experiment1")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
