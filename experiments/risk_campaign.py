"""Scenario campaign: decisions that use the uncertainty, judged in the room (issue 16).

Run: ``OMP_NUM_THREADS=1 python -m experiments.risk_campaign`` (``--quick`` for
a one-house-window smoke run; ``--scheduler local --workers 2`` spreads the
house-windows over a dask cluster, default ``none``: one after the other here;
``--houses N --slices K`` size it; ``--out DIR``).

House-windows. Both TMY sites (Greensboro, Sandpoint), each site's BOPTEST-style
peak- and typical-heating windows (:func:`bayes_ccr.plant.heating_windows`),
``--slices`` 2-day slices of each 14-day window (spread evenly over it), and
``--houses`` houses drawn from the fleet's documented ranges
(:data:`bayes_ccr.fleet.HOUSE_RANGES`): 2 × 2 × slices × houses house-windows.
House i is controlled by a model fitted on house i+1's emulator data (the
houses in a ring: a *mismatched* model: another envelope, mass, window area,
heat pump), 28 days before the slice. Prices: BOPTEST's highly dynamic profile
(the Belpex spot price plus fees) unless ``--prices`` says otherwise.

Controllers, on the same plant, noise and prices per house-window:

``thermostat``, ``pi``
    The baselines of :mod:`bayes_ccr.plant.controllers`.
``oracle``
    The plant's own equations, state and weather (:mod:`bayes_ccr.control.oracle`).
``ccr-paper``
    The paper's deterministic recipe: hard CCR, Nelder-Mead, the forecast mean.
``ccr-mean``
    Today's CCR-MPC: LM-IES on the mean rollout, setpoint tracking, median rule.
``ccr-risk-<ε>``
    The risk-aware CCR-MPC: S = 12 scenario rollouts, a chance constraint
    P(outside the band) <= ε at each of the first 2 h, energy weight 30,
    planned by Laplace (L-BFGS mode on the numpy adjoint to a Newton
    decrement of 1e-2, i.e. within 0.1 posterior sd of the mode,
    IMH-corrected draws) and the MAP applied; ε in 0.01, 0.05, 0.2 (0.05 is
    the one the targets name). Its constraint is corrected online from its
    own past errors at each lead (:class:`bayes_ccr.control.decisions.
    LeadErrorCalibration`: bias and excess spread over the last 24 plans,
    from the third plan on). LM-IES with the ``risk`` rule is the cheaper
    option (``--risk-method lm_ies``); on the default house its ensemble
    stayed warmer than the constraint asks (no step outside the band at
    ε = 0.05, 3-5 % more energy than the MAP), the RML perturbation of the
    energy residual keeping members off the cheap side.

Every CCR controller plans ``--horizon`` steps ahead (default 48 = 12 h),
blocks of 4 steps, and replans every ``--replan-every`` steps (default 8 =
2 h, the risk term's span), so that a 40-house-window campaign costs about
150 CPU-s per house-window (measured; 4 steps cost ~425). A house-window's
controllers share one fit of the weather forecaster (:func:`shared_forecasts`;
the same fit each would make).

Scoring. Each run keeps per step the room temperature, the band and, for a
chance constraint, the plan's promise for that step (P(too cold), P(too
warm) at its lead under the controls it applied). The summary gives the
realised frequency of steps outside the band (both sides) and of too-cold
steps (the issue's P(T < lower) <= ε) against ε, and the promise against
the room: the mean promised P(too cold) against the realised frequency over
all steps a plan covered, and over the steps where the constraint binds
(ε/2 <= promise <= 2ε). Where it does not bind (heating is cheap, or the
sun warms the room) the promise, and the room's frequency, lie below ε.

Writes ``OUT/tasks/<i>.json`` (each house-window as it finishes; a rerun with
the same options skips those), ``OUT/campaign.json`` (every run's KPIs),
``OUT/summary.json`` and ``OUT/summary.md`` (per controller: median, 90th
percentile and mean of discomfort_kh, energy_kwh, energy_cost and total_cost
over the house-windows; the pooled realised violation frequency against ε
with its tolerance; the issue's targets, met or not, with their numbers),
``OUT/kpi_distributions.png`` and ``OUT/calibration.png``. The exit status is
the number of failed house-windows (at most 125).
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import os
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

KPIS = ("discomfort_kh", "energy_kwh", "energy_cost", "total_cost")
EPSILONS = (0.01, 0.05, 0.2)
PRIMARY_EPSILON = 0.05
SITES = ("greensboro", "sandpoint")
WINDOWS = ("peak_heating", "typical_heating")
BASELINES = ("thermostat", "pi", "oracle", "ccr-paper", "ccr-mean")


@dataclass(frozen=True)
class CampaignSettings:
    """What every house-window of a campaign shares (see the module docstring)."""

    days: float = 2.0
    horizon: int = 48
    blocking: int = 4
    replan_every: int = 8
    members: int = 32
    max_iter: int = 10
    n_scenarios: int = 12
    lead_steps: int = 8
    risk_energy_weight: float = 30.0
    risk_controller: str = "ccr-laplace"
    risk_draws: int = 32
    risk_decision: str = "map"
    risk_mode_tol: float = 1e-2
    nm_evals: int = 400
    train_days: float = 28.0
    expert: str = "gp"
    n_clusters: int = 2
    forecast: str = "xgboost"
    prices: str = "highly_dynamic"
    epsilons: tuple[float, ...] = EPSILONS

    def labels(self) -> list[str]:
        """Controller labels in table order."""
        return [*BASELINES, *(risk_label(e) for e in self.epsilons)]


#: ``--quick``: one short house-window with small settings (tests, smoke runs).
QUICK = CampaignSettings(
    days=0.25,
    horizon=16,
    replan_every=2,
    members=12,
    max_iter=3,
    n_scenarios=6,
    nm_evals=100,
    risk_draws=12,  # Laplace needs >= 10 proposals (8 failed every plan)
    train_days=7.0,
    expert="poly",
    forecast="persistence",
)


#: Laplace's largest relative jitter for a Hessian that is not positive
#: definite at the mode, up to the mean diagonal itself (its default 1e-6
#: raised a house-window's plan, where
#: the smallest eigenvalue was -0.34 at a mean diagonal of 299). The Hessian
#: only shapes the IMH proposal (whose median starts the next plan); the
#: plan's MAP does not depend on it, and
#: plans whose Hessian was positive definite within 1e-6 are unchanged (the
#: jitter ladder stops at the first that works).
RISK_MAX_JITTER = 1.0


def risk_label(epsilon: float) -> str:
    """``ccr-risk-0.05``."""
    return f"ccr-risk-{epsilon:g}"


@dataclass(frozen=True)
class CampaignTask:
    """One house-window: the plant's house, the house its model was fitted on."""

    index: int
    site: str
    window: str
    start: str
    house: Any
    model_house: Any
    seed: int
    settings: CampaignSettings = field(default_factory=CampaignSettings)

    def identity(self) -> dict[str, Any]:
        """Plain JSON of the task (what resume compares)."""
        from bayes_ccr.jsonsafe import jsonable

        return jsonable(
            {
                "index": self.index,
                "site": self.site,
                "window": self.window,
                "start": self.start,
                "house": self.house.to_dict(),
                "model_house": self.model_house.to_dict(),
                "seed": self.seed,
                "settings": asdict(self.settings),
            }
        )


