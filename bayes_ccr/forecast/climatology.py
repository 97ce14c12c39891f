"""Climatology: what the calendar alone says about the weather.

:class:`KernelClimatology` is the building block the other forecasters share:
for a slot of the day (e.g. 14:15) and a day of the year it averages the
training days at that slot with Gaussian weights in the circular day-of-year
distance (bandwidth ``bandwidth_days``). Every training day gets some weight,
so a day of the year absent from training (a held-out autumn when training
covered January to September) borrows from its nearest training days on
either side of the year boundary. It gives a mean and a spread per
(day of year, slot, variable); the learning forecasters model standardised
anomalies ``(y - mean) / spread``, which makes one set of residual quantiles
serve noon and midnight irradiance alike.

:class:`ClimatologyForecaster` forecasts the weighted empirical quantiles of
those training values, whatever the history says.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from bayes_ccr.forecast.base import QUANTILE_LEVELS, Forecaster, slot_of_day

__all__ = ["ClimatologyForecaster", "KernelClimatology", "lag_one_correlation"]

_YEAR = 365.25


class KernelClimatology:
    """Kernel-weighted mean and spread by (day of year, slot of day).

    Parameters
    ----------
    frame : DataFrame
        Training weather on a regular grid (columns = variables).
    step : Timedelta
        Grid step (divides one day).
    bandwidth_days : float
        Standard deviation of the Gaussian day-of-year weights.
    """

    def __init__(self, frame: pd.DataFrame, step: pd.Timedelta, bandwidth_days: float):
        if not bandwidth_days > 0:
            raise ValueError(f"bandwidth_days must be positive, got {bandwidth_days}")
        self.step = step
        self.bandwidth_days = float(bandwidth_days)
        self.n_slots = int(pd.Timedelta("1D") / step)
        ix = pd.DatetimeIndex(frame.index)
        days = ix.normalize()
        day_codes, uniq = pd.factorize(days, sort=True)
        slot = slot_of_day(ix, step)
        v = frame.to_numpy(float)
        values = np.full((len(uniq), self.n_slots, v.shape[1]), np.nan)
        values[day_codes, slot] = v
        self.values = values  # (n_days, n_slots, n_vars)
        self.day_of_year = pd.DatetimeIndex(uniq).day_of_year.to_numpy(float)
        mask = np.isfinite(values)
        filled = np.where(mask, values, 0.0)
        w = self._weights(np.arange(1, 367, dtype=float))  # (366, n_days)
        flat = (-1, self.n_slots * v.shape[1])
        wsum = w @ mask.reshape(flat)
        mean = (w @ filled.reshape(flat)) / wsum
        sq = (w @ (filled**2).reshape(flat)) / wsum
        shape = (366, self.n_slots, v.shape[1])
        self.mean = mean.reshape(shape)
        var = np.maximum(sq.reshape(shape) - self.mean**2, 0.0)
        # A floor keeps standardised anomalies finite where the spread is zero
        # (irradiance at night, a constant column).
        floor = 0.05 * np.nanstd(v, axis=0)
        floor = np.where(floor > 0, floor, 1e-6)
        self.spread = np.sqrt(var) + floor

    def _weights(self, doy: np.ndarray) -> np.ndarray:
        d = np.abs(doy[:, None] - self.day_of_year[None, :])
        d = np.minimum(d, _YEAR - d)
        # Measure from the nearest training day: a day of the year outside the
        # training data gets the kernel of the nearest edge, not the tail of a
        # narrow kernel (a handful of days, far too small a spread).
        d2 = ((d - np.min(d, axis=1, keepdims=True)) / self.bandwidth_days) ** 2
        return np.exp(-0.5 * d2)

    def _rows(self, index: pd.DatetimeIndex) -> tuple[np.ndarray, np.ndarray]:
        return index.day_of_year.to_numpy() - 1, slot_of_day(index, self.step)

    def mean_at(self, index: pd.DatetimeIndex) -> np.ndarray:
        """Climatological mean (len(index), n_vars)."""
        r, s = self._rows(index)
        return self.mean[r, s]

    def spread_at(self, index: pd.DatetimeIndex) -> np.ndarray:
        """Climatological spread (standard deviation + floor), (len(index), n_vars)."""
        r, s = self._rows(index)
        return self.spread[r, s]

    def standardise(self, frame: pd.DataFrame) -> np.ndarray:
        """Anomalies ``(y - mean) / spread`` of a frame with the same columns."""
        ix = pd.DatetimeIndex(frame.index)
        return (frame.to_numpy(float) - self.mean_at(ix)) / self.spread_at(ix)

    def quantiles_at(self, index: pd.DatetimeIndex, levels: np.ndarray) -> np.ndarray:
        """Kernel-weighted empirical quantiles (n_levels, len(index), n_vars)."""
        r, s = self._rows(index)
        w = self._weights(r + 1.0)  # (h, n_days)
        vals = self.values[:, s, :].transpose(1, 0, 2)  # (h, n_days, n_vars)
        ok = np.isfinite(vals)
        ww = np.where(ok, w[:, :, None], 0.0)
        order = np.argsort(np.where(ok, vals, np.inf), axis=1)
        vs = np.take_along_axis(vals, order, axis=1)
        cw = np.cumsum(np.take_along_axis(ww, order, axis=1), axis=1)
        cw /= cw[:, -1:, :]
        # Weighted quantile: the midpoint rule on the cumulative weights.
        mid = cw - 0.5 * np.take_along_axis(ww, order, axis=1) / ww.sum(
            1, keepdims=True
        )
        out = np.empty((len(levels), len(index), vals.shape[2]))
        for i in range(len(index)):
            for j in range(vals.shape[2]):
                m = np.isfinite(vs[i, :, j])
                out[:, i, j] = np.interp(levels, mid[i, m, j], vs[i, m, j])
        return out


def lag_one_correlation(z: np.ndarray) -> np.ndarray:
    """Lag-one correlation along axis 0 of each column of z (NaN rows ignored)."""
    a, b = z[:-1], z[1:]
    ok = np.isfinite(a) & np.isfinite(b)
    out = np.empty(z.shape[1])
    for j in range(z.shape[1]):
        x, y = a[ok[:, j], j], b[ok[:, j], j]
        out[j] = np.corrcoef(x, y)[0, 1] if x.size > 2 and x.std() > 0 else 0.0
    return np.nan_to_num(out)


class ClimatologyForecaster(Forecaster):
    """Climatology baseline: the training weather at the same slot of the day
    and nearby days of the year, ignoring the history.

    Parameters
    ----------
    bandwidth_days, levels :
        As in :class:`~bayes_ccr.forecast.base.Forecaster`.
    """

    def __init__(self, bandwidth_days: float = 10.0, levels=QUANTILE_LEVELS):
        self.bandwidth_days = bandwidth_days
        self.levels = levels

    def _fit(self) -> None:
        self.climatology_ = KernelClimatology(
            self.train_, self.step_, self.bandwidth_days
        )
        self.rho_ = lag_one_correlation(self.climatology_.standardise(self.train_))

    def _predict(self, history, horizon, index):
        lv = np.asarray(self.levels, float)
        clim = self.climatology_
        return clim.mean_at(index), lv, clim.quantiles_at(index, lv), self.rho_
