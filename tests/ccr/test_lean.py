"""LeanCCR: the lean form equals predict_dist; torch twin, gradients, batching, rollouts.

Every gate (softmax, forest, xgboost, and hard gating of the softmax gate) is
crossed with every expert (exact GP, sparse GP, polynomial, BNN), on the step
function of ``conftest`` in raw units (so the scaler's chain rule matters), with
small fits.  A mixed model (two exact GPs of different sizes, an RBF sparse GP,
a polynomial and a BNN, in a shuffled component order) checks the stacking,
padding and ordering of experts.
"""

from __future__ import annotations

import copy
import pickle

import numpy as np
import pandas as pd
import pytest
import torch

from bayes_ccr.ccr import BayesianCCR, make_expert
from bayes_ccr.ccr.experts.gp import LargeClusterWarning
from bayes_ccr.ccr.lean import LeanCCR
from bayes_ccr.ccr.lean.predictor import BLOCK_ROWS
from bayes_ccr.control import DynamicModel, History, LagSpec, rollout, rollout_torch
from tests.ccr.conftest import make_step
from tests.seeds import seeded

SHIFT, SCALE = np.array([-5.0, 1.0]), np.array([10.0, 2.0])
EXPERTS = {
    "gp": {"max_iter": 20},
    "sparse_gp": {"n_inducing": 16, "n_steps": 100},
    "poly": {"degree": 3},
    "bnn": {"n_steps": 200, "n_draws": 20, "n_hidden": 8},
    "trend_gp": {"max_iter": 20},
}
GATES = {
    "softmax": ("softmax", "soft", {"max_iter": 50}),
    "forest": ("forest", "soft", {"n_estimators": 10}),
    "xgboost": ("xgboost", "soft", {"n_estimators": 10}),
    "hard": ("softmax", "hard", {"max_iter": 50}),
}
CASES = [(g, e) for g in GATES for e in EXPERTS]


def _raw(X: np.ndarray) -> np.ndarray:
    return X * SCALE + SHIFT


def _points(n: int = 40, seed: int = 7) -> np.ndarray:
    # A little beyond the training box too: the lean form must extrapolate alike.
    rng = np.random.default_rng(seeded(seed))
    return _raw(rng.uniform(-0.1, 1.1, size=(n, 2)))


@pytest.fixture(scope="module")
def data() -> tuple[np.ndarray, np.ndarray]:
    X, y = make_step(300, seed=seeded(11))
    return _raw(X), y


@pytest.fixture(scope="module", params=CASES, ids=[f"{g}-{e}" for g, e in CASES])
def fitted(request, data) -> BayesianCCR:
    gate_key, expert = request.param
    gate, gating, gate_params = GATES[gate_key]
    X, y = data
    return BayesianCCR(
        gate=gate,
        gating=gating,
        expert=expert,
        n_clusters=2,
        random_state=0,
        gate_params=gate_params,
        expert_params=EXPERTS[expert],
    ).fit(X, y)


@pytest.fixture(scope="module")
def mixed(data) -> BayesianCCR:
    """Five clusters, each with its own expert kind, out of block order."""
    X, y = data
    est = BayesianCCR(
        gate="softmax",
        expert="poly",
        n_clusters=5,
        random_state=0,
        gate_params={"max_iter": 50},
    ).fit(X, y)
    Xs = est.scaler_.transform(X)
    kinds = [
        ("poly", {"degree": 2}),
        ("gp", {"max_iter": 10}),
        (
            "gp",
            {
                "kernel": "rbf",
                "max_exact_samples": 3,
                "sparse_params": {"n_inducing": 8, "n_steps": 50},
            },
        ),
        ("bnn", {"n_steps": 100, "n_draws": 10, "n_hidden": 4}),
        ("gp", {"max_iter": 10}),
    ]
    experts = []
    for c, (name, params) in enumerate(kinds):
        rows = est.labels_ == c
        big = params.get("max_exact_samples")
        with pytest.warns(LargeClusterWarning, match="sparse") if big else _no():
            experts.append(
                make_expert(name, random_state=0, **params).fit(Xs[rows], y[rows])
            )
    est.experts_ = experts
    return est


