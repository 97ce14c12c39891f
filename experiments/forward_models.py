"""Forward-model comparison on the paper's EnergyPlus data (numerical experiment 1).

``BayesianCCR()`` with its defaults (``ccr_default``: structure and calibration
chosen by blocked CV) and named variants against every baseline of
:mod:`bayes_ccr.ccr.baselines`, under **blocked 6-fold cross-validation inside
the first year** (rows 0-364 of ``GSHP.csv`` / ``Box.csv``, training rows
sharing a weather group with the test fold removed,
:func:`~bayes_ccr.data.weather_groups`).  The second year repeats the first
year's weather, so training on year 1 and testing on year 2 leaks (see
``../shared/data/README.md``); it is never used here.

For each model and fold: RMSE, mean CRPS, coverage, mean width and interval
score of the central 90 % predictive interval; "overall" pools the six test
folds (every row of year 1 is predicted exactly once, by a model that did not
see it).  ``vs_best`` divides each CRPS by the better of the single GP and the
Bayesian-ridge quadratic fitted in the same run (issue 15's targets).

Run::

    python -m experiments.forward_models [--data GSHP|Box|both] [--quick]

``--quick`` runs the default CCR, the single GP and the quadratic only.  Tables
are printed and written to ``reports/forward_models/<data>.json`` and ``.md``.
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
        return lambda: BayesianCCR(random_state=0, **kw)

    # ccr_default is what BayesianCCR() does; ccr_gp the paper's configuration
    # (XGBoost gate, GP experts; L still chosen by blocked CV); the others are
    # variants reported next to them (uncalibrated, conformal, hard gating,
    # trend_gp experts).
    models: dict[str, Callable[[], Any]] = {
        "ccr_default": ccr(),
        "ccr_uncalibrated": ccr(calibration=None),
        "ccr_conformal": ccr(calibration="conformal"),
        "ccr_gp": ccr(gate="xgboost", expert="gp"),
        "ccr_gp_hard": ccr(gate="xgboost", expert="gp", gating="hard"),
        # GP experts on a Bayesian quadratic's residuals (one on all rows).
        "ccr_trend_gp": ccr(expert="trend_gp", n_clusters=1),
    }
    if quick:
        for k in (
            "ccr_uncalibrated",
            "ccr_conformal",
            "ccr_gp",
            "ccr_gp_hard",
            "ccr_trend_gp",
        ):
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
    from bayes_ccr.metrics import coverage, interval_score, mean_width, rmse

    lo, hi = dist.interval(LEVEL)
    return {
        "rmse": rmse(y, dist.mean),
        "crps": float(np.mean(dist.crps(y))),
        "coverage90": coverage(y, lo, hi),
        "width90": mean_width(lo, hi),
        "interval_score90": interval_score(y, lo, hi, LEVEL),
    }


def _weather_columns(features: list[str]) -> list[int]:
    return [i for i, f in enumerate(features) if f.startswith("Environment:")]


def run(name: str, quick: bool) -> dict[str, Any]:
    """Blocked CV of every model on dataset ``name``; returns the result dict."""
    from bayes_ccr.data import blocked_splits, weather_groups
    from bayes_ccr.metrics import interval_score

    X, y, features = load_year_one(name)
    groups = weather_groups(X[:, _weather_columns(features)])
    folds = list(blocked_splits(N_YEAR, N_FOLDS, groups=groups))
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
            if hasattr(model, "structure_"):
                extra.append(str(model.structure_["chosen"]))
        if failed is not None:
            print(f"  {name} {mname}: FAILED ({failed})")
            results[mname] = {"error": failed}
            continue
        order = np.concatenate([t for _, t in folds])
        yt = y[order]
        lo_all, hi_all = np.concatenate(lows), np.concatenate(highs)
        pooled = {
            "rmse": float(np.sqrt(np.mean((np.concatenate(means) - yt) ** 2))),
            "crps": float(np.mean(np.concatenate(crps_all))),
            "coverage90": float(np.mean((yt >= lo_all) & (yt <= hi_all))),
            "width90": float(np.mean(hi_all - lo_all)),
            "interval_score90": interval_score(yt, lo_all, hi_all, LEVEL),
        }
        results[mname] = {
            "overall": pooled,
            "folds": per_fold,
            "seconds": time.perf_counter() - t0,
        }
        if extra:
            results[mname]["chosen"] = extra
        print(f"  {name} {mname}: {_fmt(pooled)}  ({results[mname]['seconds']:.1f} s)")
    base = [results[b]["overall"]["crps"] for b in ("gp", "poly2") if b in results]
    base = [b for b in base if np.isfinite(b)]
    if base:
        for r in results.values():
            if "overall" in r:
                r["overall"]["vs_best"] = r["overall"]["crps"] / min(base)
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
        f"cov90 {s['coverage90']:.3f}  width90 {s['width90']:.2f}  "
        f"IS90 {s['interval_score90']:.2f}"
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
        "| model | RMSE | CRPS | CRPS ÷ best of gp, poly2 | 90% coverage | 90% width "
        "| 90% interval score | seconds |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    ok = {m: r for m, r in models.items() if "error" not in r}
    for m, r in models.items():
        if "error" in r:
            lines.append(f"| {m} | failed: {r['error'][:60]} | | | | | | |")
            continue
        o = r["overall"]
        ratio = f"{o['vs_best']:.2f}" if "vs_best" in o else ""
        lines.append(
            f"| {m} | {o['rmse']:.3f} | {o['crps']:.3f} | {ratio} | "
            f"{o['coverage90']:.3f} | {o['width90']:.2f} | "
            f"{o['interval_score90']:.2f} | {r['seconds']:.1f} |"
        )
    chosen = {m: r["chosen"] for m, r in ok.items() if "chosen" in r}
    if chosen:
        lines += [
            "",
            "Structure chosen per fold (blocked CV inside the training rows)",
            "",
        ]
        lines += [f"- {m}: {', '.join(c)}" for m, c in chosen.items()]
    for key in ("rmse", "crps", "coverage90", "width90", "interval_score90"):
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
