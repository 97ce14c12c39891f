"""Loading the paper's EnergyPlus files and generic CSV/Parquet."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from bayes_ccr.data import DataError, load_csv
from bayes_ccr.data.schema import parse_header

TARGET = "THERMAL ZONE: BOX:Zone Mean Air Temperature [C](Daily)"


def test_parse_energyplus_header():
    info = parse_header("Environment:Site Wind Speed [m/s](Daily) ")
    assert info.name == "Environment:Site Wind Speed [m/s](Daily)"
    assert info.base == "Environment:Site Wind Speed"
    assert info.unit == "m/s"
    assert info.freq == "Daily"
    assert info.key == "Environment"


def test_parse_plain_header_without_unit():
    info = parse_header("setpoint")
    assert (info.base, info.unit, info.freq, info.key) == ("setpoint", None, None, None)


def test_gshp_schema(gshp_path):
    ds = load_csv(gshp_path, target="Zone Mean Air Temperature")
    assert ds.target == TARGET
    assert len(ds.inputs) == 13
    assert ds.controls == ()
    assert len(ds) == 730
    # The header with a trailing space is matched under its stripped name.
    assert "GSHPHEATING:Heat Pump Source Side Inlet Temperature [C](Daily)" in ds.inputs
    assert ds.units[TARGET] == "C"
    assert ds.units["GSHPHEATING:Heat Pump Electric Power [W](Daily)"] == "W"
    # Dates get explicit years: two 365-day years from 2001.
    assert ds.time[0] == pd.Timestamp("2001-01-01")
    assert ds.time[365] == pd.Timestamp("2002-01-01")
    assert ds.time[-1] == pd.Timestamp("2002-12-31")
    assert ds.time.is_monotonic_increasing


def test_box_matches_gshp_by_name_not_position(gshp_path, box_path):
    """Box.csv orders its columns differently: values must follow names."""
    box = load_csv(box_path, target=TARGET)
    gshp = load_csv(gshp_path, target=TARGET)
    assert len(box.inputs) == 9
    name = "Environment:Site Outdoor Air Relative Humidity [%](Daily)"
    # Same weather in both files, at different positions.
    assert list(box.frame.columns).index(name) != list(gshp.frame.columns).index(name)
    np.testing.assert_allclose(box.frame[name].to_numpy(), gshp.frame[name].to_numpy())
    assert box.frame[TARGET].iloc[0] == pytest.approx(4.621008264)


def test_controls_and_inputs_selection(gshp_path):
    ds = load_csv(
        gshp_path,
        target=TARGET,
        inputs=["Site Outdoor Air Drybulb Temperature"],
        controls=["GSHPHEATING:Heat Pump Electric Power"],
    )
    assert ds.features == [
        "Environment:Site Outdoor Air Drybulb Temperature [C](Daily)",
        "GSHPHEATING:Heat Pump Electric Power [W](Daily)",
    ]
    X, y = ds.to_numpy()
    assert X.shape == (730, 2)
    assert y.shape == (730,)
    assert any("not used" in n for n in ds.notes)


def test_generic_csv_with_iso_time(tmp_path):
    p = tmp_path / "d.csv"
    p.write_text(
        "time,outdoor [C],power [kW],room [C]\n"
        "2021-01-01 00:00,1.0,0.5,20.0\n"
        "2021-01-01 00:15,1.5,0.0,20.1\n"
        "2021-01-01 00:30,2.0,1.0,19.8\n"
    )
    ds = load_csv(p, target="room", controls=["power"])
    assert ds.inputs == ("outdoor [C]",)
    assert ds.controls == ("power [kW]",)
    assert ds.units == {"outdoor [C]": "C", "power [kW]": "kW", "room [C]": "C"}
    assert ds.time[1] - ds.time[0] == pd.Timedelta("15min")


def test_parquet_round_trip(tmp_path):
    idx = pd.date_range("2021-01-01", periods=10, freq="15min", name="time")
    rng = np.random.default_rng(3)
    frame = pd.DataFrame(
        {"a [C]": rng.normal(size=10), "y [C]": rng.normal(size=10)}, idx
    )
    p = tmp_path / "d.parquet"
    frame.to_parquet(p)
    ds = load_csv(p, target="y")
    np.testing.assert_array_equal(ds.y.to_numpy(), frame["y [C]"].to_numpy())
    assert (ds.time == idx).all()


def test_no_time_column_by_request(tmp_path):
    p = tmp_path / "d.csv"
    p.write_text("a,b\n1,2\n2,3\n3,5\n")
    ds = load_csv(p, target="b", time_column=False)
    assert list(ds.time) == [0, 1, 2]
    with pytest.raises(DataError, match="no time column"):
        load_csv(p, target="b")


def test_energyplus_hourly_dates(tmp_path):
    p = tmp_path / "h.csv"
    p.write_text(
        "Date/Time,a [C](Hourly),y [C](Hourly)\n"
        " 01/01  23:00:00,1,2\n"
        " 01/01  24:00:00,2,3\n"
        " 01/02  01:00:00,3,1\n"
    )
    ds = load_csv(p, target="y")
    assert list(ds.time) == [
        pd.Timestamp("2001-01-01 23:00"),
        pd.Timestamp("2001-01-02 00:00"),
        pd.Timestamp("2001-01-02 01:00"),
    ]
