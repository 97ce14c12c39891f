"""Gates: probabilities, accuracy, soft labels, edge cases, torch gradient, state."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from sklearn.ensemble import RandomForestClassifier
from sklearn.exceptions import NotFittedError

from bayes_ccr.ccr.gates import gate_from_state, make_gate
from bayes_ccr.ccr.gates.trees import forest_arrays, forest_predict
from tests.seeds import seeded

NAMES = ["xgboost", "forest", "softmax"]


def _separable(n: int = 400, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    X = rng.uniform(size=(n, 3))
    labels = (X[:, 0] > 0.5).astype(int) + (X[:, 1] > 0.6).astype(int)
    return X, labels


@pytest.fixture(scope="module", params=NAMES)
def fitted(request):
    X, lab = _separable(seed=seeded(0))
    gate = make_gate(request.param, random_state=1, **_fast(request.param))
    return gate.fit(X, lab, n_classes=3), X, lab


def _fast(name: str) -> dict:
    return {"max_iter": 100} if name == "softmax" else {"n_estimators": 30}


@settings(max_examples=30, deadline=None)
@given(X=arrays(np.float64, (7, 3), elements=st.floats(-3.0, 4.0)))
def test_rows_sum_to_one_anywhere(fitted, X):
    gate = fitted[0]
    P = gate.predict_proba(X)
    assert P.shape == (7, 3)
    assert np.all(P >= 0)
    np.testing.assert_allclose(P.sum(axis=1), 1.0, atol=1e-12)


def test_accuracy_on_separable_data(fitted):
    gate, _, _ = fitted
    X, lab = _separable(1000, seed=seeded(9))  # held out
    acc = np.mean(gate.predict_proba(X).argmax(axis=1) == lab)
    # Only rows within a few percent of the two boundaries can be misclassified.
    assert acc > 0.95


@pytest.mark.parametrize("name", NAMES)
def test_soft_labels_match_hard_labels_argmax(name):
    X, lab = _separable()
    R = np.full((X.shape[0], 3), 0.15)
    R[np.arange(X.shape[0]), lab] = 0.7
    gate = make_gate(name, random_state=2, **_fast(name)).fit(X, R)
    Xt, lt = _separable(500, seed=seeded(3))
    P = gate.predict_proba(Xt)
    assert np.mean(P.argmax(axis=1) == lt) > 0.9
    # Soft targets of 0.7 are not pushed to certainty (negative control: hard labels).
    hard = make_gate(name, random_state=2, **_fast(name)).fit(X, lab)
    assert P.max(axis=1).mean() < hard.predict_proba(Xt).max(axis=1).mean()


@pytest.mark.parametrize("name", NAMES)
def test_single_class_gives_constant_gate(name):
    X, _ = _separable(50)
    gate = make_gate(name, random_state=0).fit(X, np.full(50, 1), n_classes=3)
    np.testing.assert_array_equal(gate.predict_proba(X[:4]), np.tile([0, 1, 0], (4, 1)))


def test_state_round_trip_is_exact(fitted):
    gate, X, _ = fitted
    meta, arrays_ = gate.get_state()
    assert all(a.dtype != object for a in arrays_.values())
    back = gate_from_state(meta, arrays_)
    np.testing.assert_array_equal(back.predict_proba(X), gate.predict_proba(X))


def test_forest_node_arrays_reproduce_sklearn():
    X, lab = _separable(300)
    rf = RandomForestClassifier(n_estimators=15, random_state=0, n_jobs=1).fit(X, lab)
    Xt, _ = _separable(200, seed=5)
    np.testing.assert_allclose(
        forest_predict(forest_arrays(rf, 3), Xt), rf.predict_proba(Xt), atol=1e-12
    )


def test_softmax_gradient_equals_finite_differences():
    X, lab = _separable(200)
    gate = make_gate("softmax", random_state=0, hidden=8, max_iter=50).fit(X, lab)
    x0 = torch.tensor(X[:5], dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(
        gate.predict_proba_torch, (x0,), eps=1e-6, atol=1e-6
    )
    np.testing.assert_allclose(
        gate.predict_proba_torch(x0).detach().numpy(),
        gate.predict_proba(X[:5]),
        atol=1e-12,
    )


def test_softmax_same_seed_same_gate():
    X, lab = _separable(200)
    a = make_gate("softmax", random_state=4, max_iter=30).fit(X, lab)
    b = make_gate("softmax", random_state=4, max_iter=30).fit(X, lab)
    np.testing.assert_array_equal(a.predict_proba(X), b.predict_proba(X))


def test_unknown_gate_and_param_raise():
    with pytest.raises(ValueError, match="unknown gate 'svm'"):
        make_gate("svm")
    with pytest.raises(ValueError, match="unknown gate_params"):
        make_gate("forest", depth=3)


def test_bad_input_raises(fitted):
    gate = make_gate(fitted[0].name)
    with pytest.raises(NotFittedError):
        gate.predict_proba(np.zeros((2, 3)))
    fitted_gate = fitted[0]
    with pytest.raises(ValueError, match="features"):
        fitted_gate.predict_proba(np.zeros((2, 4)))
    with pytest.raises(ValueError, match="NaN"):
        fitted_gate.predict_proba(np.full((2, 3), np.nan))
    X, lab = _separable(20)
    with pytest.raises(ValueError, match="must sum to 1"):
        gate.fit(X, np.full((20, 2), 0.7))
    with pytest.raises(ValueError, match="labels must be >= 0"):
        gate.fit(X, -lab - 1)
