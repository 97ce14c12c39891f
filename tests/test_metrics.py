"""Shared measures against hand-computed and closed-form values."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import integrate, stats

from bayes_ccr import metrics as m
from tests.seeds import seeded
from tests.tolerance import p_crit


def test_r2_rmse_discomfort_by_hand():
    y = np.array([1.0, 2.0, 3.0, 4.0])
    p = np.array([1.0, 2.5, 2.5, 4.0])
    assert m.rmse(y, p) == pytest.approx(np.sqrt(0.5 / 4))
    # SS_res = 0.5, SS_tot = 5
    assert m.r2(y, p) == pytest.approx(0.9)
    assert m.discomfort(p, y) == pytest.approx(0.125)
    assert m.r2([2.0, 2.0], [2.0, 2.0]) == 1.0
    assert m.r2([2.0, 2.0], [2.0, 3.0]) == -np.inf
    with pytest.raises(ValueError, match="shapes differ"):
        m.rmse([1.0], [1.0, 2.0])


def test_kelvin_hours_trapezoid():
    # 15-min steps: deviation 0, 1, 1, 0 K below a 20 K lower bound.
    t = np.array([20.0, 19.0, 19.0, 20.0])
    kh = m.kelvin_hours(t, lower=20.0, upper=24.0, step_hours=0.25)
    assert kh == pytest.approx(0.25 * (0.5 + 1.0 + 0.5))
    above = m.kelvin_hours(np.array([24.0, 26.0]), 20.0, 24.0, 1.0)
    assert above == pytest.approx(1.0)
    with pytest.raises(ValueError, match="step_hours"):
        m.kelvin_hours(t, 20.0, 24.0, 0.0)


def test_coverage_width_interval_score():
    y = np.array([0.0, 1.0, 5.0])
    lo = np.array([-1.0, 1.5, 0.0])
    hi = np.array([1.0, 2.5, 4.0])
    assert m.coverage(y, lo, hi) == pytest.approx(1 / 3)
    assert m.mean_width(lo, hi) == pytest.approx((2 + 1 + 4) / 3)
    # α = 0.2: misses cost 2/α = 10 per unit
    expected = (2 + (1 + 10 * 0.5) + (4 + 10 * 1.0)) / 3
    assert m.interval_score(y, lo, hi, 0.8) == pytest.approx(expected)
    with pytest.raises(ValueError, match="lower bound above upper"):
        m.coverage(y, hi, lo)


def test_crps_gaussian_against_numerical_integral():
    mu, sd, y = 0.3, 1.7, -0.4

    def integrand(x):
        return (stats.norm.cdf(x, mu, sd) - (x >= y)) ** 2

    ref = integrate.quad(integrand, -30, y)[0] + integrate.quad(integrand, y, 30)[0]
    assert m.crps_gaussian(y, mu, sd) == pytest.approx(ref, rel=1e-7)
    # Known standard value: CRPS(N(0,1), 0) = 2φ(0) - 1/√π.
    assert m.crps_gaussian(0.0, 0.0, 1.0) == pytest.approx(
        2 * stats.norm.pdf(0) - 1 / np.sqrt(np.pi)
    )
    assert m.crps_gaussian(2.0, 0.5, 0.0) == pytest.approx(1.5)


def test_crps_mixture_equals_component_when_identical():
    y = np.array([0.2, -1.0])
    w = np.array([[0.3, 0.7], [0.5, 0.5]])
    means = np.array([[1.0, 1.0], [0.0, 0.0]])
    var = np.array([[4.0, 4.0], [0.25, 0.25]])
    np.testing.assert_allclose(
        m.crps_mixture(y, w, means, var), m.crps_gaussian(y, means[:, 0], [2.0, 0.5])
    )


def test_crps_mixture_against_monte_carlo():
    """A bimodal mixture, where moment-matching to one Gaussian would be wrong."""
    rng = np.random.default_rng(seeded(12))
    w = np.array([[0.4, 0.6]])
    mu = np.array([[-2.0, 3.0]])
    var = np.array([[0.5, 1.5]])
    y = np.array([0.7])
    n = 400_000
    comp = rng.random(n) < w[0, 0]
    draws = np.where(
        comp, rng.normal(-2.0, np.sqrt(0.5), n), rng.normal(3.0, np.sqrt(1.5), n)
    )
    mc = m.crps_sample(y, draws[:, None])[0]
    exact = m.crps_mixture(y, w, mu, var)[0]
    # MC standard error of CRPS at this n is below 2e-3 here.
    assert exact == pytest.approx(mc, abs=0.01)
    mean = float(np.sum(w * mu))
    sd = float(np.sqrt(np.sum(w * (var + mu**2)) - mean**2))
    wrong = m.crps_gaussian(y, mean, sd)[0]
    assert abs(wrong - mc) > 0.1  # the collapsed Gaussian is measurably different


def test_crps_sample_known_values():
    # Two draws {0, 2}, y = 1: E|X-y| = 1, E|X-X'| = 1 -> CRPS = 0.5
    assert m.crps_sample(np.array([1.0]), np.array([[0.0], [2.0]]))[0] == pytest.approx(
        0.5
    )
    # One draw: the absolute error
    assert m.crps_sample(np.array([1.0]), np.array([[3.0]]))[0] == pytest.approx(2.0)


def test_pit_and_uniformity_with_negative_control():
    rng = np.random.default_rng(seeded(5))
    y = rng.normal(size=2000)
    good = m.pit_gaussian(y, 0.0, 1.0)
    over = m.pit_gaussian(y, 0.0, 0.5)  # overconfident: too narrow
    assert m.pit_uniformity(good)[1] > p_crit(1)  # false alarm 1e-3, not 1e-2
    assert m.pit_uniformity(over)[1] < 1e-6
    pm = m.pit_mixture(y[:5], np.ones((5, 1)), np.zeros((5, 1)), np.ones((5, 1)))
    np.testing.assert_allclose(pm, good[:5])
    with pytest.raises(ValueError, match="at least 25"):
        m.pit_uniformity(good[:10])
    # Bins: n/20, clipped to [5, 20]; the default of the test is that rule.
    assert [m.pit_bins(n) for n in (25, 100, 150, 400, 2000)] == [5, 5, 7, 20, 20]
    assert m.pit_uniformity(good) == m.pit_uniformity(good, n_bins=m.pit_bins(2000))


def test_mixture_input_validation():
    with pytest.raises(ValueError, match="sum to one"):
        m.crps_mixture(np.zeros(1), [[0.5, 0.2]], [[0.0, 0.0]], [[1.0, 1.0]])
    with pytest.raises(ValueError, match="2 observations but 1 mixture rows"):
        m.crps_mixture(np.zeros(2), [[1.0]], [[0.0]], [[1.0]])
