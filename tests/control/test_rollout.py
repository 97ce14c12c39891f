"""The horizon rollout: spread, determinism, torch agreement, divergence."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from bayes_ccr.control import History, rollout, rollout_torch
from bayes_ccr.control.lags import LagSpec, make_lagged
from tests.seeds import seeded
from tests.tolerance import z_crit


def test_sampled_spread_grows_with_lead_time(room, history, forecast):
    U = np.full((2000, 96), 0.5)
    res = rollout(room, room.spec, history, forecast, U, sample=True, seed=seeded(1))
    sd = res.y.std(axis=0)
    # Random-walk-like accumulation: sd at lead k ~ s·sqrt(Σ (1-a)^(2j)).
    assert sd[0] == pytest.approx(0.1, rel=0.1)
    assert sd[95] > 3 * sd[0]
    # (No check that the sample sds rise step by step: towards 24 h the AR(1)
    # sd saturates, rising 0.5 % per 3 h, less than its 1.6 % sampling error.
    # The comparison with theory at every lead below is the growth check.)
    # Theory for the AR(1) error: var_k = s² Σ_{j<k} (1-a)^{2j}
    k = np.arange(1, 97)
    theory = 0.1 * np.sqrt((1 - (1 - 0.02) ** (2 * k)) / (1 - (1 - 0.02) ** 2))
    # sd estimate from 2000 draws has relative standard error 1/sqrt(2·1999) ≈ 1.6 %;
    # 96 leads (and the first check) share a false-alarm rate of 1e-3.
    rtol = z_crit(97) / np.sqrt(2 * (U.shape[0] - 1))
    np.testing.assert_allclose(sd, theory, rtol=rtol)


def test_zero_noise_sample_equals_mean_rollout(make_room, history, forecast):
    quiet = make_room(noise_std=0.0)
    rng = np.random.default_rng(4)
    U = rng.uniform(0, 1.5, size=(7, 96))
    a = rollout(quiet, quiet.spec, history, forecast, U, sample=True, seed=3).y
    b = rollout(quiet, quiet.spec, history, forecast, U, sample=False).y
    np.testing.assert_allclose(a, b, atol=1e-9)


def test_mean_rollout_by_hand(room, history, forecast):
    U = np.zeros((1, 3))
    U[0, 1] = 1.0
    y = rollout(room, room.spec, history, forecast, U, sample=False).y[0]
    y1 = 19.0 + 0.02 * (forecast[0, 0] - 19.0)
    y2 = y1 + 0.02 * (forecast[1, 0] - y1) + 0.5
    y3 = y2 + 0.02 * (forecast[2, 0] - y2) + 0.3
    np.testing.assert_allclose(y, [y1, y2, y3])


def test_torch_and_numpy_rollouts_agree(room, history, forecast):
    rng = np.random.default_rng(0)
    U = rng.uniform(0, 1.5, size=(5, 96))
    ref = rollout(room, room.spec, history, forecast, U, sample=False)
    Ut = torch.tensor(U, requires_grad=True)
    mean, var = rollout_torch(room, room.spec, history, forecast, Ut)
    np.testing.assert_allclose(mean.detach().numpy(), ref.y, atol=1e-10)
    np.testing.assert_allclose(var.detach().numpy(), ref.var, atol=1e-12)
    mean[:, -1].sum().backward()
    assert torch.isfinite(Ut.grad).all()
    # The last temperature depends on every earlier control.
    assert (Ut.grad[:, :-1] > 0).all()


def test_diverging_member_is_nan_and_others_go_on(make_room, history, forecast):
    unstable = make_room(a=-0.2)  # |1 - a| > 1: explodes when fed back
    U = np.zeros((2, 96))
    U[1] = 1.0
    res = rollout(unstable, unstable.spec, history, forecast, U, sample=False)
    assert np.isnan(res.y[:, -1]).all()
    stable = make_room()
    ok = rollout(stable, stable.spec, history, forecast, U, sample=False)
    assert np.isfinite(ok.y).all()


def test_forecast_sample_paths_per_member(room, history, forecast):
    paths = np.stack([forecast, forecast + 10.0])
    U = np.zeros((2, 96))
    y = rollout(room, room.spec, history, paths, U, sample=False).y
    assert np.all(y[1, 1:] > y[0, 1:])


def test_bad_inputs(room, history, forecast):
    with pytest.raises(
        ValueError, match="forecast covers 192 steps, the horizon is 200"
    ):
        rollout(room, room.spec, history, forecast, np.zeros((1, 200)))
    with pytest.raises(ValueError, match="exogenous inputs must be"):
        rollout(room, room.spec, history, forecast[:, [0, 0]], np.zeros((1, 4)))
    with pytest.raises(ValueError, match=r"history.y must have shape \(1,\)"):
        rollout(
            room,
            room.spec,
            History(np.zeros(2), np.zeros((1, 1))),
            forecast,
            np.zeros((1, 4)),
        )


def test_make_lagged_layout():
    import pandas as pd

    spec = LagSpec(
        exogenous=("e",),
        controls=("u",),
        target="y",
        y_lags=2,
        u_lags=1,
        control_delay=0,
    )
    frame = pd.DataFrame(
        {"e": [1.0, 2, 3, 4], "u": [10.0, 20, 30, 40], "y": [5.0, 6, 7, 8]}
    )
    X, y, idx = make_lagged(frame, spec)
    np.testing.assert_array_equal(X, [[3, 30, 20, 6, 5], [4, 40, 30, 7, 6]])
    np.testing.assert_array_equal(y, [7, 8])
    assert list(idx) == [2, 3]
    assert spec.feature_names() == ["e", "u", "u (t-1)", "y (t-1)", "y (t-2)"]
    causal = LagSpec(exogenous=("e",), controls=("u",), target="y", y_lags=1, u_lags=1)
    Xc, yc, _ = make_lagged(frame, causal)
    # control_delay=1: the row for y_t carries u_{t-1} and u_{t-2}, never u_t.
    np.testing.assert_array_equal(Xc, [[3, 20, 10, 6], [4, 30, 20, 7]])
    np.testing.assert_array_equal(yc, [7, 8])
    assert causal.feature_names() == ["e", "u (t-1)", "u (t-2)", "y (t-1)"]
    with pytest.raises(ValueError, match="not in the data"):
        make_lagged(frame.drop(columns="e"), spec)
    with pytest.raises(ValueError, match="without controls must have u_lags=0"):
        LagSpec(exogenous=("e",), controls=(), target="y", u_lags=1)
