"""Baselines for the paper's Table 1/2 comparisons, with the same ``predict_dist`` API.

Every baseline is a scikit-learn regressor with ``fit``, ``predict`` (the
predictive mean) and ``predict_dist`` returning a predictive object of
:mod:`bayes_ccr.ccr.predictive` (observation noise included).  Two kinds:

* :class:`SingleExpertRegressor` — one CCR expert on all the data, with its own
  Bayesian uncertainty: the single exact GP (``"gp"``), the single Bayesian
  neural network (``"bnn"``), and Bayesian polynomials (``"poly9"``: degree 9,
  the paper's degree; ``"poly2"``: the Bayesian-ridge quadratic of the issue's
  reference figures).  Inputs are min-max scaled as in CCR (Eqn 28).  With many
  inputs a full degree-9 polynomial has too many terms (13 inputs: 497,420);
  the poly expert then uses its documented "additive" set (pure powers up to
  the degree plus pairwise products), so "poly9" on GSHP is that capped set.
* :class:`ResidualGaussianRegressor` — a point predictor (random forest,
  XGBoost, k-nearest neighbours, MLP) with a **residual-based** Gaussian:
  N(f(x), s²), where s² is the mean squared *out-of-fold* residual over
  ``n_folds`` contiguous folds of the training rows (``KFold`` without
  shuffling, so on time series the residuals measure the error on an unseen
  block, not on interpolated neighbours).  The variance is homoscedastic: this
  is the honest, simple uncertainty such models come with; quantile forests
  and quantile boosting are not used here (the issue's reference numbers show
  them under-covering badly under blocked CV).

:func:`make_baseline` builds them by name; :data:`BASELINES` lists the names.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
from sklearn.base import BaseEstimator, RegressorMixin, clone
from sklearn.model_selection import KFold
from sklearn.utils.validation import check_is_fitted, validate_data

from bayes_ccr.ccr.cluster import _seed_int
from bayes_ccr.ccr.predictive import GaussianPredictive, MixturePredictive
from bayes_ccr.data.scaling import RangeScaler

if TYPE_CHECKING:
    import numpy.typing as npt

__all__ = [
    "BASELINES",
    "ResidualGaussianRegressor",
    "SingleExpertRegressor",
    "make_baseline",
]


class SingleExpertRegressor(RegressorMixin, BaseEstimator):
    """One CCR expert fitted on all rows (min-max scaled inputs).

    Parameters
    ----------
    expert : {"gp", "sparse_gp", "bnn", "poly"}
    expert_params : dict or None
    random_state : int or None
    """

    def __init__(
        self,
        expert: str = "gp",
        expert_params: dict[str, Any] | None = None,
        random_state: int | None = None,
    ) -> None:
        self.expert = expert
        self.expert_params = expert_params
        self.random_state = random_state

    def fit(self, X: npt.ArrayLike, y: npt.ArrayLike) -> SingleExpertRegressor:
        """Scale X, fit the expert; returns self."""
        from bayes_ccr.ccr.experts import EXPERTS, make_expert

        if self.expert not in EXPERTS:
            raise ValueError(
                f"unknown expert {self.expert!r}; choose one of {sorted(EXPERTS)}"
            )
        Xa, ya = validate_data(self, X, y, y_numeric=True, dtype=np.float64)
        self.scaler_ = RangeScaler().fit(Xa)
        params = dict(self.expert_params or {})
        if self.random_state is not None:
            params.setdefault("random_state", _seed_int(self.random_state))
        self.expert_ = make_expert(self.expert, **params).fit(
            self.scaler_.transform(Xa), ya
        )
        return self

    def predict_dist(self, X: npt.ArrayLike) -> GaussianPredictive | MixturePredictive:
        """The expert's predictive (Gaussian, or a mixture over BNN draws)."""
        check_is_fitted(self, "expert_")
        Xa = validate_data(self, X, reset=False, dtype=np.float64)
        return self.expert_.predict_dist(self.scaler_.transform(Xa))

    def predict(self, X: npt.ArrayLike) -> np.ndarray:
        """Predictive mean."""
        return np.asarray(self.predict_dist(X).mean)