def make_tasks(
    *,
    n_houses: int,
    n_slices: int,
    seed: int,
    settings: CampaignSettings,
    sites: tuple[str, ...] = SITES,
    windows: tuple[str, ...] = WINDOWS,
) -> list[CampaignTask]:
    """Every house × site × window × slice, each with its mismatched model house."""
    import pandas as pd

    from bayes_ccr.data.weather import load_weather
    from bayes_ccr.fleet import draw_houses, spawn_seeds
    from bayes_ccr.plant import heating_windows

    if n_houses < 2:
        raise ValueError("a mismatched model needs at least 2 houses")
    houses = draw_houses(n_houses, seed)
    starts = []
    for site in sites:
        wins = heating_windows(load_weather(site))
        for w in windows:
            win = wins[w]
            span = (win.end - win.start).days - settings.days
            offsets = np.linspace(0, max(span, 0), n_slices)
            for off in offsets:
                day = win.start + pd.Timedelta(days=round(float(off)))
                starts.append((site, w, f"{day:%m-%d}"))
    n = len(starts) * n_houses
    seeds = spawn_seeds(seed, n)
    tasks = []
    for i, (site, w, start) in enumerate(starts):
        for j, h in enumerate(houses):
            k = i * n_houses + j
            tasks.append(
                CampaignTask(
                    index=k,
                    site=site,
                    window=w,
                    start=start,
                    house=h,
                    model_house=houses[(j + 1) % n_houses],
                    seed=seeds[k],
                    settings=settings,
                )
            )
    return tasks


