"""Heat pumps: ground-source (GSHP) and air-source (ASHP).

The control is the electrical power ``P`` (kW) in ``{0} ∪ [p_min, p_max]``.
Every controller and the data generator map what they would like to apply to
that set with one rule, :func:`admissible_power` (``HeatPump.admissible``):
clip to ``[0, p_max]``, then send a power in ``(0, p_min)`` to the nearer of 0
and ``p_min`` (the middle goes up). The plant itself still refuses anything
else (``check_power``), so a controller that forgot the rule fails loudly.
The heat delivered is ``Q = COP(ΔT)·P``. COP follows the fitted curves of
Staffell et al. (2012, "A review of domestic heat pumps", Energy Environ. Sci.
5:9291), in the supply-minus-source temperature difference ΔT (K)::

    ASHP  COP = 6.81 - 0.121 ΔT + 0.000630 ΔT²
    GSHP  COP = 8.77 - 0.150 ΔT + 0.000734 ΔT²

The source is the ambient air for an ASHP and the ground (``temp_ground`` of
the weather, 2 m deep) for a GSHP. The supply temperature is the emitter state
``Th`` of the building plus ``supply_offset`` (8 K by default: the water in a
floor-heating loop runs above the mean slab temperature), so the COP falls as
the emitter warms. ΔT is clipped to [15, 60] K, about the span of the data the
curves were fitted to, so the quadratics are never extrapolated; the COP is
bounded below by 1 (a heat pump is never worse than a resistive heater).

Default sizes (``HeatPump.gshp()``, ``HeatPump.ashp()``): 1.5 kW and 2.5 kW
electric. The default house loses 0.19 kW/K, so the coldest TMY weeks of
Greensboro and Sand Point (about -6 °C mean) need about 5.1 kW of heat at
21 °C. The GSHP gives 7.4 kW at a 30 K lift (COP 4.9) and 9.1 kW at 20 K; the
ASHP 8.0 kW at -6 °C outdoors (ΔT ≈ 37 K, COP 3.2) and 6.1 kW at -17 °C
(ΔT ≈ 48 K, COP 2.4), the coldest hour of either file. That leaves margin
for the morning recovery from the night setback without oversizing the
units so far that an on/off thermostat overshoots the comfort band (a unit
twice as large swings the room by about twice as much).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

__all__ = ["COP_COEFFICIENTS", "HeatPump", "admissible_power"]

# Staffell et al. (2012): COP = c0 + c1 ΔT + c2 ΔT².
COP_COEFFICIENTS = {
    "ashp": (6.81, -0.121, 0.000630),
    "gshp": (8.77, -0.150, 0.000734),
}


def admissible_power(
    power: float | np.ndarray, p_min: float, p_max: float
) -> float | np.ndarray:
    """The admissible electrical power nearest to a requested one (kW).

    The admissible set is ``{0} ∪ [p_min, p_max]``: the request is clipped to
    ``[0, p_max]``, then a power in ``(0, p_min)`` goes to 0 below
    ``p_min / 2`` and to ``p_min`` from there on (the nearest admissible
    value; the same rule for every controller and the data generator).

    Parameters
    ----------
    power : float or array
        Requested power(s) (kW); must be finite.
    p_min, p_max : float
        Minimum on-power and maximum power, ``0 <= p_min <= p_max``.

    Returns
    -------
    float or array
        Same shape as ``power`` (a float for a scalar).
    """
    if not 0 <= p_min <= p_max:
        raise ValueError(f"need 0 <= p_min <= p_max, got p_min={p_min}, p_max={p_max}")
    u = np.asarray(power, dtype=float)
    if not np.all(np.isfinite(u)):
        raise ValueError(f"power must be finite, got {power!r}")
    u = np.clip(u, 0.0, p_max)
    if p_min > 0:
        low = (u > 0) & (u < p_min)
        u = np.where(low, np.where(u < 0.5 * p_min, 0.0, p_min), u)
    return float(u) if u.ndim == 0 else u


@dataclass(frozen=True)
class HeatPump:
    """A heat pump controlled by its electrical power.

    Parameters
    ----------
    kind : {"gshp", "ashp"}
        Ground- or air-source; picks the COP curve and the source temperature.
    p_max : float
        Maximum electrical power (kW), > 0.
    p_min : float
        Minimum on-power (kW), in [0, p_max]. Powers in (0, p_min) are an error:
        the compressor cannot modulate that low. 0 means no minimum.
    supply_offset : float
        Supply water temperature minus the emitter state ``Th`` (K), >= 0.
    dt_min, dt_max : float
        ΔT range (K) to which the COP curve is clipped.
    cop_min : float
        Lower bound on the COP, >= 1.
    """

    kind: Literal["gshp", "ashp"] = "gshp"
    p_max: float = 1.5
    p_min: float = 0.0
    supply_offset: float = 8.0
    dt_min: float = 15.0
    dt_max: float = 60.0
    cop_min: float = 1.0

    def __post_init__(self) -> None:
        if self.kind not in COP_COEFFICIENTS:
            raise ValueError(f"kind must be 'gshp' or 'ashp', got {self.kind!r}")
        for name in ("p_max", "p_min", "supply_offset", "dt_min", "dt_max", "cop_min"):
            v = getattr(self, name)
            if not isinstance(v, int | float) or not math.isfinite(v):
                raise ValueError(f"{name} must be a finite number, got {v!r}")
        if self.p_max <= 0:
            raise ValueError(f"p_max must be positive (kW), got {self.p_max}")
        if not 0 <= self.p_min <= self.p_max:
            raise ValueError(
                f"p_min must lie in [0, p_max={self.p_max}], got {self.p_min}"
            )
        if self.supply_offset < 0:
            raise ValueError(f"supply_offset must be >= 0 K, got {self.supply_offset}")
        if not 0 <= self.dt_min < self.dt_max:
            raise ValueError(
                f"need 0 <= dt_min < dt_max, got {self.dt_min}, {self.dt_max}"
            )
        if self.cop_min < 1:
            raise ValueError(f"cop_min must be >= 1, got {self.cop_min}")

    @classmethod
    def gshp(cls, **kwargs: float) -> HeatPump:
        """The default ground-source heat pump (1.5 kW electric)."""
        return cls(kind="gshp", **{"p_max": 1.5, **kwargs})

    @classmethod
    def ashp(cls, **kwargs: float) -> HeatPump:
        """The default air-source heat pump (2.5 kW electric)."""
        return cls(kind="ashp", **{"p_max": 2.5, **kwargs})

    @classmethod
    def default(cls, kind: str) -> HeatPump:
        """Default heat pump of ``kind`` ("gshp" or "ashp")."""
        if kind == "gshp":
            return cls.gshp()
        if kind == "ashp":
            return cls.ashp()
        raise ValueError(f"heat pump kind must be 'gshp' or 'ashp', got {kind!r}")

    @property
    def source(self) -> str:
        """Weather column of the source temperature."""
        return "temp_ground" if self.kind == "gshp" else "temp_air"

    def cop(
        self, t_supply: np.ndarray | float, t_source: np.ndarray | float
    ) -> np.ndarray:
        """COP at supply and source temperatures (°C), clipped as documented."""
        c0, c1, c2 = COP_COEFFICIENTS[self.kind]
        dt = np.clip(
            np.asarray(t_supply, float) - np.asarray(t_source, float),
            self.dt_min,
            self.dt_max,
        )
        return np.maximum(c0 + c1 * dt + c2 * dt * dt, self.cop_min)

    def admissible(self, power: float | np.ndarray) -> float | np.ndarray:
        """The admissible power nearest to ``power`` (:func:`admissible_power`)."""
        return admissible_power(power, self.p_min, self.p_max)

    def check_power(self, power: float) -> float:
        """Validate an electrical power (kW) and return it as a float."""
        try:
            p = float(power)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"power must be a number (kW), got {power!r}") from exc
        if not math.isfinite(p):
            raise ValueError(f"power must be finite, got {p}")
        if p < 0:
            raise ValueError(f"power must be >= 0 kW, got {p}")
        if p > self.p_max * (1 + 1e-12):
            raise ValueError(f"power {p} kW exceeds p_max = {self.p_max} kW")
        if 0 < p < self.p_min:
            raise ValueError(
                f"power {p} kW lies in (0, p_min = {self.p_min} kW): the heat pump "
                "is either off (0) or runs at p_min or more"
            )
        return min(p, self.p_max)

    def heat(
        self, power: float, t_emitter: float, t_source: float
    ) -> tuple[float, float]:
        """Heat delivered (kW) and COP for ``power`` (kW) at the given temperatures."""
        p = self.check_power(power)
        c = float(self.cop(t_emitter + self.supply_offset, t_source))
        return c * p, c
