"""Load tables into a validated :class:`~bayes_ccr.data.dataset.Dataset`.

Reads the paper's EnergyPlus CSVs (headers ``Key:Variable [unit](Freq)``, dates
without a year, trailing spaces, columns in any order) and generic CSV or
Parquet files with a time column. Columns are always matched by name.

Every problem raises a :class:`DataError` naming the file, the column and the
first bad row. Rows are removed only when the caller asks (``drop_invalid``),
and the count is reported in ``Dataset.n_dropped`` and a :class:`DataWarning`.

Times are checked on every row of the file, before any row is dropped: they
must parse in one unambiguous format (:mod:`bayes_ccr.data.timeindex`),
increase strictly and, unless ``regular=False``, be evenly spaced; the step is
kept in ``Dataset.step``. The cost is linear in rows and columns (a 20,000-column
file loads in seconds).
"""

from __future__ import annotations

import csv
import warnings
from collections import Counter
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from bayes_ccr.data.dataset import Dataset
from bayes_ccr.data.errors import DataError, DataWarning
from bayes_ccr.data.schema import parse_header
from bayes_ccr.data.timeindex import (
    DEFAULT_BASE_YEAR,
    TimeParseError,
    format_timedelta,
    looks_like_energyplus,
    parse_energyplus_dates,
    parse_timestamps,
    regular_step,
)

__all__ = ["data_columns", "load_csv", "resolve_column"]

TIME_NAMES = ("date/time", "time", "timestamp", "datetime", "date")


def load_csv(
    path: str | Path,
    target: str | None,
    inputs: Sequence[str] | None = None,
    controls: Sequence[str] | None = None,
    time_column: str | bool | None = None,
    *,
    drop_invalid: bool = False,
    min_rows: int = 2,
    base_year: int = DEFAULT_BASE_YEAR,
    date_format: str | None = None,
    regular: bool = True,
) -> Dataset:
    """Load a CSV (or Parquet, by suffix) file into a validated Dataset.

    Parameters
    ----------
    path : str or Path
        A ``.csv``/``.txt`` or ``.parquet`` file.
    target : str or None
        Target column. Names match exactly (after stripping whitespace), else
        by the name without unit (``Zone Mean Air Temperature`` style base), else
        by a unique case-insensitive substring; an ambiguous name is an error.
        None takes the last column besides the time (as in the paper's files).
    inputs : sequence of str, optional
        Exogenous feature columns. Default: every column that is not the time,
        the target or a control.
    controls : sequence of str, optional
        Manipulated variables (heat-pump signals). Default: none.
    time_column : str, False or None
        The time column; None looks for ``Date/Time``, ``time``, ``timestamp``,
        ``datetime`` or ``date``, and fails if there is none; False means the
        file has no time column and rows are indexed by step number.
    drop_invalid : bool, default False
        Remove rows with empty, non-numeric, NaN or infinite cells in the used
        columns instead of raising; the count is reported.
    min_rows : int, default 2
        Fewest rows accepted (after any dropping).
    base_year : int, default 2001
        Year given to the first row of EnergyPlus dates, which carry none.
    date_format : str, optional
        ``strptime`` format of the time column (e.g. ``"%d/%m/%Y %H:%M"``).
        Default: ISO 8601 and EnergyPlus dates are recognised, and day/month
        order is taken from the data only when a row settles it.
    regular : bool, default True
        Require evenly spaced rows (what lagged features assume); a gap or an
        uneven row is an error naming the row. False accepts uneven times
        (``Dataset.step`` is then None unless the rows happen to be even).

    Returns
    -------
    Dataset

    Raises
    ------
    DataError
        For a missing file, unreadable text, missing, duplicated or ambiguous
        columns, bad cells, bad, ambiguous, unordered or unevenly spaced
        timestamps, a constant target or too few rows.
    """
    path = Path(path)
    src = str(path)
    raw, line_offset = _read_raw(path)
    if raw.shape[0] == 0:
        raise DataError(f"{src}: no data rows under the header")

    # Which columns play which role.
    time_name = _find_time_column(raw, time_column, src)
    names = [c for c in raw.columns if c != time_name]
    if target is None:
        if not names:
            raise DataError(f"{src}: no columns besides the time column")
        target = names[-1]
    tgt = resolve_column(target, names, src, "target")
    ctl = [resolve_column(c, names, src, "control") for c in (controls or [])]
    if inputs is None:
        ctl_set = set(ctl)
        inp = [c for c in names if c != tgt and c not in ctl_set]
    else:
        inp = [resolve_column(c, names, src, "input") for c in inputs]
    _check_roles(inp, ctl, tgt, src)
    used = [*inp, *ctl, tgt]
    if not inp and not ctl:
        raise DataError(
            f"{src}: no input or control columns besides the target {tgt!r}"
        )

    # Times of every row of the file, before any row is dropped.
    index, step = _time_index(
        raw, time_name, src, line_offset, base_year, date_format, regular
    )

    # Numbers: every used cell must be a finite number.
    values = pd.DataFrame(_to_floats(raw, used), columns=used)
    bad = ~np.isfinite(values.to_numpy())
    n_dropped = 0
    if bad.any():
        rows_bad = bad.any(axis=1)
        if not drop_invalid:
            i = int(np.flatnonzero(rows_bad)[0])
            j = int(np.flatnonzero(bad[i])[0])
            col = used[j]
            cell = raw[col].iloc[i]
            what = _describe_bad(cell)
            raise DataError(
                f"{src}: column {col!r}, {_where(i, line_offset)}: {what}"
                f"{_count_note(bad[:, j])} (pass drop_invalid=True to drop such rows)"
            )
        n_dropped = int(rows_bad.sum())
        keep = ~rows_bad
        values, index = values.loc[keep], index[keep]
        warnings.warn(
            f"{src}: dropped {n_dropped} of {len(rows_bad)} rows with empty, "
            "non-numeric or non-finite cells (drop_invalid=True)",
            DataWarning,
            stacklevel=2,
        )

    values.index = index
    if len(values) < min_rows:
        raise DataError(f"{src}: {len(values)} rows, at least {min_rows} needed")
    infos = {c: parse_header(c) for c in used}
    ds = Dataset(
        frame=values,
        inputs=tuple(inp),
        controls=tuple(ctl),
        target=tgt,
        columns=infos,
        source=src,
        n_dropped=n_dropped,
        step=step,
    )
    const = ds.constant_columns()
    if tgt in const:
        raise DataError(f"{src}: target column {tgt!r} is constant; nothing to learn")
    notes = [f"constant column (no range for scaling): {c!r}" for c in const]
    used_set = set(used)
    ignored = [c for c in names if c not in used_set]
    if ignored:
        shown = ", ".join(map(repr, ignored[:20]))
        more = f" and {len(ignored) - 20} more" if len(ignored) > 20 else ""
        notes.append(f"columns not used: {shown}{more}")
    if n_dropped and step is not None:
        notes.append(
            f"{n_dropped} dropped rows leave gaps in time: lagged features need "
            "consecutive rows"
        )
    return Dataset(**{**ds.__dict__, "notes": tuple(notes)})


