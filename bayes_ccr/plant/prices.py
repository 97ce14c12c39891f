"""Electricity prices as data: a price series from any CSV, or BOPTEST's profiles.

A :class:`PriceSeries` holds one price per row of a regular time grid, each
row's price applying from its time until the next row's. It is matched to
the plant's times by **time of year** (seconds since 1 January 00:00 of the
time's year), because the weather is a typical year: a series of another
year, or of none (seconds from 1 January, as BOPTEST writes them), prices the
same hours. A series that covers a whole year wraps around at its end.

On a control step of length c, the price of a step is the mean of the rows
that cover it when the series' step divides c (15-min prices on an hourly
control step), or the one row that holds it when c divides the series' step
(hourly spot prices on 15-min steps). Any other step is refused.

BOPTEST's ``bestest_hydronic_heat_pump`` case prices electricity three ways
(:data:`BOPTEST_PROFILES`): ``constant`` (0.2535 EUR/kWh), ``dynamic`` (a
day/night tariff) and ``highly_dynamic`` (the Belpex spot price plus fees,
from -0.30 to 0.32 EUR/kWh: some hours pay the consumer). Their file,
``boptest_prices.csv`` (see ``../shared/data/README.md`` for its licence), is
looked up at ``$BAYES_CCR_BOPTEST_PRICES``, then at
``../shared/data/boptest_prices.csv`` beside the project; it is not shipped.

Prices may be negative everywhere in the toolkit: the control objective's
energy term handles them (:mod:`bayes_ccr.control.problem`).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from bayes_ccr.data.errors import DataError

__all__ = [
    "BOPTEST_FILE_ENV",
    "BOPTEST_PROFILES",
    "PriceSeries",
    "boptest_prices_path",
    "load_prices",
]

#: Profile name -> column of BOPTEST's ``prices.csv``.
BOPTEST_PROFILES = {
    "constant": "PriceElectricPowerConstant",
    "dynamic": "PriceElectricPowerDynamic",
    "highly_dynamic": "PriceElectricPowerHighlyDynamic",
}

#: Environment variable naming BOPTEST's price file.
BOPTEST_FILE_ENV = "BAYES_CCR_BOPTEST_PRICES"

_TIME_NAMES = ("time", "timestamp", "datetime", "date", "date/time")
_YEAR_S = 365 * 86400.0


@dataclass(frozen=True, eq=False)
class PriceSeries:
    """Prices on a regular grid, matched to times by time of year.

    Parameters
    ----------
    seconds : ndarray (n,)
        Time of year of each row (seconds since 1 January 00:00), increasing
        by ``step_s``.
    price : ndarray (n,)
        Price per kWh from that time on (may be negative).
    step_s : float
        Grid step in seconds.
    name : str
        Where it came from (shown in results).
    """

    seconds: np.ndarray
    price: np.ndarray
    step_s: float
    name: str = "prices"
    _wraps: bool = field(init=False, repr=False)

    def __post_init__(self) -> None:
        s = np.asarray(self.seconds, dtype=float)
        p = np.asarray(self.price, dtype=float)
        if s.ndim != 1 or s.shape != p.shape or len(s) < 2:
            raise DataError("a price series needs at least 2 rows of time and price")
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(s))):
            raise DataError("a price series must be finite")
        if not np.allclose(np.diff(s), self.step_s, rtol=0, atol=1e-6):
            raise DataError("a price series must be on a regular grid")
        object.__setattr__(self, "seconds", s)
        object.__setattr__(self, "price", p)
        span = s[-1] - s[0] + self.step_s
        object.__setattr__(self, "_wraps", bool(span >= _YEAR_S - 1e-6))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, PriceSeries):
            return NotImplemented
        return (
            self.step_s == other.step_s
            and np.array_equal(self.seconds, other.seconds)
            and np.array_equal(self.price, other.price)
        )

    def __hash__(self) -> int:
        return hash((self.name, len(self.price), float(self.price.sum())))

    @property
    def step(self) -> pd.Timedelta:
        """The grid step."""
        return pd.Timedelta(seconds=self.step_s)

    def check_step(self, control_step: str | pd.Timedelta) -> None:
        """Raise a DataError unless the grid step and ``control_step`` nest."""
        c = pd.Timedelta(control_step).total_seconds()
        p = self.step_s
        if not (_divides(p, c) or _divides(c, p)):
            raise DataError(
                f"{self.name}: row 2 (time {self.seconds[1]:g} s) sets a price step "
                f"of {self.step}, which neither divides the control step "
                f"{pd.Timedelta(seconds=c)} nor is a whole number of them"
            )

    def at(
        self,
        index: pd.DatetimeIndex,
        step: str | pd.Timedelta | None = None,
        *,
        outside: str = "raise",
    ) -> np.ndarray:
        """The price of each control step starting at ``index``.

        Parameters
        ----------
        index : DatetimeIndex
            Step start times.
        step : str or Timedelta, optional
            Control step length; default the spacing of ``index`` (15 min for a
            single time).
        outside : {"raise", "nan"}
            A time the series does not cover: a DataError, or NaN (a plant
            precomputing its whole weather year; the closed loop checks its
            window up front).
        """
        idx = pd.DatetimeIndex(index)
        if len(idx) == 0:
            return np.empty(0)
        if step is None:
            step = idx[1] - idx[0] if len(idx) > 1 else pd.Timedelta("15min")
        self.check_step(step)
        c = pd.Timedelta(step).total_seconds()
        toy = _time_of_year(idx)
        s0, p, n = self.seconds[0], self.step_s, len(self.price)
        n_sub = max(1, round(c / p)) if _divides(p, c) else 1
        offsets = toy[:, None] - s0 + p * np.arange(n_sub)[None, :]
        if self._wraps:
            # A year's series (BOPTEST's repeats 1 January at its end): the
            # year wraps at 365 days, rows past it are never needed.
            offsets = np.mod(offsets + s0, _YEAR_S) - s0
        rows = np.floor(offsets / p + 1e-9).astype(int)
        miss = (rows < 0).any(1) | (rows >= n).any(1)
        if miss.any() and outside == "nan":
            out = np.full(len(idx), np.nan)
            ok = ~miss
            out[ok] = self.price[rows[ok]].mean(axis=1)
            return out
        if miss.any():
            bad = idx[int(np.argmax(miss))]
            raise DataError(
                f"{self.name} covers {_fmt(s0)} .. {_fmt(s0 + n * p)} of the year, "
                f"not {bad} (time of year {_fmt(float(_time_of_year(bad)[0]))})"
            )
        return np.asarray(self.price[rows].mean(axis=1))


def _divides(a: float, b: float) -> bool:
    """Whether a divides b (both in seconds, to a millisecond)."""
    if a <= 0:
        return False
    q = b / a
    return abs(q - round(q)) < 1e-6 and round(q) >= 1


def _time_of_year(idx: pd.DatetimeIndex | pd.Timestamp) -> np.ndarray:
    i = pd.DatetimeIndex([idx]) if isinstance(idx, pd.Timestamp) else idx
    jan1 = i.normalize() - pd.to_timedelta(i.day_of_year - 1, unit="D")
    return np.asarray((i - jan1).total_seconds(), dtype=float)


def _fmt(seconds: float) -> str:
    d, rest = divmod(seconds, 86400.0)
    return f"day {int(d)} + {pd.Timedelta(seconds=rest)}"


def boptest_prices_path() -> Path:
    """Where BOPTEST's ``boptest_prices.csv`` is (module docstring), or fail."""
    env = os.environ.get(BOPTEST_FILE_ENV)
    candidates = [Path(env)] if env else []
    root = Path(__file__).resolve().parents[2]
    candidates.append(root.parent / "shared" / "data" / "boptest_prices.csv")
    for c in candidates:
        if c.is_file():
            return c
    raise DataError(
        "BOPTEST's price profiles need boptest_prices.csv (not shipped): set "
        f"{BOPTEST_FILE_ENV} to its path, or give the CSV itself; looked in "
        + ", ".join(str(c) for c in candidates)
    )


