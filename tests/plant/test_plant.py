"""Closed-loop plant and the baseline controllers."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from bayes_ccr.data.errors import DataError
from bayes_ccr.plant.building import RCBuilding
from bayes_ccr.plant.controllers import PIController, Thermostat
from bayes_ccr.plant.heat_pump import HeatPump
from bayes_ccr.plant.plant import Plant, run_closed_loop
from bayes_ccr.plant.scenario import Scenario
from bayes_ccr.plant.windows import heating_windows
from tests.seeds import seeded


def _cold_week(weather: pd.DataFrame, warmup_days: int = 2) -> pd.DataFrame:
    w = heating_windows(weather, days=7, warmup_days=warmup_days)["peak_heating"]
    return w.slice(weather)


def _plant(weather, kind="gshp", scenario=None, seed=1, **kw) -> Plant:
    return Plant(
        RCBuilding(), HeatPump.default(kind), weather, scenario, seed=seed, **kw
    )


def test_make_step_follows_the_discrete_model(greensboro):
    w = greensboro.iloc[:10]
    p = _plant(w, scenario=Scenario(noise_std=0.0))
    x0 = p.state
    y = p.make_step(1.0)
    hp, b = p.heat_pump, p.building
    cop = float(hp.cop(x0[2] + hp.supply_offset, w["temp_ground"].iloc[0]))
    u = np.array([w["temp_air"].iloc[0], w["ghi"].iloc[0] / 1000, cop, 0.2])
    m = b.discretize(0.25)
    np.testing.assert_allclose(p.state, m.ad @ x0 + m.bd @ u, rtol=1e-14)
    assert y == p.state[3]
    row = p.history().iloc[0]
    assert row["heat"] == pytest.approx(cop)
    assert row["power"] == 1.0


def test_energy_balance_through_the_plant(greensboro):
    """Heat pump + solar + gains = storage change + losses over a closed loop."""
    w = greensboro.iloc[: 96 * 5]
    p = _plant(w, seed=4)
    x_start = p.state
    h = run_closed_loop(p, Thermostat.for_plant(p), len(w))
    b = p.building
    m = b.discretize(p.dt_hours)
    xs = h[["t_air", "t_envelope", "t_emitter", "t_sensor"]].to_numpy()
    u = np.column_stack(
        [h["t_ambient"], h["ghi"] / 1000, h["heat"], h["internal_gains"]]
    )
    te_int = xs @ m.int_x[1] + u @ m.int_u[1]
    loss = np.sum(te_int - h["t_ambient"] * p.dt_hours) / b.rea
    heat_in = np.sum(h["heat"] + b.window_area * u[:, 1] + u[:, 3]) * p.dt_hours
    storage = b.capacities @ (p.state - x_start)
    assert abs(heat_in - storage - loss) < 1e-9 * heat_in


def test_noise_and_seed(greensboro):
    w = greensboro.iloc[:2001]
    runs = []
    for seed in map(seeded, (7, 7, 8)):
        p = _plant(w, seed=seed)
        run_closed_loop(p, Thermostat.for_plant(p), 2000)
        runs.append(p.history())
    pd.testing.assert_frame_equal(runs[0], runs[1])
    assert not np.allclose(
        runs[0]["measured_temperature"], runs[2]["measured_temperature"]
    )
    err = runs[0]["measured_temperature"] - runs[0]["t_sensor"]
    # sd of 2000 draws of N(0, 0.1²): standard error 0.1/sqrt(2·2000) = 0.0016.
    assert err.std() == pytest.approx(0.1, abs=5 * 0.0016)
    assert abs(err.mean()) < 5 * 0.1 / np.sqrt(2000)


def test_bad_power_leaves_the_plant_unchanged(greensboro):
    p = _plant(greensboro.iloc[:10])
    x = p.state
    for u in (-0.5, 10.0, float("nan")):
        with pytest.raises(ValueError, match="power"):
            p.make_step(u)
    assert p.k == 0
    assert np.array_equal(p.state, x)


def test_running_past_the_weather(greensboro):
    p = _plant(greensboro.iloc[:3])
    with pytest.raises(DataError, match="exceeds"):
        run_closed_loop(p, Thermostat.for_plant(p), 4)
    for _ in range(3):
        p.make_step(0.0)
    with pytest.raises(DataError, match="end of its weather"):
        p.make_step(0.0)


def test_nan_weather_is_an_error(greensboro):
    w = greensboro.iloc[:10].copy()
    w.iloc[4, w.columns.get_loc("temp_air")] = np.nan
    with pytest.raises(DataError, match="temp_air"):
        _plant(w)
    with pytest.raises(DataError, match="temp_ground"):
        _plant(greensboro.iloc[:10].drop(columns="temp_ground"))


def test_start_must_be_a_step(greensboro):
    with pytest.raises(DataError, match="start"):
        _plant(greensboro, start="2021-02-01 00:07")
    p = _plant(greensboro, start="2021-02-01")
    assert p.time == pd.Timestamp("2021-02-01")


def test_default_initial_state_holds_the_setpoint(greensboro):
    p = _plant(greensboro, start="2021-01-10", scenario=Scenario(noise_std=0.0))
    assert p.state[3] == pytest.approx(17.5)
    b = p.building
    # Equilibrium: the emitter sits above the room by heat·Rih, heat >= 0.
    assert p.state[2] >= p.state[0]
    assert p.state[1] < p.state[0]
    assert b.ua > 0


def test_thermostat_logic():
    th = Thermostat(21.0, p_on=2.0)
    ys = [21.0, 20.8, 20.7, 20.9, 21.2, 21.3, 21.1, 20.76]
    want = [0, 0, 2, 2, 2, 0, 0, 0]
    assert [th.make_step(y) for y in ys] == want


def test_thermostat_schedule_runs_out():
    th = Thermostat(np.array([21.0, 21.0]), p_on=1.0)
    th.make_step(20.0)
    th.make_step(20.0)
    with pytest.raises(ValueError, match="2 steps"):
        th.make_step(20.0)


@pytest.mark.parametrize("kind", ["gshp", "ashp"])
def test_thermostat_holds_the_band_in_the_coldest_week(kind, greensboro_5min):
    """Constant 21 °C, band [20, 23], 5-minute steps, coldest Greensboro week.

    At 15-minute steps an on/off controller reacts too late for the fast air
    mode and dips up to 0.3 K below the band (see the module docs).
    """
    w = _cold_week(greensboro_5min, warmup_days=1)
    p = _plant(w, kind, Scenario.constant(21.0))
    h = run_closed_loop(p, Thermostat.for_plant(p), len(w)).iloc[288:]
    room = h["room_temperature"]
    assert room.min() >= 20.0
    assert room.max() <= 23.0
    assert (h["power"] > 0).mean() > 0.2  # it had to work for it


@pytest.mark.parametrize(
    ("site", "kind"),
    [("greensboro", "gshp"), ("greensboro", "ashp"), ("sandpoint", "gshp")],
)
def test_pi_holds_the_setpoint_in_the_coldest_week(site, kind, request):
    weather = request.getfixturevalue(site)
    w = _cold_week(weather)
    p = _plant(w, kind, Scenario.constant(21.0))
    h = run_closed_loop(p, PIController.for_plant(p), len(w)).iloc[192:]
    err = h["room_temperature"] - 21.0
    assert abs(err.mean()) < 0.1
    assert err.abs().max() < 1.0
    assert (h["power"] < p.heat_pump.p_max).mean() > 0.95  # not simply saturated


def test_pi_and_thermostat_on_the_default_schedule(greensboro):
    """Outside the morning recovery (06:00-09:00) both stay inside the band.

    The PI controller strictly; the thermostat at 15-min steps within twice its
    hysteresis below the band (its late reaction, see the thermostat test).
    """
    w = _cold_week(greensboro)
    for make, margin in ((PIController.for_plant, 0.0), (Thermostat.for_plant, 0.5)):
        p = _plant(w)
        h = run_closed_loop(p, make(p), len(w)).iloc[192:]
        hour = h.index.hour
        calm = (hour < 6) | (hour >= 9)
        room = h["room_temperature"][calm]
        assert (room >= h["comfort_lower"][calm] - margin).all()
        assert (room <= h["comfort_upper"][calm]).all()


def test_pi_anti_windup():
    pi = PIController(21.0, p_max=1.5, kp=0.4, ti_hours=0.8, dt_hours=0.25)
    for _ in range(200):
        assert pi.make_step(15.0) == 1.5
    # Kp·e = 2.4 kW alone saturates, so the integral never grew: once the room
    # passes the setpoint the output drops at once instead of after hours of
    # unwinding an integral of 200 steps · 6 K · 0.25 h = 300 K·h.
    assert pi.integral == 0.0
    assert pi.make_step(21.5) == 0.0


def test_pi_maps_below_minimum_to_off():
    pi = PIController(21.0, p_max=2.0, kp=0.1, ti_hours=100.0, dt_hours=0.25, p_min=0.5)
    assert pi.make_step(20.0) == 0.0  # 0.1 kW requested, below p_min


def test_simc_gains_documented(greensboro):
    kp, ti = PIController.simc_gains(_plant(greensboro))
    assert kp == pytest.approx(0.33, abs=0.05)
    assert ti == pytest.approx(0.788, abs=0.01)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [({"kp": 0.0}, "kp"), ({"ti_hours": -1.0}, "ti_hours"), ({"p_min": 5.0}, "p_min")],
)
def test_bad_pi(kwargs, match):
    base = {
        "setpoint": 21.0,
        "p_max": 2.0,
        "kp": 0.4,
        "ti_hours": 1.0,
        "dt_hours": 0.25,
    }
    with pytest.raises(ValueError, match=match):
        PIController(**{**base, **kwargs})


def test_bad_measurement():
    with pytest.raises(ValueError, match="finite"):
        Thermostat(21.0, p_on=1.0).make_step(float("nan"))
