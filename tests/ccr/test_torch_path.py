"""Torch path: same numbers as numpy, gradients through scaler, gate and experts."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from bayes_ccr.ccr import BayesianCCR

POLY5 = {"expert": "poly", "expert_params": {"degree": 5}}


@pytest.fixture(scope="module", params=["softmax", "xgboost"])
def model(request, step_train):
    X, y = step_train
    X = X * np.array([10.0, 2.0]) + np.array([-5.0, 1.0])  # raw units, not [0, 1]
    gp = {"max_iter": 80} if request.param == "softmax" else {"n_estimators": 40}
    return BayesianCCR(gate=request.param, gate_params=gp, random_state=0, **POLY5).fit(
        X, y
    )


def _points() -> np.ndarray:
    rng = np.random.default_rng(7)
    return rng.uniform(size=(40, 2)) * np.array([10.0, 2.0]) + np.array([-5.0, 1.0])


def test_torch_moments_equal_numpy(model):
    Xn = _points()
    d = model.predict_dist(Xn)
    mean, var = model.predict_moments_torch(torch.tensor(Xn, dtype=torch.float64))
    np.testing.assert_allclose(mean.detach().numpy(), d.mean, atol=1e-6, rtol=0)
    np.testing.assert_allclose(var.detach().numpy(), d.var, atol=1e-6, rtol=0)


def test_softmax_path_gradient_equals_finite_differences(model):
    if model.gate != "softmax":
        pytest.skip("tree gates are constant in x; covered by the next test")
    x = torch.tensor(_points()[:4], dtype=torch.float64, requires_grad=True)

    def f(x):
        return model.predict_moments_torch(x)

    assert torch.autograd.gradcheck(f, (x,), eps=1e-6, atol=1e-5, rtol=1e-4)


def test_gradient_matches_numpy_finite_differences(model):
    """d mean / d x by autograd vs central differences of the numpy ``predict``."""
    Xn = _points()[:10]
    x = torch.tensor(Xn, dtype=torch.float64, requires_grad=True)
    mean, _ = model.predict_moments_torch(x)
    (grad,) = torch.autograd.grad(mean.sum(), x)
    h = 1e-6
    fd = np.empty_like(Xn)
    for j in range(2):
        e = np.zeros(2)
        e[j] = h
        fd[:, j] = (model.predict(Xn + e) - model.predict(Xn - e)) / (2 * h)
    np.testing.assert_allclose(grad.numpy(), fd, atol=1e-4, rtol=1e-4)
    assert np.abs(fd).max() > 0.1  # the check is not vacuous


def test_torch_input_checks(model):
    with pytest.raises(TypeError, match=r"torch\.Tensor"):
        model.predict_moments_torch(_points())
    with pytest.raises(ValueError, match="n_samples, 2"):
        model.predict_moments_torch(torch.zeros(3, 3, dtype=torch.float64))
