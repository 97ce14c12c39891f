"""The dask engine on a 2-worker LocalCluster: same numbers as serial, faults, SBC.

One cluster for the module (starting one costs seconds).
"""

from __future__ import annotations

import functools
import json
import os
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("dask.distributed")

import cloudpickle

from bayes_ccr.fleet import (
    DaskEngine,
    FleetConfig,
    SerialEngine,
    draw_houses,
    make_engine,
    run_fleet,
    spawn_seeds,
)

# Functions of this test module run on the workers, which cannot import it.
cloudpickle.register_pickle_by_value(sys.modules[__name__])


@pytest.fixture(scope="module")
def local2():
    eng = make_engine("local", 2)
    yield eng
    eng.close()


def test_local_cluster_gives_the_serial_numbers(
    tmp_path, local2, fast_config, comparable
):
    assert isinstance(local2, DaskEngine)
    assert local2.n_workers == 2
    houses = draw_houses(4, seed=5)
    cfg = fast_config()
    serial = run_fleet(houses, cfg, tmp_path / "none", SerialEngine(), progress=False)
    dask = run_fleet(houses, cfg, tmp_path / "local", local2, progress=False)
    a, b = comparable(tmp_path / "none"), comparable(tmp_path / "local")
    assert len(a) == 8
    assert a == b
    assert serial["controllers"] == dask["controllers"]
    assert dask["engine"]["scheduler"] == "local"
    assert dask["engine"]["n_workers"] == 2
    # not trivially equal: the houses' numbers differ from each other
    assert len({v[0]["energy_kwh"] for v in a.values()}) == 8


def test_a_tiny_ccr_run_is_the_same_on_a_worker(tmp_path, local2, comparable):
    cfg = FleetConfig(
        start="01-20",
        days=1 / 24,
        controllers=("ccr-ies",),
        seed=2,
        loop={
            "horizon": 8,
            "blocking": 4,
            "train_days": 2.0,
            "forecast": "perfect",
            "expert": "poly",
            "n_clusters": 1,
        },
        method_settings={"ccr-ies": {"n_members": 12, "max_iter": 2}},
    )
    houses = draw_houses(1, seed=2)
    run_fleet(
        houses, cfg, tmp_path / "none", SerialEngine(), progress=False, report=False
    )
    run_fleet(houses, cfg, tmp_path / "local", local2, progress=False, report=False)
    a, b = comparable(tmp_path / "none"), comparable(tmp_path / "local")
    assert a == b
    ((res, _),) = a.values()
    assert res["fit"]["fitted_here"]
    assert res["n_steps"] == 4


def test_a_failing_house_on_the_cluster_is_retried_and_reported(
    tmp_path, local2, fast_config
):
    houses = draw_houses(4, seed=5)
    houses[2] = replace(houses[2], building={**houses[2].building, "window_area": -3.0})
    fleet = run_fleet(
        houses, fast_config(controllers=("pi",)), tmp_path, local2, progress=False
    )
    assert fleet["n_failed"] == 1
    (f,) = fleet["failures"]
    assert (f["house_id"], f["controller"], f["attempts"]) == ("h0002", "pi", 2)
    assert "window_area must be >= 0" in f["error"]
    assert fleet["controllers"]["pi"]["n_houses"] == 3
    assert fleet["engine"]["attempts"] == 5  # 3 + 2 for the failing house
    for h in ("h0000", "h0001", "h0003"):
        assert (tmp_path / "houses" / h / "pi" / "results.json").is_file()


def _die_once(marker: str, x: int) -> int:
    """Kill the worker process the first time (a lost worker), then succeed."""
    path = Path(marker)
    if not path.exists():
        path.write_text("died")
        os._exit(1)
    return x + 1


def test_a_lost_worker_counts_as_one_attempt(tmp_path, local2):
    outs = list(local2.run(functools.partial(_die_once, str(tmp_path / "m")), [41]))
    assert outs[0].ok
    assert outs[0].value == 42
    assert outs[0].attempts == 2


def _esmda_method(problem, rng):  # type: ignore[no-untyped-def]
    from inference import esmda

    return esmda(problem, n_members=60, seed=rng)


