"""The Bayesian Cluster-Classify-Regress estimator (Etienam et al. §2.4, Eqn 29).

Fit, in the order of the paper:

1. **Scale** — X is min-max scaled (Eqn 28,
   :class:`~bayes_ccr.data.scaling.MinMaxScaler`); y is min-max scaled for
   clustering only (experts see y raw and standardise it themselves).
2. **Cluster** — K-means on ``[x_scaled, C·y_scaled]``, C = 10·d; L given or
   chosen by silhouette (:mod:`bayes_ccr.ccr.cluster`).
3. **Small clusters** — a cluster with fewer rows than its expert's
   ``min_samples`` is merged into the nearest cluster (``small_cluster="merge"``)
   or gets a Bayesian polynomial expert of degree 1 (``"simplify"``); both warn
   with :class:`~bayes_ccr.ccr.cluster.SmallClusterWarning`.  Never a crash or a NaN.
   An expert whose fit fails numerically (``NUMERICAL_ERRORS``, e.g. a GP's
   Cholesky) gets the same degree-1 fallback, with an :class:`ExpertFitWarning`.
4. **Classify** — the gate (:mod:`bayes_ccr.ccr.gates`) is fitted on the cluster
   labels and returns probabilities g_l(x).
5. **Regress** — one expert per cluster (:mod:`bayes_ccr.ccr.experts`) on the
   scaled inputs of its rows.  The "gp" expert itself switches to a sparse
   variational GP above its ``max_exact_samples`` rows (default 2000; pass it in
   ``expert_params``), with a warning.
6. **EM** (optional, ``em_iter > 0``) — the CCR-MM refinement
   (:mod:`bayes_ccr.ccr.em`); ``loglik_history_`` never decreases.

Predict: ``predict_dist(X)`` is the mixture p(y|x) = Σ_l g_l(x) N(y; μ_l(x), σ_l²(x))
(:class:`~bayes_ccr.ccr.predictive.MixturePredictive`, predictive: observation
noise included).  ``gating="soft"`` (default) uses the gate probabilities, so
between regimes, where the gate is unsure, the predictive widens to cover both —
the Bayesian point of Eqn 29.  ``gating="hard"`` puts weight 1 on the argmax
cluster: the paper's CCR.  ``predict`` is the predictive mean.

Recalibration (``recalibration`` in {"conformal", "mondrian", "isotonic"}):
``fit`` holds out the **last** ``recalibration_fraction`` of the rows as given
(the latest block in time for time-ordered data), fits everything above on the
rows before it, and fits a calibrator of :mod:`bayes_ccr.calibration` on the
model's predictive of the held-out block: split-conformal CQR intervals
(``"conformal"``), one conformal margin per gate regime (``"mondrian"``: the
gate argmax, so each regime of the mixture is calibrated on its own), or the
isotonic recalibration of the predictive CDF (``"isotonic"``, Kuleshov et al.
2018).  The model is **not** refitted on the held-out rows: refitting would
change the predictive the calibrator was fitted on, and its guarantee with it.
``predict_dist`` then returns a
:class:`~bayes_ccr.calibration.RecalibratedPredictive` whose intervals and
quantiles are recalibrated (isotonic: also ``cdf``, ``sample``, ``crps``;
conformal methods raise on ``cdf``/``sample``/``crps``/``log_prob``, which they
do not define; ``.base`` is the uncalibrated mixture).  ``predict`` and the
torch path stay the base mixture's mean and variance.  :meth:`recalibrate`
refits the calibrator alone on rows chosen by the caller.

Torch path: :meth:`BayesianCCR.predict_moments_torch` returns the mixture mean
and variance as tensors differentiable with respect to raw inputs (through the
scaler).  With the softmax gate, gradients flow through gate and experts; the
tree gates (xgboost, forest) are piecewise constant in x, so their
probabilities are computed in numpy and enter as constants: gradients then flow
only through the experts' means and variances.  That is still the exact
gradient almost everywhere (the gate's derivative is zero between tree
splits), which is what a gradient sampler needs inside a regime.

Interface between the estimator and its parts (developer contract)
------------------------------------------------------------------
Experts (``bayes_ccr.ccr.experts.make_expert(name, **params)``; names "poly",
"gp", "sparse_gp", "bnn") provide ``fit(X, y, sample_weight=None) -> self`` on
min-max scaled X and raw y (sample_weight = EM responsibilities in [0, 1]),
``predict_moments(X) -> (mean, var)`` *predictive* (noise included) float64
arrays, ``supports_torch`` and ``predict_moments_torch(X)`` (float64 tensors,
differentiable, equal to numpy to 1e-6), ``min_samples`` and
``get_state() -> (meta, arrays)`` / ``from_state(meta, arrays)`` (JSON-safe
dict and numpy arrays: the save format, no pickle).  Gates
(``make_gate(name, random_state, **params)``) provide ``fit(X, labels,
n_classes)`` with hard (n,) or soft (n, L) labels, ``predict_proba(X)`` (rows
sum to 1), ``supports_torch``/``predict_proba_torch`` and the same
``get_state``/``from_state``.  Predictive objects
(:mod:`bayes_ccr.ccr.predictive`) are ``GaussianPredictive(mean, var)`` and
``MixturePredictive(weights, means, variances)``.
"""

