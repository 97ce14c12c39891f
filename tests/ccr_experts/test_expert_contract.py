"""The contract every CCR expert keeps (bayes_ccr/ccr/CONTRACT.md), run per expert.

Like gpytorch's base test cases: one set of checks, parametrised over the
experts, each with settings small enough for the test budget.
"""

from __future__ import annotations

import io
import json

import numpy as np
import pytest
import torch
from sklearn.exceptions import NotFittedError

from bayes_ccr.ccr.experts import expert_from_state, make_expert
from bayes_ccr.ccr.predictive import GaussianPredictive, MixturePredictive
from tests.seeds import seeded
from tests.tolerance import fitted_coverage_sd, z_crit

NOISE_SD = 0.2

# Fast but honest settings per expert.
CASES: dict[str, dict] = {
    "poly": {"degree": 5},
    "gp": {},
    "sparse_gp": {"n_inducing": 32, "n_steps": 250, "lr": 0.05, "batch_size": 128},
    "bnn": {},
    "trend_gp": {},
}
# Training rows of the shared fit: mean-field VI needs more rows to be
# calibrated (its intervals are too wide on small clusters).
N_TRAIN: dict[str, int] = {"bnn": 1000}
# Fewer steps where a check only compares two fits with each other.
QUICK: dict[str, dict] = {"sparse_gp": {"n_steps": 40}, "bnn": {"n_steps": 40}}
SLOW = {"bnn", "sparse_gp"}
# Disjoint 40-row blocks whose small fits are averaged (default 10).
SMALL_BLOCKS: dict[str, int] = {"bnn": 1}


def _params(name: str) -> list:
    return [pytest.param(n, marks=pytest.mark.slow) if n in SLOW else n for n in CASES]


def smooth(X: np.ndarray) -> np.ndarray:
    return np.sin(3.0 * X[:, 0]) + X[:, 1] ** 2