def data_columns(path: str | Path, time_column: str | bool | None = None) -> list[str]:
    """The file's column names (stripped, in file order) other than the time column."""
    path = Path(path)
    raw, _ = _read_raw(path)
    tname = _find_time_column(raw, time_column, str(path))
    return [c for c in raw.columns if c != tname]


def resolve_column(name: str, available: Sequence[str], source: str, role: str) -> str:
    """Match a requested column name against the file's (stripped) headers.

    Exact match first, then the header without unit/frequency, then a unique
    case-insensitive substring. Raises a DataError listing what is there.
    """
    want = name.strip()
    if want in available:
        return want
    by_base = [c for c in available if parse_header(c).base == want]
    if len(by_base) == 1:
        return by_base[0]
    low = want.lower()
    hits = [c for c in available if low in c.lower()]
    if len(hits) == 1:
        return hits[0]
    if len(hits) > 1 or len(by_base) > 1:
        cands = by_base if len(by_base) > 1 else hits
        raise DataError(
            f"{source}: {role} column {name!r} is ambiguous; it matches "
            + _name_list(cands)
        )
    raise DataError(
        f"{source}: {role} column {name!r} not found; columns are "
        + _name_list(available)
    )


def _name_list(names: Sequence[str], limit: int = 30) -> str:
    shown = ", ".join(map(repr, names[:limit]))
    return shown + (f" and {len(names) - limit} more" if len(names) > limit else "")


