"""The fast paths of ``predict_dist`` give the numbers of the paths they replace.

- The forest gate predicts through scikit-learn's compiled trees rebuilt from
  its node arrays: equal bit for bit to the numpy traversal kept as the
  reference, and damaged node arrays are refused rather than read out of
  bounds.
- The forest traverses its rows in the order of its most used feature and
  puts them back: every row's probabilities are those of any other order.
- The experts are evaluated in row blocks: ``predict_dist`` equals the mixture
  built by hand from unblocked expert calls, for every gate and gating.
- The sparse GP's numpy path (one product for the squared distances, two
  triangular products, S = R Rᵀ) equals the textbook formulas with two full
  products, for both kernels; dropping a term fails the same check.
"""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.ensemble import RandomForestClassifier

from bayes_ccr.ccr import BayesianCCR
from bayes_ccr.ccr.experts import make_expert
from bayes_ccr.ccr.experts.kernels import (
    cross_kernel_points,
    kernel_numpy,
    unit_cross_kernel,
)
from bayes_ccr.ccr.gates import gate_from_state, make_gate
from bayes_ccr.ccr.gates.trees import (
    SORTED_TRAVERSAL_ROWS,
    forest_arrays,
    forest_predict,
    forest_predict_reference,
    forest_trees,
)
from bayes_ccr.ccr.predicting import BLOCK_ROWS
from bayes_ccr.ccr.predictive import MixturePredictive
from bayes_ccr.ccr.structure import tempered
from tests.seeds import seeded


def _forest(seed: int, n_classes: int = 3) -> tuple[dict, np.ndarray, object]:
    rng = np.random.default_rng(seed)
    X = rng.uniform(-1.0, 2.0, size=(400, 4))
    lab = (X[:, 0] > 0.5).astype(int) + (X[:, 1] * X[:, 2] > 0.3).astype(int)
    lab = lab % n_classes
    rf = RandomForestClassifier(
        n_estimators=12, max_depth=6, random_state=seed % 1000, n_jobs=1
    ).fit(X, lab)
    return forest_arrays(rf, n_classes), rng.uniform(-1.5, 2.5, size=(300, 4)), rf


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_compiled_forest_equals_reference_bit_for_bit(seed):
    nodes, Xt, rf = _forest(seeded(seed))
    # Rows on the thresholds too: the float32 split test decides them.
    Xt[:40, 0] = nodes["threshold"][nodes["feature"] == 0][:1]
    trees = forest_trees(nodes, Xt.shape[1])
    assert [t.max_depth for t in trees] == [e.tree_.max_depth for e in rf.estimators_]
    fast = forest_predict(nodes, Xt, trees)
    np.testing.assert_array_equal(fast, forest_predict_reference(nodes, Xt))
    np.testing.assert_allclose(fast, rf.predict_proba(Xt), atol=1e-12)


@pytest.mark.parametrize(
    ("field", "value"),
    [("feature", 4), ("feature", -1), ("left", 0), ("right", 10**6)],
)
def test_damaged_forest_arrays_are_refused(field, value):
    nodes, Xt, _ = _forest(seeded(3))
    bad = {k: v.copy() for k, v in nodes.items()}
    inner = np.flatnonzero(bad["left"] >= 0)
    bad[field][inner[1]] = value  # not the root: child 0 would also be "before"
    with pytest.raises(ValueError, match="not trees"):
        forest_trees(bad, Xt.shape[1])


def test_damaged_saved_forest_gate_is_refused_on_load():
    rng = np.random.default_rng(seeded(8))
    X = rng.uniform(size=(200, 3))
    gate = make_gate("forest", random_state=0, n_estimators=5)
    meta, arrays = gate.fit(X, (X[:, 0] > 0.5).astype(int), n_classes=2).get_state()
    arrays = {k: v.copy() for k, v in arrays.items()}
    arrays["feature"][arrays["left"] >= 0] = 3  # X has 3 features: 0..2
    with pytest.raises(ValueError, match="not trees over 3 features"):
        gate_from_state(meta, arrays)


def test_forest_gate_recompiles_after_refit():
    rng = np.random.default_rng(seeded(4))
    X = rng.uniform(size=(300, 3))
    gate = make_gate("forest", random_state=0, n_estimators=10)
    gate.fit(X, (X[:, 0] > 0.5).astype(int), n_classes=2)
    first = gate.predict_proba(X)
    gate.fit(X, (X[:, 1] > 0.5).astype(int), n_classes=2)
    fresh = gate_from_state(*gate.get_state())  # compiles its own trees
    np.testing.assert_array_equal(gate.predict_proba(X), fresh.predict_proba(X))
    assert not np.array_equal(first, gate.predict_proba(X))


