"""`bayes-ccr control --compare`: other methods beside the plan, against NUTS."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from bayes_ccr.cli import app
from tests.cli_helpers import fit_plant_model, runner, simulate


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory) -> Path:
    """A poly-expert dynamic model (softmax gate) on the plant's columns."""
    root = tmp_path_factory.mktemp("compare")
    data = simulate(root / "data.csv", "3", "01-10")
    return fit_plant_model(data, root / "model")


def test_compare_writes_the_agreement(model_dir, tmp_path):
    out = tmp_path / "plan"
    res = runner.invoke(
        app,
        [
            "control", "--model", str(model_dir), "--start", "01-14",
            "--horizon", "8", "--blocking", "4", "--method", "lm_ies",
            "--members", "30", "--compare", "chees,nuts", "--draws", "30",
            "--chains", "8", "--forecast", "perfect", "--out", str(out),
        ],
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    agr = json.loads((out / "agreement.json").read_text())
    assert agr["reference"] == "nuts"
    assert [r["method"] for r in agr["rows"]] == ["nuts", "lm_ies", "chees"]
    assert (out / "agreement.png").read_bytes()[:4] == b"\x89PNG"
    assert "agreement with nuts" in res.output


@pytest.mark.parametrize(
    ("compare", "needle"),
    [("magic", "--compare: 'magic' is not a method"), ("lm_ies", "already the")],
)
def test_bad_compare_is_refused_first(compare, needle, tmp_path):
    res = runner.invoke(
        app, ["control", "--compare", compare, "--out", str(tmp_path / "x")]
    )
    assert res.exit_code == 2
    assert needle in res.output
    assert not (tmp_path / "x").exists()