def _read_raw(path: Path) -> tuple[pd.DataFrame, int]:
    """All cells as strings, header stripped; also the line of data row 0 minus 1."""
    src = str(path)
    if not path.exists():
        raise DataError(f"{src}: no such file")
    if path.is_dir():
        raise DataError(f"{src}: is a directory, not a data file")
    suffix = path.suffix.lower()
    if suffix == ".parquet":
        try:
            frame = pd.read_parquet(path)
        except Exception as exc:  # pyarrow raises many types for a bad file
            raise DataError(f"{src}: not a readable Parquet file ({exc})") from exc
        if isinstance(frame.index, pd.DatetimeIndex):
            frame = frame.reset_index(names=frame.index.name or "time")
        header = [str(c) for c in frame.columns]
        body = frame
        offset = -1  # no lines in a Parquet file
    elif suffix in {".csv", ".txt", ""}:
        _check_separator(path)
        try:
            table = pd.read_csv(
                path,
                header=None,
                dtype=object,
                keep_default_na=False,
                encoding="utf-8-sig",
                skip_blank_lines=True,
            )
        except pd.errors.EmptyDataError as exc:
            raise DataError(f"{src}: the file is empty") from exc
        except (
            pd.errors.ParserError,
            UnicodeDecodeError,
            csv.Error,
            ValueError,
        ) as exc:
            raise DataError(
                f"{src}: not a readable CSV file ({_one_line(exc)})"
            ) from exc
        # One 2-D object block: pandas' per-column costs (a block per column)
        # made a 20,000-column file take seconds in every later step.
        cells = table.to_numpy(dtype=object)
        header = [str(c) if isinstance(c, str) else "" for c in cells[0]]
        body = pd.DataFrame(cells[1:], dtype=object)
        offset = 2  # data row 0 is line 2 (header is line 1, blank lines aside)
    else:
        raise DataError(
            f"{src}: unknown file type {path.suffix!r}; use .csv or .parquet"
        )

    stripped = [h.strip() for h in header]
    for i, h in enumerate(stripped):
        if not h:
            raise DataError(f"{src}: column {i + 1} has an empty header")
    seen: dict[str, int] = {}
    for i, h in enumerate(stripped):
        if h in seen:
            raise DataError(
                f"{src}: duplicated column {h!r} (columns {seen[h] + 1} and {i + 1})"
            )
        seen[h] = i
    body = body.set_axis(stripped, axis=1)
    return body, offset


def _check_separator(path: Path) -> None:
    """Refuse a file whose header is split by ';' or tabs instead of commas."""
    try:
        with path.open("rb") as f:
            head = f.read(1 << 16)
    except OSError as exc:
        raise DataError(f"{path}: cannot read ({_one_line(exc)})") from exc
    first = next(
        (ln for ln in head.decode("utf-8-sig", "replace").splitlines() if ln.strip()),
        "",
    )
    for sep, name in ((";", "semicolons (';')"), ("\t", "tabs")):
        if first.count(sep) > first.count(","):
            raise DataError(
                f"{path}: the header is separated by {name}, not commas; "
                "bayes-ccr reads comma-separated files with '.' decimals "
                "(re-save the file with ',' separators)"
            )


def _find_time_column(
    raw: pd.DataFrame, time_column: str | bool | None, src: str
) -> str | None:
    if time_column is False:
        return None
    if isinstance(time_column, str):
        return resolve_column(time_column, list(raw.columns), src, "time")
    if time_column is True:
        raise DataError(f"{src}: time_column must be a column name, None or False")
    for c in raw.columns:
        if c.lower() in TIME_NAMES:
            return c
    raise DataError(
        f"{src}: no time column found (looked for {', '.join(TIME_NAMES)}); "
        "pass time_column=NAME, or time_column=False for a file without one"
    )


def _check_roles(inp: list[str], ctl: list[str], tgt: str, src: str) -> None:
    for role, cols in (("input", inp), ("control", ctl)):
        if tgt in cols:
            raise DataError(f"{src}: target {tgt!r} is also listed as an {role}")
        dup = sorted(c for c, n in Counter(cols).items() if n > 1)
        if dup:
            raise DataError(
                f"{src}: {role} column(s) listed twice: {', '.join(map(repr, dup))}"
            )
    both = sorted(set(inp) & set(ctl))
    if both:
        raise DataError(
            f"{src}: column(s) {', '.join(map(repr, both))} are both input and control"
        )


