"""Houses from documented ranges, house files, and per-house closed-loop parameters."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from bayes_ccr.control.closed_loop import ClosedLoopConfig, run_closed_loop_experiment
from bayes_ccr.fleet import HOUSE_RANGES, House, draw_houses, load_houses, task_seed
from bayes_ccr.plant import HeatPump, RCBuilding

SHORT = {"start": "01-20", "days": 0.25, "horizon": 16, "train_days": 3.0}


def test_drawn_houses_lie_in_the_documented_ranges_and_size_their_heat_pump():
    base = RCBuilding()
    houses = draw_houses(40, seed=3)
    assert [h.house_id for h in houses[:3]] == ["h0000", "h0001", "h0002"]
    for h in houses:
        for name, (lo, hi) in HOUSE_RANGES.items():
            assert lo <= h.drawn[name] <= hi
        ins = h.drawn["insulation"]
        assert h.building["rie"] == pytest.approx(base.rie * ins)
        assert h.building["rea"] == pytest.approx(base.rea * ins)
        assert h.building["ce"] == pytest.approx(base.ce * h.drawn["thermal_mass"])
        expected = (
            HeatPump.default(h.heat_pump).p_max
            * h.ua
            / base.ua
            * h.drawn["heat_pump_oversize"]
        )
        assert h.heat_pump_size == pytest.approx(expected)
        RCBuilding(**h.building)  # every drawn house is a valid building
    kinds = {h.heat_pump for h in houses}
    assert kinds == {"gshp", "ashp"}
    # the draws spread over the ranges (40 uniform draws: the extremes lie near the ends)
    ins = np.array([h.drawn["insulation"] for h in houses])
    assert ins.min() < 0.8
    assert ins.max() > 1.4


def test_a_house_depends_on_its_index_and_seed_only():
    four, eight = draw_houses(4, seed=11), draw_houses(8, seed=11)
    assert [h.to_dict() for h in four] == [h.to_dict() for h in eight[:4]]
    assert [task_seed(11, 4, i) for i in range(4)] == [
        task_seed(11, 8, i) for i in range(4)
    ]
    other = draw_houses(4, seed=12)
    assert all(a.building != b.building for a, b in zip(four, other, strict=True))
    assert len({task_seed(11, 8, i) for i in range(8)}) == 8
    assert all(0 <= task_seed(11, 8, i) < 2**31 for i in range(8))


def test_houses_file_round_trip_and_errors(tmp_path):
    houses = draw_houses(3, seed=0)
    path = tmp_path / "houses.json"
    path.write_text(json.dumps([h.to_dict() for h in houses]))
    assert [h.to_dict() for h in load_houses(path)] == [h.to_dict() for h in houses]
    # ids default to the position; a house may set only some fields
    path.write_text(json.dumps([{"building": {"rea": 5.0}}, {"heat_pump": "ashp"}]))
    loaded = load_houses(path)
    assert [h.house_id for h in loaded] == ["h0000", "h0001"]
    assert loaded[0].building == {"rea": 5.0}
    for bad, message in [
        ([{"house_id": "a", "colour": "red"}], "unknown house key"),
        ([{"house_id": "a"}, {"house_id": "a"}], "duplicate house_id"),
        ([{"house_id": "../etc"}], "house_id must be"),
        ({"house_id": "a"}, "non-empty JSON list"),
        ([], "non-empty JSON list"),
    ]:
        path.write_text(json.dumps(bad))
        with pytest.raises(ValueError, match=message):
            load_houses(path)
    with pytest.raises(ValueError, match="cannot read"):
        load_houses(tmp_path / "missing.json")


def test_config_builds_the_house_and_rejects_bad_parameters():
    assert ClosedLoopConfig().make_building() == RCBuilding()
    assert ClosedLoopConfig(heat_pump="ashp").make_heat_pump() == HeatPump.ashp()
    cfg = ClosedLoopConfig(building={"rea": 6.0}, heat_pump_size=2.0)
    assert cfg.make_building() == RCBuilding(rea=6.0)
    assert cfg.make_heat_pump() == HeatPump.gshp(p_max=2.0)
    with pytest.raises(ValueError, match=r"unknown building parameter.*volume"):
        ClosedLoopConfig(building={"volume": 300.0})
    with pytest.raises(ValueError, match="rea must be positive"):
        ClosedLoopConfig(building={"rea": -1.0})
    with pytest.raises(ValueError, match="p_max must be positive"):
        ClosedLoopConfig(heat_pump_size=0.0)
    with pytest.raises(ValueError, match="heat_pump_size must be a number"):
        ClosedLoopConfig(heat_pump_size="big")  # type: ignore[arg-type]


def test_default_house_is_bit_identical_and_a_house_changes_the_plant(tmp_path):
    base = ClosedLoopConfig(controller="thermostat", **SHORT)
    ref = run_closed_loop_experiment(base)
    spelled = run_closed_loop_experiment(
        replace(base, building={"rea": RCBuilding().rea}, heat_pump_size=1.5)
    )
    for key in ("discomfort_kh", "energy_kwh", "total_cost", "n_switches"):
        assert spelled[key] == ref[key]
    # A house twice as well insulated on the outside needs less energy.
    tight = run_closed_loop_experiment(replace(base, building={"rea": 2 * 4.38}))
    assert tight["energy_kwh"] < 0.9 * ref["energy_kwh"]


def test_fitted_model_trains_on_the_house_it_controls():
    import pandas as pd

    from bayes_ccr.control.closed_loop import fit_default_model
    from bayes_ccr.data.weather import load_weather

    wx = load_weather("greensboro")
    end = pd.Timestamp("2021-01-20")
    kw = {"expert": "poly", "n_clusters": 1, "seed": 0}
    _, default = fit_default_model(wx, end, 1.0, **kw)
    _, same = fit_default_model(wx, end, 1.0, building=RCBuilding(), **kw)
    _, leaky = fit_default_model(
        wx, end, 1.0, building=RCBuilding(rea=2.0, rie=0.5), **kw
    )
    col = "internal_temperature [C]"
    assert np.array_equal(default[col].to_numpy(), same[col].to_numpy())
    assert not np.allclose(default[col].to_numpy(), leaky[col].to_numpy())


def test_house_rejects_bad_ids():
    with pytest.raises(ValueError, match="house_id"):
        House(house_id="")
    with pytest.raises(ValueError, match="building must be a dict"):
        House(house_id="a", building=[1.0])  # type: ignore[arg-type]
