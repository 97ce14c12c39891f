"""Calendar pseudo-inputs and blocked splits."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from bayes_ccr.data import (
    CALENDAR_FEATURES,
    blocked_splits,
    calendar_features,
    distinct_prefix,
    load_csv,
    weather_groups,
)


def test_calendar_known_values():
    idx = pd.DatetimeIndex(["2021-01-04 13:30", "2021-12-31 00:00"])
    f = calendar_features(idx)
    assert tuple(f.columns) == CALENDAR_FEATURES
    assert f.iloc[0].to_dict() == {
        "hour": 13.5,
        "day_of_week": 0.0,  # a Monday
        "quarter": 1.0,
        "month": 1.0,
        "year": 2021.0,
        "day_of_year": 4.0,
        "day_of_month": 4.0,
        "week_of_year": 1.0,
    }
    assert f.iloc[1]["day_of_year"] == 365.0
    assert f.iloc[1]["week_of_year"] == 52.0
    with pytest.raises(TypeError, match="DatetimeIndex"):
        calendar_features(pd.RangeIndex(3))


def test_blocked_splits_are_contiguous_and_cover():
    tests = []
    for train, test in blocked_splits(100, 6, gap=2):
        assert np.all(np.diff(test) == 1)
        assert not set(train) & set(test)
        lo, hi = test[0], test[-1]
        assert not np.any((train >= lo - 2) & (train <= hi + 2))
        tests.append(test)
    allt = np.concatenate(tests)
    np.testing.assert_array_equal(allt, np.arange(100))
    sizes = [len(t) for t in tests]
    assert max(sizes) - min(sizes) <= 1


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"n_samples": 10, "n_splits": 1}, "n_splits"),
        ({"n_samples": 3, "n_splits": 4}, "fewer than"),
        ({"n_samples": 10, "n_splits": 2, "gap": -1}, "gap"),
        ({"n_samples": 10, "n_splits": 2, "groups": np.zeros(3)}, "groups"),
    ],
)
def test_blocked_splits_bad_args(kwargs, match):
    with pytest.raises(ValueError, match=match):
        list(blocked_splits(**kwargs))


def test_weather_groups_and_prefix():
    w = np.array([[1.0, 2.0], [3.0, 4.0], [1.0, 2.0 + 1e-9], [5.0, 6.0]])
    g = weather_groups(w)
    assert g.tolist() == [0, 1, 0, 2]
    assert distinct_prefix(w) == 2


def test_splitter_never_shares_weather_days(gshp_path):
    """GSHP's second year repeats the first year's weather: with weather groups,
    no test day's weather may appear in its training set."""
    ds = load_csv(gshp_path, target="Zone Mean Air Temperature")
    weather = ds.X.iloc[:, :9].to_numpy()
    groups = weather_groups(weather)
    assert distinct_prefix(weather) == 366
    for train, test in blocked_splits(len(ds), 6, groups=groups):
        assert not set(groups[train]) & set(groups[test])
    # Negative control: without groups, the naive blocked split does leak.
    leaks = [
        len(set(groups[train]) & set(groups[test]))
        for train, test in blocked_splits(len(ds), 6)
    ]
    assert min(leaks) > 100
