"""Exact GP expert: agreement with gpytorch, weights, negative control."""

from __future__ import annotations

import gpytorch
import numpy as np
import pytest
import torch

from bayes_ccr.ccr.experts import (
    GPExpert,
    LargeClusterWarning,
    SparseGPExpert,
    expert_from_state,
)
from tests.seeds import seeded
from tests.tolerance import fitted_coverage_sd, z_crit


def _data(n: int, seed: int, noise: float = 0.2) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    X = rng.random((n, 2))
    return X, np.sin(3 * X[:, 0]) + X[:, 1] ** 2 + noise * rng.standard_normal(n)


def _covers(y: np.ndarray, mean: np.ndarray, var: np.ndarray) -> bool:
    """90 % coverage within the tolerance of a GP fitted on 300 rows (binomial
    and noise-estimate scatter, two checks at a false-alarm rate of 1e-3)."""
    cov = np.mean(np.abs(y - mean) <= 1.6448536269514722 * np.sqrt(var))
    return bool(abs(cov - 0.9) <= z_crit(2) * fitted_coverage_sd(0.9, y.size, 300))


@pytest.mark.parametrize("kernel", ["matern52", "rbf"])
def test_equals_gpytorch_likelihood_of_model(kernel: str) -> None:
    """Our Cholesky predictive is gpytorch's likelihood(model(x)) (unit weights)."""
    X, y = _data(150, seed=0)
    e = GPExpert(kernel=kernel).fit(X, y)
    Xt, _ = _data(40, seed=1)
    mean, var = e.predict_moments(Xt)
    with (
        torch.no_grad(),
        gpytorch.settings.fast_pred_var(False),
        gpytorch.settings.max_cholesky_size(10**9),
    ):
        pred = e.model_.likelihood(e.model_(torch.as_tensor(Xt)))
    np.testing.assert_allclose(
        mean, e.y_mean_ + e.y_scale_ * pred.mean.numpy(), rtol=1e-6, atol=1e-8
    )
    np.testing.assert_allclose(var, e.y_scale_**2 * pred.variance.numpy(), rtol=1e-6)


