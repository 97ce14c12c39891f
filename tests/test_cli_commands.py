"""The CLI: fit -> saved model reused by closed-loop; --config; one-line errors."""

from __future__ import annotations

import json

import pytest

from bayes_ccr.cli import app
from tests.cli_helpers import (
    SHORT_NAMES,
    fit_plant_model,
    is_one_line_error,
    runner,
    simulate,
    thermostat_half_day,
)


@pytest.mark.slow
def test_fit_then_closed_loop_reuses_the_model(tmp_path):
    data = simulate(tmp_path / "data.csv", "7", "01-10")
    model = fit_plant_model(
        data,
        tmp_path / "model",
        **SHORT_NAMES,
    )
    assert (model / "dynamic.json").exists()
    cfg = tmp_path / "run.toml"
    cfg.write_text(
        '[closed-loop]\ncontroller = "ccr-ies"\nstart = "01-20"\ndays = 0.1\n'
        'horizon = 16\nmembers = 30\nmax_iter = 3\nforecast = "perfect"\n'
    )
    out = tmp_path / "run"
    res = runner.invoke(
        app,
        ["closed-loop", "--config", str(cfg), "--model", str(model), "--out", str(out)],
    )
    assert res.exit_code == 0, res.output
    results = json.loads((out / "results.json").read_text())
    assert results["controller"] == "ccr-ies"
    assert results["n_steps"] == 10
    assert results["config"]["horizon"] == 16
    assert results["fit"] == {"fitted_here": False}
    assert (out / "trajectories.csv").exists()


def test_closed_loop_thermostat_writes_results(tmp_path):
    _, r = thermostat_half_day(tmp_path / "t")
    for key in (
        "discomfort_kh",
        "discomfort_mse",
        "energy_kwh",
        "energy_cost",
        "total_cost",
        "coverage_90",
        "step_time_median_s",
        "n_steps",
    ):
        assert key in r
    assert r["coverage_90"] is None
    assert r["n_steps"] == 48


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (
            ["closed-loop", "--controller", "magic", "--out", "x"],
            "--controller must be one of",
        ),
        (
            [
                "closed-loop",
                "--controller",
                "pi",
                "--start",
                "12-30",
                "--days",
                "5",
                "--out",
                "x",
            ],
            "outside the weather year",
        ),
        (
            [
                "closed-loop",
                "--controller",
                "ccr-ies",
                "--model",
                "/no/model",
                "--out",
                "x",
            ],
            "no dynamic.json",
        ),
        (["control", "--method", "magic", "--out", "x"], "--method must be one of"),
        (["control", "--hour", "25", "--out", "x"], "--hour must lie in"),
        (["fit", "/no/file.csv", "--target", "y", "--out", "x"], "no such file"),
        (["forecast", "--model", "magic", "--out", "x.csv"], "--model must be one of"),
    ],
)
def test_bad_input_gives_one_line_and_status_2(args, needle, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    res = runner.invoke(app, args)
    assert is_one_line_error(res), res.output
    assert needle in res.output


def test_config_with_unknown_key_is_rejected(tmp_path):
    cfg = tmp_path / "bad.toml"
    cfg.write_text("[closed-loop]\nmembrs = 3\n")
    res = runner.invoke(
        app, ["closed-loop", "--config", str(cfg), "--out", str(tmp_path)]
    )
    assert res.exit_code == 2
    assert "unknown option(s) membrs" in res.output


def test_every_command_has_help():
    for cmd in (
        "simulate",
        "fit",
        "forecast",
        "control",
        "closed-loop",
        "demo",
        "report",
        "calibrate",
    ):
        res = runner.invoke(app, [cmd, "--help"])
        assert res.exit_code == 0
        assert "--config" in res.output or cmd in ("simulate", "report")


def test_report_from_closed_loop_runs(tmp_path):
    runs = []
    for name in ("thermostat", "pi"):
        out = tmp_path / name
        res = runner.invoke(
            app,
            ["closed-loop", "--controller", name, "--days", "0.25", "--out", str(out)],
        )
        assert res.exit_code == 0, res.output
        runs.append(str(out))
    rep = tmp_path / "rep"
    res = runner.invoke(app, ["report", *runs, "--out", str(rep)])
    assert res.exit_code == 0, res.output
    page = (rep / "index.html").read_text()
    assert "thermostat" in page
    assert "closed_loop.png" in page
    kpis = json.loads((rep / "kpis.json").read_text())
    assert set(kpis) == {"thermostat", "pi"}
    res = runner.invoke(app, ["report", str(tmp_path / "nothing"), "--out", str(rep)])
    assert is_one_line_error(res)


def test_outputs_get_the_mode_of_a_new_file(tmp_path):
    """Staged outputs are renamed into place with 0666 less the umask, not
    mkstemp's 0600 (a report others could not read)."""
    import os

    from bayes_ccr.commands.common import write_json

    old = os.umask(0o022)
    try:
        out = write_json(tmp_path / "a.json", {"x": 1})
    finally:
        os.umask(old)
    assert out.stat().st_mode & 0o777 == 0o644


def test_loop_commands_and_the_experiment_share_one_per_step_setting():
    """closed-loop, fleet and experiments.closed_loop_weeks plan each step with
    control.methods.LOOP_SETTINGS (the README's closed-loop rows), and the
    sampler options override it; the one-plan `control` keeps its own."""
    from bayes_ccr.commands.fleet import _method_settings
    from bayes_ccr.commands.planning import method_settings
    from bayes_ccr.control.methods import LOOP_SETTINGS, SAMPLER_DEFAULTS
    from experiments.closed_loop_weeks import SETTINGS

    kw = {"members": 100, "draws": None, "chains": None, "max_iter": 10}
    fleet = _method_settings(tuple(SETTINGS), 100, 10, None, None)
    for controller, expected in SETTINGS.items():
        assert fleet[controller] == expected
    chees = method_settings("chees", per_step=True, **kw)
    assert chees == LOOP_SETTINGS["chees"] != SAMPLER_DEFAULTS["chees"]
    assert method_settings("chees", **kw) == SAMPLER_DEFAULTS["chees"]
    given = method_settings("chees", per_step=True, **{**kw, "draws": 20, "chains": 8})
    assert given == {"n_chains": 8, "n_warmup": 20, "n_draws": 20}
    # One plan: ChEES stops on its own rule unless the user fixes the draws.
    assert SAMPLER_DEFAULTS["chees"]["stop_rhat"] == 1.01
    fixed = method_settings("chees", **{**kw, "draws": 20})
    assert fixed == {"n_chains": 16, "n_warmup": 20, "n_draws": 20}


def test_step_sampler_help_names_the_loop_settings():
    """closed-loop and fleet share one --draws/--chains (commands.options), and
    its help states the per-step defaults LOOP_SETTINGS really has."""
    import typing

    from bayes_ccr.commands.options import StepChains, StepDraws
    from bayes_ccr.control.methods import LOOP_SETTINGS

    c, n = LOOP_SETTINGS["chees"], LOOP_SETTINGS["nuts"]
    draws_help = typing.get_args(StepDraws)[1].help
    chains_help = typing.get_args(StepChains)[1].help
    assert f"{c['n_warmup']} + {c['n_draws']}" in draws_help
    assert f"{n['n_warmup']} + {n['n_draws']}" in draws_help
    assert f"ccr-chees {c['n_chains']}" in chains_help
    assert f"ccr-nuts {n['n_chains']}" in chains_help
