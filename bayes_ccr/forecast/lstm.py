"""LSTM weather forecaster with look-back 7 (paper §3.2), Gaussian output head.

The network reads the last ``lookback`` = 7 steps (at the forecaster's own
resolution: 7 hours on hourly data, the paper's setting; fit it on
``load_weather(..., step="1h")`` for that) and outputs, for every lead
1..max_horizon and variable at once (*direct* multi-step: no fed-back
predictions, one network call per forecast), the mean and log-variance of

    r(t, ℓ) = [y(t + ℓ) - y(t) - (c(t + ℓ) - c(t))] / s(t + ℓ),

the departure from *anomaly persistence* (the current value carried forward
along the climatological diurnal cycle c, in units of the climatological
spread s; :class:`~bayes_ccr.forecast.climatology.KernelClimatology`). Inputs
per step: the change from now, ``(y(t - k) - y(t)) / s(t)``, the clipped
standardised anomaly ``(y - c) / s`` and the hour of the day as sine and
cosine, for every variable (standardised variables, as the paper trains on).
Working with changes rather than levels keeps the inputs in range when a
held-out season has a biased climatology.

Training minimises the Gaussian negative log-likelihood with Adam; the last
``validation_fraction`` of the origins (a block in time, after a gap of
max_horizon) selects the epoch (early stopping) and recalibrates the variance
per lead and variable (the mean squared standardised validation error), and
its errors give the copula correlation along lead. Randomness (initial
weights, batch order) comes from ``seed``; torch's global generator is left
untouched (``torch.random.fork_rng``).
"""

from __future__ import annotations

import numpy as np
import pandas as pd
from scipy import special

from bayes_ccr.forecast.base import QUANTILE_LEVELS, Forecaster, as_rng
from bayes_ccr.forecast.climatology import KernelClimatology
from bayes_ccr.forecast.residuals import copula_correlation

__all__ = ["LSTMForecaster"]


