"""The record keys of the receding-horizon loop: built and parsed in one place."""

from __future__ import annotations

import numpy as np
import pytest

from bayes_ccr.control.records import (
    LEAD_STEPS,
    interval_keys,
    lead_intervals,
    lead_minutes,
    median_key,
    parse_key,
)


@pytest.mark.parametrize("lead", LEAD_STEPS)
@pytest.mark.parametrize("level", [0.5, 0.9, 0.29])
def test_keys_round_trip(lead, level):
    lo, hi = interval_keys(lead, level)
    assert parse_key(lo) == (lead, "lo", round(100 * level) / 100)
    assert parse_key(hi) == (lead, "hi", round(100 * level) / 100)
    assert parse_key(median_key(lead)) == (lead, "median", None)


def test_known_spellings_and_non_keys():
    assert interval_keys(1, 0.9) == ("lead1_lo90", "lead1_hi90")
    assert median_key(24) == "lead24_median"
    for other in ("k", "mode", "lead1_lo", "lead_x_median", "decision_misfit"):
        assert parse_key(other) is None


def test_lead_minutes_from_the_control_step():
    assert [lead_minutes(k) for k in LEAD_STEPS] == [15, 60, 360, 1440]
    assert lead_minutes(3, "5min") == 15


def test_lead_intervals_skip_leads_past_the_horizon():
    temps = np.random.default_rng(0).normal(20.0, 0.5, (200, 24))
    rec = lead_intervals(temps)
    assert {parse_key(k)[0] for k in rec} == {1, 4, 24}
    lo, hi = interval_keys(4, 0.9)
    assert rec[lo] < rec[median_key(4)] < rec[hi]
    np.testing.assert_allclose(
        [rec[lo], rec[hi]], np.quantile(temps[:, 3], [0.05, 0.95]), rtol=1e-12
    )
