"""Closed-loop calibration: realised plant temperatures inside CCR-MPC's intervals.

A receding-horizon run on the plant emulator: CCR-MPC with a 96-step (24 h)
horizon, ES-MDA (16 members, 2 assimilations, 12 control blocks of 2 h),
degree-1 polynomial experts with a softmax gate fitted on 7 days of emulator
data before the window, perfect weather, over 2 days (192 steps; 3 days cost
half as much again and only narrowed the lead-1 tolerance from 0.09 to 0.07).
Every step records 50 % and 90 % intervals of its planned temperature 1 step,
1 h, 6 h and 24 h ahead (``LEAD_STEPS``); each is scored against what the
plant's sensor read that many steps later.  At 24 h 89 intervals mature.

What is asserted, and why only that: the effective sample size of the hit
series is n_eff = min(n / k, ESS) (see :mod:`bayes_ccr.calibration.closed_loop`),
measured 157 at lead 1 but 45 at 1 h, 7 at 6 h and 1 at 24 h.  The lead-1
coverage is tested against the binomial tolerance at its n_eff at both
levels, widened by the scatter of the model's noise estimate from its
training rows and at a family-wise false-alarm rate of 1e-3 for the two
levels (``tests.tolerance``), with a negative control (the same intervals
shrunk to a quarter of their width must fail); every lead is reported with its
n_eff.  Measured (base seed 0), 90 % intervals: coverage 0.913 at 1 step, then
0.44 at 1 h, 0.37 at 6 h, 0.39 at 24 h (3 days: 0.907, 0.43, 0.39, 0.35).  The
1-h shortfall is far outside its tolerance (±0.16) and
is reported, not asserted: it is a finding about the planned trajectories, not
a property to keep (candidate causes, not yet separated: the re-planned
controls differ from the plan's, and a degree-1 model's multi-step error is
not in its one-step variance).  A per-lead conformal
margin fitted on the first half of the run is applied to the second half and
reported (0.42 -> 0.91 at 1 h, at 3.1x the width); blocks of a closed loop are
not exchangeable, so nothing is asserted about it.
"""

from __future__ import annotations

import warnings

import numpy as np
import pandas as pd
import pytest

from bayes_ccr.calibration import (
    LeadTimeConformal,
    coverage_tolerance,
    effective_sample_size,
    lead_coverage,
    lead_table,
)
from tests.seeds import seeded
from tests.tolerance import fitted_coverage_sd, z_crit

LEADS = (1, 4, 24, 96)
DAYS = 2.0


@pytest.fixture(scope="module")
def closed_loop_run():  # type: ignore[no-untyped-def]
    from bayes_ccr.ccr import BayesianCCR
    from bayes_ccr.control import (
        ClosedLoopConfig,
        DynamicModel,
        default_spec,
        run_closed_loop_experiment,
    )
    from bayes_ccr.data.weather import load_weather
    from bayes_ccr.plant import HeatPump
    from bayes_ccr.plant.generator import generate_dataset

    t0 = pd.Timestamp("2021-01-20")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        data = generate_dataset(
            load_weather("greensboro"),
            days=7.0,
            start=t0 - pd.Timedelta(days=7),
            heat_pump=HeatPump.default("gshp"),
            seed=seeded(0),
        ).set_index("time")
        est = BayesianCCR(
            gate="softmax",
            expert="poly",
            n_clusters=2,
            random_state=seeded(0),
            expert_params={"degree": 1},
            # The experts' own one-step variance, as measured in the docstring
            # (the default blocked-CV factor widens it; tests/ccr checks that).
            calibration=None,
        )
        model = DynamicModel(est, default_spec()).fit(data)
        cfg = ClosedLoopConfig(
            days=DAYS,
            controller="ccr-esmda",
            start="01-20",
            horizon=96,
            blocking=8,
            train_days=7.0,
            forecast="perfect",
            method_settings={"n_members": 16, "n_assimilations": 2},
            seed=seeded(0),
        )
        keep: dict = {}
        res = run_closed_loop_experiment(cfg, model=model, keep=keep)
    history, plant = keep["history"], keep["plant"]
    measured = np.r_[history["measured_temperature"].to_numpy(), plant.observe()]
    n_train = len(data) - model.spec.max_lag
    return res, keep["controller"].records, measured, n_train


def _shrunk(records, factor):  # type: ignore[no-untyped-def]
    """The same records with every interval shrunk about its midpoint."""
    out = []
    for r in records:
        r = dict(r)
        for k in LEADS:
            for tag in ("50", "90"):
                lo, hi = f"lead{k}_lo{tag}", f"lead{k}_hi{tag}"
                if lo in r:
                    mid, half = 0.5 * (r[lo] + r[hi]), 0.5 * (r[hi] - r[lo])
                    r[lo], r[hi] = mid - factor * half, mid + factor * half
        out.append(r)
    return out


