"""The hand-written rollout adjoint against torch autograd and finite differences.

Toy predictors (linear, tanh of linear, quadratic) give known derivatives and an
identical torch twin, so the adjoint must agree with autograd through
``rollout_torch`` to rounding; a small fitted CCR model (softmax gate, poly or GP
experts) checks the same through a real predictor. ``ControlProblem.forward_vjp``
is checked against autograd of ``torch_forward`` with every residual term on.
The negative control swaps the lag order in the gradient the adjoint sees: the
same comparison must then fail.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import torch

from bayes_ccr.ccr.predictive import GaussianPredictive
from bayes_ccr.control import ControlProblem, ControlWeights, History, LagSpec
from bayes_ccr.control.adjoint import TorchMeanGrad, rollout_mean_vjp
from bayes_ccr.control.rollout import rollout, rollout_torch
from tests.control.conftest import control_problem
from tests.seeds import seeded

TOL = 1e-9  # relative error of an exact adjoint: rounding only


def _spec(y_lags: int, u_lags: int, n_controls: int, delay: int = 1) -> LagSpec:
    return LagSpec(
        exogenous=("t_out", "sun"),
        controls=tuple(f"p{i}" for i in range(n_controls)),
        target="t_room",
        y_lags=y_lags,
        u_lags=u_lags,
        control_delay=delay,
    )


class ToyRoom:
    """A one-step model m(x) with a numpy mean, its gradient and a torch twin.

    ``kind``: ``linear`` m = y_{t-1} + w·x, ``tanh`` m = y_{t-1} + tanh(w·x),
    ``quadratic`` m = y_{t-1} + w·x + ½ q (w·x)². The weights keep the
    fed-back room stable over a day (|∂m/∂y lags| summed below 1).
    """

    supports_torch = True

    def __init__(self, spec: LagSpec, kind: str, seed: int, gain: float = 1.0):
        rng = np.random.default_rng(seed)
        self.spec, self.kind = spec, kind
        self.n_features_in_ = spec.n_features
        E, C, K = spec.n_exogenous, spec.n_controls, spec.y_lags
        yc = spec.n_features - K
        w = np.zeros(spec.n_features)
        w[:E] = rng.uniform(0.01, 0.03, E)
        w[E:yc] = gain * rng.uniform(0.1, 0.5, yc - E)
        if K:
            # distinct lag weights, so a swapped lag order is visible
            w[yc:] = -rng.uniform(0.02, 0.3, K) / np.arange(1, K + 1)
        self.w, self.b, self.q = w, -0.2, 0.05
        self.k1 = yc if K else None  # y_{t-1} column
        self.lo = np.r_[np.full(E, -10.0), np.zeros(C * (1 + spec.u_lags)), [12.0] * K]
        self.hi = np.r_[
            np.full(E, 15.0), np.full(C * (1 + spec.u_lags), 2.0), [25.0] * K
        ]

    def _lin(self, x):
        # Column by column, not x @ w: BLAS may round by the rows' alignment,
        # and the twins (and the rollouts) must agree to the last bit.
        a = self.b + 0.0 * x[:, 0]
        for k, wk in enumerate(self.w):
            a = a + float(wk) * x[:, k]
        return a

    def _mean(self, x, xp):
        a = self._lin(x)
        base = x[:, self.k1] if self.k1 is not None else 20.0
        if self.kind == "linear":
            return base + a
        if self.kind == "tanh":
            return base + xp.tanh(a)
        return base + a + 0.5 * self.q * a**2

    def mean_and_grad(self, X):
        X = np.asarray(X, dtype=float)
        a = self._lin(X)
        slope = {
            "linear": 1.0,
            "tanh": 1.0 - np.tanh(a) ** 2,
            "quadratic": 1 + self.q * a,
        }
        g = np.multiply.outer(np.broadcast_to(slope[self.kind], a.shape), self.w)
        if self.k1 is not None:
            g[:, self.k1] += 1.0
        return self._mean(X, np), g

    def predict_mean(self, X):
        return self._mean(np.asarray(X, dtype=float), np)

    def predict_dist(self, X):
        m = self.predict_mean(X)
        return GaussianPredictive(m, np.full(len(m), 0.01))

    def predict_moments_torch(self, X):
        m = self._mean(X, torch)
        return m, torch.full_like(m, 0.01)

    def training_range(self):
        return self.lo, self.hi


class SwappedLags:
    """Negative control: the predictor's gradient with two feature columns swapped."""

    def __init__(self, pred, i: int, j: int):
        self.pred, self.i, self.j = pred, i, j

    def mean_and_grad(self, X):
        m, g = self.pred.mean_and_grad(X)
        g = g.copy()
        g[:, [self.i, self.j]] = g[:, [self.j, self.i]]
        return m, g

    def training_range(self):
        return self.pred.training_range()


