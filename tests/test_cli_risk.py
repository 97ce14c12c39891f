"""The CLI's risk options: --epsilon, --cvar-alpha, --decision, --prices."""

from __future__ import annotations

import json

import pandas as pd
import pytest

from bayes_ccr.cli import app
from tests.cli_helpers import is_one_line_error, runner, thermostat_half_day


@pytest.mark.parametrize(
    ("extra", "needle"),
    [
        (["--epsilon", "1.5"], "--epsilon must lie in (0, 1)"),
        (["--epsilon", "0"], "--epsilon must lie in (0, 1)"),
        (["--cvar-alpha", "1"], "--cvar-alpha must lie in (0, 1)"),
        (["--epsilon", "0.1", "--cvar-alpha", "0.9"], "not both"),
        (["--decision", "risk"], "--decision risk needs a risk term"),
        (["--decision", "mode"], "--decision must be one of"),
        (["--scenarios", "2", "--epsilon", "0.1"], "--scenarios must be at least 4"),
        (["--prices", "very_dynamic"], "neither a BOPTEST profile"),
    ],
)
@pytest.mark.parametrize("command", ["closed-loop", "control"])
def test_bad_risk_options_one_line(command, extra, needle, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    res = runner.invoke(app, [command, *extra, "--out", "x"])
    assert is_one_line_error(res), res.output
    assert needle in res.output


@pytest.mark.parametrize(
    ("extra", "needle"),
    [
        (["--risk-calibration", "normal"], "--risk-calibration must be one of"),
        (["--risk-calibration", "gaussian"], "give --epsilon too"),
    ],
)
def test_bad_risk_calibration_one_line(extra, needle, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    res = runner.invoke(app, ["closed-loop", *extra, "--out", "x"])
    assert is_one_line_error(res), res.output
    assert needle in res.output


def test_bad_price_csv_names_the_row(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "p.csv").write_text("time,price\n0,0.1\n900,0.2\n2700,0.3\n")
    res = runner.invoke(app, ["closed-loop", "--prices", "p.csv", "--out", "x"])
    assert is_one_line_error(res), res.output
    assert "row 3" in res.output
    assert "gap" in res.output


def test_risk_term_with_a_baseline_is_refused(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    res = runner.invoke(
        app, ["closed-loop", "--controller", "pi", "--epsilon", "0.1", "--out", "x"]
    )
    assert is_one_line_error(res), res.output
    assert "needs a CCR controller" in res.output


def test_thermostat_on_a_price_csv_reports_its_cost(tmp_path):
    n = 96
    toy = (
        pd.date_range("2021-01-15", periods=2 * n, freq="15min")
        - pd.Timestamp("2021-01-01")
    ).total_seconds()
    price = [(-0.1 if (i // 16) % 2 else 0.3) for i in range(2 * n)]
    csv = tmp_path / "spot.csv"
    csv.write_text(
        "time,price\n"
        + "\n".join(f"{a:g},{b}" for a, b in zip(toy, price, strict=True))
        + "\n"
    )
    out = tmp_path / "t"
    res, r = thermostat_half_day(out, "--prices", str(csv))
    assert r["prices"] == "spot.csv"
    traj = pd.read_csv(out / "trajectories.csv")
    assert (traj["price"] < 0).any()
    bill = float((traj["power"] * traj["price"]).sum() * 0.25)
    assert r["energy_cost"] == pytest.approx(bill)
    assert "outside the band" in res.output


@pytest.mark.slow
def test_control_with_a_chance_constraint_and_the_risk_rule(tmp_path):
    from bayes_ccr.control.closed_loop import fit_default_model
    from bayes_ccr.data.weather import load_weather

    wx = load_weather("greensboro")
    model, _ = fit_default_model(
        wx, pd.Timestamp("2021-01-15"), 7.0, expert="poly", n_clusters=2, seed=0
    )
    path = model.save(tmp_path / "m")
    out = tmp_path / "plan"
    res = runner.invoke(
        app,
        [
            "control",
            "--model",
            str(path),
            "--horizon",
            "16",
            "--members",
            "16",
            "--forecast",
            "persistence",
            "--epsilon",
            "0.1",
            "--scenarios",
            "6",
            "--decision",
            "risk",
            "--out",
            str(out),
        ],
    )
    assert res.exit_code == 0, res.output
    plan = json.loads((out / "plan.json").read_text())
    assert plan["decision"] == "risk"
    assert plan["risk"]["epsilon"] == 0.1
    assert plan["risk"]["n_scenarios"] == 6
    assert 1 <= plan["decision_info"]["n_candidates"] <= 16
    assert len(plan["applied_first_control"]) == 1
