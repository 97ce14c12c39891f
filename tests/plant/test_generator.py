"""Experiment-2 dataset generator and the ``simulate`` command."""

from __future__ import annotations

import re

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from bayes_ccr.cli import app
from bayes_ccr.data.errors import DataError
from bayes_ccr.plant.generator import (
    EXPERIMENT2_COLUMNS,
    generate_dataset,
    write_dataset,
)
from bayes_ccr.plant.heat_pump import HeatPump
from bayes_ccr.weather_columns import DATASET_TO_WEATHER

HEAT, ELEC = "heat_supply [kW]", "electrical_load [kW]"
ROOM = "internal_temperature [C]"


@pytest.fixture(scope="module")
def ten_days(greensboro) -> pd.DataFrame:
    return generate_dataset(greensboro, days=10, start="01-10", seed=3)


def test_schema(ten_days):
    assert list(ten_days.columns) == list(EXPERIMENT2_COLUMNS.values())
    assert len(ten_days) == 960
    assert ten_days["time"].iloc[0] == pd.Timestamp("2021-01-10")
    for name in list(ten_days.columns)[1:]:
        assert re.fullmatch(r"[a-z_]+ \[[A-Za-z0-9/]+\]", name)
    assert np.isfinite(ten_days.iloc[:, 1:].to_numpy()).all()


def test_weather_columns_are_the_weather_under_the_one_mapping(ten_days, greensboro):
    # The dataset's weather columns, named back by bayes_ccr.weather_columns,
    # hold the weather frame's values at the same times.
    times = pd.DatetimeIndex(ten_days["time"])
    for data_col, wx_col in DATASET_TO_WEATHER.items():
        np.testing.assert_array_equal(
            ten_days[data_col].to_numpy(), greensboro.loc[times, wx_col].to_numpy()
        )


def test_heat_and_power_consistent(ten_days):
    hp = HeatPump.gshp()
    elec, heat = ten_days[ELEC], ten_days[HEAT]
    assert elec.between(0, hp.p_max).all()
    assert ((elec == 0) == (heat == 0)).all()
    cop = heat[elec > 0] / elec[elec > 0]
    assert cop.between(hp.cop_min, 8.77 - 0.150 * 15 + 0.000734 * 225).all()


def test_inputs_are_exciting(ten_days):
    levels = set(np.round(ten_days[ELEC].unique(), 9))
    # The random segments use the five levels 0, ¼, ½, ¾, 1 of p_max.
    assert {0.0, 0.375, 0.75, 1.125, 1.5} <= levels
    assert ten_days[ROOM].std() > 0.5
    assert ten_days[ROOM].between(14.0, 26.0).all()


def test_a_minimum_power_shapes_the_excitation(greensboro):
    """p_min = 0.5 kW: the generator's levels follow the heat pump's rule (the
    plant would refuse a power in (0, p_min))."""
    hp = HeatPump.gshp(p_min=0.5)
    df = generate_dataset(greensboro, days=2, start="01-10", heat_pump=hp, seed=3)
    power = df[ELEC].to_numpy()
    assert np.all((power == 0) | ((power >= 0.5) & (power <= hp.p_max + 1e-12)))
    assert np.any(power == 0.5)  # the 1/4 level (0.375 kW) went up to p_min


def test_same_seed_same_data(greensboro, ten_days):
    again = generate_dataset(greensboro, days=10, start="01-10", seed=3)
    pd.testing.assert_frame_equal(ten_days, again)
    other = generate_dataset(greensboro, days=10, start="01-10", seed=4)
    assert not np.allclose(other[ROOM], ten_days[ROOM])


def test_wraps_the_tmy_year(greensboro):
    df = generate_dataset(greensboro, days=2, start="12-31", seed=0)
    assert df["time"].iloc[-1] == pd.Timestamp("2022-01-01 23:45")
    assert df.iloc[96, 1] == greensboro["temp_air"].iloc[0]


def test_csv_and_parquet_round_trip(ten_days, tmp_path):
    for name in ("d.csv", "d.parquet"):
        path = write_dataset(ten_days, tmp_path / name)
        back = pd.read_csv(path) if name.endswith("csv") else pd.read_parquet(path)
        assert list(back.columns) == list(ten_days.columns)
        np.testing.assert_allclose(back[ROOM], ten_days[ROOM], rtol=1e-5)
    with pytest.raises(ValueError, match=r"\.csv or \.parquet"):
        write_dataset(ten_days, tmp_path / "d.xlsx")


def test_bad_arguments(greensboro):
    with pytest.raises(ValueError, match="days"):
        generate_dataset(greensboro, days=0)
    with pytest.raises(ValueError, match="start"):
        generate_dataset(greensboro, start="13-45")
    with pytest.raises(DataError, match="outside the weather"):
        generate_dataset(greensboro.iloc[:96], start="2021-06-01")
    with pytest.raises(DataError, match="last row"):
        generate_dataset(greensboro.iloc[: 96 * 3], days=5)


def test_cli_simulate(tmp_path):
    out = tmp_path / "data.csv"
    res = CliRunner().invoke(
        app, ["simulate", "--days", "2", "--out", str(out), "--heat-pump", "ashp"]
    )
    assert res.exit_code == 0, res.output
    df = pd.read_csv(out)
    assert len(df) == 192
    assert df[ELEC].max() <= HeatPump.ashp().p_max


@pytest.mark.parametrize(
    ("args", "match"),
    [
        (["--weather", "atlantis"], "unknown weather source"),
        (["--step", "7min"], "divide one hour"),
        (["--heat-pump", "oil"], "--heat-pump"),
        (["--days", "-1"], "--days"),
    ],
)
def test_cli_bad_input(tmp_path, args, match):
    res = CliRunner().invoke(app, ["simulate", "--out", str(tmp_path / "d.csv"), *args])
    assert res.exit_code == 2
    assert match in res.output
    assert len(res.output.strip().splitlines()) == 1


def test_cli_bad_suffix(tmp_path):
    res = CliRunner().invoke(app, ["simulate", "--out", str(tmp_path / "d.txt")])
    assert res.exit_code == 2
    assert ".csv or .parquet" in res.output