def _inputs(spec: LagSpec, n: int, h: int, seed: int):
    rng = np.random.default_rng(seed)
    hist = History(
        y=rng.uniform(18.0, 21.0, spec.y_lags),
        u=rng.uniform(0.0, 1.5, (spec.u_lags, spec.n_controls)),
    )
    exog = np.c_[rng.uniform(-5, 10, h), rng.uniform(0, 1, h)]
    U = rng.uniform(0.0, 1.5, (n, h, spec.n_controls))
    gT = rng.standard_normal((n, h))
    gf = rng.standard_normal((n, h, spec.n_features))
    return hist, exog, U, gT, gf


def _autograd(model, spec, hist, exog, U, gT, gf):
    Ut = torch.tensor(U, requires_grad=True)
    T, _, feats = rollout_torch(model, spec, hist, exog, Ut, return_features=True)
    loss = (T * torch.tensor(gT)).sum()
    if gf is not None:
        loss = loss + (feats * torch.tensor(gf)).sum()
    loss.backward()
    return T.detach().numpy(), Ut.grad.numpy()


def _rel_err(a, b):
    return float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300))


SPECS = [
    _spec(2, 3, 1, delay=1),
    _spec(3, 2, 2, delay=1),
    _spec(2, 1, 2, delay=0),
    _spec(1, 0, 1, delay=1),
    _spec(0, 2, 1, delay=1),
]


@pytest.mark.parametrize(
    "spec",
    SPECS,
    ids=lambda s: f"K{s.y_lags}L{s.u_lags}C{s.n_controls}d{s.control_delay}",
)
@pytest.mark.parametrize("kind", ["linear", "tanh", "quadratic"])
def test_toy_adjoint_equals_autograd(spec, kind):
    model = ToyRoom(spec, kind, seed=seeded(1))
    hist, exog, U, gT, gf = _inputs(spec, n=5, h=30, seed=seeded(2))
    T, feats, vjp = rollout_mean_vjp(model, spec, hist, exog, U)
    ref = rollout(model, spec, hist, exog, U, sample=False, with_var=False)
    np.testing.assert_array_equal(T, ref.y)
    np.testing.assert_array_equal(feats, ref.features)
    for g_feats in (None, gf):
        T_t, gU_ref = _autograd(model, spec, hist, exog, U, gT, g_feats)
        np.testing.assert_allclose(T, T_t, rtol=1e-12, atol=0)
        gU = vjp(gT, g_feats)
        assert gU.shape == U.shape
        assert _rel_err(gU, gU_ref) < TOL


@pytest.mark.parametrize("h", [1, 2, 3])
def test_horizon_shorter_than_the_lags(h):
    """Lags as long as the horizon reach no planned control (once a crash)."""
    spec = _spec(3, 3, 1, delay=1)
    model = ToyRoom(spec, "tanh", seed=seeded(6))
    hist, exog, U, gT, gf = _inputs(spec, n=3, h=h, seed=seeded(7))
    _, _, vjp = rollout_mean_vjp(model, spec, hist, exog, U)
    for g_feats in (None, gf):
        _, gU_ref = _autograd(model, spec, hist, exog, U, gT, g_feats)
        assert _rel_err(vjp(gT, g_feats), gU_ref) < TOL


