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
    own past errors (:class:`bayes_ccr.control.decisions.
    LeadErrorCalibration`, RiskSpec's default ``calibration="conformal"``:
    the ε and 1 - ε order statistics of the standardised errors of the last
    24 plans, pooled over the 8 leads, from the 7th plan on (12 h) at
    ε = 0.05 and 0.2 and from the 17th (32 h; 99 errors) at ε = 0.01; before
    that the Gaussian correction, bias and excess spread per lead, from the
    4th plan on). LM-IES with the ``risk`` rule is the cheaper option
    (``--risk-method lm_ies``); on the default house its ensemble stayed
    warmer than the constraint asks (no step outside the band at ε = 0.05,
    3-5 % more energy than the MAP), the RML perturbation of the energy
    residual keeping members off the cheap side.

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
import json
import os
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from experiments.risk_scoring import (
    EPSILONS,
    KPIS,
    PRIMARY_EPSILON,
    markdown,
    plot_promise,
    risk_label,
    summarize,
)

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
    # A cubic polynomial on a week of data diverged in most risk rollouts, so
    # every risk plan fell back and the quick run never exercised them.
    expert="gp",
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
        """Plain JSON of the task (what resume compares).

        With the risk controllers' online correction (RiskSpec's default), so
        a rerun after it changed runs again.
        """
        from bayes_ccr.control.risk import RiskSpec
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
                "risk_calibration": RiskSpec().calibration,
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
    ``corrected``: the online correction that plan was under at that lead,
    0 none, 1 Gaussian, 2 conformal margins
    (:attr:`~bayes_ccr.control.decisions.LeadErrorCalibration.promised`).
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


def fit_model(task: CampaignTask) -> Any:
    """The mismatched model of a house-window: fitted on its model house's data."""
    import warnings

    from bayes_ccr.control.closed_loop import fit_default_model, start_time
    from bayes_ccr.data.weather import load_weather

    s = task.settings
    wx = load_weather(task.site)
    mh = task.model_house
    model_cfg = replace(
        _configs(task)["ccr-mean"],
        building=dict(mh.building) or None,
        heat_pump=mh.heat_pump,
        heat_pump_size=mh.heat_pump_size,
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model, _ = fit_default_model(
            wx,
            start_time(task.start, wx),
            s.train_days,
            heat_pump=model_cfg.make_heat_pump(),
            building=model_cfg.make_building(),
            expert=s.expert,
            n_clusters=s.n_clusters,
            seed=task.seed,
        )
    return model


def replay_calibration(task: CampaignTask, epsilon: float) -> dict[str, Any]:
    """Rerun one house-window's ``ccr-risk-<epsilon>`` keeping its calibrator's state.

    Per measured (plan, lead): ``k0``, ``lead``, the measurement ``y`` and the
    ``room``, the plan's scenario ``mean`` / ``var`` and the Gaussian
    correction in force (``bias``, ``extra``, ``corrected``), its promised
    P(too cold) ``p_cold`` and ``mode`` (the correction code), and the
    standardised errors ``z`` (as the margins use them) and ``z_room`` (the
    room's, without the sensor's noise). ``discomfort_kh`` of the run.
    """
    import warnings

    from bayes_ccr.control.closed_loop import run_closed_loop_experiment

    model = fit_model(task)
    keep: dict[str, Any] = {}
    with warnings.catch_warnings(), shared_forecasts():
        warnings.simplefilter("ignore")
        res = run_closed_loop_experiment(
            _configs(task)[risk_label(epsilon)], model=model, keep=keep
        )
    cal = keep["controller"].calibration
    room = keep["history"]["room_temperature"].to_numpy()
    promised = {k: (p_lo, mode) for k, p_lo, _, mode in cal.promised}
    names = [
        "k0",
        "lead",
        "y",
        "room",
        "mean",
        "var",
        "bias",
        "extra",
        "corrected",
        "p_cold",
        "mode",
    ]
    cols: dict[str, list[float]] = {c: [] for c in names}
    for k0, mu, var, b, x, on in cal._plans:
        p_lo, mode = promised[k0]
        for t in range(1, cal.lead_steps + 1):
            y = cal._y.get(k0 + t)
            if y is None or k0 + t >= room.size:
                continue
            i = t - 1
            row = [k0, t, y, room[k0 + t], mu[i], var[i], b[i], x[i], on[i]]
            row += [p_lo[i], mode[i]]
            for c, v in zip(names, row, strict=True):
                cols[c].append(float(v))
    a = {c: np.asarray(v) for c, v in cols.items()}
    sd = np.sqrt(a["var"] + a["extra"] + 1e-12)
    a["z"] = (a["y"] - a["mean"] - a["bias"]) / sd
    a["z_room"] = (a["room"] - a["mean"] - a["bias"]) / sd
    return {k: v.tolist() for k, v in a.items()} | {
        "discomfort_kh": res["discomfort_kh"],
        "epsilon": epsilon,
        "task": task.identity(),
    }


def run_task(task: CampaignTask) -> dict[str, Any]:
    """Fit the mismatched model, run every controller, return plain results."""
    import warnings

    from bayes_ccr.control.closed_loop import run_closed_loop_experiment
    from bayes_ccr.control.decisions import violation_frequency

    configs = _configs(task)
    tic = time.perf_counter()
    model = fit_model(task)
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


def _replay(
    args: Any, tasks: list[CampaignTask], settings: Any, out: Path, jsonable: Any
) -> int:
    """``--replay INDEX``: one risk controller's calibrator state, and a summary."""
    found = [t for t in tasks if t.index == args.replay]
    if not found:
        raise SystemExit(f"--replay: no house-window {args.replay} in this campaign")
    if args.replay_epsilon not in settings.epsilons:
        raise SystemExit(
            f"--replay-epsilon must be one of {settings.epsilons}, "
            f"got {args.replay_epsilon}"
        )
    rep = replay_calibration(found[0], args.replay_epsilon)
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"replay_{args.replay:04d}_{args.replay_epsilon:g}.json"
    path.write_text(json.dumps(jsonable(rep)))
    z, e = np.asarray(rep["z"]), args.replay_epsilon
    on = np.asarray(rep["corrected"]) > 0
    p = np.asarray(rep["p_cold"])
    bind = on & (p >= e / 2) & (p <= 2 * e)
    for name, m in (("all", on), ("binding", bind)):
        if m.sum() >= 2:
            print(
                f"{name}: {int(m.sum())} errors, standardised median "
                f"{np.median(z[m]):.2f}, {e:g} quantile {np.quantile(z[m], e):.2f}"
            )
    print(f"wrote {path}")
    return 0


# --------------------------------------------------------------------- main
def main(argv: list[str] | None = None) -> int:
    from bayes_ccr.control.risk import RiskSpec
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
    ap.add_argument(
        "--replay",
        type=int,
        default=None,
        metavar="INDEX",
        help="rerun house-window INDEX's risk controller keeping its calibrator's "
        "state, write OUT/replay_<INDEX>_<EPS>.json, run nothing else",
    )
    ap.add_argument(
        "--replay-epsilon", type=float, default=PRIMARY_EPSILON, metavar="EPS"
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
    if args.replay is not None:
        return _replay(args, tasks, settings, out, jsonable)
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
    summary["settings"] = asdict(settings) | {
        "risk_max_jitter": RISK_MAX_JITTER,
        "risk_calibration": RiskSpec().calibration,
        "risk_calibration_window": RiskSpec().calibration_window,
    }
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
