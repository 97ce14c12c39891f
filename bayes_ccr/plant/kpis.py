"""KPIs of a closed-loop run, from :meth:`Plant.history`, in BOPTEST's units.

The comfort KPIs use the true room temperature (the noise-free sensor state),
not the measurement the controller saw: a controller is judged by what the
room did.
"""

from __future__ import annotations

import pandas as pd

__all__ = ["closed_loop_kpis"]


def closed_loop_kpis(
    history: pd.DataFrame,
    floor_area: float,
    *,
    start: str | pd.Timestamp | None = None,
) -> dict[str, float]:
    """BOPTEST-style KPIs of a run, optionally scored from ``start`` on.

    Parameters
    ----------
    history : DataFrame
        :meth:`bayes_ccr.plant.plant.Plant.history` (regular time index).
    floor_area : float
        Floor area (m²) for the per-area KPIs.
    start : timestamp, optional
        First scored time (e.g. the end of a warm-up).

    Returns
    -------
    dict
        ``tdis_tot`` (K·h), ``ener_tot`` (kWh/m²), ``cost_tot`` (currency/m²),
        ``pele_tot`` (peak 15-min electrical power, kW/m²), ``peak_power_kw``,
        ``energy_kwh``, ``discomfort`` (Eqn 49, K²), ``n_switches``.
    """
    # Imported on use: bayes_ccr.metrics loads scipy.stats (about 1 s), which
    # `bayes-ccr simulate` would otherwise pay through bayes_ccr.plant.
    from bayes_ccr.metrics import (
        cost_tot,
        discomfort,
        ener_tot,
        n_switches,
        peak_power,
        tdis_tot,
    )

    h = history if start is None else history.loc[history.index >= pd.Timestamp(start)]
    if len(h) < 2:
        raise ValueError("need at least 2 scored steps for KPIs")
    dt = (h.index[1] - h.index[0]) / pd.Timedelta("1h")
    room = h["room_temperature"].to_numpy()
    power = h["power"].to_numpy()
    window = max(0.25, dt)
    return {
        "tdis_tot": tdis_tot(room, h["comfort_lower"], h["comfort_upper"], dt),
        "ener_tot": ener_tot(power, dt, floor_area),
        "cost_tot": cost_tot(power, h["price"], dt, floor_area),
        "pele_tot": peak_power(power, dt, window_hours=window, floor_area=floor_area),
        "peak_power_kw": peak_power(power, dt, window_hours=window),
        "energy_kwh": ener_tot(power, dt, 1.0),
        "discomfort": discomfort(room, h["setpoint"]),
        "n_switches": float(n_switches(power)),
    }
