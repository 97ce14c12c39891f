"""The Greensboro TMY year and its held-out block, shared by the forecaster tests.

The block is 2021-10-15 .. 2021-11-15, with 2-day gaps either side so no
training target lies next to a test origin.
"""

from __future__ import annotations

import pandas as pd
import pytest

from bayes_ccr.data.weather import load_weather

TEST_START, TEST_END = "2021-10-15", "2021-11-15"
GAP_START, GAP_END = "2021-10-13", "2021-11-18"


@pytest.fixture(scope="session")
def greensboro() -> pd.DataFrame:
    """Hourly Greensboro TMY weather."""
    return load_weather("greensboro", step="1h")


@pytest.fixture(scope="session")
def train(greensboro) -> pd.DataFrame:  # type: ignore[no-untyped-def]
    """The year without the held-out block and its gaps."""
    w = greensboro
    return w[(w.index < GAP_START) | (w.index >= GAP_END)]


@pytest.fixture(scope="session")
def held_out_origins(greensboro) -> pd.DatetimeIndex:  # type: ignore[no-untyped-def]
    """Forecast origins every 12 h inside the held-out block."""
    return greensboro.loc[TEST_START:TEST_END].index[::12]


@pytest.fixture(scope="session")
def beats_persistence(greensboro, held_out_origins):  # type: ignore[no-untyped-def]
    """Check: air-temperature RMSE below both persistences at 6 h and 24 h.

    Returns a function ``forecaster -> skill table`` (``forecast_skill``'s).
    """
    from bayes_ccr.forecast import forecast_skill

    def check(forecaster):  # type: ignore[no-untyped-def]
        skill = forecast_skill(
            forecaster, greensboro, held_out_origins, 24, ["temp_air"], leads=[6, 24]
        )
        r = skill.set_index(["forecaster", "lead"])["rmse"]
        for lead in (6, 24):
            best = min(r["persistence_daily", lead], r["persistence_last", lead])
            assert r[type(forecaster).__name__, lead] < best, skill
        return skill

    return check
