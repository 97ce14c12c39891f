"""XGBoost weather forecaster on the 8 calendar pseudo-inputs (paper §4).

One gradient-boosted tree model per weather variable, as in the paper. On the
calendar features alone such a model can only learn climatology, and on a
single TMY year it cannot even do that for days of the year it never saw
(trees extrapolate as constants). The paper's sequential re-learning feeds it
the recently observed weather; here that is explicit, as a *direct
multi-horizon* model with the lead time ℓ as an input. For origin t, with p
the daily persistence (the value at the target's slot of the day on the last
observed day), c and s the climatological mean and spread
(:class:`~bayes_ccr.forecast.climatology.KernelClimatology`), the target is

    r(t, ℓ) = (y(t + ℓ) - p) / s(t + ℓ)

and the inputs are the 8 calendar features of t + ℓ (``calendar``), ℓ in
hours, (y(t) - p)/s, the 1-h trend (y(t) - y(t - 1 h))/s, the change over a
day (y(t) - y(t - 24 h))/s, the climatological anomaly (p - c)/s, c and s
(all at t + ℓ). The model is r = linear(ℓ) + w(ℓ)·trees: a per-lead least
squares fit on the three recent-change inputs (it extrapolates to fronts larger
than any in training, which trees cannot), then the trees on what it leaves,
weighted per lead by w(ℓ) in [0, 1] fitted on cross-fitted held-out errors
(the trees help at long leads and only add noise at the shortest). The
forecast is p + s·r. Direct rather than recursive: one model serves every
lead, errors do not compound through fed-back predictions, and a forecast
costs one batched prediction per variable. Measured on held-out TMY days
(benchmarks/bench_forecast.py), the full 8 calendar inputs and the hour alone
score within a few percent of each other; the paper's 8 are the default.

Probabilistic output: residual quantiles per lead time, cross-fitted. The
training data is cut into ``n_folds`` contiguous blocks
(:func:`bayes_ccr.data.blocked_splits`, gap = max_horizon); for each block the
models and the climatology are fitted on the other blocks and forecast from
hourly origins inside it. The pooled standardised errors give quantiles per
lead (:func:`~bayes_ccr.forecast.residuals.lead_quantiles`) and the copula
correlation; then the models are refitted on all the data. Cross-fitting uses
every season for the error distribution (a single trailing block of a TMY year
holds one season and about fifty days, too few for the 5 % and 95 % quantiles
at long leads). Residual quantiles were chosen over xgboost's quantile loss
because they cost one model per variable instead of one per level, cannot
cross, and are calibrated on held-out data by construction. Cost: n_folds + 1
fits.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from bayes_ccr.data.calendar import CALENDAR_FEATURES, calendar_features
from bayes_ccr.data.splits import blocked_splits
from bayes_ccr.forecast.base import QUANTILE_LEVELS, Forecaster, as_rng
from bayes_ccr.forecast.climatology import KernelClimatology
from bayes_ccr.forecast.residuals import (
    copula_correlation,
    daily_source,
    lead_quantiles,
)

__all__ = ["XGBoostForecaster"]

FEATURES = (
    "lead_hours",
    "last_minus_daily",
    "trend_1h",
    "change_24h",
    "daily_anomaly",
    "clim_mean",
    "clim_spread",
)


# The linear part uses the recent changes, which must extrapolate to events
# larger than any in training. Climatology stays out of it: a day of the year
# far from the training data has a biased climatology, and only the trees (whose
# corrections are bounded) may use it.
_RIDGE = 1e-3


def _linear(coef: np.ndarray, x: np.ndarray, leads: np.ndarray) -> np.ndarray:
    """Linear part: per-lead intercept + coefficients · anomaly features."""
    c = coef[leads - 1]
    return c[:, 0] + np.sum(c[:, 1:] * _linear_inputs(x), axis=1)


def _linear_inputs(x: np.ndarray) -> np.ndarray:
    # The anomaly features follow the calendar inputs and the lead; the last
    # two columns (climatological mean and spread) and the one before them
    # (anomaly of daily persistence against climatology) are left out.
    return x[:, -6:-3]


class XGBoostForecaster(Forecaster):
    """Direct multi-horizon XGBoost forecaster, one model per variable.

    Parameters
    ----------
    max_horizon : int
        Longest lead (steps) trained for; longer horizons raise.
    n_estimators, max_depth, learning_rate, min_child_weight : int, int, float, float
        XGBoost settings (a large ``min_child_weight`` keeps the trees from
        memorising single days of a one-year record through the calendar).
    n_origins : int
        Training origins drawn (evenly spaced in time) per fit.
    leads_per_origin : int
        Random leads per training origin (rows = n_origins · leads_per_origin).
    n_folds : int
        Blocked folds (in time) for the cross-fitted error quantiles.
    bandwidth_days, sequential, levels :
        As in :class:`~bayes_ccr.forecast.base.Forecaster`.
    calendar : tuple of str
        Calendar inputs (names from ``bayes_ccr.data.CALENDAR_FEATURES``).
    seed : int or None
        Seed of the row subsampling and of xgboost.
    """

    def __init__(
        self,
        max_horizon: int = 96,
        n_estimators: int = 100,
        max_depth: int = 4,
        learning_rate: float = 0.05,
        min_child_weight: float = 200.0,
        n_origins: int = 3000,
        leads_per_origin: int = 8,
        n_folds: int = 3,
        bandwidth_days: float = 10.0,
        sequential: bool = False,
        levels=QUANTILE_LEVELS,
        calendar: tuple[str, ...] = CALENDAR_FEATURES,
        seed: int | None = 0,
    ):
        self.max_horizon = max_horizon
        self.n_estimators = n_estimators
        self.max_depth = max_depth
        self.learning_rate = learning_rate
        self.min_child_weight = min_child_weight
        self.n_origins = n_origins
        self.leads_per_origin = leads_per_origin
        self.n_folds = n_folds
        self.bandwidth_days = bandwidth_days
        self.sequential = sequential
        self.levels = levels
        self.calendar = calendar
        self.seed = seed

    # -- features -----------------------------------------------------------
    def _design(
        self,
        y: np.ndarray,
        times: pd.DatetimeIndex,
        clim: KernelClimatology,
        origins: np.ndarray,
        leads: np.ndarray,
        j: int,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Features, daily persistence and spread for variable j at (origin, lead).

        Returns ``x`` (n, n_features), ``p`` (n,) and ``s`` (n,); the model's
        target is ``(y(t + ℓ) - p) / s``.
        """
        d = self.steps_per_day_
        ix = pd.DatetimeIndex(times[origins] + leads * self.step_)
        cal = calendar_features(ix)[list(self.calendar)].to_numpy()
        yj = y[:, j]
        c, s = clim.mean_at(ix)[:, j], clim.spread_at(ix)[:, j]
        p = yj[origins + daily_source(leads, d)]
        now = yj[origins]
        cols = [
            leads * (self.step_ / pd.Timedelta("1h")),
            (now - p) / s,
            (now - yj[origins - self.steps_per_hour_]) / s,
            (now - yj[origins - d]) / s,
            (p - c) / s,
            c,
            s,
        ]
        return np.column_stack([cal, *cols]), p, s

    def _new_model(self, rng: np.random.Generator):
        from xgboost import XGBRegressor

        return XGBRegressor(
            n_estimators=self.n_estimators,
            max_depth=self.max_depth,
            learning_rate=self.learning_rate,
            subsample=0.8,
            min_child_weight=self.min_child_weight,
            tree_method="hist",
            n_jobs=1,
            random_state=int(rng.integers(2**31 - 1)),
        )

    def _fit_models(self, y, times, clim, end: int, rng) -> tuple[list, np.ndarray]:
        """Fit the linear part and one tree model per variable (targets < ``end``).

        Returns the models and the linear coefficients (max_horizon, n_vars, 4).
        """
        h = self._max_h()
        first = self.min_history - 1
        last = end - 1 - h
        if last - first < 10:
            raise ValueError(
                f"too little training data: {end} rows for max_horizon={h} and "
                f"{self.min_history} rows of history"
            )
        n_o = min(int(self.n_origins), last - first + 1)
        grid = np.linspace(first, last, n_o).round().astype(int)
        origins = np.repeat(grid, int(self.leads_per_origin))
        leads = rng.integers(1, h + 1, size=origins.size)
        all_o = np.repeat(grid, h)
        all_l = np.tile(np.arange(1, h + 1), grid.size)
        coef = np.empty((h, y.shape[1], 4))
        models = []
        for j in range(y.shape[1]):
            # Linear part, per lead, on every lead of the origin grid.
            x, p, s = self._design(y, times, clim, all_o, all_l, j)
            r = ((y[all_o + all_l, j] - p) / s).reshape(grid.size, h)
            a = np.concatenate(
                [np.ones((all_o.size, 1)), _linear_inputs(x)], axis=1
            ).reshape(grid.size, h, -1)
            ok = np.isfinite(r) & np.all(np.isfinite(a), axis=2)  # gaps
            r, a = np.where(ok, r, 0.0), np.where(ok[..., None], a, 0.0)
            gram = np.einsum("nhi,nhk->hik", a, a) + _RIDGE * np.eye(a.shape[2])
            coef[:, j] = np.linalg.solve(
                gram, np.einsum("nhi,nh->hi", a, r)[..., None]
            )[..., 0]
            # Trees on what the linear part leaves.
            x, p, s = self._design(y, times, clim, origins, leads, j)
            target = (y[origins + leads, j] - p) / s - _linear(coef[:, j], x, leads)
            ok = np.isfinite(target) & np.all(np.isfinite(x), axis=1)
            if ok.sum() < 100:
                raise ValueError("fewer than 100 complete training rows; use more data")
            model = self._new_model(rng)
            model.fit(x[ok], target[ok])
            models.append(model)
        return models, coef

    def _predict_y(
        self, models, coef, y, times, clim, origins
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Linear-part forecasts, tree corrections (both in units of y) and
        spreads, each (n_origins, max_horizon, n_vars)."""
        h = self._max_h()
        o = np.repeat(origins, h)
        leads = np.tile(np.arange(1, h + 1), origins.size)
        base = np.empty((origins.size, h, y.shape[1]))
        tree = np.empty_like(base)
        spread = np.empty_like(base)
        for j, model in enumerate(models):
            x, p, s = self._design(y, times, clim, o, leads, j)
            base[:, :, j] = (p + s * _linear(coef[:, j], x, leads)).reshape(-1, h)
            tree[:, :, j] = (s * model.predict(x)).reshape(-1, h)
            spread[:, :, j] = s.reshape(-1, h)
        return base, tree, spread

    def _fit(self) -> None:
        self._max_h()  # validates
        unknown = [c for c in self.calendar if c not in CALENDAR_FEATURES]
        if unknown:
            raise ValueError(
                f"calendar names {unknown} are not among {list(CALENDAR_FEATURES)}"
            )
        if int(self.n_folds) != self.n_folds or self.n_folds < 2:
            raise ValueError(f"n_folds must be an integer >= 2, got {self.n_folds}")
        self.steps_per_day_ = int(pd.Timedelta("1D") / self.step_)
        self.steps_per_hour_ = max(1, int(pd.Timedelta("1h") / self.step_))
        self.min_history = self.steps_per_day_ + 1
        rng = as_rng(self.seed)
        times = pd.DatetimeIndex(self.train_.index)
        y = self.train_.to_numpy(float)
        n = len(y)
        h = self._max_h()
        if n < self.n_folds * (h + self.min_history + 10):
            raise ValueError(
                f"too little training data: {n} rows for max_horizon={h}, "
                f"{self.min_history} rows of history and n_folds={self.n_folds}"
            )
        clim = KernelClimatology(self.train_, self.step_, self.bandwidth_days)
        spread = clim.spread_at(times)
        targets, bases, trees = [], [], []
        # Cross-fitting over blocked folds: each block's errors come from models
        # (and a climatology) that never saw it; the block itself is observed
        # history at forecast time, as it would be in use.
        for keep, held in blocked_splits(n, self.n_folds, gap=h):
            y_fold = np.full_like(y, np.nan)
            y_fold[keep] = y[keep]
            frame = pd.DataFrame(y_fold, index=times, columns=self.train_.columns)
            clim_fold = KernelClimatology(frame, self.step_, self.bandwidth_days)
            models, coef = self._fit_models(y_fold, times, clim_fold, n, rng)
            start = max(held[0], self.min_history - 1)
            origins = np.arange(start, held[-1] - h, self.steps_per_hour_)
            if origins.size == 0:
                continue
            base, tree, _ = self._predict_y(models, coef, y, times, clim_fold, origins)
            target = origins[:, None] + np.arange(1, h + 1)
            targets.append(target)
            bases.append(base)
            trees.append(tree)
        target = np.concatenate(targets)
        e_base, tree = y[target] - np.concatenate(bases), np.concatenate(trees)
        # Weight of the trees per lead and variable, least squares on held-out
        # errors, in [0, 1]: at short leads the linear part is near-optimal and
        # the trees' season-bound corrections only add noise.
        ok = np.isfinite(e_base) & np.isfinite(tree)
        e0, t0 = np.where(ok, e_base, 0.0), np.where(ok, tree, 0.0)
        den = np.sum(t0 * t0, axis=0)
        alpha = np.where(
            den > 0, np.sum(e0 * t0, axis=0) / np.where(den > 0, den, 1), 0
        )
        self.tree_weight_ = np.clip(alpha, 0.0, 1.0)  # (max_horizon, n_vars)
        # Standardise by the final climatology, the one forecasts will use.
        err = (e_base - self.tree_weight_ * tree) / spread[target]
        self.error_quantiles_ = lead_quantiles(err, np.asarray(self.levels, float))
        self.rho_ = copula_correlation(err)
        self.climatology_ = clim
        self.models_, self.linear_coef_ = self._fit_models(y, times, clim, n, rng)

    def _predict(self, history, horizon, index):
        hist = history.iloc[-self.min_history :]
        y = hist.to_numpy(float)
        times = pd.DatetimeIndex(hist.index)
        base, tree, spread = self._predict_y(
            self.models_,
            self.linear_coef_,
            y,
            times,
            self.climatology_,
            np.array([len(y) - 1]),
        )
        mean = (base[0] + self.tree_weight_ * tree[0])[:horizon]
        spread = spread[0, :horizon]
        quant = mean[None] + spread[None] * self.error_quantiles_[:, :horizon]
        return mean, np.asarray(self.levels, float), quant, self.rho_
