"""The ``Dataset``: named inputs, controls and target on a time index."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from bayes_ccr.data.errors import DataError
from bayes_ccr.data.schema import ColumnInfo

__all__ = ["Dataset"]


@dataclass(frozen=True)
class Dataset:
    """A validated table: inputs (exogenous, e.g. weather), controls and a target.

    Attributes
    ----------
    frame : pandas.DataFrame
        One row per time step, indexed by ``time`` (a DatetimeIndex, or a
        RangeIndex named ``step`` when the file has no time column), with the
        columns ``inputs + controls + (target,)`` under their stripped names.
    inputs, controls : tuple of str
        Feature columns; the model sees ``inputs + controls`` in that order.
    target : str
        The column to predict (room temperature in this toolkit).
    columns : dict of str to ColumnInfo
        Parsed headers (base name, unit, EnergyPlus frequency) per column.
    source : str
        Where the data came from (a path, or a description).
    n_dropped : int
        Rows removed on the caller's explicit request (``drop_invalid=True``).
    notes : tuple of str
        Things worth knowing that are not errors (constant columns, ...).
    step : Timedelta or None
        Spacing of the file's rows (checked even); None without a time column
        or when uneven rows were accepted. After ``drop_invalid`` removed rows
        the frame has gaps of several steps (:meth:`require_consecutive`).
    """

    frame: pd.DataFrame
    inputs: tuple[str, ...]
    controls: tuple[str, ...]
    target: str
    columns: dict[str, ColumnInfo]
    source: str = "<memory>"
    n_dropped: int = 0
    notes: tuple[str, ...] = field(default_factory=tuple)
    step: pd.Timedelta | None = None

    @property
    def features(self) -> list[str]:
        """Model inputs in order: ``inputs`` then ``controls``."""
        return [*self.inputs, *self.controls]

    @property
    def X(self) -> pd.DataFrame:
        """Feature table (n_samples, n_features)."""
        return self.frame[self.features]

    @property
    def y(self) -> pd.Series:
        """Target series (n_samples,)."""
        return self.frame[self.target]

    @property
    def time(self) -> pd.Index:
        """The time index."""
        return self.frame.index

    @property
    def units(self) -> dict[str, str | None]:
        """Unit of each column, None where the header gives none."""
        return {name: info.unit for name, info in self.columns.items()}

    def __len__(self) -> int:
        return len(self.frame)

    def to_numpy(self) -> tuple[np.ndarray, np.ndarray]:
        """``(X, y)`` as float64 arrays."""
        return self.X.to_numpy(dtype=float), self.y.to_numpy(dtype=float)

    def require_rows(self, n_min: int, use: str) -> None:
        """Raise a DataError unless there are at least ``n_min`` rows for ``use``."""
        if len(self) < n_min:
            raise DataError(
                f"{self.source}: {len(self)} rows, but {use} needs at least {n_min}"
            )

    def require_consecutive(self, use: str) -> None:
        """Raise a DataError if dropped rows left gaps in time (lags bridge them).

        Parameters
        ----------
        use : str
            What needs consecutive rows, for the message (e.g. "a model with lags").
        """
        if not self.n_dropped or self.step is None:
            return
        idx = pd.DatetimeIndex(self.frame.index)
        ns = idx.to_numpy().astype("datetime64[ns]").astype(np.int64)
        gaps = np.flatnonzero(np.diff(ns) != pd.Timedelta(self.step).value)
        if gaps.size:
            raise DataError(
                f"{self.source}: {self.n_dropped} dropped rows leave gaps in time "
                f"(the first after {idx[gaps[0]]}), but {use} needs consecutive "
                "rows; repair those rows instead of dropping them"
            )

    def constant_columns(self) -> list[str]:
        """Feature and target columns whose values do not vary."""
        cols = [*self.features, self.target]
        values = self.frame[cols].to_numpy(dtype=float)
        spread = np.ptp(values, axis=0) if len(values) else np.zeros(len(cols))
        return [c for c, s in zip(cols, spread, strict=True) if s == 0.0]

    def require_range(self) -> None:
        """Raise a DataError naming every constant column (scaling needs a range)."""
        const = self.constant_columns()
        if const:
            raise DataError(
                f"{self.source}: column(s) {', '.join(map(repr, const))} are constant; "
                "min-max scaling needs a range (drop them from inputs or controls)"
            )

    def summary(self) -> dict[str, Any]:
        """Schema and ranges as plain data (what ``bayes-ccr data inspect`` prints)."""

        cols = [*self.inputs, *self.controls, self.target]
        roles = ["input"] * len(self.inputs) + ["control"] * len(self.controls)
        values = self.frame[cols].to_numpy(dtype=float)
        if len(values):  # one pass over the array, not one pandas call per column
            lo, hi, mean = values.min(axis=0), values.max(axis=0), values.mean(axis=0)
        else:
            lo = hi = mean = np.full(len(cols), np.nan)
        described = [
            {
                "name": name,
                "role": role,
                "unit": self.columns[name].unit,
                "min": float(lo[j]),
                "max": float(hi[j]),
                "mean": float(mean[j]),
            }
            for j, (name, role) in enumerate(zip(cols, [*roles, "target"], strict=True))
        ]

        idx = self.frame.index
        return {
            "source": self.source,
            "n_rows": len(self),
            "n_dropped": self.n_dropped,
            "time_start": str(idx[0]) if len(idx) else None,
            "time_end": str(idx[-1]) if len(idx) else None,
            "step": None if self.step is None else str(self.step),
            "columns": described,
            "notes": list(self.notes),
        }