@pytest.mark.slow
def test_closed_loop_coverage_at_every_lead(closed_loop_run, capsys) -> None:  # type: ignore[no-untyped-def]
    res, records, measured, n_train = closed_loop_run
    z = z_crit(2)  # two levels at lead 1
    rows = lead_coverage(records, measured, LEADS, (0.5, 0.9), z=z)
    by = {(r["lead"], r["level"]): r for r in rows}
    # Every lead reported at both levels, with matured intervals at 24 h.
    assert set(by) == {(k, lv) for k in LEADS for lv in (0.5, 0.9)}
    # (steps 9 .. DAYS * 96 - 96: planned after the fallback's max_lag steps)
    assert by[(96, 0.9)]["n"] >= DAYS * 96 - 96 - 9
    for r in rows:
        # At most n / lead (n_eff is floored at 1 where fewer intervals matured).
        assert r["n_eff"] <= max(1.0, r["n"] / r["lead"]) + 1e-9
    for k in LEADS:  # the 50 % interval lies inside the 90 % one
        assert by[(k, 0.5)]["coverage"] <= by[(k, 0.9)]["coverage"], k
    # The loop's own coverage_90 counts the same lead-1 hits.
    assert by[(1, 0.9)]["coverage"] == pytest.approx(res["coverage_90"])

    # Lead 1: within the tolerance at its effective sample size.
    def tol(r):  # type: ignore[no-untyped-def]
        return z * fitted_coverage_sd(r["level"], int(r["n_eff"]), n_train)

    for lv in (0.5, 0.9):
        r = by[(1, lv)]
        assert abs(r["coverage"] - lv) <= tol(r), r
    # Negative control: quarter-width intervals fail the same check.
    bad = lead_coverage(_shrunk(records, 0.25), measured, (1,), (0.5, 0.9), z=z)
    for r in bad:
        assert r["coverage"] < r["level"] - tol(r), r
    # Per-lead conformal margins, first half -> second half (reported only).
    lines = []
    for k in LEADS:
        lo, hi, y = LeadTimeConformal.from_records(records, measured, (k,), 0.9)[k]
        half = len(y) // 2
        cal = LeadTimeConformal(0.9).fit({k: (lo[:half], hi[:half], y[:half])})
        lo2, hi2 = cal.apply(k, lo[half:], hi[half:])
        yt = y[half:]
        before = float(np.mean((yt >= lo[half:]) & (yt <= hi[half:])))
        after = float(np.mean((yt >= lo2) & (yt <= hi2)))
        lines.append(
            f"| {k} ({15 * k} min) | {len(yt)} | {before:.3f} | {after:.3f} | "
            f"{np.mean(hi[half:] - lo[half:]):.3f} | {np.mean(hi2 - lo2):.3f} |"
        )
    with capsys.disabled():
        print(
            f"\nclosed-loop interval coverage, ccr-esmda, {DAYS:g} days, "
            f"poly experts (tolerance {z:.2f} sigma at n_eff):\n" + lead_table(rows)
        )
        print("negative control (lead 1, intervals x0.25):\n" + lead_table(bad))
        print(
            "per-lead conformal at 90 %, fitted on the first half of each lead's "
            "intervals, scored on the second:\n"
            "| lead | n | coverage before | after | width before (K) | after |\n"
            "| --- | --- | --- | --- | --- | --- |\n" + "\n".join(lines)
        )


def test_effective_sample_size_of_independent_and_overlapping_hits() -> None:
    rng = np.random.default_rng(seeded(5))
    iid = rng.random(400) < 0.9
    n_iid = effective_sample_size(iid, 1)
    # The ESS estimate of 400 iid hits scatters widely below n (measured over
    # 300 seeds: median 384, 1 % quantile 256, minimum 187; 0.7 n failed 3 %
    # of seeds): a quarter of n is far below that and far above the <= n / 24
    # of the overlapping hits below.
    assert 400 / 4 <= n_iid <= 400
    # Hits of 24-step sums of shared shocks: at most n / 24, and the ESS
    # of such a series is that small too.
    shocks = rng.standard_normal(400 + 23)
    s = np.convolve(shocks, np.ones(24), "valid")
    hits = np.abs(s) < 1.645 * np.sqrt(24)
    n_eff = effective_sample_size(hits, 24)
    assert n_eff <= 400 / 24
    assert effective_sample_size(np.ones(50), 4) == 12.5
    with pytest.raises(ValueError, match="lead"):
        effective_sample_size(iid, 0)


def test_lead_coverage_scores_each_interval_against_the_value_k_steps_later() -> None:
    y = np.arange(20.0)
    records = [
        {
            "k": i,
            "lead1_lo90": y[i + 1] - 0.5,
            "lead1_hi90": y[i + 1] + 0.5 if i % 2 else y[i + 1] - 0.1,
            "lead4_lo90": y[i] - 0.5,
            "lead4_hi90": y[i] + 0.5,
        }
        for i in range(19)
    ]
    rows = {r["lead"]: r for r in lead_coverage(records, y, (1, 4, 24), (0.9,))}
    assert set(rows) == {1, 4}  # nothing matured at lead 24
    assert rows[1]["n"] == 19
    assert rows[1]["coverage"] == pytest.approx(9 / 19)  # odd steps only
    assert rows[4]["n"] == 16  # steps 0..15 have y[s + 4]
    assert rows[4]["coverage"] == 0.0  # y[s + 4] is 4 above the interval
    tol = coverage_tolerance(int(rows[1]["n_eff"]), 0.9)
    assert rows[1]["tolerance"] == pytest.approx(tol)
    assert rows[1]["within"] is False
