"""Structure by predictive skill, shared strength, small clusters and failures.

The choice of L, expert family and gate (``bayes_ccr.ccr.structure``) is scored
out of fold on contiguous blocks.  A planted regime boundary must make it pick
L > 1; smooth data that one expert of the family fits exactly must leave it at
L = 1 (or within one standard error of it, the selection rule); the silhouette
the estimator used before splits that same smooth data (the negative control:
a clustering criterion blind to skill).
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch

from bayes_ccr.ccr import BayesianCCR, MixturePredictive, SmallClusterWarning
from bayes_ccr.ccr.cluster import fit_clusters
from bayes_ccr.ccr.estimator import ExpertFitWarning
from bayes_ccr.ccr.experts import PolyExpert, make_expert
from bayes_ccr.ccr.experts.gp_prior import weighted_likelihood
from bayes_ccr.ccr.experts.kernels import kernel_numpy
from bayes_ccr.ccr.experts.sparse_fit import set_optimal_q, svgp_model
from bayes_ccr.ccr.legacy import upgrade_params
from bayes_ccr.ccr.structure import conformal_scale, select, tempered
from tests.seeds import seeded
from tests.tolerance import z_crit

from .conftest import make_step

POLY3 = {"expert": "poly", "expert_params": {"degree": 3}, "gate": "softmax"}


def _smooth(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """y = x0² + x1/2 + N(0, 0.1²): a quadratic, no regime."""
    rng = np.random.default_rng(seed)
    X = rng.uniform(size=(n, 2))
    return X, X[:, 0] ** 2 + 0.5 * X[:, 1] + 0.1 * rng.standard_normal(n)


@pytest.fixture(scope="module")
def step_fit():  # type: ignore[no-untyped-def]
    X, y = make_step(400, seed=seeded(31))
    return BayesianCCR(random_state=seeded(0), **POLY3).fit(X, y)


@pytest.fixture(scope="module")
def smooth_fit():  # type: ignore[no-untyped-def]
    X, y = _smooth(400, seed=seeded(32))
    est = BayesianCCR(
        expert="poly", expert_params={"degree": 2}, gate="softmax", random_state=0
    )
    return est.fit(X, y), (X, y)


def test_planted_regime_boundary_picks_more_than_one_expert(step_fit) -> None:  # type: ignore[no-untyped-def]
    s = step_fit.structure_
    assert step_fit.n_clusters_ > 1
    assert s["chosen"] != "L=1/poly/-"
    # Not by a hair: one expert is worse by many standard errors.
    gap = s["scores"]["L=1/poly/-"] - s["scores"][s["chosen"]]
    assert gap > z_crit(1) * s["standard_errors"]["L=1/poly/-"]
    # Every candidate is reported with its score, and the choice says how.
    assert set(s["scores"]) == {"L=1/poly/-", "L=2/poly/softmax", "L=3/poly/softmax"}
    assert "out-of-fold CRPS" in s["how"]
    assert step_fit.cv_scores_ == s["scores"]


def test_smooth_data_stays_at_one_expert_or_within_noise(smooth_fit) -> None:  # type: ignore[no-untyped-def]
    est, (X, y) = smooth_fit
    s = est.structure_
    one = "L=1/poly/-"
    chosen = s["chosen"]
    assert chosen == one or (
        s["scores"][one] - s["scores"][chosen] <= s["standard_errors"][one]
    )
    # Negative control: silhouette clustering (the old rule: an absolute
    # silhouette, no null reference) splits these rows.
    ys = (y - y.min()) / np.ptp(y)
    assert fit_clusters(X, ys, None, min_excess=0.0, random_state=0).n_clusters > 1


def test_one_se_rule_prefers_fewer_experts_within_noise() -> None:
    from bayes_ccr.ccr.structure import CVResult

    rng = np.random.default_rng(seeded(3))
    base = rng.gamma(2.0, 0.05, 400)
    e = 0.01 * rng.standard_normal(400)
    near = base - 0.0002 + (e - e.mean())  # better by 0.4 standard errors
    far = base - 0.05  # clearly better
    res = {
        "L=1": CVResult(base.mean(), 1, 1, base.mean(), base),
        "L=2": CVResult(near.mean(), 1, 1, near.mean(), near),
    }
    L = {"L=1": 1, "L=2": 2}
    assert select(res, L)[0] == "L=1"
    assert select(res, L, rule="best")[0] == "L=2"
    res["L=2"] = CVResult(far.mean(), 1, 1, far.mean(), far)
    assert select(res, L)[0] == "L=2"


def test_small_cluster_is_merged_or_shared_and_the_summary_says_so() -> None:
    X, y = make_step(300, seed=seeded(33))
    kw = {
        "expert": "poly",
        "expert_params": {"degree": 2},
        "gate": "softmax",
        "n_clusters": 4,
        "min_cluster_size": 100,
        "calibration": None,
        "random_state": 0,
    }
    with pytest.warns(SmallClusterWarning, match="merged"):
        merged = BayesianCCR(small_cluster="merge", **kw).fit(X, y)
    assert merged.structure_["merged"]
    assert merged.cluster_sizes_.min() >= 100
    with pytest.warns(SmallClusterWarning, match="shared expert"):
        shared = BayesianCCR(small_cluster="shared", **kw).fit(X, y)
    ids = shared.structure_["shared"]
    assert ids
    assert all(shared.cluster_sizes_[i] < 100 for i in ids)
    # The shared expert is the one fitted on all rows, same family.
    one = make_expert("poly", degree=2).fit(shared.scaler_.transform(X), y)
    Xs = shared.scaler_.transform(X[:20])
    np.testing.assert_allclose(
        shared.experts_[ids[0]].predict_moments(Xs)[0],
        one.predict_moments(Xs)[0],
        rtol=1e-10,
    )
    assert set(shared.expert_names_) == {"poly"}


class _PSDFailsOnSubsets(PolyExpert):
    """Raises linear_operator's NotPSDError when fitted on fewer than all rows."""

    N_ALL = 300

    def fit(self, X, y, sample_weight=None):  # type: ignore[no-untyped-def]
        from linear_operator.utils.errors import NotPSDError

        if len(X) < self.N_ALL:
            raise NotPSDError(
                "Matrix not positive definite after repeatedly adding jitter"
            )
        return super().fit(X, y, sample_weight)


