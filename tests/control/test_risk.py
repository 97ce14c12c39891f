"""Scenario rollouts, the chance constraint and CVaR, and the risk-aware decision rule.

The adjoint of every risk term is checked against autograd of the torch path
(negative prices and tracking included). The chance constraint is checked
where it binds: the MAP plan of a linear-Gaussian room, under fresh sampled
rollouts of the same predictive, leaves the band with probability ε at the
constrained steps, to a tolerance derived from the number of scenarios; a
model whose scenarios are shrunk (an overconfident predictive) fails the same
check.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch

from bayes_ccr.control import ControlProblem, ControlWeights, History, plan
from bayes_ccr.control.adjoint import rollout_mean_vjp
from bayes_ccr.control.decisions import (
    choose_draw,
    scenario_fan,
    violation_frequency,
    violation_probability,
)
from bayes_ccr.control.risk import (
    RiskSpec,
    Scenarios,
    check_method,
    prediction_factor,
)
from bayes_ccr.control.rollout import rollout, rollout_torch
from tests.control.conftest import LinearRoom, control_problem
from tests.control.test_adjoint import ToyRoom, _inputs, _rel_err, _spec
from tests.seeds import seeded

TOL = 1e-9


class LeanRoom(LinearRoom):
    """The linear room with its mean's gradient (so forward_vjp exists)."""

    def predict_mean(self, X):
        return self._mean(np.asarray(X, dtype=float))

    def mean_and_grad(self, X):
        X = np.asarray(X, dtype=float)
        g = np.zeros_like(X)
        g[:, 0], g[:, 1], g[:, 2], g[:, 3] = self.a, self.b, self.c, 1 - self.a
        return self._mean(X), g


# ------------------------------------------------------------ innovations
def test_innovations_are_added_before_feedback():
    room = LinearRoom()
    hist = History(y=np.array([19.0]), u=np.array([[0.3]]))
    rng = np.random.default_rng(seeded(1))
    exog = rng.uniform(-5, 5, (3, 10, 1))
    U = rng.uniform(0, 2, (3, 10, 1))
    innov = rng.normal(0, 0.1, (3, 10))
    y = rollout(room, room.spec, hist, exog, U, sample=False, innovations=innov).y
    # by hand: y_t = m(x_t) + innov_t, fed back
    ref = np.empty((3, 10))
    prev_y, prev_u = np.full(3, 19.0), np.full(3, 0.3)
    for t in range(10):
        x = np.c_[exog[:, t, 0], U[:, t, 0], prev_u, prev_y]
        ref[:, t] = room._mean(x) + innov[:, t]
        prev_y, prev_u = ref[:, t], U[:, t, 0]
    np.testing.assert_allclose(y, ref, rtol=0, atol=1e-12)
    yt, _ = rollout_torch(
        room, room.spec, hist, exog, torch.tensor(U), innovations=innov
    )
    np.testing.assert_allclose(yt.numpy(), ref, rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match="innovations must be finite and of shape"):
        rollout(room, room.spec, hist, exog, U, sample=False, innovations=innov[:2])
    with pytest.raises(ValueError, match="innovations go with sample=False"):
        rollout(room, room.spec, hist, exog, U, sample=True, innovations=innov)


def test_adjoint_with_innovations_equals_autograd():
    spec = _spec(2, 3, 1)
    model = ToyRoom(spec, "tanh", seed=seeded(1))
    hist, exog, U, gT, gf = _inputs(spec, n=5, h=30, seed=seeded(2))
    innov = np.random.default_rng(seeded(3)).normal(0, 0.2, (5, 30))
    T, _, vjp = rollout_mean_vjp(model, spec, hist, exog, U, innovations=innov)
    ref = rollout(model, spec, hist, exog, U, sample=False, innovations=innov)
    np.testing.assert_array_equal(T, ref.y)
    Ut = torch.tensor(U, requires_grad=True)
    Tt, _, ft = rollout_torch(
        model, spec, hist, exog, Ut, return_features=True, innovations=innov
    )
    ((Tt * torch.tensor(gT)).sum() + (ft * torch.tensor(gf)).sum()).backward()
    assert _rel_err(vjp(gT, gf), Ut.grad.numpy()) < TOL
    # the innovations matter: without them the path differs
    assert np.abs(T - rollout_mean_vjp(model, spec, hist, exog, U)[0]).max() > 0.05


# --------------------------------------------------------------- the spec
@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"epsilon": 0.0}, r"epsilon must lie in \(0, 1\)"),
        ({"epsilon": 1.0}, r"epsilon must lie in \(0, 1\)"),
        ({"epsilon": -0.1}, r"epsilon must lie in \(0, 1\)"),
        ({"epsilon": float("nan")}, r"epsilon must lie in \(0, 1\)"),
        ({"alpha": 1.2}, r"alpha must lie in \(0, 1\)"),
        ({"n_scenarios": 3}, "n_scenarios must be an integer >= 4"),
        ({"objective": "var"}, "risk objective must be one of chance, cvar"),
        ({"lead_steps": 0}, "lead_steps must be an integer >= 1 or None"),
        ({"softness": 0.0}, "softness must be positive"),
    ],
)
def test_bad_risk_spec(kw, match):
    with pytest.raises(ValueError, match=match):
        RiskSpec(**kw)