def load_prices(
    source: str | Path,
    *,
    column: str | None = None,
    control_step: str | pd.Timedelta = "15min",
) -> PriceSeries:
    """A price series from a BOPTEST profile name or a CSV file.

    Parameters
    ----------
    source : str or Path
        ``"constant"``, ``"dynamic"``, ``"highly_dynamic"`` (BOPTEST's
        profiles), or a CSV path, optionally ``"path.csv:column"``.
    column : str, optional
        The price column of a CSV with more than one; default the only
        column besides the time.
    control_step : str or Timedelta
        The step the prices will be used on; the series' step must divide it
        or be a whole number of them.

    Returns
    -------
    PriceSeries

    Raises
    ------
    DataError
        Naming the row: a non-numeric or missing cell, a time that goes
        backwards or repeats, a gap (a step longer than the series' step), a
        step that does not nest with ``control_step``.

    Notes
    -----
    The time column is the one named ``time``, ``timestamp``, ``datetime``,
    ``date`` or ``date/time`` (any case), else the first column. Numbers are
    seconds since 1 January 00:00 (BOPTEST's convention); text is parsed as
    date-times and reduced to time of year.
    """
    key = str(source)
    if key in BOPTEST_PROFILES:
        path = boptest_prices_path()
        column = BOPTEST_PROFILES[key]
        name = f"BOPTEST {key}"
    else:
        path = Path(key)
        if not path.is_file() and ":" in key:
            head, _, col = key.rpartition(":")
            if Path(head).is_file():
                path, column = Path(head), column or col
        if not path.is_file():
            raise DataError(
                f"price source {key!r} is neither a BOPTEST profile "
                f"({', '.join(BOPTEST_PROFILES)}) nor a CSV file"
            )
        name = path.name if column is None else f"{path.name}:{column}"
    try:
        frame = pd.read_csv(path, dtype=str, keep_default_na=False)
    except (OSError, pd.errors.ParserError, UnicodeDecodeError) as exc:
        raise DataError(f"cannot read the price file {path}: {exc}") from exc
    return _from_frame(frame, column, pd.Timedelta(control_step), name)


