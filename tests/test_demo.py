"""A reduced demo end to end: the report's files exist and agree with results.json."""

from __future__ import annotations

import json
import math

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
        train_days=10.0,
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
    assert 0.0 <= kpis["ccr-ies"]["coverage_90"] <= 1.0
    cal = res["calibration"]
    assert len(cal["empirical"]) == 4
    assert all(0.0 <= c <= 1.0 for c in cal["empirical"])
    assert math.isfinite(cal["crps"])