@pytest.mark.parametrize("spec", SPECS[:3], ids=["K2L3C1", "K3L2C2", "K2L1C2d0"])
def test_toy_adjoint_equals_finite_differences(spec):
    """Directional derivatives of the numpy rollout by central differences."""
    model = ToyRoom(spec, "tanh", seed=seeded(3))
    hist, exog, U, gT, _ = _inputs(spec, n=4, h=24, seed=seeded(4))
    _, _, vjp = rollout_mean_vjp(model, spec, hist, exog, U)
    gU = vjp(gT)
    V = np.random.default_rng(seeded(5)).standard_normal(U.shape)
    eps = 1e-5

    def loss(Ux):
        return (rollout(model, spec, hist, exog, Ux, sample=False).y * gT).sum(1)

    fd = (loss(U + eps * V) - loss(U - eps * V)) / (2 * eps)
    ad = (gU * V).sum((1, 2))
    # central differences: error O(eps²·f''') + rounding O(1e-16·|f|/eps)
    np.testing.assert_allclose(ad, fd, rtol=1e-6, atol=1e-7)


@pytest.mark.parametrize(
    ("spec", "cols"),
    [
        (_spec(2, 3, 1), "y"),  # y lags 1 and 2 swapped
        (_spec(2, 3, 1), "u"),  # u_t and u lag 1 swapped
    ],
)
def test_negative_control_swapped_lag_order_fails(spec, cols):
    model = ToyRoom(spec, "tanh", seed=seeded(1))
    hist, exog, U, gT, gf = _inputs(spec, n=5, h=30, seed=seeded(2))
    yc = spec.n_features - spec.y_lags
    E = spec.n_exogenous
    i, j = (yc, yc + 1) if cols == "y" else (E, E + 1)
    _, gU_ref = _autograd(model, spec, hist, exog, U, gT, gf)
    T, _, good = rollout_mean_vjp(model, spec, hist, exog, U)
    T_bad, _, bad = rollout_mean_vjp(SwappedLags(model, i, j), spec, hist, exog, U)
    np.testing.assert_array_equal(T_bad, T)  # the forward is the same
    assert _rel_err(good(gT, gf), gU_ref) < TOL
    assert _rel_err(bad(gT, gf), gU_ref) > 1e3 * TOL


def test_diverged_members_are_nan_and_do_not_contaminate():
    spec = _spec(2, 2, 1)
    model = ToyRoom(spec, "linear", seed=seeded(6), gain=3.0)
    model.w[-2:] = [-0.01, -0.005]  # a weakly damped room: heat accumulates
    hist, exog, U, gT, gf = _inputs(spec, n=6, h=60, seed=seeded(7))
    U[[1, 4]] = 2.0  # full power all day: the room leaves the plausible range
    U[[0, 2, 3, 5]] *= 0.01  # rises at most ~0.3 K a step: stays inside
    T, _, vjp = rollout_mean_vjp(model, spec, hist, exog, U)
    ref = rollout(model, spec, hist, exog, U, sample=False, with_var=False)
    np.testing.assert_array_equal(T, ref.y)  # same NaN pattern, same values
    dead = np.isnan(T).any(1)
    np.testing.assert_array_equal(dead, [False, True, False, False, True, False])
    assert np.isfinite(T[dead, :5]).all()  # they die on the way, not at once
    gU = vjp(gT, gf)
    assert np.isnan(gU[dead]).all()
    assert np.isfinite(gU[~dead]).all()
    # The survivors' gradients are those of a run without the dead members.
    keep = ~dead
    _, _, vjp_alive = rollout_mean_vjp(model, spec, hist, exog, U[keep])
    np.testing.assert_array_equal(gU[keep], vjp_alive(gT[keep], gf[keep]))


