"""Time columns: EnergyPlus dates without a year, and ordinary timestamps.

EnergyPlus writes `` MM/DD`` (daily) or `` MM/DD  HH:MM:SS`` (hourly and finer,
with ``24:00:00`` for midnight at the end of a day), and no year. A multi-year
run restarts at ``01/01``. The loader gives such dates an explicit year:
``base_year`` for the first row, one more each time the calendar wraps. A wrap
is ``12/31`` followed by ``01/01`` on the next row and nothing else: any other
step backwards is a row out of order, reported as such (not a new year).
The default base year 2001 is not a leap year, matching EnergyPlus' 365-day
weather years; a ``02/29`` in a non-leap year is an error, not a guess.

Ordinary timestamps are read in one format per column, never guessed:

* ISO 8601 (``2021-01-15 06:00``, ``2021-01-15T06:00:00+01:00``) and
  year-first ``2021/01/15`` are unambiguous.
* ``a/b/yyyy`` (also with ``.`` or ``-``) is day/month or month/day. A row with
  a field above 12 settles the order for the whole column; when no row does
  (``01/02/2021`` ... ``12/02/2021``) the column is refused until the caller
  names the format (``date_format="%d/%m/%Y"``). Two-digit years are refused.
* Anything else is read by pandas when every cell parses (``Jan 15 2021``).

Mixed styles in one column, or UTC offsets on some rows and not others, are
errors. :func:`regular_step` checks that rows are evenly spaced, which lagged
features assume.
"""

from __future__ import annotations

import re

import numpy as np
import pandas as pd

__all__ = [
    "DEFAULT_BASE_YEAR",
    "TimeParseError",
    "format_timedelta",
    "looks_like_energyplus",
    "parse_energyplus_dates",
    "parse_month_day",
    "parse_timestamps",
    "regular_step",
]

DEFAULT_BASE_YEAR = 2001
_EPLUS = re.compile(
    r"^\s*(\d{1,2})/(\d{1,2})(?:\s+(\d{1,2}):(\d{2})(?::(\d{2}))?)?\s*$"
)
_ISO = re.compile(
    r"^\d{4}-\d{1,2}-\d{1,2}"
    r"(?:[T ]\d{1,2}(?::\d{2}(?::\d{2}(?:\.\d+)?)?)?)?"
    r"\s*(?P<tz>Z|[+-]\d{2}(?::?\d{2})?)?$"
)
_YEAR_FIRST = re.compile(r"^\d{4}[/.]\d{1,2}[/.]\d{1,2}(?:[T ].*)?$")
_DAY_MONTH = re.compile(r"^(\d{1,2})([/.-])(\d{1,2})\2(\d{2,4})(?:[T ,]+(.*))?$")
_MONTH_DAY = re.compile(r"^\s*(\d{1,2})-(\d{1,2})\s*$")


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

    The year starts at ``base_year`` and grows by one where a ``12/31`` row is
    followed by a ``01/01`` row. Other backward steps are left in place, so the
    caller's order check reports them at their row.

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
        if prev == (12, 31) and (month, day) == (1, 1):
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


def parse_timestamps(
    values: pd.Series, date_format: str | None = None
) -> pd.DatetimeIndex:
    """Parse ordinary timestamps in one format per column (see the module notes).

    Parameters
    ----------
    values : Series of str (or datetimes, returned as they are)
    date_format : str, optional
        A ``strptime`` format such as ``"%d/%m/%Y %H:%M"`` (or ``"ISO8601"``);
        every cell must match it. None detects the format and refuses an
        ambiguous one.

    Returns
    -------
    DatetimeIndex named ``time``; UTC offsets, when every row has one, are
    converted to UTC (tz-naive).

    Raises
    ------
    TimeParseError
        For the first cell that does not parse, a column mixing styles, or
        day/month dates that no row disambiguates.
    """
    if pd.api.types.is_datetime64_any_dtype(values):
        return _naive(pd.DatetimeIndex(values, name="time"))
    text = pd.Series(
        ["" if v is None else str(v).strip() for v in values], dtype=object
    )
    if date_format is not None:
        return _parse_with(
            text, date_format, f"does not match date_format={date_format!r}"
        )
    styles = {"ISO 8601": _ISO, "year/month/day": _YEAR_FIRST, "a/b/yyyy": _DAY_MONTH}
    style = next(
        (
            (name, i)
            for i, cell in enumerate(text)
            for name, pat in styles.items()
            if pat.match(cell)
        ),
        None,
    )
    if style is None:  # month names and the like: pandas, cell by cell
        return _parse_with(text, "mixed", "cannot be read as a timestamp")
    name, ref = style
    pattern = styles[name]
    for i, cell in enumerate(text):
        if pattern.match(cell):
            continue
        if any(p.match(cell) for p in styles.values()):
            raise TimeParseError(
                i,
                f"{cell!r} is written in another style than row {ref + 1} "
                f"({text.iloc[ref]!r}); use one date format per column",
            )
        raise TimeParseError(i, f"cannot read {cell!r} as a timestamp")
    if name == "ISO 8601":
        return _parse_iso(text)
    if name == "year/month/day":
        return _parse_with(text, "mixed", "cannot be read as a timestamp")
    return _parse_day_month(text)


def _naive(index: pd.DatetimeIndex) -> pd.DatetimeIndex:
    if index.tz is not None:
        index = index.tz_convert("UTC").tz_localize(None)
    return index.rename("time")


