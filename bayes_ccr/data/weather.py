"""Weather for the plant emulator: pvlib's TMY3 files or a user CSV.

``load_weather("greensboro" | "sandpoint" | path, step="15min")`` returns one
year (or the user's span) of weather on a regular grid, as a
:class:`pandas.DataFrame` with a tz-naive :class:`~pandas.DatetimeIndex` in the
site's local *standard* time (no daylight saving). Columns and units:

================== ======== ====================================================
column             unit     meaning
================== ======== ====================================================
temp_air           °C       dry-bulb air temperature
temp_dew           °C       dew-point temperature (where present)
temp_wet_bulb      °C       wet-bulb temperature, Stull (2011) from temp_air, RH
relative_humidity  %        relative humidity
pressure           mbar     station pressure (where present)
wind_speed         m/s      wind speed
wind_direction     deg      wind direction (interpolated on the unit circle)
ghi                W/m²     global horizontal irradiance
dni                W/m²     direct normal irradiance
dhi                W/m²     diffuse horizontal irradiance
ghi_infrared       W/m²     horizontal infrared (user CSV only; TMY3 lacks it)
temp_ground        °C       ground temperature at ``GROUND_DEPTH`` (Kusuda)
================== ======== ====================================================

The frame's ``attrs`` carry ``site``, ``latitude``, ``longitude``, ``tz_hours``
(offset of local standard time from UTC) and ``source``.

TMY3 specifics
--------------
* A typical meteorological year splices months from different years (1980s
  and 1990s). Every row gets the single year :data:`TMY_YEAR` (2021, not a
  leap year), so the index runs 2021-01-01 00:00 to 2021-12-31 23:45 at 15 min.
* TMY3 stamps are hour-ending in local standard time: the row at 01:00 holds
  irradiance *integrated over* 00:00-01:00 and temperatures, humidity and wind
  *observed at* 01:00. Irradiance is therefore placed at the mid-hour (00:30)
  and instantaneous quantities at the stamp before interpolation.
* Resampling is linear interpolation, periodic over the year (Dec 31 23:00
  joins Jan 1 01:00), so irradiance stays non-negative by construction
  (values are clipped at zero as well, guarding against rounding). The hourly
  means are not conserved exactly by linear interpolation; the error is small
  next to TMY's own uncertainty.

Ground temperature
------------------
Kusuda & Achenbach (1965): ``T(z, t) = T_m - A exp(-z/d) cos(ω (t - t_0) - z/d)``
with ``ω = 2π/365 d``, damping depth ``d = sqrt(2 α / ω)``. ``T_m``, ``A`` and
``t_0`` are the mean, amplitude and phase of the first annual harmonic of the
site's daily-mean air temperature, fitted by least squares (the surface is
taken to follow the air). Depth :data:`GROUND_DEPTH` = 2 m, soil diffusivity
:data:`SOIL_DIFFUSIVITY` = 0.05 m²/day (5.8e-7 m²/s, a moist loam), giving
d = 2.41 m, damping exp(-z/d) = 0.44 and a lag of about 48 days.

User CSV
--------
A ``time`` column (dates in one unambiguous format, see
:mod:`bayes_ccr.data.timeindex`; day/month order is never guessed), strictly
increasing, and at least the columns ``temp_air, ghi, dni, dhi`` (names may
carry a unit in brackets, ``"temp_air [C]"``; the bracket is dropped; the
values must be in the units of the table above). Optional: the other columns
above. ``temp_ground`` is computed when absent, which needs at least
:data:`MIN_DAYS_FOR_GROUND` days of data to fit the annual harmonic.

The file is put on the grid by linear interpolation, which bridges at most
:data:`MAX_GAP` between two rows: a longer gap (missing days) is an error
naming the row, not a straight line drawn through it. Every value must be
finite and within :data:`PLAUSIBLE_RANGES` (a physical range per column: an
air temperature of 280 is kelvin, not °C, and is refused with that hint).
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pandas as pd

from bayes_ccr.data.errors import DataError

__all__ = [
    "GROUND_DEPTH",
    "MAX_GAP",
    "MIN_DAYS_FOR_GROUND",
    "PLAUSIBLE_RANGES",
    "SITES",
    "SOIL_DIFFUSIVITY",
    "TMY_YEAR",
    "ground_temperature",
    "load_weather",
    "parse_step",
    "wet_bulb_stull",
]

TMY_YEAR = 2021
GROUND_DEPTH = 2.0  # m
SOIL_DIFFUSIVITY = 0.05  # m²/day
MIN_DAYS_FOR_GROUND = 300
#: Longest span between two rows of a user CSV that interpolation may bridge.
MAX_GAP = pd.Timedelta("3h")
#: Plausible range (inclusive) of each user-CSV column in its documented unit:
#: the extremes measured on Earth, widened a little; irradiance may dip slightly
#: below zero in pyranometer data (clipped to zero after the check).
PLAUSIBLE_RANGES: dict[str, tuple[float, float]] = {
    "temp_air": (-90.0, 60.0),
    "temp_dew": (-100.0, 40.0),
    "relative_humidity": (0.0, 100.5),
    "pressure": (300.0, 1100.0),
    "wind_speed": (0.0, 115.0),
    "wind_direction": (0.0, 360.0),
    "ghi": (-20.0, 1500.0),
    "dni": (-20.0, 1500.0),
    "dhi": (-20.0, 1000.0),
    "ghi_infrared": (0.0, 700.0),
    "temp_ground": (-50.0, 50.0),
}
_UNITS = {
    "temp_air": "°C",
    "temp_dew": "°C",
    "relative_humidity": "%",
    "pressure": "mbar",
    "wind_speed": "m/s",
    "wind_direction": "deg",
    "ghi": "W/m²",
    "dni": "W/m²",
    "dhi": "W/m²",
    "ghi_infrared": "W/m²",
    "temp_ground": "°C",
}

# File names inside the installed pvlib's data folder.
SITES = {"greensboro": "723170TYA.CSV", "sandpoint": "703165TY.csv"}

_INSTANT = [
    "temp_air",
    "temp_dew",
    "relative_humidity",
    "pressure",
    "wind_speed",
]
_IRRADIANCE = ["ghi", "dni", "dhi"]
_REQUIRED_USER = ["temp_air", "ghi", "dni", "dhi"]
_OPTIONAL_USER = [
    "temp_dew",
    "relative_humidity",
    "pressure",
    "wind_speed",
    "wind_direction",
    "ghi_infrared",
    "temp_ground",
]
_ORDER = [
    "temp_air",
    "temp_dew",
    "temp_wet_bulb",
    "relative_humidity",
    "pressure",
    "wind_speed",
    "wind_direction",
    "ghi",
    "dni",
    "dhi",
    "ghi_infrared",
    "temp_ground",
]
_HOURS_PER_YEAR = 8760.0


def parse_step(step: str | pd.Timedelta) -> pd.Timedelta:
    """Validate a time step: positive, at most one hour, dividing the hour.

    Raises
    ------
    DataError
        If ``step`` cannot be parsed or does not divide 60 minutes exactly.
    """
    try:
        td = pd.Timedelta(step)
    except (ValueError, TypeError) as exc:
        raise DataError(f"step {step!r} is not a time span such as '15min'") from exc
    hour = pd.Timedelta("1h")
    if td <= pd.Timedelta(0) or td > hour or hour % td != pd.Timedelta(0):
        raise DataError(
            f"step {step!r} must be positive and divide one hour exactly "
            "(e.g. '5min', '15min', '30min', '1h')"
        )
    return td


def wet_bulb_stull(temp_air: np.ndarray, relative_humidity: np.ndarray) -> np.ndarray:
    """Wet-bulb temperature (°C) by Stull (2011, J. Appl. Meteor. Climatol. 50:2267).

    An empirical fit at sea-level pressure, accurate to about ±0.3 K for
    RH 5-99 % and -20 to 50 °C; RH is clipped to [5, 99] % and the result to
    at most the dry-bulb temperature.
    """
    t = np.asarray(temp_air, dtype=float)
    rh = np.clip(np.asarray(relative_humidity, dtype=float), 5.0, 99.0)
    tw = (
        t * np.arctan(0.151977 * np.sqrt(rh + 8.313659))
        + np.arctan(t + rh)
        - np.arctan(rh - 1.676331)
        + 0.00391838 * rh**1.5 * np.arctan(0.023101 * rh)
        - 4.686035
    )
    return np.minimum(tw, t)


def ground_temperature(
    temp_air: pd.Series,
    depth: float = GROUND_DEPTH,
    diffusivity: float = SOIL_DIFFUSIVITY,
) -> pd.Series:
    """Kusuda-type ground temperature at ``depth`` from an air-temperature series.

    Parameters
    ----------
    temp_air : Series with a DatetimeIndex
        Air temperature (°C) covering at least ``MIN_DAYS_FOR_GROUND`` days.
    depth : float
        Depth below the surface (m), non-negative.
    diffusivity : float
        Soil thermal diffusivity (m²/day), positive.

    Returns
    -------
    Series on the same index (°C).
    """
    if depth < 0 or not np.isfinite(depth):
        raise DataError(f"depth must be a non-negative number of metres, got {depth}")
    if diffusivity <= 0 or not np.isfinite(diffusivity):
        raise DataError(f"diffusivity must be positive (m²/day), got {diffusivity}")
    daily = temp_air.resample("1D").mean().dropna()
    # Abscissa of each daily mean: the mean time of that day's samples.
    secs = pd.Series(
        (temp_air.index - temp_air.index[0]).total_seconds(), index=temp_air.index
    )
    day = secs.resample("1D").mean().loc[daily.index].to_numpy() / 86400.0
    if len(daily) < MIN_DAYS_FOR_GROUND:
        raise DataError(
            f"temp_ground needs at least {MIN_DAYS_FOR_GROUND} days of air "
            f"temperature to fit the annual harmonic, got {len(daily)}; "
            "supply a temp_ground column instead"
        )
    omega = 2 * np.pi / 365.0
    design = np.column_stack(
        [np.ones_like(day), np.cos(omega * day), np.sin(omega * day)]
    )
    (mean, a, b), *_ = np.linalg.lstsq(design, daily.to_numpy(), rcond=None)
    # a cos + b sin = -A cos(ω (t - t0)) with A = |(a, b)|: the coldest day is t0.
    amp = float(np.hypot(a, b))
    phase = float(np.arctan2(-b, -a))  # ω t0
    damp = np.sqrt(2 * diffusivity / omega)
    t = secs.to_numpy() / 86400.0
    tg = mean - amp * np.exp(-depth / damp) * np.cos(omega * t - phase - depth / damp)
    return pd.Series(tg, index=temp_air.index, name="temp_ground")


def _interp_periodic(hours: np.ndarray, src_hours: np.ndarray, values: np.ndarray):
    return np.interp(hours, src_hours, values, period=_HOURS_PER_YEAR)


def _check_finite(df: pd.DataFrame, where: str) -> None:
    bad = [c for c in df.columns if not np.all(np.isfinite(df[c].to_numpy(float)))]
    if bad:
        raise DataError(f"{where}: missing or non-finite values in column(s) {bad}")


def _load_tmy(site: str, step: pd.Timedelta) -> pd.DataFrame:
    import pvlib
    from pvlib.iotools import read_tmy3

    path = Path(pvlib.__file__).parent / "data" / SITES[site]
    raw, meta = read_tmy3(str(path), coerce_year=TMY_YEAR, map_variables=True)
    if len(raw) != 8760:
        raise DataError(f"{path}: expected 8760 hourly rows, got {len(raw)}")
    # Hours after Jan 1 00:00 local standard time, hour-ending stamps 1..8760.
    stamp = (
        raw.index.tz_localize(None) - pd.Timestamp(f"{TMY_YEAR}-01-01")
    ).total_seconds().to_numpy() / 3600.0
    cols = [c for c in [*_INSTANT, "wind_direction", *_IRRADIANCE] if c in raw.columns]
    hourly = raw[cols].astype(float)
    # TMY3 marks missing values by -9900; the columns used here should have none.
    hourly = hourly.mask(hourly <= -9000)
    _check_finite(hourly, f"{path.name}")
    index = pd.date_range(
        f"{TMY_YEAR}-01-01", f"{TMY_YEAR + 1}-01-01", freq=step, inclusive="left"
    )
    hours = (index - index[0]).total_seconds().to_numpy() / 3600.0
    out = {}
    for c in cols:
        v = hourly[c].to_numpy()
        if c in _IRRADIANCE:
            out[c] = np.clip(_interp_periodic(hours, stamp - 0.5, v), 0.0, None)
        elif c == "wind_direction":
            rad = np.deg2rad(v)
            s = _interp_periodic(hours, stamp, np.sin(rad))
            co = _interp_periodic(hours, stamp, np.cos(rad))
            out[c] = np.rad2deg(np.arctan2(s, co)) % 360.0
        else:
            out[c] = _interp_periodic(hours, stamp, v)
    df = pd.DataFrame(out, index=index)
    df.index.name = "time"
    df.attrs.update(
        site=site,
        latitude=float(meta["latitude"]),
        longitude=float(meta["longitude"]),
        tz_hours=float(meta["TZ"]),
        source=str(path),
    )
    return df


def _strip_unit(name: str) -> str:
    return re.sub(r"\s*\[.*\]\s*$", "", str(name)).strip()


def _load_user_csv(path: Path, step: pd.Timedelta) -> pd.DataFrame:
    from bayes_ccr.data.loaders import _check_separator
    from bayes_ccr.data.timeindex import (
        TimeParseError,
        format_timedelta,
        parse_timestamps,
    )

    _check_separator(path)
    try:
        raw = pd.read_csv(path, dtype=str, keep_default_na=False)
    except (OSError, ValueError, UnicodeDecodeError) as exc:
        raise DataError(f"{path}: cannot read as CSV ({exc})") from exc
    raw.columns = [_strip_unit(c) for c in raw.columns]
    if "time" not in raw.columns:
        raise DataError(f"{path}: no 'time' column (columns: {list(raw.columns)})")
    missing = [c for c in _REQUIRED_USER if c not in raw.columns]
    if missing:
        raise DataError(f"{path}: required weather column(s) {missing} missing")

    def where(i: int) -> str:
        return f"row {i + 1} (line {i + 2})"

    try:
        times = parse_timestamps(raw["time"])
    except TimeParseError as exc:
        raise DataError(f"{path}: column 'time', {where(exc.row)}: {exc}") from exc
    if len(times) < 2:
        raise DataError(f"{path}: 'time' must be strictly increasing with >= 2 rows")
    ns = times.to_numpy().astype("datetime64[ns]").astype(np.int64)
    deltas = np.diff(ns)
    if (deltas <= 0).any():
        k = int(np.flatnonzero(deltas <= 0)[0]) + 1
        kind = "duplicated" if deltas[k - 1] == 0 else "earlier than the row before"
        raise DataError(
            f"{path}: column 'time', {where(k)}: {raw['time'].iloc[k]!r} is {kind} "
            "(times must increase strictly)"
        )
    long = np.flatnonzero(deltas > MAX_GAP.value)
    if long.size:
        k = int(long[0]) + 1
        gap = pd.Timedelta(int(deltas[k - 1]), unit="ns")
        raise DataError(
            f"{path}: column 'time', {where(k)}: {raw['time'].iloc[k]!r} is "
            f"{format_timedelta(gap)} after the row before ({long.size} such "
            f"gap{'s' if long.size > 1 else ''}); interpolation bridges at most "
            f"{format_timedelta(MAX_GAP)}: fill the missing rows"
        )
    cols = [c for c in [*_REQUIRED_USER, *_OPTIONAL_USER] if c in raw.columns]
    data = pd.DataFrame(
        {
            c: pd.to_numeric(raw[c].str.strip(), errors="coerce").to_numpy(float)
            for c in cols
        },
        index=times,
    )
    for c in cols:
        v = data[c].to_numpy()
        bad = np.flatnonzero(~np.isfinite(v))
        if bad.size:
            i = int(bad[0])
            raise DataError(
                f"{path}: column {c!r}, {where(i)}: {raw[c].iloc[i]!r} is not a "
                f"finite number ({bad.size} such cell{'s' if bad.size > 1 else ''})"
            )
        lo, hi = PLAUSIBLE_RANGES[c]
        out_of = np.flatnonzero((v < lo) | (v > hi))
        if out_of.size:
            i = int(out_of[0])
            hint = (
                " (kelvin? give °C)"
                if _UNITS[c] == "°C" and 200.0 <= v[i] <= 350.0
                else ""
            )
            raise DataError(
                f"{path}: column {c!r}, {where(i)}: {v[i]:g} lies outside the "
                f"plausible range {lo:g} .. {hi:g} {_UNITS[c]}{hint} "
                f"({out_of.size} such value{'s' if out_of.size > 1 else ''})"
            )
    index = pd.date_range(times[0].ceil(step), times[-1], freq=step)
    if len(index) < 2:
        raise DataError(f"{path}: span too short for step {step}")
    x = (times - times[0]).total_seconds().to_numpy()
    xi = (index - times[0]).total_seconds().to_numpy()
    out = {}
    for c in cols:
        v = data[c].to_numpy(float)
        if c == "wind_direction":
            rad = np.deg2rad(v)
            s, co = np.interp(xi, x, np.sin(rad)), np.interp(xi, x, np.cos(rad))
            out[c] = np.rad2deg(np.arctan2(s, co)) % 360.0
        else:
            out[c] = np.interp(xi, x, v)
        if c in (*_IRRADIANCE, "ghi_infrared"):
            out[c] = np.clip(out[c], 0.0, None)
    df = pd.DataFrame(out, index=index)
    df.index.name = "time"
    df.attrs.update(
        site=path.stem,
        latitude=np.nan,
        longitude=np.nan,
        tz_hours=np.nan,
        source=str(path),
    )
    return df


def load_weather(
    source: str | Path, step: str | pd.Timedelta = "15min"
) -> pd.DataFrame:
    """Load weather on a regular grid.

    Parameters
    ----------
    source : {"greensboro", "sandpoint"} or path
        A TMY3 site shipped with pvlib (Greensboro NC, USAF 723170; Sand Point
        AK, USAF 703165) or a path to a user CSV (see the module docstring).
    step : str or Timedelta
        Grid step; must divide one hour (default 15 minutes).

    Returns
    -------
    DataFrame
        Indexed by local standard time (tz-naive); columns and units as in the
        module docstring. TMY sites span the year :data:`TMY_YEAR`.

    Raises
    ------
    DataError
        Unknown site, bad step, missing or non-finite weather, bad user CSV.
    """
    td = parse_step(step)
    key = str(source).strip().lower()
    if key in SITES:
        df = _load_tmy(key, td)
    else:
        path = Path(source)
        if path.suffix.lower() != ".csv" or not path.is_file():
            raise DataError(
                f"unknown weather source {source!r}: use one of {sorted(SITES)} "
                "or the path of an existing .csv file"
            )
        df = _load_user_csv(path, td)
    if "relative_humidity" in df.columns:
        df["temp_wet_bulb"] = wet_bulb_stull(
            df["temp_air"].to_numpy(), df["relative_humidity"].to_numpy()
        )
    if "temp_ground" not in df.columns:
        df["temp_ground"] = ground_temperature(df["temp_air"]).to_numpy()
    df = df[[c for c in _ORDER if c in df.columns]]
    _check_finite(df, f"weather {source!r}")
    return df
