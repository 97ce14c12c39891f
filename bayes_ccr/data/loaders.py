"""Load tables into a validated :class:`~bayes_ccr.data.dataset.Dataset`.

Reads the paper's EnergyPlus CSVs (headers ``Key:Variable [unit](Freq)``, dates
without a year, trailing spaces, columns in any order) and generic CSV or
Parquet files with a time column. Columns are always matched by name.

Every problem raises a :class:`DataError` naming the file, the column and the
first bad row. Rows are removed only when the caller asks (``drop_invalid``),
and the count is reported in ``Dataset.n_dropped`` and a :class:`DataWarning`.
"""

from __future__ import annotations

import csv
import warnings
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
    looks_like_energyplus,
    parse_energyplus_dates,
    parse_timestamps,
)

__all__ = ["data_columns", "load_csv", "resolve_column"]

TIME_NAMES = ("date/time", "time", "timestamp", "datetime", "date")


def load_csv(
    path: str | Path,
    target: str,
    inputs: Sequence[str] | None = None,
    controls: Sequence[str] | None = None,
    time_column: str | bool | None = None,
    *,
    drop_invalid: bool = False,
    min_rows: int = 2,
    base_year: int = DEFAULT_BASE_YEAR,
) -> Dataset:
    """Load a CSV (or Parquet, by suffix) file into a validated Dataset.

    Parameters
    ----------
    path : str or Path
        A ``.csv``/``.txt`` or ``.parquet`` file.
    target : str
        Target column. Names match exactly (after stripping whitespace), else
        by the name without unit (``Zone Mean Air Temperature`` style base), else
        by a unique case-insensitive substring; an ambiguous name is an error.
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

    Returns
    -------
    Dataset

    Raises
    ------
    DataError
        For a missing file, unreadable text, missing, duplicated or ambiguous
        columns, bad cells, bad timestamps, a constant target or too few rows.
    """
    path = Path(path)
    src = str(path)
    raw, line_offset = _read_raw(path)
    if raw.shape[0] == 0:
        raise DataError(f"{src}: no data rows under the header")

    # Which columns play which role.
    time_name = _find_time_column(raw, time_column, src)
    names = [c for c in raw.columns if c != time_name]
    tgt = resolve_column(target, names, src, "target")
    ctl = [resolve_column(c, names, src, "control") for c in (controls or [])]
    if inputs is None:
        inp = [c for c in names if c != tgt and c not in ctl]
    else:
        inp = [resolve_column(c, names, src, "input") for c in inputs]
    _check_roles(inp, ctl, tgt, src)
    used = [*inp, *ctl, tgt]
    if not inp and not ctl:
        raise DataError(
            f"{src}: no input or control columns besides the target {tgt!r}"
        )

    # Numbers: every used cell must be a finite number.
    values = pd.DataFrame({c: _to_float(raw[c]) for c in used})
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
        values, raw = values.loc[keep], raw.loc[keep]
        warnings.warn(
            f"{src}: dropped {n_dropped} of {len(rows_bad)} rows with empty, "
            "non-numeric or non-finite cells (drop_invalid=True)",
            DataWarning,
            stacklevel=2,
        )

    index = _time_index(raw, time_name, src, line_offset, base_year)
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
    )
    const = ds.constant_columns()
    if tgt in const:
        raise DataError(f"{src}: target column {tgt!r} is constant; nothing to learn")
    notes = [f"constant column (no range for scaling): {c!r}" for c in const]
    ignored = [c for c in names if c not in used]
    if ignored:
        notes.append(f"columns not used: {', '.join(map(repr, ignored))}")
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
            + ", ".join(map(repr, cands))
        )
    raise DataError(
        f"{source}: {role} column {name!r} not found; columns are "
        + ", ".join(map(repr, available))
    )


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
        try:
            table = pd.read_csv(
                path,
                header=None,
                dtype=str,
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
        header = [str(c) if isinstance(c, str) else "" for c in table.iloc[0]]
        body = table.iloc[1:].reset_index(drop=True)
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
    body = body.copy()
    body.columns = stripped
    return body, offset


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
        dup = sorted({c for c in cols if cols.count(c) > 1})
        if dup:
            raise DataError(
                f"{src}: {role} column(s) listed twice: {', '.join(map(repr, dup))}"
            )
    both = sorted(set(inp) & set(ctl))
    if both:
        raise DataError(
            f"{src}: column(s) {', '.join(map(repr, both))} are both input and control"
        )


def _to_float(col: pd.Series) -> np.ndarray:
    if pd.api.types.is_numeric_dtype(col) and not pd.api.types.is_bool_dtype(col):
        return col.to_numpy(dtype=float, na_value=np.nan)
    text = col.astype(str).str.strip()
    return pd.to_numeric(text, errors="coerce").to_numpy(dtype=float)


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
    raw: pd.DataFrame, time_name: str | None, src: str, offset: int, base_year: int
) -> pd.Index:
    if time_name is None:
        return pd.RangeIndex(len(raw), name="step")
    col = raw[time_name].reset_index(drop=True)
    rows = raw.index.to_numpy()  # original positions, for messages after dropping
    try:
        if not pd.api.types.is_datetime64_any_dtype(col) and looks_like_energyplus(col):
            index = parse_energyplus_dates(col, base_year=base_year)
        else:
            index = parse_timestamps(col)
    except TimeParseError as exc:
        where = _where(int(rows[exc.row]), offset)
        raise DataError(f"{src}: column {time_name!r}, {where}: {exc}") from exc
    if index.tz is not None:
        index = index.tz_convert("UTC").tz_localize(None)
    deltas = np.diff(index.asi8)
    if deltas.size and (deltas <= 0).any():
        k = int(np.flatnonzero(deltas <= 0)[0]) + 1
        kind = "duplicated" if deltas[k - 1] == 0 else "earlier than the row before"
        where = _where(int(rows[k]), offset)
        raise DataError(
            f"{src}: column {time_name!r}, {where}: timestamp {index[k]} is {kind} "
            "(times must increase strictly)"
        )
    return index


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split())[:200]