class _Opaque:
    """A user's own expert (the contract, no lean form): a wrapped polynomial."""

    supports_torch = False
    min_samples = 2

    def __init__(self, **params: object) -> None:
        self._e = make_expert("poly", **params)

    def fit(self, X, y, sample_weight=None):
        self._e.fit(X, y, sample_weight)
        return self

    def predict_moments(self, X):
        return self._e.predict_moments(X)


class _no:
    def __enter__(self) -> None:
        return None

    def __exit__(self, *exc: object) -> None:
        return None


def _check_components(est: BayesianCCR, X: np.ndarray) -> None:
    lean = est.lean()
    d = est.predict_dist(X)
    W, M, V = lean.components(X)
    np.testing.assert_allclose(W, d.weights, atol=1e-8, rtol=0)
    np.testing.assert_allclose(M, d.means, atol=1e-8, rtol=0)
    np.testing.assert_allclose(V, d.variances, atol=1e-8, rtol=0)
    mean, var = lean.moments(X)
    np.testing.assert_allclose(mean, d.mean, atol=1e-8, rtol=0)
    np.testing.assert_allclose(var, d.var, atol=1e-8, rtol=0)
    np.testing.assert_allclose(lean.mean(X), est.predict(X), atol=1e-8, rtol=0)


def _check_torch(lean: LeanCCR, X: np.ndarray) -> None:
    mean, var = lean.moments(X)
    mt, vt = lean.moments_torch(torch.tensor(X))
    np.testing.assert_allclose(mt.numpy(), mean, atol=1e-10, rtol=0)
    np.testing.assert_allclose(vt.numpy(), var, atol=1e-10, rtol=0)
    np.testing.assert_allclose(
        lean.mean_torch(torch.tensor(X)).numpy(), mean, atol=1e-10, rtol=0
    )


def _autograd(lean: LeanCCR, X: np.ndarray) -> np.ndarray:
    x = torch.tensor(X, requires_grad=True)
    (g,) = torch.autograd.grad(lean.mean_torch(x).sum(), x)
    return g.numpy()


def _close(grad: np.ndarray, ref: np.ndarray, rtol: float = 1e-7) -> bool:
    return bool(np.abs(grad - ref).max() <= rtol * max(1.0, np.abs(ref).max()))


def _check_grad(lean: LeanCCR, X: np.ndarray) -> None:
    mean, grad = lean.mean_and_grad(X)
    np.testing.assert_allclose(mean, lean.mean(X), atol=1e-12, rtol=0)
    ref = _autograd(lean, X)
    assert np.abs(ref).max() > 0.1  # not vacuous
    assert _close(grad, ref)
    # Negative control: the gradient in the scaled inputs (the scaler's chain
    # rule forgotten) fails the same check.
    assert not _close(grad * lean.x_scale, ref)


# ------------------------------------------------------------ every gate x expert
def test_lean_equals_predict_dist(fitted):
    _check_components(fitted, _points())


def test_torch_twin_equals_numpy(fitted):
    _check_torch(fitted.lean(), _points())


def test_mean_and_grad_equals_autograd(fitted):
    _check_grad(fitted.lean(), _points())