def test_vjp_checks_cotangent_shapes():
    spec = _spec(2, 1, 1)
    model = ToyRoom(spec, "linear", seed=0)
    hist, exog, U, gT, gf = _inputs(spec, n=3, h=8, seed=0)
    _, _, vjp = rollout_mean_vjp(model, spec, hist, exog, U)
    with pytest.raises(ValueError, match="gT must have shape"):
        vjp(gT[:, :-1])
    with pytest.raises(ValueError, match="gfeats must have shape"):
        vjp(gT, gf[..., :-1])


# --------------------------------------------------------- a fitted CCR model
def _room_frame(n: int, seed: int) -> pd.DataFrame:
    """A nonlinear first-order room under on/off heating, 15-min steps."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / 96.0
    t_out = 3.0 + 5.0 * np.sin(2 * np.pi * (t - 0.3)) + rng.normal(0, 0.5, n)
    sun = np.clip(np.sin(2 * np.pi * (t - 0.25)), 0, None) * 400.0
    p = np.repeat(rng.uniform(0, 1.5, n // 4 + 1), 4)[:n] * (rng.random(n) < 0.7)
    y = np.empty(n)
    y[:3] = 19.0
    for k in range(3, n):
        drive = 0.6 * p[k - 1] + 0.3 * p[k - 2] + 0.0005 * sun[k]
        loss = 0.03 * (y[k - 1] - t_out[k]) * (1 + 0.02 * (y[k - 1] - 19.0))
        y[k] = 0.8 * y[k - 1] + 0.2 * y[k - 2] + drive - loss + rng.normal(0, 0.03)
    return pd.DataFrame({"t_out": t_out, "sun": sun, "p0": p, "t_room": y})


@pytest.fixture(scope="module", params=["poly", "gp"])
def fitted(request):
    from bayes_ccr.ccr import BayesianCCR
    from bayes_ccr.control import DynamicModel

    spec = _spec(2, 2, 1)
    params = {"degree": 2} if request.param == "poly" else None
    est = BayesianCCR(
        gate="softmax",
        expert=request.param,
        n_clusters=2,
        random_state=0,
        expert_params=params,
    )
    return DynamicModel(est, spec).fit(_room_frame(500, seed=0))


@pytest.mark.parametrize("path", ["lean", "torch"])
def test_fitted_model_adjoint_equals_autograd(fitted, path):
    """Lean ``mean_and_grad``, or the estimator's torch path per step."""
    spec = fitted.spec
    hist, exog, U, gT, gf = _inputs(spec, n=4, h=24, seed=seeded(8))
    exog[:, 1] *= 300.0
    pred = fitted.lean() if path == "lean" else TorchMeanGrad(fitted)
    T, _, vjp = rollout_mean_vjp(pred, spec, hist, exog, U)
    T_t, gU_ref = _autograd(fitted, spec, hist, exog, U, gT, gf)
    ref = rollout(fitted, spec, hist, exog, U, sample=False, with_var=False)
    assert np.isfinite(T).all()
    # the estimator's torch path agrees with numpy to ~1e-6, the lean twins to
    # rounding
    tol = 1e-9 if path == "lean" else 1e-6
    np.testing.assert_allclose(T, ref.y, rtol=0, atol=tol)
    np.testing.assert_allclose(T, T_t, rtol=0, atol=tol)
    assert _rel_err(vjp(gT, gf), gU_ref) < tol
    assert np.abs(gU_ref).max() > 1e-2  # not vacuous


