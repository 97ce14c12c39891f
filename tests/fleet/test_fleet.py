"""Fleet runs through the serial engine: fleet.json, failures, resume, the CLI."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
from typer.testing import CliRunner

from bayes_ccr.cli import app
from bayes_ccr.fleet import (
    FLEET_METRICS,
    FleetConfig,
    SerialEngine,
    draw_houses,
    run_fleet,
)
from bayes_ccr.fleet.results import read_finished

runner = CliRunner()


def _planted(houses):  # type: ignore[no-untyped-def]
    """House 1 gets a negative envelope resistance: its every run fails."""
    bad = replace(houses[1], building={**houses[1].building, "rea": -1.0})
    return [houses[0], bad, *houses[2:]]


def test_fleet_json_holds_the_per_controller_distributions(tmp_path, fast_config):
    houses = draw_houses(4, seed=5)
    fleet = run_fleet(houses, fast_config(), tmp_path, SerialEngine(), progress=False)
    saved = json.loads((tmp_path / "fleet.json").read_text())
    assert saved == json.loads(json.dumps(fleet))
    assert saved["format_version"] == 1
    assert (saved["n_tasks"], saved["n_run"], saved["n_failed"]) == (8, 8, 0)
    assert set(saved["controllers"]) == {"thermostat", "pi"}
    for name, entry in saved["controllers"].items():
        assert entry["n_houses"] == 4
        assert entry["n_failed"] == 0
        per_house = [
            json.loads(
                (tmp_path / "houses" / h.house_id / name / "results.json").read_text()
            )
            for h in houses
        ]
        for m in FLEET_METRICS:
            x = np.array([r[m] for r in per_house])
            assert entry[m]["mean"] == pytest.approx(x.mean(), rel=1e-12)
            for q in (10, 50, 90):
                assert entry[m][f"q{q}"] == pytest.approx(
                    np.quantile(x, q / 100), rel=1e-12
                )
        # houses differ, so do their numbers
        assert len({r["energy_kwh"] for r in per_house}) == 4
        # each run used its house's parameters
        for h, r in zip(houses, per_house, strict=True):
            assert r["config"]["building"] == pytest.approx(h.building)
            assert r["config"]["heat_pump"] == h.heat_pump
    assert [h["house_id"] for h in saved["houses"]] == [h.house_id for h in houses]
    eng = saved["engine"]
    assert eng["scheduler"] == "none"
    assert eng["tasks_run"] == 8
    assert eng["bytes_sent_mean"] > 0
    assert eng["bytes_returned_mean"] > 0
    assert (tmp_path / "report" / "index.html").is_file()
    assert (tmp_path / "report" / "fleet_distributions.png").is_file()
    assert json.loads((tmp_path / "houses.json").read_text())[2] == houses[2].to_dict()


def test_a_failing_house_is_retried_reported_and_the_others_kept(
    tmp_path, fast_config, counting_engine
):
    houses = _planted(draw_houses(4, seed=5))
    eng = counting_engine()
    fleet = run_fleet(houses, fast_config(), tmp_path, eng, progress=False)
    assert fleet["n_failed"] == 2
    assert [(f["house_id"], f["controller"]) for f in fleet["failures"]] == [
        ("h0001", "pi"),
        ("h0001", "thermostat"),
    ]
    for f in fleet["failures"]:
        assert f["attempts"] == 2
        assert "rea must be positive" in f["error"]
    assert eng.calls.count("h0001/thermostat") == 2  # retried once
    assert eng.calls.count("h0000/thermostat") == 1
    for h in ("h0000", "h0002", "h0003"):
        for c in ("thermostat", "pi"):
            assert (tmp_path / "houses" / h / c / "results.json").is_file()
    assert not (tmp_path / "houses" / "h0001").exists()
    assert fleet["controllers"]["pi"]["n_houses"] == 3
    assert fleet["controllers"]["pi"]["n_failed"] == 1
    row = next(h for h in fleet["houses"] if h["house_id"] == "h0001")
    assert row["results"] == {"thermostat": "failed", "pi": "failed"}
    page = (tmp_path / "report" / "index.html").read_text()
    assert "Failed tasks" in page
    assert "h0001" in page


def test_resume_skips_finished_houses_and_reruns_the_rest(
    tmp_path, fast_config, counting_engine, comparable
):
    houses = draw_houses(3, seed=5)
    cfg = fast_config(controllers=("thermostat",))
    run_fleet(houses, cfg, tmp_path, SerialEngine(), progress=False)
    before = comparable(tmp_path)
    done = tmp_path / "houses" / "h0000" / "thermostat" / "results.json"
    mtime = done.stat().st_mtime_ns
    (tmp_path / "houses" / "h0002" / "thermostat" / "results.json").unlink()

    eng = counting_engine()
    fleet = run_fleet(houses, cfg, tmp_path, eng, progress=False)
    assert eng.calls == ["h0002/thermostat"]
    assert (fleet["n_resumed"], fleet["n_run"]) == (2, 1)
    assert done.stat().st_mtime_ns == mtime
    assert comparable(tmp_path) == before  # the rerun house gives the same numbers
    assert fleet["controllers"]["thermostat"]["n_houses"] == 3

    # Other options: the written results are not this run's, so every house reruns.
    eng = counting_engine()
    other = replace(cfg, days=0.125)
    fleet = run_fleet(houses, other, tmp_path, eng, progress=False)
    assert len(eng.calls) == 3
    assert fleet["n_replaced"] == 3
    # --no-resume reruns everything
    eng = counting_engine()
    run_fleet(houses, other, tmp_path, eng, resume=False, progress=False)
    assert len(eng.calls) == 3


@pytest.mark.parametrize(
    ("content", "says"),
    [
        ({"run_info": ["not", "an", "object"]}, "run_info is a JSON list"),
        ({"run_info": {}, "energy_kwh": "12"}, "energy_kwh is '12', not a number"),
        ([1, 2], "holds a JSON list, not an object"),
    ],
)
def test_a_resume_from_python_names_the_file_and_key_it_cannot_read(
    tmp_path, content, says
):
    path = tmp_path / "results.json"
    path.write_text(json.dumps(content))
    with pytest.raises(ValueError, match=rf"{path}.*\({says}"):
        read_finished(path, {"house": "h0000"})
    path.write_text("{not json")  # unreadable: the task is run again
    assert read_finished(path, {"house": "h0000"}) is None
    path.write_text(json.dumps({"run_info": {"task": {"house": "h0001"}}}))
    assert read_finished(path, {"house": "h0000"}) is None  # another task


def test_fleet_config_rejects_bad_options(fast_config):
    with pytest.raises(ValueError, match=r"unknown controller.*'mpc'"):
        fast_config(controllers=("thermostat", "mpc"))
    with pytest.raises(ValueError, match="given twice: pi"):
        fast_config(controllers=("pi", "pi"))
    with pytest.raises(ValueError, match=r"unknown closed-loop option.*horizn"):
        fast_config(loop={"horizn": 4})
    with pytest.raises(ValueError, match=r"method settings for controller.*ccr-ies"):
        fast_config(method_settings={"ccr-ies": {"n_members": 10}})
    with pytest.raises(ValueError, match="forecast must be"):
        fast_config(loop={"forecast": "crystal-ball"})
    with pytest.raises(ValueError, match="days must be positive"):
        FleetConfig(days=0)


def _cli(tmp_path, *args):  # type: ignore[no-untyped-def]
    base = ["fleet", "--scheduler", "none", "--start", "01-20", "--days", "0.25"]
    base += ["--horizon", "16", "--no-progress", "--out", str(tmp_path / "out")]
    return runner.invoke(app, [*base, *args])


def test_cli_writes_fleet_json_and_exit_status_counts_failures(tmp_path):
    res = _cli(
        tmp_path, "--houses", "2", "--controller", "thermostat,pi", "--seed", "5"
    )
    assert res.exit_code == 0, res.output
    fleet = json.loads((tmp_path / "out" / "fleet.json").read_text())
    assert fleet["n_tasks"] == 4
    assert fleet["config"]["seed"] == 5
    assert "thermostat" in res.output
    assert "K·h mean" in res.output
    # the same two houses again from the written houses.json, one made invalid
    houses = json.loads((tmp_path / "out" / "houses.json").read_text())
    houses[0]["building"]["ce"] = 0.0
    path = tmp_path / "houses.json"
    path.write_text(json.dumps(houses))
    res = runner.invoke(
        app,
        [
            "fleet",
            "--scheduler",
            "none",
            "--start",
            "01-20",
            "--days",
            "0.25",
            "--horizon",
            "16",
            "--no-progress",
            "--seed",
            "5",
            "--houses-file",
            str(path),
            "--controller",
            "thermostat",
            "--controller",
            "pi",
            "--out",
            str(tmp_path / "out2"),
        ],
    )
    assert res.exit_code == 2, res.output  # two failed tasks
    assert "FAILED h0000/thermostat after 2 attempts" in res.output
    assert "ce must be positive" in res.output
    fleet = json.loads((tmp_path / "out2" / "fleet.json").read_text())
    assert fleet["n_failed"] == 2
    assert fleet["controllers"]["pi"]["n_houses"] == 1
    # house h0001 has the same numbers as in the first run: seeded by index
    first = json.loads((tmp_path / "out/houses/h0001/pi/results.json").read_text())
    second = json.loads((tmp_path / "out2/houses/h0001/pi/results.json").read_text())
    assert first["energy_kwh"] == second["energy_kwh"]


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--houses", "2", "--scheduler", "lokal"], "--scheduler must be local, none"),
        (["--houses", "0"], "--houses must be a positive"),
        ([], "exactly one of --houses N and --houses-file"),
        (["--houses", "2", "--controller", "mpc"], "unknown controller"),
        (["--houses", "2", "--workers", "2"], "--workers 2 needs a cluster"),
        (
            ["--houses", "2", "--start", "12-31", "--days", "3"],
            "outside the weather year",
        ),
        (["--houses", "2", "--weather", "atlantis"], "atlantis"),
        (["--houses", "2", "--start", "1-2x"], "MM-DD"),
    ],
)
def test_cli_bad_options_give_a_clear_error(tmp_path, args, message):
    res = _cli(tmp_path, *args)
    assert res.exit_code == 2
    assert message in res.output
    assert not (tmp_path / "out" / "fleet.json").exists()


def test_cli_help_names_the_options():
    res = runner.invoke(app, ["fleet", "--help"])
    assert res.exit_code == 0
    for opt in (
        "--houses",
        "--scheduler",
        "--workers",
        "--seed",
        "--resume",
        "--config",
    ):
        assert opt in res.output