@pytest.mark.parametrize("kernel", ["matern52", "rbf"])
@pytest.mark.parametrize("expert", ["gp", "sparse_gp"])
def test_numpy_path_equals_torch_path_in_six_dimensions(
    kernel: str, expert: str
) -> None:
    """The cached numpy predictive equals the torch one to 1e-8 relative.

    Six inputs as in the building data, unequal weights (EM
    responsibilities), test points inside, at training rows, at the inducing
    points and far outside the unit cube.
    """
    rng = np.random.default_rng(11)
    X = rng.random((300, 6))
    y = np.sin(3 * X[:, 0]) + X[:, 1] * X[:, 2] + 0.1 * rng.standard_normal(300)
    w = rng.uniform(0.01, 1.0, 300)
    if expert == "gp":
        e = GPExpert(kernel=kernel, max_iter=20).fit(X, y, w)
        extra = X[:20]
    else:
        e = SparseGPExpert(kernel=kernel, n_inducing=40, n_steps=60, random_state=0)
        e.fit(X, y, w)
        extra = e.inducing_points_
    Xt = np.vstack([rng.random((60, 6)), rng.uniform(-4.0, 5.0, (60, 6)), extra])
    mean, var = e.predict_moments(Xt)
    with torch.no_grad():
        mean_t, var_t = e.predict_moments_torch(torch.as_tensor(Xt))
    np.testing.assert_allclose(mean, mean_t.numpy(), rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(var, var_t.numpy(), rtol=1e-8)


@pytest.mark.parametrize("kernel", ["matern52", "rbf"])
def test_gradient_finite_at_training_points(kernel: str) -> None:
    """Matérn uses a distance sqrt(r²): its gradient at r = 0 must not be NaN."""
    X, y = _data(60, seed=2)
    e = GPExpert(kernel=kernel).fit(X, y)
    Xq = torch.tensor(X[:5], requires_grad=True)
    mean, var = e.predict_moments_torch(Xq)
    (g,) = torch.autograd.grad(mean.sum() + var.sum(), Xq)
    assert torch.all(torch.isfinite(g))


def test_negative_control_noise_forced_too_small_fails_coverage() -> None:
    X, y = _data(300, seed=seeded(3))
    e = GPExpert().fit(X, y)
    Xt, yt = _data(1500, seed=seeded(4))
    assert _covers(yt, *e.predict_moments(Xt))
    meta, arrays = e.get_state()
    key = "param:likelihood.noise_covar.raw_noise"
    arrays = {**arrays, key: np.full_like(arrays[key], -30.0)}  # σ² -> noise floor
    wrong = expert_from_state(meta, arrays)
    assert wrong.noise_ < 1e-3 * e.noise_
    assert not _covers(yt, *wrong.predict_moments(Xt))


def test_weights_are_relative_noise_precisions() -> None:
    """Uniform weights change nothing; down-weighted noisy rows stop inflating σ²."""
    rng = np.random.default_rng(5)
    X = rng.random((300, 2))
    f = np.sin(3 * X[:, 0]) + X[:, 1] ** 2
    sd = np.where(np.arange(300) < 150, 0.05, 0.5)
    y = f + sd * rng.standard_normal(300)
    full = GPExpert().fit(X, y)
    half = GPExpert().fit(X, y, np.full(300, 0.5))
    Xt, _ = _data(20, seed=50)
    np.testing.assert_allclose(half.predict_moments(Xt)[1], full.predict_moments(Xt)[1])
    w = np.where(np.arange(300) < 150, 1.0, 0.01)
    weighted = GPExpert().fit(X, y, w)
    # σ² ≈ Σ w r² / Σ w = (0.05² + 0.01 · 0.5²) / 1.01 ≈ 0.005, unweighted ≈ 0.126.
    assert full.noise_ == pytest.approx(0.126, rel=0.3)
    assert weighted.noise_ == pytest.approx(0.005, rel=0.5)
    # Near-zero weights are dropped, not given a huge noise.
    w[:100] = 1e-6
    dropped = GPExpert().fit(X, y, w)
    assert dropped._train_x.shape[0] == 200


def test_hyper_subset_is_seeded_and_conditions_on_all_rows() -> None:
    X, y = _data(260, seed=6)
    a = GPExpert(hyper_subset=100, random_state=1).fit(X, y)
    b = GPExpert(hyper_subset=100, random_state=1).fit(X, y)
    assert a._train_x.shape[0] == 260
    Xt, _ = _data(30, seed=7)
    np.testing.assert_array_equal(a.predict_moments(Xt)[1], b.predict_moments(Xt)[1])


@pytest.mark.parametrize(
    ("params", "match"),
    [
        ({"kernel": "linear"}, "kernel"),
        ({"noise_floor": 0.0}, "noise_floor"),
        ({"max_iter": 0}, "max_iter"),
        ({"hyper_subset": 1}, "hyper_subset"),
        ({"max_exact_samples": 2}, "max_exact_samples"),
    ],
)
def test_bad_parameters(params: dict, match: str) -> None:
    X, y = _data(20, seed=8)
    with pytest.raises(ValueError, match=match):
        GPExpert(**params).fit(X, y)


def test_large_cluster_switches_to_sparse_gp_with_a_warning() -> None:
    X, y = _data(80, seed=9)
    e = GPExpert(
        max_exact_samples=50,
        random_state=0,
        sparse_params={"n_inducing": 8, "n_steps": 60, "batch_size": 40},
    )
    with pytest.warns(LargeClusterWarning, match="sparse_gp"):
        e.fit(X, y)
    assert isinstance(e.delegate_, SparseGPExpert)
    assert e.delegate_.inducing_points_.shape == (8, 2)
    meta, arrays = e.get_state()
    clone = expert_from_state(meta, arrays)
    assert isinstance(clone, GPExpert)
    Xt, _ = _data(10, seed=10)
    np.testing.assert_array_equal(
        clone.predict_moments(Xt)[1], e.predict_moments(Xt)[1]
    )
    mean_t, _ = clone.predict_moments_torch(torch.as_tensor(Xt))
    np.testing.assert_allclose(mean_t.numpy(), e.predict_moments(Xt)[0], atol=1e-12)


def test_predict_mean_equals_moments_mean():
    import numpy as np

    from bayes_ccr.ccr.experts import make_expert

    rng = np.random.default_rng(11)
    X = rng.random((120, 3))
    y = np.sin(4 * X[:, 0]) + 0.1 * rng.standard_normal(120)
    gp = make_expert("gp", random_state=0, max_iter=10).fit(X, y)
    Xt = rng.uniform(-1, 2, size=(50, 3))
    np.testing.assert_allclose(
        gp.predict_mean(Xt), gp.predict_moments(Xt)[0], rtol=1e-12
    )