def test_fitted_control_problem_forward_vjp(fitted):
    frame = _room_frame(40, seed=1)
    spec = fitted.spec
    cp = ControlProblem(
        model=fitted,
        forecast=frame[list(spec.exogenous)].to_numpy()[3:],
        setpoint=SETPOINT[:24],
        bounds=(0.0, 3.0),
        horizon=24,
        blocking=4,
        history=History.from_frame(frame.iloc[:3], spec),
        weights=ControlWeights(smoothness=0.5, guard=10.0),
    )
    ip = cp.to_inverse_problem()
    assert ip.forward_vjp is not None
    # up to 2 kW: past the trained 1.5 kW, short of where the fit runs away
    theta = np.random.default_rng(seeded(12)).uniform(0.0, 2.0, (5, cp.n_params))
    Y, vjp = ip.forward_vjp(theta)
    assert np.isfinite(Y).all()
    # lean mean vs mean_and_grad differ in the last bits (a BLAS product vs an
    # elementwise sum), compounded over the horizon: ~1e-11 here
    np.testing.assert_allclose(Y, cp.forward(theta), rtol=0, atol=1e-9)
    layout = cp.residual_layout()
    for name in ("band", "energy", "smoothness", "guard"):
        assert np.abs(Y[:, layout[name]]).max() > 0, name
    G = np.random.default_rng(seeded(13)).standard_normal(Y.shape)
    tt = torch.tensor(theta, requires_grad=True)
    (cp.torch_forward(tt) * torch.tensor(G)).sum().backward()
    assert _rel_err(vjp(G), tt.grad.numpy()) < 1e-9


# --------------------------------------------------------- the control problem
SETPOINT = np.r_[np.full(8, 17.5), np.full(24, 21.0)]


# A spot price that goes negative for a third of the horizon (BOPTEST's highly
# dynamic profile does): the energy residual switches to P_max - P there.
SPOT_PRICE = 0.1 + 0.2 * np.sin(np.linspace(0.0, 2 * np.pi, 32))


def _problem(spec, weights, *, hi_power=2.0, blocking=4, seed=0, price=0.2):
    model = ToyRoom(spec, "tanh", seed=seed)
    model.hi[spec.n_exogenous : spec.n_features - spec.y_lags] = hi_power
    rng = np.random.default_rng(seed)
    hist = History(
        y=np.full(spec.y_lags, 19.0),
        u=rng.uniform(0, 1, (spec.u_lags, spec.n_controls)),
    )
    fc = np.c_[np.linspace(-2, 6, 40), np.linspace(0, 1, 40)]
    return ControlProblem(
        model=model,
        forecast=fc,
        setpoint=SETPOINT,
        bounds=(0.0, 2.0),
        horizon=32,
        blocking=blocking,
        history=hist,
        weights=weights,
        comfort_band=(-0.5, 0.5),
        price=price,
    )


@pytest.mark.parametrize("price", ["positive", "negative"])
@pytest.mark.parametrize("n_controls", [1, 2])
def test_forward_vjp_equals_autograd_of_torch_forward(n_controls, price):
    spec = _spec(2, 2, n_controls)
    w = ControlWeights(smoothness=0.7, guard=3.0)
    spot = price == "negative"
    cp = _problem(spec, w, hi_power=1.2, price=SPOT_PRICE if spot else 0.2)
    assert (cp.price_path < 0).any() == spot
    rng = np.random.default_rng(seeded(9))
    theta = rng.uniform(0.0, 2.0, (6, cp.n_params))
    theta[0, :3] = 0.0  # P = 0: the energy term's floor
    theta[1, -3:] = 2.0  # P = P_max (one control): the floor at a negative price
    Y, vjp = cp.forward_vjp(theta)
    np.testing.assert_allclose(Y, cp.forward(theta), rtol=1e-12, atol=1e-12)
    layout = cp.residual_layout()
    # every term is active somewhere, so each adjoint is exercised
    for name in ("band", "energy", "smoothness", "guard"):
        assert np.abs(Y[:, layout[name]]).max() > 0, name
    G = rng.standard_normal(Y.shape)
    tt = torch.tensor(theta, requires_grad=True)
    (cp.torch_forward(tt) * torch.tensor(G)).sum().backward()
    dth = vjp(G)
    assert dth.shape == theta.shape
    assert _rel_err(dth, tt.grad.numpy()) < TOL
    # each term alone, so one term's error cannot hide behind another's size
    for name, sl in layout.items():
        Gi = np.zeros_like(G)
        Gi[:, sl] = G[:, sl]
        tt.grad = None
        (cp.torch_forward(tt) * torch.tensor(Gi)).sum().backward()
        assert _rel_err(vjp(Gi), tt.grad.numpy()) < TOL, name


