"""Heat pump: Staffell COP curves, clipping, power limits, default sizing."""

from __future__ import annotations

import numpy as np
import pytest

from bayes_ccr.plant.building import RCBuilding
from bayes_ccr.plant.heat_pump import HeatPump, admissible_power
from bayes_ccr.plant.windows import heating_windows


def test_cop_staffell_values():
    # ΔT = 30 K: ASHP 6.81 - 3.63 + 0.567; GSHP 8.77 - 4.5 + 0.6606.
    assert float(HeatPump.ashp().cop(35.0, 5.0)) == pytest.approx(3.747, abs=1e-12)
    assert float(HeatPump.gshp().cop(40.0, 10.0)) == pytest.approx(4.9306, abs=1e-12)


def test_cop_clipped_to_fit_range():
    hp = HeatPump.gshp()
    assert float(hp.cop(20.0, 15.0)) == pytest.approx(float(hp.cop(30.0, 15.0)))
    assert float(hp.cop(100.0, 0.0)) == pytest.approx(8.77 - 9.0 + 0.000734 * 3600)
    dts = np.linspace(0, 120, 241)
    cops = HeatPump.ashp().cop(dts, 0.0)
    assert np.all(np.diff(cops) <= 1e-12)  # non-increasing in the lift
    assert cops.min() >= 1.0


def test_heat_is_cop_times_power():
    hp = HeatPump.ashp()
    heat, cop = hp.heat(2.0, 25.0, -5.0)
    assert cop == pytest.approx(float(hp.cop(25.0 + hp.supply_offset, -5.0)))
    assert heat == pytest.approx(2.0 * cop)
    assert hp.heat(0.0, 25.0, -5.0)[0] == 0.0


@pytest.mark.parametrize(
    ("power", "match"),
    [
        (-0.1, ">= 0"),
        (2.6, "exceeds p_max"),
        (float("nan"), "finite"),
        ("abc", "number"),
    ],
)
def test_bad_power(power, match):
    with pytest.raises(ValueError, match=match):
        HeatPump.ashp().check_power(power)


def test_minimum_on_power():
    hp = HeatPump.gshp(p_min=0.5)
    assert hp.check_power(0.0) == 0.0
    assert hp.check_power(0.5) == 0.5
    with pytest.raises(ValueError, match="p_min"):
        hp.check_power(0.2)


def test_admissible_power_is_the_nearest_admissible_value():
    """{0} ∪ [p_min, p_max]: clip, then (0, p_min) to the nearer end."""
    hp = HeatPump.gshp(p_min=0.5)  # p_max 1.5
    asked = np.array([-1.0, 0.0, 0.1, 0.2499, 0.25, 0.3, 0.5, 0.9, 1.5, 2.0])
    got = hp.admissible(asked)
    np.testing.assert_array_equal(
        got, [0.0, 0.0, 0.0, 0.0, 0.5, 0.5, 0.5, 0.9, 1.5, 1.5]
    )
    for u in got:
        hp.check_power(u)  # the plant accepts every one
    assert hp.admissible(0.3) == 0.5
    assert isinstance(hp.admissible(0.3), float)
    # No minimum: clipping only, numbers unchanged.
    u = np.linspace(0.0, 1.5, 31)
    np.testing.assert_array_equal(HeatPump.gshp().admissible(u), u)
    with pytest.raises(ValueError, match="finite"):
        hp.admissible(float("nan"))
    with pytest.raises(ValueError, match="p_min"):
        admissible_power(0.3, 2.0, 1.0)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"kind": "oil"}, "kind"),
        ({"p_max": 0.0}, "p_max"),
        ({"p_min": 3.0}, "p_min"),
        ({"supply_offset": -1.0}, "supply_offset"),
        ({"cop_min": 0.5}, "cop_min"),
    ],
)
def test_bad_config(kwargs, match):
    with pytest.raises(ValueError, match=match):
        HeatPump(**kwargs)


def test_default_kind():
    assert HeatPump.default("gshp").p_max == 1.5
    assert HeatPump.default("ashp").p_max == 2.5
    with pytest.raises(ValueError, match="kind"):
        HeatPump.default("water")


@pytest.mark.parametrize("site", ["greensboro", "sandpoint"])
@pytest.mark.parametrize("kind", ["gshp", "ashp"])
def test_default_size_holds_21c_in_the_coldest_week(site, kind, request):
    """Full power covers the steady heat need at 21 °C with 25 % margin.

    Worst case in the coldest 7-day window: its mean air temperature for the
    load; the source at its coldest; no solar or internal gains.
    """
    weather = request.getfixturevalue(site)
    b = RCBuilding()
    w = heating_windows(weather, days=7, warmup_days=0)["peak_heating"].slice(weather)
    need = b.heating_needed(21.0, w["temp_air"].mean())
    hp = HeatPump.default(kind)
    t_emit = 21.0 + need * b.rih  # emitter above the room at that heat flow
    t_source = w[hp.source].min()
    capacity = float(hp.cop(t_emit + hp.supply_offset, t_source)) * hp.p_max
    assert capacity >= 1.25 * need