def _parse_with(text: pd.Series, fmt: str, what: str, **kw: object) -> pd.DatetimeIndex:
    parsed = pd.to_datetime(text, errors="coerce", format=fmt, **kw)  # type: ignore[call-overload]
    bad = np.flatnonzero(pd.isna(parsed).to_numpy())
    if bad.size:
        i = int(bad[0])
        cell = text.iloc[i]
        if what == "cannot be read as a timestamp":
            raise TimeParseError(i, f"cannot read {cell!r} as a timestamp")
        raise TimeParseError(i, f"{cell!r} {what}")
    return _naive(pd.DatetimeIndex(parsed, name="time"))


def _parse_iso(text: pd.Series) -> pd.DatetimeIndex:
    has_tz: bool | None = None
    for i, cell in enumerate(text):
        m = _ISO.match(cell)
        tz = m is not None and m["tz"] is not None
        if has_tz is None:
            has_tz = tz
        elif tz != has_tz:
            raise TimeParseError(
                i,
                f"{cell!r} {'has' if tz else 'has no'} UTC offset but row 1 "
                f"({text.iloc[0]!r}) {'has' if has_tz else 'has none'}",
            )
    return _parse_with(
        text, "ISO8601", "is not a valid ISO 8601 time", utc=bool(has_tz)
    )


def _parse_day_month(text: pd.Series) -> pd.DatetimeIndex:
    """``a/b/yyyy`` dates: the order must follow from the data, or be given."""
    first = text.iloc[0]
    sep = _DAY_MONTH.match(first)[2]  # type: ignore[index]
    a = np.empty(len(text), dtype=int)
    b = np.empty(len(text), dtype=int)
    for i, cell in enumerate(text):
        m = _DAY_MONTH.match(cell)
        if m is None or m[2] != sep:  # another separator: another format
            raise TimeParseError(
                i,
                f"{cell!r} is not written like row 1 ({first!r}); "
                "use one date format per column",
            )
        if len(m[4]) != 4:
            raise TimeParseError(
                i,
                f"{cell!r} has a two-digit year, which bayes-ccr does not guess; "
                f"pass date_format='%d{sep}%m{sep}%y' (or the format it is in)",
            )
        a[i], b[i] = int(m[1]), int(m[3])
    both = np.flatnonzero((a > 12) & (b > 12))
    if both.size:
        i = int(both[0])
        raise TimeParseError(i, f"{text.iloc[i]!r} has no month (both fields > 12)")
    day_first, month_first = bool((a > 12).any()), bool((b > 12).any())
    fmt_d = f"%d{sep}%m{sep}%Y"
    fmt_m = f"%m{sep}%d{sep}%Y"
    if day_first and month_first:
        i, j = int(np.flatnonzero(a > 12)[0]), int(np.flatnonzero(b > 12)[0])
        raise TimeParseError(
            max(i, j),
            f"day/month order changes within the column: {text.iloc[i]!r} "
            f"(row {i + 1}) is day first, {text.iloc[j]!r} (row {j + 1}) month first",
        )
    if not (day_first or month_first):
        raise TimeParseError(
            0,
            f"dates such as {first!r} are ambiguous (day/month or month/day) and no "
            f"row settles it; pass date_format='{fmt_d}' or date_format='{fmt_m}' "
            "(add the time of day, e.g. ' %H:%M', if the cells have one)",
        )
    return _parse_with(
        text, "mixed", "cannot be read as a timestamp", dayfirst=day_first
    )


def regular_step(
    index: pd.DatetimeIndex,
) -> tuple[pd.Timedelta | None, int | None]:
    """The step of evenly spaced times, and the first row breaking it.

    Parameters
    ----------
    index : DatetimeIndex, strictly increasing

    Returns
    -------
    step : Timedelta or None
        The most common spacing (None with fewer than two rows).
    bad_row : int or None
        0-based row whose distance from the row before differs from ``step``,
        None when every row is ``step`` after the one before.
    """
    if len(index) < 2:
        return None, None
    deltas = np.diff(index.to_numpy().astype("datetime64[ns]").astype(np.int64))
    values, counts = np.unique(deltas, return_counts=True)
    step = int(values[np.argmax(counts)])
    off = np.flatnonzero(deltas != step)
    bad = int(off[0]) + 1 if off.size else None
    return pd.Timedelta(step, unit="ns"), bad


def format_timedelta(td: pd.Timedelta) -> str:
    """``15min``, ``1h``, ``12h30min``, ``59d``: a step as people write it."""
    total = int(td.total_seconds())
    if total <= 0 or total != td.total_seconds():
        return str(td)
    parts = []
    for unit, size in (("d", 86400), ("h", 3600), ("min", 60), ("s", 1)):
        if total >= size:
            parts.append(f"{total // size}{unit}")
            total %= size
    return "".join(parts)


def parse_month_day(text: str, what: str = "start") -> tuple[int, int]:
    """Read ``MM-DD`` (one- or two-digit fields) as ``(month, day)``.

    Any other form (a year, a time, a lone number, an empty string) is refused
    rather than completed: ``"12"`` is not December 1st.

    Raises
    ------
    ValueError
        Naming ``what`` and the text, when it is not a day of a 365-day year.
    """
    m = _MONTH_DAY.match(str(text))
    if m is None:
        raise ValueError(f"{what} must be MM-DD (e.g. 01-15), got {text!r}")
    month, day = int(m[1]), int(m[2])
    try:
        pd.Timestamp(year=2001, month=month, day=day)  # a 365-day year, as TMY
    except ValueError as exc:
        raise ValueError(
            f"{what} must be MM-DD, a day of a 365-day year (no 02-29), got {text!r}"
        ) from exc
    return month, day