def test_forward_vjp_negative_control_fails():
    spec = _spec(2, 2, 1)
    cp = _problem(spec, ControlWeights(smoothness=0.7, guard=3.0), hi_power=1.2)
    theta = np.random.default_rng(seeded(10)).uniform(0.0, 2.0, (4, cp.n_params))
    yc = spec.n_features - spec.y_lags
    bad_pred = SwappedLags(cp.model, yc, yc + 1)
    Y, vjp = cp.forward_vjp(theta, predictor=bad_pred)
    G = np.random.default_rng(seeded(11)).standard_normal(Y.shape)
    tt = torch.tensor(theta, requires_grad=True)
    (cp.torch_forward(tt) * torch.tensor(G)).sum().backward()
    assert _rel_err(cp.forward_vjp(theta)[1](G), tt.grad.numpy()) < TOL
    assert _rel_err(vjp(G), tt.grad.numpy()) > 1e3 * TOL


def test_forward_vjp_diverged_rows_nan(make_room, history, forecast):
    class Unstable(make_room):
        def mean_and_grad(self, X):
            X = np.asarray(X, dtype=float)
            g = np.zeros_like(X)
            g[:, 0], g[:, 1], g[:, 2], g[:, 3] = self.a, self.b, self.c, 1 - self.a
            return self._mean(X), g

    cp = control_problem(Unstable(b=3.0), history, forecast)
    theta = np.full((3, cp.n_params), 0.05)
    theta[1] = 2.0
    Y, vjp = cp.forward_vjp(theta)
    np.testing.assert_array_equal(Y, cp.forward(theta))
    dth = vjp(np.ones_like(Y))
    assert np.isnan(dth[1]).all()
    assert np.isfinite(dth[[0, 2]]).all()
    ip = cp.to_inverse_problem()
    assert ip.forward_vjp is not None


def test_to_inverse_problem_without_lean_predictor_has_no_vjp(room, history, forecast):
    cp = control_problem(room, history, forecast)
    assert cp.to_inverse_problem().forward_vjp is None
    with pytest.raises(ValueError, match="mean_and_grad"):
        cp.forward_vjp(np.ones((1, cp.n_params)))


@pytest.mark.parametrize("with_innovations", [False, True])
def test_blockwise_range_check_equals_the_step_by_step_guard(
    monkeypatch, with_innovations
):
    """The guard checks the range every ``CHECK_EVERY`` steps and redoes a block
    where a member leaves it: temperatures, features and gradients equal the
    step-by-step guard's (``CHECK_EVERY = 1``), members dying at several steps,
    inside blocks and at none of their boundaries alike."""
    import bayes_ccr.control.adjoint as adjoint

    spec = _spec(2, 2, 1)
    model = ToyRoom(spec, "linear", seed=seeded(6), gain=3.0)
    model.w[-2:] = [-0.01, -0.005]
    hist, exog, U, gT, gf = _inputs(spec, n=8, h=60, seed=seeded(7))
    U[:] = np.linspace(0.01, 2.0, 8)[:, None, None]  # from cool to overheated
    innov = (
        np.random.default_rng(seeded(8)).normal(0.0, 0.05, (8, 60))
        if with_innovations
        else None
    )

    def run(every: int):
        monkeypatch.setattr(adjoint, "CHECK_EVERY", every)
        T, feats, vjp = rollout_mean_vjp(model, spec, hist, exog, U, innovations=innov)
        return T, feats, vjp(gT, gf)

    T, feats, gU = run(adjoint.CHECK_EVERY)
    T1, feats1, gU1 = run(1)
    died = np.isnan(T).argmax(1)[np.isnan(T).any(1)]
    assert len(set(died)) >= 2  # several deaths, at different steps
    assert np.any(died % 8 != 0)  # some inside a block
    assert np.isfinite(T).all(1).sum() >= 2  # and survivors
    for a, b in ((T, T1), (feats, feats1), (gU, gU1)):
        np.testing.assert_allclose(a, b, atol=1e-12, rtol=0)
    np.testing.assert_array_equal(np.isnan(gU), np.isnan(gU1))
