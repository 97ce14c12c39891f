"""EM refinement (CCR-MM): the training log-likelihood never decreases."""

from __future__ import annotations

import numpy as np
import pytest

from bayes_ccr.ccr import BayesianCCR
from bayes_ccr.ccr.em import log_likelihood, responsibilities
from bayes_ccr.ccr.experts import PolyExpert

POLY5 = {"expert": "poly", "expert_params": {"degree": 5}}


@pytest.mark.parametrize("gate", ["xgboost", "forest", "softmax"])
@pytest.mark.parametrize("n_clusters", [2, 3])
def test_loglik_history_never_decreases(step_train, gate, n_clusters):
    params = {"max_iter": 60} if gate == "softmax" else {"n_estimators": 40}
    model = BayesianCCR(
        gate=gate,
        n_clusters=n_clusters,
        em_iter=5,
        gate_params=params,
        random_state=0,
        **POLY5,
    ).fit(*step_train)
    h = np.asarray(model.loglik_history_)
    assert h.size >= 1
    assert np.all(np.diff(h) >= 0)
    assert model.em_status_ in ("converged", "max_iter", "rejected")
    if model.em_status_ == "rejected":
        assert model.em_rejected_loglik_ < h[-1]


def test_em_improves_a_poor_start(step_train):
    """Three clusters on a two-regime step: EM moves mass and raises ℓ."""
    model = BayesianCCR(
        gate="forest", n_clusters=3, em_iter=5, random_state=0, **POLY5
    ).fit(*step_train)
    assert len(model.loglik_history_) >= 2
    assert model.loglik_history_[-1] > model.loglik_history_[0]


def test_recorded_loglik_is_the_models_training_loglik(step_train):
    X, y = step_train
    model = BayesianCCR(gate="forest", n_clusters=3, em_iter=3, random_state=0, **POLY5)
    model.fit(X, y)
    # The likelihood EM climbs is the mixture's before calibration (the
    # blocked-CV variance factor and gate temperature come after EM).
    d = model.predict_dist(X, calibrated=False)
    np.testing.assert_allclose(
        model.loglik_history_[-1], d.log_prob(y).sum(), rtol=1e-9
    )


class _BadWhenWeighted(PolyExpert):
    """A refit with weights (the M-step) returns a wildly wrong expert."""

    def fit(self, X, y, sample_weight=None):
        if sample_weight is not None:
            y = np.asarray(y) + 50.0
        return super().fit(X, y, sample_weight)


def test_an_m_step_that_lowers_the_loglik_is_undone(step_train, step_test):
    X, y = step_train
    kw = {"gate": "forest", "n_clusters": 2, "random_state": 0}
    base = BayesianCCR(expert=_BadWhenWeighted, **kw).fit(X, y)
    em = BayesianCCR(expert=_BadWhenWeighted, em_iter=4, **kw).fit(X, y)
    assert em.loglik_history_[0] == base.loglik_history_[0]
    assert np.all(np.diff(em.loglik_history_) >= 0)
    # Every expert refit (shifted by +50) was refused; the experts are the originals.
    assert any("expert 0" in s for s in em.em_rejected_steps_)
    assert any("expert 1" in s for s in em.em_rejected_steps_)
    Xs = em.scaler_.transform(step_test[0])
    for a, b in zip(em.experts_, base.experts_, strict=True):
        np.testing.assert_array_equal(
            a.predict_moments(Xs)[0], b.predict_moments(Xs)[0]
        )


def test_em_stops_when_nothing_improves(step_train):
    X, y = step_train
    model = BayesianCCR(
        expert=_BadWhenWeighted,
        gate="xgboost",
        n_clusters=2,
        em_iter=10,
        random_state=0,
    ).fit(X, y)
    assert model.em_status_ in ("rejected", "converged")
    if model.em_status_ == "rejected":
        assert model.em_rejected_loglik_ < model.loglik_history_[-1]


def test_responsibilities_match_bayes_rule():
    G = np.array([[0.5, 0.5], [0.9, 0.1]])
    M = np.array([[0.0, 1.0], [0.0, 1.0]])
    V = np.ones((2, 2))
    y = np.array([0.0, 1.0])
    R = responsibilities(G, M, V, y)
    pdf = np.exp(-0.5 * (y[:, None] - M) ** 2) / np.sqrt(2 * np.pi)
    expected = G * pdf / (G * pdf).sum(axis=1, keepdims=True)
    np.testing.assert_allclose(R, expected)
    np.testing.assert_allclose(
        log_likelihood(G, M, V, y), np.log((G * pdf).sum(1)).sum()
    )
