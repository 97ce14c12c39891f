"""Cluster step: automatic L, explicit L, merging, bad input."""

from __future__ import annotations

import numpy as np
import pytest

from bayes_ccr.ccr.cluster import fit_clusters, merge_small_clusters
from bayes_ccr.data.scaling import RangeScaler, cluster_features
from tests.seeds import seeded


def _scaled(X: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    ys = (y - y.min()) / np.ptp(y)
    return RangeScaler().fit_transform(X), ys


def test_silhouette_finds_two_regimes_of_a_step(step_train):
    X, y = step_train
    res = fit_clusters(*_scaled(X, y), random_state=0)
    assert res.n_clusters == 2
    # Each cluster is one side of the step (x0 > 0.5), up to a few noisy rows.
    side = (X[:, 0] > 0.5).astype(int)
    agree = np.mean(res.labels == side)
    assert agree > 0.97
    # Labels are ordered by the target centre: cluster 1 is the upper regime.
    assert y[res.labels == 1].mean() > y[res.labels == 0].mean()


def test_three_regimes_give_three_clusters():
    rng = np.random.default_rng(seeded(3))
    X = rng.uniform(size=(600, 2))
    y = np.select([X[:, 0] < 1 / 3, X[:, 0] < 2 / 3], [0.0, 4.0], 8.0)
    y = y + 0.1 * rng.standard_normal(600)
    assert fit_clusters(*_scaled(X, y), random_state=0).n_clusters == 3


def test_no_structure_gives_one_cluster():
    """Negative control: Gaussian noise in (x, y) has no regimes."""
    rng = np.random.default_rng(seeded(4))
    X = rng.standard_normal((300, 2))
    y = rng.standard_normal(300)
    res = fit_clusters(*_scaled(X, y), random_state=seeded(5), weight=1.0)
    assert res.n_clusters == 1
    # Noise scores like its own null reference; a threshold on the silhouette
    # alone (the rule before the reference) would split it on some seeds.
    excess = [res.scores[L] - res.reference_scores[L] for L in res.scores]
    assert max(excess) < 0.1


def test_step_exceeds_its_null_reference(step_train):
    """A real regime beats the Gaussian reference by more than the margin."""
    res = fit_clusters(*_scaled(*step_train), random_state=seeded(6))
    assert res.scores[2] - res.reference_scores[2] > 0.1
    # The rule has teeth: with a margin no structure can pass, a step is one cluster.
    strict = fit_clusters(*_scaled(*step_train), random_state=seeded(6), min_excess=1.0)
    assert strict.n_clusters == 1


def test_given_n_clusters_and_seed_reproducible(step_train):
    Xs, ys = _scaled(*step_train)
    a = fit_clusters(Xs, ys, 4, random_state=5)
    b = fit_clusters(Xs, ys, 4, random_state=5)
    assert a.n_clusters == 4
    np.testing.assert_array_equal(a.labels, b.labels)
    assert set(np.unique(a.labels)) == {0, 1, 2, 3}


@pytest.mark.parametrize("bad", [0, -1])
def test_n_clusters_below_one_raises(step_train, bad):
    with pytest.raises(ValueError, match="n_clusters must be >= 1"):
        fit_clusters(*_scaled(*step_train), bad)


def test_n_clusters_not_int_raises(step_train):
    with pytest.raises(TypeError, match="n_clusters"):
        fit_clusters(*_scaled(*step_train), 2.5)  # type: ignore[arg-type]


def test_merge_small_cluster_into_nearest():
    Z = np.array([[0.0], [0.1], [0.2], [5.0], [5.1], [5.2], [5.3], [0.15]])
    labels = np.array([0, 0, 0, 1, 1, 1, 1, 2])
    new, merges = merge_small_clusters(labels, Z, min_size=2)
    assert merges == [(1, 3)]
    np.testing.assert_array_equal(new, [0, 0, 0, 1, 1, 1, 1, 0])


def test_cluster_features_weight_is_ten_d(step_train):
    Xs, ys = _scaled(*step_train)
    Z = cluster_features(Xs, ys)
    np.testing.assert_allclose(Z[:, -1], 20.0 * ys)
