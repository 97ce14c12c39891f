"""Training data in the schema of the paper's experiment 2, from the plant.

Columns (:data:`EXPERIMENT2_COLUMNS`, ``name [unit]`` so a loader can split
the unit off at the bracket):

====================================== ==========================================
column                                 meaning
====================================== ==========================================
``time``                               ISO time stamp, local standard time
``ambient_temperature [C]``            dry-bulb air temperature
``ground_temperature [C]``             ground temperature at 2 m (Kusuda)
``global_irradiance [W/m2]``           global horizontal irradiance (GHI)
``direct_irradiance [W/m2]``           direct normal irradiance (DNI)
``diffuse_irradiance [W/m2]``          diffuse horizontal irradiance (DHI)
``heat_supply [kW]``                   heat delivered by the heat pump
``electrical_load [kW]``               electrical power of the heat pump
``setpoint [C]``                       setpoint of the scenario
``internal_temperature [C]``           measured room temperature (with noise)
====================================== ==========================================

The target comes last, as in the paper's files, so a loader that takes the
last column as the target finds it.

Row ``k`` holds the weather at ``t_k``, the measurement taken at ``t_k``, and
the heat and electrical power held over ``[t_k, t_k + step)``; the effect of
row ``k``'s power shows from row ``k + 1`` on.

Exciting inputs: the run alternates between segments of a pseudo-random
multilevel power sequence (levels 0, ¼, ½, ¾, 1 of ``p_max``, each held for a
random 15 min to 2 h; segments of 6 to 24 h) and hysteresis-thermostat
segments (12 to 48 h), starting with a thermostat segment. During the random
segments a guard keeps the data plausible: full power when the measured room
is more than 2 K below the lower comfort bound, off above the upper bound
(with the default scenario: below 18 °C by day / 14.5 °C at night, above
23 °C). Heating cannot cool: on warm sunny days the room floats above 23 °C
(the house has no shading or cooling), more so in spring than in winter.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from bayes_ccr.data.errors import DataError
from bayes_ccr.data.weather import TMY_YEAR
from bayes_ccr.plant.building import RCBuilding
from bayes_ccr.plant.controllers import Thermostat
from bayes_ccr.plant.heat_pump import HeatPump
from bayes_ccr.plant.plant import Plant
from bayes_ccr.plant.scenario import Scenario
from bayes_ccr.weather_columns import HISTORY_TO_DATASET

__all__ = [
    "EXPERIMENT2_COLUMNS",
    "ExcitationController",
    "generate_dataset",
    "write_dataset",
]

#: Plant history column -> dataset column (the weather's from
#: :mod:`bayes_ccr.weather_columns`), in the dataset's order.
EXPERIMENT2_COLUMNS = {
    "time": "time",
    **HISTORY_TO_DATASET,
    "heat": "heat_supply [kW]",
    "power": "electrical_load [kW]",
    "setpoint": "setpoint [C]",
    "measured_temperature": "internal_temperature [C]",
}

_LEVELS = (0.0, 0.25, 0.5, 0.75, 1.0)


class ExcitationController:
    """Alternating random multilevel and thermostat segments (module docstring).

    Parameters
    ----------
    setpoint, lower, upper : array
        Setpoint and comfort bounds per step (°C).
    heat_pump : HeatPump
        Gives ``p_max`` and the rule for levels below ``p_min``
        (``HeatPump.admissible``: the nearer of 0 and ``p_min``).
    dt_hours : float
        Control step (h).
    seed : int, Generator or None
    """

    def __init__(
        self,
        setpoint: np.ndarray,
        lower: np.ndarray,
        upper: np.ndarray,
        heat_pump: HeatPump,
        dt_hours: float,
        seed: int | np.random.Generator | None = None,
    ) -> None:
        self._rng = np.random.default_rng(seed)
        self._sp = np.asarray(setpoint, dtype=float)
        self._lo = np.asarray(lower, dtype=float)
        self._hi = np.asarray(upper, dtype=float)
        if not (self._sp.shape == self._lo.shape == self._hi.shape):
            raise ValueError("setpoint, lower and upper must have one shape")
        self._thermostat = Thermostat(self._sp, p_on=heat_pump.p_max)
        self._levels = np.asarray(
            heat_pump.admissible(np.array(_LEVELS) * heat_pump.p_max), dtype=float
        )
        self._per_hour = 1.0 / dt_hours
        self.k = 0
        self.mode = "thermostat"
        self._left = self._draw_segment("thermostat")
        self._hold_left = 0
        self._level = 0.0

    def _steps(self, lo_h: float, hi_h: float) -> int:
        lo = max(1, round(lo_h * self._per_hour))
        hi = max(lo, round(hi_h * self._per_hour))
        return int(self._rng.integers(lo, hi + 1))

    def _draw_segment(self, mode: str) -> int:
        return self._steps(12, 48) if mode == "thermostat" else self._steps(6, 24)

    def make_step(self, y: float) -> float:
        """Electrical power (kW) for the next step given measurement ``y`` (°C)."""
        if self._left == 0:
            self.mode = "random" if self.mode == "thermostat" else "thermostat"
            self._left = self._draw_segment(self.mode)
            self._hold_left = 0
        self._left -= 1
        # The thermostat tracks every step so its clock stays aligned.
        u_thermo = self._thermostat.make_step(y)
        k = min(self.k, self._sp.size - 1)
        self.k += 1
        if self.mode == "thermostat":
            return u_thermo
        if self._hold_left == 0:
            self._level = float(self._rng.choice(self._levels))
            self._hold_left = self._steps(0.25, 2.0)
        self._hold_left -= 1
        if y < self._lo[k] - 2.0:
            return float(self._levels[-1])
        if y > self._hi[k]:
            return 0.0
        return self._level


def _extend_year(weather: pd.DataFrame, end: pd.Timestamp) -> pd.DataFrame:
    """Repeat a one-year TMY frame into the next year when a run crosses New Year."""
    if weather.index[-1] >= end:
        return weather
    first = weather.index[0]
    one_year = weather.index[-1] - first + (weather.index[1] - first)
    if first != pd.Timestamp(f"{TMY_YEAR}-01-01") or one_year != pd.Timedelta(days=365):
        raise DataError(
            f"the run ends at {end}, after the weather's last row {weather.index[-1]}"
        )
    nxt = weather.copy()
    nxt.index = nxt.index + pd.Timedelta(days=365)
    return pd.concat([weather, nxt])


def generate_dataset(
    weather: pd.DataFrame,
    *,
    days: float = 60,
    start: str | pd.Timestamp | None = None,
    building: RCBuilding | None = None,
    heat_pump: HeatPump | None = None,
    scenario: Scenario | None = None,
    seed: int | np.random.Generator | None = None,
) -> pd.DataFrame:
    """Simulate the plant under exciting inputs; return the experiment-2 table.

    Parameters
    ----------
    weather : DataFrame
        From :func:`bayes_ccr.data.weather.load_weather` (its step is the
        data step). A TMY year wraps into the next year if the run crosses it.
    days : float
        Length of the run (days), > 0.
    start : timestamp or "MM-DD", optional
        First row (default: the weather's first row). ``"MM-DD"`` means
        midnight of that day in the weather's first year.
    building, heat_pump, scenario : optional
        Defaults: :class:`RCBuilding` (), :meth:`HeatPump.gshp`, :class:`Scenario` ().
    seed : int, Generator or None
        One seed for the excitation and the sensor noise (separate streams).

    Returns
    -------
    DataFrame with the columns of :data:`EXPERIMENT2_COLUMNS`, in that order.
    """
    if not days > 0:
        raise ValueError(f"days must be positive, got {days}")
    building = building if building is not None else RCBuilding()
    heat_pump = heat_pump if heat_pump is not None else HeatPump.gshp()
    scenario = scenario if scenario is not None else Scenario()
    t0 = _parse_start(start, weather)
    step = weather.index[1] - weather.index[0]
    n_steps = round(pd.Timedelta(days=days) / step)
    if n_steps < 1:
        raise ValueError(f"days = {days} is shorter than one step ({step})")
    weather = _extend_year(weather, t0 + (n_steps - 1) * step)
    rng_noise, rng_exc = np.random.default_rng(seed).spawn(2)
    plant = Plant(building, heat_pump, weather, scenario, start=t0, seed=rng_noise)
    if n_steps > plant.n_available:
        raise DataError(
            f"{days} days from {t0} run past the weather's last row {weather.index[-1]}"
        )
    lower, upper = scenario.comfort_bounds(plant.index[:n_steps])
    ctrl = ExcitationController(
        plant.setpoint_schedule(n_steps),
        lower,
        upper,
        heat_pump,
        plant.dt_hours,
        seed=rng_exc,
    )
    y = plant.observe()
    for _ in range(n_steps):
        y = plant.make_step(ctrl.make_step(y))
    hist = plant.history()
    extra = (
        weather.loc[hist.index, ["dni", "dhi"]]
        if {"dni", "dhi"} <= set(weather.columns)
        else pd.DataFrame(np.nan, index=hist.index, columns=["dni", "dhi"])
    )
    hist = hist.join(extra)
    out = hist.reset_index()[list(EXPERIMENT2_COLUMNS)]
    return out.rename(columns=EXPERIMENT2_COLUMNS)


def _parse_start(
    start: str | pd.Timestamp | None, weather: pd.DataFrame
) -> pd.Timestamp:
    if start is None:
        return weather.index[0]
    text: str | pd.Timestamp = start
    if isinstance(start, str) and len(start) == 5 and start[2] == "-":
        text = f"{weather.index[0].year}-{start}"
    try:
        ts = pd.Timestamp(text)
    except (ValueError, TypeError) as exc:
        raise ValueError(f"start {start!r} is not a date such as '01-15'") from exc
    if ts < weather.index[0] or ts > weather.index[-1]:
        raise DataError(
            f"start {ts} lies outside the weather ({weather.index[0]} "
            f"to {weather.index[-1]})"
        )
    return ts


def write_dataset(data: pd.DataFrame, path: str | Path) -> Path:
    """Write ``data`` as CSV or Parquet, chosen by the suffix of ``path``."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".csv":
        data.to_csv(
            path, index=False, date_format="%Y-%m-%dT%H:%M:%S", float_format="%.6g"
        )
    elif suffix in (".parquet", ".pq"):
        data.to_parquet(path, index=False)
    else:
        raise ValueError(f"out must end in .csv or .parquet, got {path.name!r}")
    return path