def _network(n_inputs: int, hidden: int, n_outputs: int):
    import torch
    from torch import nn

    class _Net(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.lstm = nn.LSTM(n_inputs, hidden, batch_first=True)
            self.head = nn.Linear(hidden, 2 * n_outputs)

        def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
            out, _ = self.lstm(x)
            mu, log_var = self.head(out[:, -1]).chunk(2, dim=-1)
            return mu, log_var.clamp(-10.0, 10.0)

    return _Net()


class LSTMForecaster(Forecaster):
    """Direct multi-step LSTM forecaster with a Gaussian head.

    Parameters
    ----------
    max_horizon : int
        Leads (steps) the network outputs; longer horizons raise.
    lookback : int
        Input window (steps), 7 as in the paper.
    hidden_size : int
        LSTM units.
    n_epochs, batch_size, learning_rate : int, int, float
        Adam training settings.
    validation_fraction : float
        Trailing fraction of origins for early stopping and variance calibration.
    bandwidth_days, sequential, levels :
        As in :class:`~bayes_ccr.forecast.base.Forecaster`.
    seed : int or None
        Seed of the weights and the batch order.
    """

    def __init__(
        self,
        max_horizon: int = 24,
        lookback: int = 7,
        hidden_size: int = 32,
        n_epochs: int = 30,
        batch_size: int = 256,
        learning_rate: float = 3e-3,
        validation_fraction: float = 0.15,
        bandwidth_days: float = 10.0,
        sequential: bool = False,
        levels=QUANTILE_LEVELS,
        seed: int | None = 0,
    ):
        self.max_horizon = max_horizon
        self.lookback = lookback
        self.hidden_size = hidden_size
        self.n_epochs = n_epochs
        self.batch_size = batch_size
        self.learning_rate = learning_rate
        self.validation_fraction = validation_fraction
        self.bandwidth_days = bandwidth_days
        self.sequential = sequential
        self.levels = levels
        self.seed = seed

    def _inputs(
        self, y: np.ndarray, times: pd.DatetimeIndex, origins: np.ndarray
    ) -> np.ndarray:
        """Network inputs (n_origins, lookback, 2 n_vars + 2)."""
        clim = self.climatology_
        s, c = clim.spread_at(times), clim.mean_at(times)
        rows = origins[:, None] + np.arange(-self.lookback + 1, 1)  # (n, L)
        change = (y[rows] - y[origins][:, None]) / s[origins][:, None]
        anomaly = np.clip((y[rows] - c[rows]) / s[rows], -5.0, 5.0)
        hour = 2 * np.pi * np.asarray(times.hour + times.minute / 60.0)[rows] / 24
        return np.concatenate(
            [change, anomaly, np.sin(hour)[..., None], np.cos(hour)[..., None]],
            axis=2,
        )

    def _baseline(self, y, times, origins, index_fn):
        """Anomaly persistence and the spread at the targets, (n, H, V) each."""
        clim = self.climatology_
        h = self._max_h()
        target_times = index_fn(origins)
        c_t = clim.mean_at(target_times).reshape(origins.size, h, -1)
        s_t = clim.spread_at(target_times).reshape(origins.size, h, -1)
        c_o = clim.mean_at(pd.DatetimeIndex(times[origins]))
        return y[origins][:, None] + c_t - c_o[:, None], s_t

    def _target_times(self, times: pd.DatetimeIndex):
        h = self._max_h()
        step = self.step_

        def index_fn(origins: np.ndarray) -> pd.DatetimeIndex:
            t0 = times[origins]
            return pd.DatetimeIndex(
                (
                    t0.values[:, None]
                    + pd.to_timedelta(np.arange(1, h + 1) * step).values
                ).ravel()
            )

        return index_fn

    def _fit(self) -> None:
        import torch

        self._max_h()  # validates
        if int(self.lookback) != self.lookback or self.lookback < 2:
            raise ValueError(f"lookback must be an integer >= 2, got {self.lookback}")
        if not 0.0 < self.validation_fraction < 1.0:
            raise ValueError(
                "validation_fraction must lie in (0, 1), "
                f"got {self.validation_fraction}"
            )
        self.min_history = int(self.lookback)
        h = self._max_h()
        self.climatology_ = KernelClimatology(
            self.train_, self.step_, self.bandwidth_days
        )
        y = self.train_.to_numpy(float)
        times = pd.DatetimeIndex(self.train_.index)
        origins = np.arange(self.lookback - 1, len(y) - h)
        if origins.size < 50:
            raise ValueError(
                f"too little training data: {len(y)} rows for max_horizon={h} "
                f"and lookback={self.lookback}"
            )
        x = self._inputs(y, times, origins)
        base, s_t = self._baseline(y, times, origins, self._target_times(times))
        target = origins[:, None] + np.arange(1, h + 1)
        r = (y[target] - base) / s_t
        ok = np.all(np.isfinite(x), axis=(1, 2)) & np.all(np.isfinite(r), axis=(1, 2))
        x, r = x[ok], r[ok]
        n_val = max(1, round(self.validation_fraction * len(x)))
        n_tr = len(x) - n_val - h  # a gap of max_horizon origins
        if n_tr < 50 or n_val < 20:
            raise ValueError("too little training data for a validation block")
        xt = torch.as_tensor(x, dtype=torch.float32)
        rt = torch.as_tensor(r.reshape(len(r), -1), dtype=torch.float32)
        rng = as_rng(self.seed)
        with torch.random.fork_rng():
            torch.manual_seed(int(rng.integers(2**31 - 1)))
            net = _network(x.shape[2], int(self.hidden_size), rt.shape[1])
            opt = torch.optim.Adam(net.parameters(), lr=float(self.learning_rate))
            g = torch.Generator().manual_seed(int(rng.integers(2**31 - 1)))
            best, best_state = np.inf, None
            for _ in range(int(self.n_epochs)):
                net.train()
                for idx in torch.randperm(n_tr, generator=g).split(self.batch_size):
                    mu, lv = net(xt[idx])
                    loss = 0.5 * (lv + (rt[idx] - mu) ** 2 * torch.exp(-lv)).mean()
                    opt.zero_grad()
                    loss.backward()
                    opt.step()
                net.eval()
                with torch.no_grad():
                    mu, lv = net(xt[-n_val:])
                    val = float(
                        (0.5 * (lv + (rt[-n_val:] - mu) ** 2 * torch.exp(-lv))).mean()
                    )
                if val < best:
                    best = val
                    best_state = {k: v.clone() for k, v in net.state_dict().items()}
            net.load_state_dict(best_state)
            net.eval()
            with torch.no_grad():
                mu, lv = net(xt[-n_val:])
        shape = (n_val, h, -1)
        zval = (r[-n_val:] - mu.numpy().reshape(shape)) / np.exp(
            0.5 * lv.numpy().reshape(shape)
        )
        self.variance_factor_ = np.mean(zval**2, axis=0)  # (H, V)
        self.rho_ = copula_correlation(zval)
        self.network_ = net

    def _predict(self, history, horizon, index):
        import torch

        hist = history.iloc[-self.min_history :]
        y = hist.to_numpy(float)
        times = pd.DatetimeIndex(hist.index)
        o = np.array([len(y) - 1])
        x = torch.as_tensor(self._inputs(y, times, o), dtype=torch.float32)
        with torch.no_grad():
            mu, lv = self.network_(x)
        h = self._max_h()
        base, s_t = self._baseline(y, times, o, self._target_times(times))
        mu = mu.numpy().reshape(h, -1)
        sd = np.sqrt(np.exp(lv.numpy().reshape(h, -1)) * self.variance_factor_)
        mean = (base[0] + s_t[0] * mu)[:horizon]
        sd = (s_t[0] * sd)[:horizon]
        levels = np.asarray(self.levels, float)
        quant = mean[None] + sd[None] * special.ndtri(levels)[:, None, None]
        return mean, levels, quant, self.rho_
