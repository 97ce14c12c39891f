"""scikit-learn estimator checks for BayesianCCR (poly experts keep them fast).

All checks that apply pass; none is expected to fail (``expected_failed_checks``
is empty).  NaN inputs are rejected on purpose (``allow_nan`` tag False).
"""

from __future__ import annotations

from sklearn.utils.estimator_checks import parametrize_with_checks

from bayes_ccr.ccr import BayesianCCR

EXPECTED_FAILED: dict[str, str] = {}


@parametrize_with_checks(
    [
        BayesianCCR(expert="poly", expert_params={"degree": 2}, random_state=0),
        BayesianCCR(
            gate="forest",
            expert="poly",
            n_clusters=2,
            expert_params={"degree": 1},
            gate_params={"n_estimators": 10},
            random_state=0,
        ),
    ],
    expected_failed_checks=lambda est: EXPECTED_FAILED,
)
def test_sklearn_compatible(estimator, check):
    check(estimator)


def test_clone_keeps_every_hyperparameter():
    from sklearn.base import clone

    est = BayesianCCR(
        gate="softmax", expert="gp", n_clusters=3, em_iter=2, random_state=7
    )
    twin = clone(est)
    assert twin is not est
    assert twin.get_params() == est.get_params()
    # The checks above run with nothing expected to fail; keep it that way.
    assert EXPECTED_FAILED == {}
