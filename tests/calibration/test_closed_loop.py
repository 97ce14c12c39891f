"""Closed-loop calibration: realised plant temperatures inside CCR-MPC's intervals.

A receding-horizon run (LM-IES planner, poly experts fitted on 7 days of
emulator data, perfect weather) over half a day; each step records 50 % and
90 % intervals of the planned temperature at lead times of 1 step and 1 h.
The fraction of realised (measured) temperatures inside them is reported per
lead, and a per-lead conformal margin fitted on the first half of the run is
applied to the second half.  With 24 steps per half the binomial tolerance at
90 % is ±0.18, and successive steps share most of their plan, so nothing
about the level is asserted: the numbers are printed.
"""

from __future__ import annotations

import warnings

import numpy as np
import pandas as pd
import pytest

from bayes_ccr.calibration import LeadTimeConformal


@pytest.mark.slow
def test_closed_loop_interval_coverage_per_lead_is_reported(capsys) -> None:  # type: ignore[no-untyped-def]
    from bayes_ccr.control import ClosedLoopConfig, run_closed_loop_experiment
    from bayes_ccr.control.closed_loop import fit_default_model
    from bayes_ccr.data.weather import load_weather

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model, _ = fit_default_model(
            load_weather("greensboro"),
            pd.Timestamp("2021-01-20"),
            7.0,
            expert="poly",
            n_clusters=2,
            seed=0,
        )
        cfg = ClosedLoopConfig(
            days=0.5,
            controller="ccr-ies",
            start="01-20",
            horizon=16,
            blocking=4,
            train_days=7.0,
            forecast="perfect",
            method_settings={"n_members": 30, "max_iter": 4},
        )
        keep: dict = {}
        res = run_closed_loop_experiment(cfg, model=model, keep=keep)
    history, plant = keep["history"], keep["plant"]
    measured = np.r_[history["measured_temperature"].to_numpy(), plant.observe()]
    records = keep["controller"].records
    lines = []
    for level in (0.5, 0.9):
        ints = LeadTimeConformal.from_records(records, measured, (1, 4), level)
        assert set(ints) == {1, 4}
        for lead, (lo, hi, y) in ints.items():
            assert np.all(lo <= hi)
            cov = float(np.mean((y >= lo) & (y <= hi)))
            assert 0.0 <= cov <= 1.0
            half = len(y) // 2
            cal = LeadTimeConformal(level).fit({lead: (lo[:half], hi[:half], y[:half])})
            lo2, hi2 = cal.apply(lead, lo[half:], hi[half:])
            y2 = y[half:]
            before = float(np.mean((y2 >= lo[half:]) & (y2 <= hi[half:])))
            after = float(np.mean((y2 >= lo2) & (y2 <= hi2)))
            lines.append(
                f"  lead {lead:2d} ({lead * 15:3d} min), {level:.0%}: coverage "
                f"{cov:.2f} over {len(y)} steps; second half {before:.2f} -> "
                f"{after:.2f} after per-lead conformal (margin "
                f"{cal.margins_[lead]:+.3f} K, width "
                f"{np.mean(hi[half:] - lo[half:]):.3f} -> {np.mean(hi2 - lo2):.3f} K)"
            )
            if level == 0.9 and lead == 1:
                # The closed loop's own coverage_90 counts the same hits.
                assert cov == pytest.approx(res["coverage_90"])
    with capsys.disabled():
        print(
            "\nclosed-loop interval coverage (ccr-ies, 0.5 day):\n" + "\n".join(lines)
        )
