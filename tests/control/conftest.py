"""Shared control fixtures: a small linear room, its problems, a fitted poly model.

The linear-Gaussian room model has the DynamicModel interface:

y_t = y_{t-1} + a (T_out,t - y_{t-1}) + b u_t + c u_{t-1} + N(0, s²): a first-order
room, cheap enough to run every inverse method in a unit test, with a known
torch path and a known training range for the extrapolation guard.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from bayes_ccr.ccr.predictive import GaussianPredictive
from bayes_ccr.control import ControlProblem, History, LagSpec

SPEC = LagSpec(
    exogenous=("t_out",), controls=("power",), target="t_room", y_lags=1, u_lags=1
)


class LinearRoom:
    spec = SPEC
    supports_torch = True
    n_features_in_ = SPEC.n_features

    def __init__(self, a=0.02, b=0.5, c=0.3, noise_std=0.1, lo=None, hi=None):
        self.a, self.b, self.c, self.noise_std = a, b, c, noise_std
        # feature order: t_out, power_t, power_{t-1}, t_room_{t-1}
        self.lo = np.array([-10.0, 0.0, 0.0, 12.0]) if lo is None else lo
        self.hi = np.array([15.0, 2.0, 2.0, 25.0]) if hi is None else hi

    def _mean(self, x):
        t_out, u, u1, y1 = x[:, 0], x[:, 1], x[:, 2], x[:, 3]
        return y1 + self.a * (t_out - y1) + self.b * u + self.c * u1

    def predict_dist(self, X):
        X = np.asarray(X, dtype=float)
        m = self._mean(X)
        return GaussianPredictive(m, np.full(len(m), max(self.noise_std, 1e-12) ** 2))

    def predict_moments_torch(self, X):
        import torch

        m = self._mean(X)
        return m, torch.full_like(m, max(self.noise_std, 1e-12) ** 2)

    def training_range(self):
        return self.lo, self.hi


@pytest.fixture
def room():
    return LinearRoom()


@pytest.fixture
def make_room():
    """The LinearRoom class, for tests that need other parameters."""
    return LinearRoom


@pytest.fixture
def history():
    return History(y=np.array([19.0]), u=np.array([[0.0]]))


@pytest.fixture
def forecast():
    # 2 days of cold weather at 15 min with a daily cycle
    t = np.arange(192) / 96.0
    return (2.0 + 4.0 * np.sin(2 * np.pi * (t - 0.3)))[:, None]


def control_problem(room, history, forecast, **kw):
    """A ControlProblem on the linear room: 24 h at 21 °C, 0-2 kW, blocks of 4."""
    args = {
        "model": room,
        "forecast": forecast,
        "setpoint": 21.0,
        "bounds": (0.0, 2.0),
        "horizon": 96,
        "blocking": 4,
        "history": history,
    }
    return ControlProblem(**(args | kw))


@pytest.fixture(scope="module")
def poly_model():
    """The closed loop's default model with poly experts, on 7 days before 01-20."""
    from bayes_ccr.control.closed_loop import fit_default_model
    from bayes_ccr.data.weather import load_weather

    wx = load_weather("greensboro")
    model, _ = fit_default_model(
        wx, pd.Timestamp("2021-01-20"), 7.0, expert="poly", n_clusters=2, seed=0
    )
    return model