def test_gradient_equals_finite_differences(fitted):
    """Central differences of the numpy mean: an independent check of both.

    Tree gates and hard gating are piecewise constant: a difference across a
    split is no derivative, so rows whose gate weights differ on the two sides
    are left out (a smooth softmax gate leaves none out).
    """
    lean = fitted.lean()
    X = _points(10)
    _, grad = lean.mean_and_grad(X)
    smooth = fitted.gate == "softmax" and fitted.gating == "soft"
    for j in range(X.shape[1]):
        h = 1e-6 * SCALE[j]
        e = np.zeros(X.shape[1])
        e[j] = h
        fd = (lean.mean(X + e) - lean.mean(X - e)) / (2 * h)
        same = np.all(lean.components(X + e)[0] == lean.components(X - e)[0], -1)
        keep = np.ones(len(X), bool) if smooth else same
        assert keep.sum() >= len(X) - 2
        assert _close(grad[keep, j], fd[keep], rtol=1e-6)


def test_batching_over_leading_dims(fitted):
    lean = fitted.lean()
    X = _points(24).reshape(2, 3, 4, 2)
    flat = X.reshape(-1, 2)
    for f in (lean.mean, lambda x: lean.moments(x)[1]):
        np.testing.assert_allclose(f(X), f(flat).reshape(2, 3, 4), atol=1e-14)
    W, M, V = lean.components(X)
    Wf, Mf, Vf = lean.components(flat)
    for a, b in ((W, Wf), (M, Mf), (V, Vf)):
        np.testing.assert_allclose(a, b.reshape(2, 3, 4, -1), atol=1e-14)
    _, g = lean.mean_and_grad(X)
    _, gf = lean.mean_and_grad(flat)
    np.testing.assert_allclose(g, gf.reshape(2, 3, 4, 2), atol=1e-14)
    mt, vt = lean.moments_torch(torch.tensor(X))
    assert mt.shape == vt.shape == (2, 3, 4)
    np.testing.assert_allclose(vt.numpy().reshape(-1), lean.moments(flat)[1])
    one = lean.moments(flat[0])  # a single row (n_features,) gives scalars
    assert one[0].shape == ()


def test_saved_and_loaded_model_gives_the_same_lean_numbers(fitted, tmp_path):
    fitted.save(tmp_path / "m")
    back = BayesianCCR.load(tmp_path / "m").lean()
    lean = fitted.lean()
    X = _points()
    for a, b in zip(lean.components(X), back.components(X), strict=True):
        np.testing.assert_allclose(a, b, atol=1e-12, rtol=0)
    np.testing.assert_allclose(
        lean.mean_and_grad(X)[1], back.mean_and_grad(X)[1], atol=1e-12, rtol=0
    )


# ------------------------------------------------------------------ mixed experts
def test_mixed_experts_stacked_padded_and_ordered(mixed):
    lean = mixed.lean()
    kinds = sorted(type(b).__name__ + str(len(b.cols)) for b in lean.blocks)
    assert kinds == ["BNNBlock1", "GPBlock1", "GPBlock2", "PolyBlock1"]
    assert not np.array_equal(lean.order, np.arange(5))
    X = _points()
    _check_components(mixed, X)
    _check_torch(lean, X)
    _check_grad(lean, X)


def test_fused_gp_gradient_equals_the_shared_formula(mixed):
    """``GPBlock.mean_grad`` (distances as one product, both gradient sums as
    one product with ``[w b | w]``) equals the shared kernel formula it
    replaced to 1e-10, for both kernels (Matérn exact GPs padded to a common
    size, an RBF sparse GP); the gradient of a shifted input does not."""
    lean = mixed.lean()
    blocks = [b for b in lean.blocks if type(b).__name__ == "GPBlock"]
    assert sorted(b.kernel for b in blocks) == ["matern52", "rbf"]
    X = (_points() - lean.x_min) / lean.x_scale
    for b in blocks:
        mu, grad = b.mean_grad(X)
        mu_ref, grad_ref = b.mean_grad_reference(X)
        assert np.abs(grad_ref).max() > 0.1  # not vacuous
        np.testing.assert_allclose(mu, mu_ref, atol=1e-10, rtol=0)
        np.testing.assert_allclose(grad, grad_ref, atol=1e-10, rtol=0)
        _, grad_off = b.mean_grad_reference(X + 0.01)
        assert np.abs(grad_off - grad).max() > 1e-4