def _risk_problem(spec, risk, *, price=0.2, tracking_weights=None, n_paths=3, seed=0):
    model = ToyRoom(spec, "tanh", seed=seed)
    model.hi[spec.n_exogenous : spec.n_features - spec.y_lags] = 1.2
    rng = np.random.default_rng(seed)
    hist = History(
        y=np.full(spec.y_lags, 19.0),
        u=rng.uniform(0, 1, (spec.u_lags, spec.n_controls)),
    )
    base = np.c_[np.linspace(-2, 6, 40), np.linspace(0, 1, 40)]
    paths = base[None] + rng.normal(0, 0.5, (n_paths, 40, 2))
    return ControlProblem(
        model=model,
        forecast=paths,
        setpoint=np.r_[np.full(8, 17.5), np.full(24, 21.0)],
        bounds=(0.0, 2.0),
        horizon=32,
        blocking=4,
        history=hist,
        weights=tracking_weights or ControlWeights(smoothness=0.7, guard=3.0),
        comfort_band=(-0.5, 0.5),
        price=price,
        risk=risk,
    )


def test_layout_noise_and_observations_agree():
    spec = _spec(2, 2, 1)
    chance = _risk_problem(spec, RiskSpec(n_scenarios=6, lead_steps=10))
    lay = chance.residual_layout()
    assert "temperature" not in lay
    assert lay["risk_lower"].stop - lay["risk_lower"].start == 10
    assert "band" in lay  # the mean path's band stays, alone after L
    theta = np.full((2, chance.n_params), 0.7)
    y = chance.forward(theta)
    n_obs = max(s.stop for s in lay.values())
    assert y.shape == (2, n_obs)
    assert chance.observations().shape == chance.noise_std().shape == (n_obs,)
    np.testing.assert_array_equal(chance.noise_std()[lay["risk_upper"]], 0.02)
    kept = _risk_problem(spec, RiskSpec(n_scenarios=6, tracking=True))
    assert "temperature" in kept.residual_layout()
    cvar = _risk_problem(spec, RiskSpec(objective="cvar", n_scenarios=6))
    sl = cvar.residual_layout()["risk_cvar"]
    assert sl.stop - sl.start == 1


@pytest.mark.parametrize("objective", ["chance", "cvar"])
@pytest.mark.parametrize("tracking", [False, True])
@pytest.mark.parametrize("price", ["positive", "negative"])
def test_risk_forward_vjp_equals_autograd(objective, tracking, price):
    spec = _spec(2, 2, 1)
    prices = 0.1 + 0.2 * np.sin(np.linspace(0.0, 2 * np.pi, 32))
    risk = RiskSpec(
        objective=objective,
        n_scenarios=7,
        tracking=tracking,
        alpha=0.7,
        lead_steps=20,
        seed=seeded(4),
        sensor_noise_std=0.05,
    )
    cp = _risk_problem(spec, risk, price=prices if price == "negative" else 0.2)
    rng = np.random.default_rng(seeded(5))
    theta = rng.uniform(0.0, 2.0, (5, cp.n_params))
    theta[0, :3] = 0.0
    Y, vjp = cp.forward_vjp(theta)
    np.testing.assert_allclose(Y, cp.forward(theta), rtol=1e-12, atol=1e-12)
    tt = torch.tensor(theta, requires_grad=True)
    Yt = cp.torch_forward(tt)
    # torch floors sqrt at 1e-12 inside (CVaR), numpy at the clip: ~1e-6 apart at 0
    np.testing.assert_allclose(Yt.detach().numpy(), Y, rtol=0, atol=2e-6)
    lay = cp.residual_layout()
    risk_rows = [s for n, s in lay.items() if n.startswith("risk")]
    active = np.concatenate([Y[:, s] for s in risk_rows], 1)
    assert np.abs(active).max() > 0  # the risk term is exercised
    G = rng.standard_normal(Y.shape)
    (Yt * torch.tensor(G)).sum().backward()
    assert _rel_err(vjp(G), tt.grad.numpy()) < 1e-8
    # the risk rows alone, so their adjoint cannot hide behind the others
    Gi = np.zeros_like(G)
    for s in risk_rows:
        Gi[:, s] = G[:, s]
    tt.grad = None
    (cp.torch_forward(tt) * torch.tensor(Gi)).sum().backward()
    ref = tt.grad.numpy()
    assert np.abs(ref).max() > 1e-6
    assert _rel_err(vjp(Gi), ref) < 1e-8


def test_scenarios_cycle_the_forecast_paths_and_stay_fixed():
    spec = _spec(2, 2, 1)
    cp = _risk_problem(spec, RiskSpec(n_scenarios=7, seed=seeded(6)), n_paths=3)
    sc = cp.scenarios()
    assert isinstance(sc, Scenarios)
    assert sc.n == 7
    counts = np.bincount(sc.paths, minlength=3)
    assert counts.min() >= 2  # every path before any thrice
    np.testing.assert_array_equal(sc.exog, cp.forecast[sc.paths, :32])
    assert cp.scenarios() is sc  # drawn once: every forward sees the same
    theta = np.full((1, cp.n_params), 0.5)
    np.testing.assert_array_equal(cp.forward(theta), cp.forward(theta))
    other = dataclasses.replace(cp, risk=cp.risk.reseeded(seeded(6) + 1))
    assert np.abs(other.forward(theta) - cp.forward(theta)).max() > 0


def test_prediction_factor_is_the_t_bound():
    from scipy import stats

    assert prediction_factor(0.05, 10**6) == pytest.approx(1.6449, abs=1e-3)
    k16 = prediction_factor(0.05, 16)
    assert k16 == pytest.approx(
        -stats.t.ppf(0.05, 15) * math.sqrt(1 + 1 / 16), rel=1e-12
    )
    # Monte Carlo: P(new < mean - k sd) over many sets of 16 Gaussian draws
    rng = np.random.default_rng(seeded(7))
    x = rng.standard_normal((40000, 17))
    mu, sd = x[:, :16].mean(1), x[:, :16].std(1, ddof=1)
    p = float((x[:, 16] < mu - k16 * sd).mean())
    assert abs(p - 0.05) < 4 * math.sqrt(0.05 * 0.95 / 40000)
    # negative control: the plain Gaussian quantile overshoots ε at S = 16
    p_plain = float((x[:, 16] < mu - 1.6449 * sd).mean())
    assert p_plain - 0.05 > 4 * math.sqrt(0.05 * 0.95 / 40000)


