"""The closed-loop plant in the do-mpc manner: ``make_step(u) -> y``.

The plant owns the true building, heat pump, weather and sensor noise. At step
``k`` (time ``t_k``) it holds the true state ``x_k`` and the last measurement
``y_k = Ts(t_k) + ε_k``, ε ~ N(0, noise_std²). ``make_step(u_k)`` holds the
electrical power ``u_k`` and the weather of ``t_k`` constant over
``[t_k, t_k+1)`` (zero-order hold), computes the heat ``Q_k = COP_k·u_k`` with
the COP at the emitter and source temperatures of ``t_k`` (so the heat is
piecewise constant too and the discretisation stays exact), advances the state
exactly, draws the next measurement and returns it.

The room temperature is the sensor state ``Ts``: Bacher & Madsen fitted their
model to a measured temperature through ``Y = Ts + e``, so ``Ts`` is what a
noise-free thermometer in the room reads, while the air node ``Ti`` (0.09
kWh/K) is a latent state that swings fast. KPIs and the datasets use ``Ts``.

``history()`` gives one row per step taken: the time ``t_k``, the true states
at ``t_k``, the measurement ``y_k`` the controller saw, the input and heat over
``[t_k, t_k+1)``, the weather, setpoint, comfort bounds, price and gains.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
import pandas as pd

from bayes_ccr.data.errors import DataError
from bayes_ccr.plant.building import STATES, RCBuilding
from bayes_ccr.plant.heat_pump import HeatPump
from bayes_ccr.plant.scenario import Scenario
from bayes_ccr.weather_columns import WEATHER_TO_HISTORY

__all__ = ["Controller", "Plant", "run_closed_loop"]

#: The weather columns the plant reads (history order).
_WEATHER = ("temp_air", "temp_ground", "ghi")

_HISTORY = (
    "time",
    *STATES,
    "measured_temperature",
    "power",
    "heat",
    "cop",
    "t_supply",
    *(WEATHER_TO_HISTORY[c] for c in _WEATHER),
    "setpoint",
    "comfort_lower",
    "comfort_upper",
    "price",
    "internal_gains",
)


class Controller(Protocol):
    """Anything with ``make_step(y) -> u``."""

    def make_step(self, y: float) -> float: ...


class Plant:
    """Building + heat pump + weather + scenario, stepped by electrical power.

    Parameters
    ----------
    building : RCBuilding
    heat_pump : HeatPump
    weather : DataFrame
        From :func:`bayes_ccr.data.weather.load_weather`: a regular
        DatetimeIndex and columns ``temp_air``, ``temp_ground``, ``ghi``.
    scenario : Scenario, optional
        Defaults to :class:`Scenario` ().
    start : timestamp, optional
        First time step; a row of ``weather`` (default: its first row).
    x0 : array (4,), optional
        Initial state ``(Ti, Te, Th, Ts)``. Default: the steady state under the
        weather and gains of ``start`` with the constant heat that holds the
        room at the setpoint of ``start`` (no heat if the gains alone exceed it).
    seed : int, Generator or None
        Sensor-noise stream.
    """

    def __init__(
        self,
        building: RCBuilding,
        heat_pump: HeatPump,
        weather: pd.DataFrame,
        scenario: Scenario | None = None,
        *,
        start: str | pd.Timestamp | None = None,
        x0: np.ndarray | None = None,
        seed: int | np.random.Generator | None = None,
    ) -> None:
        self.building = building
        self.heat_pump = heat_pump
        self.scenario = scenario if scenario is not None else Scenario()
        self._rng = np.random.default_rng(seed)
        index = _check_weather(weather)
        self.step = index[1] - index[0]
        self.dt_hours = self.step / pd.Timedelta("1h")
        self._model = building.discretize(self.dt_hours)
        if start is None:
            k0 = 0
        else:
            ts = pd.Timestamp(start)
            k0 = int(index.searchsorted(ts))
            if k0 >= len(index) or index[k0] != ts:
                raise DataError(f"start {ts} is not a time step of the weather")
        self.index = index[k0:]
        self._ta = weather["temp_air"].to_numpy(float)[k0:]
        self._tg = weather["temp_ground"].to_numpy(float)[k0:]
        self._ghi = weather["ghi"].to_numpy(float)[k0:]
        self._src = self._ta if heat_pump.kind == "ashp" else self._tg
        sc = self.scenario
        self._sp = sc.setpoint(self.index)
        self._lo, self._hi = sc.comfort_bounds(self.index)
        self._price = sc.price(self.index)
        self._gains = sc.internal_gains(self.index)
        if x0 is None:
            x0 = _initial_state(
                building, self._sp[0], self._ta[0], self._ghi[0], self._gains[0]
            )
        x = np.asarray(x0, dtype=float)
        if x.shape != (4,) or not np.all(np.isfinite(x)):
            raise ValueError(f"x0 must be 4 finite temperatures {STATES}, got {x0!r}")
        self._x = x.copy()
        self.k = 0
        self.y = self._measure()
        self._rows: list[tuple] = []

    @property
    def n_available(self) -> int:
        """Steps left before the weather runs out."""
        return len(self.index) - self.k

    @property
    def state(self) -> np.ndarray:
        """True state ``(Ti, Te, Th, Ts)`` at the current time (a copy)."""
        return self._x.copy()

    @property
    def source_temperature(self) -> np.ndarray:
        """Heat-pump source temperature (°C) at every step of the run (a copy)."""
        return self._src.copy()

    @property
    def time(self) -> pd.Timestamp:
        """Current time ``t_k``."""
        return self.index[self.k]

    def setpoint_schedule(self, n_steps: int | None = None) -> np.ndarray:
        """Setpoints from the current step on (all remaining if ``n_steps`` is None)."""
        end = len(self.index) if n_steps is None else self.k + n_steps
        return self._sp[self.k : end].copy()

    def observe(self) -> float:
        """The current measurement ``y_k`` (no new noise is drawn)."""
        return self.y

    def _measure(self) -> float:
        noise = self.scenario.noise_std * self._rng.standard_normal()
        return float(self._x[3] + noise)

    def make_step(self, u: float) -> float:
        """Apply power ``u`` (kW) over one step; return the new measurement."""
        k = self.k
        if k >= len(self.index):
            raise DataError(
                f"the plant ran past the end of its weather ({self.index[-1]})"
            )
        p = self.heat_pump.check_power(u)
        x = self._x
        hp = self.heat_pump
        t_supply = x[2] + hp.supply_offset
        cop = float(hp.cop(t_supply, self._src[k]))
        heat = cop * p
        inp = np.array([self._ta[k], self._ghi[k] / 1000.0, heat, self._gains[k]])
        self._rows.append(
            (
                self.index[k],
                *x,
                self.y,
                p,
                heat,
                cop,
                t_supply,
                self._ta[k],
                self._tg[k],
                self._ghi[k],
                self._sp[k],
                self._lo[k],
                self._hi[k],
                self._price[k],
                self._gains[k],
            )
        )
        m = self._model
        self._x = m.ad @ x + m.bd @ inp
        self.k = k + 1
        self.y = self._measure()
        return self.y

    def history(self) -> pd.DataFrame:
        """One row per step taken, indexed by ``time`` (``t_k``).

        Columns: the true states ``t_air, t_envelope, t_emitter, t_sensor`` at
        ``t_k`` (°C), ``measured_temperature`` (``y_k``, °C), ``power`` and
        ``heat`` over the step (kW), ``cop``, ``t_supply`` (°C), the weather
        ``t_ambient, t_ground`` (°C) and ``ghi`` (W/m²), ``setpoint``,
        ``comfort_lower``, ``comfort_upper`` (°C), ``price`` (per kWh),
        ``internal_gains`` (kW) and ``room_temperature`` (= ``t_sensor``).
        """
        df = pd.DataFrame(self._rows, columns=list(_HISTORY))
        df["room_temperature"] = df["t_sensor"]
        return df.set_index("time")


def _initial_state(
    building: RCBuilding, setpoint: float, t_ambient: float, ghi: float, gains: float
) -> np.ndarray:
    # Steady state is affine in the heat: x(Q) = x(0) + Q·dx/dQ; pick Ts = setpoint.
    base = building.steady_state(np.array([t_ambient, ghi / 1000.0, 0.0, gains]))
    unit = building.steady_state(np.array([0.0, 0.0, 1.0, 0.0]))
    heat = max((setpoint - base[3]) / unit[3], 0.0)
    return base + heat * unit


def _check_weather(weather: pd.DataFrame) -> pd.DatetimeIndex:
    if not isinstance(weather, pd.DataFrame) or not isinstance(
        weather.index, pd.DatetimeIndex
    ):
        raise DataError("weather must be a DataFrame with a DatetimeIndex")
    need = list(_WEATHER)
    missing = [c for c in need if c not in weather.columns]
    if missing:
        raise DataError(f"weather lacks column(s) {missing}")
    if len(weather) < 2:
        raise DataError("weather needs at least 2 rows")
    for c in need:
        if not np.all(np.isfinite(weather[c].to_numpy(float))):
            raise DataError(f"weather column {c!r} has NaN or infinite values")
    if np.any(weather["ghi"].to_numpy(float) < 0):
        raise DataError("weather column 'ghi' has negative irradiance")
    steps = np.diff(weather.index.asi8)
    if steps[0] <= 0 or np.any(steps != steps[0]):
        raise DataError("weather index must be regular and increasing")
    return weather.index


def run_closed_loop(plant: Plant, controller: Controller, n_steps: int) -> pd.DataFrame:
    """Run ``n_steps`` of ``u = controller.make_step(y); y = plant.make_step(u)``.

    Returns the plant's :meth:`Plant.history` (all steps the plant has taken,
    so a second call continues the same trajectory).
    """
    if n_steps < 0:
        raise ValueError(f"n_steps must be >= 0, got {n_steps}")
    if n_steps > plant.n_available:
        raise DataError(
            f"n_steps = {n_steps} exceeds the {plant.n_available} steps of weather left"
        )
    y = plant.observe()
    for _ in range(n_steps):
        y = plant.make_step(controller.make_step(y))
    return plant.history()