def _by_hand(model: BayesianCCR, X: np.ndarray, calibrated: bool) -> MixturePredictive:
    """The mixture of the experts called once on all rows (no row blocks)."""
    Xs = model.scaler_.transform(X)
    G = model.gate_.predict_proba(Xs)
    tau = model.gate_temperature_ if calibrated else 1.0
    if model.gating == "hard":
        W = np.eye(G.shape[1])[np.argmax(G, axis=1)]
    elif model.gate_name_ == "softmax":
        W = model.gate_.predict_proba(Xs, temperature=tau)
    else:
        W = tempered(G, tau) if tau != 1.0 else G
    mv = [e.predict_moments(Xs) for e in model.experts_]
    M = np.column_stack([m for m, _ in mv])
    V = np.column_stack([v for _, v in mv])
    return MixturePredictive(W, M, V * model.variance_scales_ if calibrated else V)


@pytest.fixture(scope="module")
def data():
    rng = np.random.default_rng(seeded(6))
    X = rng.uniform(size=(260, 3))
    y = np.where(X[:, 0] > 0.5, 2.0, 0.0) + np.sin(3 * X[:, 1])
    y = y + 0.1 * rng.standard_normal(260)
    # More rows than one block, and a ragged last block.
    Xt = rng.uniform(size=(BLOCK_ROWS + 77, 3))
    return X, y, Xt


@pytest.mark.parametrize(
    ("gate", "gating"),
    [("softmax", "soft"), ("forest", "soft"), ("xgboost", "soft"), ("forest", "hard")],
)
def test_predict_dist_equals_unblocked_mixture(data, gate, gating):
    X, y, Xt = data
    model = BayesianCCR(
        expert="poly",
        gate=gate,
        gating=gating,
        n_clusters=2,
        calibration="blocked_cv",
        random_state=0,
    ).fit(X, y)
    # A gate temperature away from 1 exercises the tempered weights.
    model.gate_temperature_ = 0.7
    for calibrated in (True, False):
        d, ref = (
            model.predict_dist(Xt, calibrated=calibrated),
            _by_hand(model, Xt, calibrated),
        )
        for a, b in ((d.weights, ref.weights), (d.means, ref.means)):
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)
        np.testing.assert_allclose(d.variances, ref.variances, rtol=1e-12)
    np.testing.assert_allclose(
        model.predict(Xt), model.predict_dist(Xt).mean, rtol=0, atol=1e-12
    )


def test_lean_row_blocks_equal_small_batches(data):
    """The lean numpy twin's row blocks (``lean.predictor.BLOCK_ROWS``) give the
    numbers of batches below one block, and ``predict_dist``'s."""
    from bayes_ccr.ccr.lean.predictor import BLOCK_ROWS as LEAN_ROWS

    X, y, _ = data
    model = BayesianCCR(expert="gp", gate="softmax", n_clusters=2, random_state=0).fit(
        X, y
    )
    lean = model.lean()
    rng = np.random.default_rng(seeded(7))
    Xt = rng.uniform(size=(2 * LEAN_ROWS + 31, 3))
    small = [Xt[s : s + 97] for s in range(0, Xt.shape[0], 97)]
    W, M, V = lean.components(Xt)
    parts = [lean.components(x) for x in small]
    for got, k in ((W, 0), (M, 1), (V, 2)):
        want = np.concatenate([p[k] for p in parts])
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
    mean, grad = lean.mean_and_grad(Xt)
    np.testing.assert_allclose(
        mean, np.concatenate([lean.mean(x) for x in small]), rtol=0, atol=1e-12
    )
    np.testing.assert_allclose(
        grad,
        np.concatenate([lean.mean_and_grad(x)[1] for x in small]),
        rtol=1e-10,
        atol=1e-10,
    )
    d = model.predict_dist(Xt)
    np.testing.assert_allclose(M, d.means, rtol=0, atol=1e-8)
    np.testing.assert_allclose(V, d.variances, rtol=1e-8)
    np.testing.assert_allclose(lean.mean(Xt), d.mean, rtol=0, atol=1e-8)


