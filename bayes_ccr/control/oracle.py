"""The oracle MPC: the plant's own equations, its true state and the true weather.

It solves the same control objective as CCR-MPC (tracking, comfort band,
energy cost, smoothness: the terms of :mod:`bayes_ccr.control.objective`,
summed in closed form with their exact gradient) but on the exact
discretised RC model with the heat pump's COP, from the plant's true state, with
perfect weather. No model error: σ_track is ``weights.comfort_std`` alone.
The plant is linear in the heat, and the heat is COP × power with the COP set
by the emitter temperature: the oracle freezes the COP along the planned
trajectory (Ts = free response + G·u, G from the exact discrete impulse
response), solves that problem by L-BFGS-B with its exact gradient, updates the
COP from the exact simulation, and repeats until the plan stops moving (a few
passes). Warm-started from the previous solution shifted by one step.
No controller that sees only measurements and forecasts can beat it by more
than noise on the same scenario, which makes it a check on both.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd
from scipy import optimize

from bayes_ccr.control.objective import (
    ControlWeights,
    band_excess,
    band_slope,
    control_moves,
    energy_weight,
)

__all__ = ["OracleMPC"]


class OracleMPC:
    """Receding-horizon MPC with perfect knowledge.

    Parameters
    ----------
    plant : Plant
        The plant it controls; the oracle reads its true state and schedules.
    weather : DataFrame
        The plant's weather (``temp_air``, ``ghi``), covering the run plus the horizon.
    horizon : int
    blocking : int or None
    weights : ControlWeights
    max_iter : int
        L-BFGS-B iterations per step.
    """

    def __init__(
        self,
        plant: Any,
        weather: pd.DataFrame,
        horizon: int = 96,
        blocking: int | None = None,
        weights: ControlWeights | None = None,
        max_iter: int = 200,
    ) -> None:
        blk = blocking or 1
        if horizon % blk:
            raise ValueError(f"blocking {blk} does not divide the horizon {horizon}")
        self.plant = plant
        self.weather = weather
        self.horizon = horizon
        self.blocking = blk
        self.weights = weights if weights is not None else ControlWeights()
        self.max_iter = max_iter
        self._prev: np.ndarray | None = None
        self._u_last = 0.0
        self.n_evals: list[int] = []

    def _inputs(self, k: int, h: int) -> dict[str, np.ndarray]:
        pl = self.plant
        step = pl.step
        t0 = pl.index[0]
        times = pd.DatetimeIndex(t0 + step * (k + np.arange(h)))
        targets = pd.DatetimeIndex(t0 + step * (k + 1 + np.arange(h)))
        try:
            w = self.weather.loc[times]
        except KeyError as exc:
            raise ValueError(
                f"the weather does not cover {times[0]} .. {times[-1]}"
            ) from exc
        src_col = pl.heat_pump.source
        sc = pl.scenario
        lo, hi = sc.comfort_bounds(targets)
        return {
            "ta": w["temp_air"].to_numpy(float),
            "ghi": w["ghi"].to_numpy(float) / 1000.0,
            "src": w[src_col].to_numpy(float),
            "gains": sc.internal_gains(times),
            "price": sc.price(times),
            "sp": sc.setpoint(targets),
            "lo": lo,
            "hi": hi,
        }

    def _simulate(
        self, inp: dict[str, np.ndarray], x0: np.ndarray, u: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Exact plant response: room temperatures after each step, and the COPs."""
        pl = self.plant
        hp = pl.heat_pump
        m = pl.building.discretize(pl.dt_hours)
        x = np.asarray(x0, dtype=float)
        temps = np.empty(len(u))
        cops = np.empty(len(u))
        for j in range(len(u)):
            cops[j] = float(hp.cop(x[2] + hp.supply_offset, inp["src"][j]))
            drive = np.array(
                [inp["ta"][j], inp["ghi"][j], cops[j] * u[j], inp["gains"][j]]
            )
            x = m.ad @ x + m.bd @ drive
            temps[j] = x[3]
        return temps, cops

    def _response(self, h: int) -> np.ndarray:
        """Ts response to 1 kW of heat held over one step, m steps later (h,)."""
        pl = self.plant
        m = pl.building.discretize(pl.dt_hours)
        b = m.bd[:, 2]
        out = np.empty(h)
        x = b.copy()
        for j in range(h):
            out[j] = x[3]
            x = m.ad @ x
        return out

    def _solve(self, inp: dict[str, np.ndarray], x0: np.ndarray, h: int) -> np.ndarray:
        """Optimal block powers: COP frozen along the trajectory, then updated."""
        pl = self.plant
        w = self.weights
        dt = pl.dt_hours
        blk = self.blocking
        n_blocks = h // blk
        p_max = pl.heat_pump.p_max
        expand = np.kron(np.eye(n_blocks), np.ones((blk, 1)))  # (h, n_blocks)
        resp = self._response(h)
        lag = np.subtract.outer(np.arange(h), np.arange(h))
        impulse = np.where(lag >= 0, resp[np.clip(lag, 0, None)], 0.0)
        theta = (
            np.full(n_blocks, 0.5 * p_max)
            if self._prev is None
            else np.r_[self._prev[1:], self._prev[-1]]
        )
        free, _ = self._simulate(inp, x0, np.zeros(h))
        cost = energy_weight(w, inp["price"], dt)
        sp, lo, hi = inp["sp"], inp["lo"], inp["hi"]
        for _ in range(4):  # fixed point on the COP along the planned trajectory
            _, cops = self._simulate(inp, x0, expand @ theta)
            G = (impulse * cops[None, :]) @ expand  # Ts = free + G θ (frozen COP)

            def f(th: np.ndarray, G: np.ndarray = G) -> tuple[float, np.ndarray]:
                # ½ Σ (residual / noise)² of objective's terms, energy linear.
                T = free + G @ th
                r_track = (T - sp) / w.comfort_std
                r_band = band_excess(T, lo, hi)
                J = 0.5 * r_track @ r_track
                J += 0.5 * ((r_band**2).sum()) / w.band_std**2
                u = expand @ th
                J += cost @ u
                dT = r_track / w.comfort_std
                dT = dT + r_band * band_slope(T, lo, hi) / w.band_std**2
                grad = G.T @ dT + expand.T @ cost
                if w.smoothness > 0:
                    moves = control_moves(th[None, :, None], self._u_last).ravel()
                    J += 0.5 * w.smoothness * moves @ moves
                    g = w.smoothness * moves
                    grad = grad + g - np.r_[g[1:], 0.0]
                return float(J), grad

            res = optimize.minimize(
                f,
                theta,
                jac=True,
                method="L-BFGS-B",
                bounds=[(0.0, p_max)] * n_blocks,
                options={"maxiter": self.max_iter},
            )
            self.n_evals.append(int(res.nfev))
            if np.max(np.abs(res.x - theta)) < 1e-4:
                theta = res.x
                break
            theta = res.x
        return theta

    def make_step(self, y: float) -> float:
        """Plan from the plant's true state; return the first power (kW)."""
        pl = self.plant
        k = pl.k
        h = self.horizon
        inp = self._inputs(k, h)
        theta = self._solve(inp, pl.state, h)
        self._prev = theta
        # The heat pump's one rule: clip, then (0, p_min) to the nearer end.
        u = float(pl.heat_pump.admissible(theta[0]))
        self._u_last = u
        return u
