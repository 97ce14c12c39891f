"""Shared measures: one definition each, used everywhere.

Point scores (R², Eqn 48 of Etienam et al.; RMSE; discomfort, Eqn 49), interval
scores (coverage, mean width, the interval score of Gneiting & Raftery 2007),
probabilistic scores (CRPS in closed form for Gaussians and Gaussian mixtures,
Grimit et al. 2006; a sample-based CRPS otherwise; PIT values) and comfort in
kelvin-hours outside a band.

All functions take array-likes, validate shapes, and return floats or arrays;
none of them mutates its inputs.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from scipy import special, stats

if TYPE_CHECKING:
    import numpy.typing as npt

__all__ = [
    "cost_tot",
    "coverage",
    "crps_gaussian",
    "crps_mixture",
    "crps_sample",
    "discomfort",
    "ener_tot",
    "interval_score",
    "kelvin_hours",
    "mean_width",
    "n_switches",
    "peak_power",
    "pit_bins",
    "pit_gaussian",
    "pit_mixture",
    "pit_uniformity",
    "r2",
    "rmse",
    "tdis_tot",
    "time_rat",
]


def _as_pair(y_true: npt.ArrayLike, y_pred: npt.ArrayLike) -> tuple[np.ndarray, ...]:
    a = np.asarray(y_true, dtype=float)
    b = np.asarray(y_pred, dtype=float)
    if a.shape != b.shape:
        raise ValueError(f"shapes differ: y_true {a.shape} and y_pred {b.shape}")
    if a.size == 0:
        raise ValueError("empty input")
    return a, b


def rmse(y_true: npt.ArrayLike, y_pred: npt.ArrayLike) -> float:
    """Root mean squared error."""
    a, b = _as_pair(y_true, y_pred)
    return float(np.sqrt(np.mean((a - b) ** 2)))


def r2(y_true: npt.ArrayLike, y_pred: npt.ArrayLike) -> float:
    """Coefficient of determination, Eqn 48: 1 - SS_res / SS_tot.

    Returns ``-inf`` when ``y_true`` is constant and the prediction is not exact
    (and 1.0 when it is), rather than dividing by zero.
    """
    a, b = _as_pair(y_true, y_pred)
    ss_res = float(np.sum((a - b) ** 2))
    ss_tot = float(np.sum((a - a.mean()) ** 2))
    if ss_tot == 0.0:
        return 1.0 if ss_res == 0.0 else -np.inf
    return 1.0 - ss_res / ss_tot


def discomfort(temperature: npt.ArrayLike, setpoint: npt.ArrayLike) -> float:
    """Paper's discomfort, Eqn 49: mean squared deviation from the setpoint (K²)."""
    a, b = _as_pair(temperature, setpoint)
    return float(np.mean((a - b) ** 2))


def kelvin_hours(
    temperature: npt.ArrayLike,
    lower: npt.ArrayLike,
    upper: npt.ArrayLike,
    step_hours: float,
) -> float:
    """Discomfort in K·h: trapezoidal integral of the deviation outside a band.

    The deviation at each sample is ``max(lower - T, 0) + max(T - upper, 0)``;
    the integral uses the trapezoid rule on a uniform grid of ``step_hours``
    (BOPTEST's ``tdis_tot`` in the same units).
    """
    t = np.asarray(temperature, dtype=float)
    lo = np.broadcast_to(np.asarray(lower, dtype=float), t.shape)
    hi = np.broadcast_to(np.asarray(upper, dtype=float), t.shape)
    if t.ndim != 1 or t.size < 2:
        raise ValueError("temperature must be 1-D with at least 2 samples")
    if step_hours <= 0:
        raise ValueError(f"step_hours must be positive, got {step_hours}")
    if np.any(lo > hi):
        raise ValueError("lower bound above upper bound")
    dev = np.maximum(lo - t, 0.0) + np.maximum(t - hi, 0.0)
    return float(np.trapezoid(dev, dx=step_hours))


