"""Recalibration restores coverage on a deliberately miscalibrated model.

The model: the two-regime mixture of conftest with every variance x0.25 (its
90 % intervals cover about 0.58).  Each recalibration is fitted on a separate
calibration block (600 rows) and scored on the test block (1000 rows).

Tolerance: split-conformal coverage given the calibration block is
Beta-distributed around the level with variance about l(1-l)/n_cal; the test
block adds l(1-l)/n_test, so the check is z·sqrt(l(1-l)(1/n_cal + 1/n_test)),
i.e. ``coverage_tolerance`` with n_eff = 1/(1/n_cal + 1/n_test) = 375, and z
the Bonferroni threshold of the test's checks (``tests.tolerance``, 4 levels:
3.66 at a family-wise 1e-3).  The isotonic map is a consistent estimate of the
PIT's CDF with the same order of error, so it gets the same check.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bayes_ccr.calibration import (
    CalibrationWarning,
    ConformalCalibrator,
    IsotonicCalibrator,
    LeadTimeConformal,
    MondrianCalibrator,
    ScaledVariance,
    conformal_margin,
    coverage_ok,
    coverage_tolerance,
    gate_taxonomy,
    interval_summary,
)
from bayes_ccr.calibration.conformal import conformal_rank, min_calibration_size
from bayes_ccr.ccr import MixturePredictive
from tests.seeds import seeded
from tests.tolerance import z_crit

LEVELS = (0.5, 0.8, 0.9, 0.95)
N_CAL, N_TEST = 600, 1000
N_EFF = int(1 / (1 / N_CAL + 1 / N_TEST))
Z4 = z_crit(len(LEVELS))  # one threshold for the four levels of a test


class ComponentScaled:
    """Variances of mixture component c multiplied by factors[c]: one regime
    overconfident, the other underconfident (what only Mondrian can repair)."""

    def __init__(self, model, factors) -> None:  # type: ignore[no-untyped-def]
        self.model = model
        self.factors = np.asarray(factors, dtype=float)

    def predict_dist(self, X):  # type: ignore[no-untyped-def]
        d = self.model.predict_dist(X)
        return MixturePredictive(d.weights, d.means, d.variances * self.factors)

    def gate_proba(self, X):  # type: ignore[no-untyped-def]
        return self.model.gate_proba(X)


def _scores(y, lo, hi, level: float = 0.9) -> np.ndarray:  # type: ignore[no-untyped-def]
    """Interval score of each row (Gneiting & Raftery 2007), alpha = 1 - level."""
    a = 1.0 - level
    return (hi - lo) + 2 / a * np.maximum(lo - y, 0) + 2 / a * np.maximum(y - hi, 0)


def _groups(calib, model, X):  # type: ignore[no-untyped-def]
    """The gate-argmax regimes for a Mondrian calibrator, else None."""
    return gate_taxonomy(model)(X) if isinstance(calib, MondrianCalibrator) else None


def _fit(calib, model, X, y):  # type: ignore[no-untyped-def]
    return calib.fit(model.predict_dist(X), y, _groups(calib, model, X))


def _interval(calib, model, X, level):  # type: ignore[no-untyped-def]
    return calib.interval(model.predict_dist(X), level, _groups(calib, model, X))


def _summary(y, calib, model, X) -> dict:  # type: ignore[no-untyped-def]
    return interval_summary(y, {lv: _interval(calib, model, X, lv) for lv in LEVELS})


def _show(label, s, capsys) -> None:  # type: ignore[no-untyped-def]
    with capsys.disabled():
        cov = {k: round(v, 3) for k, v in s["coverage"].items()}
        wid = {k: round(v, 3) for k, v in s["width"].items()}
        print(f"\n{label}: coverage {cov} width {wid}")


@pytest.fixture(scope="module")
def overconfident(step_mixture):  # type: ignore[no-untyped-def]
    return ScaledVariance(step_mixture, 0.25)


def _intervals_of(model, X) -> dict:  # type: ignore[no-untyped-def]
    d = model.predict_dist(X)
    return {lv: d.interval(lv) for lv in LEVELS}


@pytest.mark.parametrize("method", ["conformal", "normalized", "mondrian", "isotonic"])
def test_recalibration_restores_coverage(
    method, overconfident, step_mixture, step_data, capsys
) -> None:  # type: ignore[no-untyped-def]
    Xc, yc = step_data["cal"]
    Xt, yt = step_data["test"]
    before = interval_summary(yt, _intervals_of(overconfident, Xt))
    reference = interval_summary(yt, _intervals_of(step_mixture, Xt))
    assert not any(coverage_ok(before, z=Z4).values())
    with warnings.catch_warnings():
        warnings.simplefilter("error", CalibrationWarning)  # no fallback expected
        calib = {
            "conformal": lambda: ConformalCalibrator(LEVELS),
            "normalized": lambda: ConformalCalibrator(LEVELS, score="normalized"),
            "mondrian": lambda: MondrianCalibrator(LEVELS),
            "isotonic": lambda: IsotonicCalibrator(),
        }[method]()
        _fit(calib, overconfident, Xc, yc)
        after = _summary(yt, calib, overconfident, Xt)
    _show("variance x0.25, before", before, capsys)
    _show(f"after {method}", after, capsys)
    _show("well-calibrated model (reference)", reference, capsys)
    assert coverage_ok(after, z=Z4, n=N_EFF) == dict.fromkeys(
        ("0.5", "0.8", "0.9", "0.95"), True
    )
    for k in after["width"]:
        # Repairing coverage costs width.
        assert after["width"][k] > before["width"][k]
    if method != "isotonic":
        # The 90 % interval score is no worse than the overconfident model's
        # beyond the paired difference's sampling error (measured: lower at
        # base seed 0, 4 % higher for "normalized" at base seed 1; a plain
        # "<" was a coin flip there).
        d = _scores(yt, *_interval(calib, overconfident, Xt, 0.9)) - _scores(
            yt, *overconfident.predict_dist(Xt).interval(0.9)
        )
        assert d.mean() < z_crit(1) * d.std(ddof=1) / np.sqrt(d.size)
        # Conformal intervals end within 25 % of the calibrated model's width.
        for k in after["width"]:
            assert after["width"][k] < 1.25 * reference["width"][k]
    # Isotonic recalibration is marginal: the 0.975 quantile of the truth is
    # the model's Φ(1.96·2) = 0.99996 quantile, so deep in the tail that a
    # 1e-4 gate weight on the other regime (3 K away) moves the end point
    # there: measured widths 0.50 (90 %) and 3.2 (95 %) against 0.36 and 0.43
    # at base seed 0; at base seed 1 1.3 (80 %) and 3.2 (90 %), and a 90 %
    # interval score (1.8) worse than the uncalibrated model's (0.63), so
    # neither its widths nor its interval score are asserted.


def test_mondrian_calibrates_each_regime(step_mixture, step_data, capsys) -> None:  # type: ignore[no-untyped-def]
    """Regime 0 overconfident (x0.25), regime 1 underconfident (x4): a global
    margin balances them (and covers neither correctly); Mondrian repairs both."""
    model = ComponentScaled(step_mixture, [0.25, 4.0])
    Xc, yc = step_data["cal"]
    Xt, yt = step_data["test"]
    regime = np.argmax(step_mixture.gate_proba(Xt), axis=1)
    glob = _fit(ConformalCalibrator(0.9), model, Xc, yc)
    mond = _fit(MondrianCalibrator(0.9), model, Xc, yc)
    assert mond.fallbacks_ == {0.9: []}
    lines = []
    for name, c in {"global": glob, "mondrian": mond}.items():
        lo, hi = _interval(c, model, Xt, 0.9)
        inside = (yt >= lo) & (yt <= hi)
        per = {g: float(inside[regime == g].mean()) for g in (0, 1)}
        lines.append(f"  {name:8s} 90% coverage per regime {per}")
        for g in (0, 1):
            n_g = int(np.sum(regime == g))
            n_cal_g = mond.group_sizes_[g]
            tol = coverage_tolerance(int(1 / (1 / n_g + 1 / n_cal_g)), 0.9, Z4)
            if name == "mondrian":  # each regime within its own tolerance
                assert abs(per[g] - 0.9) <= tol, (g, per[g], tol)
        if name == "global":  # one margin for both: the narrow regime under-covers
            assert min(per.values()) < 0.9 - coverage_tolerance(N_TEST // 2, 0.9, Z4)
    with capsys.disabled():
        print("\nregimes miscalibrated in opposite directions:\n" + "\n".join(lines))


def test_mondrian_falls_back_to_global_margin_and_says_so(
    step_mixture, step_data
) -> None:  # type: ignore[no-untyped-def]
    Xc, yc = step_data["cal"]
    Xc, yc = Xc[:80], yc[:80]
    g = np.argmax(step_mixture.gate_proba(Xc), axis=1)
    sizes = np.bincount(g)
    min_n = int(sizes.min()) + 1  # the smaller regime is below it, the larger not
    with pytest.warns(CalibrationWarning, match="global margin"):
        m = _fit(MondrianCalibrator(0.9, min_samples=min_n), step_mixture, Xc, yc)
    small = int(np.argmin(sizes))
    assert m.fallbacks_[0.9] == [small]
    Xt = step_data["test"][0][:50]
    lo, hi = _interval(m, step_mixture, Xt, 0.9)
    glo, ghi = _interval(
        _fit(ConformalCalibrator(0.9), step_mixture, Xc, yc), step_mixture, Xt, 0.9
    )
    rows = np.argmax(step_mixture.gate_proba(Xt), axis=1) == small
    np.testing.assert_allclose(lo[rows], glo[rows])
    np.testing.assert_allclose(hi[rows], ghi[rows])


def test_conformal_rank_and_sizes() -> None:
    # 19 scores: rank ceil(20·0.95) = 19 is the largest; 18 scores cannot.
    assert conformal_rank(19, 0.95) == 19
    assert min_calibration_size(0.95) == 19
    assert min_calibration_size(0.9) == 9
    assert min_calibration_size(0.5) == 1
    s = np.arange(1.0, 11.0)
    assert conformal_margin(s, 0.5) == 6.0  # ceil(11·0.5) = 6th smallest
    with pytest.raises(ValueError, match="at least 19"):
        conformal_margin(np.arange(18.0), 0.95)


def test_conformal_finite_sample_guarantee_on_exchangeable_scores() -> None:
    """Average coverage over many calibration draws lies in [l, l + 1/(n+1)]."""
    rng = np.random.default_rng(seeded(20))
    n, reps, lv = 39, 4000, 0.9
    s = rng.standard_normal((reps, n + 1))
    q = np.array([conformal_margin(r[:n], lv) for r in s])
    cov = float(np.mean(s[:, n] <= q))
    sd = np.sqrt(cov * (1 - cov) / reps)
    z = z_crit(2)  # a lower and an upper bound
    assert lv - z * sd <= cov <= lv + 1 / (n + 1) + z * sd


def test_isotonic_shapes_and_monotone(overconfident, step_data) -> None:  # type: ignore[no-untyped-def]
    Xc, yc = step_data["cal"]
    Xt = step_data["test"][0][:30]
    iso = _fit(IsotonicCalibrator(), overconfident, Xc, yc)
    dt = overconfident.predict_dist(Xt)
    assert iso.quantile(dt, 0.3).shape == (30,)
    qs = iso.quantile(dt, np.array([0.05, 0.5, 0.95]))
    assert qs.shape == (3, 30)
    assert np.all(np.diff(qs, axis=0) >= 0)
    lo, hi = iso.interval(dt, 0.9)
    np.testing.assert_allclose(lo, qs[0])
    np.testing.assert_allclose(hi, qs[2])
    p = iso.recalibrate_probability(np.linspace(0, 1, 11))
    assert np.all(np.diff(p) >= 0)
    assert p[0] == 0.0
    assert p[-1] == 1.0
    # An overconfident model's central PIT mass is too small: R stretches it out.
    assert iso.recalibrate_probability(0.05) > 0.05
    assert iso.recalibrate_probability(0.95) < 0.95
    c = iso.cdf(dt, step_data["test"][1][:30])
    assert c.shape == (30,)
    assert np.all((c >= 0) & (c <= 1))


def test_isotonic_leaves_a_calibrated_model_nearly_unchanged(
    step_mixture, step_data
) -> None:  # type: ignore[no-untyped-def]
    Xc, yc = step_data["cal"]
    iso = _fit(IsotonicCalibrator(), step_mixture, Xc, yc)
    grid = np.linspace(0.05, 0.95, 19)
    # Kolmogorov-Smirnov 99.9 % band of an empirical CDF of 600 values: 1.95/√600.
    assert np.max(np.abs(iso.recalibrate_probability(grid) - grid)) < 1.95 / np.sqrt(
        N_CAL
    )


def test_lead_time_conformal_widens_each_lead_by_its_own_margin() -> None:
    """k-step errors grow like sqrt(k); the model's intervals do not: one margin
    per lead restores 90 % coverage at every lead."""
    rng = np.random.default_rng(seeded(31))
    leads = (1, 4, 24, 96)
    n_cal, n_test = 500, 2000

    def block(n):  # type: ignore[no-untyped-def]
        out = {}
        for k in leads:
            mu = rng.normal(20.0, 1.0, n)
            y = mu + 0.1 * np.sqrt(k) * rng.standard_normal(n)
            out[k] = (mu - 0.1645, mu + 0.1645, y)  # the 1-step 90 % interval
        return out

    cal = LeadTimeConformal(0.9).fit(block(n_cal))
    assert cal.margins_[1] < cal.margins_[4] < cal.margins_[24] < cal.margins_[96]
    tol = coverage_tolerance(int(1 / (1 / n_cal + 1 / n_test)), 0.9, z_crit(8))
    for k, (lo, hi, y) in block(n_test).items():
        before = float(np.mean((y >= lo) & (y <= hi)))
        lo2, hi2 = cal.apply(k, lo, hi)
        after = float(np.mean((y >= lo2) & (y <= hi2)))
        assert abs(after - 0.9) <= tol
        if k > 1:
            assert before < 0.9 - tol
    with pytest.raises(KeyError, match="not calibrated"):
        cal.apply(6, lo, hi)


def test_lead_time_intervals_from_records() -> None:
    y = np.arange(10.0)
    records = [
        {"lead1_lo90": y[i + 1] - 1, "lead1_hi90": y[i + 1] + 1} for i in range(9)
    ] + [{}]
    ints = LeadTimeConformal.from_records(records, y, leads=(1, 4))
    assert list(ints) == [1]
    lo, hi, yy = ints[1]
    assert lo.shape == hi.shape == yy.shape == (9,)
    np.testing.assert_array_equal(yy, y[1:])


@pytest.mark.slow
def test_gshp_conformal_on_a_later_block_is_reported(
    gshp_year1, gshp_model, capsys
) -> None:  # type: ignore[no-untyped-def]
    """GSHP.csv year 1 in time order: train on days 0-218, calibrate on 222-291,
    test on 295-364 (gaps of 3 days).  Blocks in time are not exchangeable
    (seasons), so the conformal guarantee does not apply and nothing about the
    level is asserted; the coverage and width before/after are printed."""
    X, y = gshp_year1
    tr, cal, te = slice(0, 219), slice(222, 292), slice(295, len(y))
    est = gshp_model()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        est.fit(X[tr], y[tr])
    before = interval_summary(y[te], _intervals_of(est, X[te]))
    rows = [("model", before)]
    for name, c in {
        "conformal": ConformalCalibrator(LEVELS),
        "isotonic": IsotonicCalibrator(),
    }.items():
        _fit(c, est, X[cal], y[cal])
        rows.append((name, _summary(y[te], c, est, X[te])))
    for label, s in rows:
        _show(f"GSHP last block, {label}", s, capsys)
        cov = [s["coverage"][f"{lv:g}"] for lv in LEVELS]
        assert cov == sorted(cov), label  # nested intervals
    # What does hold without exchangeability: on its own calibration block the
    # split-conformal interval covers at least ceil((n + 1) l) / n >= l.
    conformal = _fit(ConformalCalibrator(LEVELS), est, X[cal], y[cal])
    in_cal = _summary(y[cal], conformal, est, X[cal])
    for lv in LEVELS:
        assert in_cal["coverage"][f"{lv:g}"] >= lv, lv


def test_gate_taxonomy_reads_through_a_dynamic_model(step_mixture, step_data) -> None:  # type: ignore[no-untyped-def]
    from bayes_ccr.control import DynamicModel, LagSpec

    spec = LagSpec(
        exogenous=("a", "b"),
        controls=(),
        target="y",
        y_lags=0,
        u_lags=0,
        control_delay=0,
    )
    dyn = DynamicModel(step_mixture, spec)
    X = step_data["test"][0][:40]
    expected = np.argmax(step_mixture.gate_proba(X), axis=1)
    np.testing.assert_array_equal(gate_taxonomy(dyn)(X), expected)
    np.testing.assert_array_equal(gate_taxonomy(ScaledVariance(dyn, 2.0))(X), expected)
    with pytest.raises(TypeError, match="gate_proba"):
        gate_taxonomy(object())


@settings(max_examples=40, deadline=None)
@given(
    n=st.integers(min_value=19, max_value=200),
    level=st.sampled_from(LEVELS),
    seed=st.integers(min_value=0, max_value=2**16),
)
def test_conformal_margin_is_an_order_statistic(n, level, seed) -> None:  # type: ignore[no-untyped-def]
    s = np.random.default_rng(seed).standard_normal(n)
    q = conformal_margin(s, level)
    # At least ceil((n+1)·level) of the n scores are <= q (no ties).
    assert np.sum(s <= q) == conformal_rank(n, level)
    assert q in s