def test_numerical_failure_uses_the_shared_expert_never_another_type() -> None:
    X, y = make_step(300, seed=seeded(34))
    kw = {"gate": "softmax", "n_clusters": 2, "calibration": None, "random_state": 0}
    with pytest.warns(ExpertFitWarning, match="shared expert of the same family"):
        est = BayesianCCR(expert=_PSDFailsOnSubsets, **kw).fit(X, y)
    assert [f["cluster"] for f in est.structure_["failed"]] == [0, 1]
    assert "NotPSDError" in est.structure_["failed"][0]["error"]
    assert all(type(e) is _PSDFailsOnSubsets for e in est.experts_)
    assert est.expert_names_ == ["custom", "custom"]
    # When the shared expert itself fails there is nothing of the same family
    # to fall back to: a clear error, not a silent swap.
    _PSDFailsOnSubsets.N_ALL = 10**6
    try:
        with pytest.raises(RuntimeError, match="shared expert"):
            BayesianCCR(expert=_PSDFailsOnSubsets, **kw).fit(X, y)
    finally:
        _PSDFailsOnSubsets.N_ALL = 300


def test_shared_prior_pulls_a_small_cluster_gp_to_the_global_one() -> None:
    rng = np.random.default_rng(seeded(35))
    X = rng.uniform(size=(300, 3))
    y = np.sin(4 * X[:, 0]) + 0.1 * rng.standard_normal(300)
    glob = make_expert("gp").fit(X, y).hyperparameters()
    few = slice(0, 25)
    free = make_expert("gp").fit(X[few], y[few]).hyperparameters()
    tied = make_expert("gp", prior_center=glob).fit(X[few], y[few]).hyperparameters()

    def dist(h):  # type: ignore[no-untyped-def]
        return float(
            np.abs(np.log(h["lengthscale"]) - np.log(glob["lengthscale"])).sum()
        )

    assert dist(tied) < dist(free)
    assert dist(tied) < 3 * 0.5 * 3  # within a few prior sds on every input