def _from_frame(
    frame: pd.DataFrame, column: str | None, control_step: pd.Timedelta, name: str
) -> PriceSeries:
    cols = [str(c) for c in frame.columns]
    if len(cols) < 2 or len(frame) < 2:
        raise DataError(
            f"{name}: a price CSV needs a time column, a price column and at "
            "least 2 rows"
        )
    lowered = [c.strip().lower() for c in cols]
    t_col = next((cols[i] for i, c in enumerate(lowered) if c in _TIME_NAMES), cols[0])
    others = [c for c in cols if c != t_col]
    if column is None:
        if len(others) != 1:
            raise DataError(
                f"{name}: {len(others)} price columns ({', '.join(others)}); "
                "name one (column=, or path.csv:column)"
            )
        column = others[0]
    if column not in others:
        raise DataError(
            f"{name}: no price column {column!r}; the file has {', '.join(others)}"
        )
    raw_t = frame[t_col].str.strip()
    raw_p = frame[column].str.strip()
    price = pd.to_numeric(raw_p, errors="coerce").to_numpy(dtype=float)
    bad = ~np.isfinite(price)
    if bad.any():
        i = int(np.argmax(bad))
        raise DataError(
            f"{name}: row {i + 1} (line {i + 2}), column {column!r}: "
            f"{raw_p.iloc[i]!r} is not a finite number"
        )
    numeric = pd.to_numeric(raw_t, errors="coerce")
    if numeric.iloc[0] == numeric.iloc[0]:  # the first time is a number: seconds
        if numeric.isna().any():
            i = int(np.argmax(numeric.isna().to_numpy()))
            raise DataError(
                f"{name}: row {i + 1} (line {i + 2}), column {t_col!r}: "
                f"{raw_t.iloc[i]!r} is neither seconds nor a date-time like the "
                "rows before"
            )
        seconds = numeric.to_numpy(dtype=float)
    else:
        times = pd.to_datetime(raw_t, errors="coerce", format="mixed")
        if times.isna().any():
            i = int(np.argmax(times.isna().to_numpy()))
            raise DataError(
                f"{name}: row {i + 1} (line {i + 2}), column {t_col!r}: "
                f"{raw_t.iloc[i]!r} is neither seconds nor a date-time"
            )
        t = pd.DatetimeIndex(times)
        seconds = _time_of_year(t) + 0.0
        # A series running into the next year keeps counting.
        years = (t.year - t.year[0]).to_numpy()
        seconds = seconds + years * _YEAR_S
    steps = np.diff(seconds)
    if np.any(steps <= 0):
        i = int(np.argmax(steps <= 0)) + 1
        raise DataError(
            f"{name}: row {i + 1} (line {i + 2}): time {raw_t.iloc[i]!r} does not "
            f"come after the row before ({raw_t.iloc[i - 1]!r})"
        )
    step = float(np.min(steps))
    off = np.abs(steps - step) > 1e-6
    if off.any():
        i = int(np.argmax(off)) + 1
        gap = steps[i - 1]
        what = "a gap" if gap > step else "an uneven step"
        raise DataError(
            f"{name}: row {i + 1} (line {i + 2}) at time {raw_t.iloc[i]!r} leaves "
            f"{what} of {pd.Timedelta(seconds=gap)} after the row before (the "
            f"series' step is {pd.Timedelta(seconds=step)}); fill the missing rows"
        )
    series = PriceSeries(seconds=seconds, price=price, step_s=step, name=name)
    series.check_step(control_step)
    return series
