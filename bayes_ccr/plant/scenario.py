"""Scenario: setpoint schedule, comfort band, price, internal gains, sensor noise.

Defaults (all configurable):

* Setpoint 21 °C from 06:00 to 22:00 ("day"), 17.5 °C otherwise ("night"),
  every day of the week.
* Comfort band: lower bound = setpoint - 1 K; upper bound = day setpoint + 2 K
  (23 °C) at all hours. The upper bound does not drop at night, as in
  BOPTEST where the unoccupied upper bound is loose: a room cooling down from
  21 °C after 22:00 is no discomfort.
* Time-of-use electricity price (currency units per kWh): 0.30 from 07:00 to
  23:00 ("peak"), 0.15 otherwise; or a price series (``prices``: any CSV with
  a time column, or BOPTEST's profiles, :mod:`bayes_ccr.plant.prices`), which
  may go negative.
* Internal gains (people, appliances): 0.4 kW during the day hours, 0.2 kW at
  night (about 3.3 and 1.7 W/m² on 120 m²).
* Sensor noise: Gaussian, standard deviation 0.1 K, on the room temperature.

Hours are local standard time, as in :func:`bayes_ccr.data.weather.load_weather`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np
import pandas as pd

__all__ = ["Scenario"]


def _in_hours(index: pd.DatetimeIndex, start: float, end: float) -> np.ndarray:
    h = index.hour.to_numpy() + index.minute.to_numpy() / 60.0
    if start <= end:
        return (h >= start) & (h < end)
    return (h >= start) | (h < end)


@dataclass(frozen=True)
class Scenario:
    """Schedules and noise of an experiment (defaults in the module docstring).

    Parameters
    ----------
    setpoint_day, setpoint_night : float
        Setpoints (°C).
    day_start, day_end : float
        Hours of day [0, 24] between which the day setpoint and day gains apply.
    band_below : float
        Lower comfort bound below the setpoint (K), >= 0.
    band_above : float
        Upper comfort bound above the *day* setpoint (K), >= 0.
    price_peak, price_offpeak : float
        Electricity prices per kWh, >= 0.
    peak_start, peak_end : float
        Hours of day of the peak price.
    gains_day, gains_night : float
        Internal gains (kW), >= 0.
    noise_std : float
        Standard deviation of the sensor noise (K), >= 0.
    prices : PriceSeries or None
        A price series in place of the time-of-use tariff
        (:func:`bayes_ccr.plant.prices.load_prices`); None: the tariff.
    """

    setpoint_day: float = 21.0
    setpoint_night: float = 17.5
    day_start: float = 6.0
    day_end: float = 22.0
    band_below: float = 1.0
    band_above: float = 2.0
    price_peak: float = 0.30
    price_offpeak: float = 0.15
    peak_start: float = 7.0
    peak_end: float = 23.0
    gains_day: float = 0.4
    gains_night: float = 0.2
    noise_std: float = 0.1
    prices: Any = field(default=None)

    def __post_init__(self) -> None:
        from bayes_ccr.plant.prices import PriceSeries

        if self.prices is not None and not isinstance(self.prices, PriceSeries):
            raise ValueError(
                f"prices must be a PriceSeries or None, got {self.prices!r}"
            )
        for f in fields(self):
            if f.name == "prices":
                continue
            v = getattr(self, f.name)
            if not isinstance(v, int | float) or not math.isfinite(v):
                raise ValueError(f"{f.name} must be a finite number, got {v!r}")
        for name in ("day_start", "day_end", "peak_start", "peak_end"):
            if not 0 <= getattr(self, name) <= 24:
                raise ValueError(f"{name} must be an hour in [0, 24]")
        for name in (
            "band_below",
            "band_above",
            "price_peak",
            "price_offpeak",
            "gains_day",
            "gains_night",
            "noise_std",
        ):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")

    @classmethod
    def constant(cls, setpoint: float = 21.0, **kwargs: float) -> Scenario:
        """A scenario with one setpoint at all hours."""
        return cls(setpoint_day=setpoint, setpoint_night=setpoint, **kwargs)

    def is_day(self, index: pd.DatetimeIndex) -> np.ndarray:
        """Boolean mask of the day hours."""
        return _in_hours(pd.DatetimeIndex(index), self.day_start, self.day_end)

    def setpoint(self, index: pd.DatetimeIndex) -> np.ndarray:
        """Setpoint (°C) at each time."""
        return np.where(self.is_day(index), self.setpoint_day, self.setpoint_night)

    def comfort_bounds(self, index: pd.DatetimeIndex) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper comfort bounds (°C) at each time."""
        lower = self.setpoint(index) - self.band_below
        upper = np.full(len(index), self.setpoint_day + self.band_above)
        return lower, np.maximum(upper, lower)

    def price(self, index: pd.DatetimeIndex) -> np.ndarray:
        """Electricity price per kWh at each time (of the step starting there).

        With ``prices``, NaN where the series does not reach (a plant prices its
        whole weather year up front; a run checks its own window).
        """
        if self.prices is not None:
            return self.prices.at(pd.DatetimeIndex(index), outside="nan")
        peak = _in_hours(pd.DatetimeIndex(index), self.peak_start, self.peak_end)
        return np.where(peak, self.price_peak, self.price_offpeak)

    def internal_gains(self, index: pd.DatetimeIndex) -> np.ndarray:
        """Internal gains (kW) at each time."""
        return np.where(self.is_day(index), self.gains_day, self.gains_night)
