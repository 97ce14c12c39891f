"""Baseline controllers on the measured room temperature: ``make_step(y) -> u``.

Both know the setpoint schedule in advance (an array, one value per step, or
one number) and count their own steps, as do-mpc's controllers keep their own
clock. ``for_plant`` builds one aligned with a :class:`~bayes_ccr.plant.plant.Plant`.

Thermostat
    On at ``p_on`` when ``y < setpoint - hysteresis``, off when
    ``y > setpoint + hysteresis``, unchanged in between (0.25 K by default, the
    project's baseline rule). Starts off. With the default house it holds a
    [setpoint - 1, setpoint + 2] K band through the coldest Greensboro week at
    5-minute steps; at 15-minute steps it reacts too late for the fast air
    mode and dips up to about 0.3 K below the band.

PI controller
    ``u = clip(Kp·e + Kp/Ti·∫e dt, 0, p_max)`` with ``e = setpoint - y``, in
    kW electric per K. Anti-windup by conditional integration: the integral is
    frozen while the output is saturated and the error would push it further.
    Outputs go through the heat pump's rule for powers below ``p_min``
    (:func:`~bayes_ccr.plant.heat_pump.admissible_power`).

    Tuning (``for_plant``): SIMC rules (Skogestad 2003) on a first-order-plus-
    delay model of the fast response of the room to heat. Heat entering the air
    settles against the envelope with gain ``K = COP·Rie`` (K per kW electric)
    and the emitter time constant ``τ = Rih·Ch`` (0.13 h) plus the 47-min emitter
    mode of A, so ``τ ≈ 0.79 h``; the delay ``θ`` is the sensor mode (0.105 h)
    plus half a control step. With ``τc = θ``: ``Kp = τ/(K(τc + θ))`` and
    ``Ti = min(τ, 4(τc + θ))``. The slow envelope drift is left to the integral.
    The COP is taken at the design point (emitter 25 °C, source at the weather's
    mean source temperature). On the default GSHP house at 15-min steps this
    gives about Kp = 0.4 kW/K and Ti = 0.79 h; the tests check that it holds
    the setpoint through a cold week.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from bayes_ccr.plant.heat_pump import admissible_power

if TYPE_CHECKING:
    from bayes_ccr.plant.plant import Plant

__all__ = ["PIController", "Thermostat"]


class _Schedule:
    def __init__(self, setpoint: float | np.ndarray) -> None:
        sp = np.atleast_1d(np.asarray(setpoint, dtype=float))
        if sp.ndim != 1 or sp.size == 0 or not np.all(np.isfinite(sp)):
            raise ValueError("setpoint must be a finite number or 1-D array")
        self._sp = sp
        self.k = 0

    def next(self) -> float:
        sp = self._sp
        if sp.size == 1:
            value = float(sp[0])
        elif self.k < sp.size:
            value = float(sp[self.k])
        else:
            raise ValueError(f"setpoint schedule has only {sp.size} steps")
        self.k += 1
        return value


def _check_y(y: float) -> float:
    y = float(y)
    if not math.isfinite(y):
        raise ValueError(f"measurement y must be finite, got {y}")
    return y


class Thermostat:
    """Hysteresis on/off controller (see module docstring).

    Parameters
    ----------
    setpoint : float or array
        Setpoint (°C), constant or one value per step.
    p_on : float
        Electrical power when on (kW), > 0.
    hysteresis : float
        Half-width of the dead band (K), >= 0.
    """

    def __init__(
        self, setpoint: float | np.ndarray, p_on: float, hysteresis: float = 0.25
    ) -> None:
        if not p_on > 0:
            raise ValueError(f"p_on must be positive (kW), got {p_on}")
        if not hysteresis >= 0:
            raise ValueError(f"hysteresis must be >= 0 K, got {hysteresis}")
        self.p_on = float(p_on)
        self.hysteresis = float(hysteresis)
        self._schedule = _Schedule(setpoint)
        self.on = False

    @classmethod
    def for_plant(
        cls, plant: Plant, n_steps: int | None = None, **kwargs: float
    ) -> Thermostat:
        """A thermostat at ``plant``'s setpoints with ``p_on = p_max``.

        A given ``p_on`` is mapped to an admissible power of the heat pump.
        """
        hp = plant.heat_pump
        kwargs["p_on"] = float(hp.admissible(kwargs.get("p_on", hp.p_max)))
        return cls(plant.setpoint_schedule(n_steps), **kwargs)

    def make_step(self, y: float) -> float:
        """Electrical power (kW) for the next step given measurement ``y`` (°C)."""
        y = _check_y(y)
        sp = self._schedule.next()
        if y < sp - self.hysteresis:
            self.on = True
        elif y > sp + self.hysteresis:
            self.on = False
        return self.p_on if self.on else 0.0


class PIController:
    """PI controller on room temperature with anti-windup (see module docstring).

    Parameters
    ----------
    setpoint : float or array
        Setpoint (°C), constant or one value per step.
    p_max : float
        Upper output limit (kW electric).
    kp : float
        Proportional gain (kW/K), > 0.
    ti_hours : float
        Integral time (h), > 0.
    dt_hours : float
        Control step (h), > 0.
    p_min : float
        Minimum on-power; outputs in (0, p_min) go to the nearer of 0 and
        p_min (:func:`~bayes_ccr.plant.heat_pump.admissible_power`).
    """

    def __init__(
        self,
        setpoint: float | np.ndarray,
        p_max: float,
        kp: float,
        ti_hours: float,
        dt_hours: float,
        p_min: float = 0.0,
    ) -> None:
        for name, v in (
            ("p_max", p_max),
            ("kp", kp),
            ("ti_hours", ti_hours),
            ("dt_hours", dt_hours),
        ):
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be positive, got {v}")
        if not 0 <= p_min <= p_max:
            raise ValueError(f"p_min must lie in [0, p_max], got {p_min}")
        self.p_max, self.kp, self.ti_hours = float(p_max), float(kp), float(ti_hours)
        self.dt_hours, self.p_min = float(dt_hours), float(p_min)
        self._schedule = _Schedule(setpoint)
        self.integral = 0.0  # ∫e dt in K·h

    @staticmethod
    def simc_gains(plant: Plant) -> tuple[float, float]:
        """SIMC gains ``(kp [kW/K], ti [h])`` for ``plant`` (module docstring)."""
        b, hp = plant.building, plant.heat_pump
        tc = np.sort(b.time_constants())
        src = float(np.mean(plant.source_temperature))
        cop = float(hp.cop(25.0 + hp.supply_offset, src))
        gain = cop * b.rie
        tau = float(tc[-2])  # the emitter mode
        theta = float(tc[-3]) + plant.dt_hours / 2
        kp = tau / (gain * 2 * theta)
        ti = min(tau, 4 * 2 * theta)
        return kp, ti

    @classmethod
    def for_plant(cls, plant: Plant, n_steps: int | None = None) -> PIController:
        """A PI controller at ``plant``'s setpoints with SIMC gains."""
        kp, ti = cls.simc_gains(plant)
        return cls(
            plant.setpoint_schedule(n_steps),
            p_max=plant.heat_pump.p_max,
            kp=kp,
            ti_hours=ti,
            dt_hours=plant.dt_hours,
            p_min=plant.heat_pump.p_min,
        )

    def make_step(self, y: float) -> float:
        """Electrical power (kW) for the next step given measurement ``y`` (°C)."""
        y = _check_y(y)
        e = self._schedule.next() - y
        trial = self.integral + e * self.dt_hours
        u_trial = self.kp * (e + trial / self.ti_hours)
        # Conditional integration: keep the new integral unless it deepens saturation.
        if not ((u_trial > self.p_max and e > 0) or (u_trial < 0 and e < 0)):
            self.integral = trial
        u = self.kp * (e + self.integral / self.ti_hours)
        return float(admissible_power(u, self.p_min, self.p_max))
