"""Eqn 28 scaling: min-max, invertible, robust to constant columns, serialisable."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from sklearn.exceptions import NotFittedError

from bayes_ccr.data import RangeScaler, cluster_features, cluster_weight


def test_known_values():
    X = np.array([[0.0, 10.0], [5.0, 20.0], [10.0, 30.0]])
    z = RangeScaler().fit_transform(X)
    np.testing.assert_allclose(z, [[0, 0], [0.5, 0.5], [1, 1]])


def test_constant_column_maps_to_zero_and_inverts():
    X = np.array([[3.0, 1.0], [3.0, 2.0], [3.0, 4.0]])
    sc = RangeScaler().fit(X)
    z = sc.transform(X)
    assert np.all(z[:, 0] == 0.0)
    assert sc.constant_.tolist() == [True, False]
    np.testing.assert_allclose(sc.inverse_transform(z), X)


@given(
    arrays(
        np.float64,
        st.tuples(st.integers(1, 20), st.integers(1, 5)),
        elements=st.floats(-1e6, 1e6, allow_nan=False),
    )
)
def test_round_trip_property(X):
    sc = RangeScaler().fit(X)
    z = sc.transform(X)
    assert np.all(z >= -1e-9)
    assert np.all(z <= 1 + 1e-9)
    np.testing.assert_allclose(sc.inverse_transform(z), X, rtol=1e-9, atol=1e-6)


def test_serialisation_round_trip():
    rng = np.random.default_rng(0)
    X = rng.normal(size=(30, 4))
    sc = RangeScaler().fit(X)
    again = RangeScaler.from_dict(json.loads(json.dumps(sc.to_dict())))
    np.testing.assert_array_equal(again.transform(X), sc.transform(X))


def test_bad_inputs():
    with pytest.raises(NotFittedError):
        RangeScaler().transform(np.zeros((2, 2)))
    with pytest.raises(ValueError, match="NaN"):
        RangeScaler().fit(np.array([[1.0], [np.nan]]))
    sc = RangeScaler().fit(np.zeros((3, 2)) + np.arange(3)[:, None])
    with pytest.raises(ValueError, match="3 columns, the scaler was fitted on 2"):
        sc.transform(np.zeros((1, 3)))
    with pytest.raises(ValueError, match="invalid scaler data"):
        RangeScaler.from_dict({"min": [0.0], "scale": [0.0], "constant": [False]})
    with pytest.raises(ValueError, match="invalid scaler data"):
        RangeScaler.from_dict({"min": [0.0]})


def test_cluster_features_weight():
    Xs = np.array([[0.0, 1.0], [1.0, 0.0]])
    ys = np.array([0.0, 1.0])
    assert cluster_weight(2) == 20.0
    F = cluster_features(Xs, ys)
    np.testing.assert_array_equal(F[:, 2], [0.0, 20.0])
    np.testing.assert_array_equal(cluster_features(Xs, ys, weight=1.0)[:, 2], ys)
    with pytest.raises(ValueError, match="2 rows but y has 3"):
        cluster_features(Xs, np.zeros(3))
