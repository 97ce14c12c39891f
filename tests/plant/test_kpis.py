"""Building KPIs (BOPTEST semantics) against hand-computed values."""

from __future__ import annotations

import numpy as np
import pytest

from bayes_ccr.metrics import (
    cost_tot,
    ener_tot,
    kelvin_hours,
    n_switches,
    peak_power,
    tdis_tot,
    time_rat,
)


def test_tdis_tot_by_hand():
    # Band [20, 23]; deviations 0, 1, 0.5, 0, 2 at 0.5 h spacing.
    temp = [20.0, 19.0, 23.5, 21.0, 25.0]
    # Trapezoid: 0.5 · (0/2 + 1 + 0.5 + 0 + 2/2) = 1.25 K·h.
    assert tdis_tot(temp, 20.0, 23.0, 0.5) == pytest.approx(1.25)
    assert tdis_tot(temp, 20.0, 23.0, 0.5) == kelvin_hours(temp, 20.0, 23.0, 0.5)


def test_ener_tot_by_hand():
    p = [1.0, 2.0, 0.0, 3.0]
    # Held over 15 min each: 6 kWh·0.25 = 1.5 kWh on 120 m².
    assert ener_tot(p, 0.25, 120.0) == pytest.approx(1.5 / 120)
    # Trapezoid: 0.25 · (0.5 + 2 + 0 + 1.5) = 1.0 kWh.
    assert ener_tot(p, 0.25, 120.0, rule="trapezoid") == pytest.approx(1.0 / 120)


def test_cost_tot_by_hand():
    p = [1.0, 2.0, 0.0, 3.0]
    price = [0.15, 0.30, 0.30, 0.15]
    # 0.25 h · (0.15 + 0.6 + 0 + 0.45) = 0.3 currency on 100 m².
    assert cost_tot(p, price, 0.25, 100.0) == pytest.approx(0.003)
    assert cost_tot(p, 0.2, 0.25, 1.0) == pytest.approx(0.2 * 1.5)


def test_peak_power_by_hand():
    p = [0.0, 3.0, 3.0, 0.0, 1.0, 1.0, 5.0]  # 5-min samples
    # 15-min windows: mean(0, 3, 3) = 2, mean(0, 1, 1) = 2/3; the last is partial.
    assert peak_power(p, 5 / 60) == pytest.approx(2.0)
    assert peak_power(p, 5 / 60, floor_area=100.0) == pytest.approx(0.02)
    assert peak_power([1.0, 4.0], 0.25) == pytest.approx(4.0)
    with pytest.raises(ValueError, match="whole multiple"):
        peak_power(p, 0.1)
    with pytest.raises(ValueError, match="fewer than one window"):
        peak_power([1.0], 5 / 60)


def test_time_rat_by_hand():
    assert time_rat([1.0, 2.0, 3.0], 900.0) == pytest.approx(2.0 / 900.0)
    with pytest.raises(ValueError, match="compute_seconds"):
        time_rat([-1.0], 900.0)


def test_n_switches_by_hand():
    assert n_switches([0, 1, 1, 0, 0, 2, 0]) == 4
    assert n_switches([1, 1, 1]) == 0
    assert n_switches([0.05, 0.5, 0.05], threshold=0.1) == 2


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda: ener_tot([1.0, np.nan], 0.25, 120.0), "power"),
        (lambda: ener_tot([1.0], 0.25, 0.0), "floor_area"),
        (lambda: ener_tot([1.0], -0.25, 10.0), "step_hours"),
        (lambda: ener_tot([1.0, 2.0], 0.25, 10.0, rule="simpson"), "rule"),
        (lambda: cost_tot([1.0], [np.nan], 0.25, 10.0), "price"),
        (lambda: n_switches([]), "power"),
    ],
)
def test_bad_kpi_inputs(call, match):
    with pytest.raises(ValueError, match=match):
        call()


def test_closed_loop_kpis_match_the_metrics(greensboro):
    from bayes_ccr.plant import (
        HeatPump,
        Plant,
        RCBuilding,
        Thermostat,
        closed_loop_kpis,
        run_closed_loop,
    )

    w = greensboro.iloc[: 96 * 3]
    p = Plant(RCBuilding(), HeatPump.gshp(), w, seed=2)
    h = run_closed_loop(p, Thermostat.for_plant(p), len(w))
    start = w.index[96]
    k = closed_loop_kpis(h, 120.0, start=start)
    s = h[h.index >= start]
    assert k["energy_kwh"] == pytest.approx(s["power"].sum() * 0.25)
    assert k["ener_tot"] == pytest.approx(k["energy_kwh"] / 120.0)
    assert k["cost_tot"] == pytest.approx((s["power"] * s["price"]).sum() * 0.25 / 120)
    assert k["tdis_tot"] == pytest.approx(
        kelvin_hours(
            s["room_temperature"], s["comfort_lower"], s["comfort_upper"], 0.25
        )
    )
    assert k["peak_power_kw"] == pytest.approx(1.5)  # the thermostat runs at p_max
    assert k["n_switches"] == n_switches(s["power"])
    with pytest.raises(ValueError, match="2 scored steps"):
        closed_loop_kpis(h, 120.0, start=w.index[-1])
