"""BNN expert: isolation of pyro/torch state, mixture predictive, parameters."""

from __future__ import annotations

import numpy as np
import pyro
import pytest
import torch

from bayes_ccr.ccr.experts import BNNExpert, SparseGPExpert
from bayes_ccr.ccr.predictive import MixturePredictive

QUICK = {"n_steps": 60, "n_draws": 20}


def _data(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    X = rng.random((n, 2))
    return X, np.sin(3 * X[:, 0]) + 0.2 * rng.standard_normal(n)


def test_param_store_and_global_torch_rng_are_untouched() -> None:
    X, y = _data(50, seed=0)
    pyro.clear_param_store()
    pyro.param("user_param", torch.tensor(1.5))
    torch.manual_seed(123)
    expected_next = torch.rand(3)
    torch.manual_seed(123)
    a = BNNExpert(random_state=1, **QUICK).fit(X, y)
    SparseGPExpert(random_state=1, n_steps=5, n_inducing=4).fit(X, y)
    np.testing.assert_array_equal(torch.rand(3).numpy(), expected_next.numpy())
    assert list(pyro.get_param_store().keys()) == ["user_param"]
    assert float(pyro.param("user_param").detach()) == 1.5
    # A second BNN trained in between does not change the first one.
    Xt, _ = _data(10, seed=1)
    before = a.predict_moments(Xt)
    BNNExpert(random_state=2, **QUICK).fit(X, -y)
    for u, v in zip(a.predict_moments(Xt), before, strict=True):
        np.testing.assert_array_equal(u, v)
    pyro.clear_param_store()


def test_predict_dist_is_the_equal_weight_mixture_over_draws() -> None:
    X, y = _data(60, seed=2)
    e = BNNExpert(random_state=0, **QUICK).fit(X, y)
    Xt, _ = _data(7, seed=3)
    dist = e.predict_dist(Xt)
    assert isinstance(dist, MixturePredictive)
    assert dist.n_components == QUICK["n_draws"]
    np.testing.assert_allclose(dist.weights, 1.0 / QUICK["n_draws"])
    # Component means are the network outputs of each stored draw.
    d = e.draws_
    hidden = np.tanh(np.einsum("nd,sdh->snh", Xt, d["W1"]) + d["b1"][:, None])
    f = np.einsum("snh,sh->sn", hidden, d["W2"]) + d["b2"][:, None]
    np.testing.assert_allclose(dist.means, (e.y_mean_ + e.y_scale_ * f).T, rtol=1e-12)
    np.testing.assert_allclose(
        dist.variances, np.broadcast_to((e.y_scale_ * d["sigma"]) ** 2, (7, 20))
    )
    assert e.draws_["W1"].shape == (20, 2, e.n_hidden)


def test_fit_is_finite_on_a_constant_target() -> None:
    X, _ = _data(30, seed=4)
    e = BNNExpert(random_state=0, **QUICK).fit(X, np.full(30, 2.0))
    mean, var = e.predict_moments(X)
    assert np.all(np.isfinite(mean))
    assert np.all(var > 0)


@pytest.mark.parametrize(
    ("params", "match"),
    [
        ({"n_hidden": 0}, "n_hidden"),
        ({"n_steps": 1.5}, "n_steps"),
        ({"n_draws": 1}, "n_draws"),
        ({"prior_scale": -1.0}, "prior_scale"),
        ({"lr": 0.0}, "lr"),
    ],
)
def test_bad_parameters(params: dict, match: str) -> None:
    X, y = _data(20, seed=5)
    with pytest.raises(ValueError, match=match):
        BNNExpert(**params).fit(X, y)