def test_sbc_sweep_through_the_engine_matches_the_serial_sweep(local2):
    from inference import sbc
    from inference.testing import linear_gaussian_case

    problem = linear_gaussian_case(horizon=3, n_controls=1, seed=1).problem
    kw = {"n_sims": 6, "n_rank_draws": 19, "n_bins": 5, "seed": 4}
    serial = sbc(problem, _esmda_method, **kw)
    spread = sbc(problem, _esmda_method, mapper=local2.map, **kw)
    assert np.array_equal(serial.ranks, spread.ranks)
    assert np.array_equal(serial.truths, spread.truths)
    # the ranks are not all alike, so equality says something
    assert len(np.unique(serial.ranks)) > 3


def test_an_address_reaches_the_same_cluster(local2):
    address = local2.client.scheduler.address
    with make_engine(address, 2) as remote:
        assert remote.scheduler == address
        assert remote.n_workers == 2
        assert remote.map(abs, [-1, -2, 3]) == [1, 2, 3]


def test_run_fleet_prints_the_dashboard_of_a_real_scheduler(
    tmp_path, local2, fast_config, capsys
):
    with make_engine(local2.client.scheduler.address) as remote:
        fleet = run_fleet(
            draw_houses(1, seed=0),
            fast_config(controllers=("thermostat",)),
            tmp_path,
            remote,
            report=False,
        )
    err = capsys.readouterr().err
    assert f"dask dashboard: {remote.dashboard_link}" in err
    assert remote.dashboard_link.startswith("http")
    assert fleet["engine"]["dashboard_link"] == remote.dashboard_link


def test_experiment_seed_repetitions_through_the_engine(tmp_path, local2):
    from experiments.closed_loop_weeks import main

    args = ["--sites", "greensboro", "--days", "0.25", "--controllers", "pi"]
    args += ["--seeds", "2", "--seed", "3"]
    address = local2.client.scheduler.address
    assert main([*args, "--out", str(tmp_path / "none")]) == 0
    assert main([*args, "--scheduler", address, "--out", str(tmp_path / "dask")]) == 0
    a, b = (
        json.loads((tmp_path / d / "summary.json").read_text())
        for d in ("none", "dask")
    )
    for s in (a, b):
        for r in s["greensboro"]["pi"]["runs"]:
            r.pop("step_time_median_s")
        s["greensboro"]["pi"].pop("step_time_median_s")
    assert a == b
    row = a["greensboro"]["pi"]
    assert row["n_seeds"] == 2
    seeds = [r["seed"] for r in row["runs"]]
    assert seeds == spawn_seeds(3, 2)
    # seeds change the sensor noise, so the PI controller's runs differ
    assert row["runs"][0]["energy_kwh"] != row["runs"][1]["energy_kwh"]
    assert row["energy_kwh"] == pytest.approx(
        np.mean([r["energy_kwh"] for r in row["runs"]])
    )
    for s in seeds:
        assert (tmp_path / "dask/greensboro/pi" / f"seed-{s}/results.json").is_file()


def _faults_of_temporaries(n: int) -> int:
    """Minor page faults of ``n`` 1 MiB temporary arrays, in this thread."""
    import resource

    before = resource.getrusage(resource.RUSAGE_THREAD).ru_minflt
    for _ in range(n):
        a = np.ones(131_072)  # 1 MiB: above glibc's frozen 128 KiB mmap threshold
        a.sum()
    return resource.getrusage(resource.RUSAGE_THREAD).ru_minflt - before


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc malloc")
def test_workers_reuse_heap_memory_for_temporaries(local2):
    # dask starts workers with MALLOC_TRIM_THRESHOLD_ set, which makes every
    # array above 128 KiB a fresh mmap (256 page faults per MiB); the engine's
    # tune_malloc puts them back on the heap.
    (faults,) = local2.map(_faults_of_temporaries, [500])
    assert faults < 500 * 256 / 10
    flags = local2.client.run(
        lambda: __import__("bayes_ccr.fleet.cluster").fleet.cluster._MALLOC_TUNED
    )
    assert all(flags.values())