def _configs(task: CampaignTask) -> dict[str, Any]:
    """Controller label -> ClosedLoopConfig of one house-window."""
    from bayes_ccr.control import ClosedLoopConfig, ControlWeights

    s = task.settings
    h = task.house
    common = {
        "weather": task.site,
        "start": task.start,
        "days": s.days,
        "heat_pump": h.heat_pump,
        "building": dict(h.building) or None,
        "heat_pump_size": h.heat_pump_size,
        "train_days": s.train_days,
        "horizon": s.horizon,
        "blocking": s.blocking,
        "forecast": s.forecast,
        "replan_every": s.replan_every,
        "seed": task.seed,
        "prices": s.prices,
        "expert": s.expert,
        "n_clusters": s.n_clusters,
    }
    ies = {"n_members": s.members, "max_iter": s.max_iter}
    out: dict[str, Any] = {
        "thermostat": ClosedLoopConfig(controller="thermostat", **common),
        "pi": ClosedLoopConfig(controller="pi", **common),
        "oracle": ClosedLoopConfig(controller="oracle", **common),
        "ccr-paper": ClosedLoopConfig(
            controller="ccr-paper", method_settings={"max_evals": s.nm_evals}, **common
        ),
        "ccr-mean": ClosedLoopConfig(
            controller="ccr-ies", method_settings=dict(ies), **common
        ),
    }
    risk_settings = (
        dict(ies)
        if s.risk_controller == "ccr-ies"
        else {
            "n_draws": s.risk_draws,
            "n_chains": 4,
            "tol": s.risk_mode_tol,
            "max_jitter": RISK_MAX_JITTER,
        }
    )
    for eps in s.epsilons:
        out[risk_label(eps)] = ClosedLoopConfig(
            controller=s.risk_controller,
            method_settings=dict(risk_settings),
            weights=ControlWeights(energy=s.risk_energy_weight),
            epsilon=eps,
            n_scenarios=s.n_scenarios,
            decision=s.risk_decision,
            **common,
        )
    return out


@contextmanager
def shared_forecasts() -> Iterator[dict[str, int]]:
    """Fit each weather forecaster once for all the controllers of a house-window.

    Every CCR controller of a house-window fits the same forecaster (same
    kind, start, columns, training span and seed, so the same fit: the fit is
    deterministic and the source draws its sample paths from the generator
    each call passes) and only the number of sample paths differs. Inside
    this context :func:`bayes_ccr.control.closed_loop.run_closed_loop_experiment`
    gets the first fit again, with the sample count it asks for; the yielded
    dict counts ``fits`` and ``reuses``.
    """
    import copy

    import pandas as pd

    from bayes_ccr.control import closed_loop

    fit = closed_loop.make_forecast_source
    cache: dict[Any, Any] = {}
    count = {"fits": 0, "reuses": 0}

    def make(kind: str, weather: Any, start: Any, columns: Any, **kw: Any) -> Any:
        n = kw.pop("n_samples", 30)
        digest = int(pd.util.hash_pandas_object(weather).sum())
        key = (kind, digest, start, tuple(columns), tuple(sorted(kw.items())))
        if key not in cache:
            cache[key] = fit(kind, weather, start, columns, n_samples=n, **kw)
            count["fits"] += 1
        else:
            count["reuses"] += 1
        src = copy.copy(cache[key])
        if kind != "perfect":  # the perfect forecast is one path whatever is asked
            src.n_samples = n
        return src

    closed_loop.make_forecast_source = make
    try:
        yield count
    finally:
        closed_loop.make_forecast_source = fit


def step_record(keep: dict[str, Any], replan_every: int) -> dict[str, list[float]]:
    """Per-step room temperature, band and (chance constraints) the promise.

    ``p_cold`` / ``p_warm``: what the plan in force promised for that step,
    P(below the band) and P(above it) at the step's lead under the controls it
    applied (:attr:`~bayes_ccr.control.decisions.LeadErrorCalibration.promised`);
    NaN where no chance-constrained plan was in force (the first steps).
    """
    hist = keep["history"]
    out = {
        "room": hist["room_temperature"].to_list(),
        "lower": hist["comfort_lower"].to_list(),
        "upper": hist["comfort_upper"].to_list(),
    }
    cal = getattr(keep.get("controller"), "calibration", None)
    if cal is not None:
        n = len(hist)
        p_cold, p_warm = np.full(n, np.nan), np.full(n, np.nan)
        corrected = np.zeros(n)
        for k, p_lo, p_hi, active in cal.promised:
            # Plan k's lead t is the room at row k + t; it is in force for
            # replan_every steps (the next plan takes over after).
            for t in range(1, min(replan_every, len(p_lo)) + 1):
                if k + t < n:
                    p_cold[k + t], p_warm[k + t] = p_lo[t - 1], p_hi[t - 1]
                    corrected[k + t] = float(active[t - 1])
        out["p_cold"] = p_cold.tolist()
        out["p_warm"] = p_warm.tolist()
        out["corrected"] = corrected.tolist()
    return out