from __future__ import annotations

import inspect
import warnings
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np
from sklearn.base import BaseEstimator, RegressorMixin
from sklearn.exceptions import NotFittedError
from sklearn.utils.validation import check_is_fitted, validate_data

from bayes_ccr.ccr.cluster import (
    SmallClusterWarning,
    _seed_int,
    fit_clusters,
    merge_small_clusters,
)
from bayes_ccr.ccr.em import run_em
from bayes_ccr.ccr.gates import GATES, make_gate
from bayes_ccr.ccr.predictive import MixturePredictive, mixture_moments
from bayes_ccr.data.scaling import MinMaxScaler, cluster_features

if TYPE_CHECKING:
    from pathlib import Path

    import numpy.typing as npt
    import torch

    from bayes_ccr.calibration.predictive import RecalibratedPredictive
    from bayes_ccr.ccr.lean import LeanCCR

__all__ = [
    "EXPERT_NAMES",
    "MIN_RECALIBRATION_ROWS",
    "NUMERICAL_ERRORS",
    "RECALIBRATION_METHODS",
    "BayesianCCR",
    "ExpertFitWarning",
]

# Numerical failures of an expert fit (a GP's Cholesky, a solver): caught, warned
# about, and answered with the degree-1 polynomial fallback.  NotPSDError of
# linear_operator is a RuntimeError.
NUMERICAL_ERRORS = (RuntimeError, np.linalg.LinAlgError, FloatingPointError)


class ExpertFitWarning(UserWarning):
    """An expert failed to fit numerically and was replaced by the fallback."""


EXPERT_NAMES = ("gp", "sparse_gp", "bnn", "poly")
_FALLBACK = ("poly", {"degree": 1})

#: Values of ``BayesianCCR(recalibration=...)`` besides None (same as
#: ``bayes_ccr.calibration.RECALIBRATIONS``; kept here so this module does not
#: import the calibration package at import time).
RECALIBRATION_METHODS = ("conformal", "mondrian", "isotonic")
#: Fewest held-out rows a recalibration is fitted on: the 95 % split-conformal
#: margin needs 19 scores (⌈(n + 1)·0.95⌉ <= n).
MIN_RECALIBRATION_ROWS = 20


def _make_expert_by_name(name: str, params: dict[str, Any]) -> Any:
    from bayes_ccr.ccr.experts import make_expert

    return make_expert(name, **params)