# ----------------------------------------------- the chance constraint binds
def _binding_problem(seed: int, *, eps: float, shrink: float = 1.0):
    # A leaky room (20 % of the gap to outside lost per step): each step's
    # temperature costs energy, so the constraint binds at every step.
    room = LeanRoom(a=0.2, noise_std=0.1)
    room.hi = np.array([25.0, 3.0, 3.0, 25.0])
    hist = History(y=np.array([20.3]), u=np.array([[1.2]]))
    fc = np.full((16, 1), 15.0)
    cp = ControlProblem(
        model=room,
        forecast=fc,
        setpoint=20.5,
        bounds=(0.0, 3.0),
        horizon=16,
        comfort_band=(-0.5, 2.5),
        price=0.3,
        weights=ControlWeights(energy=30.0),
        history=hist,
        risk=RiskSpec(epsilon=eps, n_scenarios=48, lead_steps=None, seed=seed),
    )
    if shrink != 1.0:  # an overconfident predictive: scenarios too narrow
        sc = cp.scenarios()
        cp._cache["scenarios"] = dataclasses.replace(
            sc, innovations=shrink * sc.innovations, scale=shrink * sc.scale
        )
    return cp, room, hist, fc


def _map(cp, *, tol=1e-6, max_iter=500):
    """The bounded-space MAP by projected, damped Newton steps on the numpy adjoint.

    A tight solve: the check is of the objective, not of an optimiser's
    defaults. L-BFGS-B (from 1.5 kW, as this test had it) does not get there:
    over base seeds 0-9 none of the 160 solves of this test reached a
    projected gradient below 0.18 (median 1.4 of the unshrunk); all 80 shrunk
    ones and 20 of the 80 others (all four sets of base seed 5 at ε = 0.2
    among them) stopped in the line search at the chance wall's edge, a flat
    plan with no hinge active (gradient 2.25, the energy's, at every step;
    realised 0.05-0.12 for ε = 0.2): the hinge wall (curvature 1/softness²)
    meets the linear energy term. Here the Hessian is exact where
    it matters, J^T J of every row but the energy's (a residual sqrt(w P):
    ½ r² is linear in P, its Hessian 0), with a Levenberg damping μ adapted
    to the steps accepted. The lower control bound is raised by 1e-8 kW:
    at P = 0 exactly the energy row's derivative is 0 (the adjoint's sqrt
    floor, d sqrt(P + 1e-12)), which would hide the energy gradient from
    the bound test. The solve must converge (projected gradient < ``tol``)
    or the test fails.

    Returns the block controls (n_params,).
    """
    d, sd = cp.observations(), cp.noise_std()
    lo, hi = (float(b[0]) for b in cp.control_bounds)
    lo += 1e-8
    n, m = cp.n_params, d.size
    curved = np.ones(m, dtype=bool)
    curved[cp.residual_layout()["energy"]] = False

    def value(x):
        r = (cp.forward(x[None])[0] - d) / sd
        return 0.5 * float(r @ r)

    def value_grad_hess(x):
        Y, vjp = cp.forward_vjp(np.repeat(x[None], m, axis=0))
        r = (Y[0] - d) / sd
        J = vjp(np.eye(m)) / sd[:, None]  # row i: d r_i / d theta
        return 0.5 * float(r @ r), J.T @ r, J[curved].T @ J[curved]

    x, mu = np.full(n, 0.5 * (lo + hi)), 1.0
    f, g, H = value_grad_hess(x)
    for _ in range(max_iter):
        held = ((x <= lo) & (g > 0)) | ((x >= hi) & (g < 0))
        pg = float(np.abs(np.where(held, 0.0, g)).max())
        if pg < tol:
            return x
        free = ~held
        step = np.zeros(n)
        while mu < 1e12:
            A = H[np.ix_(free, free)] + mu * np.eye(int(free.sum()))
            step[free] = -np.linalg.solve(A, g[free])
            xn = np.clip(x + step, lo, hi)
            fn = value(xn)
            if fn <= f + 1e-4 * float(g @ (xn - x)) and fn <= f:
                mu = max(mu / 4.0, 1e-12)
                break
            mu *= 4.0
        else:
            break
        x = xn
        f, g, H = value_grad_hess(x)
    raise AssertionError(f"the MAP solve did not converge: projected gradient {pg}")


def _binding_steps(cp, theta):
    """Steps where the plan's chance constraint binds, read from the plan itself:
    its hinge rows are positive there (the soft constraint's mode sits just past
    the wall, by softness² × the multiplier), zero where the bound is slack."""
    Y = cp.forward(theta[None])[0]
    lay = cp.residual_layout()
    return (Y[lay["risk_lower"]] > 0) | (Y[lay["risk_upper"]] > 0)


def _realised(cp, room, hist, fc, u, seed):
    T = rollout(
        room,
        room.spec,
        hist,
        fc,
        np.broadcast_to(u, (20000, *u.shape)),
        sample=True,
        seed=seed,
    ).y
    lo, hi = cp.band_path
    return violation_probability(T, lo, hi)


