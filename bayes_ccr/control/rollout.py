"""Multi-step rollout of a one-step forward model over the planning horizon.

The dynamic model predicts y_t from features that include y_{t-1..t-k}; over a
horizon it is fed its own outputs. Two ways, both batched over ensemble members
(one model call per step for all members, never a loop over members):

- :func:`rollout` with ``sample=True`` propagates uncertainty by sampling: at
  each step every member draws a mixture component and Gaussian noise from the
  predictive p(y_t | x_t), and the drawn value becomes the next lag. Weather
  may be a set of forecast sample paths, one per member. The spread of these
  trajectories grows with lead time, as it should.
- ``sample=False`` (and :func:`rollout_torch`) propagate the mean: the predictive
  mean is fed back, and the per-step predictive variance is reported beside it
  (a first-order approximation that ignores how earlier errors compound; the
  sampled rollout is the reference for intervals). The torch version is
  differentiable in the controls, so L-BFGS and NUTS get gradients through the
  whole horizon.

Both use the model's lean predictive form when it has one (``model.lean()``:
a :class:`~bayes_ccr.control.model.DynamicModel` of a ``BayesianCCR``, see
:mod:`bayes_ccr.ccr.lean`): the same mixture over plain arrays, without the
estimator's per-call validation and expert objects. The numbers are today's
to rounding (about 1e-13), and a sampled rollout draws the same random
numbers in the same order (component by inverse CDF, then the Gaussian), so a
seed gives the same trajectories. The lean form is the calibrated mixture
(gate temperature and variance factors included), so a calibrated model
samples through it too. ``lean=False`` keeps the object path; other models
(baselines) always take it.

A member whose fed-back temperature leaves a wide plausible range (the
training range of the lagged target widened by twice its span on each side)
has diverged: the model is extrapolating without bound. Its trajectory is NaN
from that step on, and the inverse methods reject it; the other members go on.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
import numpy.typing as npt

from bayes_ccr.control.lags import LagSpec

if TYPE_CHECKING:
    import torch

__all__ = ["History", "RolloutResult", "rollout", "rollout_torch"]


class ForwardModel(Protocol):
    """What a rollout needs of a fitted model (BayesianCCR satisfies it)."""

    n_features_in_: int

    def predict_dist(self, X: npt.ArrayLike) -> Any: ...


@dataclass(frozen=True)
class History:
    """The recent past a rollout starts from.

    Attributes
    ----------
    y : ndarray (y_lags,)
        Last measured targets, oldest first (``y[-1]`` is the newest).
    u : ndarray (u_lags, n_controls)
        The ``u_lags`` controls before the first planned one, oldest first.
    """

    y: np.ndarray
    u: np.ndarray

    @classmethod
    def from_frame(cls, frame: Any, spec: LagSpec) -> History:
        """The last ``max_lag`` rows of a DataFrame holding the spec's columns."""
        y = frame[spec.target].to_numpy(dtype=float)
        u = frame[list(spec.controls)].to_numpy(dtype=float)
        if len(y) < spec.max_lag:
            raise ValueError(
                f"history has {len(y)} rows; the model's lags need {spec.max_lag}"
            )
        return cls(
            y=y[len(y) - spec.y_lags :],
            u=u[len(u) - spec.u_lags :].reshape(-1, u.shape[1]),
        )

    def check(self, spec: LagSpec) -> None:
        """Raise a ValueError unless the shapes fit ``spec``."""
        if np.shape(self.y) != (spec.y_lags,):
            raise ValueError(
                f"history.y must have shape ({spec.y_lags},), got {np.shape(self.y)}"
            )
        if np.shape(self.u) != (spec.u_lags, spec.n_controls):
            raise ValueError(
                f"history.u must have shape ({spec.u_lags}, {spec.n_controls}), "
                f"got {np.shape(self.u)}"
            )
        if not (np.all(np.isfinite(self.y)) and np.all(np.isfinite(self.u))):
            raise ValueError("history contains NaN or inf")


