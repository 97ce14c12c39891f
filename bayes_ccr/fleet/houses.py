"""Houses of a fleet, drawn from documented ranges around the default house.

Every house is the Bacher & Madsen (2011) four-state RC house of
:class:`~bayes_ccr.plant.RCBuilding` with a few parameters scaled, and a GSHP
or ASHP sized to its heat loss. The ranges (:data:`HOUSE_RANGES`, independent
uniform draws; no correlation between them is modelled):

``insulation`` 0.7 .. 1.5
    Factor on the envelope resistances ``Rie`` and ``Rea``: the overall heat
    loss ``UA = 1/(Rie + Rea)`` spans 0.27 .. 0.13 kW/K around the default
    house's 0.19 kW/K (a leakier or a better-insulated house of the same size).
``thermal_mass`` 0.6 .. 1.6
    Factor on the envelope capacity ``Ce`` (3.32 kWh/K by default): light
    timber frame to heavy masonry; the envelope time constant ``Ce·Rea``
    spans about 6 .. 35 h around 14.5 h.
``window_area`` 1.5 .. 5.0 m²
    Effective (transmittance-weighted) window area for solar gains; the
    default house has 3 m² (larger values overheat it on sunny days).
``floor_area`` 90 .. 180 m²
    Heated floor area, used by the per-area KPIs (default 120 m²).
``heat_pump_oversize`` 1.0 .. 1.4
    The heat pump's electrical size is its kind's default (GSHP 1.5 kW,
    ASHP 2.5 kW, sized for the default house's 0.19 kW/K) scaled by the
    house's ``UA / 0.19`` and by this factor: every house can hold 21 °C in
    the coldest TMY week, some with more margin than others.

The kind is ASHP with probability :data:`ASHP_SHARE` (0.5), GSHP otherwise.

Seeds: house ``i`` of a fleet drawn with seed ``S`` takes its numbers from
``SeedSequence(S).spawn(n)[i]`` (:func:`house_seeds`), so a house does not
depend on the fleet size: the first 4 houses of an 8-house fleet are the
4-house fleet.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "ASHP_SHARE",
    "HOUSE_RANGES",
    "House",
    "draw_houses",
    "house_seeds",
    "load_houses",
]

#: Parameter -> (low, high) of the uniform draw; meanings in the module docstring.
HOUSE_RANGES: dict[str, tuple[float, float]] = {
    "insulation": (0.7, 1.5),
    "thermal_mass": (0.6, 1.6),
    "window_area": (1.5, 5.0),
    "floor_area": (90.0, 180.0),
    "heat_pump_oversize": (1.0, 1.4),
}

#: Probability that a drawn house has an air-source heat pump.
ASHP_SHARE = 0.5

_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")
_HOUSE_KEYS = ("house_id", "building", "heat_pump", "heat_pump_size", "drawn")


@dataclass(frozen=True)
class House:
    """One house of a fleet: what differs from the default house.

    Parameters
    ----------
    house_id : str
        Letters, digits, ``_ . -`` (it names the house's result folder).
    building : dict of str to float
        :class:`~bayes_ccr.plant.RCBuilding` fields that differ from the
        default house. Values are checked when the house's task runs (a bad
        house is a failed task, reported with its id).
    heat_pump : {"gshp", "ashp"}
    heat_pump_size : float or None
        Electrical ``p_max`` (kW); ``None``: the kind's default size.
    drawn : dict of str to float
        The draws of :data:`HOUSE_RANGES` the house came from (empty for a
        house from a file); kept for the report.
    """

    house_id: str
    building: dict[str, float] = field(default_factory=dict)
    heat_pump: str = "gshp"
    heat_pump_size: float | None = None
    drawn: dict[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not isinstance(self.house_id, str) or not _ID.match(self.house_id):
            raise ValueError(
                "house_id must be 1-64 letters, digits, '_', '.' or '-' "
                f"(not starting with a symbol), got {self.house_id!r}"
            )
        if not isinstance(self.building, dict):
            raise ValueError(
                f"house {self.house_id}: building must be a dict, "
                f"got {type(self.building).__name__}"
            )

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON types (the form :meth:`from_dict` and houses files take)."""
        return {
            "house_id": self.house_id,
            "building": dict(self.building),
            "heat_pump": self.heat_pump,
            "heat_pump_size": self.heat_pump_size,
            "drawn": dict(self.drawn),
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> House:
        """A house from :meth:`to_dict`'s form; unknown keys are an error."""
        if not isinstance(data, dict):
            raise ValueError(f"a house must be a JSON object, got {data!r}")
        unknown = sorted(set(data) - set(_HOUSE_KEYS))
        if unknown:
            raise ValueError(
                f"unknown house key(s) {', '.join(unknown)}; "
                f"a house has {', '.join(_HOUSE_KEYS)}"
            )
        if "house_id" not in data:
            raise ValueError(f"a house needs a house_id: {data!r}")
        return cls(**data)

    @property
    def ua(self) -> float:
        """Overall heat-loss coefficient (kW/K); NaN for invalid resistances."""
        from bayes_ccr.plant import RCBuilding

        d = RCBuilding()
        rie = self.building.get("rie", d.rie)
        rea = self.building.get("rea", d.rea)
        try:
            return 1.0 / (float(rie) + float(rea))
        except (TypeError, ValueError, ZeroDivisionError):
            return math.nan


def house_seeds(seed: int, n: int) -> list[np.random.SeedSequence]:
    """The per-house seed sequences ``SeedSequence(seed).spawn(n)``.

    House ``i``'s sequence has spawn key ``(i,)`` whatever ``n`` is, so the
    numbers of a house depend on its index and the fleet seed only.
    """
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    return list(np.random.SeedSequence(int(seed)).spawn(int(n)))


def draw_houses(n: int, seed: int) -> list[House]:
    """``n`` houses from :data:`HOUSE_RANGES`, ids ``h0000``, ``h0001``, ...

    Parameters
    ----------
    n : int
        Number of houses, >= 1.
    seed : int
        Fleet seed; house ``i`` draws from the first child of
        ``house_seeds(seed, n)[i]`` (its second child seeds its run).

    Returns
    -------
    list of House
    """
    from bayes_ccr.plant import HeatPump, RCBuilding

    if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 1:
        raise ValueError(f"the number of houses must be a positive integer, got {n!r}")
    base = RCBuilding()
    houses = []
    for i, ss in enumerate(house_seeds(seed, n)):
        rng = np.random.default_rng(ss.spawn(2)[0])
        # Fixed draw order, so adding a range later changes no existing number.
        d = {k: float(rng.uniform(lo, hi)) for k, (lo, hi) in HOUSE_RANGES.items()}
        kind = "ashp" if rng.random() < ASHP_SHARE else "gshp"
        ins = d["insulation"]
        building = {
            "rie": base.rie * ins,
            "rea": base.rea * ins,
            "ce": base.ce * d["thermal_mass"],
            "window_area": d["window_area"],
            "floor_area": d["floor_area"],
        }
        ua = 1.0 / (building["rie"] + building["rea"])
        size = HeatPump.default(kind).p_max * ua / base.ua * d["heat_pump_oversize"]
        houses.append(
            House(
                house_id=f"h{i:04d}",
                building=building,
                heat_pump=kind,
                heat_pump_size=size,
                drawn=d,
            )
        )
    return houses


def load_houses(path: str | Path) -> list[House]:
    """Houses from a JSON file: a list of :meth:`House.to_dict` objects.

    ``house_id`` may be left out (then ``h0000``, ``h0001``, ... by position);
    ids must be unique. Building values are checked when each house runs.
    """
    p = Path(path)
    try:
        data = json.loads(p.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"cannot read houses file {p}: {exc}") from exc
    if not isinstance(data, list) or not data:
        raise ValueError(f"{p}: a houses file holds a non-empty JSON list of houses")
    houses = []
    for i, item in enumerate(data):
        if isinstance(item, dict) and "house_id" not in item:
            item = {"house_id": f"h{i:04d}", **item}
        try:
            houses.append(House.from_dict(item))
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{p}: house {i}: {exc}") from exc
    ids = [h.house_id for h in houses]
    dup = sorted({h for h in ids if ids.count(h) > 1})
    if dup:
        raise ValueError(f"{p}: duplicate house_id(s) {', '.join(dup)}")
    return houses