@pytest.mark.parametrize("dtype", ["float64", "float32"])
def test_gp_step_equals_the_block_in_raw_units(mixed, dtype):
    """GPStep (the input scaling folded into the kernel, work arrays reused)
    equals the block's mean_grad chained through the scaling, for every GP of
    the mixed model (exact Matérn, RBF sparse); a second call leaves the first
    call's results alone (only intermediates are reused); a wrong scaling does
    not pass (negative control)."""
    from bayes_ccr.ccr.lean.experts import GPBlock, expert_spec, gp_block
    from bayes_ccr.ccr.lean.step import GPStep

    lean = mixed.lean()
    tol = 1e-12 if dtype == "float64" else 5e-5  # measured: <= 1.1e-14, <= 6e-6
    gps = [e for e in mixed.experts_ if expert_spec(e)[0] == "gp"]
    assert {expert_spec(e)[1] for e in gps} == {"matern52", "rbf"}
    for e in gps:
        _, kernel, sparse, arrays = expert_spec(e)
        block = gp_block(kernel, sparse, [(0, arrays)], dtype)
        step = GPStep(block, lean.x_min, lean.x_scale)
        X = _points(16).astype(dtype)
        mu_ref, grad_ref = block.mean_grad((X - lean.x_min) / lean.x_scale)
        mu_ref, grad_ref = mu_ref[:, 0], grad_ref[:, 0] / lean.x_scale
        mu, grad = step.mean_grad(X)
        assert mu.dtype == np.dtype(dtype)
        assert grad.shape == (16, 2)
        scale = np.abs(grad_ref).max()
        assert scale > 0.01  # not vacuous
        np.testing.assert_allclose(mu, mu_ref, atol=tol * np.abs(mu_ref).max())
        np.testing.assert_allclose(grad, grad_ref, atol=tol * scale)
        kept = mu.copy(), grad.copy()
        step.mean_grad(X[::-1] + 1)
        np.testing.assert_array_equal(mu, kept[0])
        np.testing.assert_array_equal(grad, kept[1])
        for n in range(1, 12):  # many row counts: the cache stays small
            step.mean_grad(X[:n])
        assert len(step._local.by_rows) <= 4
        np.testing.assert_allclose(step.mean_grad(X)[0], mu, rtol=0, atol=0)
        for twin in (copy.deepcopy(step), pickle.loads(pickle.dumps(step))):
            np.testing.assert_array_equal(twin.mean_grad(X)[1], grad)
        wrong = GPStep(block, lean.x_min, 1.1 * lean.x_scale)
        assert np.abs(wrong.mean_grad(X)[1] - grad_ref).max() > 10 * tol * scale
    pair = [b for b in lean.blocks if isinstance(b, GPBlock) and len(b.cols) == 2]
    with pytest.raises(ValueError, match="one GP"):
        GPStep(pair[0], 0, 1)


# ------------------------------------------------------------ options and caching
def test_cache_follows_refit_and_options(data):
    X, y = data
    est = BayesianCCR(gate="softmax", expert="poly", n_clusters=2, random_state=0)
    est.fit(X, y)
    first = est.lean()
    assert est.lean() is first
    est.set_params(gating="hard")
    hard = est.lean()
    assert hard is not first
    assert hard.gating == "hard"
    est.fit(X[:200], y[:200])
    assert est.lean() is not hard
    _check_components(est, _points())


def test_float32_is_close_to_float64(fitted):
    lean, lean32 = fitted.lean(), fitted.lean(dtype="float32")
    X = _points()
    m, v = lean.moments(X)
    m32, v32 = lean32.moments(X)
    assert m32.dtype == np.float32
    # float32 keeps ~7 digits; the GP solves lose a few more to conditioning.
    np.testing.assert_allclose(m32, m, rtol=0, atol=1e-3 * max(1.0, np.abs(m).max()))
    np.testing.assert_allclose(v32, v, rtol=0, atol=1e-3 * max(1.0, np.abs(v).max()))


