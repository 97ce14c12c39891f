"""``bayes-ccr calibrate`` on a model fitted by ``bayes-ccr fit`` (simulated data)."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from bayes_ccr.cli import app

runner = CliRunner()


def _one_line_error(res) -> bool:  # type: ignore[no-untyped-def]
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    return res.exit_code == 2 and len(lines) == 1 and lines[0].startswith("error:")


@pytest.fixture(scope="module")
def fitted(tmp_path_factory):  # type: ignore[no-untyped-def]
    """Fit on 4 January days; a later, separately simulated 2-day block to score."""
    tmp = tmp_path_factory.mktemp("cal_cli")
    train, test = tmp / "train.csv", tmp / "test.csv"
    for path, start, days, seed in (
        (train, "01-10", "4", "1"),
        (test, "01-16", "2", "2"),
    ):
        res = runner.invoke(
            app,
            [
                "simulate",
                "--days",
                days,
                "--start",
                start,
                "--seed",
                seed,
                "--out",
                str(path),
            ],
        )
        assert res.exit_code == 0, res.output
    model = tmp / "model"
    res = runner.invoke(
        app,
        [
            "fit",
            str(train),
            "--target",
            "internal_temperature",
            "--input",
            "ambient_temperature",
            "--input",
            "global_irradiance",
            "--control",
            "electrical_load",
            "--expert",
            "poly",
            "--clusters",
            "2",
            "--out",
            str(model),
        ],
    )
    assert res.exit_code == 0, res.output
    return tmp, model, test


def test_calibrate_writes_the_documented_report(fitted) -> None:  # type: ignore[no-untyped-def]
    tmp, model, test = fitted
    out = tmp / "report"
    res = runner.invoke(
        app,
        ["calibrate", "--model", str(model), "--data", str(test), "--out", str(out)],
    )
    assert res.exit_code == 0, res.output
    r = json.loads((out / "calibration.json").read_text())
    assert set(r["coverage"]) == {"0.5", "0.8", "0.9", "0.95"}
    assert all(0.0 <= v <= 1.0 for v in r["coverage"].values())
    for key in ("pit_pvalue", "crps", "interval_score", "pit_statistic", "n", "width"):
        assert key in r
    assert r["n"] == 192 - 9  # 2 days at 15 min, less the max lag (9 power lags)
    assert 0.0 <= r["pit_pvalue"] <= 1.0
    assert r["crps"] > 0
    for name in ("reliability.png", "pit.png", "calibration.md"):
        assert (out / name).stat().st_size > 0
    assert "| 0.9 |" in (out / "calibration.md").read_text()


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--model", "/no/model"], "not a model directory"),
        (["--target", "no_such_column"], "no_such_column"),
    ],
)
def test_calibrate_bad_input_is_one_line_and_status_2(fitted, args, needle) -> None:  # type: ignore[no-untyped-def]
    tmp, model, test = fitted
    base = {"--model": str(model), "--data": str(test), "--out": str(tmp / "x")}
    for i in range(0, len(args), 2):
        base[args[i]] = args[i + 1]
    res = runner.invoke(app, ["calibrate", *[t for kv in base.items() for t in kv]])
    assert _one_line_error(res), res.output
    assert needle in res.output


def test_calibrate_rejects_a_file_without_the_model_columns(fitted) -> None:  # type: ignore[no-untyped-def]
    tmp, model, _ = fitted
    bad = tmp / "bad.csv"
    bad.write_text("time,a,b\n2001-01-01 00:00,1,2\n2001-01-01 00:15,2,3\n")
    res = runner.invoke(
        app, ["calibrate", "--model", str(model), "--data", str(bad), "--out", str(tmp)]
    )
    assert _one_line_error(res), res.output


def test_calibrate_rejects_a_directory_that_is_not_a_model(fitted) -> None:  # type: ignore[no-untyped-def]
    tmp, _, test = fitted
    res = runner.invoke(
        app, ["calibrate", "--model", str(tmp), "--data", str(test), "--out", str(tmp)]
    )
    assert _one_line_error(res), res.output
    assert "dynamic.json" in res.output


def test_calibrate_has_help() -> None:
    res = runner.invoke(app, ["calibrate", "--help"])
    assert res.exit_code == 0
    for opt in ("--model", "--data", "--out", "--target", "--config"):
        assert opt in res.output