def test_forest_rows_in_any_order_give_the_same_probabilities():
    nodes, Xt, _ = _forest(seeded(9))
    trees = forest_trees(nodes, Xt.shape[1])
    assert trees is not None
    perm = np.random.default_rng(seeded(10)).permutation(Xt.shape[0])
    P = forest_predict(nodes, Xt, trees)
    np.testing.assert_array_equal(forest_predict(nodes, Xt[perm], trees), P[perm])
    # One row at a time, and a batch below the sorting threshold (traversed in
    # the given order): no other row enters a row's result.
    np.testing.assert_array_equal(
        np.vstack([forest_predict(nodes, Xt[i : i + 1], trees) for i in range(5)]),
        P[:5],
    )
    small = SORTED_TRAVERSAL_ROWS - 1
    assert Xt.shape[0] >= SORTED_TRAVERSAL_ROWS  # the full batch is sorted
    np.testing.assert_array_equal(forest_predict(nodes, Xt[:small], trees), P[:small])


@pytest.mark.parametrize("informative", [2, 1])
def test_forest_sort_feature_is_the_most_used_split(informative):
    rng = np.random.default_rng(seeded(11))
    X = rng.uniform(size=(500, 4))
    # Only one feature carries the label and every split may use it
    # (max_features=None), so every tree splits on it first. With sklearn's
    # default max_features="sqrt" half the roots cannot see it, and at base
    # seed 7 feature 0 came out first: that was not a test of the rule.
    rf = RandomForestClassifier(
        n_estimators=8, max_depth=4, max_features=None, random_state=0
    ).fit(X, (X[:, informative] > 0.4).astype(int))
    trees = forest_trees(forest_arrays(rf, 2), 4)
    assert trees is not None
    assert trees.sort_feature == informative
    assert len(trees) == 8


@pytest.mark.parametrize("kernel", ["matern52", "rbf"])
def test_unit_cross_kernel_equals_the_kernel(kernel):
    rng = np.random.default_rng(seeded(12))
    X, Z = rng.uniform(size=(70, 3)), rng.uniform(size=(20, 3))
    ls, os_, c = rng.uniform(0.2, 2.0, size=3), 1.7, Z.mean(axis=0)
    K = unit_cross_kernel(kernel, X, cross_kernel_points(kernel, Z, ls, c), ls, c)
    assert K.shape == (70, 20)
    assert K.flags.f_contiguous  # what dtrmm(side=1) takes without a copy
    np.testing.assert_allclose(
        os_ * K, kernel_numpy(kernel, X, Z, ls, os_, c), rtol=1e-13, atol=1e-15
    )
    # A point on itself: distance zero (clamped at 0, never a NaN from sqrt).
    K0 = unit_cross_kernel(kernel, Z, cross_kernel_points(kernel, Z, ls, c), ls, c)
    np.testing.assert_allclose(np.diag(K0), 1.0, rtol=0, atol=1e-12)


def _sparse_textbook(e, X: np.ndarray, *, drop_s: bool = False):
    """mean = c + T m, var = os + jitter + rowsum((T S) ∘ T) − rowsum(T ∘ T) + σ²,
    T = K_xu L⁻ᵀ: the two full products the fast path replaced."""
    c = e._np
    K = kernel_numpy(
        e.kernel, X, c["inducing"], c["lengthscale"], c["outputscale"], c["center"]
    )
    T = K @ c["L_inv_T"]
    TS = T @ (np.zeros_like(c["S"]) if drop_s else c["S"])
    quad = np.sum(TS * T, axis=1) - np.sum(T * T, axis=1)
    var = c["outputscale"] + c["jitter"] + quad + c["noise"]
    return e.y_mean_ + e.y_scale_ * (c["const"] + T @ c["m"]), e.y_scale_**2 * var


@pytest.mark.parametrize("kernel", ["matern52", "rbf"])
def test_sparse_gp_fast_path_equals_the_textbook_formulas(kernel):
    rng = np.random.default_rng(seeded(13))
    X = rng.uniform(size=(300, 3))
    y = np.sin(4 * X[:, 0]) + X[:, 1] ** 2 + 0.05 * rng.standard_normal(300)
    e = make_expert("sparse_gp", kernel=kernel, n_inducing=24, random_state=0)
    e.fit(X, y)
    Xt = rng.uniform(-0.2, 1.2, size=(150, 3))
    mean, var = e.predict_moments(Xt)
    ref_m, ref_v = _sparse_textbook(e, Xt)
    np.testing.assert_allclose(mean, ref_m, rtol=0, atol=1e-10 * np.abs(ref_m).max())
    np.testing.assert_allclose(var, ref_v, rtol=1e-10)
    # Negative control: the same check fails without the q(u) covariance term.
    _, wrong_v = _sparse_textbook(e, Xt, drop_s=True)
    assert not np.allclose(var, wrong_v, rtol=1e-6)
