"""The risk options in closed loop: a chance-constrained, risk-ruled CCR-MPC on a
price series that goes negative, the paper's deterministic recipe, bad options."""

from __future__ import annotations

import numpy as np
import pytest

from bayes_ccr.control import (
    ClosedLoopConfig,
    ControlWeights,
    run_closed_loop_experiment,
)
from bayes_ccr.control.closed_loop import hard_gated
from bayes_ccr.data.errors import DataError

FAST = {"horizon": 16, "blocking": 4, "train_days": 7.0, "forecast": "persistence"}


@pytest.fixture(scope="module")
def spot_csv(tmp_path_factory):  # type: ignore[no-untyped-def]
    """Hourly prices for January, negative from 02:00 to 04:00 every day."""
    hours = np.arange(31 * 24)
    price = np.where((hours % 24 >= 2) & (hours % 24 < 4), -0.25, 0.3)
    p = tmp_path_factory.mktemp("prices") / "spot.csv"
    p.write_text(
        "time,price\n"
        + "\n".join(f"{3600 * h},{v}" for h, v in zip(hours, price, strict=True))
        + "\n"
    )
    return p


def test_chance_constrained_loop_on_negative_prices(poly_model, spot_csv):  # type: ignore[no-untyped-def]
    cfg = ClosedLoopConfig(
        start="01-20",
        days=0.25,
        controller="ccr-ies",
        method_settings={"n_members": 16, "max_iter": 3},
        weights=ControlWeights(energy=30.0),
        epsilon=0.1,
        n_scenarios=6,
        decision="risk",
        prices=str(spot_csv),
        replan_every=2,
        **FAST,
    )
    keep: dict = {}
    res = run_closed_loop_experiment(cfg, model=poly_model, keep=keep)
    assert res["prices"] == "spot.csv"
    hist = keep["history"]
    assert (hist["price"] < 0).any()
    bill = float((hist["power"] * hist["price"]).sum() * 0.25)
    assert res["energy_cost"] == pytest.approx(bill)
    v = res["violation"]
    assert 0.0 <= v["frequency"] <= 1.0
    assert v["tolerance"] >= 0.02
    planned = [r for r in keep["controller"].records if r["mode"] == "lm_ies"]
    assert planned
    assert all("decision_n_feasible" in r for r in planned)
    assert res["n_plan_failures"] == 0


def test_paper_recipe_runs_with_hard_gating(poly_model):  # type: ignore[no-untyped-def]
    hard = hard_gated(poly_model)
    assert hard.estimator.gating == "hard"
    assert poly_model.estimator.gating == "soft"  # the original is untouched
    cfg = ClosedLoopConfig(
        start="01-20",
        days=0.125,
        controller="ccr-paper",
        method_settings={"max_evals": 150},
        **FAST,
    )
    keep: dict = {}
    res = run_closed_loop_experiment(cfg, model=poly_model, keep=keep)
    ctrl = keep["controller"]
    assert ctrl.model.estimator.gating == "hard"
    assert ctrl.settings.weights.model_variance is False
    assert res["n_steps"] == 12


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"epsilon": 1.5}, r"epsilon must lie in \(0, 1\)"),
        ({"epsilon": 0.0}, r"epsilon must lie in \(0, 1\)"),
        ({"epsilon": 0.1, "cvar_alpha": 0.9}, "not both"),
        ({"epsilon": 0.1, "controller": "thermostat"}, "needs a CCR controller"),
        ({"decision": "risk"}, "decision 'risk' needs epsilon or cvar_alpha"),
        ({"decision": "mode"}, "decision must be one of"),
        (
            {
                "epsilon": 0.1,
                "controller": "ccr-laplace",
                "method_settings": {"correction": None},
            },
            "cannot be honoured by laplace",
        ),
        ({"prices": "very_dynamic"}, "neither a BOPTEST profile"),
        ({"epsilon": 0.1, "risk_calibration": "normal"}, "risk_calibration must be"),
    ],
)
def test_bad_risk_options(kw, match):
    args = {"controller": "ccr-ies"} | kw
    with pytest.raises((ValueError, DataError), match=match):
        ClosedLoopConfig(**args)


def test_bad_price_file_fails_on_construction(tmp_path):
    p = tmp_path / "p.csv"
    p.write_text("time,price\n0,0.1\n900,x\n")
    with pytest.raises(DataError, match=r"row 2 \(line 3\)"):
        ClosedLoopConfig(prices=str(p))


def test_price_series_must_cover_the_window(tmp_path):
    p = tmp_path / "p.csv"
    p.write_text("time,price\n0,0.1\n3600,0.2\n")
    cfg = ClosedLoopConfig(controller="thermostat", days=0.1, prices=str(p))
    with pytest.raises(DataError, match="covers"):
        run_closed_loop_experiment(cfg)


@pytest.mark.parametrize(
    ("value", "calibrate", "method"),
    [
        ("conformal", True, "conformal"),
        ("gaussian", True, "gaussian"),
        ("off", False, None),
    ],
)
def test_risk_calibration_reaches_the_risk_term(value, calibrate, method):
    """risk_calibration picks the loop's online correction of the chance
    constraint (and "off" turns it off); the default is the conformal one."""
    from bayes_ccr.control.decisions import LeadErrorCalibration

    cfg = ClosedLoopConfig(controller="ccr-ies", epsilon=0.1, risk_calibration=value)
    risk = cfg.risk_spec()
    assert risk.calibrate is calibrate
    cal = LeadErrorCalibration.for_risk(risk, horizon=16)
    assert (cal is None) == (method is None)
    if cal is not None:
        assert cal.method == method
    default = ClosedLoopConfig(controller="ccr-ies", epsilon=0.1).risk_spec()
    assert default.calibrate
    assert default.calibration == "conformal"