@pytest.mark.parametrize("eps", [0.05, 0.2])
def test_chance_constraint_binds_at_epsilon(eps):
    """The MAP plan's violation probability under the true predictive is ε
    where its constraint binds.

    Where it binds (read from the plan's own hinge rows, never from the
    outcome: in the interior of the horizon, as heat costs and the room
    cools; not near its end, where heating a step ahead is cheaper and the
    last control sits at 0), the t-prediction bound makes P(outside) = ε on
    average over scenario sets. For one set of S scenarios the realised
    probability at a step varies by about φ(z_ε) sqrt((1 + z²/2)/S); R
    independent sets average that down, the 20,000 fresh rollouts add a
    binomial error. Tolerance: 4 of those standard errors together (each set
    counted as one draw whatever its number of binding steps, though its
    steps average some of it out). Negative control: scenarios shrunk to a
    tenth of the model's spread (an overconfident predictive) leave the band
    far more often at their own binding steps.
    """
    from scipy import stats

    R, S = 4, 48
    z = stats.norm.ppf(1 - eps)
    sd_set = stats.norm.pdf(z) * math.sqrt((1 + z * z / 2) / S)
    tol = 4 * math.sqrt(sd_set**2 / R + eps * (1 - eps) / (20000 * R))
    means, shrunk = [], []
    for r in range(R):
        cp, room, hist, fc = _binding_problem(seeded(100 + r), eps=eps)
        theta = _map(cp)
        binds = _binding_steps(cp, theta)
        assert binds.sum() >= cp.horizon // 2, binds  # the check has steps to see
        real = _realised(cp, room, hist, fc, cp.expand(theta)[0], seeded(200 + r))
        means.append(real[binds].mean())
        # the same problem on shrunk scenarios: overconfident
        cq, *_ = _binding_problem(seeded(100 + r), eps=eps, shrink=0.1)
        tq = _map(cq)
        bq = _binding_steps(cq, tq)
        assert bq.sum() >= cq.horizon // 2, bq
        real_q = _realised(cq, room, hist, fc, cq.expand(tq)[0], seeded(300 + r))
        shrunk.append(real_q[bq].mean())
    assert abs(np.mean(means) - eps) < tol, (means, tol)
    assert np.mean(shrunk) - eps > tol, (shrunk, tol)


@pytest.mark.parametrize("eps", [0.05, 0.2])
def test_binding_problem_map_sits_on_the_chance_wall(eps):
    """The binding test's premise, on its own: the MAP solve converges (``_map``
    raises otherwise), the constraint binds at every step but the last two
    (the second-to-last control heats the last step more cheaply than the
    last: 0.8 b + c = 0.7 against b = 0.5 per kW, so that step may be slack),
    and the plan promises ε where it binds, less where it does not. Negative
    control: the flat plan at the wall's edge (where L-BFGS-B stopped) fails."""
    from bayes_ccr.control.decisions import promised_probability

    cp, *_ = _binding_problem(seeded(100), eps=eps)
    sc = cp.scenarios()

    def on_the_wall(theta):
        binds = _binding_steps(cp, theta)
        u = np.broadcast_to(cp.expand(theta)[0], (sc.n, cp.horizon, 1))
        T = rollout(
            cp.model,
            cp.spec,
            cp.hist,
            sc.exog,
            u,
            sample=False,
            with_var=False,
            innovations=sc.innovations,
        ).y
        p_lo, p_hi = promised_probability(T, *cp.band_path, cp.risk)
        p = p_lo + p_hi
        # the hinges overshoot the wall by softness² x the multiplier (< 0.002
        # K measured, against a scenario spread of 0.1-0.17 K): within 0.01
        return bool(
            binds[: cp.horizon - 2].all()
            and np.all(np.abs(p[binds] - eps) < 0.01)
            and np.all(p[~binds] < eps)
        )

    assert on_the_wall(_map(cp))
    lo, hi = 0.0, 3.0  # the flat plan whose tightest step just meets the wall
    for _ in range(50):
        mid = 0.5 * (lo + hi)
        lo, hi = (
            (lo, mid)
            if not _binding_steps(cp, np.full(cp.n_params, mid)).any()
            else (mid, hi)
        )
    assert not on_the_wall(np.full(cp.n_params, hi))


# ------------------------------------------------------- decision rules
def test_risk_decision_rule_applies_a_feasible_draw():
    spec = _spec(2, 2, 1)
    risk = RiskSpec(n_scenarios=8, seed=seeded(8), lead_steps=12)
    cp = dataclasses.replace(
        _risk_problem(spec, risk, tracking_weights=ControlWeights(energy=20.0)),
        decision="risk",
    )
    p = plan(cp, "esmda", seed=seeded(9), n_members=40)
    assert p.chosen is not None
    np.testing.assert_array_equal(p.first_control(), p.controls[p.chosen, 0])
    np.testing.assert_array_equal(p.control_at(3), p.controls[p.chosen, 3])
    info = p.decision_info
    assert info["n_candidates"] == 40
    if info["n_feasible"]:
        assert info["max_hinge_k"] == 0.0
    d = p.to_dict()
    assert d["decision"] == "risk"
    assert d["risk"]["epsilon"] == 0.05
    # the median rule still works on the same plan
    np.testing.assert_allclose(
        p.first_control("median"), np.median(p.controls[:, 0], axis=0)
    )
    # chosen again by hand: the same draw on the same fresh scenarios
    flat = p.posterior.draws.reshape(-1, cp.n_params)
    idx, _ = choose_draw(cp, flat, seed=seeded(10))
    assert 0 <= idx < len(flat)


@pytest.mark.parametrize(
    ("decision", "match"),
    [
        ("risk", "decision 'risk' needs a risk term"),
        ("mode", "decision must be one of"),
    ],
)
def test_risk_rule_needs_a_risk_term(room, history, forecast, decision, match):
    with pytest.raises(ValueError, match=match):
        control_problem(
            room, history, forecast, horizon=16, blocking=None, decision=decision
        )