@dataclass(frozen=True)
class RolloutResult:
    """Trajectories over the horizon.

    Attributes
    ----------
    y : ndarray (n_members, horizon)
        Sampled trajectories (``sample=True``) or propagated means.
    var : ndarray (n_members, horizon) or None
        Per-step predictive variance along the mean path (mean propagation only).
    features : ndarray (n_members, horizon, n_features)
        The model inputs used at each step (for the extrapolation guard).
    """

    y: np.ndarray
    var: np.ndarray | None
    features: np.ndarray


def _check_inputs(
    spec: LagSpec, history: History, exog: npt.ArrayLike, U: npt.ArrayLike
) -> tuple[np.ndarray, np.ndarray]:
    history.check(spec)
    u = np.asarray(U, dtype=float)
    if u.ndim == 2 and spec.n_controls == 1:
        u = u[:, :, None]
    if u.ndim != 3 or u.shape[2] != spec.n_controls:
        raise ValueError(
            f"U must be (n_members, horizon, {spec.n_controls}), "
            f"got shape {np.shape(U)}"
        )
    n, h, _ = u.shape
    e = np.asarray(exog, dtype=float)
    if e.ndim == 2:
        e = np.broadcast_to(e[None], (n, *e.shape))
    if e.ndim != 3 or e.shape[0] != n or e.shape[2] != spec.n_exogenous:
        raise ValueError(
            f"exogenous inputs must be (horizon, {spec.n_exogenous}) or "
            f"(n_members, horizon, {spec.n_exogenous}); got shape {np.shape(exog)}"
        )
    if e.shape[1] < h:
        raise ValueError(f"the forecast covers {e.shape[1]} steps, the horizon is {h}")
    return e[:, :h], u


def rollout(
    model: ForwardModel,
    spec: LagSpec,
    history: History,
    exog: npt.ArrayLike,
    U: npt.ArrayLike,
    *,
    sample: bool = True,
    seed: int | np.random.Generator | None = None,
    with_var: bool = True,
    lean: bool = True,
    innovations: npt.ArrayLike | None = None,
) -> RolloutResult:
    """Roll the one-step model over the horizon for every member at once.

    Parameters
    ----------
    model : fitted model with ``predict_dist`` (mixture or Gaussian predictive)
    spec : LagSpec used to fit the model
    history : History at the origin
    exog : array (horizon, E) or (n_members, horizon, E)
        Exogenous inputs (forecast mean, or one forecast sample path per member).
    U : array (n_members, horizon, C), or (n_members, horizon) for one control
        ``U[j]`` is the control ``control_delay`` steps before target ``j``: with
        delay 1, the controls applied from the origin on, and the targets are
        the ``horizon`` measurements after the origin.
    sample : bool
        Sample component and noise at each step (True) or propagate the mean.
    seed : int, Generator or None
    with_var : bool
        With ``sample=False``: also report the per-step predictive variance. Off,
        only means are computed (``model.predict_mean`` when the model has one),
        which is what a planning forward needs.
    lean : bool
        Use the model's lean predictive form where it has one (module docstring).
    innovations : array (n_members, horizon), optional
        With ``sample=False``: added to the predicted mean at each step before
        it is fed back, ``y_t = m(x_t) + innovations[:, t]`` (a fixed draw of
        the model's noise, so a scenario rollout is a smooth function of the
        controls; :mod:`bayes_ccr.control.risk`).

    Returns
    -------
    RolloutResult
    """
    e, u = _check_inputs(spec, history, exog, U)
    n, h, _ = u.shape
    innov = _check_innovations(innovations, n, h, sample)
    rng = np.random.default_rng(seed)
    y_ok = _plausible_range(model, spec)
    alive = np.ones(n, dtype=bool)
    out = np.empty((n, h))
    var = None if sample or not with_var else np.empty((n, h))
    predict = _step_predictor(model, lean, sample, var is not None, rng)
    feats, k_y = _fixed_features(spec, history, e, u)
    # Targets fed back, oldest first: the history, then one column per step.
    y_seq = np.empty((n, spec.y_lags + h))
    y_seq[:, : spec.y_lags] = history.y
    y_lo, y_hi = y_ok
    for t in range(h):
        # Lagged targets y_{t-1}, ..., y_{t-y_lags}: the only inputs fed back.
        feats[:, t, k_y:] = y_seq[:, t : t + spec.y_lags][:, ::-1]
        x = feats[:, t]
        if n and alive.all():  # the common case, without masks
            y_a, v_a = predict(x)
            y_t = np.array(y_a, dtype=float)
            if var is not None:
                var[:, t] = v_a
        else:
            y_t = np.full(n, np.nan)
            if alive.any():
                y_a, v_a = predict(x[alive])
                y_t[alive] = y_a
                if var is not None:
                    var[alive, t] = v_a
            if var is not None:
                var[~alive, t] = np.nan
        if innov is not None:
            y_t = y_t + innov[:, t]
        ok = np.isfinite(y_t)
        ok &= y_t >= y_lo
        ok &= y_t <= y_hi
        alive &= ok
        out[:, t] = y_t
        if alive.all():
            y_fed = y_t
        else:
            out[~alive, t] = np.nan
            # Dead members keep a harmless lag so their rows stay finite.
            y_fed = np.where(alive, y_t, history.y[-1] if spec.y_lags else 0.0)
        if spec.y_lags:
            y_seq[:, spec.y_lags + t] = y_fed
    return RolloutResult(y=out, var=var, features=feats)


