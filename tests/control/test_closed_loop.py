"""Closed loop on the plant: KPIs by hand, the oracle as a bound, warm start, errors."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from bayes_ccr.control import ClosedLoopConfig, run_closed_loop_experiment
from bayes_ccr.control.closed_loop import DISCOMFORT_PRICE
from tests.seeds import seeded

FAST = {"horizon": 16, "blocking": 4, "train_days": 7.0, "forecast": "perfect"}


def _run(controller, tmp_path, model=None, days=0.5, **kw):
    args = {"start": "01-20", **FAST, **kw}
    cfg = ClosedLoopConfig(days=days, controller=controller, **args)
    keep = {}
    res = run_closed_loop_experiment(
        cfg, model=model, out_dir=tmp_path / controller, keep=keep
    )
    return res, keep


# max_iter well above what a warm start needs: at 12, cold and warm plans both
# stopped at the cap on most steps and their counts differed by noise (492
# against 489 evaluations per step on one machine).
WARM = {"n_members": 40, "max_iter": 40}


@pytest.fixture(scope="module")
def warm_run(tmp_path_factory, poly_model):
    """One warm-started CCR-IES run, shared by the KPI and warm-start tests."""
    out = tmp_path_factory.mktemp("warm")
    res, keep = _run(
        "ccr-ies",
        out,
        model=poly_model,
        days=0.2,
        method_settings=WARM,
        seed=seeded(0),
    )
    return res, keep, out / "ccr-ies"


@pytest.mark.slow
def test_kpis_match_a_hand_computation_on_the_trajectory(warm_run):
    res, keep, out = warm_run
    traj = pd.read_csv(out / "trajectories.csv", index_col=0)
    saved = json.loads((out / "results.json").read_text())
    T = traj["room_temperature"].to_numpy()
    dev = np.maximum(traj["comfort_lower"] - T, 0) + np.maximum(
        T - traj["comfort_upper"], 0
    )
    kh = float(np.sum((dev.to_numpy()[1:] + dev.to_numpy()[:-1]) / 2) * 0.25)
    energy = float(traj["power"].sum() * 0.25)
    cost = float((traj["power"] * traj["price"]).sum() * 0.25)
    assert saved["discomfort_kh"] == pytest.approx(kh, abs=1e-9)
    assert saved["energy_kwh"] == pytest.approx(energy, rel=1e-9)
    assert saved["energy_cost"] == pytest.approx(cost, rel=1e-9)
    assert saved["total_cost"] == pytest.approx(cost + DISCOMFORT_PRICE * kh, rel=1e-9)
    assert saved["n_steps"] == len(traj) == 19
    mse = float(np.mean((T - traj["setpoint"].to_numpy()) ** 2))
    assert saved["discomfort_mse"] == pytest.approx(mse, rel=1e-9)
    # Every CCR step after the fallback planned with LM-IES and kept its intervals.
    recs = keep["controller"].records
    planned = [r for r in recs if r["mode"] == "lm_ies"]
    assert len(planned) >= 19 - 9
    assert all(r["lead1_lo90"] <= r["lead1_hi90"] for r in planned)
    assert res["coverage_90"] == saved["coverage_90"]
    # coverage_90 is the share of lead-1 intervals holding the next reading.
    measured = np.r_[keep["history"]["measured_temperature"].to_numpy(), np.nan]
    measured[-1] = keep["plant"].observe()
    hits = [r["lead1_lo90"] <= measured[r["k"] + 1] <= r["lead1_hi90"] for r in planned]
    assert saved["coverage_90"] == pytest.approx(np.mean(hits), abs=1e-12)


@pytest.mark.slow
def test_oracle_is_not_beaten_by_the_baselines(tmp_path):
    # A cold January day: the oracle's discomfort and total cost bound the others'.
    oracle, _ = _run("oracle", tmp_path, days=1.0, horizon=48)
    for name in ("thermostat", "pi"):
        other, _ = _run(name, tmp_path, days=1.0)
        assert oracle["discomfort_kh"] <= other["discomfort_kh"] + 0.05
        assert oracle["total_cost"] <= other["total_cost"] + 0.05


@pytest.mark.slow
def test_warm_start_lowers_forward_evaluations(poly_model):
    # Half a day (39 plans after the first): with the 10 plans of a 0.2-day run
    # the warm/cold ratio of mean evaluations scattered 0.53-0.99 over base
    # seeds 0-15; over 39 plans it was 0.61-0.83 (seeds 0-9, sd 0.07), so
    # "warm < cold" sits about 4 sds inside its measured spread.
    def evals(warm: bool) -> float:
        cfg = ClosedLoopConfig(
            start="01-20",
            days=0.5,
            controller="ccr-ies",
            method_settings=WARM,
            warm_start=warm,
            seed=seeded(0),
            **FAST,
        )
        keep = {}
        run_closed_loop_experiment(cfg, model=poly_model, keep=keep)
        recs = keep["controller"].records
        # Mean forward evaluations per planned step, the first (cold) plan left out.
        planned = [r["n_forward_evals"] for r in recs if r["mode"] == "lm_ies"][1:]
        assert len(planned) >= 30
        return float(np.mean(planned))

    assert evals(True) < evals(False)


def test_bad_configurations(tmp_path, poly_model):
    with pytest.raises(ValueError, match="unknown controller 'magic'"):
        ClosedLoopConfig(controller="magic")
    with pytest.raises(ValueError, match="outside the weather year"):
        _run("thermostat", tmp_path, days=30.0, start="12-20")
    with pytest.raises(ValueError, match="start must be MM-DD"):
        _run("thermostat", tmp_path, start="13-45")
    from bayes_ccr.control import DynamicModel, LagSpec

    other = DynamicModel(
        poly_model.estimator,
        LagSpec(
            exogenous=("ground_temperature [C]", "global_irradiance [W/m2]"),
            controls=("electrical_load [kW]",),
            target="internal_temperature [C]",
            y_lags=2,
            u_lags=8,
        ),
    )
    with pytest.raises(ValueError, match="fitted on other columns"):
        _run("ccr-ies", tmp_path, model=other)


@pytest.mark.parametrize("controller", ["thermostat", "pi", "oracle", "ccr-ies"])
def test_a_heat_pump_with_a_minimum_power_runs_every_controller(
    tmp_path, poly_model, controller
):
    """p_min = 0.6 kW (of 1.5): every controller maps its request with the heat
    pump's rule, so the plant (which refuses powers in (0, p_min)) runs."""
    settings = {"n_members": 20, "max_iter": 3} if controller == "ccr-ies" else {}
    res, keep = _run(
        controller,
        tmp_path,
        model=poly_model if controller == "ccr-ies" else None,
        days=0.2,
        heat_pump_p_min=0.6,
        replan_every=2,
        method_settings=settings,
    )
    power = keep["history"]["power"].to_numpy()
    assert res["n_steps"] == len(power) == 19
    assert np.all((power == 0.0) | ((power >= 0.6) & (power <= 1.5 + 1e-12)))
    if controller in ("pi", "ccr-ies"):
        assert np.any(power == 0.6)  # requests below p_min were lifted to it