def test_bad_inputs(data):
    X, y = data
    est = BayesianCCR(gate="softmax", expert="poly", n_clusters=2, random_state=0)
    est.fit(X, y)
    with pytest.raises(ValueError, match="dtype"):
        est.lean(dtype="float16")
    lean = est.lean()
    with pytest.raises(ValueError, match=r"\(\.\.\., 2\)"):
        lean.mean(np.zeros((3, 3)))
    with pytest.raises(TypeError, match=r"torch\.Tensor"):
        lean.moments_torch(np.zeros((3, 2)))
    custom = BayesianCCR(
        gate="softmax",
        expert=_Opaque,
        n_clusters=2,
        random_state=0,
    ).fit(X, y)
    with pytest.raises(NotImplementedError, match="no lean form"):
        custom.lean()


@pytest.mark.parametrize("calibration", ["conformal", "mondrian"])
def test_conformal_model_lean_form_is_its_calibrated_mixture(data, calibration):
    """The lean form carries the calibration (variance factors, temperature):
    it equals predict_dist, and differs from the mixture before calibration."""
    X, y = data
    est = BayesianCCR(
        gate="softmax",
        expert="poly",
        n_clusters=2,
        random_state=0,
        calibration=calibration,
    ).fit(X, y)
    lean = est.lean()
    assert lean.calibration == calibration
    d = est.predict_dist(_points())
    W, M, V = lean.components(_points())
    np.testing.assert_allclose(W, d.weights, atol=1e-10)
    np.testing.assert_allclose(M, d.means, atol=1e-10)
    np.testing.assert_allclose(V, d.variances, rtol=1e-10)
    raw = est.predict_dist(_points(), calibrated=False)
    assert not np.allclose(V, raw.variances, rtol=1e-3)
    # A recalibration on other rows rebuilds the cached lean form.
    est.recalibrate(X[:100], y[:100])
    assert est.lean() is not lean
    np.testing.assert_allclose(
        est.lean().moments(_points())[1], est.predict_dist(_points()).var, rtol=1e-10
    )


# ------------------------------------------------------------------------ rollouts
SPEC = LagSpec(
    exogenous=("t_out",), controls=("power",), target="t_room", y_lags=2, u_lags=1
)


def _room(n: int, seed: int) -> pd.DataFrame:
    rng = np.random.default_rng(seed)
    t_out = 5.0 + 5.0 * np.sin(np.arange(n) / 20.0) + rng.normal(0, 0.5, n)
    p = (rng.uniform(size=n) < 0.4) * rng.uniform(0.5, 2.0, n)
    y = np.empty(n)
    y[:2] = 19.0
    for k in range(2, n):
        y[k] = (
            0.75 * y[k - 1]
            + 0.2 * y[k - 2]
            + 0.05 * t_out[k]
            + 0.6 * p[k - 1]
            + rng.normal(0, 0.05)
        )
    return pd.DataFrame({"t_out": t_out, "power": p, "t_room": y})


@pytest.fixture(scope="module", params=["gp", "poly"])
def dynamic(request) -> DynamicModel:
    gate = "softmax" if request.param == "gp" else "xgboost"
    params = {"max_iter": 20} if request.param == "gp" else {"degree": 3}
    est = BayesianCCR(
        gate=gate,
        expert=request.param,
        n_clusters=2,
        random_state=0,
        expert_params=params,
    )
    return DynamicModel(est, SPEC).fit(_room(400, seed=seeded(1)))


def _rollout_inputs(n: int, seed: int):
    rng = np.random.default_rng(seed)
    hist = History(y=np.array([19.0, 19.2]), u=np.array([[0.5]]))
    exog = rng.normal(5.0, 3.0, size=(n, 24, 1))
    U = rng.uniform(0.0, 2.0, size=(n, 24))
    return hist, exog, U