def _check_innovations(
    innovations: npt.ArrayLike | None, n: int, h: int, sample: bool = False
) -> np.ndarray | None:
    """Additive innovations as an (n, h) array, or None."""
    if innovations is None:
        return None
    if sample:
        raise ValueError("innovations go with sample=False (the mean rollout)")
    a = np.asarray(innovations, dtype=float)
    if a.shape != (n, h) or not np.all(np.isfinite(a)):
        raise ValueError(
            f"innovations must be finite and of shape ({n}, {h}), got {a.shape}"
        )
    return a


def _fixed_features(
    spec: LagSpec, history: History, e: np.ndarray, u: np.ndarray
) -> tuple[np.ndarray, int]:
    """Feature rows (n, h, n_features) with every column the rollout does not
    feed back filled in (exogenous, controls and their lags), and the first
    lagged-target column."""
    n, h, c = u.shape
    E = spec.n_exogenous
    feats = np.empty((n, h, spec.n_features))
    feats[:, :, :E] = e
    feats[:, :, E : E + c] = u
    # Controls oldest first, the history before the planned ones.
    u_seq = np.concatenate([np.broadcast_to(history.u, (n, spec.u_lags, c)), u], axis=1)
    for j in range(1, spec.u_lags + 1):
        k = E + c * j
        feats[:, :, k : k + c] = u_seq[:, spec.u_lags - j : spec.u_lags - j + h]
    return feats, E + c * (1 + spec.u_lags)


def _lean_form(model: Any) -> Any:
    """``model.lean()`` where the model has a lean predictive form, else None."""
    get = getattr(model, "lean", None)
    if not callable(get):
        return None
    try:
        return get()
    except NotImplementedError:  # e.g. a DynamicModel of a baseline
        return None