def _interval_arrays(
    y: npt.ArrayLike, lower: npt.ArrayLike, upper: npt.ArrayLike
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    y = np.asarray(y, dtype=float)
    lo = np.asarray(lower, dtype=float)
    hi = np.asarray(upper, dtype=float)
    if not (y.shape == lo.shape == hi.shape):
        raise ValueError(
            f"shapes differ: y {y.shape}, lower {lo.shape}, upper {hi.shape}"
        )
    if y.size == 0:
        raise ValueError("empty input")
    if np.any(lo > hi):
        raise ValueError("lower bound above upper bound")
    return y, lo, hi


def coverage(y: npt.ArrayLike, lower: npt.ArrayLike, upper: npt.ArrayLike) -> float:
    """Fraction of ``y`` inside the closed intervals [lower, upper]."""
    y, lo, hi = _interval_arrays(y, lower, upper)
    return float(np.mean((y >= lo) & (y <= hi)))


def mean_width(lower: npt.ArrayLike, upper: npt.ArrayLike) -> float:
    """Mean width of the intervals [lower, upper]."""
    lo = np.asarray(lower, dtype=float)
    hi = np.asarray(upper, dtype=float)
    if lo.shape != hi.shape or lo.size == 0:
        raise ValueError("lower and upper must be non-empty and of one shape")
    if np.any(lo > hi):
        raise ValueError("lower bound above upper bound")
    return float(np.mean(hi - lo))


def interval_score(
    y: npt.ArrayLike, lower: npt.ArrayLike, upper: npt.ArrayLike, level: float
) -> float:
    """Mean interval score of central ``level`` intervals (Gneiting & Raftery 2007).

    S = (u - l) + (2/α)(l - y)·1[y < l] + (2/α)(y - u)·1[y > u], α = 1 - level.
    Lower is better; it rewards narrow intervals and penalises misses.
    """
    if not 0.0 < level < 1.0:
        raise ValueError(f"level must lie in (0, 1), got {level}")
    y, lo, hi = _interval_arrays(y, lower, upper)
    alpha = 1.0 - level
    s = (
        (hi - lo)
        + (2 / alpha) * np.maximum(lo - y, 0)
        + (2 / alpha) * np.maximum(y - hi, 0)
    )
    return float(np.mean(s))


def crps_gaussian(
    y: npt.ArrayLike, mean: npt.ArrayLike, std: npt.ArrayLike
) -> np.ndarray:
    """CRPS of N(mean, std²) at ``y``, closed form (Gneiting et al. 2005).

    CRPS = σ [z (2Φ(z) - 1) + 2φ(z) - 1/√π], z = (y - μ)/σ. A zero ``std`` gives
    the absolute error (the CRPS of a point mass).
    """
    y, mu, sd = np.broadcast_arrays(
        np.asarray(y, float), np.asarray(mean, float), np.asarray(std, float)
    )
    if np.any(sd < 0):
        raise ValueError("std must be non-negative")
    safe = np.where(sd > 0, sd, 1.0)
    z = (y - mu) / safe
    val = safe * (
        z * (2 * special.ndtr(z) - 1) + 2 * stats.norm.pdf(z) - 1 / np.sqrt(np.pi)
    )
    return np.where(sd > 0, val, np.abs(y - mu))


def _abs_normal_mean(mu: np.ndarray, var: np.ndarray) -> np.ndarray:
    """E|X| for X ~ N(mu, var): the function A of Grimit et al. (2006)."""
    sd = np.sqrt(var)
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.where(sd > 0, mu / np.where(sd > 0, sd, 1.0), 0.0)
    val = 2 * sd * stats.norm.pdf(z) + mu * (2 * special.ndtr(z) - 1)
    return np.where(sd > 0, val, np.abs(mu))


def crps_mixture(
    y: npt.ArrayLike,
    weights: npt.ArrayLike,
    means: npt.ArrayLike,
    variances: npt.ArrayLike,
) -> np.ndarray:
    """CRPS of a Gaussian mixture at ``y``, closed form (Grimit et al. 2006).

    CRPS = Σ_l w_l A(y - μ_l, σ_l²) - ½ Σ_l Σ_m w_l w_m A(μ_l - μ_m, σ_l² + σ_m²),
    with A(μ, σ²) = E|N(μ, σ²)|.

    Parameters
    ----------
    y : array of shape (n,)
        Observations.
    weights, means, variances : arrays of shape (n, n_components)
        Mixture weights (rows sum to one), component means and variances.

    Returns
    -------
    ndarray of shape (n,)
    """
    y = np.asarray(y, dtype=float)
    w = np.asarray(weights, dtype=float)
    m = np.asarray(means, dtype=float)
    v = np.asarray(variances, dtype=float)
    if y.ndim != 1 or w.ndim != 2 or w.shape != m.shape or w.shape != v.shape:
        raise ValueError(
            "y must be (n,) and weights, means, variances (n, n_components); got "
            f"{y.shape}, {w.shape}, {m.shape}, {v.shape}"
        )
    if w.shape[0] != y.shape[0]:
        raise ValueError(f"{y.shape[0]} observations but {w.shape[0]} mixture rows")
    if np.any(v < 0) or np.any(w < 0):
        raise ValueError("weights and variances must be non-negative")
    if not np.allclose(w.sum(axis=1), 1.0, atol=1e-6):
        raise ValueError("mixture weights must sum to one in every row")
    first = np.sum(w * _abs_normal_mean(y[:, None] - m, v), axis=1)
    dm = m[:, :, None] - m[:, None, :]
    sv = v[:, :, None] + v[:, None, :]
    ww = w[:, :, None] * w[:, None, :]
    second = 0.5 * np.sum(ww * _abs_normal_mean(dm, sv), axis=(1, 2))
    return first - second


def crps_sample(y: npt.ArrayLike, samples: npt.ArrayLike) -> np.ndarray:
    """Sample-based CRPS: E|X - y| - ½ E|X - X'| over draws (n_draws, n).

    Uses the sorted-sample identity, exact for the empirical distribution of
    the draws, in O(n_draws log n_draws) per observation.
    """
    y = np.asarray(y, dtype=float)
    x = np.asarray(samples, dtype=float)
    if x.ndim == 1:
        x = x[:, None]
    if y.ndim == 0:
        y = y[None]
    if x.ndim != 2 or x.shape[1] != y.shape[0]:
        raise ValueError(
            f"samples must be (n_draws, n) with n = {y.shape[0]}, got {x.shape}"
        )
    n_draws = x.shape[0]
    term1 = np.mean(np.abs(x - y[None, :]), axis=0)
    xs = np.sort(x, axis=0)
    i = np.arange(1, n_draws + 1)[:, None]
    # E|X - X'| = 2/n² Σ_i (2i - n - 1) x_(i)
    term2 = 2.0 / n_draws**2 * np.sum((2 * i - n_draws - 1) * xs, axis=0)
    return term1 - 0.5 * term2


def pit_gaussian(
    y: npt.ArrayLike, mean: npt.ArrayLike, std: npt.ArrayLike
) -> np.ndarray:
    """Probability integral transform F(y) of Gaussian predictives."""
    y, mu, sd = np.broadcast_arrays(
        np.asarray(y, float), np.asarray(mean, float), np.asarray(std, float)
    )
    if np.any(sd <= 0):
        raise ValueError("std must be positive")
    return special.ndtr((y - mu) / sd)


def pit_mixture(
    y: npt.ArrayLike,
    weights: npt.ArrayLike,
    means: npt.ArrayLike,
    variances: npt.ArrayLike,
) -> np.ndarray:
    """PIT F(y) of Gaussian-mixture predictives; arrays as in :func:`crps_mixture`."""
    y = np.asarray(y, dtype=float)
    w = np.asarray(weights, dtype=float)
    m = np.asarray(means, dtype=float)
    v = np.asarray(variances, dtype=float)
    if np.any(v <= 0):
        raise ValueError("variances must be positive")
    return np.sum(w * special.ndtr((y[:, None] - m) / np.sqrt(v)), axis=1)


def pit_bins(n: int) -> int:
    """Bins of a PIT histogram of n values: about n/20, at least 5, at most 20.

    So that every bin expects 20 or more values (the chi-square rule of thumb).
    """
    return int(np.clip(int(n) // 20, 5, 20))


def pit_uniformity(
    pit: npt.ArrayLike, n_bins: int | None = None
) -> tuple[float, float]:
    """Chi-square test of PIT values against U(0, 1).

    Returns ``(statistic, p_value)``. The number of bins defaults to
    :func:`pit_bins`.
    """
    p = np.asarray(pit, dtype=float).ravel()
    if p.size < 25:
        raise ValueError(
            f"need at least 25 PIT values for a chi-square test, got {p.size}"
        )
    if np.any((p < 0) | (p > 1)) or not np.all(np.isfinite(p)):
        raise ValueError("PIT values must lie in [0, 1]")
    if n_bins is None:
        n_bins = pit_bins(p.size)
    counts, _ = np.histogram(p, bins=n_bins, range=(0.0, 1.0))
    res = stats.chisquare(counts)
    return float(res.statistic), float(res.pvalue)


# --- Building KPIs (BOPTEST semantics) ---
#
# BOPTEST (Blum et al. 2021, J. Build. Perf. Simul. 14:586) integrates its
# output samples with the trapezoid rule and reports energy, cost and peak
# demand per m² of floor area. Our plant holds each power over its control
# step, so "hold" (the rectangle sum) is its exact integral; "trapezoid" gives
# BOPTEST's rule on the same samples.


def _power_series(power: npt.ArrayLike, name: str = "power") -> np.ndarray:
    p = np.asarray(power, dtype=float)
    if p.ndim != 1 or p.size == 0:
        raise ValueError(f"{name} must be a non-empty 1-D array, got shape {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError(f"{name} has NaN or infinite values")
    return p


def _positive(value: float, name: str) -> float:
    v = float(value)
    if not (np.isfinite(v) and v > 0):
        raise ValueError(f"{name} must be positive, got {value}")
    return v


def _integrate(values: np.ndarray, step_hours: float, rule: str) -> float:
    if rule == "hold":
        return float(np.sum(values) * step_hours)
    if rule == "trapezoid":
        if values.size < 2:
            raise ValueError("the trapezoid rule needs at least 2 samples")
        return float(np.trapezoid(values, dx=step_hours))
    raise ValueError(f"rule must be 'hold' or 'trapezoid', got {rule!r}")


#: Thermal discomfort in K·h for one zone: BOPTEST's name for :func:`kelvin_hours`.
tdis_tot = kelvin_hours


def ener_tot(
    power: npt.ArrayLike, step_hours: float, floor_area: float, *, rule: str = "hold"
) -> float:
    """Electrical energy per floor area (kWh/m²), BOPTEST's ``ener_tot``.

    Parameters
    ----------
    power : array (n,)
        Electrical power (kW), one sample per step.
    step_hours : float
        Sample spacing (h).
    floor_area : float
        Floor area (m²).
    rule : {"hold", "trapezoid"}
        ``"hold"``: each power held over its step (``Σ P_k h``), exact for the
        plant; ``"trapezoid"``: the trapezoid rule on the samples.
    """
    p = _power_series(power)
    step_hours = _positive(step_hours, "step_hours")
    return _integrate(p, step_hours, rule) / _positive(floor_area, "floor_area")


def cost_tot(
    power: npt.ArrayLike,
    price: npt.ArrayLike,
    step_hours: float,
    floor_area: float,
    *,
    rule: str = "hold",
) -> float:
    """Operational cost per floor area (currency/m²), BOPTEST's ``cost_tot``.

    ``price`` (currency per kWh) is a number or one value per sample;
    ``rule`` as in :func:`ener_tot`.
    """
    p = _power_series(power)
    c = np.broadcast_to(np.asarray(price, dtype=float), p.shape)
    if not np.all(np.isfinite(c)):
        raise ValueError("price has NaN or infinite values")
    step_hours = _positive(step_hours, "step_hours")
    return _integrate(p * c, step_hours, rule) / _positive(floor_area, "floor_area")


def peak_power(
    power: npt.ArrayLike,
    step_hours: float,
    *,
    window_hours: float = 0.25,
    floor_area: float | None = None,
) -> float:
    """Peak electrical demand: the largest mean power over consecutive 15-min windows.

    Windows start at the first sample and do not overlap; a trailing partial
    window is dropped. BOPTEST's ``pele_tot`` is this value per m²: pass
    ``floor_area`` to get kW/m², else kW.

    Raises
    ------
    ValueError
        If ``window_hours`` is not a whole multiple of ``step_hours`` or the
        series is shorter than one window.
    """
    p = _power_series(power)
    step_hours = _positive(step_hours, "step_hours")
    window_hours = _positive(window_hours, "window_hours")
    ratio = window_hours / step_hours
    per = round(ratio)
    if per < 1 or abs(ratio - per) > 1e-9 * max(ratio, 1.0):
        raise ValueError(
            f"window_hours = {window_hours} must be a whole multiple of "
            f"step_hours = {step_hours}"
        )
    n = p.size // per
    if n == 0:
        raise ValueError(f"{p.size} samples are fewer than one window of {per}")
    peak = float(p[: n * per].reshape(n, per).mean(axis=1).max())
    return peak if floor_area is None else peak / _positive(floor_area, "floor_area")


def time_rat(compute_seconds: npt.ArrayLike, step_seconds: float) -> float:
    """Computational time ratio, BOPTEST's ``time_rat``.

    Mean controller compute time per control step over the step length
    (both in seconds).
    """
    t = _power_series(compute_seconds, "compute_seconds")
    if np.any(t < 0):
        raise ValueError("compute_seconds must be >= 0")
    return float(np.mean(t)) / _positive(step_seconds, "step_seconds")


def n_switches(power: npt.ArrayLike, threshold: float = 0.0) -> int:
    """Number of on/off switches: changes of ``power > threshold`` between samples.

    An on-off-on sequence counts 2. Starting on counts nothing.
    """
    p = _power_series(power)
    if not np.isfinite(threshold) or threshold < 0:
        raise ValueError(f"threshold must be >= 0, got {threshold}")
    on = p > threshold
    return int(np.count_nonzero(on[1:] != on[:-1]))