def test_method_that_cannot_honour_a_chance_constraint_is_refused():
    risk = RiskSpec()
    with pytest.raises(ValueError, match="cannot be honoured by laplace"):
        check_method("laplace", {"correction": None}, risk)
    check_method("laplace", {}, risk)  # the IMH correction targets the posterior
    check_method("lm_ies", {}, risk)
    check_method("laplace", {"correction": None}, None)  # no risk term, no refusal
    from bayes_ccr.control.mpc import MPCSettings

    with pytest.raises(ValueError, match="cannot be honoured"):
        MPCSettings(method="laplace", method_settings={"correction": None}, risk=risk)
    with pytest.raises(ValueError, match="summary 'risk' needs a risk term"):
        MPCSettings(summary="risk")


def test_scenario_fan_shapes():
    spec = _spec(2, 2, 1)
    cp = _risk_problem(spec, RiskSpec(n_scenarios=6, seed=seeded(11)))
    p = plan(cp, "esmda", seed=seeded(12), n_members=20)
    fan = scenario_fan(p)
    assert fan["weather"].shape == (6, 32, 2)
    assert fan["temperature"].shape == (6, 32)
    assert fan["violation"].shape == (32,)
    plain = dataclasses.replace(cp, risk=None)
    fan2 = scenario_fan(plan(plain, "esmda", seed=1, n_members=20), n_scenarios=5)
    assert fan2["temperature"].shape == (5, 32)


# ------------------------------------------------------- the room's record
def test_violation_frequency_and_its_tolerance():
    rng = np.random.default_rng(seeded(13))
    n = 4000
    lo, hi = np.zeros(n), np.full(n, 10.0)
    v = rng.random(n) < 0.05
    room = np.where(v, -1.0, 5.0)
    out = violation_frequency(room, lo, hi, 0.05)
    assert out["frequency"] == pytest.approx(v.mean())
    assert abs(out["rho1"]) < 4 / math.sqrt(n)
    assert out["n_eff"] == pytest.approx(n, rel=0.2)
    assert out["calibrated"] == 1.0
    # runs of 8 equal steps: fewer independent steps, a wider tolerance
    runs = np.repeat(rng.random(n // 8) < 0.05, 8)
    out8 = violation_frequency(np.where(runs, -1.0, 5.0), lo, hi, 0.05)
    assert out8["n_eff"] < n / 4
    assert out8["tolerance"] >= out["tolerance"]
    # negative control: a controller that leaves the band 3 times as often
    bad = np.where(rng.random(n) < 0.15, -1.0, 5.0)
    assert violation_frequency(bad, lo, hi, 0.05)["calibrated"] == 0.0


# ---------------------------------------- the online correction from past errors
def _assert_chance_adjoint(cp, theta, Y, vjp):
    """Torch forward equals numpy's, and the chance rows' vjp equals autograd."""
    lay = cp.residual_layout()
    tt = torch.tensor(theta, requires_grad=True)
    Yt = cp.torch_forward(tt)
    np.testing.assert_allclose(Yt.detach().numpy(), Y, rtol=0, atol=1e-9)
    G = np.zeros_like(Y)
    G[:, lay["risk_lower"]] = 1.0
    G[:, lay["risk_upper"]] = -0.5
    (Yt * torch.tensor(G)).sum().backward()
    ref = tt.grad.numpy()
    assert np.abs(ref).max() > 1e-6
    assert _rel_err(vjp(G), ref) < 1e-8


def test_corrected_chance_rows_shift_the_bound_and_keep_their_adjoint():
    spec = _spec(2, 2, 1)
    risk = RiskSpec(n_scenarios=7, lead_steps=6, seed=seeded(4), sensor_noise_std=0.05)
    bias = np.linspace(-0.3, 0.2, 6)
    extra = np.linspace(0.0, 0.05, 6)
    cp = _risk_problem(spec, risk.corrected(bias, extra))
    plain = _risk_problem(spec, risk)
    theta = np.random.default_rng(seeded(5)).uniform(0.0, 2.0, (5, cp.n_params))
    lay = cp.residual_layout()
    Y, vjp = cp.forward_vjp(theta)
    Y0 = plain.forward(theta)
    assert not np.allclose(Y[:, lay["risk_lower"]], Y0[:, lay["risk_lower"]])
    np.testing.assert_array_equal(Y[:, lay["band"]], Y0[:, lay["band"]])
    _assert_chance_adjoint(cp, theta, Y, vjp)
    # a zero correction is no correction
    zero = _risk_problem(spec, risk.corrected(np.zeros(6), np.zeros(6)))
    np.testing.assert_array_equal(zero.forward(theta), Y0)


def test_corrected_bound_by_hand():
    from bayes_ccr.control.risk import risk_residuals

    spec = _spec(2, 2, 1)
    bias, extra = np.array([0.4, -0.2, 0.1]), np.array([0.01, 0.0, 0.09])
    risk = RiskSpec(n_scenarios=5, lead_steps=3, epsilon=0.1).corrected(bias, extra)
    cp = _risk_problem(spec, risk)
    T = np.random.default_rng(seeded(9)).normal(0.0, 0.3, (2, 5, 32))
    r = risk_residuals(cp, T)
    k = prediction_factor(0.1, 5)
    mu, sd = T[..., :3].mean(1), T[..., :3].std(1, ddof=1)
    q_lo = mu + bias - k * np.sqrt(sd**2 + extra + 1e-12)
    q_hi = mu + bias + k * np.sqrt(sd**2 + extra + 1e-12)
    lo, hi = cp.band_path
    np.testing.assert_allclose(r[:, :3], np.maximum(lo[:3] - q_lo, 0), atol=1e-12)
    np.testing.assert_allclose(r[:, 3:], np.maximum(q_hi - hi[:3], 0), atol=1e-12)


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"lead_bias": (0.1,)}, "come together"),
        ({"lead_bias": (0.1,), "lead_extra_var": (0.1, 0.2)}, "come together"),
        ({"lead_bias": (np.nan,), "lead_extra_var": (0.1,)}, "finite 1-d"),
        ({"lead_bias": (0.0,), "lead_extra_var": (-0.1,)}, "must be >= 0"),
        ({"calibration_window": 1}, "calibration_window must be an integer >= 2"),
        ({"calibrate": 1}, "calibrate must be True or False"),
    ],
)
def test_bad_correction(kw, match):
    with pytest.raises(ValueError, match=match):
        RiskSpec(**kw)