def _step_predictor(
    model: Any,
    lean: bool,
    sample: bool,
    with_var: bool,
    rng: np.random.Generator,
) -> Callable[[np.ndarray], tuple[np.ndarray, np.ndarray | None]]:
    """One step's ``x -> (y, var or None)``: a draw, or the mean (and variance)."""
    form = _lean_form(model) if lean else None
    if form is not None:
        if sample:

            def draw(x: np.ndarray) -> tuple[np.ndarray, None]:
                W, M, V = form.components(x)
                return _sample_mixture(W, M, V, rng), None

            return draw
        if with_var:
            return form.moments
        return lambda x: (form.mean(x), None)
    mean_only = getattr(model, "predict_mean", None)
    if not sample and not with_var and mean_only is not None:
        return lambda x: (mean_only(x), None)

    def from_dist(x: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        dist = model.predict_dist(x)
        if sample:
            return dist.sample(1, rng)[0], None
        return dist.mean, dist.var if with_var else None

    return from_dist


def _sample_mixture(
    W: np.ndarray, M: np.ndarray, V: np.ndarray, rng: np.random.Generator
) -> np.ndarray:
    """One draw per row, as ``MixturePredictive.sample(1, rng)`` draws it.

    Same normalisation, same random numbers in the same order (uniforms for the
    component by inverse CDF, then standard normals), so a seed gives the
    object path's numbers.
    """
    n, L = W.shape
    cum = np.cumsum(W / W.sum(axis=1, keepdims=True), axis=1)
    u = rng.random((1, n))
    idx = np.minimum(np.sum(u[..., None] >= cum[None], axis=-1), L - 1)
    rows = np.arange(n)[None, :]
    z = rng.standard_normal((1, n))
    return (M[rows, idx] + z * np.sqrt(V[rows, idx]))[0]


def _plausible_range(model: Any, spec: LagSpec) -> tuple[float, float]:
    get = getattr(model, "training_range", None)
    if get is None or spec.y_lags == 0:
        return -np.inf, np.inf
    lo, hi = get()
    k = spec.n_features - spec.y_lags  # first lagged-target column
    y_lo, y_hi = float(np.min(lo[k:])), float(np.max(hi[k:]))
    span = max(y_hi - y_lo, 1.0)
    return y_lo - 2 * span, y_hi + 2 * span


def rollout_torch(
    model: Any,
    spec: LagSpec,
    history: History,
    exog: npt.ArrayLike,
    U: torch.Tensor,
    *,
    return_features: bool = False,
    lean: bool = True,
    innovations: npt.ArrayLike | None = None,
) -> Any:
    """Mean propagation in torch, differentiable in ``U``.

    Same numbers as ``rollout(..., sample=False)`` (``innovations`` too); needs
    the model's lean form (``model.lean().moments_torch``, used unless
    ``lean=False``) or ``model.predict_moments_torch``.

    Returns
    -------
    mean, var : torch.Tensor (n_members, horizon)
    features : torch.Tensor (n_members, horizon, n_features)
        Only with ``return_features=True``: the inputs fed at each step.
    """
    import torch

    history.check(spec)
    if U.ndim == 2 and spec.n_controls == 1:
        U = U.unsqueeze(-1)
    if U.ndim != 3 or U.shape[2] != spec.n_controls:
        raise ValueError(f"U must be (n_members, horizon, {spec.n_controls})")
    n, h, _ = U.shape
    e_np = np.asarray(exog, dtype=float)
    if e_np.ndim == 2:
        e_np = np.broadcast_to(e_np[None], (n, *e_np.shape))
    if e_np.shape[1] < h:
        raise ValueError(
            f"the forecast covers {e_np.shape[1]} steps, the horizon is {h}"
        )
    e = torch.as_tensor(np.ascontiguousarray(e_np[:, :h]), dtype=torch.float64)
    U = U.to(torch.float64)
    y_lag = [torch.full((n,), float(v), dtype=torch.float64) for v in history.y]
    u_hist = torch.as_tensor(np.array(history.u, dtype=float), dtype=torch.float64)
    u_lag = [u_hist[i].expand(n, spec.n_controls) for i in range(spec.u_lags)]
    form = _lean_form(model) if lean else None
    predict = form.moments_torch if form is not None else model.predict_moments_torch
    innov = _check_innovations(innovations, n, h)
    innov_t = None if innov is None else torch.as_tensor(innov, dtype=torch.float64)
    means, varis, feats = [], [], []
    for t in range(h):
        parts = [e[:, t], U[:, t]]
        parts += [u_lag[-j] for j in range(1, spec.u_lags + 1)]
        parts += [y_lag[-j].unsqueeze(-1) for j in range(1, spec.y_lags + 1)]
        x = torch.cat(parts, dim=1)
        m, v = predict(x)
        if innov_t is not None:
            m = m + innov_t[:, t]
        means.append(m)
        varis.append(v)
        feats.append(x)
        if spec.y_lags:
            y_lag = [*y_lag[1:], m]
        if spec.u_lags:
            u_lag = [*u_lag[1:], U[:, t]]
    out = torch.stack(means, dim=1), torch.stack(varis, dim=1)
    return (*out, torch.stack(feats, dim=1)) if return_features else out
