"""ARX-style features: the building's thermal inertia carried by lagged values.

The paper maps weather and controls at time t straight to the room temperature
at t (a static map). A room at 15-minute resolution mostly remembers where it
was, so the dynamic forward model adds lags: with delay d = ``control_delay``
the feature row for step t is

    [ exogenous_t (E) | controls_{t-d} (C) | controls_{t-d-1..t-d-u_lags} (C·u_lags)
      | y_{t-1..t-y_lags} ]

and the target is y_t. ``y_lags=0, u_lags=0, control_delay=0`` is the paper's
static map (daily data, where a day's energy and its mean temperature coincide).

The delay matters. In the plant's 15-minute data, row k holds the measurement
taken at t_k and the power applied *after* it, over [t_k, t_k + step): that
power cannot have caused y_k, but a thermostat chose it *because of* y_k, so a
model given u_k for y_k learns that heating goes with cold rooms and a planner
would believe it. ``control_delay=1`` (the default) feeds only powers that
acted before the measurement.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

__all__ = ["LagSpec", "make_lagged"]


@dataclass(frozen=True)
class LagSpec:
    """Which columns feed the dynamic forward model, and how many lags.

    Parameters
    ----------
    exogenous : tuple of str
        Uncontrolled inputs used at time t (weather: forecast during planning).
    controls : tuple of str
        Manipulated inputs (heat-pump electrical power), used at t and lags.
    target : str
        The room temperature column.
    y_lags, u_lags : int
        Number of lagged targets, and of control lags beyond the first (>= 0).
    control_delay : int
        Steps between a control and the first target it can affect (0 or more).
    """

    exogenous: tuple[str, ...]
    controls: tuple[str, ...]
    target: str
    y_lags: int = 2
    u_lags: int = 1
    control_delay: int = 1

    def __post_init__(self) -> None:
        object.__setattr__(self, "exogenous", tuple(self.exogenous))
        object.__setattr__(self, "controls", tuple(self.controls))
        if not self.controls and (self.u_lags or self.control_delay):
            raise ValueError(
                "a LagSpec without controls must have u_lags=0 and control_delay=0"
            )
        for name in ("y_lags", "u_lags", "control_delay"):
            v = getattr(self, name)
            if int(v) != v or v < 0:
                raise ValueError(f"{name} must be a non-negative integer, got {v}")
        cols = [*self.exogenous, *self.controls, self.target]
        if len(set(cols)) != len(cols):
            raise ValueError(f"a column appears twice in the LagSpec: {cols}")

    @property
    def n_exogenous(self) -> int:
        """E, the number of exogenous columns."""
        return len(self.exogenous)

    @property
    def n_controls(self) -> int:
        """C, the number of control columns."""
        return len(self.controls)

    @property
    def max_lag(self) -> int:
        """Rows of history needed before the first predicted step."""
        return max(self.y_lags, self.control_delay + self.u_lags)

    @property
    def n_features(self) -> int:
        """Width of a feature row."""
        return self.n_exogenous + self.n_controls * (1 + self.u_lags) + self.y_lags

    def feature_names(self) -> list[str]:
        """Names of the feature columns, in row order."""
        d = self.control_delay
        names = list(self.exogenous)
        names += [
            c if k == 0 else f"{c} (t-{k})"
            for k in range(d, d + self.u_lags + 1)
            for c in self.controls
        ]
        names += [f"{self.target} (t-{k})" for k in range(1, self.y_lags + 1)]
        return names

    def to_dict(self) -> dict[str, object]:
        """Plain data, for saving beside a model."""
        return {
            "exogenous": list(self.exogenous),
            "controls": list(self.controls),
            "target": self.target,
            "y_lags": self.y_lags,
            "u_lags": self.u_lags,
            "control_delay": self.control_delay,
        }

    @classmethod
    def from_dict(cls, data: dict[str, object]) -> LagSpec:
        """Inverse of :meth:`to_dict`."""
        try:
            return cls(
                exogenous=tuple(data["exogenous"]),  # type: ignore[arg-type]
                controls=tuple(data["controls"]),  # type: ignore[arg-type]
                target=str(data["target"]),
                y_lags=int(data["y_lags"]),  # type: ignore[call-overload]
                u_lags=int(data["u_lags"]),  # type: ignore[call-overload]
                control_delay=int(data["control_delay"]),  # type: ignore[call-overload]
            )
        except (KeyError, TypeError) as exc:
            raise ValueError(f"invalid LagSpec data: {exc}") from exc


def make_lagged(
    frame: pd.DataFrame, spec: LagSpec
) -> tuple[np.ndarray, np.ndarray, pd.Index]:
    """Feature rows and targets for fitting the dynamic model.

    Parameters
    ----------
    frame : DataFrame
        Consecutive rows in time containing every column of ``spec``.
    spec : LagSpec

    Returns
    -------
    X : ndarray (n_rows - max_lag, n_features)
    y : ndarray (n_rows - max_lag,)
    index : the time index of the returned rows
    """
    missing = [
        c for c in (*spec.exogenous, *spec.controls, spec.target) if c not in frame
    ]
    if missing:
        raise ValueError(
            f"columns {missing} of the LagSpec are not in the data; "
            f"it has {list(frame)}"
        )
    k = spec.max_lag
    n = len(frame)
    if n <= k:
        raise ValueError(f"{n} rows cannot make lagged features with max lag {k}")
    E = frame[list(spec.exogenous)].to_numpy(dtype=float)
    U = frame[list(spec.controls)].to_numpy(dtype=float)
    Y = frame[spec.target].to_numpy(dtype=float)
    rows = np.arange(k, n)
    d = spec.control_delay
    parts: list[np.ndarray] = [E[rows]]
    parts += [U[rows - d - j] for j in range(spec.u_lags + 1)]
    parts += [Y[rows - j, None] for j in range(1, spec.y_lags + 1)]
    return np.hstack(parts), Y[rows], frame.index[rows]
