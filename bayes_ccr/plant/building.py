"""Grey-box RC building: the four-state model TiTeThTs of Bacher & Madsen (2011).

Bacher, P. & Madsen, H. (2011), "Identifying suitable models for the heat
dynamics of buildings", Energy and Buildings 43:1511-1522. Their selected
model has four temperatures (°C): indoor air ``Ti``, building envelope /
thermal mass ``Te``, heater (here the floor-heating emitter) ``Th`` and the
sensor ``Ts`` (a small lag between the air and the thermometer). Time is in
hours, capacities in kWh/K, resistances in K/kW, heat flows in kW::

    Cs dTs = (Ti - Ts)/Ris
    Ci dTi = (Ts - Ti)/Ris + (Th - Ti)/Rih + (Te - Ti)/Rie + Aw·G + Φint
    Ch dTh = (Ti - Th)/Rih + Φh
    Ce dTe = (Ti - Te)/Rie + (Ta - Te)/Rea

with ambient temperature ``Ta``, global horizontal irradiance ``G`` (kW/m²)
through the effective window area ``Aw``, internal gains ``Φint`` and the heat
pump's heat ``Φh``. The state vector is ``x = (Ti, Te, Th, Ts)``; the input
vector ``u = (Ta, G, Φh, Φint)``.

Parameter values (Bacher & Madsen's estimates for their test house):
``Ci = 0.0928``, ``Ce = 3.32``, ``Ch = 0.889``, ``Cs = 0.0549`` kWh/K and
``Rie = 0.897``, ``Rea = 4.38``, ``Rih = 0.146``, ``Ris = 1.89`` K/kW. The
overall heat-loss coefficient is ``1/(Rie + Rea) = 0.190 kW/K``, so holding
21 °C at -6 °C (the coldest TMY week of both shipped sites) takes 5.1 kW of
heat. ``Aw = 3 m²`` (the effective, transmittance-weighted window area, e.g.
15 m² of glazing at g = 0.6 and a third of the horizontal irradiance reaching
it; larger values overheat this tight house on sunny spring days) and
the floor area of 120 m² (used for kWh/m² KPIs) are assumptions of this
toolkit, of the size of a single-family house.

Time constants (``-1/λ`` over the eigenvalues ``λ`` of ``A``, hours):
0.0102 (37 s, the air node), 0.105 (6.3 min, the sensor), 0.788 (47 min,
the emitter) and 19.34 (the envelope mode). The envelope's own
``Ce·Rea`` is 14.5 h, the figure Bacher & Madsen quote; the slowest mode is
longer because the envelope also charges through the air node.

Integration is exact for inputs held constant over a step: the matrix
exponential of the augmented generator ``[[A, B, 0], [0, 0, 0], [I, 0, 0]]``
gives ``x(t+h) = Ad x + Bd u`` and, from its last block row, the exact time
integral of the state over the step (used to close energy balances). The
exponential is computed once per (building, step) and cached.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, fields

import numpy as np
import scipy.linalg

__all__ = [
    "INPUTS",
    "STATES",
    "DiscreteModel",
    "RCBuilding",
]

STATES = ("t_air", "t_envelope", "t_emitter", "t_sensor")
INPUTS = ("t_ambient", "solar_ghi_kw_m2", "heat_kw", "internal_gains_kw")


@dataclass(frozen=True)
class DiscreteModel:
    """Exact zero-order-hold discretisation of an :class:`RCBuilding`.

    Attributes
    ----------
    dt_hours : float
        Step length (h).
    ad, bd : ndarray (4, 4)
        ``x[k+1] = ad @ x[k] + bd @ u[k]``.
    int_x, int_u : ndarray (4, 4)
        ``∫ x dt over the step = int_x @ x[k] + int_u @ u[k]`` (K·h).
    """

    dt_hours: float
    ad: np.ndarray
    bd: np.ndarray
    int_x: np.ndarray
    int_u: np.ndarray


@dataclass(frozen=True)
class RCBuilding:
    """Bacher & Madsen (2011) TiTeThTs house; values and units in the module docstring.

    Parameters
    ----------
    ci, ce, ch, cs : float
        Heat capacities of air, envelope, emitter and sensor (kWh/K).
    rie, rea, rih, ris : float
        Resistances air-envelope, envelope-ambient, emitter-air, air-sensor (K/kW).
    window_area : float
        Effective window area for solar gains through GHI (m²), >= 0.
    floor_area : float
        Heated floor area (m²), used for per-area KPIs.
    """

    ci: float = 0.0928
    ce: float = 3.32
    ch: float = 0.889
    cs: float = 0.0549
    rie: float = 0.897
    rea: float = 4.38
    rih: float = 0.146
    ris: float = 1.89
    window_area: float = 3.0
    floor_area: float = 120.0

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not isinstance(v, int | float) or not math.isfinite(v):
                raise ValueError(f"{f.name} must be a finite number, got {v!r}")
            if f.name == "window_area":
                if v < 0:
                    raise ValueError(f"window_area must be >= 0 m², got {v}")
            elif v <= 0:
                raise ValueError(f"{f.name} must be positive, got {v}")

    @property
    def capacities(self) -> np.ndarray:
        """Heat capacities in state order (kWh/K)."""
        return np.array([self.ci, self.ce, self.ch, self.cs])

    @property
    def ua(self) -> float:
        """Overall heat-loss coefficient ``1/(Rie + Rea)`` (kW/K)."""
        return 1.0 / (self.rie + self.rea)

    @property
    def a(self) -> np.ndarray:
        """State matrix A (1/h)."""
        ci, ce, ch, cs = self.ci, self.ce, self.ch, self.cs
        gie, gea, gih, gis = 1 / self.rie, 1 / self.rea, 1 / self.rih, 1 / self.ris
        return np.array(
            [
                [-(gie + gih + gis) / ci, gie / ci, gih / ci, gis / ci],
                [gie / ce, -(gie + gea) / ce, 0.0, 0.0],
                [gih / ch, 0.0, -gih / ch, 0.0],
                [gis / cs, 0.0, 0.0, -gis / cs],
            ]
        )

    @property
    def b(self) -> np.ndarray:
        """Input matrix B for ``u = (Ta, G [kW/m²], Φh [kW], Φint [kW])``."""
        return np.array(
            [
                [0.0, self.window_area / self.ci, 0.0, 1.0 / self.ci],
                [1.0 / (self.rea * self.ce), 0.0, 0.0, 0.0],
                [0.0, 0.0, 1.0 / self.ch, 0.0],
                [0.0, 0.0, 0.0, 0.0],
            ]
        )

    def time_constants(self) -> np.ndarray:
        """Time constants ``-1/λ`` of the eigenvalues of A, ascending (h)."""
        lam = np.linalg.eigvals(self.a)
        return np.sort(-1.0 / lam.real)

    def steady_state(self, u: np.ndarray) -> np.ndarray:
        """Equilibrium state for constant inputs: the solution of ``A x = -B u``."""
        u = _check_input(u)
        return np.linalg.solve(self.a, -self.b @ u)

    def heat_loss(self, x: np.ndarray, t_ambient: float) -> float:
        """Heat lost to ambient ``(Te - Ta)/Rea`` (kW) at state ``x``."""
        return float((x[1] - t_ambient) / self.rea)

    def discretize(self, dt_hours: float) -> DiscreteModel:
        """Exact discretisation for step ``dt_hours`` (cached per building and step)."""
        if not (isinstance(dt_hours, int | float) and math.isfinite(dt_hours)) or (
            dt_hours <= 0
        ):
            raise ValueError(f"dt_hours must be a positive number, got {dt_hours!r}")
        return _discretize(self, float(dt_hours))

    def heating_needed(self, t_air: float, t_ambient: float) -> float:
        """Steady heat (kW) that holds ``t_air`` at ``t_ambient`` without gains."""
        return (t_air - t_ambient) * self.ua


def _check_input(u: np.ndarray) -> np.ndarray:
    u = np.asarray(u, dtype=float)
    if u.shape != (len(INPUTS),) or not np.all(np.isfinite(u)):
        raise ValueError(f"u must be 4 finite inputs {INPUTS}, got {u!r}")
    return u


@functools.lru_cache(maxsize=64)
def _discretize(building: RCBuilding, dt: float) -> DiscreteModel:
    n, m = 4, 4
    gen = np.zeros((2 * n + m, 2 * n + m))
    gen[:n, :n] = building.a
    gen[:n, n : n + m] = building.b
    gen[n + m :, :n] = np.eye(n)  # z' = x: the time integral of the state
    e = scipy.linalg.expm(gen * dt)
    return DiscreteModel(
        dt_hours=dt,
        ad=e[:n, :n].copy(),
        bd=e[:n, n : n + m].copy(),
        int_x=e[n + m :, :n].copy(),
        int_u=e[n + m :, n : n + m].copy(),
    )
