"""The scenario campaign: task layout, summary statistics, and a --quick run."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from experiments import risk_campaign as rc
from experiments import risk_scoring as rs


def test_tasks_cover_sites_windows_slices_houses_with_mismatched_models():
    tasks = rc.make_tasks(n_houses=3, n_slices=2, seed=0, settings=rc.QUICK)
    assert len(tasks) == 2 * 2 * 2 * 3
    assert {t.site for t in tasks} == set(rc.SITES)
    assert {t.window for t in tasks} == set(rc.WINDOWS)
    for t in tasks:
        assert t.model_house.house_id != t.house.house_id  # another house's model
    assert len({t.seed for t in tasks}) == len(tasks)
    ids = [t.identity() for t in tasks]
    assert ids == [
        t.identity()
        for t in rc.make_tasks(n_houses=3, n_slices=2, seed=0, settings=rc.QUICK)
    ]
    with pytest.raises(ValueError, match="at least 2 houses"):
        rc.make_tasks(n_houses=1, n_slices=1, seed=0, settings=rc.QUICK)


def _run(kh, kwh, cost, viol, n=192, n_eff=100.0, eps=None):
    return {
        "discomfort_kh": kh,
        "energy_kwh": kwh,
        "energy_cost": cost,
        "total_cost": cost + kh,
        "n_plan_failures": 0,
        "n_steps": n,
        "epsilon": eps,
        "violation": {"n_steps": n, "n_violations": viol, "n_eff": n_eff},
    }


def test_summary_distributions_pooled_violation_and_targets():
    labels = ["thermostat", "ccr-mean", "ccr-risk-0.05"]
    results = [
        {
            "runs": {
                "thermostat": _run(1.0 + i, 20.0, 5.0, 20),
                "ccr-mean": _run(0.5 * i, 19.0, 4.8, 10),
                "ccr-risk-0.05": _run(0.1 * i, 19.2, 4.2, 10, eps=0.05),
            }
        }
        for i in range(10)
    ]
    s = rs.summarize(results, labels)
    kh = s["controllers"]["ccr-mean"]["discomfort_kh"]
    a = 0.5 * np.arange(10)
    assert kh["median"] == pytest.approx(np.median(a))
    assert kh["q90"] == pytest.approx(np.quantile(a, 0.9))
    assert kh["mean"] == pytest.approx(a.mean())
    v = s["controllers"]["ccr-risk-0.05"]["violation"]
    assert v["frequency"] == pytest.approx(100 / 1920)
    assert v["n_eff"] == pytest.approx(1000.0)  # independent house-windows add up
    assert v["tolerance"] == pytest.approx(max(0.02, 2 * math.sqrt(0.05 * 0.95 / 1000)))
    assert v["calibrated"] == 1.0
    met = {t["target"]: t["met"] for t in s["targets"]}
    assert met["ccr-risk-0.05 90th-pct K·h <= 0.5 x ccr-mean's"] is True
    assert met["ccr-risk-0.05 mean energy <= 1.03 x ccr-mean's"] is True
    name = (
        "ccr-risk-0.05 mean energy cost >= 10 % below the thermostat's "
        "at no more mean K·h"
    )
    assert met[name] is True
    md = rs.markdown(s, labels)
    assert "| ccr-risk-0.05 |" in md
    assert md.count("| yes |") == sum(met.values())
    # negative control: a controller leaving the band 3 times too often
    bad = [{"runs": {"ccr-risk-0.05": _run(0, 1, 1, 30, eps=0.05)}} for _ in range(10)]
    vb = rs.summarize(bad, ["ccr-risk-0.05"])["controllers"]["ccr-risk-0.05"]
    assert vb["violation"]["calibrated"] == 0.0


@pytest.mark.slow
def test_quick_campaign_writes_its_outputs(tmp_path):
    from bayes_ccr.data.errors import DataError
    from bayes_ccr.plant.prices import boptest_prices_path

    try:
        boptest_prices_path()
        prices = []
    except DataError:
        csv = tmp_path / "flat.csv"  # a year of hourly prices instead
        hours = range(365 * 24)
        csv.write_text("time,price\n" + "\n".join(f"{3600 * h},0.25" for h in hours))
        prices = ["--prices", str(csv)]
    out = tmp_path / "rc"
    status = rc.main(["--quick", "--out", str(out), *prices])
    assert status == 0
    summary = json.loads((out / "summary.json").read_text())
    labels = rc.QUICK.labels()
    assert list(summary["controllers"]) == labels
    for lab in labels:
        row = summary["controllers"][lab]
        assert row["n_house_windows"] == 1
        # the quick model (one GP on a week of data) plans every step: the risk
        # controllers are exercised, not their fallback
        assert row["n_plan_failures"] == 0, lab
        assert row["discomfort_kh"]["median"] is not None
    task = json.loads((out / "tasks" / "0000.json").read_text())
    for e in rs.EPSILONS:  # the lead-error correction came into force
        assert max(task["runs"][rs.risk_label(e)]["steps"]["corrected"]) >= 1
    for e in rs.EPSILONS:
        assert summary["controllers"][rs.risk_label(e)]["violation"]["epsilon"] == e
    for name in ("kpi_distributions.png", "calibration.png", "summary.md"):
        assert (out / name).stat().st_size > 0
    assert len(list((out / "tasks").glob("*.json"))) == 1
    # a rerun resumes: nothing is run again
    before = (out / "tasks" / "0000.json").stat().st_mtime_ns
    assert rc.main(["--quick", "--out", str(out), *prices]) == 0
    assert (out / "tasks" / "0000.json").stat().st_mtime_ns == before


def test_promise_summary_pools_promise_against_the_room():
    from tests.seeds import seeded

    rng = np.random.default_rng(seeded(3))
    eps, n = 0.05, 4000

    def run(shift):
        # promise p per step; the room is too cold with probability p + shift
        p = np.where(rng.random(n) < 0.5, eps, 0.001)
        cold = rng.random(n) < np.clip(p + shift, 0, 1)
        room = np.where(cold, 19.0, 21.0)
        return {
            "steps": {
                "room": room.tolist(),
                "lower": [20.0] * n,
                "upper": [24.0] * n,
                "p_cold": [float("nan"), *p[1:].tolist()],
            },
            "violation": {"n_steps": n, "n_eff": float(n)},
        }

    rel = rs.reliability([run(0.0)])
    assert sum(b["n"] for b in rel) == n - 1
    for b in rel:  # each bin's realised frequency matches its promise
        assert abs(b["realised"] - b["promised"]) <= 2 * b["tolerance"]
    shifted = rs.reliability([run(0.05)])
    assert any(abs(b["realised"] - b["promised"]) > 2 * b["tolerance"] for b in shifted)
    good = rs.promise_summary([run(0.0)], eps)
    assert good["n_steps"] == n - 1  # the first step had no plan
    assert good["binding_fraction"] == pytest.approx(0.5, abs=0.05)
    assert good["promised_binding"] == pytest.approx(eps)
    assert good["calibrated_binding"] == 1.0
    assert abs(good["realised"] - good["promised"]) < 4 * math.sqrt(eps / n)
    # negative control: a room too cold 5 points more often than promised
    bad = rs.promise_summary([run(0.05)], eps)
    assert bad["calibrated_binding"] == 0.0
    assert rs.promise_summary([run(0.0)], None) is None
    assert rs.promise_summary([{"violation": {}}], eps) is None


def test_promise_figure(tmp_path):
    labels = rc.CampaignSettings().labels()
    n = 200
    steps = {
        "room": [21.0] * n,
        "lower": [20.0] * n,
        "upper": [24.0] * n,
        "p_cold": [0.01] * n,
    }
    runs = {
        lab: _run(0.1, 20.0, 5.0, 4, n=n, eps=float(lab.split("-")[-1]))
        | {
            "steps": steps,
            "violation_cold": {"n_steps": n, "n_violations": 0, "n_eff": 100.0},
        }
        if lab.startswith("ccr-risk")
        else _run(1.0, 20.0, 5.0, 4, n=n)
        for lab in labels
    }
    results = [{"runs": runs}]
    s = rs.summarize(results, labels)
    path = rs.plot_promise(s, results, rs.EPSILONS, tmp_path / "promise.png")
    assert path.stat().st_size > 1000


def test_promise_summary_scores_the_conformal_steps_apart():
    """Steps under the fallback (code 1) are miscalibrated, those under the
    conformal margins (code 2) are not: the conformal subset says so, the pool
    of all steps does not (its negative control)."""
    from tests.seeds import seeded

    rng = np.random.default_rng(seeded(4))
    eps, n = 0.05, 6000
    mode = np.where(np.arange(n) < n // 2, 1, 2)
    p = np.full(n, eps)
    cold = rng.random(n) < np.where(mode == 1, 0.2, eps)
    run = {
        "steps": {
            "room": np.where(cold, 19.0, 21.0).tolist(),
            "lower": [20.0] * n,
            "upper": [24.0] * n,
            "p_cold": p.tolist(),
            "corrected": mode.astype(float).tolist(),
        },
        "violation": {"n_steps": n, "n_eff": float(n)},
    }
    out = rs.promise_summary([run], eps)
    assert out["calibrated_binding"] == 0.0
    conf = out["conformal"]
    assert conf["n_steps"] == n - n // 2
    assert conf["calibrated_binding"] == 1.0
    # steps recorded before the conformal codes existed (0/1) have no subset
    old = run | {"steps": run["steps"] | {"corrected": [1.0] * n}}
    assert "conformal" not in rs.promise_summary([old], eps)
    rows = [t["target"] for t in rs.targets({"ccr-risk-0.05": {"promise": out}})]
    assert any("(conformal)" in r for r in rows)


def test_replay_keeps_the_calibrators_state(tmp_path):
    """--replay reruns one risk controller and writes its per-lead errors.

    On the quick window (6 h) only the Gaussian correction comes into force;
    the rows' content was checked against the loop's own numbers on the
    campaign's windows.
    """
    from bayes_ccr.data.errors import DataError
    from bayes_ccr.plant.prices import boptest_prices_path

    try:
        boptest_prices_path()
        prices = []
    except DataError:
        csv = tmp_path / "flat.csv"
        hours = range(365 * 24)
        csv.write_text("time,price\n" + "\n".join(f"{3600 * h},0.25" for h in hours))
        prices = ["--prices", str(csv)]
    args = ["--quick", "--out", str(tmp_path), *prices, "--replay", "0"]
    assert rc.main([*args, "--replay-epsilon", "0.05"]) == 0
    rep = json.loads((tmp_path / "replay_0000_0.05.json").read_text())
    n = len(rep["z"])
    assert n > 0  # the risk plans ran, so errors were measured
    assert rep["epsilon"] == 0.05
    assert math.isfinite(rep["discomfort_kh"])
    assert all(len(rep[c]) == n for c in ("k0", "lead", "room", "z_room", "mode"))
    # z is the measured error standardised as the margins use it
    sd = np.sqrt(np.asarray(rep["var"]) + np.asarray(rep["extra"]) + 1e-12)
    e = np.asarray(rep["y"]) - np.asarray(rep["mean"]) - np.asarray(rep["bias"])
    np.testing.assert_allclose(rep["z"], e / sd)
    assert set(np.asarray(rep["lead"]).astype(int)) <= set(range(1, 9))
    with pytest.raises(SystemExit):
        rc.main([*args, "--replay-epsilon", "0.3"])
    assert not (tmp_path / "tasks").exists() or not list((tmp_path / "tasks").iterdir())
