"""Forward-model comparison on the paper's EnergyPlus data (numerical experiment 1).

BayesianCCR with GP experts against every baseline of
:mod:`bayes_ccr.ccr.baselines`, under **blocked 6-fold cross-validation inside
the first year** (rows 0-364 of ``GSHP.csv`` / ``Box.csv``).  The second year
repeats the first year's weather, so training on year 1 and testing on year 2
leaks (see ``../shared/data/README.md``); it is never used here.

For each model and fold: RMSE, mean CRPS, coverage and mean width of the
central 90 % predictive interval; "overall" pools the six test folds (every
row of year 1 is predicted exactly once, by a model that did not see it).

Run::

    python -m experiments.forward_models [--data GSHP|Box|both] [--quick]

``--quick`` runs CCR, the single GP and the quadratic only.  Tables are
printed and written to ``reports/forward_models/<data>.json`` and ``.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DATA_DIR = ROOT.parent / "shared" / "data"
OUT_DIR = ROOT / "reports" / "forward_models"
TARGET = "THERMAL ZONE: BOX:Zone Mean Air Temperature [C](Daily)"
N_YEAR = 365
N_FOLDS = 6
LEVEL = 0.9


def _models(quick: bool) -> dict[str, Callable[[], Any]]:
    from bayes_ccr.ccr import BayesianCCR
    from bayes_ccr.ccr.baselines import BASELINES, make_baseline
    from bayes_ccr.ccr.experts import EXPERTS

    def ccr(**kw: Any) -> Callable[[], Any]:
        return lambda: BayesianCCR(expert="gp", random_state=0, **kw)

    # ccr_gp is the paper's configuration (XGBoost gate); the others are the
    # variants reported next to it (forest gate, blocked-CV variance
    # calibration, hard argmax gating, quadratic Bayesian experts).
    models: dict[str, Callable[[], Any]] = {
        "ccr_gp": ccr(gate="xgboost"),
        "ccr_gp_forest": ccr(gate="forest"),
        "ccr_gp_forest_cal": ccr(gate="forest", calibration="blocked_cv"),
        "ccr_gp_hard": ccr(gate="xgboost", gating="hard"),
        "ccr_poly2_forest": lambda: BayesianCCR(
            gate="forest", expert="poly", expert_params={"degree": 2}, random_state=0
        ),
    }
    if quick:
        for k in ("ccr_gp_forest_cal", "ccr_gp_hard"):
            models.pop(k)
    names = ("gp", "poly2") if quick else BASELINES
    for name in names:
        if name in ("gp", "bnn") and name not in EXPERTS:
            print(f"note: baseline {name!r} skipped (expert not available)")
            continue
        models[name] = lambda name=name: make_baseline(name, random_state=0)
    return models


def load_year_one(name: str) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """Inputs and target of the first year (rows 0-364) of ``<name>.csv``."""
    from bayes_ccr.data import load_csv

    path = DATA_DIR / f"{name}.csv"
    if not path.exists():
        raise SystemExit(
            f"{path} not found (the paper's datasets live in ../shared/data)"
        )
    ds = load_csv(path, target=TARGET)
    X = ds.X.to_numpy(dtype=np.float64)[:N_YEAR]
    y = (
        ds.y.to_numpy(dtype=np.float64)[:N_YEAR]
        if hasattr(ds.y, "to_numpy")
        else (np.asarray(ds.y, dtype=np.float64)[:N_YEAR])
    )
    return X, y, list(ds.features)


def _scores(y: np.ndarray, dist: Any) -> dict[str, float]:
    from bayes_ccr.metrics import coverage, mean_width, rmse

    lo, hi = dist.interval(LEVEL)
    return {
        "rmse": rmse(y, dist.mean),
        "crps": float(np.mean(dist.crps(y))),
        "coverage90": coverage(y, lo, hi),
        "width90": mean_width(lo, hi),
    }


def run(name: str, quick: bool) -> dict[str, Any]:
    """Blocked CV of every model on dataset ``name``; returns the result dict."""
    from bayes_ccr.data import blocked_splits

    X, y, features = load_year_one(name)
    folds = list(blocked_splits(N_YEAR, N_FOLDS))
    results: dict[str, Any] = {}
    for mname, factory in _models(quick).items():
        per_fold, means, lows, highs, crps_all = [], [], [], [], []
        t0 = time.perf_counter()
        extra: list[Any] = []
        failed = None
        for train, test in folds:
            try:
                model = factory().fit(X[train], y[train])
            except (RuntimeError, ValueError, np.linalg.LinAlgError) as exc:
                failed = f"{type(exc).__name__}: {exc}"
                break
            dist = model.predict_dist(X[test])
            per_fold.append(_scores(y[test], dist))
            lo, hi = dist.interval(LEVEL)
            means.append(dist.mean)
            lows.append(lo)
            highs.append(hi)
            crps_all.append(dist.crps(y[test]))
            if hasattr(model, "n_clusters_"):
                extra.append(int(model.n_clusters_))
        if failed is not None:
            print(f"  {name} {mname}: FAILED ({failed})")
            results[mname] = {"error": failed}
            continue
        order = np.concatenate([t for _, t in folds])
        yt = y[order]
        pooled = {
            "rmse": float(np.sqrt(np.mean((np.concatenate(means) - yt) ** 2))),
            "crps": float(np.mean(np.concatenate(crps_all))),
            "coverage90": float(
                np.mean((yt >= np.concatenate(lows)) & (yt <= np.concatenate(highs)))
            ),
            "width90": float(np.mean(np.concatenate(highs) - np.concatenate(lows))),
        }
        results[mname] = {
            "overall": pooled,
            "folds": per_fold,
            "seconds": time.perf_counter() - t0,
        }
        if extra:
            results[mname]["n_clusters"] = extra
        print(f"  {name} {mname}: {_fmt(pooled)}  ({results[mname]['seconds']:.1f} s)")
    return {
        "data": name,
        "rows": f"0-{N_YEAR - 1} (first year only)",
        "folds": N_FOLDS,
        "level": LEVEL,
        "features": features,
        "target": TARGET,
        "quick": quick,
        "command": _command(),
        "models": results,
    }


def _fmt(s: dict[str, float]) -> str:
    return (
        f"RMSE {s['rmse']:.3f}  CRPS {s['crps']:.3f}  "
        f"cov90 {s['coverage90']:.3f}  width90 {s['width90']:.2f}"
    )


def _command() -> str:
    return "python -m experiments.forward_models " + " ".join(sys.argv[1:])


def to_markdown(res: dict[str, Any]) -> str:
    """Overall table plus per-fold RMSE / CRPS / coverage tables."""
    models = res["models"]
    lines = [
        f"# Forward models on {res['data']}: blocked {res['folds']}-fold CV, "
        f"rows {res['rows']}",
        "",
        f"Rerun: `{res['command'].strip()}`",
        "",
        "| model | RMSE | CRPS | 90% coverage | 90% width | seconds |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    ok = {m: r for m, r in models.items() if "error" not in r}
    for m, r in models.items():
        if "error" in r:
            lines.append(f"| {m} | failed: {r['error'][:60]} | | | | |")
            continue
        o = r["overall"]
        lines.append(
            f"| {m} | {o['rmse']:.3f} | {o['crps']:.3f} | {o['coverage90']:.3f} | "
            f"{o['width90']:.2f} | {r['seconds']:.1f} |"
        )
    for key in ("rmse", "crps", "coverage90", "width90"):
        lines += ["", f"Per fold: {key}", ""]
        k = len(next(iter(ok.values()))["folds"])
        lines.append("| model | " + " | ".join(f"fold {i}" for i in range(k)) + " |")
        lines.append("| --- " * (k + 1) + "|")
        for m, r in ok.items():
            vals = " | ".join(f"{f[key]:.3f}" for f in r["folds"])
            lines.append(f"| {m} | {vals} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import torch

    torch.set_num_threads(1)
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--data", choices=("GSHP", "Box", "both"), default="both")
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--out", type=Path, default=OUT_DIR)
    args = parser.parse_args(argv)
    names = ("GSHP", "Box") if args.data == "both" else (args.data,)
    args.out.mkdir(parents=True, exist_ok=True)
    for name in names:
        print(f"{name}: blocked {N_FOLDS}-fold CV inside the first year")
        res = run(name, args.quick)
        md = to_markdown(res)
        (args.out / f"{name}.json").write_text(json.dumps(res, indent=1))
        (args.out / f"{name}.md").write_text(md)
        print(md)
        print(f"written: {args.out / name}.json / .md")
    print(f"rerun with: {_command()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
