"""The 8 calendar pseudo-inputs of the paper's §4 (weather forecasting features)."""

from __future__ import annotations

import pandas as pd

__all__ = ["CALENDAR_FEATURES", "calendar_features"]

CALENDAR_FEATURES = (
    "hour",
    "day_of_week",
    "quarter",
    "month",
    "year",
    "day_of_year",
    "day_of_month",
    "week_of_year",
)


def calendar_features(index: pd.DatetimeIndex) -> pd.DataFrame:
    """Hour, day of week (Monday = 0), quarter, month, year, day of year,
    day of month and ISO week of year for each timestamp, as float columns.

    Parameters
    ----------
    index : pandas.DatetimeIndex

    Returns
    -------
    pandas.DataFrame indexed like ``index`` with the columns of ``CALENDAR_FEATURES``.
    """
    if not isinstance(index, pd.DatetimeIndex):
        raise TypeError(
            f"calendar_features needs a DatetimeIndex, got {type(index).__name__}"
        )
    frame = pd.DataFrame(
        {
            "hour": index.hour + index.minute / 60.0,
            "day_of_week": index.day_of_week,
            "quarter": index.quarter,
            "month": index.month,
            "year": index.year,
            "day_of_year": index.day_of_year,
            "day_of_month": index.day,
            "week_of_year": index.isocalendar().week.to_numpy(),
        },
        index=index,
    )
    return frame.astype(float)