class BayesianCCR(RegressorMixin, BaseEstimator):
    """Bayesian Cluster-Classify-Regress regressor with a mixture predictive.

    Parameters
    ----------
    gate : {"xgboost", "forest", "softmax"}
        Classifier giving g_l(x) (the paper used XGBoost).
    expert : {"gp", "sparse_gp", "bnn", "poly"} or callable
        Expert per cluster; a callable ``f(**expert_params) -> expert`` following
        the contract in the module docstring is accepted too (not saveable).
    n_clusters : int or None
        L; ``None`` chooses it by silhouette in 2..``max_clusters``.
    gating : {"soft", "hard"}
        Mixture weights: gate probabilities, or 1 on the argmax (paper's CCR).
    em_iter : int
        Maximum EM (CCR-MM) iterations after the hard fit; 0 disables EM.
    random_state : int or None
        Seed of K-means, the gate and the experts.
    expert_params, gate_params : dict or None
        Keyword arguments of the expert and the gate.
    max_clusters : int
        Largest L tried when ``n_clusters=None``.
    cluster_weight : float or None
        C of Eqn 28 (``None``: 10·d).
    small_cluster : {"merge", "simplify"}
        What to do with a cluster below its expert's ``min_samples``.
    em_tol : float
        Relative tolerance on the log-likelihood gain that stops EM.
    calibration : {None, "blocked_cv"}
        ``"blocked_cv"``: after the fit, refit on ``calibration_folds``
        contiguous folds of the training rows (time order as given), predict
        each held-out fold, and choose one factor c that multiplies every
        expert variance by minimising the mean out-of-fold CRPS over a grid
        c in [1/4, 400]; stored in ``variance_scale_``.  This widens the
        experts' in-sample uncertainty to what they achieve on an unseen block
        of time (blocked CV is what the experiments score on).  Costs
        ``calibration_folds`` extra fits.  ``None``: c = 1.
    calibration_folds : int
        Contiguous folds of the calibration (>= 2).
    recalibration : {None, "conformal", "mondrian", "isotonic"}
        Recalibrate the predictive on a held-out last block of the rows (see
        the module docstring): split-conformal CQR intervals, per-regime
        (Mondrian) conformal intervals, or isotonic recalibration of the CDF.
        ``None``: the model's own predictive.
    recalibration_fraction : float
        Share of the rows, taken from the end, held out for the recalibration
        (in (0, 1); at least ``MIN_RECALIBRATION_ROWS`` rows).  Those rows are
        not used to fit the model.

    Attributes
    ----------
    n_features_in_ : int
    scaler_ : MinMaxScaler
        Input scaling (Eqn 28).
    n_clusters_ : int
        L after merging small clusters.
    labels_ : ndarray (n_samples,)
        Training cluster labels (after merging).
    cluster_sizes_ : ndarray (n_clusters_,)
    cluster_scores_ : dict
        Silhouette per candidate L (automatic L only).
    gate_ : gate object
    experts_ : list of expert objects
    expert_names_ : list of str
        Expert actually used per cluster (fallbacks show here).
    loglik_history_ : list of float
        Training mixture log-likelihood before EM and after each accepted EM
        iteration (non-decreasing); one entry without EM.
    em_status_ : str
        How EM ended ("skipped", "converged", "max_iter", "rejected").
    em_rejected_loglik_ : float or None
        Best ℓ among the steps of the last, fully refused EM iteration.
    em_rejected_steps_ : list of str
        EM steps undone because they would have lowered ℓ.
    variance_scale_ : float
        Factor on every expert variance (1 unless ``calibration`` is set).
    recalibrator_ : calibrator or None
        The fitted calibrator (``recalibration`` set), else None.
    recalibration_method_ : str or None
        The method ``recalibrator_`` was fitted for.
    calibration_block_ : tuple of int or None
        ``(start, stop)`` rows of ``fit``'s input the recalibration was fitted
        on (None without recalibration, or after :meth:`recalibrate`).
    n_calibration_ : int
        Rows the recalibration was fitted on (0 without).
    calibration_predictive_, calibration_y_, calibration_groups_ :
        The base predictive of those rows, their targets and gate regimes:
        what the calibrator is rebuilt from after ``load``.
    """

    def __init__(
        self,
        gate: str = "xgboost",
        expert: str | Callable[..., Any] = "gp",
        n_clusters: int | None = None,
        gating: str = "soft",
        em_iter: int = 0,
        random_state: int | None = None,
        expert_params: dict[str, Any] | None = None,
        gate_params: dict[str, Any] | None = None,
        max_clusters: int = 8,
        cluster_weight: float | None = None,
        small_cluster: str = "merge",
        em_tol: float = 1e-6,
        calibration: str | None = None,
        calibration_folds: int = 5,
        recalibration: str | None = None,
        recalibration_fraction: float = 0.2,
    ) -> None:
        self.gate = gate
        self.expert = expert
        self.n_clusters = n_clusters
        self.gating = gating
        self.em_iter = em_iter
        self.random_state = random_state
        self.expert_params = expert_params
        self.gate_params = gate_params
        self.max_clusters = max_clusters
        self.cluster_weight = cluster_weight
        self.small_cluster = small_cluster
        self.em_tol = em_tol
        self.calibration = calibration
        self.calibration_folds = calibration_folds
        self.recalibration = recalibration
        self.recalibration_fraction = recalibration_fraction

    # ------------------------------------------------------------------ checks
    def _validate_params_ccr(self) -> None:
        if self.gate not in GATES:
            raise ValueError(
                f"unknown gate {self.gate!r}; choose one of {sorted(GATES)}"
            )
        if not callable(self.expert) and self.expert not in EXPERT_NAMES:
            raise ValueError(
                f"unknown expert {self.expert!r}; choose one of {list(EXPERT_NAMES)} "
                "or pass a callable"
            )
        if self.n_clusters is not None:
            if isinstance(self.n_clusters, bool) or not isinstance(
                self.n_clusters, int | np.integer
            ):
                raise TypeError(
                    f"n_clusters must be an int or None, got {self.n_clusters!r}"
                )
            if self.n_clusters < 1:
                raise ValueError(f"n_clusters must be >= 1, got {self.n_clusters}")
        if self.gating not in ("soft", "hard"):
            raise ValueError(f"gating must be 'soft' or 'hard', got {self.gating!r}")
        if isinstance(self.em_iter, bool) or not isinstance(
            self.em_iter, int | np.integer
        ):
            raise TypeError(f"em_iter must be an int, got {self.em_iter!r}")
        if self.em_iter < 0:
            raise ValueError(f"em_iter must be >= 0, got {self.em_iter}")
        if self.small_cluster not in ("merge", "simplify"):
            raise ValueError(
                "small_cluster must be 'merge' or 'simplify', "
                f"got {self.small_cluster!r}"
            )
        if self.max_clusters < 2:
            raise ValueError(f"max_clusters must be >= 2, got {self.max_clusters}")
        for pname in ("expert_params", "gate_params"):
            v = getattr(self, pname)
            if v is not None and not isinstance(v, dict):
                raise TypeError(
                    f"{pname} must be a dict or None, got {type(v).__name__}"
                )
        make_gate(self.gate, **dict(self.gate_params or {}))  # checks gate_params
        if self.calibration not in (None, "blocked_cv"):
            raise ValueError(
                f"calibration must be None or 'blocked_cv', got {self.calibration!r}"
            )
        if int(self.calibration_folds) < 2:
            raise ValueError(
                f"calibration_folds must be >= 2, got {self.calibration_folds}"
            )
        if self.recalibration is not None and (
            self.recalibration not in RECALIBRATION_METHODS
        ):
            raise ValueError(
                "recalibration must be None or one of "
                f"{list(RECALIBRATION_METHODS)}, got {self.recalibration!r}"
            )
        f = self.recalibration_fraction
        if (
            isinstance(f, bool)
            or not isinstance(f, int | float | np.floating)
            or not 0.0 < float(f) < 1.0
        ):
            raise ValueError(
                f"recalibration_fraction must be a number in (0, 1), got {f!r}"
            )

    # ----------------------------------------------------------------- experts
    def _expert_for(self, name: str | None, n_rows: int) -> tuple[str, Any]:
        """(name, unfitted expert) for a cluster of n_rows (None: configured one)."""
        params = dict(self.expert_params or {})
        if name is None:
            if callable(self.expert):
                return "custom", self.expert(**params)
            name = str(self.expert)
        else:
            params = dict(_FALLBACK[1]) if name == _FALLBACK[0] else {}
        if self.random_state is not None and _accepts(name, "random_state"):
            params.setdefault("random_state", _seed_int(self.random_state))
        return name, _make_expert_by_name(name, params)

    def _min_samples(self) -> int:
        return int(self._expert_for(None, 0)[1].min_samples)

    # --------------------------------------------------------------------- fit
    def fit(self, X: npt.ArrayLike, y: npt.ArrayLike) -> BayesianCCR:
        """Scale, cluster, classify, regress (and refine by EM if asked).

        Parameters
        ----------
        X : array-like (n_samples, n_features)
        y : array-like (n_samples,)

        Returns
        -------
        self
        """
        self._validate_params_ccr()
        Xa, ya = validate_data(self, X, y, y_numeric=True, dtype=np.float64)
        n_all = Xa.shape[0]
        n = n_all - self._n_held_out(n_all)
        if n < n_all and n < 2:
            raise ValueError(
                f"recalibration_fraction={self.recalibration_fraction} of "
                f"n_samples = {n_all} rows leaves {n} rows to fit the model on"
            )
        X_cal, y_cal = Xa[n:], ya[n:]
        Xa, ya = Xa[:n], ya[:n]
        self.scaler_ = MinMaxScaler().fit(Xa)
        Xs = self.scaler_.transform(Xa)
        y_lo, y_rng = float(ya.min()), float(np.ptp(ya))
        ys = (ya - y_lo) / (y_rng if y_rng > 0 else 1.0)
        seed = None if self.random_state is None else _seed_int(self.random_state)
        min_n = self._min_samples()
        _fb_name, fb = self._expert_for(_FALLBACK[0], 0)
        if n < min(min_n, fb.min_samples):
            raise ValueError(
                f"BayesianCCR needs at least {min(min_n, fb.min_samples)} rows, "
                f"got n_samples = {n}"
            )
        n_cl = self.n_clusters
        if n_cl is not None and n_cl > n:
            raise ValueError(
                f"n_clusters={n_cl} is larger than the number of rows ({n})"
            )
        res = fit_clusters(
            Xs,
            ys,
            n_cl,
            max_clusters=self.max_clusters,
            min_cluster_size=max(min_n, 2),
            weight=self.cluster_weight,
            random_state=seed,
        )
        labels = res.labels
        Z = cluster_features(Xs, ys, weight=self.cluster_weight)
        sizes = np.bincount(labels)
        simplify: set[int] = set()
        if sizes.min() < min_n:
            if self.small_cluster == "merge":
                labels, merges = merge_small_clusters(labels, Z, min_n)
                warnings.warn(
                    f"{len(merges)} cluster(s) smaller than the {min_n} rows the "
                    f"{self.expert!r} expert needs were merged into their nearest "
                    f"cluster (sizes {[m[0] for m in merges]}); "
                    f"{int(labels.max()) + 1} cluster(s) remain",
                    SmallClusterWarning,
                    stacklevel=2,
                )
                sizes = np.bincount(labels)
            if sizes.min() < min_n:
                small_ids = np.flatnonzero(sizes < min_n)
                too_small = small_ids[sizes[small_ids] < fb.min_samples]
                if too_small.size:
                    labels, _ = merge_small_clusters(labels, Z, fb.min_samples)
                    sizes = np.bincount(labels)
                    small_ids = np.flatnonzero(sizes < min_n)
                simplify = {int(i) for i in small_ids}
                warnings.warn(
                    f"cluster(s) {sorted(simplify)} with sizes "
                    f"{[int(sizes[i]) for i in sorted(simplify)]} are smaller than the "
                    f"{min_n} rows the {self.expert!r} expert needs; they use a "
                    f"Bayesian polynomial expert of degree 1 instead",
                    SmallClusterWarning,
                    stacklevel=2,
                )
        L = int(labels.max()) + 1
        self.labels_ = labels
        self.n_clusters_ = L
        self.cluster_sizes_ = np.bincount(labels, minlength=L)
        self.cluster_scores_ = dict(res.scores)
        self.gate_ = make_gate(
            self.gate, random_state=seed, **dict(self.gate_params or {})
        ).fit(Xs, labels, n_classes=L)
        experts, names = [], []
        for c in range(L):
            rows = labels == c
            name, e = self._expert_for(
                _FALLBACK[0] if c in simplify else None, int(rows.sum())
            )
            try:
                e = e.fit(Xs[rows], ya[rows])
            except NUMERICAL_ERRORS as exc:
                warnings.warn(
                    f"the {name!r} expert of cluster {c} ({int(rows.sum())} rows) "
                    f"failed to fit ({type(exc).__name__}: {exc}); it uses a "
                    "Bayesian polynomial expert of degree 1 instead",
                    ExpertFitWarning,
                    stacklevel=2,
                )
                name, e = self._expert_for(_FALLBACK[0], 0)
                e = e.fit(Xs[rows], ya[rows])
                simplify.add(c)
            experts.append(e)
            names.append(name)
        self.expert_names_ = names
        em = run_em(
            Xs,
            ya,
            self.gate_,
            experts,
            new_gate=lambda: make_gate(
                self.gate, random_state=seed, **dict(self.gate_params or {})
            ),
            new_expert=lambda c: self._expert_for(
                _FALLBACK[0] if c in simplify else None,
                int(self.cluster_sizes_[c]),
            )[1],
            max_iter=int(self.em_iter),
            tol=float(self.em_tol),
        )
        self.gate_ = em.gate
        self.experts_ = em.experts
        self.loglik_history_ = [float(v) for v in em.loglik_history]
        self.em_status_ = em.status
        self.em_rejected_loglik_ = em.rejected_loglik
        self.em_rejected_steps_ = list(em.rejected_steps)
        self.variance_scale_ = 1.0
        self.calibration_scores_: dict[float, float] = {}
        if self.calibration == "blocked_cv":
            self._calibrate(Xa, ya)
        self._clear_recalibration()
        if self.recalibration is not None:
            self.recalibrate(X_cal, y_cal)
            block: tuple[int, int] | None = (int(n), int(n_all))
            self.calibration_block_ = block
        return self

    # ----------------------------------------------------------- recalibration
    def _n_held_out(self, n: int) -> int:
        """Rows held out at the end for the recalibration (0 without one)."""
        if self.recalibration is None:
            return 0
        n_cal = round(float(self.recalibration_fraction) * n)
        if n_cal < MIN_RECALIBRATION_ROWS:
            raise ValueError(
                f"recalibration={self.recalibration!r} holds out the last "
                f"{n_cal} of n_samples = {n} rows (recalibration_fraction="
                f"{self.recalibration_fraction}); it needs at least "
                f"{MIN_RECALIBRATION_ROWS} (the 95 % conformal margin needs 19): "
                "give more rows or a larger recalibration_fraction"
            )
        return int(n_cal)

    def _clear_recalibration(self) -> None:
        self.recalibrator_: Any = None
        self.recalibration_method_: str | None = None
        self.calibration_block_ = None
        self.n_calibration_ = 0
        self.calibration_predictive_: MixturePredictive | None = None
        self.calibration_y_: np.ndarray | None = None
        self.calibration_groups_: np.ndarray | None = None

    def recalibrate(self, X_cal: npt.ArrayLike, y_cal: npt.ArrayLike) -> BayesianCCR:
        """Fit the ``recalibration`` calibrator on held-out rows (model unchanged).

        ``fit`` calls it on its last block; call it directly to recalibrate a
        fitted (or loaded) model on rows of your choice, e.g. after
        ``set_params(recalibration="conformal")``.

        Parameters
        ----------
        X_cal : array-like (n_cal, n_features)
            Rows the model was not fitted on (a later block in time).
        y_cal : array-like (n_cal,)

        Returns
        -------
        self
        """
        check_is_fitted(self, "experts_")
        self._validate_params_ccr()
        if self.recalibration is None:
            raise ValueError(
                "recalibration is None: set_params(recalibration='conformal', "
                "'mondrian' or 'isotonic') first"
            )
        Xa = validate_data(self, X_cal, reset=False, dtype=np.float64)
        ya = np.asarray(y_cal, dtype=np.float64)
        if ya.shape != (Xa.shape[0],) or not np.all(np.isfinite(ya)):
            raise ValueError(
                f"y_cal must be finite with shape ({Xa.shape[0]},), got {ya.shape}"
            )
        if Xa.shape[0] < MIN_RECALIBRATION_ROWS:
            raise ValueError(
                f"recalibration needs at least {MIN_RECALIBRATION_ROWS} held-out "
                f"rows, got {Xa.shape[0]}"
            )
        Xs = self.scaler_.transform(Xa)
        G = self.gate_.predict_proba(Xs)
        dist = self._base_dist(Xs, G)
        groups = np.argmax(G, axis=1).astype(np.int64)
        self._clear_recalibration()
        self._set_recalibrator(dist, ya, groups)
        return self

    def _set_recalibrator(
        self, dist: MixturePredictive, y: np.ndarray, groups: np.ndarray
    ) -> None:
        """Build the calibrator from a calibration predictive (fit and ``load``)."""
        from bayes_ccr.calibration.recalibrate import (
            ConformalCalibrator,
            IsotonicCalibrator,
            MondrianCalibrator,
        )

        cal: Any = {
            "conformal": lambda: ConformalCalibrator(None),
            "mondrian": lambda: MondrianCalibrator(None),
            "isotonic": lambda: IsotonicCalibrator(None),
        }[str(self.recalibration)]()
        self.recalibrator_ = cal.fit_predictive(dist, y, groups)
        self.recalibration_method_ = str(self.recalibration)
        self.n_calibration_ = int(y.size)
        self.calibration_predictive_ = dist
        self.calibration_y_ = y
        self.calibration_groups_ = groups

    def _calibrate(self, X: np.ndarray, y: np.ndarray) -> None:
        """Variance factor minimising the out-of-fold CRPS on contiguous folds."""
        from sklearn.base import clone
        from sklearn.model_selection import KFold

        from bayes_ccr.metrics import crps_mixture

        k = min(int(self.calibration_folds), X.shape[0] // 2)
        if k < 2:
            return
        inner = clone(self).set_params(calibration=None, recalibration=None)
        W, M, V, Y = [], [], [], []
        for tr, te in KFold(k, shuffle=False).split(X):
            with warnings.catch_warnings():
                # The small-cluster story repeats per fold; the outer fit told it.
                warnings.simplefilter("ignore", SmallClusterWarning)
                d = clone(inner).fit(X[tr], y[tr]).predict_dist(X[te])
            W.append(d.weights)
            M.append(d.means)
            V.append(d.variances)
            Y.append(y[te])
        L = max(w.shape[1] for w in W)

        def pad(a: np.ndarray, fill: float) -> np.ndarray:
            out = np.full((a.shape[0], L), fill)
            out[:, : a.shape[1]] = a
            return out

        Wc = np.vstack([pad(w, 0.0) for w in W])
        Mc = np.vstack([pad(m, 0.0) for m in M])
        Vc = np.vstack([pad(v, 1.0) for v in V])
        Yc = np.concatenate(Y)
        grid = np.geomspace(0.25, 400.0, 97)
        scores = {
            float(c): float(np.mean(crps_mixture(Yc, Wc, Mc, Vc * c))) for c in grid
        }
        self.calibration_scores_ = scores
        self.variance_scale_ = min(scores, key=scores.__getitem__)

    # ----------------------------------------------------------------- predict
    def _scaled(self, X: npt.ArrayLike) -> np.ndarray:
        check_is_fitted(self, "experts_")
        Xa = validate_data(self, X, reset=False, dtype=np.float64)
        return self.scaler_.transform(Xa)

    def _weights(self, G: np.ndarray) -> np.ndarray:
        if self.gating == "hard":
            H = np.zeros_like(G)
            H[np.arange(G.shape[0]), np.argmax(G, axis=1)] = 1.0
            return H
        return G

    def gate_proba(self, X: npt.ArrayLike) -> np.ndarray:
        """Gate probabilities g_l(x), shape (n_samples, n_clusters_)."""
        return self.gate_.predict_proba(self._scaled(X))

    def predict_dist(
        self, X: npt.ArrayLike
    ) -> MixturePredictive | RecalibratedPredictive:
        """Mixture predictive Σ_l w_l(x) N(μ_l(x), σ_l²(x)), noise included.

        ``w`` are the gate probabilities (``gating="soft"``) or one-hot on the
        argmax (``"hard"``).  With ``recalibration`` set: a
        :class:`~bayes_ccr.calibration.RecalibratedPredictive` around that
        mixture (its ``base``), with recalibrated intervals and quantiles.
        """
        Xs = self._scaled(X)
        G = self.gate_.predict_proba(Xs)
        base = self._base_dist(Xs, G)
        if self.recalibration is None:
            return base
        cal = getattr(self, "recalibrator_", None)
        if cal is None or self.recalibration_method_ != self.recalibration:
            raise NotFittedError(
                f"recalibration={self.recalibration!r} is set but no calibrator of "
                "that kind is fitted: call fit, or recalibrate(X_cal, y_cal)"
            )
        from bayes_ccr.calibration.predictive import RecalibratedPredictive

        groups = np.argmax(G, axis=1) if self.recalibration == "mondrian" else None
        return RecalibratedPredictive(base, str(self.recalibration), cal, groups)

    def _base_dist(self, Xs: np.ndarray, G: np.ndarray) -> MixturePredictive:
        """The model's own mixture for scaled rows Xs with gate probabilities G."""
        W = self._weights(G)
        mv = [e.predict_moments(Xs) for e in self.experts_]
        M = np.column_stack([m for m, _ in mv])
        V = np.column_stack([v for _, v in mv]) * self.variance_scale_
        return MixturePredictive(W, M, V)

    def predict(self, X: npt.ArrayLike) -> np.ndarray:
        """Predictive mean, shape (n_samples,).

        Computes only what the mean needs: experts with a ``predict_mean``
        (the GPs: no variance solve) skip their variances.
        """
        Xs = self._scaled(X)
        W = self._weights(self.gate_.predict_proba(Xs))
        cols = []
        for e in self.experts_:
            mean_only = getattr(e, "predict_mean", None)
            cols.append(mean_only(Xs) if mean_only else e.predict_moments(Xs)[0])
        return np.sum(W * np.column_stack(cols), axis=1)

    def predict_moments_torch(
        self, X: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Mixture mean and variance as float64 tensors, differentiable in raw X.

        Parameters
        ----------
        X : torch.Tensor (n_samples, n_features), float64
            Raw (unscaled) inputs; build it from a fixed part and the columns to
            differentiate (e.g. the controls) with ``requires_grad``.

        Returns
        -------
        mean, var : torch.Tensor (n_samples,)
            Equal to ``predict_dist(X).mean`` / ``.var`` to about 1e-6.  With a tree
            gate the gate probabilities are constants (see the module docstring).
        """
        import torch

        check_is_fitted(self, "experts_")
        if not isinstance(X, torch.Tensor):
            raise TypeError(f"X must be a torch.Tensor, got {type(X).__name__}")
        if X.ndim != 2 or X.shape[1] != self.n_features_in_:
            raise ValueError(
                f"X must be (n_samples, {self.n_features_in_}), got {tuple(X.shape)}"
            )
        if not all(getattr(e, "supports_torch", False) for e in self.experts_):
            raise NotImplementedError("an expert of this model has no torch path")
        Xt = X.to(torch.float64)
        lo = torch.as_tensor(self.scaler_.min_, dtype=torch.float64, device=X.device)
        sc = torch.as_tensor(self.scaler_.scale_, dtype=torch.float64, device=X.device)
        Xs = (Xt - lo) / sc
        if self.gating == "hard" or not self.gate_.supports_torch:
            with torch.no_grad():
                G = self.gate_.predict_proba(Xs.detach().cpu().numpy())
            W = torch.as_tensor(self._weights(G), dtype=torch.float64, device=X.device)
        else:
            W = self.gate_.predict_proba_torch(Xs)
        mv = [e.predict_moments_torch(Xs) for e in self.experts_]
        M = torch.stack([m for m, _ in mv], dim=1)
        V = torch.stack([v for _, v in mv], dim=1) * float(self.variance_scale_)
        mean, var = mixture_moments(W, M, V)
        return mean, var

    def lean(self, *, dtype: str = "float64", n_inducing: int | None = None) -> LeanCCR:
        """The predictive over plain arrays, numpy and torch twins (cached).

        See :mod:`bayes_ccr.ccr.lean`: the base mixture (no recalibration),
        batched over leading dimensions, with ``mean_and_grad``; rebuilt after
        a refit.  ``n_inducing`` caps the points per GP expert (an
        approximation, ``LeanCCR.from_estimator``).
        """
        from bayes_ccr.ccr.lean import lean_ccr

        return lean_ccr(self, dtype=dtype, n_inducing=n_inducing)

    # --------------------------------------------------------------- save/load
    def save(self, path: str | Path) -> None:
        """Save to the directory ``path`` (JSON + npz, no pickle; see ``io``)."""
        from bayes_ccr.ccr.io import save_model

        save_model(self, path)

    @classmethod
    def load(cls, path: str | Path) -> BayesianCCR:
        """Load a model written by :meth:`save`; checks format version and integrity."""
        from bayes_ccr.ccr.io import load_model

        return load_model(path)

    def __sklearn_tags__(self) -> Any:
        tags = super().__sklearn_tags__()
        tags.input_tags.allow_nan = False
        return tags


def _accepts(name: str, param: str) -> bool:
    """Whether expert ``name``'s class takes keyword ``param``."""
    try:
        from bayes_ccr.ccr.experts import EXPERTS
    except ImportError:  # pragma: no cover - experts package without a registry
        return param != "random_state" or name != "poly"
    cls = EXPERTS.get(name)
    if cls is None:
        return False
    return param in inspect.signature(cls).parameters