def _calibrator_errors(bias, sd, *, n_plans, L, seed):
    """Plans every L steps (each measured step used once): errors ~ N(bias, sd²)."""
    from bayes_ccr.control.decisions import LeadErrorCalibration

    cal = LeadErrorCalibration(L, window=n_plans)
    rng = np.random.default_rng(seed)
    for i in range(n_plans):
        k = i * L
        y = rng.normal(20.0, 1.0, L)
        e = rng.normal(bias, sd)
        cal.record_moments(k, y - e, np.full(L, 0.04))
        for t in range(L):
            cal.observe(k + t + 1, y[t])
    return cal, n_plans * L


def test_lead_error_calibration_recovers_bias_and_excess_spread():
    from tests.tolerance import z_crit

    L, n = 4, 400
    bias = np.array([-0.1, -0.25, -0.4, -0.6])
    sd = np.array([0.2, 0.3, 0.4, 0.5])  # wider than the predicted 0.2
    cal, k_end = _calibrator_errors(bias, sd, n_plans=n, L=L, seed=seeded(11))
    b, extra, cnt = cal.correction(k_end)
    assert (cnt == n).all()
    z = z_crit(2 * L)
    assert np.all(np.abs(b - bias) <= z * sd / math.sqrt(n))
    want = sd**2 * (1 + 1 / n) - 0.04
    se_var = sd**2 * math.sqrt(2 / (n - 1))
    assert np.all(np.abs(extra - np.maximum(want, 0)) <= z * se_var)
    # negative control: the uncorrected constraint (bias 0) fails the same check
    assert np.all(np.abs(0.0 - b) > z * sd / math.sqrt(n))
    # a model whose scenarios were right needs (about) no correction
    cal0, k0 = _calibrator_errors(
        np.zeros(L), np.full(L, 0.2), n_plans=n, L=L, seed=seeded(12)
    )
    b0, extra0, _ = cal0.correction(k0)
    assert np.all(np.abs(b0) <= z * 0.2 / math.sqrt(n))
    assert np.all(extra0 <= z * 0.04 * math.sqrt(2 / (n - 1)))


def test_lead_error_calibration_uses_only_past_measurements():
    from bayes_ccr.control.decisions import LeadErrorCalibration

    cal = LeadErrorCalibration(2, window=10, min_plans=2)
    cal.record_moments(0, [20.0, 20.0], [0.01, 0.01])
    cal.record_moments(1, [20.0, 20.0], [0.01, 0.01])
    for k, y in ((1, 21.0), (2, 19.0), (3, 23.0)):
        cal.observe(k, y)
    # a plan made at step 2 has seen leads 1 of both plans, lead 2 of the first
    b, extra, n = cal.correction(2)
    np.testing.assert_array_equal(n, [2, 1])
    np.testing.assert_allclose(b, [0.0, 0.0])  # one error is too few at lead 2
    np.testing.assert_allclose(extra[0], 2.0 * 1.5 - 0.01)  # var (1 + 1/2) - v
    b, _, n = cal.correction(3)
    np.testing.assert_array_equal(n, [2, 2])
    np.testing.assert_allclose(b, [0.0, 1.0])
    with pytest.raises(ValueError, match="min_plans"):
        LeadErrorCalibration(2, window=10, min_plans=1)
    # fewer errors than min_plans: no correction
    few = LeadErrorCalibration(2, window=10, min_plans=4)
    few.record_moments(0, [20.0, 20.0], [0.01, 0.01])
    few.observe(1, 25.0)
    np.testing.assert_array_equal(few.correction(5)[0], [0.0, 0.0])
    with pytest.raises(ValueError, match="shape"):
        few.record_moments(2, [20.0], [0.01])
    assert LeadErrorCalibration.for_risk(RiskSpec(calibrate=False), 16) is None
    assert LeadErrorCalibration.for_risk(RiskSpec(objective="cvar"), 16) is None
    assert LeadErrorCalibration.for_risk(RiskSpec(lead_steps=8), 4).lead_steps == 4


def test_promised_probability_is_epsilon_on_the_bound():
    from bayes_ccr.control.decisions import promised_probability

    rng = np.random.default_rng(seeded(13))
    T = rng.normal(20.0, 0.4, (12, 5))
    risk = RiskSpec(n_scenarios=12, epsilon=0.05, sensor_noise_std=0.1).corrected(
        np.full(5, -0.2), np.full(5, 0.03)
    )
    k = prediction_factor(0.05, 12)
    mu = T.mean(0) - 0.2
    sd = np.sqrt(T.var(0, ddof=1) - 0.01 + 0.03)
    p_lo, p_hi = promised_probability(T, mu - k * sd, mu + k * sd, risk)
    np.testing.assert_allclose(p_lo, 0.05, atol=1e-9)
    np.testing.assert_allclose(p_hi, 0.05, atol=1e-9)
    # negative control: without the correction the same bounds promise otherwise
    q_lo, _ = promised_probability(
        T, mu - k * sd, mu + k * sd, RiskSpec(n_scenarios=12)
    )
    assert np.all(np.abs(q_lo - 0.05) > 0.01)


