"""The bookkeeping of the paper experiments (the runs themselves are too long
for a test: their numbers live in reports/ and the closing notes)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest

from experiments.paper_experiment1 import staircase
from experiments.paper_experiment2 import score_surrogate, surrogate_view


def _plan(values):
    # temperature draws (n_paths, horizon): constant per step, so every
    # quantile of step j is values[j]
    return SimpleNamespace(temperature=np.tile(np.asarray(values, float), (5, 1)))


def test_surrogate_view_follows_the_plan_behind_each_applied_control() -> None:
    records = [
        {"k": 0, "mode": "fallback"},
        {"k": 1, "mode": "lm_ies"},
        {"k": 2, "mode": "replay"},
        {"k": 3, "mode": "replay"},
        {"k": 4, "mode": "plan_failed"},
        {"k": 5, "mode": "replay"},  # cannot happen after a failure; ignored
        {"k": 6, "mode": "lm_ies"},
    ]
    ctrl = SimpleNamespace(
        records=records, plans=[_plan([20.0, 20.5, 21.0]), _plan([19.0, 19.5])]
    )
    pred = surrogate_view(ctrl, 7)
    med = pred[:, 0]
    assert np.isnan(med[[0, 4, 5]]).all()
    assert med[1:4].tolist() == [20.0, 20.5, 21.0]  # offsets 0, 1, 2 of plan 1
    assert med[6] == 19.0
    assert np.array_equal(pred[:, 1], med, equal_nan=True)  # constant draws


def test_surrogate_scores_use_the_prediction_not_the_plant() -> None:
    from bayes_ccr.plant import Scenario

    idx = pd.date_range("2001-01-15 08:00", periods=4, freq="15min")
    room = np.array([21.0, 21.0, 21.0, 21.0])
    hist = pd.DataFrame(
        {"room_temperature": room, "measured_temperature": room}, index=idx
    )
    sc = Scenario()
    lo, _ = sc.comfort_bounds(idx + pd.Timedelta(minutes=15))
    # The surrogate believed the room 1 K under the band's lower edge.
    cold = np.full((4, 3), np.nan)
    cold[:, 0] = lo - 1.0
    cold[:, 1], cold[:, 2] = lo - 1.5, lo - 0.5
    s = score_surrogate(cold, hist, sc, 0.25)
    assert s["surrogate_discomfort_kh"] == pytest.approx(1.0 * 0.25 * 3)
    assert s["coverage90_as_applied"] == 0.0  # the room was never in that band
    assert s["n_planned_steps"] == 4
    none = score_surrogate(np.full((4, 3), np.nan), hist, sc, 0.25)
    assert none["surrogate_discomfort_kh"] is None


def test_the_paper_staircase() -> None:
    sp = staircase(35, "paper")
    assert sp.min() == pytest.approx(17.0, abs=0.05)
    assert sp.max() == pytest.approx(25.0, abs=0.05)
    assert staircase(35, "reachable").max() <= 20.0 + 1e-12
    with pytest.raises(ValueError, match="set-point"):
        staircase(35, "hot")
