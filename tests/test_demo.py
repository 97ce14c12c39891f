"""A reduced demo end to end: the report's files exist and agree with results.json."""

from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
import pytest

from bayes_ccr.demo import run_demo


@pytest.mark.slow
def test_reduced_demo_writes_a_consistent_report(tmp_path):
    res = run_demo(
        tmp_path,
        days=0.15,
        horizon=16,
        members=30,
        max_iter=3,
        mcmc_chains=8,
        mcmc_draws=10,
        mcmc_warmup=10,
        nuts_chains=1,
        nuts_draws=10,
        # 4 days fit (under GP_PARAMS' 500-row sparse switch: an exact GP fits
        # in seconds, a sparse one in tens); the other 2 are the held-out block.
        train_days=6.0,
        calibration_days=2.0,
        log=lambda m: None,
    )
    page = (tmp_path / "index.html").read_text()
    for name in (
        "control_bands.png",
        "temperature_intervals.png",
        "closed_loop.png",
        "one_step_intervals.png",
        "reliability.png",
        "pit.png",
        "ies_objective.png",
        "mcmc_diagnostics.png",
        "agreement.png",
    ):
        png = tmp_path / name
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
        assert f'src="{name}"' in page
    assert (tmp_path / "posterior_ies.nc").stat().st_size > 0
    assert (tmp_path / "posterior_mcmc.nc").stat().st_size > 0
    agr = json.loads((tmp_path / "agreement.json").read_text())
    assert [r["method"] for r in agr["rows"]] == ["nuts", "lm_ies", "chees", "laplace"]
    kpis = json.loads((tmp_path / "kpis.json").read_text())
    assert set(kpis) == {"thermostat", "pi", "oracle", "ccr-ies"}
    for name, k in kpis.items():
        saved = json.loads((tmp_path / "runs" / name / "results.json").read_text())
        for key in ("discomfort_kh", "energy_kwh", "total_cost", "n_steps"):
            assert math.isfinite(k[key])
            assert k[key] == pytest.approx(saved[key])
        assert k["n_steps"] == 14
    # coverage_90 counts the lead-1 intervals in the saved trajectories that
    # held the next reading (the last step's reading is not in the file).
    traj = pd.read_csv(tmp_path / "runs" / "ccr-ies" / "trajectories.csv")
    meas = traj["measured_temperature"].to_numpy()
    planned = np.flatnonzero(traj["lead1_lo90"].notna().to_numpy())
    assert planned.size > 0
    inside = [
        traj["lead1_lo90"].iloc[k] <= meas[k + 1] <= traj["lead1_hi90"].iloc[k]
        for k in planned
        if k + 1 < len(meas)
    ]
    n_plans = planned.size
    cov = kpis["ccr-ies"]["coverage_90"]
    assert np.sum(inside) / n_plans <= cov + 1e-12
    assert cov <= (np.sum(inside) + n_plans - len(inside)) / n_plans + 1e-12
    # Forward calibration: each central interval's coverage is the share of
    # PIT values inside it (the intervals are the predictive's quantiles), to
    # within one row for values on an end point.
    cal = res["calibration"]
    assert cal["nominal"] == [0.5, 0.8, 0.9, 0.95]
    pit = np.asarray(cal["pit"])
    assert len(pit) == cal["n"]
    for level, c in zip(cal["nominal"], cal["empirical"], strict=True):
        a = (1 - level) / 2
        assert c == pytest.approx(
            np.mean((pit >= a) & (pit <= 1 - a)), abs=1.5 / cal["n"]
        )
    assert cal["empirical"] == sorted(cal["empirical"])  # nested intervals
    assert math.isfinite(cal["crps"])