# ---------------------------------------------- distribution-free correction
def test_margins_enter_the_bound_and_keep_their_adjoint():
    from bayes_ccr.control.risk import risk_residuals

    spec = _spec(2, 2, 1)
    bias, extra = np.array([0.4, -0.2, 0.1]), np.array([0.01, 0.0, 0.09])
    k_lo, k_hi = np.array([1.5, 2.0, 0.7]), np.array([-0.3, 1.1, 2.5])
    risk = RiskSpec(
        n_scenarios=5, lead_steps=3, epsilon=0.1, sensor_noise_std=0.1
    ).corrected(bias, extra)
    cp = _risk_problem(spec, risk.with_margins(k_lo, k_hi))
    T = np.random.default_rng(seeded(9)).normal(0.0, 0.3, (2, 5, 32))
    r = risk_residuals(cp, T)
    # the margins replace k_eps, and the sensor's variance stays in (module doc)
    mu, sd = T[..., :3].mean(1), T[..., :3].std(1, ddof=1)
    q_lo = mu + bias - k_lo * np.sqrt(sd**2 + extra + 1e-12)
    q_hi = mu + bias + k_hi * np.sqrt(sd**2 + extra + 1e-12)
    lo, hi = cp.band_path
    np.testing.assert_allclose(r[:, :3], np.maximum(lo[:3] - q_lo, 0), atol=1e-12)
    np.testing.assert_allclose(r[:, 3:], np.maximum(q_hi - hi[:3], 0), atol=1e-12)
    # negative control: without margins the same rows differ
    assert not np.allclose(r, risk_residuals(_risk_problem(spec, risk), T))
    # the adjoint, against autograd
    big = RiskSpec(n_scenarios=7, lead_steps=6, seed=seeded(4)).corrected(
        np.linspace(-0.3, 0.2, 6), np.linspace(0.0, 0.05, 6)
    )
    cp = _risk_problem(
        spec, big.with_margins(np.linspace(0.5, 3.0, 6), np.linspace(3.0, -0.5, 6))
    )
    theta = np.random.default_rng(seeded(5)).uniform(0.0, 2.0, (5, cp.n_params))
    Y, vjp = cp.forward_vjp(theta)
    _assert_chance_adjoint(cp, theta, Y, vjp)


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"calibration": "student"}, "calibration must be one of"),
        (
            {"lead_bias": (0.0,), "lead_extra_var": (0.0,), "lead_k_lower": (1.0,)},
            "lead_k_lower and lead_k_upper come together",
        ),
        (
            {"lead_k_lower": (1.0,), "lead_k_upper": (1.0,)},
            "with lead_bias and lead_extra_var",
        ),
        (
            {
                "lead_bias": (0.0,),
                "lead_extra_var": (0.0,),
                "lead_k_lower": (np.inf,),
                "lead_k_upper": (1.0,),
            },
            "lead_k_lower must be a finite 1-d",
        ),
    ],
)
def test_bad_margins(kw, match):
    with pytest.raises(ValueError, match=match):
        RiskSpec(**kw)


def _heavy_tailed_stream(method, eps, *, seed, n_plans=400, L=8, window=24):
    """A closed loop's error stream, plans every L steps, Student-t(3) errors.

    The scenarios predict sd 0.2 at every lead; the room is biased and wider
    by lead (0.1-0.6 K, 1-2.5x) with t(3) tails. Each plan's bound at every
    lead is the calibrator's: ``method`` "conformal" its margins, "gaussian"
    its Gaussian correction with the Student-t factor of 12 scenarios (what
    the loop used before). Counted only where the margins are in force.
    Returns (too-cold indicators, the promised probability of each).
    """
    from bayes_ccr.control.decisions import LeadErrorCalibration, conformal_rank

    rng = np.random.default_rng(seed)
    cal = LeadErrorCalibration(L, window=window, method="conformal", epsilon=eps)
    k_eps = prediction_factor(eps, 12)
    bias, scale = np.linspace(-0.1, -0.6, L), np.linspace(1.0, 2.5, L)
    viol, prom = [], []
    for i in range(n_plans):
        k = i * L
        mu, v = rng.normal(20.0, 1.0, L), np.full(L, 0.04)
        b, x, _ = cal.correction(k)
        m = cal.margins(k)
        y = mu + bias + 0.2 * scale * rng.standard_t(3, L)
        if m is not None:
            c_lo = m[0] if method == "conformal" else -k_eps
            viol.append(y < mu + b + c_lo * np.sqrt(v + x))
            p = conformal_rank(eps, m[2]) / (m[2] + 1) if method == "conformal" else eps
            prom.append(np.full(L, p))
        cal.record_moments(k, mu, v)
        for t in range(L):
            cal.observe(k + t + 1, y[t])
    return np.concatenate(viol), np.concatenate(prom)


def test_conformal_margins_cover_heavy_tailed_errors_at_every_epsilon():
    """Realised too-cold frequency = the promise j/(n+1) <= eps, each eps, within
    the binomial tolerance (conservative here: a margin and the errors it is
    later scored on are negatively correlated); the Gaussian-shape correction
    on the same stream fails the same check (negative control)."""
    from tests.tolerance import z_crit

    eps_all = (0.01, 0.05, 0.2)
    z = z_crit(len(eps_all))

    def check(method):
        ok = []
        for i, eps in enumerate(eps_all):
            v, p = _heavy_tailed_stream(method, eps, seed=seeded(40 + i))
            pm = float(p.mean())
            assert v.size >= 2000
            assert pm <= eps + 1e-12
            ok.append(abs(v.mean() - pm) <= z * math.sqrt(pm * (1 - pm) / v.size))
        return ok

    assert all(check("conformal"))
    assert not all(check("gaussian"))