def _to_floats(raw: pd.DataFrame, used: list[str]) -> np.ndarray:
    """Cells of the used columns as floats (n_rows, n_used); bad cells are NaN.

    Text is parsed in one ``to_numeric`` call over every text cell: one call
    per column cost about a millisecond each, 20 s for a 20,000-column file.
    """
    out = np.empty((len(raw), len(used)), dtype=float)
    where = raw.columns.get_indexer(pd.Index(used))
    dtypes = raw.dtypes.to_numpy()[where]
    text_cols = []
    for j, dt in enumerate(dtypes):
        if pd.api.types.is_numeric_dtype(dt) and not pd.api.types.is_bool_dtype(dt):
            out[:, j] = raw.iloc[:, where[j]].to_numpy(dtype=float, na_value=np.nan)
        else:
            text_cols.append(j)
    if text_cols:
        block = raw.iloc[:, where[text_cols]]
        cells = pd.Series(block.to_numpy(dtype=object).ravel(order="F"), dtype=object)
        parsed = pd.to_numeric(cells.astype(str).str.strip(), errors="coerce")
        out[:, text_cols] = parsed.to_numpy(dtype=float).reshape(
            (len(raw), len(text_cols)), order="F"
        )
    return out


def _describe_bad(cell: object) -> str:
    if cell is None or (isinstance(cell, float) and np.isnan(cell)):
        return "missing value (NaN)"
    text = str(cell).strip()
    if not text:
        return "empty cell"
    low = text.lower()
    if low in {"nan", "na", "n/a", "null", "none"}:
        return f"missing value {text!r}"
    if low.lstrip("+-") in {"inf", "infinity"}:
        return f"infinite value {text!r}"
    return f"non-numeric value {text[:40]!r}"


def _count_note(bad_col: np.ndarray) -> str:
    n = int(bad_col.sum())
    return f"; {n} bad cells in this column" if n > 1 else ""


def _where(i: int, line_offset: int) -> str:
    if line_offset < 0:
        return f"row {i + 1}"
    return f"row {i + 1} (line {i + line_offset})"


def _time_index(
    raw: pd.DataFrame,
    time_name: str | None,
    src: str,
    offset: int,
    base_year: int,
    date_format: str | None,
    regular: bool,
) -> tuple[pd.Index, pd.Timedelta | None]:
    """The time index of every row and its step (None when there is no time)."""
    if time_name is None:
        return pd.RangeIndex(len(raw), name="step"), None
    col = raw[time_name].reset_index(drop=True)
    eplus = (
        date_format is None
        and not pd.api.types.is_datetime64_any_dtype(col)
        and looks_like_energyplus(col)
    )
    try:
        if eplus:
            index = parse_energyplus_dates(col, base_year=base_year)
        else:
            index = parse_timestamps(col, date_format=date_format)
    except TimeParseError as exc:
        where = _where(exc.row, offset)
        raise DataError(f"{src}: column {time_name!r}, {where}: {exc}") from exc
    ns = index.to_numpy().astype("datetime64[ns]").astype(np.int64)
    deltas = np.diff(ns)
    if deltas.size and (deltas <= 0).any():
        k = int(np.flatnonzero(deltas <= 0)[0]) + 1
        kind = "duplicated" if deltas[k - 1] == 0 else "earlier than the row before"
        hint = (
            "; EnergyPlus dates carry no year, and only 12/31 followed by 01/01 "
            "starts a new one"
            if eplus and kind != "duplicated"
            else ""
        )
        raise DataError(
            f"{src}: column {time_name!r}, {_where(k, offset)}: timestamp "
            f"{str(col.iloc[k]).strip()!r} ({index[k]}) is {kind} "
            f"(times must increase strictly{hint})"
        )
    step, bad = regular_step(pd.DatetimeIndex(index))
    if bad is not None:
        if regular:
            assert step is not None
            gap = pd.Timedelta(int(deltas[bad - 1]), unit="ns")
            n_off = int((deltas != step.value).sum())
            raise DataError(
                f"{src}: column {time_name!r}, {_where(bad, offset)}: "
                f"{str(col.iloc[bad]).strip()!r} is {format_timedelta(gap)} after "
                f"the row before, but the rows are {format_timedelta(step)} apart "
                f"elsewhere ({n_off} uneven step{'s' if n_off > 1 else ''}); rows "
                "must be evenly spaced: fill the gap or resample the file"
            )
        step = None
    return index, step


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split())[:200]
