"""Reverse-mode adjoint of the mean rollout, by hand in numpy.

Gradient samplers need the value and the gradient of the control posterior for
many chains at once. Eager torch autograd through :func:`rollout_torch` pays
its per-operation dispatch (about 10-30 µs) for every operation of every one of
the horizon's steps; here the forward is the numpy mean rollout, and its
vector-Jacobian product is backpropagation through time written out by hand,
vectorised over members with a Python loop only over time.

The forward is :func:`~bayes_ccr.control.rollout.rollout` with ``sample=False``:
at step t the feature row is (see :mod:`bayes_ccr.control.lags`)

    x_t = [ e_t (E) | u_t (C) | u_{t-1} .. u_{t-L} (C each) | y_{t-1} .. y_{t-K} ]

and y_t = m(x_t), the predictor's mean, becomes the next lagged target. Given
the cotangents ḡT_t of the temperatures and ḡx_t of the features, the adjoint
λ_t = dL/dy_t obeys the linear recursion, run backwards in time,

    λ_t = ḡT_t + Σ_{j=1..K} ( λ_{t+j} ∂m/∂x[y lag j] (x_{t+j}) + ḡx_{t+j}[y lag j] )

and the controls collect a_s = λ_s ∇m(x_s) + ḡx_s from every row that holds
them: ∂L/∂u_t = Σ_{j=0..L} a_{t+j}[u lag j]. Only the recursion loops over
time; the rest is vectorised over members and steps.

numpy calls per step, all on (n_members,) or (n_members, n_features) arrays:
forward, one lag assignment, one ``mean_and_grad`` (or the predictor's
``step_kernel``, which writes the step's mean and gradient in place), one
gradient store and
two for the divergence guard every ``CHECK_EVERY`` steps (minimum and maximum
over the block; a block where a member leaves the range is redone step by
step, with five more calls from that step); backward, three for K >= 2 lags (two for
K = 1). The control columns' L + 1 shifted sums, the cotangents of the lagged
features and the gradient coefficients are vectorised over the horizon. Kept
for the backward pass: the gradients at every step (horizon × n_members ×
n_features).

Members whose fed-back temperature leaves the plausible range are dead from
that step, exactly as in ``rollout``: their temperatures are NaN from there on
and their gradient rows are all NaN, so a sampler rejects them by row and never
averages them into the others.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
import numpy.typing as npt

from bayes_ccr.control.lags import LagSpec
from bayes_ccr.control.objective import NP, band_slope
from bayes_ccr.control.risk import risk_vjp
from bayes_ccr.control.rollout import (
    History,
    _check_innovations,
    _check_inputs,
    _plausible_range,
)

if TYPE_CHECKING:
    from bayes_ccr.control.problem import ControlProblem

__all__ = ["MeanGradPredictor", "TorchMeanGrad", "problem_vjp", "rollout_mean_vjp"]

#: Forward steps between two range checks of the divergence guard: a block
#: whose temperatures all lie in range was what the step-by-step guard would
#: have computed; a block where one leaves is redone guarded from its start.
CHECK_EVERY = 8


class MeanGradPredictor(Protocol):
    """A one-step predictor with its mean's gradient in the raw inputs."""

    def mean_and_grad(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Predictive mean (n,) and d mean / d X (n, n_features) for rows X."""
        ...


class TorchMeanGrad:
    """``mean_and_grad`` from a model's torch path, by autograd (slow fallback).

    One autograd call per rollout step: correct for any model with
    ``predict_moments_torch``, but it pays eager torch's dispatch at every step.
    Use the lean predictor (``model.lean()``) where there is one.

    Parameters
    ----------
    model : object with ``predict_moments_torch(X) -> (mean, var)``
    """

    def __init__(self, model: Any) -> None:
        self.model = model

    def mean_and_grad(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Mean (n,) and its gradient (n, n_features) at the rows of ``X``."""
        import torch

        x = torch.tensor(np.asarray(X, dtype=float), requires_grad=True)
        m, _ = self.model.predict_moments_torch(x)
        (g,) = torch.autograd.grad(m.sum(), x)
        return m.detach().numpy(), g.numpy()

    def training_range(self) -> tuple[np.ndarray, np.ndarray]:
        """The wrapped model's training range (for the divergence guard)."""
        return self.model.training_range()


def rollout_mean_vjp(
    predictor: MeanGradPredictor,
    spec: LagSpec,
    history: History,
    exog: npt.ArrayLike,
    U: npt.ArrayLike,
    *,
    y_range: tuple[float, float] | None = None,
    innovations: npt.ArrayLike | None = None,
) -> tuple[np.ndarray, np.ndarray, Callable[..., np.ndarray]]:
    """Mean rollout over the horizon and its vector-Jacobian product in ``U``.

    Parameters
    ----------
    predictor : object with ``mean_and_grad(X) -> (mean (n,), dmean_dX (n, F))``
        E.g. ``DynamicModel.lean()``. Rows are independent (a member's mean
        depends on its own row only).
    spec : LagSpec the predictor was fitted on
    history : History at the origin
    exog : array (horizon, E) or (n_members, horizon, E)
    U : array (n_members, horizon, C), or (n_members, horizon) for one control
        As in :func:`~bayes_ccr.control.rollout.rollout`.
    y_range : (low, high), optional
        Plausible range of the fed-back temperature (the divergence guard).
        Default: from ``predictor.training_range()`` as ``rollout`` derives it
        from its model, or no guard when the predictor has none.
    innovations : array (n_members, horizon), optional
        Added to the mean at each step before it is fed back, as in
        ``rollout``; constants in ``U``, so the recursion is unchanged.

    Returns
    -------
    T : ndarray (n_members, horizon)
        Mean temperatures, equal to ``rollout(..., sample=False).y``; NaN from
        the step a member diverges.
    feats : ndarray (n_members, horizon, n_features)
        The feature rows fed at each step.
    vjp : callable ``vjp(gT, gfeats=None) -> gU``
        ``gT`` (n_members, horizon) and optional ``gfeats`` (n_members,
        horizon, n_features) are cotangents of ``T`` and ``feats``; ``gU``
        (n_members, horizon, C) is ``Σ gT ∂T/∂U + Σ gfeats ∂feats/∂U``.
        Rows of diverged members are NaN.
    """
    e, u = _check_inputs(spec, history, exog, U)
    n, h, C = u.shape
    innov = _check_innovations(innovations, n, h)
    E, L, K, F = spec.n_exogenous, spec.u_lags, spec.y_lags, spec.n_features
    yc = E + C * (L + 1)  # first lagged-target column
    lo, hi = _plausible_range(predictor, spec) if y_range is None else y_range

    # Time-major buffers, so each step's rows are one contiguous block.
    X = np.empty((h, n, F))
    X[:, :, :E] = e.transpose(1, 0, 2)
    uT = u.transpose(1, 0, 2)
    u_all = np.concatenate(
        [np.broadcast_to(np.asarray(history.u, float)[:, None], (L, n, C)), uT]
    )
    for j in range(L + 1):  # u lag j at step t is u_all[L + t - j]
        X[:, :, E + j * C : E + (j + 1) * C] = u_all[L - j : L - j + h]
    # Fed-back targets, oldest first: y_all[K + t] is the lag fed after step t.
    y_all = np.empty((K + h, n))
    y_all[:K] = np.asarray(history.y, float)[:, None]
    fallback = float(history.y[-1]) if K else 0.0
    grads = np.zeros((h, n, F))
    out = np.empty((h, n))
    alive = np.ones(n, dtype=bool)
    dead_any = False
    t, guard_until = 0, 0
    # The one-GP step kernel writes into out[s] and grads[s] (no allocation).
    kernel = getattr(predictor, "step_kernel", None)
    into = kernel(n, X.dtype) if kernel is not None else None
    while t < h:
        if not dead_any and t >= guard_until:
            # The common case: CHECK_EVERY steps unguarded, then two reductions
            # over the block (NaN fails both comparisons). Up to a member's
            # first step out of range nothing differs from the guarded steps,
            # so a failed block is redone from its start, step by step.
            # A member that diverges inside the block runs on unguarded until the
            # check: its overflow is discarded by the redo, so it warns nobody.
            t1 = min(t + CHECK_EVERY, h)
            with np.errstate(over="ignore", invalid="ignore"):
                for s in range(t, t1):
                    x = X[s]
                    if K:
                        x[:, yc:] = y_all[s : s + K][::-1].T  # lag 1 (newest) first
                    if into is not None:
                        into(x, out[s], grads[s])
                        if innov is not None:
                            out[s] += innov[:, s]
                    else:
                        m, grads[s] = predictor.mean_and_grad(x)
                        out[s] = m if innov is None else m + innov[:, s]
                    if K:
                        y_all[K + s] = out[s]
            block = out[t:t1]
            if lo <= block.min() and block.max() <= hi:
                t = t1
                continue
            guard_until = t1
        x = X[t]
        if K:
            x[:, yc:] = y_all[t : t + K][::-1].T
        if not dead_any:
            m, grads[t] = predictor.mean_and_grad(x)
            m = np.asarray(m, dtype=float)
        else:
            m = np.full(n, np.nan)
            if alive.any():
                m[alive], grads[t, alive] = predictor.mean_and_grad(x[alive])
        if innov is not None:
            m = m + innov[:, t]
        if dead_any or not (lo <= m.min() and m.max() <= hi):
            alive &= np.isfinite(m) & (m >= lo) & (m <= hi)
            if not alive.all():
                dead_any = True
                m = np.where(alive, m, np.nan)
        out[t] = m
        if K:
            y_all[K + t] = np.where(alive, m, fallback) if dead_any else m
        t += 1
    dead = ~alive
    T = np.ascontiguousarray(out.T)
    feats = np.ascontiguousarray(X.transpose(1, 0, 2))
    # A dead member's gradients after its death are zero here and its rows are
    # NaN in the result: nothing of it reaches another member.
    grads[:, dead] = 0.0
    # D[t, j-1] = ∂y_{t+j}/∂(y lag j of step t+j): the recursion's coefficients.
    D = np.zeros((h, K, n))
    for j in range(1, min(K, h - 1) + 1):
        D[: h - j, j - 1] = grads[j:, :, yc + j - 1]

    def vjp(gT: npt.ArrayLike, gfeats: npt.ArrayLike | None = None) -> np.ndarray:
        """Cotangents of (T, feats) -> cotangent of U, shape (n, horizon, C)."""
        g = np.asarray(gT, dtype=float)
        if g.shape != (n, h):
            raise ValueError(f"gT must have shape ({n}, {h}), got {g.shape}")
        c = np.where(dead[None], 0.0, g.T)  # (h, n); dead rows: NaN at the end
        gx = None
        if gfeats is not None:
            gx = np.asarray(gfeats, dtype=float)
            if gx.shape != (n, h, F):
                raise ValueError(
                    f"gfeats must have shape ({n}, {h}, {F}), got {gx.shape}"
                )
            gx = np.where(dead[:, None, None], 0.0, gx).transpose(1, 0, 2)
            c = c.copy()
            for j in range(1, min(K, h - 1) + 1):  # y lag j of step s is y_{s-j}
                c[: h - j] += gx[j:, :, yc + j - 1]
        lam = np.zeros((h + K, n))
        if K == 0:
            lam[:h] = c
        elif K == 1:
            d0 = D[:, 0]
            for t in range(h - 1, -1, -1):
                lam[t] = c[t] + d0[t] * lam[t + 1]
        else:
            for t in range(h - 1, -1, -1):
                lam[t] = c[t] + (D[t] * lam[t + 1 : t + 1 + K]).sum(0)
        A = lam[:h, :, None] * grads[:, :, E:yc]  # (h, n, C(L+1))
        if gx is not None:
            A += gx[:, :, E:yc]
        gU = A[:, :, :C].copy()
        # A lag as long as the horizon reaches no planned control (h - j <= 0).
        for j in range(1, min(L, h - 1) + 1):  # u lag j of step s is u_{s-j}
            gU[: h - j] += A[j:, :, j * C : (j + 1) * C]
        gU = gU.transpose(1, 0, 2).copy()
        gU[dead] = np.nan
        return gU

    return T, feats, vjp


def problem_vjp(
    problem: ControlProblem, theta: npt.ArrayLike, *, predictor: Any = None
) -> tuple[np.ndarray, Callable[[npt.ArrayLike], np.ndarray]]:
    """A control problem's residuals and their vector-Jacobian product.

    What :meth:`~bayes_ccr.control.problem.ControlProblem.forward_vjp` returns
    (see there). The slopes of the residual terms are those of
    :mod:`bayes_ccr.control.objective` (relu'(0) = 0 and the energy term's
    floor, as the torch path's); the risk rows' come from
    :func:`bayes_ccr.control.risk.risk_vjp`.
    """
    pred = problem.lean_predictor() if predictor is None else predictor
    if pred is None:
        raise ValueError(
            "forward_vjp needs a predictor with mean_and_grad: this model has "
            "no lean form; use torch_forward (or pass predictor=)"
        )
    th = np.asarray(theta, dtype=float)
    if th.ndim == 1:
        th = th[None]
    U = problem.expand(th)
    spec, w = problem.spec, problem.weights
    exog, innov, k = problem._rows(th.shape[0])
    T_all, feats_all, roll_vjp = rollout_mean_vjp(
        pred,
        spec,
        problem.hist,
        exog,
        np.repeat(U, k, axis=0) if k > 1 else U,
        y_range=_plausible_range(problem.model, spec),
        innovations=innov,
    )
    Y = np.asarray(problem._assemble(T_all, U, feats_all, th, NP))
    # The plain terms act on the mean rows; the risk rows on the scenarios.
    T, feats = T_all[0::k], feats_all[0::k]
    layout = problem.plain_layout()
    own = problem.residual_layout()
    lo_t, hi_t = problem.band_path
    # relu'(0) = 0 and clamp passes P = 0, as in torch.
    band_dT = band_slope(T, lo_t, hi_t)
    coef, sign, p_max = problem._energy_terms()
    head = U.sum(-1) * sign + p_max * (sign < 0)
    energy_slope = (
        coef * sign * 0.5 / np.sqrt(np.maximum(head, 0.0) + 1e-12) * (head >= 0.0)
    )
    n, nb, C = th.shape[0], problem.n_blocks, spec.n_controls
    E = spec.n_exogenous
    if w.guard > 0:
        glo, gspan = problem._guard_scale()
        z = (feats[..., E:] - glo) / gspan
        guard_slope = band_slope(z, 0.0, 1.0)
        guard_slope *= np.sqrt(w.guard) / gspan

    def vjp(G: npt.ArrayLike) -> np.ndarray:
        g_own = np.asarray(G, dtype=float)
        if g_own.shape != Y.shape:
            raise ValueError(f"G must have shape {Y.shape}, got {g_own.shape}")
        # The cotangent in the plain layout (zero where a term is dropped).
        g = np.zeros((n, max(sl.stop for sl in layout.values())))
        for name, sl in own.items():
            if name in layout:
                g[:, layout[name]] = g_own[:, sl]
        gT = g[:, layout["temperature"]] + g[:, layout["band"]] * band_dT
        gfeats = None
        if w.guard > 0:
            gfeats = np.zeros(feats.shape)
            gfeats[..., E:] = g[:, layout["guard"], None] * guard_slope
        if k == 1:
            gU = roll_vjp(gT, gfeats)
        else:
            h = problem.horizon
            T_sc = T_all.reshape(n, k, h)[:, 1:]
            rows = [sl for name, sl in own.items() if name.startswith("risk")]
            risk_cols = g_own[:, rows[0].start : rows[-1].stop]
            gT_all = np.zeros((n, k, h))
            gT_all[:, 0] = gT
            gT_all[:, 1:] = risk_vjp(problem, T_sc, risk_cols)
            gf_all = None
            if gfeats is not None:
                gf_all = np.zeros((n, k, *feats.shape[1:]))
                gf_all[:, 0] = gfeats
                gf_all = gf_all.reshape(n * k, *feats.shape[1:])
            gU = roll_vjp(gT_all.reshape(n * k, h), gf_all)
            gU = gU.reshape(n, k, h, C).sum(1)
        gU += (g[:, layout["energy"]] * energy_slope)[..., None]
        dth = gU.reshape(n, nb, -1, C).sum(2)
        if w.smoothness > 0:
            gm = np.sqrt(w.smoothness) * g[:, layout["smoothness"]].reshape(n, nb, C)
            dth += gm
            dth[:, :-1] -= gm[:, 1:]
        return dth.reshape(n, nb * C)

    return Y, vjp