def test_lean_rollouts_equal_the_object_path(dynamic):
    hist, exog, U = _rollout_inputs(6, seeded(3))
    for kw in (
        {"sample": False, "with_var": False},
        {"sample": False},
        {"sample": True, "seed": seeded(5)},
    ):
        new = rollout(dynamic, SPEC, hist, exog, U, **kw)
        old = rollout(dynamic, SPEC, hist, exog, U, lean=False, **kw)
        # Rounding only: one step differs by ~3e-11 K (exact GPs of ~200 rows,
        # the lean form's one augmented product against kernel-then-matvec),
        # and 24 fed-back steps carry it to ~1e-10 K; a wrong formula is >1e-3.
        np.testing.assert_allclose(new.y, old.y, atol=1e-9, rtol=0)
        if old.var is not None:
            np.testing.assert_allclose(new.var, old.var, atol=1e-9, rtol=0)
        np.testing.assert_allclose(new.features, old.features, atol=1e-9, rtol=0)
    # The sampled rollout did sample: another seed gives other paths.
    other = rollout(dynamic, SPEC, hist, exog, U, sample=True, seed=seeded(6))
    assert np.abs(other.y - new.y).max() > 1e-3


def test_lean_torch_rollout_equals_the_object_path(dynamic):
    hist, exog, U = _rollout_inputs(4, seeded(4))
    outs = []
    for lean in (True, False):
        Ut = torch.tensor(U, requires_grad=True)
        mean, var = rollout_torch(dynamic, SPEC, hist, exog, Ut, lean=lean)
        (g,) = torch.autograd.grad(mean[:, -1].sum(), Ut)
        outs.append((mean.detach().numpy(), var.detach().numpy(), g.numpy()))
    for a, b in zip(*outs, strict=True):
        np.testing.assert_allclose(a, b, atol=1e-10, rtol=0)
    assert np.abs(outs[0][2]).max() > 1e-3  # gradients reach the controls


def test_extrapolation_guard_is_kept(dynamic):
    """Members fed weather far outside the training range die at the same step."""
    hist, exog, U = _rollout_inputs(4, seeded(7))
    exog[2:] = 1e4  # two members in a world the model never saw
    new = rollout(dynamic, SPEC, hist, exog, U, sample=False)
    old = rollout(dynamic, SPEC, hist, exog, U, sample=False, lean=False)
    np.testing.assert_array_equal(np.isnan(new.y), np.isnan(old.y))
    np.testing.assert_allclose(new.y, old.y, atol=1e-10, rtol=0)
    if dynamic.estimator.expert == "poly":  # a cubic explodes out there
        assert np.isnan(new.y[2:]).all()
        assert np.isfinite(new.y[:2]).all()


# ------------------------------------------------------------------- n_inducing
def test_projecting_a_sparse_gp_onto_all_its_points_is_exact(mixed):
    """reduce_gp keeping every point reproduces the expert (same jitter, same Z)."""
    from bayes_ccr.ccr.lean import reduce_gp
    from bayes_ccr.ccr.lean.experts import expert_spec, gp_block
    from bayes_ccr.ccr.lean.ops import NP

    e = mixed.experts_[2]  # the RBF GP that delegated to a sparse GP
    _, kernel, sparse, arrays = expert_spec(e)
    assert sparse
    m = len(arrays["B"])
    ref = gp_block(kernel, True, [(0, arrays)], "float64")
    red = gp_block(kernel, True, [(0, reduce_gp(kernel, True, arrays, m))], "float64")
    Xs = mixed.scaler_.transform(_points())
    for a, b in zip(
        ref.forward(ref.arrays, Xs, NP, True),
        red.forward(red.arrays, Xs, NP, True),
        strict=True,
    ):
        np.testing.assert_allclose(a, b, atol=1e-8, rtol=0)


