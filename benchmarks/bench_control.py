"""Planning speed and the extrapolation guard on the default house (issue 6 targets).

Run: ``OMP_NUM_THREADS=1 python -m benchmarks.bench_control``

- LM-IES (100 members) planning a 24 h horizon at 15 min: wall time per plan,
  cold and warm-started (target: under 2 s on 2 cores).
- NUTS on the same problem (blocked controls) with R-hat per control.
- The extrapolation guard: with a setpoint the model's training data never
  reached, the unguarded plan drives inputs outside the training range; the
  guarded one stays inside.
"""

from __future__ import annotations

import functools
import time

import numpy as np
import pandas as pd


@functools.cache
def _fitted():
    """One model and forecaster for every problem of the benchmark."""
    from bayes_ccr.control.closed_loop import fit_default_model
    from bayes_ccr.control.sources import make_forecast_source, with_previous_year
    from bayes_ccr.data.weather import load_weather
    from bayes_ccr.plant.generator import generate_dataset

    wx = load_weather("greensboro")
    origin = pd.Timestamp("2021-01-20")
    model, _ = fit_default_model(wx, origin, 21.0, expert="gp", seed=0)
    start = origin - pd.Timedelta(days=1) + pd.Timedelta("15min")
    past = generate_dataset(with_previous_year(wx), days=1, start=start, seed=3)
    src = make_forecast_source("xgboost", wx, origin, model.spec.exogenous, seed=0)
    return model, past.set_index("time"), src, origin


def fitted_problem(settings, scenario):
    """The problem at the benchmark's origin, from the fitted model's past."""
    from bayes_ccr.control.mpc import problem_at
    from bayes_ccr.control.records import CONTROL_STEP

    model, past, src, origin = _fitted()
    spec = model.spec
    return problem_at(
        model,
        src,
        scenario,
        origin=origin,
        step=pd.Timedelta(CONTROL_STEP),
        y_past=past[spec.target].to_numpy()[-spec.y_lags :],
        u_past=past[list(spec.controls)].to_numpy()[-1 - spec.u_lags : -1],
        bounds=(0.0, 1.5),
        settings=settings,
        rng=np.random.default_rng(0),
    )


def _problem(
    horizon: int, blocking: int, setpoint_offset: float = 0.0, guard: float = 0.0
):
    from bayes_ccr.control import ControlWeights, MPCSettings
    from bayes_ccr.plant import Scenario

    sc = Scenario(setpoint_day=21.0 + setpoint_offset, band_above=2.0)
    st = MPCSettings(
        horizon=horizon, blocking=blocking, weights=ControlWeights(guard=guard)
    )
    return fitted_problem(st, sc), _fitted()[0]


def main() -> None:
    import torch

    from bayes_ccr.control import plan

    torch.set_num_threads(1)
    prob, model = _problem(96, 4)
    print(f"LM-IES, 100 members, horizon 96 (24 h), {prob.n_params} block controls")
    t = time.perf_counter()
    cold = plan(prob, "lm_ies", seed=0, n_members=100, max_iter=10)
    t_cold = time.perf_counter() - t
    rows = np.random.default_rng(1).choice(cold.posterior.draws.shape[1], 100)
    t = time.perf_counter()
    warm = plan(
        prob,
        "lm_ies",
        seed=1,
        n_members=100,
        max_iter=10,
        init=cold.posterior.draws[0][rows],
    )
    t_warm = time.perf_counter() - t
    print(
        f"  cold: {t_cold:5.2f} s, {cold.posterior.n_forward_evals} evals; "
        f"warm: {t_warm:5.2f} s, {warm.posterior.n_forward_evals} evals"
    )

    # One closed-loop ChEES step: the controller's setting, warm-started from the
    # previous step's posterior (here: the same problem's, which is the best case).
    from experiments.closed_loop_weeks import SETTINGS

    kw = SETTINGS["ccr-chees"]
    prev = plan(prob, "chees", seed=1, init=cold.posterior, **kw).posterior
    for s in range(3):
        c0, t = time.process_time(), time.perf_counter()
        prev = plan(prob, "chees", seed=2 + s, init=prev, **kw).posterior
        print(
            f"ChEES closed-loop step {s} ({kw}): {time.process_time() - c0:5.2f} s "
            f"CPU, {time.perf_counter() - t:5.2f} s wall, {prev.n_forward_evals} evals"
        )

    prob_n, _ = _problem(32, 4)
    t = time.perf_counter()
    nuts = plan(
        prob_n,
        "nuts",
        seed=0,
        n_chains=2,
        n_draws=100,
        n_warmup=100,
        init=cold.posterior.mean()[: prob_n.n_params],
    )
    rhat = nuts.posterior.diagnostics().get("r_hat")
    print(
        f"NUTS 2x100 draws, horizon 32 (8 h), {prob_n.n_params} controls: "
        f"{time.perf_counter() - t:5.1f} s, max R-hat {np.nanmax(rhat):.3f}"
    )

    lo, hi = model.training_range()
    for guard in (0.0, 1e3, 1e5):
        p_g, _ = _problem(96, 4, setpoint_offset=3.0, guard=guard)
        pl = plan(p_g, "lm_ies", seed=0, n_members=100, max_iter=10)
        from bayes_ccr.control.rollout import rollout

        med = np.median(pl.controls, axis=0)[None]
        feats = rollout(
            model,
            model.spec,
            p_g.history,
            p_g._cache["forecast_mean"],
            med,
            sample=False,
        ).features[0]
        e = model.spec.n_exogenous  # the weather is no plan's doing
        out = np.maximum(lo[e:] - feats[:, e:], 0) + np.maximum(
            feats[:, e:] - hi[e:], 0
        )
        print(
            f"guard weight {guard:g}: steps with inputs outside the training range: "
            f"{int((out.sum(axis=1) > 1e-9).sum())} of 96, "
            f"largest excess {out.max():.3f}, planned energy {med.sum() * 0.25:.1f} kWh"
        )


if __name__ == "__main__":
    main()
