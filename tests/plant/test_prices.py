"""Prices as data: CSV price series, BOPTEST's profiles, bad input named by row."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from bayes_ccr.data.errors import DataError
from bayes_ccr.plant import HeatPump, Plant, RCBuilding, Scenario, closed_loop_kpis
from bayes_ccr.plant.prices import (
    BOPTEST_FILE_ENV,
    PriceSeries,
    boptest_prices_path,
    load_prices,
)


def _boptest_or_skip() -> Path:
    try:
        return boptest_prices_path()
    except DataError as exc:
        pytest.skip(f"BOPTEST prices not available: {exc}")


def _write(tmp_path: Path, text: str, name: str = "prices.csv") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def test_boptest_profiles():
    _boptest_or_skip()
    const = load_prices("constant")
    dyn = load_prices("dynamic")
    spot = load_prices("highly_dynamic")
    assert const.step == pd.Timedelta("15min")
    idx = pd.date_range("1999-01-23", periods=2 * 96, freq="15min")  # day 23
    np.testing.assert_allclose(const.at(idx), 0.2535)
    assert 0.2383 - 1e-9 <= dyn.at(idx).min() < dyn.at(idx).max() <= 0.2666 + 1e-9
    assert spot.price.min() < 0 < spot.price.max()  # the spot price pays at times
    assert "highly_dynamic" in spot.name
    # any year: prices are matched by time of year
    np.testing.assert_array_equal(spot.at(idx), spot.at(idx + pd.DateOffset(years=31)))


def test_csv_with_datetimes_hourly_prices_held_on_quarter_hours(tmp_path):
    p = _write(
        tmp_path,
        "timestamp,eur_per_kwh\n"
        "2021-03-01 00:00,0.10\n2021-03-01 01:00,-0.05\n2021-03-01 02:00,0.30\n",
    )
    s = load_prices(p)
    assert s.step == pd.Timedelta("1h")
    idx = pd.date_range("1990-03-01 00:00", periods=12, freq="15min")
    np.testing.assert_allclose(s.at(idx), np.repeat([0.10, -0.05, 0.30], 4))


def test_quarter_hour_prices_averaged_over_an_hourly_step(tmp_path):
    rows = "\n".join(f"{900 * i},{v}" for i, v in enumerate([1, 2, 3, 4, 5, 6, 7, 8]))
    s = load_prices(_write(tmp_path, "time,price\n" + rows + "\n"), control_step="1h")
    idx = pd.date_range("2000-01-01", periods=2, freq="1h")
    np.testing.assert_allclose(s.at(idx), [2.5, 6.5])


def test_a_year_wraps_around(tmp_path):
    n = 365 * 24
    t = 3600.0 * np.arange(n)
    csv = "time,price\n" + "\n".join(f"{a:g},{i % 24}" for i, a in enumerate(t))
    s = load_prices(_write(tmp_path, csv + "\n"))
    idx = pd.date_range("2001-12-31 22:00", periods=4, freq="1h")
    np.testing.assert_allclose(s.at(idx), [22, 23, 0, 1])


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("time,price\n0,0.1\n900,abc\n1800,0.2\n", r"row 2 \(line 3\).*'abc'"),
        ("time,price\n0,0.1\n900,\n1800,0.2\n", r"row 2 \(line 3\).*not a finite"),
        ("time,price\n0,0.1\n900,0.2\n2700,0.2\n3600,0.1\n", r"row 3 .*a gap"),
        ("time,price\n0,0.1\nsoon,0.2\n", r"row 2 .*neither seconds nor"),
        ("time,price\n0,0.1\n900,0.2\n900,0.3\n", r"row 3 .*does not come after"),
        ("time,price\n0,0.1\n600,0.2\n1200,0.3\n", r"row 2 .*neither divides"),
        ("time,a,b\n0,0.1,0.2\n900,0.2,0.3\n", "2 price columns"),
        ("time\n0\n900\n", "needs a time column, a price column"),
    ],
)
def test_bad_price_files_name_the_row(tmp_path, text, match):
    with pytest.raises(DataError, match=match):
        load_prices(_write(tmp_path, text))


def test_column_choice_and_unknown_sources(tmp_path):
    p = _write(tmp_path, "time,a,b\n0,0.1,0.2\n900,0.2,-0.3\n")
    assert load_prices(f"{p}:b").price.tolist() == [0.2, -0.3]
    assert load_prices(p, column="a").price.tolist() == [0.1, 0.2]
    with pytest.raises(DataError, match="no price column 'c'"):
        load_prices(p, column="c")
    with pytest.raises(DataError, match="neither a BOPTEST profile"):
        load_prices("very_dynamic")


def test_missing_boptest_file_says_where_it_looked(monkeypatch, tmp_path):
    monkeypatch.setenv(BOPTEST_FILE_ENV, str(tmp_path / "nowhere.csv"))
    import bayes_ccr.plant.prices as prices

    monkeypatch.setattr(prices, "__file__", str(tmp_path / "a" / "b" / "prices.py"))
    with pytest.raises(DataError, match=BOPTEST_FILE_ENV):
        load_prices("highly_dynamic")


def test_series_outside_its_span_is_refused(tmp_path):
    s = load_prices(_write(tmp_path, "time,price\n0,0.1\n900,0.2\n"))
    with pytest.raises(DataError, match="covers"):
        s.at(pd.date_range("2000-06-01", periods=2, freq="15min"))


def test_scenario_and_plant_use_the_series_and_negative_prices_cost(tmp_path):
    """A thermostat paid to heat: the bill is negative where the price is."""
    from bayes_ccr.data.weather import load_weather
    from bayes_ccr.plant import Thermostat

    wx = load_weather("greensboro")
    start = pd.Timestamp(year=wx.index[0].year, month=1, day=20)
    n = 2 * 96
    idx = pd.date_range(start, periods=n, freq="15min")
    price = np.where(np.arange(n) % 96 < 48, -0.2, 0.3)
    toy = (idx - pd.Timestamp(year=start.year, month=1, day=1)).total_seconds()
    csv = "time,price\n" + "\n".join(
        f"{a:g},{b}" for a, b in zip(toy, price, strict=True)
    )
    series = load_prices(_write(tmp_path, csv + "\n"))
    sc = Scenario(prices=series)
    np.testing.assert_allclose(sc.price(idx), price)
    assert sc == Scenario(prices=load_prices(tmp_path / "prices.csv"))
    with pytest.raises(ValueError, match="prices must be a PriceSeries"):
        Scenario(prices=[0.1, 0.2])
    plant = Plant(RCBuilding(), HeatPump.gshp(), wx, sc, start=start, seed=0)
    th = Thermostat.for_plant(plant)
    y = plant.observe()
    for _ in range(n):
        y = plant.make_step(th.make_step(y))
    hist = plant.history()
    np.testing.assert_allclose(hist["price"].to_numpy(), price)
    k = closed_loop_kpis(hist, 1.0)
    bill = float((hist["power"] * hist["price"]).sum() * 0.25)
    assert k["cost_tot"] == pytest.approx(bill)
    paid = float((hist["power"] * hist["price"] * (hist["price"] < 0)).sum())
    assert paid < 0  # the heat pump ran in paid hours, and that lowered the bill


def test_price_series_validation():
    with pytest.raises(DataError, match="regular grid"):
        PriceSeries(
            seconds=np.array([0.0, 900.0, 2000.0]),
            price=np.zeros(3),
            step_s=900.0,
        )