def test_fewer_inducing_points_keep_the_twins_consistent(mixed):
    lean = mixed.lean(n_inducing=6)
    assert all(
        b.sparse and b.arrays["B"].shape[1] <= 6
        for b in lean.blocks
        if type(b).__name__ == "GPBlock"
    )
    X = _points()
    _check_torch(lean, X)
    _check_grad(lean, X)
    np.testing.assert_allclose(lean.mean(X), lean.moments(X)[0], atol=1e-10, rtol=0)
    # An approximation: close to the full model, not equal to it.
    full = mixed.lean().mean(X)
    assert 0 < np.abs(lean.mean(X) - full).max() < 0.5 * np.ptp(full)
    with pytest.raises(ValueError, match="n_inducing"):
        mixed.lean(n_inducing=0)


# ------------------------------------------------- one-component direct path
def test_one_component_direct_path_equals_the_general_path(data):
    """One sparse GP behind a constant gate (the default closed-loop model's
    form) skips the gate and mixture in ``mean_and_grad``; it equals the
    general path to 1e-12. Negative control: a two-expert model takes the
    general path and still agrees with ``predict_dist``."""
    X, y = data
    one = BayesianCCR(
        gate="softmax",
        expert="sparse_gp",
        n_clusters=1,
        random_state=0,
        expert_params=EXPERTS["sparse_gp"],
    ).fit(X, y)
    lean = one.lean()
    assert lean.gate_kind == "constant"
    assert lean._direct_block is not None
    assert lean._direct_step is not None  # the step kernel is what runs
    rng = np.random.default_rng(seeded(3))
    # A rollout's step rows, more rows than one block, and leading dimensions.
    for Xt in (_points(16), _points(300, seed=8), _points(24).reshape(2, 12, 2)):
        mean, grad = lean.mean_and_grad(Xt)
        ref_mean, ref_grad = lean._general_mean_and_grad(Xt)
        assert mean.shape == ref_mean.shape
        assert grad.shape == ref_grad.shape
        np.testing.assert_allclose(mean, ref_mean, atol=1e-12, rtol=0)
        np.testing.assert_allclose(grad, ref_grad, atol=1e-12, rtol=0)
        flat = Xt.reshape(-1, 2)
        np.testing.assert_allclose(
            mean.reshape(-1), one.predict_dist(flat).mean, atol=1e-8, rtol=0
        )
    _check_grad(lean, _points(16) + rng.normal(0.0, 1e-3, (16, 2)))
    # The rollout's in-place form: the same numbers, written where it is told.
    into = lean.step_kernel(16, np.float64)
    assert into is not None
    Xt = _points(16)
    m_out, g_out = np.full(16, np.nan), np.full((16, 2), np.nan)
    into(Xt, m_out, g_out)
    m_ref, g_ref = lean.mean_and_grad(Xt)
    np.testing.assert_array_equal(m_out, m_ref)
    np.testing.assert_array_equal(g_out, g_ref)
    assert lean.step_kernel(BLOCK_ROWS + 1, np.float64) is None  # more than a block
    assert lean.step_kernel(16, np.float32) is None  # another dtype

    two = BayesianCCR(
        gate="softmax",
        expert="sparse_gp",
        n_clusters=2,
        random_state=0,
        gate_params={"max_iter": 50},
        expert_params=EXPERTS["sparse_gp"],
    ).fit(X, y)
    lean2 = two.lean()
    assert lean2.n_components == 2
    assert lean2._direct_block is None
    assert lean2.step_kernel(16, np.float64) is None  # through gate and mixture
    Xt = _points(16)
    mean, grad = lean2.mean_and_grad(Xt)
    np.testing.assert_allclose(mean, two.predict_dist(Xt).mean, atol=1e-8, rtol=0)
    np.testing.assert_array_equal(grad, lean2._general_mean_and_grad(Xt)[1])
    _check_grad(lean2, Xt)
