"""One weather variable, three names: the weather frame's, the plant's, the dataset's.

:func:`bayes_ccr.data.weather.load_weather` names a variable ``temp_air``, the
plant's history ``t_ambient`` and the experiment-2 dataset (and so a fitted
model's inputs) ``ambient_temperature [C]``. This table is the one place that
says which names belong together; it imports nothing, so every layer can use it.
"""

from __future__ import annotations

from collections.abc import Iterable

__all__ = [
    "DATASET_TO_WEATHER",
    "HISTORY_TO_DATASET",
    "WEATHER_TO_HISTORY",
    "WEATHER_VARIABLES",
    "weather_names",
]

#: (weather frame, plant history, dataset) names of each weather variable.
WEATHER_VARIABLES: tuple[tuple[str, str, str], ...] = (
    ("temp_air", "t_ambient", "ambient_temperature [C]"),
    ("temp_ground", "t_ground", "ground_temperature [C]"),
    ("ghi", "ghi", "global_irradiance [W/m2]"),
    ("dni", "dni", "direct_irradiance [W/m2]"),
    ("dhi", "dhi", "diffuse_irradiance [W/m2]"),
)

#: Weather frame column -> plant history column.
WEATHER_TO_HISTORY = {weather: hist for weather, hist, _ in WEATHER_VARIABLES}

#: Plant history column -> dataset column.
HISTORY_TO_DATASET = {hist: data for _, hist, data in WEATHER_VARIABLES}

#: Dataset column -> weather frame column.
DATASET_TO_WEATHER = {data: weather for weather, _, data in WEATHER_VARIABLES}


def weather_names(columns: Iterable[str]) -> list[str]:
    """Weather frame names of dataset columns; other names pass unchanged."""
    return [DATASET_TO_WEATHER.get(c, c) for c in columns]