def run_task(task: CampaignTask) -> dict[str, Any]:
    """Fit the mismatched model, run every controller, return plain results."""
    import warnings

    from bayes_ccr.control.closed_loop import (
        fit_default_model,
        run_closed_loop_experiment,
        start_time,
    )
    from bayes_ccr.control.decisions import violation_frequency
    from bayes_ccr.data.weather import load_weather

    s = task.settings
    wx = load_weather(task.site)
    t0 = start_time(task.start, wx)
    configs = _configs(task)
    mh = task.model_house
    model_cfg = replace(
        configs["ccr-mean"],
        building=dict(mh.building) or None,
        heat_pump=mh.heat_pump,
        heat_pump_size=mh.heat_pump_size,
    )
    tic = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model, _ = fit_default_model(
            wx,
            t0,
            s.train_days,
            heat_pump=model_cfg.make_heat_pump(),
            building=model_cfg.make_building(),
            expert=s.expert,
            n_clusters=s.n_clusters,
            seed=task.seed,
        )
    runs: dict[str, Any] = {}
    timing = {"fit_s": time.perf_counter() - tic}
    with shared_forecasts() as forecasts:
        for label, cfg in configs.items():
            tic, cpu = time.perf_counter(), time.process_time()
            keep: dict[str, Any] = {}
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                res = run_closed_loop_experiment(
                    cfg,
                    model=model if cfg.controller.startswith("ccr") else None,
                    keep=keep,
                )
            runs[label] = {k: res[k] for k in (*KPIS, "n_plan_failures", "n_steps")} | {
                "violation": res["violation"],
                "epsilon": cfg.epsilon,
                "step_time_median_s": res["step_time_median_s"],
                "wall_s": time.perf_counter() - tic,
                "cpu_s": time.process_time() - cpu,
                "steps": step_record(keep, cfg.replan_every),
            }
            hist = keep["history"]
            runs[label]["violation_cold"] = violation_frequency(
                hist["room_temperature"].to_numpy(),
                hist["comfort_lower"].to_numpy(),
                np.full(len(hist), np.inf),
                cfg.epsilon,
            )
            timing[label] = runs[label]["wall_s"]
    timing["forecaster_fits"] = forecasts["fits"]
    return {"task": task.identity(), "runs": runs, "timing_s": timing}


# ------------------------------------------------------------------ summary
def _dist(x: list[float]) -> dict[str, float | None]:
    a = np.asarray([v for v in x if v is not None], dtype=float)
    a = a[np.isfinite(a)]
    if a.size == 0:
        return {"median": None, "q90": None, "mean": None, "n": 0}
    return {
        "median": float(np.median(a)),
        "q90": float(np.quantile(a, 0.9)),
        "mean": float(a.mean()),
        "n": int(a.size),
    }


def pooled_violation(
    runs: list[dict[str, Any]], epsilon: float | None
) -> dict[str, float | None]:
    """Pooled frequency of steps outside the band and its tolerance at ε.

    The runs are independent house-windows, so their effective numbers of
    independent steps add up.
    """
    from bayes_ccr.control.decisions import promise_check

    n = sum(r["violation"]["n_steps"] for r in runs)
    k = sum(r["violation"]["n_violations"] for r in runs)
    n_eff = sum(r["violation"]["n_eff"] for r in runs)
    freq = k / n if n else math.nan
    out: dict[str, float | None] = {
        "frequency": freq,
        "n_steps": float(n),
        "n_eff": float(n_eff),
        "epsilon": epsilon,
    }
    if epsilon is not None:
        out.update(promise_check(freq, epsilon, n_eff))
    return out


