"""BOPTEST-style scenario windows: "peak heating" and "typical heating".

Each window is ``days`` (14) long and preceded by ``warmup_days`` (7) of
warm-up, all inside the weather year (no wrap-around). From the daily-mean
air temperature ``T_d`` and heating degree-days ``HDD_d = max(base - T_d, 0)``
with ``base = 18 °C``:

* peak heating: the window with the lowest mean air temperature;
* typical heating: the window whose mean HDD is closest to the median HDD of
  the heating days (days with HDD > 0); ties go to the earliest window.

BOPTEST chooses its windows from the building's simulated heating load; the
degree-day rule above is its weather-only analogue, so it needs no simulation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

__all__ = ["HDD_BASE", "ScenarioWindow", "heating_windows", "scenario_window"]

HDD_BASE = 18.0  # °C


@dataclass(frozen=True)
class ScenarioWindow:
    """A test window: warm-up from ``warmup_start``, scored over ``[start, end)``."""

    name: str
    warmup_start: pd.Timestamp
    start: pd.Timestamp
    end: pd.Timestamp
    mean_temp_air: float

    def slice(self, weather: pd.DataFrame, *, warmup: bool = True) -> pd.DataFrame:
        """Rows of ``weather`` in the window (end excluded), with warm-up if asked."""
        first = self.warmup_start if warmup else self.start
        return weather.loc[(weather.index >= first) & (weather.index < self.end)]


def heating_windows(
    weather: pd.DataFrame, days: int = 14, warmup_days: int = 7, base: float = HDD_BASE
) -> dict[str, ScenarioWindow]:
    """Peak and typical heating windows of ``weather`` (rules in the module docstring).

    Returns
    -------
    dict with keys ``"peak_heating"`` and ``"typical_heating"``.
    """
    if "temp_air" not in weather.columns:
        raise ValueError("weather needs a temp_air column")
    if days < 1 or warmup_days < 0:
        raise ValueError(
            f"days must be >= 1 and warmup_days >= 0, got {days}, {warmup_days}"
        )
    daily = weather["temp_air"].resample("1D").mean()
    # Only whole days count: drop a trailing partial day.
    counts = weather["temp_air"].resample("1D").count()
    daily = daily[counts == counts.max()]
    n = len(daily)
    if n < days + warmup_days:
        raise ValueError(f"weather spans {n} whole days, need {days + warmup_days}")
    t = daily.to_numpy()
    hdd = np.maximum(base - t, 0.0)
    kernel = np.ones(days) / days
    mean_t = np.convolve(t, kernel, mode="valid")[warmup_days:]
    mean_hdd = np.convolve(hdd, kernel, mode="valid")[warmup_days:]
    heating = hdd[hdd > 0]
    if heating.size == 0:
        raise ValueError(f"no heating days (daily mean below {base} °C) in the weather")
    median = float(np.median(heating))
    i_peak = int(np.argmin(mean_t)) + warmup_days
    i_typ = int(np.argmin(np.abs(mean_hdd - median))) + warmup_days

    def make(name: str, i: int) -> ScenarioWindow:
        start = daily.index[i]
        return ScenarioWindow(
            name=name,
            warmup_start=start - pd.Timedelta(days=warmup_days),
            start=start,
            end=start + pd.Timedelta(days=days),
            mean_temp_air=float(t[i : i + days].mean()),
        )

    return {
        "peak_heating": make("peak_heating", i_peak),
        "typical_heating": make("typical_heating", i_typ),
    }


def scenario_window(
    weather: pd.DataFrame, name: str, **kwargs: float
) -> ScenarioWindow:
    """One window by name: ``"peak_heating"`` or ``"typical_heating"``."""
    windows = heating_windows(weather, **kwargs)  # type: ignore[arg-type]
    if name not in windows:
        raise ValueError(f"window name must be one of {sorted(windows)}, got {name!r}")
    return windows[name]
