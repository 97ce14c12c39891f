"""A user weather CSV frame (``name [unit]`` headers, hourly), for loader and CLI tests."""

from __future__ import annotations

import numpy as np
import pandas as pd


def user_weather_frame(
    n_hours: int,
    *,
    start: str = "2021-01-01",
    seed: int = 1,
    extra: dict[str, object] | None = None,
) -> pd.DataFrame:
    """Random hourly air temperature and irradiance, 70 % humidity, plus ``extra``.

    ``extra`` maps further headers to a value or an array of ``n_hours``.
    """
    index = pd.date_range(start, periods=n_hours, freq="1h")
    rng = np.random.default_rng(seed)
    frame = pd.DataFrame(
        {
            "time": index.strftime("%Y-%m-%d %H:%M"),
            "temp_air [C]": 5 + rng.normal(0, 3, n_hours),
            "ghi [W/m2]": np.clip(rng.normal(100, 80, n_hours), 0, None),
            "dni [W/m2]": np.clip(rng.normal(100, 80, n_hours), 0, None),
            "dhi [W/m2]": np.clip(rng.normal(50, 30, n_hours), 0, None),
            "relative_humidity [%]": np.full(n_hours, 70.0),
        }
    )
    for name, value in (extra or {}).items():
        frame[name] = value
    return frame
