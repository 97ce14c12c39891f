"""Weather fixtures shared by the plant tests (loaded once per session)."""

from __future__ import annotations

import pandas as pd
import pytest

from bayes_ccr.data.weather import load_weather


@pytest.fixture(scope="session")
def greensboro() -> pd.DataFrame:
    return load_weather("greensboro")


@pytest.fixture(scope="session")
def sandpoint() -> pd.DataFrame:
    return load_weather("sandpoint")


@pytest.fixture(scope="session")
def greensboro_5min() -> pd.DataFrame:
    return load_weather("greensboro", step="5min")