def test_conformal_margin_sees_no_future_error():
    from bayes_ccr.control.decisions import LeadErrorCalibration

    L = 4
    rng = np.random.default_rng(seeded(41))
    cal = LeadErrorCalibration(L, window=24, method="conformal", epsilon=0.2)
    for i in range(10):
        cal.record_moments(i * L, np.full(L, 20.0), np.full(L, 0.04))
        for t in range(1, L + 1):
            cal.observe(i * L + t, 20.0 + rng.standard_t(3))
    k = 9 * L + 2  # plan 9's leads 3 and 4 are not measured yet
    before = cal.margins(k)
    assert before is not None
    z_before = cal.scores(k)
    # the future (steps after k) changes wildly, and a later plan is recorded
    for step in (k + 1, k + 2):
        cal.observe(step, 1e3)
    cal.record_moments(k + 1, np.full(L, -50.0), np.full(L, 0.04))
    cal.observe(k + 3, -1e3)
    assert cal.margins(k) == before
    np.testing.assert_array_equal(cal.scores(k), z_before)
    # ... while the same errors, once in the past, do change it (the test can fail)
    assert cal.margins(k + 3) != before
    # a diverged prediction gives no score (and no non-finite margin)
    for t in range(1, L + 1):
        cal.observe(10 * L + t, 20.0)
    n0 = cal.scores(11 * L).size
    cal.record_moments(10 * L, np.full(L, np.nan), np.full(L, 0.04))
    assert cal.scores(11 * L).size == n0
    assert np.isfinite(cal.margins(11 * L)[:2]).all()


def test_conformal_waits_for_enough_errors_and_falls_back():
    from bayes_ccr.control.decisions import LeadErrorCalibration, conformal_rank

    assert [conformal_rank(e, n) for e, n in ((0.01, 98), (0.01, 99))] == [0, 1]
    assert [conformal_rank(e, n) for e, n in ((0.05, 18), (0.05, 19))] == [0, 1]
    assert [conformal_rank(e, n) for e, n in ((0.2, 3), (0.2, 4))] == [0, 1]
    L = 8
    cal = LeadErrorCalibration(L, window=24, method="conformal", epsilon=0.01)
    rng = np.random.default_rng(seeded(42))
    ready = []
    for i in range(20):
        k = i * L
        ready.append(cal.margins(k) is not None)
        cal.record_moments(k, np.full(L, 20.0), np.full(L, 0.04))
        for t in range(1, L + 1):
            cal.observe(k + t, 20.0 + rng.normal(0, 0.2))
    # 99 errors for eps = 0.01, of plans under a correction (from the 4th,
    # min_plans = 3): 12 such plans (96) are too few, 13 (104) enough
    assert ready.index(True) == 16
    assert all(ready[16:])
    # eps = 0.2 needs 4, but at least min_plans (3) plans' worth: 24
    cal2 = LeadErrorCalibration(L, window=24, method="conformal", epsilon=0.2)
    cal2._plans, cal2._y = cal._plans[:6], cal._y
    assert cal2.margins(5 * L) is None
    assert cal2.margins(6 * L) is not None
    # the Gaussian method never gives margins
    cal3 = LeadErrorCalibration(L, window=24, epsilon=0.2)
    cal3._plans, cal3._y = cal._plans, cal._y
    assert cal3.margins(20 * L) is None
    with pytest.raises(ValueError, match="needs epsilon"):
        LeadErrorCalibration(L, method="conformal")
    with pytest.raises(ValueError, match="method must be one of"):
        LeadErrorCalibration(L, method="t")
    r = RiskSpec(calibration="conformal", epsilon=0.05, lead_steps=6)
    c = LeadErrorCalibration.for_risk(r, 48)
    assert (c.method, c.epsilon, c.lead_steps) == ("conformal", 0.05, 6)


def test_conformal_promise_is_the_rank_level_on_the_bound():
    from bayes_ccr.control.decisions import conformal_promise, promised_probability

    rng = np.random.default_rng(seeded(43))
    T = rng.normal(20.0, 0.4, (12, 5))
    z = np.sort(rng.standard_t(3, 150))
    j = 7
    bias, extra = np.full(5, -0.2), np.full(5, 0.03)
    risk = (
        RiskSpec(n_scenarios=12, epsilon=0.05, sensor_noise_std=0.1)
        .corrected(bias, extra)
        .with_margins(np.full(5, -z[j - 1]), np.full(5, z[-j]))
    )
    mu = T.mean(0) + bias
    sd = np.sqrt(T.var(0, ddof=1) + extra + 1e-12)
    p_lo, p_hi = conformal_promise(T, mu + z[j - 1] * sd, mu + z[-j] * sd, risk, z)
    np.testing.assert_allclose(p_lo, j / 151, atol=1e-12)
    np.testing.assert_allclose(p_hi, j / 151, atol=1e-12)
    # a band 1 sd wider promises less: the ranks of the edges move
    w_lo, _ = conformal_promise(T, mu + (z[j - 1] - 1) * sd, mu + z[-j] * sd, risk, z)
    assert np.all(w_lo < j / 151)
    with pytest.raises(ValueError, match="conformal_promise"):
        promised_probability(T, mu, mu, risk)
