"""``bayes-ccr calibrate`` on a model fitted by ``bayes-ccr fit`` (simulated data)."""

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
)


@pytest.fixture(scope="module")
def fitted(tmp_path_factory):  # type: ignore[no-untyped-def]
    """Fit on 4 January days; a later, separately simulated 2-day block to score."""
    tmp = tmp_path_factory.mktemp("cal_cli")
    train, test = tmp / "train.csv", tmp / "test.csv"
    simulate(train, "4", "01-10", "--seed", "1")
    simulate(test, "2", "01-16", "--seed", "2")
    model = fit_plant_model(
        train,
        tmp / "model",
        **SHORT_NAMES,
    )
    return tmp, model, test


def _calibrate(model, data, out, *extra):  # type: ignore[no-untyped-def]
    """``bayes-ccr calibrate --model MODEL --data DATA --out OUT EXTRA...``."""
    args = ["calibrate", "--model", str(model), "--data", str(data), "--out", str(out)]
    return runner.invoke(app, [*args, *extra])


def test_calibrate_writes_the_documented_report(fitted) -> None:  # type: ignore[no-untyped-def]
    tmp, model, test = fitted
    out = tmp / "report"
    res = _calibrate(model, test, out)
    assert res.exit_code == 0, res.output
    r = json.loads((out / "calibration.json").read_text())
    assert set(r["coverage"]) == {"0.5", "0.8", "0.9", "0.95"}
    cov = [r["coverage"][k] for k in ("0.5", "0.8", "0.9", "0.95")]
    assert cov == sorted(cov)  # nested intervals cover more at higher levels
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
    assert is_one_line_error(res), res.output
    assert needle in res.output


def test_calibrate_rejects_a_file_without_the_model_columns(fitted) -> None:  # type: ignore[no-untyped-def]
    tmp, model, _ = fitted
    bad = tmp / "bad.csv"
    bad.write_text("time,a,b\n2001-01-01 00:00,1,2\n2001-01-01 00:15,2,3\n")
    res = _calibrate(model, bad, tmp)
    assert is_one_line_error(res), res.output


def test_calibrate_rejects_a_directory_that_is_not_a_model(fitted) -> None:  # type: ignore[no-untyped-def]
    tmp, _, test = fitted
    res = _calibrate(tmp, test, tmp)
    assert is_one_line_error(res), res.output
    assert "dynamic.json" in res.output


def test_calibrate_has_help() -> None:
    res = runner.invoke(app, ["calibrate", "--help"])
    assert res.exit_code == 0
    for opt in (
        "--model",
        "--data",
        "--out",
        "--target",
        "--config",
        "--recalibrate",
        "--calibration-fraction",
    ):
        assert opt in res.output


@pytest.mark.parametrize("method", ["conformal", "mondrian"])
def test_calibrate_recalibrate_keeps_the_schema_and_reports_before(
    fitted, method
) -> None:  # type: ignore[no-untyped-def]
    """183 scored rows: the first 92 recalibrate, 9 (max lag) are skipped, the
    last 82 are scored, before (the model's own) and after."""
    import numpy as np

    from bayes_ccr.calibration import calibration_summary, interval_summary
    from bayes_ccr.control.lags import make_lagged
    from bayes_ccr.control.model import DynamicModel
    from bayes_ccr.data import load_csv

    tmp, model, test = fitted
    out = tmp / f"recal_{method}"
    res = _calibrate(model, test, out, "--recalibrate", method)
    assert res.exit_code == 0, res.output
    assert f"after {method} recalibration" in res.output
    r = json.loads((out / "calibration.json").read_text())
    assert set(r["coverage"]) == {"0.5", "0.8", "0.9", "0.95"}
    for key in ("pit_pvalue", "crps", "interval_score"):
        assert np.isfinite(r[key])
    rc = r["recalibration"]
    assert (rc["method"], rc["n_calibration"], rc["n_gap"]) == (method, 92, 9)
    assert r["n"] == rc["before"]["n"] == 183 - 92 - 9
    # A conformal variance factor: PIT and CRPS are the recalibrated mixture's.
    assert "scores_of" not in r
    assert "Before recalibration" in (out / "calibration.md").read_text()
    # The same numbers, recomputed here from the saved model and the file.
    dyn = DynamicModel.load(model)
    spec = dyn.spec
    ds = load_csv(
        test,
        target=spec.target,
        inputs=list(spec.exogenous),
        controls=list(spec.controls),
    )
    X, y, _ = make_lagged(ds.frame, spec)
    est = dyn.estimator.set_params(calibration=method)
    est.recalibrate(X[:92], y[:92])
    d = est.predict_dist(X[101:])
    want = interval_summary(y[101:], {lv: d.interval(lv) for lv in (0.5, 0.8, 0.9)})
    for k in ("0.5", "0.8", "0.9"):
        assert r["coverage"][k] == pytest.approx(want["coverage"][k])
        assert r["width"][k] == pytest.approx(want["width"][k])
    base = calibration_summary(y[101:], est.predict_dist(X[101:], calibrated=False))
    assert rc["before"]["coverage"] == pytest.approx(base["coverage"])
    assert rc["before"]["crps"] == pytest.approx(base["crps"])


def test_calibrate_uses_a_saved_recalibration(fitted, tmp_path) -> None:  # type: ignore[no-untyped-def]
    from bayes_ccr.control.lags import make_lagged
    from bayes_ccr.control.model import DynamicModel
    from bayes_ccr.data import load_csv

    _, model, test = fitted
    dyn = DynamicModel.load(model)
    spec = dyn.spec
    ds = load_csv(
        test,
        target=spec.target,
        inputs=list(spec.exogenous),
        controls=list(spec.controls),
    )
    X, y, _ = make_lagged(ds.frame, spec)
    dyn.estimator.set_params(calibration="mondrian").recalibrate(X[:60], y[:60])
    saved = dyn.save(tmp_path / "recal_model")
    out = tmp_path / "report"
    res = _calibrate(saved, test, out)
    assert res.exit_code == 0, res.output
    r = json.loads((out / "calibration.json").read_text())
    assert r["recalibration"] == {
        "method": "mondrian",
        "from_model": True,
        "n_calibration": 60,
    }


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--recalibrate", "platt"], "--recalibrate must be one of"),
        (["--calibration-fraction", "0.3"], "needs --recalibrate"),
        (["--recalibrate", "conformal", "--calibration-fraction", "1.5"], "(0, 1)"),
        (["--recalibrate", "conformal", "--calibration-fraction", "0.9"], "to score"),
    ],
)
def test_calibrate_bad_recalibration_options(fitted, args, needle) -> None:  # type: ignore[no-untyped-def]
    tmp, model, test = fitted
    res = _calibrate(model, test, tmp / "bad", *args)
    assert is_one_line_error(res), res.output
    assert needle in res.output