def test_sgpr_optimal_q_is_the_exact_posterior_when_z_is_every_row() -> None:
    """With the inducing points at the training rows, Titsias' optimal q(u)
    gives the exact GP posterior (known answer, to the 1e-6 jitter); with two
    inducing points it does not (negative control)."""
    rng = np.random.default_rng(seeded(36))
    X = rng.uniform(size=(40, 2))
    z = np.sin(5 * X[:, 0]) + 0.1 * rng.standard_normal(40)
    Xt = rng.uniform(size=(30, 2))
    tx, tz, tw = (torch.as_tensor(a) for a in (X, z, np.ones(40)))

    def sparse_mean(Z: np.ndarray) -> np.ndarray:
        lik = weighted_likelihood(1e-4)
        model = svgp_model(torch.as_tensor(Z), "matern52")
        set_optimal_q(model, lik, tx, tz, tw)
        strat = model.variational_strategy
        ls = model.covar_module.base_kernel.lengthscale.detach().numpy().ravel()
        os_ = float(model.covar_module.outputscale.detach())
        K_uu = kernel_numpy("matern52", Z, Z, ls, os_) + 1e-6 * np.eye(len(Z))
        L = np.linalg.cholesky(K_uu)
        m = strat.variational_distribution.mean.detach().numpy()
        return kernel_numpy("matern52", Xt, Z, ls, os_, Z.mean(0)) @ np.linalg.solve(
            L.T, m
        )

    lik = weighted_likelihood(1e-4)
    model = svgp_model(tx, "matern52")
    ls = model.covar_module.base_kernel.lengthscale.detach().numpy().ravel()
    os_ = float(model.covar_module.outputscale.detach())
    noise = float(lik.noise.detach())
    K = kernel_numpy("matern52", X, X, ls, os_) + noise * np.eye(40)
    exact = kernel_numpy("matern52", Xt, X, ls, os_, X.mean(0)) @ np.linalg.solve(K, z)
    np.testing.assert_allclose(sparse_mean(X), exact, atol=1e-4)
    assert np.abs(sparse_mean(X[:2]) - exact).max() > 0.1


def test_sgpr_fit_is_about_as_good_as_the_exact_gp() -> None:
    rng = np.random.default_rng(seeded(37))
    X = rng.uniform(size=(600, 3))
    f = np.sin(4 * X[:, 0]) + X[:, 1] ** 2
    y = f + 0.1 * rng.standard_normal(600)
    Xt = rng.uniform(size=(500, 3))
    yt = np.sin(4 * Xt[:, 0]) + Xt[:, 1] ** 2 + 0.1 * rng.standard_normal(500)
    exact = make_expert("gp", max_exact_samples=1000, random_state=0).fit(X, y)
    sgpr = make_expert("sparse_gp", n_inducing=64, random_state=0).fit(X, y)
    tiny = make_expert("sparse_gp", n_inducing=3, random_state=0).fit(X, y)
    scores = {
        k: e.predict_dist(Xt).crps(yt).mean()
        for k, e in (("exact", exact), ("sgpr", sgpr), ("tiny", tiny))
    }
    assert scores["sgpr"] < 1.1 * scores["exact"], scores
    assert scores["tiny"] > 1.2 * scores["exact"], scores  # negative control


def test_lean_form_carries_temperature_and_per_component_scales(step_fit) -> None:  # type: ignore[no-untyped-def]
    """Set τ and c_l by hand: the lean twins, the torch path and predict_dist
    agree, and the mean gradient equals autograd (a τ forgotten in the
    gradient would be off by the factor τ)."""
    from sklearn.base import clone

    X, y = make_step(300, seed=seeded(38))
    est = clone(step_fit).set_params(n_clusters=2, calibration=None).fit(X, y)
    est.gate_temperature_ = 2.5
    est.variance_scales_ = np.array([1.5, 3.0])
    Xt, _ = make_step(50, seed=seeded(39))
    d = est.predict_dist(Xt)
    lean = est.lean()
    W, M, V = lean.components(Xt)
    np.testing.assert_allclose(M, d.means, atol=1e-12)
    np.testing.assert_allclose(W, d.weights, atol=1e-12)
    np.testing.assert_allclose(V, d.variances, rtol=1e-12)
    np.testing.assert_allclose(W, tempered(est.gate_proba(Xt), 2.5), atol=1e-12)
    xt = torch.tensor(Xt, requires_grad=True)
    mean_t, var_t = est.predict_moments_torch(xt)
    np.testing.assert_allclose(mean_t.detach().numpy(), d.mean, atol=1e-10)
    np.testing.assert_allclose(var_t.detach().numpy(), d.var, rtol=1e-10)
    lm, lv = lean.moments_torch(torch.tensor(Xt))
    np.testing.assert_allclose(lm.numpy(), d.mean, atol=1e-10)
    np.testing.assert_allclose(lv.numpy(), d.var, rtol=1e-10)
    mean, grad = lean.mean_and_grad(Xt)
    np.testing.assert_allclose(mean, d.mean, atol=1e-10)
    (g,) = torch.autograd.grad(lean.mean_torch(xt).sum(), xt)
    np.testing.assert_allclose(grad, g.numpy(), atol=1e-8)
    # Negative control: the gradient at τ = 1 is not the gradient at τ = 2.5.
    est.gate_temperature_ = 1.0
    assert np.abs(est.lean().mean_and_grad(Xt)[1] - g.numpy()).max() > 1e-3