def _pooled_promises(
    runs: list[dict[str, Any]],
) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Over the steps a chance-constrained plan covered, pooled over runs: the
    promised P(too cold), whether the room was too cold, and each step's
    weight in effective independent steps (its run's n_eff / n)."""
    p_all, v_all, w_all = [], [], []
    for r in runs:
        st = r.get("steps") or {}
        if "p_cold" not in st:
            continue
        p = np.asarray(st["p_cold"], dtype=float)
        v = np.asarray(st["room"], dtype=float) < np.asarray(st["lower"], dtype=float)
        ok = np.isfinite(p)
        viol = r.get("violation_cold") or r["violation"]
        ratio = float(viol["n_eff"]) / max(float(viol["n_steps"]), 1.0)
        p_all.append(p[ok])
        v_all.append(v[ok])
        w_all.append(np.full(int(ok.sum()), ratio))
    if not p_all:
        return None
    return np.concatenate(p_all), np.concatenate(v_all), np.concatenate(w_all)


def promise_summary(
    runs: list[dict[str, Any]], epsilon: float | None
) -> dict[str, Any] | None:
    """The chance constraint's promise per step against what the room did.

    Pooled over the runs' steps that a chance-constrained plan covered:
    ``promised`` the mean promised P(too cold) and ``realised`` the frequency
    of too-cold steps (their difference is the constraint's calibration,
    whether it binds or not), both also over the ``binding`` steps, where the
    promise lay within a factor 2 of ε (ε/2 <= p <= 2ε: the constraint held
    the plan there), with that subset's binomial tolerance at its mean
    promise (its effective steps: the run's n_eff/n times its count).
    """
    if epsilon is None:
        return None
    pooled = _pooled_promises(runs)
    if pooled is None:
        return None
    p, v, w = pooled
    b = (p >= 0.5 * epsilon) & (p <= 2.0 * epsilon)
    out: dict[str, Any] = {
        "n_steps": int(p.size),
        "promised": float(p.mean()) if p.size else None,
        "realised": float(v.mean()) if p.size else None,
        "n_binding": int(b.sum()),
        "binding_fraction": float(b.mean()) if p.size else None,
    }
    if b.any():
        pb = float(p[b].mean())
        n_eff = float(w[b].sum())
        out.update(
            promised_binding=pb,
            realised_binding=float(v[b].mean()),
            n_eff_binding=n_eff,
        )
        from bayes_ccr.control.decisions import promise_check

        chk = promise_check(float(v[b].mean()), pb, n_eff)
        out.update(
            tolerance_binding=chk["tolerance"], calibrated_binding=chk["calibrated"]
        )
    return out


def summarize(results: list[dict[str, Any]], labels: list[str]) -> dict[str, Any]:
    """Per-controller KPI distributions, pooled violation, and the targets."""
    per: dict[str, Any] = {}
    values: dict[str, dict[str, list[float]]] = {}
    for lab in labels:
        runs = [r["runs"][lab] for r in results if lab in r["runs"]]
        values[lab] = {k: [r[k] for r in runs] for k in KPIS}
        eps = runs[0]["epsilon"] if runs else None
        cold = [r["violation_cold"] | {} for r in runs if "violation_cold" in r]
        per[lab] = {k: _dist(values[lab][k]) for k in KPIS} | {
            "violation": pooled_violation(runs, eps) if runs else None,
            "violation_cold": (
                pooled_violation([{"violation": c} for c in cold], eps)
                if cold
                else None
            ),
            "promise": promise_summary(runs, eps),
            "n_house_windows": len(runs),
            "n_plan_failures": int(sum(r["n_plan_failures"] for r in runs)),
        }
    return {
        "controllers": per,
        "targets": targets(per),
        "n_house_windows": len(results),
        "values": values,
    }


def _get(per: dict[str, Any], lab: str, kpi: str, stat: str) -> float:
    v = per.get(lab, {}).get(kpi, {}).get(stat)
    return math.nan if v is None else float(v)


def targets(per: dict[str, Any]) -> list[dict[str, Any]]:
    """The issue's targets, each with its numbers and whether it is met."""
    out: list[dict[str, Any]] = []
    risk = risk_label(PRIMARY_EPSILON)
    for lab, row in per.items():
        for key, what in (
            ("violation", "realised violation"),
            ("violation_cold", "too-cold steps (P(T < lower) <= ε)"),
        ):
            v = row.get(key) or {}
            if v.get("epsilon") is not None:
                out.append(
                    {
                        "target": f"{lab}: {what} within tolerance of ε",
                        "value": v["frequency"],
                        "bound": f"{v['epsilon']:g} ± {v['tolerance']:.3f}",
                        "met": bool(v["calibrated"]),
                    }
                )
        pr = row.get("promise") or {}
        if pr.get("promised_binding") is not None:
            out.append(
                {
                    "target": f"{lab}: too-cold where the constraint binds, "
                    "within tolerance of the promise there",
                    "value": pr["realised_binding"],
                    "bound": f"{pr['promised_binding']:.3f} ± "
                    f"{pr['tolerance_binding']:.3f} "
                    f"({pr['n_binding']} steps)",
                    "met": bool(pr["calibrated_binding"]),
                }
            )
    if risk in per and "ccr-mean" in per:
        for kpi, stat, what, factor in (
            ("discomfort_kh", "q90", "90th-pct K·h", 0.5),
            ("energy_kwh", "mean", "mean energy", 1.03),
        ):
            a = _get(per, risk, kpi, stat)
            b = _get(per, "ccr-mean", kpi, stat)
            out.append(
                {
                    "target": f"{risk} {what} <= {factor:g} x ccr-mean's",
                    "value": a,
                    "bound": factor * b,
                    "met": bool(a <= factor * b),
                }
            )
    if risk in per and "oracle" in per:
        a = _get(per, risk, "total_cost", "median")
        b = _get(per, "oracle", "total_cost", "median")
        out.append(
            {
                "target": f"{risk} median total cost within 5 % of the oracle's",
                "value": a,
                "bound": f"{0.95 * b:.3f} .. {1.05 * b:.3f}",
                "met": bool(abs(a - b) <= 0.05 * abs(b)),
            }
        )
    if risk in per and "ccr-paper" in per:
        worse = [
            k
            for k in KPIS
            if not _get(per, risk, k, "median") < _get(per, "ccr-paper", k, "median")
        ]
        out.append(
            {
                "target": f"{risk} beats ccr-paper on every KPI's median",
                "value": "worse or equal on " + (", ".join(worse) or "none"),
                "bound": "all four lower",
                "met": not worse,
            }
        )
    if risk in per and "thermostat" in per:
        ca = _get(per, risk, "energy_cost", "mean")
        cb = _get(per, "thermostat", "energy_cost", "mean")
        ka = _get(per, risk, "discomfort_kh", "mean")
        kb = _get(per, "thermostat", "discomfort_kh", "mean")
        out.append(
            {
                "target": f"{risk} mean energy cost >= 10 % below the thermostat's "
                "at no more mean K·h",
                "value": f"cost {ca:.3f}, K·h {ka:.3f}",
                "bound": f"cost <= {0.9 * cb:.3f}, K·h <= {kb:.3f}",
                "met": bool(ca <= 0.9 * cb and ka <= kb),
            }
        )
    return out


def markdown(summary: dict[str, Any], labels: list[str]) -> str:
    """The summary table and the targets, as Markdown."""
    per = summary["controllers"]
    lines = [
        "| controller | K·h median / p90 / mean | kWh median / p90 / mean | "
        "energy cost median / p90 / mean | total cost median / p90 / mean | "
        "outside band (ε) | too cold | promised / realised too cold |",
        "|---|---|---|---|---|---|---|---|",
    ]

    def cell(d: dict[str, Any], fmt: str) -> str:
        if d["median"] is None:
            return "-"
        return " / ".join(format(d[s], fmt) for s in ("median", "q90", "mean"))

    for lab in labels:
        row = per[lab]
        v = row["violation"]
        viol = "-"
        if v is not None:
            viol = f"{v['frequency']:.3f}"
            if v.get("epsilon") is not None:
                viol += f" ({v['epsilon']:g} ± {v['tolerance']:.3f})"
        c = row.get("violation_cold")
        cold = "-" if c is None else f"{c['frequency']:.3f}"
        pr = row.get("promise")
        prom = "-"
        if pr is not None and pr.get("promised") is not None:
            prom = f"{pr['promised']:.3f} / {pr['realised']:.3f}"
            if pr.get("promised_binding") is not None:
                prom += (
                    f"; binding ({pr['binding_fraction']:.0%} of steps) "
                    f"{pr['promised_binding']:.3f} / {pr['realised_binding']:.3f}"
                )
        lines.append(
            f"| {lab} | {cell(row['discomfort_kh'], '.2f')} | "
            f"{cell(row['energy_kwh'], '.1f')} | {cell(row['energy_cost'], '.2f')} | "
            f"{cell(row['total_cost'], '.2f')} | {viol} | {cold} | {prom} |"
        )
    lines += ["", "| target | value | bound | met |", "|---|---|---|---|"]
    for t in summary["targets"]:
        val = t["value"]
        val = f"{val:.3f}" if isinstance(val, float) else str(val)
        bound = t["bound"]
        bound = f"{bound:.3f}" if isinstance(bound, float) else str(bound)
        lines.append(
            f"| {t['target']} | {val} | {bound} | {'yes' if t['met'] else 'no'} |"
        )
    lines.append("")
    lines.append(f"{summary['n_house_windows']} house-windows.")
    return "\n".join(lines) + "\n"


RELIABILITY_EDGES = (0.0, 0.002, 0.01, 0.03, 0.07, 0.15, 0.3, 1.0)


def reliability(
    runs: list[dict[str, Any]], edges: tuple[float, ...] = RELIABILITY_EDGES
) -> list[dict[str, float]]:
    """Promised P(too cold) in bins against the realised frequency in each.

    Per bin: ``promised`` (mean), ``realised``, ``n`` steps and ``tolerance``
    (two binomial standard errors at the mean promise over the bin's
    effective steps: each run's n_eff/n times its count).
    """
    pooled = _pooled_promises(runs)
    if pooled is None:
        return []
    p, v, w = pooled
    out = []
    for a, b in itertools.pairwise(edges):
        m = (p >= a) & (p < b) if b < 1.0 else (p >= a)
        if not m.any():
            continue
        pm = float(p[m].mean())
        n_eff = max(float(w[m].sum()), 1.0)
        out.append(
            {
                "promised": pm,
                "realised": float(v[m].mean()),
                "n": int(m.sum()),
                "tolerance": 2.0 * math.sqrt(max(pm * (1 - pm), 1e-12) / n_eff),
            }
        )
    return out


def plot_promise(
    summary: dict[str, Any],
    results: list[dict[str, Any]],
    epsilons: tuple[float, ...],
    path: Path,
) -> Path:
    """Left: realised frequency against ε (all steps, too cold, where binding).
    Right: promised P(too cold) per step against the realised frequency."""
    from bayes_ccr.report.canvas import new_figure, save_png

    fig, ax = new_figure(1, 2, (10.0, 4.5))
    a, b = ax[0, 0], ax[0, 1]
    per = summary["controllers"]
    top = 1.3 * max(epsilons)
    a.plot([0, top], [0, top], color="k", lw=1, label="realised = promised")
    for i, e in enumerate(epsilons):
        row = per.get(risk_label(e)) or {}
        v, c, pr = row.get("violation"), row.get("violation_cold"), row.get("promise")
        if v is None:
            continue
        a.errorbar(
            [e],
            [e],
            yerr=[v["tolerance"]],
            fmt="none",
            ecolor="tab:gray",
            capsize=6,
            label="tolerance at ε" if i == 0 else None,
        )
        a.plot(
            [e],
            [v["frequency"]],
            "o",
            color="tab:red",
            label="outside the band, all steps" if i == 0 else None,
        )
        if c is not None:
            a.plot(
                [e],
                [c["frequency"]],
                "s",
                color="tab:blue",
                mfc="none",
                label="too cold, all steps" if i == 0 else None,
            )
        if pr and pr.get("promised_binding") is not None:
            a.errorbar(
                [pr["promised_binding"]],
                [pr["realised_binding"]],
                yerr=[pr["tolerance_binding"]],
                fmt="D",
                color="tab:green",
                capsize=3,
                label="too cold where it binds (x: promise)" if i == 0 else None,
            )
        top = max(top, 1.1 * v["frequency"])
    a.set_xlim(0, top)
    a.set_ylim(0, top)
    a.set_xlabel("promised ε (or the mean promise where the constraint binds)")
    a.set_ylabel("realised frequency of steps")
    a.legend(fontsize=7, loc="upper left")
    a.grid(alpha=0.3)
    b.plot([1e-4, 1], [1e-4, 1], color="k", lw=1)
    for e, col in zip(
        epsilons, ("tab:purple", "tab:orange", "tab:green"), strict=False
    ):
        runs = [r["runs"][risk_label(e)] for r in results if risk_label(e) in r["runs"]]
        rel = reliability(runs)
        if not rel:
            continue
        x = np.array([q["promised"] for q in rel])
        y = np.array([q["realised"] for q in rel])
        t = np.array([q["tolerance"] for q in rel])
        hit = y > 0
        b.errorbar(
            x[hit],
            y[hit],
            yerr=[np.minimum(t[hit], 0.9 * y[hit]), t[hit]],
            fmt="o-",
            color=col,
            capsize=3,
            label=f"ε = {e:g}",
        )
        # bins without a too-cold step: a marker on the floor, upper error bar
        b.errorbar(
            x[~hit],
            np.full(int((~hit).sum()), 1.2e-4),
            yerr=[np.zeros(int((~hit).sum())), t[~hit]],
            fmt="v",
            color=col,
            capsize=3,
        )
        b.axvline(e, color=col, lw=0.8, ls=":")
    b.set_xscale("log")
    b.set_yscale("log")
    b.set_xlim(1e-4, 1)
    b.set_ylim(1e-4, 1)
    b.set_xlabel("promised P(too cold) at the step (binned; ▼: none too cold)")
    b.set_ylabel("realised frequency of too-cold steps")
    b.legend(fontsize=7, loc="upper left")
    b.grid(alpha=0.3, which="both")
    return save_png(fig, path)


# --------------------------------------------------------------------- main
def main(argv: list[str] | None = None) -> int:
    from bayes_ccr.fleet import make_engine
    from bayes_ccr.jsonsafe import jsonable
    from bayes_ccr.report.risk_figures import plot_calibration, plot_kpi_distributions

    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="one short house-window")
    ap.add_argument("--houses", type=int, default=5)
    ap.add_argument("--slices", type=int, default=2, help="2-day slices per window")
    ap.add_argument("--sites", nargs="+", default=list(SITES))
    ap.add_argument("--windows", nargs="+", default=list(WINDOWS))
    ap.add_argument("--prices", default=None, help="default: highly_dynamic")
    ap.add_argument("--horizon", type=int, default=None)
    ap.add_argument("--replan-every", type=int, default=None)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--scheduler", default="none")
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--limit", type=int, default=None, help="run the first N only")
    ap.add_argument(
        "--summarize-only",
        action="store_true",
        help="summarise the house-windows already in OUT/tasks, run nothing",
    )
    ap.add_argument(
        "--risk-method",
        choices=("laplace", "lm_ies"),
        default=None,
        help="planner of the risk-aware controller (default laplace)",
    )
    ap.add_argument("--out", type=Path, default=Path("reports/risk_campaign"))
    args = ap.parse_args(argv)
    settings = QUICK if args.quick else CampaignSettings()
    if args.prices is not None:
        settings = replace(settings, prices=args.prices)
    if args.horizon is not None:
        settings = replace(settings, horizon=args.horizon)
    if args.replan_every is not None:
        settings = replace(settings, replan_every=args.replan_every)
    if args.risk_method == "lm_ies":
        settings = replace(settings, risk_controller="ccr-ies", risk_decision="risk")
    for name in ("houses", "slices"):
        if getattr(args, name) < 1:
            ap.error(f"--{name} must be >= 1")
    bad = [w for w in args.windows if w not in WINDOWS]
    if bad:
        ap.error(f"--windows must be among {', '.join(WINDOWS)}, got {bad}")
    try:
        from bayes_ccr.plant.prices import load_prices

        load_prices(settings.prices)
        if args.quick:
            tasks = make_tasks(
                n_houses=2,
                n_slices=1,
                seed=args.seed,
                settings=settings,
                sites=(args.sites[0],),
                windows=(args.windows[0],),
            )[:1]
        else:
            tasks = make_tasks(
                n_houses=max(args.houses, 2),
                n_slices=args.slices,
                seed=args.seed,
                settings=settings,
                sites=tuple(args.sites),
                windows=tuple(args.windows),
            )
            if args.houses == 1:
                tasks = [t for t in tasks if t.house.house_id == "h0000"]
        if args.limit is not None:
            tasks = tasks[: args.limit]
        engine = make_engine(args.scheduler, args.workers)
    except ValueError as exc:
        ap.error(str(exc))
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    out = args.out
    (out / "tasks").mkdir(parents=True, exist_ok=True)
    results: list[dict[str, Any]] = []
    todo: list[CampaignTask] = []
    for t in tasks:
        path = out / "tasks" / f"{t.index:04d}.json"
        try:
            done = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError):
            done = None
        if done is not None and done.get("task") == t.identity():
            results.append(done)
        elif not args.summarize_only:
            todo.append(t)
    # Every site x window x slice for one house before the next house, so that
    # a campaign stopped early has covered both sites and both windows.
    n_starts = max(len({(t.site, t.window, t.start) for t in tasks}), 1)
    todo.sort(key=lambda t: (t.index % max(len(tasks) // n_starts, 1), t.index))
    print(
        f"{len(tasks)} house-windows ({len(results)} done before), "
        f"{len(settings.labels())} controllers each, engine {engine.scheduler}",
        flush=True,
    )
    failures = []
    tic = time.perf_counter()
    with engine:
        for o in engine.run(run_task, todo, keys=[f"hw-{t.index}" for t in todo]):
            t = todo[o.index]
            if not o.ok:
                failures.append({"index": t.index, "error": o.error})
                print(f"house-window {t.index} FAILED: {o.error}", flush=True)
                continue
            value = o.value | {"compute_s": o.compute_s, "cpu_s": o.cpu_s}
            path = out / "tasks" / f"{t.index:04d}.json"
            tmp = path.with_suffix(".tmp")
            tmp.write_text(json.dumps(jsonable(value), indent=1))
            os.replace(tmp, path)
            results.append(value)
            r = value["runs"]
            print(
                f"[{len(results)}/{len(tasks)}] {t.site} {t.window} {t.start} "
                f"{t.house.house_id}<-{t.model_house.house_id} "
                + " ".join(
                    f"{lab}={r[lab]['discomfort_kh']:.2f}Kh/{r[lab]['energy_kwh']:.1f}kWh"
                    for lab in ("thermostat", "ccr-mean", risk_label(PRIMARY_EPSILON))
                    if lab in r
                )
                + f" ({o.compute_s:.0f} s)",
                flush=True,
            )
    wall = time.perf_counter() - tic
    results.sort(key=lambda r: r["task"]["index"])
    labels = settings.labels()
    summary = summarize(results, labels)
    summary["wall_s"] = wall
    summary["cpu_s_per_house_window"] = (
        float(np.mean([r.get("cpu_s", np.nan) for r in results])) if results else None
    )
    summary["settings"] = asdict(settings) | {"risk_max_jitter": RISK_MAX_JITTER}
    summary["failures"] = failures
    summary["command"] = (
        "OMP_NUM_THREADS=1 python -m experiments.risk_campaign "
        + " ".join(argv if argv is not None else sys.argv[1:])
    )
    (out / "campaign.json").write_text(json.dumps(jsonable(results), indent=1))
    (out / "summary.json").write_text(json.dumps(jsonable(summary), indent=2))
    md = markdown(summary, labels)
    (out / "summary.md").write_text(md)
    if results:
        plot_kpi_distributions(summary["values"], out / "kpi_distributions.png")
        rows = [
            summary["controllers"][risk_label(e)]["violation"]
            for e in settings.epsilons
            if summary["controllers"][risk_label(e)]["violation"] is not None
        ]
        plot_calibration(rows, out / "calibration.png")
        plot_promise(summary, results, settings.epsilons, out / "promise.png")
    print(md)
    print(f"{len(results)} house-windows in {wall:.0f} s; wrote {out}")
    return min(len(failures), 125)


if __name__ == "__main__":
    raise SystemExit(main())
