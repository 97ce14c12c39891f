"""Night mask for irradiance forecasts.

Where the site is known (``latitude``, ``longitude``, ``tz_hours`` in the
weather frame's ``attrs``, as :func:`bayes_ccr.data.weather.load_weather` sets
them), a time counts as night when pvlib's apparent solar elevation is below
zero at the time itself and 1.5 h either side. The margin covers TMY3's
hour-averaged irradiance, which the loader places at mid-hour and interpolates,
so irradiance can be positive up to 1.5 h from sunrise or sunset. Without
coordinates the mask falls back to the slots of the day whose irradiance was
zero on every training day.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

__all__ = ["night_mask", "solar_elevation"]

_MARGIN = pd.Timedelta("90min")


def solar_elevation(
    index: pd.DatetimeIndex, latitude: float, longitude: float, tz_hours: float
) -> np.ndarray:
    """Apparent solar elevation (degrees) at local-standard-time stamps."""
    from pvlib.solarposition import get_solarposition

    utc = (index - pd.Timedelta(hours=float(tz_hours))).tz_localize("UTC")
    pos = get_solarposition(utc, latitude, longitude, method="nrel_numpy")
    return pos["apparent_elevation"].to_numpy(float)


def night_mask(
    index: pd.DatetimeIndex, site: dict[str, float], night_slots: np.ndarray
) -> np.ndarray:
    """Boolean array, True where irradiance must be zero.

    Parameters
    ----------
    index : DatetimeIndex
        Local standard time, tz-naive.
    site : dict
        ``latitude``, ``longitude``, ``tz_hours``; NaN when unknown.
    night_slots : bool array of shape (steps_per_day,)
        Fallback: slots of the day that were dark on every training day.
    """
    lat, lon, tz = (site.get(k, np.nan) for k in ("latitude", "longitude", "tz_hours"))
    if np.all(np.isfinite([lat, lon, tz])):
        elev = np.max(
            [
                solar_elevation(index + d, lat, lon, tz)
                for d in (-_MARGIN, pd.Timedelta(0), _MARGIN)
            ],
            axis=0,
        )
        return elev < 0.0
    n = night_slots.size
    step = pd.Timedelta("1D") / n
    slot = np.asarray((index - index.normalize()) // step, dtype=int)
    return night_slots[slot]