def test_calibrated_default_model_plans(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """A conformally calibrated model (which could not sample before) rolls
    out sampled trajectories, plans, and round-trips through save/load."""
    import pandas as pd

    from bayes_ccr.control import ControlProblem, DynamicModel, plan
    from bayes_ccr.control.lags import LagSpec
    from bayes_ccr.control.rollout import History, rollout

    rng = np.random.default_rng(seeded(40))
    n = 400
    t_out = 5.0 + 5.0 * np.sin(np.arange(n) / 20.0) + rng.normal(0, 0.5, n)
    p = (rng.uniform(size=n) < 0.4) * rng.uniform(0.5, 2.0, n)
    yv = np.full(n, 19.0)
    for k in range(2, n):
        yv[k] = 0.75 * yv[k - 1] + 0.2 * yv[k - 2] + 0.05 * t_out[k] + 0.6 * p[k - 1]
        yv[k] += rng.normal(0, 0.05)
    spec = LagSpec(
        exogenous=("t_out",), controls=("power",), target="t_room", y_lags=2, u_lags=1
    )
    frame = pd.DataFrame({"t_out": t_out, "power": p, "t_room": yv})
    est = BayesianCCR(
        expert="poly",
        expert_params={"degree": 2},
        gate="softmax",
        calibration="conformal",
        random_state=0,
    )
    model = DynamicModel(est, spec).fit(frame)
    hist = History(y=np.array([19.0, 19.2]), u=np.array([[0.5]]))
    exog = np.full((8, 1), 5.0)
    U = np.full((4, 8, 1), 0.5)
    out = rollout(model, spec, hist, exog, U, sample=True, seed=0)
    assert np.all(np.isfinite(out.y))
    problem = ControlProblem(
        model=model,
        forecast=exog,
        setpoint=np.full(8, 20.0),
        bounds=(0.0, 2.0),
        horizon=8,
        blocking=4,
        history=hist,
        price=0.2,
    )
    pl = plan(problem, "lm_ies", seed=0, n_predictive=20, n_members=16, max_iter=2)
    assert pl.temperature.shape == (20, 8)
    model.save(tmp_path / "dyn")
    back = DynamicModel.load(tmp_path / "dyn")
    assert isinstance(
        back.predict_dist(np.zeros((2, spec.n_features))), MixturePredictive
    )


def test_conformal_scale_covers_and_is_exact_on_a_gaussian() -> None:
    """N(0, 4) data and a N(0, 1) predictive: ĉ ≈ 4, and the conformal
    guarantee holds on fresh rows; ĉ = 1 (uncalibrated) does not cover."""
    rng = np.random.default_rng(seeded(41))
    n = 2000
    W, M, V = np.ones((n, 1)), np.zeros((n, 1)), np.ones((n, 1))
    c = conformal_scale(W, M, V, 2.0 * rng.standard_normal(n), 0.9)
    assert abs(np.sqrt(c) - 2.0) < 0.15
    fresh = 2.0 * rng.standard_normal(n)
    d = MixturePredictive(W, M, V * c)
    lo, hi = d.interval(0.9)
    cov = float(np.mean((fresh >= lo) & (fresh <= hi)))
    sd = np.sqrt(0.9 * 0.1 * 2 / n)
    assert abs(cov - 0.9) <= z_crit(2) * sd
    lo1, hi1 = MixturePredictive(W, M, V).interval(0.9)
    assert float(np.mean((fresh >= lo1) & (fresh <= hi1))) < 0.9 - z_crit(2) * sd


def test_upgrade_params_maps_the_old_knobs() -> None:
    p, legacy = upgrade_params(
        {
            "calibration": None,
            "calibration_folds": 5,
            "recalibration": "isotonic",
            "recalibration_fraction": 0.3,
        }
    )
    assert legacy == "isotonic"
    assert p == {"calibration": "conformal", "cv_folds": 5, "calibration_fraction": 0.3}
    assert BayesianCCR(**p).calibration == "conformal"


def test_defaults_are_one_set() -> None:
    """The estimator, `bayes-ccr fit`, the closed loop and the demo share them."""
    import inspect

    from bayes_ccr.commands import fit as fit_cmd
    from bayes_ccr.control import closed_loop

    est = BayesianCCR()
    assert (est.gate, est.expert, est.n_clusters, est.calibration) == (
        "auto",
        "auto",
        None,
        "blocked_cv",
    )
    sig = inspect.signature(fit_cmd.fit).parameters
    assert sig["expert"].default == est.expert
    assert sig["gate"].default == est.gate
    assert sig["clusters"].default == est.n_clusters
    cfg = closed_loop.ClosedLoopConfig()
    assert cfg.expert == est.expert
    assert cfg.n_clusters == est.n_clusters
    loop = inspect.signature(closed_loop.fit_default_model).parameters
    assert loop["expert"].default == est.expert
    assert loop["n_clusters"].default == est.n_clusters
    # The documented exception: planning keeps the smooth, fast softmax gate.
    assert cfg.gate == loop["gate"].default == closed_loop.PLANNING_GATE


def test_predict_dist_is_one_type_for_every_calibration() -> None:
    X, y = make_step(300, seed=seeded(42))
    for cal in ("blocked_cv", "conformal", "mondrian", None):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            est = BayesianCCR(
                expert="poly", n_clusters=2, gate="softmax", calibration=cal
            ).fit(X, y)
        d = est.predict_dist(X[:10])
        assert type(d) is MixturePredictive, cal
        assert d.sample(2, seed=0).shape == (2, 10)


def test_blocked_cv_conformal_factor_covers_new_rows_and_uncalibrated_fails():
    """``fit_blocked_cv(level=...)``'s ``coverage_scale`` on out-of-fold rows
    of an overconfident two-component mixture (true spread twice the
    predicted one, heavier tails on one component): at least ⌈(n + 1)·0.9⌉
    of the n calibration rows are covered (the split-conformal guarantee,
    exact), and new rows from the same law are covered within a binomial
    tolerance, where the uncalibrated mixture (c = 1) fails the same check."""
    from bayes_ccr.ccr.structure import fit_blocked_cv
    from tests.tolerance import fitted_coverage_sd, z_crit

    def draw(n: int, seed: int):
        rng = np.random.default_rng(seeded(seed))
        g = rng.random(n)
        G = np.column_stack([g, 1.0 - g])
        M = np.column_stack([np.zeros(n), np.full(n, 3.0)])
        V = np.full((n, 2), 0.25)
        comp = rng.random(n) < g
        noise = np.where(comp, rng.standard_normal(n), rng.standard_t(4, n))
        return G, M, V, np.where(comp, 0.0, 3.0) + noise

    G, M, V, y = draw(400, 61)
    r = fit_blocked_cv(G, M, V, y, level=0.9)
    c = r.coverage_scale
    lo, hi = MixturePredictive(G, M, V * c).interval(0.9)
    assert np.sum((y >= lo) & (y <= hi)) >= int(np.ceil(401 * 0.9))
    G2, M2, V2, y2 = draw(2000, 62)
    tol = z_crit(2) * fitted_coverage_sd(0.9, y2.size, y.size)
    lo, hi = MixturePredictive(G2, M2, V2 * c).interval(0.9)
    assert abs(np.mean((y2 >= lo) & (y2 <= hi)) - 0.9) <= tol
    # Negative control: the mixture as predicted (c = 1) under-covers.
    lo, hi = MixturePredictive(G2, M2, V2).interval(0.9)
    assert abs(np.mean((y2 >= lo) & (y2 <= hi)) - 0.9) > tol
    # Without a level there is no conformal factor.
    assert np.isnan(fit_blocked_cv(G, M, V, y).coverage_scale)


def test_blocked_cv_factor_is_the_conformal_one_of_the_chosen_out_of_fold_rows():
    """The estimator's c under ``calibration="blocked_cv"`` is the split-
    conformal factor of the chosen structure's out-of-fold predictive,
    recomputed here by hand (contiguous folds, one quadratic each); the
    record says so and names the level."""
    from sklearn.model_selection import KFold

    from bayes_ccr.ccr.structure import conformal_scale
    from bayes_ccr.data.scaling import RangeScaler

    X, y = _smooth(300, seeded(71))
    est = BayesianCCR(expert="poly", expert_params={"degree": 2}, n_clusters=1)
    est.fit(X, y)
    Xs = RangeScaler().fit(X).transform(X)
    M, V, Y = [], [], []
    for tr, te in KFold(est.cv_folds, shuffle=False).split(Xs):
        m, v = PolyExpert(degree=2).fit(Xs[tr], y[tr]).predict_moments(Xs[te])
        M.append(m)
        V.append(v)
        Y.append(y[te])
    M1, V1 = np.concatenate(M)[:, None], np.concatenate(V)[:, None]
    c = conformal_scale(np.ones_like(M1), M1, V1, np.concatenate(Y), 0.9)
    # Floored at 1, as the CRPS factor (structure's module docstring).
    assert est.variance_scale_ == pytest.approx(max(c, 1.0), rel=1e-12)
    assert est.calibration_["level"] == 0.9
    assert "split-conformal" in est.calibration_["note"]
