"""Time columns: EnergyPlus dates without a year, and ordinary timestamps.

EnergyPlus writes `` MM/DD`` (daily) or `` MM/DD  HH:MM:SS`` (hourly and finer,
with ``24:00:00`` for midnight at the end of a day), and no year. A multi-year
run restarts at ``01/01``. The loader gives such dates an explicit year:
``base_year`` for the first row, one more each time the calendar wraps.
The default base year 2001 is not a leap year, matching EnergyPlus' 365-day
weather years; a ``02/29`` in a non-leap year is an error, not a guess.
"""

from __future__ import annotations

import re

import numpy as np
import pandas as pd

__all__ = ["DEFAULT_BASE_YEAR", "parse_energyplus_dates", "parse_timestamps"]

DEFAULT_BASE_YEAR = 2001
_EPLUS = re.compile(
    r"^\s*(\d{1,2})/(\d{1,2})(?:\s+(\d{1,2}):(\d{2})(?::(\d{2}))?)?\s*$"
)


class TimeParseError(ValueError):
    """A time cell could not be read; ``row`` is its 0-based data row."""

    def __init__(self, row: int, message: str) -> None:
        super().__init__(message)
        self.row = row


def looks_like_energyplus(values: pd.Series) -> bool:
    """True when the first non-empty cell has the EnergyPlus ``MM/DD`` form."""
    for v in values:
        if isinstance(v, str) and v.strip():
            return _EPLUS.match(v) is not None
    return False


def parse_energyplus_dates(
    values: pd.Series, base_year: int = DEFAULT_BASE_YEAR
) -> pd.DatetimeIndex:
    """Turn EnergyPlus ``MM/DD[  HH:MM:SS]`` cells into timestamps with years.

    Raises
    ------
    TimeParseError
        For a cell that does not parse or names a date that does not exist.
    """
    out: list[pd.Timestamp] = []
    year = base_year
    prev: tuple[int, int] | None = None
    for i, cell in enumerate(values):
        m = _EPLUS.match(cell) if isinstance(cell, str) else None
        if m is None:
            raise TimeParseError(i, f"cannot read {cell!r} as an EnergyPlus date MM/DD")
        month, day = int(m[1]), int(m[2])
        hour = int(m[3]) if m[3] else 0
        minute = int(m[4]) if m[4] else 0
        if prev is not None and (month, day) < prev:
            year += 1  # the calendar wrapped: next simulation year
        prev = (month, day)
        try:
            ts = pd.Timestamp(year=year, month=month, day=day)
        except ValueError as exc:
            raise TimeParseError(
                i, f"{cell.strip()!r} is not a date in {year}: {exc}"
            ) from exc
        if not (0 <= hour <= 24 and 0 <= minute < 60) or (hour == 24 and minute):
            raise TimeParseError(i, f"{cell.strip()!r} has an invalid time of day")
        out.append(ts + pd.Timedelta(hours=hour, minutes=minute))
    return pd.DatetimeIndex(out, name="time")


def parse_timestamps(values: pd.Series) -> pd.DatetimeIndex:
    """Parse ordinary timestamps (ISO 8601 and what pandas reads unambiguously)."""
    if pd.api.types.is_datetime64_any_dtype(values):
        return pd.DatetimeIndex(values, name="time")
    parsed = pd.to_datetime(values, errors="coerce", format="mixed")
    bad = np.flatnonzero(pd.isna(parsed).to_numpy())
    if bad.size:
        i = int(bad[0])
        raise TimeParseError(i, f"cannot read {values.iloc[i]!r} as a timestamp")
    return pd.DatetimeIndex(parsed, name="time")