class ResidualGaussianRegressor(RegressorMixin, BaseEstimator):
    """Point predictor + Gaussian from out-of-fold residuals (contiguous folds).

    Parameters
    ----------
    estimator : sklearn regressor
        Cloned and fitted on all rows for the mean, and once per fold for the
        out-of-fold residuals.
    n_folds : int
        Contiguous folds (no shuffling) for the residuals.

    Attributes
    ----------
    estimator_ : fitted regressor
    residual_var_ : float
        Mean squared out-of-fold residual, the predictive variance.
    """

    def __init__(self, estimator: Any = None, n_folds: int = 5) -> None:
        self.estimator = estimator
        self.n_folds = n_folds

    def fit(self, X: npt.ArrayLike, y: npt.ArrayLike) -> ResidualGaussianRegressor:
        """Fit the mean model and the residual variance; returns self."""
        if self.estimator is None:
            raise ValueError("estimator must be a scikit-learn regressor, got None")
        if int(self.n_folds) < 2:
            raise ValueError(f"n_folds must be >= 2, got {self.n_folds}")
        Xa, ya = validate_data(self, X, y, y_numeric=True, dtype=np.float64)
        n_folds = min(int(self.n_folds), Xa.shape[0])
        if n_folds < 2:
            raise ValueError(f"need at least 2 rows, got n_samples = {Xa.shape[0]}")
        oof = np.empty_like(ya)
        for tr, te in KFold(n_folds, shuffle=False).split(Xa):
            oof[te] = clone(self.estimator).fit(Xa[tr], ya[tr]).predict(Xa[te])
        var = float(np.mean((ya - oof) ** 2))
        self.residual_var_ = max(var, 1e-12 * max(1.0, float(np.var(ya))))
        self.estimator_ = clone(self.estimator).fit(Xa, ya)
        return self

    def predict(self, X: npt.ArrayLike) -> np.ndarray:
        """Mean prediction of the fitted estimator."""
        check_is_fitted(self, "estimator_")
        Xa = validate_data(self, X, reset=False, dtype=np.float64)
        return np.asarray(self.estimator_.predict(Xa), dtype=np.float64)

    def predict_dist(self, X: npt.ArrayLike) -> GaussianPredictive:
        """N(f(x), residual_var_), observation noise included."""
        m = self.predict(X)
        return GaussianPredictive(m, np.full_like(m, self.residual_var_))


def _forest(seed: int) -> Any:
    from sklearn.ensemble import RandomForestRegressor

    return RandomForestRegressor(
        n_estimators=200,
        min_samples_leaf=2,
        max_features=0.5,
        random_state=seed,
        n_jobs=1,
    )


def _xgboost(seed: int) -> Any:
    from xgboost import XGBRegressor

    return XGBRegressor(
        n_estimators=300,
        max_depth=3,
        learning_rate=0.05,
        subsample=0.8,
        random_state=seed,
        n_jobs=1,
        verbosity=0,
    )


def _knn(seed: int) -> Any:
    from sklearn.neighbors import KNeighborsRegressor
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import MinMaxScaler as SkMinMax

    return make_pipeline(SkMinMax(), KNeighborsRegressor(n_neighbors=10))


def _mlp(seed: int) -> Any:
    from sklearn.compose import TransformedTargetRegressor
    from sklearn.neural_network import MLPRegressor
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler

    net = MLPRegressor(
        hidden_layer_sizes=(32, 32),
        alpha=1e-3,
        max_iter=2000,
        early_stopping=True,
        validation_fraction=0.15,
        n_iter_no_change=50,
        random_state=seed,
    )
    return TransformedTargetRegressor(
        regressor=make_pipeline(StandardScaler(), net), transformer=StandardScaler()
    )


_POINT = {"forest": _forest, "xgboost": _xgboost, "knn": _knn, "mlp": _mlp}
_EXPERT = {
    "gp": ("gp", {}),
    "bnn": ("bnn", {}),
    "poly9": ("poly", {"degree": 9}),
    "poly2": ("poly", {"degree": 2}),
}
BASELINES: tuple[str, ...] = (*_EXPERT, *_POINT)


def make_baseline(
    name: str, random_state: int | None = 0, **params: Any
) -> SingleExpertRegressor | ResidualGaussianRegressor:
    """A baseline by name (see :data:`BASELINES` and the module docstring).

    ``params`` go to the expert (expert baselines) or replace the
    :class:`ResidualGaussianRegressor` settings (``n_folds``).
    """
    seed = 0 if random_state is None else int(random_state)
    if name in _EXPERT:
        expert, ep = _EXPERT[name]
        return SingleExpertRegressor(
            expert=expert, expert_params={**ep, **params}, random_state=seed
        )
    if name in _POINT:
        return ResidualGaussianRegressor(_POINT[name](seed), **params)
    raise ValueError(f"unknown baseline {name!r}; choose one of {list(BASELINES)}")