def make_data(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    X = rng.random((n, 2))
    return X, smooth(X) + NOISE_SD * rng.standard_normal(n)


def coverage_ok(y: np.ndarray, mean: np.ndarray, var: np.ndarray, n_train: int) -> bool:
    """90% Gaussian intervals cover within the tolerance of a fitted model:
    binomial over the test rows and the noise estimate from ``n_train`` rows,
    at a false-alarm rate of 1e-3 for the test's two checks (the fit and its
    negative control)."""
    half = 1.6448536269514722 * np.sqrt(var)
    cov = np.mean(np.abs(y - mean) <= half)
    return bool(abs(cov - 0.9) <= z_crit(2) * fitted_coverage_sd(0.9, y.size, n_train))


_FITTED: dict[str, object] = {}


def fitted(name: str):
    """One fit per expert, shared by the checks that only predict."""
    if name not in _FITTED:
        X, y = make_data(N_TRAIN.get(name, 400), seed=seeded(1))
        _FITTED[name] = make_expert(name, random_state=seeded(0), **CASES[name]).fit(
            X, y
        )
    return _FITTED[name]


@pytest.fixture(params=_params("all"))
def name(request: pytest.FixtureRequest) -> str:
    return request.param


def test_calibrated_on_held_out_data_and_negative_control(name: str) -> None:
    expert = fitted(name)
    Xt, yt = make_data(1500, seed=seeded(2))
    mean, var = expert.predict_moments(Xt)
    assert mean.shape == var.shape == (1500,)
    assert mean.dtype == var.dtype == np.float64
    assert np.sqrt(np.mean((mean - smooth(Xt)) ** 2)) < 0.5 * NOISE_SD
    n_train = N_TRAIN.get(name, 400)
    assert coverage_ok(yt, mean, var, n_train)
    # Negative control: intervals half as wide must fail the same check.
    assert not coverage_ok(yt, mean, var / 4.0, n_train)
    # predict_dist: Gaussian, or (BNN) the mixture over draws, same moments.
    dist = expert.predict_dist(Xt)
    assert isinstance(dist, (GaussianPredictive, MixturePredictive))
    np.testing.assert_allclose(dist.mean, mean, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(dist.var, var, rtol=1e-10)


def test_predictive_variance_shrinks_with_more_data(name: str) -> None:
    """In expectation over the data: the mean predictive variance of fits on
    40 rows (averaged over disjoint 40-row blocks) exceeds that of the fit on
    all rows. One 40-row fit is not enough: its noise estimate scatters so
    much that GP-type experts came out narrower than the large fit for 27 %
    (gp) and 13 % (sparse_gp) of 30 and 15 base seeds, poly 17 %; the mean
    over 10 blocks held for all of them. The BNN's small-data variance is
    prior-dominated (wide) and one block is used (its fits are slow)."""
    X, y = make_data(N_TRAIN.get(name, 400), seed=seeded(1))
    Xt, _ = make_data(300, seed=seeded(4))
    v_small = np.mean(
        [
            make_expert(name, random_state=seeded(0), **CASES[name])
            .fit(X[40 * i : 40 * (i + 1)], y[40 * i : 40 * (i + 1)])
            .predict_moments(Xt)[1]
            .mean()
            for i in range(SMALL_BLOCKS.get(name, 10))
        ]
    )
    v_large = fitted(name).predict_moments(Xt)[1]
    assert np.mean(v_large) < v_small
    # With hundreds of rows the predictive variance is close to the noise.
    assert np.mean(v_large) < 1.5 * NOISE_SD**2


def test_torch_path_equals_numpy_path_and_gradients(name: str) -> None:
    expert = fitted(name)
    assert expert.supports_torch
    Xt, _ = make_data(6, seed=5)
    mean, var = expert.predict_moments(Xt)
    Xtt = torch.tensor(Xt, requires_grad=True)
    mean_t, var_t = expert.predict_moments_torch(Xtt)
    assert mean_t.dtype == var_t.dtype == torch.float64
    np.testing.assert_allclose(mean_t.detach().numpy(), mean, rtol=0, atol=1e-6)
    np.testing.assert_allclose(var_t.detach().numpy(), var, rtol=0, atol=1e-6)
    # Rows are independent, so the gradient of the sums is the per-row gradient.
    for out, idx in ((mean_t, 0), (var_t, 1)):
        (grad,) = torch.autograd.grad(out.sum(), Xtt, retain_graph=True)
        g = grad.numpy()
        assert np.all(np.isfinite(g))
        h = 1e-5
        fd = np.empty_like(Xt)
        for j in range(Xt.shape[1]):
            e = np.zeros_like(Xt)
            e[:, j] = h
            up = expert.predict_moments(Xt + e)[idx]
            down = expert.predict_moments(Xt - e)[idx]
            fd[:, j] = (up - down) / (2 * h)
        np.testing.assert_allclose(g, fd, rtol=1e-4, atol=1e-6)


def test_numpy_path_equals_torch_path_near_and_far(name: str) -> None:
    """predict_moments (numpy) and predict_moments_torch agree to 1e-8 relative.

    Inside the training range, at training rows and far outside it (where a
    GP falls back to its prior and the BNN's tanh units saturate).
    """
    expert = fitted(name)
    X_train, _ = make_data(N_TRAIN.get(name, 400), seed=1)
    rng = np.random.default_rng(14)
    Xt = np.vstack([rng.random((50, 2)), rng.uniform(-5.0, 6.0, (50, 2)), X_train[:20]])
    mean, var = expert.predict_moments(Xt)
    with torch.no_grad():
        mean_t, var_t = expert.predict_moments_torch(torch.as_tensor(Xt))
    np.testing.assert_allclose(mean, mean_t.numpy(), rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(var, var_t.numpy(), rtol=1e-8)


def test_state_round_trip_gives_identical_predictions(name: str) -> None:
    expert = fitted(name)
    meta, arrays = expert.get_state()
    meta2 = json.loads(json.dumps(meta))
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    buf.seek(0)
    with np.load(buf, allow_pickle=False) as npz:
        arrays2 = {k: npz[k] for k in npz.files}
    clone = expert_from_state(meta2, arrays2)
    assert type(clone) is type(expert)
    Xt, _ = make_data(50, seed=6)
    for a, b in zip(clone.predict_moments(Xt), expert.predict_moments(Xt), strict=True):
        np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match="version"):
        expert_from_state({**meta2, "state_version": 999}, arrays2)


def test_zero_one_weights_equal_subset_fit(name: str) -> None:
    X, y = make_data(200, seed=7)
    w = (np.random.default_rng(8).random(200) < 0.6).astype(float)
    keep = w > 0
    params = {**CASES[name], **QUICK.get(name, {})}
    weighted = make_expert(name, random_state=0, **params).fit(X, y, w)
    subset = make_expert(name, random_state=0, **params).fit(X[keep], y[keep])
    Xt, _ = make_data(100, seed=9)
    mw, vw = weighted.predict_moments(Xt)
    ms, vs = subset.predict_moments(Xt)
    np.testing.assert_allclose(mw, ms, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(vw, vs, rtol=1e-5)


def test_same_seed_same_fit(name: str) -> None:
    X, y = make_data(120, seed=10)
    params = {**CASES[name], **QUICK.get(name, {})}
    a = make_expert(name, random_state=3, **params).fit(X, y)
    b = make_expert(name, random_state=3, **params).fit(X, y)
    Xt, _ = make_data(20, seed=11)
    np.testing.assert_array_equal(a.predict_moments(Xt)[0], b.predict_moments(Xt)[0])


def test_bad_input_raises_clear_errors(name: str) -> None:
    X, y = make_data(60, seed=12)
    e = make_expert(name, random_state=0, **CASES[name])
    with pytest.raises(NotFittedError):
        e.predict_moments(X)
    with pytest.raises(ValueError, match="X must be 2-D"):
        e.fit(X[:, 0], y)
    with pytest.raises(ValueError, match="y must be 1-D"):
        e.fit(X, y[:-1])
    Xn = X.copy()
    Xn[3, 1] = np.nan
    with pytest.raises(ValueError, match="X contains NaN"):
        e.fit(Xn, y)
    with pytest.raises(ValueError, match="sample_weight"):
        e.fit(X, y, -np.ones(60))
    with pytest.raises(ValueError, match="sample_weight"):
        e.fit(X, y, np.ones(59))
    k = e.min_samples
    assert isinstance(k, int)
    assert k >= 1
    with pytest.raises(ValueError, match="at least"):
        e.fit(X[: k - 1] if k > 1 else X[:0], y[: k - 1] if k > 1 else y[:0])
    fitted_e = fitted(name)
    with pytest.raises(ValueError, match="feature columns"):
        fitted_e.predict_moments(np.zeros((3, 5)))
    with pytest.raises(ValueError, match="float64"):
        fitted_e.predict_moments_torch(torch.zeros(3, 2, dtype=torch.float32))


def test_make_expert_unknown_name() -> None:
    with pytest.raises(ValueError, match="unknown expert name"):
        make_expert("spline")


@pytest.mark.parametrize("case", ["constant_y", "duplicated_rows", "identical_x"])
def test_degenerate_clusters_give_finite_predictions(name: str, case: str) -> None:
    """A cluster can be odd (a heating-off month is constant): never NaN."""
    rng = np.random.default_rng(13)
    X = rng.random((30, 2))
    y = rng.standard_normal(30)
    if case == "constant_y":
        y = np.full(30, 21.0)
    elif case == "duplicated_rows":
        X = np.repeat(X[:5], 6, axis=0)
    else:
        X = np.full((30, 2), 0.5)
    params = {**CASES[name], **QUICK.get(name, {})}
    e = make_expert(name, random_state=0, **params).fit(X, y)
    mean, var = e.predict_moments(rng.random((10, 2)))
    assert np.all(np.isfinite(mean))
    assert np.all(np.isfinite(var))
    assert np.all(var > 0)
