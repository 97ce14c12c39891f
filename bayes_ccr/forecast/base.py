"""The forecast object and the interface every weather forecaster shares.

A forecaster is fitted on observed weather (``fit(weather, columns)``) and asked
for the next ``horizon`` steps after the last row of ``history``
(``forecast(history, horizon, n_samples, seed)``). It returns a
:class:`WeatherForecast`.

Representation
--------------
A :class:`WeatherForecast` stores the mean and marginal quantiles at a fixed set
of levels per lead time and variable. Any other quantile is interpolated
linearly in normal-score space (``z = Φ⁻¹(q)``) between the stored levels and
extrapolated linearly beyond the outermost ones, so Gaussian marginals are
reproduced exactly. Sample trajectories come from a Gaussian copula: normal
scores follow an AR(1) process along lead time with lag-one correlation
``lead_correlation`` (one per variable, variables independent), and each score
is mapped through the marginal quantile function. The copula keeps the
marginals exact and gives paths that are as smooth along lead time as the
forecaster's errors were on held-out data.

Physical bounds (``BOUNDS``) are applied to quantiles, means and samples:
irradiance and wind speed are never negative, relative humidity stays in
[0, 100] %, and irradiance is exactly zero at night (see
:mod:`bayes_ccr.forecast.solar`).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
import pandas as pd
from scipy import special

__all__ = [
    "BOUNDS",
    "NIGHT_ZERO",
    "QUANTILE_LEVELS",
    "Forecaster",
    "NotFittedError",
    "WeatherForecast",
    "as_rng",
]

#: Quantile levels a forecast stores by default (not interval levels).
QUANTILE_LEVELS = (0.025, 0.05, 0.1, 0.25, 0.5, 0.75, 0.9, 0.95, 0.975)
# Physical range of each weather column (missing: unbounded).
BOUNDS: dict[str, tuple[float, float]] = {
    "ghi": (0.0, np.inf),
    "dni": (0.0, np.inf),
    "dhi": (0.0, np.inf),
    "ghi_infrared": (0.0, np.inf),
    "wind_speed": (0.0, np.inf),
    "relative_humidity": (0.0, 100.0),
}
# Columns that are exactly zero when the sun is down.
NIGHT_ZERO = ("ghi", "dni", "dhi")
# Circular quantities a linear model would forecast wrongly.
_UNSUPPORTED = ("wind_direction",)


class NotFittedError(RuntimeError):
    """A forecaster was used before ``fit``."""


def as_rng(seed: int | np.random.Generator | None) -> np.random.Generator:
    """The one conversion of a ``seed`` argument to a Generator."""
    return np.random.default_rng(seed)


@dataclass(frozen=True)
class WeatherForecast:
    """Probabilistic weather forecast over a horizon.

    Attributes
    ----------
    index : DatetimeIndex of length horizon
        Future timestamps (the step after the origin first).
    columns : tuple of str
        Weather variables, in the order of the last array axis.
    mean : ndarray of shape (horizon, n_vars)
        Forecast mean (within the physical bounds).
    levels : ndarray of shape (n_levels,)
        Increasing quantile levels in (0, 1).
    quantiles : ndarray of shape (n_levels, horizon, n_vars)
        Marginal quantiles, non-decreasing along the level axis.
    lead_correlation : ndarray of shape (n_vars,)
        Lag-one correlation of the normal scores along lead time (Gaussian
        copula with AR(1) structure) used by :meth:`sample`.
    samples : ndarray of shape (n_samples, horizon, n_vars) or None
        Sample trajectories drawn by ``forecast(..., n_samples>0)``.
    bounds : ndarray of shape (2, n_vars) or None
        Lower and upper physical bounds; quantiles and samples extrapolated
        beyond the outermost levels are clipped to them (None: unbounded).
    """

    index: pd.DatetimeIndex
    columns: tuple[str, ...]
    mean: np.ndarray
    levels: np.ndarray
    quantiles: np.ndarray
    lead_correlation: np.ndarray
    samples: np.ndarray | None = field(default=None)
    bounds: np.ndarray | None = field(default=None)

    def __post_init__(self) -> None:
        h, v = len(self.index), len(self.columns)
        lv = np.asarray(self.levels, float)
        if lv.ndim != 1 or lv.size < 2 or np.any(np.diff(lv) <= 0):
            raise ValueError("levels must be a 1-D increasing array of >= 2 values")
        if np.any((lv <= 0) | (lv >= 1)):
            raise ValueError("levels must lie strictly inside (0, 1)")
        if np.shape(self.mean) != (h, v):
            raise ValueError(f"mean must be ({h}, {v}), got {np.shape(self.mean)}")
        if np.shape(self.quantiles) != (lv.size, h, v):
            raise ValueError(
                f"quantiles must be ({lv.size}, {h}, {v}), "
                f"got {np.shape(self.quantiles)}"
            )
        if np.shape(self.lead_correlation) != (v,):
            raise ValueError(f"lead_correlation must be ({v},)")
        if np.any(np.diff(self.quantiles, axis=0) < -1e-9):
            raise ValueError("quantiles must be non-decreasing along the level axis")

    @property
    def horizon(self) -> int:
        """Number of forecast steps."""
        return len(self.index)

    def quantile(self, q: float | np.ndarray) -> np.ndarray:
        """Marginal quantiles at level(s) ``q``.

        Returns an array (horizon, n_vars) for a scalar ``q`` and
        (len(q), horizon, n_vars) for a 1-D ``q``.
        """
        qa = np.asarray(q, dtype=float)
        if qa.ndim > 1 or not np.all((qa > 0) & (qa < 1)):
            raise ValueError(f"q must be a float or 1-D array inside (0, 1), got {q}")
        out = self._from_scores(special.ndtri(np.atleast_1d(qa))[:, None, None])
        return out[0] if qa.ndim == 0 else out

    def interval(self, level: float) -> tuple[np.ndarray, np.ndarray]:
        """Central interval of probability ``level``.

        Returns (lower, upper), each of shape (horizon, n_vars).
        """
        if not 0.0 < float(level) < 1.0:
            raise ValueError(f"level must lie strictly inside (0, 1), got {level}")
        a = (1.0 - float(level)) / 2.0
        q = self.quantile(np.array([a, 1.0 - a]))
        return q[0], q[1]

    def sample(
        self, n_samples: int, seed: int | np.random.Generator | None = None
    ) -> np.ndarray:
        """Draw trajectories (n_samples, horizon, n_vars) from the Gaussian copula."""
        if int(n_samples) != n_samples or n_samples < 1:
            raise ValueError(f"n_samples must be a positive integer, got {n_samples}")
        rng = as_rng(seed)
        rho = np.clip(np.asarray(self.lead_correlation, float), -0.999, 0.999)
        eps = rng.standard_normal((int(n_samples), self.horizon, len(self.columns)))
        z = np.empty_like(eps)
        z[:, 0] = eps[:, 0]
        innov = np.sqrt(1.0 - rho**2)
        for h in range(1, self.horizon):  # AR(1) along lead time
            z[:, h] = rho * z[:, h - 1] + innov * eps[:, h]
        return self._from_scores(z)

    def to_frame(self) -> pd.DataFrame:
        """The mean as a DataFrame indexed by the forecast times."""
        return pd.DataFrame(self.mean, index=self.index, columns=list(self.columns))

    def _from_scores(self, z: np.ndarray) -> np.ndarray:
        """Map normal scores z (..., horizon, n_vars) through the marginals."""
        zk = special.ndtri(np.asarray(self.levels, float))
        qk = np.asarray(self.quantiles, float)
        # Bucket of each score among the stored levels; end buckets extrapolate.
        j = np.clip(np.searchsorted(zk, z) - 1, 0, zk.size - 2)
        shape = np.broadcast_shapes(z.shape, qk.shape[1:])
        jb = np.broadcast_to(j, shape)
        hv = np.indices(shape[-2:])
        q0 = qk[jb, hv[0], hv[1]]
        q1 = qk[jb + 1, hv[0], hv[1]]
        t = (np.broadcast_to(z, shape) - zk[jb]) / (zk[jb + 1] - zk[jb])
        out = q0 + t * (q1 - q0)
        if self.bounds is not None:
            out = np.clip(out, self.bounds[0], self.bounds[1])
        return out


def _infer_step(index: pd.DatetimeIndex, what: str) -> pd.Timedelta:
    if len(index) < 2:
        raise ValueError(f"{what} needs at least 2 rows to know its time step")
    steps = np.diff(index.asi8)  # in the index's own unit (ns, us, ...)
    if steps[0] <= 0 or np.any(steps != steps[0]):
        raise ValueError(f"{what} must be on a regular, increasing time grid")
    return pd.Timedelta(index[1] - index[0])


def _grid_step(index: pd.DatetimeIndex) -> pd.Timedelta:
    """Step of a possibly gappy increasing grid: its smallest spacing."""
    if len(index) < 2:
        raise ValueError("weather needs at least 2 rows to know its time step")
    d = pd.TimedeltaIndex(index[1:] - index[:-1])
    step = d.min()
    if step <= pd.Timedelta(0) or np.any(d % step != pd.Timedelta(0)):
        raise ValueError(
            "weather must be increasing on a regular grid (gaps of whole steps allowed)"
        )
    return pd.Timedelta(step)


def _check_frame(weather: object, what: str) -> pd.DataFrame:
    if not isinstance(weather, pd.DataFrame):
        raise TypeError(
            f"{what} must be a pandas DataFrame, got {type(weather).__name__}"
        )
    if not isinstance(weather.index, pd.DatetimeIndex):
        raise TypeError(f"{what} must have a DatetimeIndex")
    return weather


class Forecaster:
    """Common machinery: validation, the future index, bounds, sequential update.

    Subclasses implement ``_fit()`` (on ``self.train_``) and
    ``_predict(history, horizon) -> (mean, levels, quantiles, rho)`` on raw
    arrays; bounds, night zeros and sampling are applied here.

    Parameters
    ----------
    sequential : bool
        If True, ``forecast`` first calls :meth:`update` with the history, so
        the model is refitted on every observation seen so far (the paper's
        sequential re-learning).
    levels : sequence of float
        Stored quantile levels (default :data:`QUANTILE_LEVELS`).
    bandwidth_days : float
        Day-of-year kernel width (days) of the climatology a forecaster
        standardises with (:class:`~bayes_ccr.forecast.climatology.KernelClimatology`).

    The parameters are each subclass's own (``__init__`` stores them, as in
    scikit-learn); they mean the same wherever a subclass takes them.
    """

    sequential: bool = False
    min_history: int = 1
    max_horizon: int | None = None

    # -- fitting -------------------------------------------------------------
    def fit(self, weather: pd.DataFrame, columns: list[str] | None = None):
        """Fit on observed weather; ``columns`` defaults to every supported column.

        Returns
        -------
        self
        """
        weather = _check_frame(weather, "weather")
        if columns is None:
            cols = [
                c
                for c in weather.columns
                if c not in _UNSUPPORTED and pd.api.types.is_numeric_dtype(weather[c])
            ]
        else:
            cols = list(columns)
            if not cols:
                raise ValueError("columns must name at least one weather column")
            missing = [c for c in cols if c not in weather.columns]
            if missing:
                raise ValueError(
                    f"columns {missing} not in weather {list(weather.columns)}"
                )
            bad = [c for c in cols if c in _UNSUPPORTED]
            if bad:
                raise ValueError(f"columns {bad} are circular and not supported")
        values = weather[cols].to_numpy(dtype=float)
        if not np.all(np.isfinite(values)):
            raise ValueError("weather has missing or non-finite values in the columns")
        self.step_ = _grid_step(pd.DatetimeIndex(weather.index))
        if pd.Timedelta("1D") % self.step_ != pd.Timedelta(0):
            raise ValueError(f"the weather step {self.step_} must divide one day")
        self.columns_ = tuple(cols)
        # Gaps (a held-out block cut from the middle) become NaN rows, so the
        # training grid stays regular and lagged features never straddle a gap.
        grid = pd.date_range(weather.index[0], weather.index[-1], freq=self.step_)
        self.train_ = weather[cols].reindex(grid)
        self.site_ = {
            k: float(weather.attrs.get(k, np.nan))
            for k in ("latitude", "longitude", "tz_hours")
        }
        self._fit()
        return self

    def update(self, new_observations: pd.DataFrame):
        """Add observations newer than the training data and refit.

        Rows at or before the end of the training data are ignored; the new
        rows must continue the training grid without a gap.

        Returns
        -------
        self
        """
        self._check_fitted()
        new = _check_frame(new_observations, "new_observations")
        missing = [c for c in self.columns_ if c not in new.columns]
        if missing:
            raise ValueError(f"new_observations lacks columns {missing}")
        new = new.loc[new.index > self.train_.index[-1], list(self.columns_)]
        if len(new) == 0:
            return self
        if new.index[0] - self.train_.index[-1] != self.step_:
            raise ValueError(
                "new_observations must continue the training data without a gap "
                f"(training ends {self.train_.index[-1]}, "
                f"new rows start {new.index[0]})"
            )
        if (
            len(new) > 1
            and _infer_step(pd.DatetimeIndex(new.index), "new_observations")
            != self.step_
        ):
            raise ValueError(f"new_observations must have the step {self.step_}")
        if not np.all(np.isfinite(new.to_numpy(float))):
            raise ValueError("new_observations has missing or non-finite values")
        self.train_ = pd.concat([self.train_, new])
        self._fit()
        return self

    @property
    def trained_until_(self) -> pd.Timestamp:
        """Last timestamp of the data the model was fitted on."""
        self._check_fitted()
        return self.train_.index[-1]

    # -- forecasting ---------------------------------------------------------
    def forecast(
        self,
        history: pd.DataFrame,
        horizon: int,
        n_samples: int = 0,
        seed: int | np.random.Generator | None = None,
    ) -> WeatherForecast:
        """Forecast the ``horizon`` steps after the last row of ``history``.

        Parameters
        ----------
        history : DataFrame
            Observed weather up to the origin (last row = now), on the training
            step, with the fitted columns.
        horizon : int
            Number of future steps (>= 1).
        n_samples : int
            Number of sample trajectories to draw into ``samples`` (0: none).
        seed : int, Generator or None
            Randomness of the sample trajectories only.
        """
        self._check_fitted()
        history = self._check_history(history, horizon, n_samples)
        if self.sequential:
            self.update(history)
        index = pd.date_range(
            history.index[-1] + self.step_, periods=int(horizon), freq=self.step_
        )
        mean, levels, quant, rho = self._predict(history, int(horizon), index)
        quant = np.sort(quant, axis=0)
        mean, quant = self._apply_bounds(index, mean, quant)
        bounds = np.array(
            [BOUNDS.get(c, (-np.inf, np.inf)) for c in self.columns_], float
        ).T
        fc = WeatherForecast(
            index, self.columns_, mean, np.asarray(levels), quant, rho, bounds=bounds
        )
        if n_samples:
            fc = replace(fc, samples=fc.sample(n_samples, seed))
        return fc

    # -- helpers for subclasses ---------------------------------------------
    def _max_h(self) -> int:
        """``max_horizon`` as a validated positive int."""
        h = self.max_horizon
        if isinstance(h, bool) or h is None or int(h) != h or h < 1:
            raise ValueError(f"max_horizon must be a positive integer, got {h}")
        return int(h)

    def _check_fitted(self) -> None:
        if not hasattr(self, "train_"):
            raise NotFittedError(f"{type(self).__name__} is not fitted; call fit first")

    def _check_history(
        self, history: pd.DataFrame, horizon: int, n_samples: int
    ) -> pd.DataFrame:
        history = _check_frame(history, "history")
        if isinstance(horizon, bool) or int(horizon) != horizon or horizon < 1:
            raise ValueError(f"horizon must be a positive integer, got {horizon}")
        if self.max_horizon is not None and horizon > self.max_horizon:
            raise ValueError(
                f"horizon={horizon} exceeds max_horizon={self.max_horizon} "
                f"of this {type(self).__name__}; refit with a larger max_horizon"
            )
        if int(n_samples) != n_samples or n_samples < 0:
            raise ValueError(
                f"n_samples must be a non-negative integer, got {n_samples}"
            )
        missing = [c for c in self.columns_ if c not in history.columns]
        if missing:
            raise ValueError(f"history lacks the fitted columns {missing}")
        if len(history) < self.min_history:
            raise ValueError(
                f"history has {len(history)} rows; {type(self).__name__} needs "
                f"at least {self.min_history}"
            )
        if (
            len(history) > 1
            and _infer_step(pd.DatetimeIndex(history.index), "history") != self.step_
        ):
            raise ValueError(f"history must have the training step {self.step_}")
        h = history[list(self.columns_)]
        if not np.all(np.isfinite(h.to_numpy(float)[-self.min_history :])):
            raise ValueError("history has missing or non-finite values")
        return h

    def _apply_bounds(
        self, index: pd.DatetimeIndex, mean: np.ndarray, quant: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        from bayes_ccr.forecast.solar import night_mask

        mean, quant = mean.copy(), quant.copy()
        night = None
        for j, c in enumerate(self.columns_):
            lo, hi = BOUNDS.get(c, (-np.inf, np.inf))
            mean[:, j] = np.clip(mean[:, j], lo, hi)
            quant[:, :, j] = np.clip(quant[:, :, j], lo, hi)
            if c in NIGHT_ZERO:
                if night is None:
                    night = night_mask(index, self.site_, self._night_slots())
                mean[night, j] = 0.0
                quant[:, night, j] = 0.0
        return mean, quant

    def _night_slots(self) -> np.ndarray:
        """Slots of the day whose irradiance was zero on every training day.

        The fallback night mask when the site's coordinates are unknown.
        """
        irr = [c for c in self.columns_ if c in NIGHT_ZERO]
        slot = slot_of_day(pd.DatetimeIndex(self.train_.index), self.step_)
        n = int(pd.Timedelta("1D") / self.step_)
        vals = np.nan_to_num(self.train_[irr].to_numpy(float)).max(axis=1)
        peak = np.zeros(n)
        np.maximum.at(peak, slot, vals)
        return peak <= 0.0

    def _fit(self) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def _predict(
        self, history: pd.DataFrame, horizon: int, index: pd.DatetimeIndex
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:  # pragma: no cover
        raise NotImplementedError


def slot_of_day(index: pd.DatetimeIndex, step: pd.Timedelta) -> np.ndarray:
    """Integer slot of the day (0 .. steps_per_day - 1) of each timestamp."""
    return np.asarray((index - index.normalize()) // step, dtype=int)
