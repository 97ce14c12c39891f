"""Weather loading: pvlib's TMY3 files, alignment, resampling, ground model, errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pvlib
import pytest
from pvlib.iotools import read_tmy3

from bayes_ccr.data import weather
from bayes_ccr.data.errors import DataError
from bayes_ccr.data.weather import (
    GROUND_DEPTH,
    SITES,
    SOIL_DIFFUSIVITY,
    TMY_YEAR,
    ground_temperature,
    load_weather,
    wet_bulb_stull,
)
from tests.weather_frames import user_weather_frame

# What a TMY3 file gives, in the loader's column order (no infrared irradiance).
COLUMNS = [c for c in weather._ORDER if c != "ghi_infrared"]


def _raw(site: str) -> pd.DataFrame:
    path = Path(pvlib.__file__).parent / "data" / SITES[site]
    raw, _ = read_tmy3(str(path), coerce_year=TMY_YEAR, map_variables=True)
    raw.index = raw.index.tz_localize(None)
    return raw


@pytest.mark.parametrize("site", ["greensboro", "sandpoint"])
def test_tmy_grid_and_columns(site, request):
    df = request.getfixturevalue(site)
    assert list(df.columns) == COLUMNS
    assert len(df) == 365 * 96
    assert df.index[0] == pd.Timestamp(f"{TMY_YEAR}-01-01 00:00")
    assert df.index[-1] == pd.Timestamp(f"{TMY_YEAR}-12-31 23:45")
    assert (df.index[1:] - df.index[:-1] == pd.Timedelta("15min")).all()
    assert np.isfinite(df.to_numpy()).all()
    assert (df[["ghi", "dni", "dhi"]] >= 0).all().all()
    assert df["wind_direction"].between(0, 360).all()
    assert (df["temp_wet_bulb"] <= df["temp_air"]).all()


@pytest.mark.parametrize("site", ["greensboro", "sandpoint"])
def test_hour_ending_alignment(site, request):
    """Temperatures sit at the stamp, hourly irradiance at the middle of its hour."""
    df = request.getfixturevalue(site)
    raw = _raw(site).iloc[:-1]  # the last row (Jan 1 of the next year) wraps
    stamps = raw.index
    np.testing.assert_allclose(df.loc[stamps, "temp_air"], raw["temp_air"], atol=1e-12)
    mid = stamps - pd.Timedelta("30min")
    np.testing.assert_allclose(df.loc[mid, "ghi"], raw["ghi"], atol=1e-12)
    np.testing.assert_allclose(df.loc[mid, "dhi"], raw["dhi"], atol=1e-12)


def test_interpolation_is_linear_between_stamps(greensboro):
    raw = _raw("greensboro")
    t1, t2 = raw["temp_air"].iloc[10], raw["temp_air"].iloc[11]
    quarter = raw.index[10] + pd.Timedelta("15min")
    assert greensboro.loc[quarter, "temp_air"] == pytest.approx(0.75 * t1 + 0.25 * t2)


def test_hourly_step():
    df = load_weather("greensboro", step="1h")
    assert len(df) == 8760
    assert df.index[1] - df.index[0] == pd.Timedelta("1h")


@pytest.mark.parametrize("step", ["7min", "2h", "-15min", "0min", "abc", "45min"])
def test_bad_step(step):
    with pytest.raises(DataError, match="step"):
        load_weather("greensboro", step=step)


def test_unknown_site():
    with pytest.raises(DataError, match="unknown weather source 'atlantis'"):
        load_weather("atlantis")


def test_wet_bulb_stull_known_value():
    """Stull (2011) quotes Tw = 13.7 °C at T = 20 °C, RH = 50 %."""
    assert wet_bulb_stull(np.array(20.0), np.array(50.0)) == pytest.approx(
        13.7, abs=0.05
    )


def test_ground_temperature_exact_for_a_harmonic():
    """For a pure annual sinusoid the Kusuda model has a closed form."""
    index = pd.date_range("2021-01-01", periods=365 * 24, freq="1h")
    t = (index - index[0]).total_seconds().to_numpy() / 86400.0
    omega = 2 * np.pi / 365
    air = pd.Series(10.0 - 8.0 * np.cos(omega * (t - 20.0)), index=index)
    got = ground_temperature(air)
    d = np.sqrt(2 * SOIL_DIFFUSIVITY / omega)
    z = GROUND_DEPTH
    want = 10.0 - 8.0 * np.exp(-z / d) * np.cos(omega * (t - 20.0) - z / d)
    # The fit sees daily means, whose amplitude is the sinusoid's times
    # sinc(ω/2) = 1 - 1.2e-5: on 3.5 K of ground amplitude that is < 1e-4 K.
    np.testing.assert_allclose(got.to_numpy(), want, atol=1e-4)
    assert d == pytest.approx(2.41, abs=0.01)


def test_ground_temperature_damps_and_lags(greensboro):
    g = greensboro["temp_ground"]
    assert g.mean() == pytest.approx(greensboro["temp_air"].mean(), abs=0.05)
    assert g.max() - g.min() < greensboro["temp_air"].resample("1D").mean().std() * 3


def test_ground_needs_a_long_record():
    index = pd.date_range("2021-01-01", periods=24 * 30, freq="1h")
    with pytest.raises(DataError, match="temp_ground"):
        ground_temperature(pd.Series(5.0, index=index))


def _user_frame(n_hours: int = 24 * 400) -> pd.DataFrame:
    wind = np.where(np.arange(n_hours) % 2 == 0, 350.0, 10.0)
    return user_weather_frame(
        n_hours, start="2020-01-01", seed=5, extra={"wind_direction [deg]": wind}
    )


def test_user_csv(tmp_path):
    frame = _user_frame()
    path = tmp_path / "wx.csv"
    frame.to_csv(path, index=False)
    df = load_weather(path, step="30min")
    assert df.index[1] - df.index[0] == pd.Timedelta("30min")
    assert {"temp_air", "ghi", "dni", "dhi", "temp_wet_bulb", "temp_ground"} <= set(df)
    np.testing.assert_allclose(df["temp_air"].iloc[0], frame["temp_air [C]"].iloc[0])
    mid = 0.5 * (frame["temp_air [C]"].iloc[0] + frame["temp_air [C]"].iloc[1])
    assert df["temp_air"].iloc[1] == pytest.approx(mid)
    # 350° and 10° meet at north, not at 180°.
    wd = df["wind_direction"].iloc[1]
    assert min(wd, 360 - wd) == pytest.approx(0.0, abs=1e-9)


def test_user_csv_nan(tmp_path):
    frame = _user_frame()
    frame.loc[7, "ghi [W/m2]"] = np.nan
    path = tmp_path / "wx.csv"
    frame.to_csv(path, index=False)
    with pytest.raises(DataError, match="ghi"):
        load_weather(path)


def test_user_csv_missing_column(tmp_path):
    path = tmp_path / "wx.csv"
    _user_frame().drop(columns="dhi [W/m2]").to_csv(path, index=False)
    with pytest.raises(DataError, match="dhi"):
        load_weather(path)


def test_user_csv_no_time(tmp_path):
    path = tmp_path / "wx.csv"
    _user_frame().drop(columns="time").to_csv(path, index=False)
    with pytest.raises(DataError, match="'time'"):
        load_weather(path)


def test_user_csv_short_needs_ground(tmp_path):
    path = tmp_path / "wx.csv"
    _user_frame(24 * 20).to_csv(path, index=False)
    with pytest.raises(DataError, match="temp_ground"):
        load_weather(path)
    frame = _user_frame(24 * 20)
    frame["temp_ground [C]"] = 8.0
    frame.to_csv(path, index=False)
    assert (load_weather(path)["temp_ground"] == 8.0).all()


def test_missing_file():
    with pytest.raises(DataError, match="unknown weather source"):
        load_weather("/no/such/file.csv")
