"""``bayes-ccr data inspect``: the parsed schema, and a one-line reason on bad files."""

from __future__ import annotations

import json

from typer.testing import CliRunner

from bayes_ccr.cli import app

runner = CliRunner()


def test_inspect_gshp_lists_13_inputs_and_target(gshp_path):
    res = runner.invoke(app, ["data", "inspect", str(gshp_path), "--json"])
    assert res.exit_code == 0, res.output
    info = json.loads(res.output)
    roles = [c["role"] for c in info["columns"]]
    assert roles.count("input") == 13
    assert roles.count("target") == 1
    target = info["columns"][-1]
    assert target["name"] == "THERMAL ZONE: BOX:Zone Mean Air Temperature [C](Daily)"
    assert target["unit"] == "C"
    assert info["n_rows"] == 730


def test_inspect_table_shows_units(gshp_path):
    res = runner.invoke(app, ["data", "inspect", str(gshp_path)])
    assert res.exit_code == 0
    assert "Environment:Site Wind Speed [m/s](Daily)" in res.output
    assert "13 inputs, 0 controls" in res.output


def test_inspect_bad_file_exits_nonzero_with_one_line(tmp_path):
    p = tmp_path / "bad.csv"
    p.write_text("time,a,y\n2021-01-01,1,x\n2021-01-02,2,3\n")
    res = runner.invoke(app, ["data", "inspect", str(p)])
    assert res.exit_code == 2
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert len(lines) == 1
    assert lines[0].startswith("error:")
    assert "'y'" in lines[0]
    assert "row 1" in lines[0]


def test_inspect_missing_file():
    res = runner.invoke(app, ["data", "inspect", "/no/such/file.csv"])
    assert res.exit_code == 2
    assert "no such file" in res.output
