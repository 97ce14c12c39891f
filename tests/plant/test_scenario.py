"""Scenario schedules and BOPTEST-style windows."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from bayes_ccr.plant.scenario import Scenario
from bayes_ccr.plant.windows import HDD_BASE, heating_windows, scenario_window

TIMES = pd.DatetimeIndex(
    [
        "2021-01-04 05:45",
        "2021-01-04 06:00",
        "2021-01-04 06:59",
        "2021-01-04 07:00",
        "2021-01-04 21:45",
        "2021-01-04 22:00",
        "2021-01-04 23:00",
    ]
)


def test_default_schedules():
    sc = Scenario()
    np.testing.assert_array_equal(
        sc.setpoint(TIMES), [17.5, 21, 21, 21, 21, 17.5, 17.5]
    )
    lo, hi = sc.comfort_bounds(TIMES)
    np.testing.assert_array_equal(lo, [16.5, 20, 20, 20, 20, 16.5, 16.5])
    np.testing.assert_array_equal(hi, np.full(7, 23.0))
    np.testing.assert_array_equal(
        sc.price(TIMES), [0.15, 0.15, 0.15, 0.3, 0.3, 0.3, 0.15]
    )
    np.testing.assert_array_equal(
        sc.internal_gains(TIMES), [0.2, 0.4, 0.4, 0.4, 0.4, 0.2, 0.2]
    )


def test_constant_scenario():
    sc = Scenario.constant(20.0)
    assert set(sc.setpoint(TIMES)) == {20.0}


def test_wrapping_hours():
    sc = Scenario(peak_start=22.0, peak_end=2.0)
    t = pd.DatetimeIndex(["2021-01-01 23:00", "2021-01-01 01:00", "2021-01-01 03:00"])
    np.testing.assert_array_equal(sc.price(t), [0.3, 0.3, 0.15])


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"noise_std": -0.1}, "noise_std"),
        ({"day_end": 25}, "day_end"),
        ({"price_peak": float("nan")}, "price_peak"),
    ],
)
def test_bad_scenario(kwargs, match):
    with pytest.raises(ValueError, match=match):
        Scenario(**kwargs)


@pytest.mark.parametrize("site", ["greensboro", "sandpoint"])
def test_windows_follow_their_rules(site, request):
    weather = request.getfixturevalue(site)
    win = heating_windows(weather)
    daily = weather["temp_air"].resample("1D").mean()
    means = daily.rolling(14).mean().shift(-13).iloc[7:].dropna()
    peak = win["peak_heating"]
    assert peak.start == means.idxmin()
    assert peak.mean_temp_air == pytest.approx(means.min())
    assert peak.warmup_start == peak.start - pd.Timedelta(days=7)
    assert peak.end - peak.start == pd.Timedelta(days=14)
    assert peak.warmup_start >= weather.index[0]
    assert peak.end <= weather.index[-1]
    hdd = np.maximum(HDD_BASE - daily, 0)
    median = np.median(hdd[hdd > 0])
    mean_hdd = hdd.rolling(14).mean().shift(-13).iloc[7:].dropna()
    typ = win["typical_heating"]
    assert abs(mean_hdd[typ.start] - median) == pytest.approx(
        np.abs(mean_hdd - median).min()
    )
    sl = typ.slice(weather)
    assert sl.index[0] == typ.warmup_start
    assert len(sl) == 21 * 96


def test_window_errors(greensboro):
    with pytest.raises(ValueError, match="window name"):
        scenario_window(greensboro, "summer")
    with pytest.raises(ValueError, match="whole days"):
        heating_windows(greensboro.iloc[: 96 * 10])
