"""The Bayesian Cluster-Classify-Regress estimator (Etienam et al. §2.4, Eqn 29).

Fit, in the order of the paper, with the structure chosen by predictive skill:

1. **Scale** — X is min-max scaled (Eqn 28,
   :class:`~bayes_ccr.data.scaling.RangeScaler`); y is min-max scaled for
   clustering only (experts see y raw and standardise it themselves).
2. **Structure by skill** — the candidates are every L in 1..``max_clusters``
   (L = 1: one expert on all rows), every expert family (``expert="auto"``:
   exact/sparse GP experts, and one Bayesian-ridge quadratic on all rows) and
   every gate
   (``gate="auto"``: softmax network, random forest, XGBoost).  Each is fitted
   on ``cv_folds`` − 1 contiguous blocks of the training rows (time order as
   given; at most ``cv_max_rows`` evenly spaced rows) and predicts the block
   left out; the candidate with the lowest mean out-of-fold CRPS (after its
   calibration, below) is refitted on all rows.  ``structure_`` reports the
   choice and every candidate's score (:mod:`bayes_ccr.ccr.structure`).  With
   one candidate (L, expert and gate all given) and no blocked-CV calibration
   there is no cross-validation.
3. **Cluster** — K-means on ``[x_scaled, C·y_scaled]``, C = 10·d, with L
   clusters (:mod:`bayes_ccr.ccr.cluster`).
4. **Small clusters** — a cluster below ``min_cluster_size`` rows (default
   max(the expert's ``min_samples``, 5·n_features)) is merged into the nearest
   cluster (``small_cluster="merge"``) or given the **shared expert**, the one
   fitted on all rows (``"shared"``); ``"simplify"`` (older models) gives it a
   degree-1 polynomial.  Each warns with
   :class:`~bayes_ccr.ccr.cluster.SmallClusterWarning` and ``structure_`` says so.
5. **Shared strength** (``sharing="prior"``) — with L > 1, the GP of all rows is
   fitted first, and each cluster's GP gets log-normal priors centred on its
   hyper-parameters (and starts there): a small cluster's GP stays near the
   global one unless its rows say otherwise.
6. **Classify** — the gate (:mod:`bayes_ccr.ccr.gates`) is fitted on the
   cluster labels and returns probabilities g_l(x).
7. **Regress** — one expert per cluster (:mod:`bayes_ccr.ccr.experts`) on the
   scaled inputs of its rows.  The "gp" expert switches to the sparse GP (SGPR,
   128 inducing points) above its ``max_exact_samples`` rows (500).  An expert
   whose fit fails numerically (``NUMERICAL_ERRORS``, e.g. a GP's
   ``NotPSDError``) is replaced by the shared expert of the same family, with
   an :class:`ExpertFitWarning` and an entry in ``structure_["failed"]``; never
   silently by another expert type.
8. **EM** (optional, ``em_iter > 0``) — the CCR-MM refinement
   (:mod:`bayes_ccr.ccr.em`); ``loglik_history_`` never decreases.
9. **Calibrate** — ``calibration`` (one knob):

   * ``"blocked_cv"`` (default): on the out-of-fold predictives of step 2
     of the chosen structure (no extra fits when the structure was chosen;
     ``cv_folds`` fits otherwise), the gate temperature τ that minimises
     their CRPS and the split-conformal variance factor c at
     ``calibration_level`` (the ⌈(n + 1)·level⌉-th smallest score, so at
     least that share of the out-of-fold rows, each predicted by a model
     that did not see its block, fall in the central interval).  A factor
     fitted to minimise the CRPS instead covered 0.72 of GSHP.csv's days at
     90 % under blocked CV (issue 15): the CRPS-optimal scale of
     heavy-tailed errors is too narrow for the tails; with too few
     out-of-fold rows for the level, c falls back to that CRPS-optimal
     factor;
   * ``"conformal"``: the last ``calibration_fraction`` of the rows (the
     latest block in time) is held out and not used for fitting; c is the
     split-conformal variance factor at ``calibration_level`` on it, so at
     least that share of exchangeable new rows fall in the central interval
     of that level; τ from step 2 when it ran, else 1;
   * ``"mondrian"``: the same with one factor per regime (gate argmax),
     applied to that regime's component;
   * ``None``: c = τ = 1, the experts' own uncertainty.

Predict: ``predict_dist(X)`` is always a
:class:`~bayes_ccr.ccr.predictive.MixturePredictive`,

    p(y|x) = Σ_l w_l(x) N(y; μ_l(x), c_l σ_l²(x)),   w_l ∝ g_l(x)^{1/τ},

with its density, CDF, quantiles, sampler and CRPS, whatever the calibration:
rollouts, planners, reports and :mod:`bayes_ccr.calibration` all consume the
same type, and :meth:`lean` gives the same numbers over plain arrays.
``gating="soft"`` (default) uses the gate probabilities, so between regimes,
where the gate is unsure, the predictive widens to cover both — the Bayesian
point of Eqn 29.  ``gating="hard"`` puts weight 1 on the argmax cluster: the
paper's CCR.  ``predict`` is the predictive mean; ``predict_dist(X,
calibrated=False)`` the mixture before calibration (c = τ = 1).

Torch path: :meth:`BayesianCCR.predict_moments_torch` (differentiable in the
raw inputs; :mod:`bayes_ccr.ccr.predicting` says where the gate's gradient is
zero).

Where the parts live: hyper-parameters and the candidates they name in
:mod:`bayes_ccr.ccr.options`, fitting a structure and its cross-validation in
:mod:`bayes_ccr.ccr.fitting`, prediction in :mod:`bayes_ccr.ccr.predicting`,
calibration in :mod:`bayes_ccr.ccr.calibrating`; the fitted state as data
(:meth:`BayesianCCR.state`) becomes files in :mod:`bayes_ccr.ccr.io`.

Interface between the estimator and its parts (developer contract)
------------------------------------------------------------------
Experts (``bayes_ccr.ccr.experts.make_expert(name, **params)``; names "poly",
"gp", "sparse_gp", "bnn") provide ``fit(X, y, sample_weight=None) -> self`` on
min-max scaled X and raw y (sample_weight = EM responsibilities in [0, 1]),
``predict_moments(X) -> (mean, var)`` *predictive* (noise included) float64
arrays, ``supports_torch`` and ``predict_moments_torch(X)`` (float64 tensors,
differentiable, equal to numpy to 1e-6), ``min_samples`` and
``get_state() -> (meta, arrays)`` / ``from_state(meta, arrays)`` (JSON-safe
dict and numpy arrays: the save format, no pickle).  GP experts also take
``prior_center`` and give ``hyperparameters()`` (the shared prior).  Gates
(``make_gate(name, random_state, **params)``) provide ``fit(X, labels,
n_classes)`` with hard (n,) or soft (n, L) labels, ``predict_proba(X)`` (rows
sum to 1), ``supports_torch``/``predict_proba_torch`` and the same
``get_state``/``from_state``.  Predictive objects
(:mod:`bayes_ccr.ccr.predictive`) are ``GaussianPredictive(mean, var)`` and
``MixturePredictive(weights, means, variances)``.
"""

from __future__ import annotations

import inspect
from typing import TYPE_CHECKING, Any, Self

import numpy as np
from sklearn.base import BaseEstimator, RegressorMixin
from sklearn.utils.validation import check_is_fitted, validate_data

from bayes_ccr.ccr.calibrating import _Calibrating
from bayes_ccr.ccr.cluster import _seed_int
from bayes_ccr.ccr.fitting import NUMERICAL_ERRORS, ExpertFitWarning, _Fitting
from bayes_ccr.ccr.gates import gate_from_state
from bayes_ccr.ccr.io import ModelFormatError, load_state, save_state
from bayes_ccr.ccr.options import (
    AUTO_EXPERTS,
    AUTO_GATES,
    AUTO_SINGLE,
    CALIBRATIONS,
    DEFAULT_CALIBRATION_LEVEL,
    EXPERT_NAMES,
    MIN_RECALIBRATION_ROWS,
    RECALIBRATION_METHODS,
)
from bayes_ccr.ccr.structure import CVResult, select
from bayes_ccr.data.scaling import RangeScaler

if TYPE_CHECKING:
    from collections.abc import Callable
    from pathlib import Path

    import numpy.typing as npt

    from bayes_ccr.ccr.lean import LeanCCR

__all__ = [
    "AUTO_EXPERTS",
    "AUTO_GATES",
    "AUTO_SINGLE",
    "CALIBRATIONS",
    "EXPERT_NAMES",
    "MIN_RECALIBRATION_ROWS",
    "NUMERICAL_ERRORS",
    "RECALIBRATION_METHODS",
    "BayesianCCR",
    "ExpertFitWarning",
]


class BayesianCCR(_Calibrating, _Fitting, RegressorMixin, BaseEstimator):
    """Bayesian Cluster-Classify-Regress regressor with a mixture predictive.

    Parameters
    ----------
    gate : {"auto", "softmax", "forest", "xgboost"}
        Classifier giving g_l(x); ``"auto"`` chooses among the three by
        out-of-fold skill (the paper used XGBoost).
    expert : {"auto", "gp", "sparse_gp", "bnn", "poly", "trend_gp"} or callable
        Expert per cluster; ``"auto"`` chooses between GP experts (exact,
        sparse above 500 rows; any L) and one Bayesian-ridge quadratic on all
        rows by out-of-fold skill (``AUTO_EXPERTS``, ``AUTO_SINGLE``).  A
        callable ``f(**expert_params) -> expert`` following the contract in
        the module docstring is accepted too (not saveable).
    n_clusters : int or None
        L; ``None`` chooses it in 1..``max_clusters`` by out-of-fold skill.
    gating : {"soft", "hard"}
        Mixture weights: gate probabilities, or 1 on the argmax (paper's CCR).
    em_iter : int
        Maximum EM (CCR-MM) iterations after the hard fit; 0 disables EM.
    random_state : int or None
        Seed of K-means, the gate and the experts.
    expert_params, gate_params : dict or None
        Keyword arguments of the expert and the gate.  With ``"auto"`` a dict
        keyed by candidate (``{"gp": {...}, "poly2": {...}}``,
        ``{"forest": {...}}``).
    max_clusters : int
        Largest L tried when ``n_clusters=None``.
    cluster_weight : float or None
        C of Eqn 28 (``None``: 10·d).
    small_cluster : {"merge", "shared", "simplify"}
        What a cluster below ``min_cluster_size`` rows gets: merged into the
        nearest cluster, the shared expert (fitted on all rows), or (older
        models) a degree-1 polynomial.
    min_cluster_size : int or None
        Fewest rows a cluster's own expert is fitted on; ``None``:
        max(the expert's ``min_samples``, 5·n_features).
    sharing : {"prior", None}
        ``"prior"``: cluster GPs get priors centred on the GP of all rows
        (module docstring, step 5); ``None``: independent default priors.
    em_tol : float
        Relative tolerance on the log-likelihood gain that stops EM.
    calibration : {"blocked_cv", "conformal", "mondrian", None}
        How the mixture's uncertainty is calibrated (module docstring, step
        9); the default gives calibrated intervals on unseen blocks of time.
    cv_folds : int
        Contiguous folds of the structure choice and the blocked-CV
        calibration (>= 2).
    cv_max_rows : int
        At most this many evenly spaced rows (time order kept) enter the
        cross-validation; the chosen structure is refitted on all rows.
    calibration_fraction : float
        ``"conformal"`` / ``"mondrian"``: share of the rows, from the end,
        held out for the calibration (at least ``MIN_RECALIBRATION_ROWS``);
        those rows are not used to fit the model.
    calibration_level : float
        Central-interval level the conformal factor is exact for (all
        calibrations but ``None``).
    selection : {"one_se", "best"}
        Which candidate is refitted: the one with the fewest experts among
        those within one standard error of the best out-of-fold score
        (default), or the best score (:func:`~bayes_ccr.ccr.structure.select`).

    Attributes
    ----------
    n_features_in_ : int
    scaler_ : RangeScaler
        Input scaling (Eqn 28).
    n_clusters_ : int
        L after merging small clusters.
    labels_ : ndarray (n_samples,)
        Training cluster labels (after merging).
    cluster_sizes_ : ndarray (n_clusters_,)
    cluster_scores_ : dict
        Kept for older code: empty (L is chosen by ``cv_scores_``).
    structure_ : dict
        What was chosen and why: ``"chosen"`` (a candidate key), ``"how"``,
        ``"scores"`` (mean out-of-fold CRPS per candidate, after its
        calibration), ``"uncalibrated"`` (the same at c = τ = 1), ``"folds"``,
        ``"cv_rows"``, ``"min_cluster_size"``, and the clusters ``"merged"``,
        ``"shared"`` (given the shared expert), ``"failed"`` (fits that
        failed numerically) and ``"simplified"``.
    cv_scores_ : dict of str to float
        ``structure_["scores"]``.
    gate_ : gate object
    gate_name_ : str
        The gate used (the chosen one with ``gate="auto"``).
    expert_key_ : str
        The expert family used ("gp", "poly2", a registry name, "custom").
    experts_ : list of expert objects
    expert_names_ : list of str
        Expert actually used per cluster.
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
        The global variance factor c (1 without calibration).
    variance_scales_ : ndarray (n_clusters_,)
        Factor on each component's variances (all equal to ``variance_scale_``
        except under ``"mondrian"``).
    gate_temperature_ : float
        τ (1: the gate as fitted).
    calibration_ : dict
        The calibration: ``"method"``, ``"variance_scale"``,
        ``"variance_scales"``, ``"gate_temperature"``, ``"rows"`` (rows it was
        fitted on), ``"block"`` (``(start, stop)`` of ``fit``'s input for the
        conformal methods, None after :meth:`recalibrate`), ``"level"``,
        ``"fallbacks"`` (Mondrian regimes on the global factor) and
        ``"note"``.
    """

    def __init__(
        self,
        gate: str = "auto",
        expert: str | Callable[..., Any] = "auto",
        n_clusters: int | None = None,
        gating: str = "soft",
        em_iter: int = 0,
        random_state: int | None = None,
        expert_params: dict[str, Any] | None = None,
        gate_params: dict[str, Any] | None = None,
        max_clusters: int = 3,
        cluster_weight: float | None = None,
        small_cluster: str = "merge",
        min_cluster_size: int | None = None,
        sharing: str | None = "prior",
        em_tol: float = 1e-6,
        calibration: str | None = "blocked_cv",
        cv_folds: int = 3,
        cv_max_rows: int = 2000,
        calibration_fraction: float = 0.2,
        calibration_level: float = DEFAULT_CALIBRATION_LEVEL,
        selection: str = "one_se",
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
        self.min_cluster_size = min_cluster_size
        self.sharing = sharing
        self.em_tol = em_tol
        self.calibration = calibration
        self.cv_folds = cv_folds
        self.cv_max_rows = cv_max_rows
        self.calibration_fraction = calibration_fraction
        self.calibration_level = calibration_level
        self.selection = selection

    # --------------------------------------------------------------------- fit
    def fit(self, X: npt.ArrayLike, y: npt.ArrayLike) -> BayesianCCR:
        """Choose the structure, then cluster, classify, regress and calibrate.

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
        X_cal, y_cal = Xa[n:], ya[n:]
        Xa, ya = Xa[:n], ya[:n]
        self.scaler_ = RangeScaler().fit(Xa)
        Xs = self.scaler_.transform(Xa)
        y_lo, y_rng = float(ya.min()), float(np.ptp(ya))
        ys = (ya - y_lo) / (y_rng if y_rng > 0 else 1.0)
        seed = None if self.random_state is None else _seed_int(self.random_state)
        d = Xa.shape[1]
        keys = list(self._expert_specs())
        fewest = min(
            min(int(self._new_expert(k)[1].min_samples) for k in keys),
            int(self._fallback_expert()[1].min_samples),
        )
        if n < fewest:
            raise ValueError(
                f"BayesianCCR needs at least {fewest} rows, got n_samples = {n}"
            )
        if self.n_clusters is not None and self.n_clusters > n:
            raise ValueError(
                f"n_clusters={self.n_clusters} is larger than the number of rows ({n})"
            )
        cands = self._candidates(n, d)
        calibrate = self.calibration is not None
        results: dict[str, CVResult] = {}
        note = ""
        cv_rows = 0
        if len(cands) > 1 or self.calibration == "blocked_cv":
            results, cv_rows, note = self._cross_validate(Xs, ya, ys, cands, seed)
        se: dict[str, float] = {}
        if results:
            by_key = {c.key: c for c in cands}
            key, se = select(
                results,
                {k: by_key[k].n_clusters for k in results},
                rule=self.selection,
                block=max(cv_rows // self._folds_used(cv_rows), 1),
            )
            best = by_key[key]
        else:
            # Too few rows to cross-validate: the simplest candidate.
            best = min(cands, key=lambda c: c.n_clusters)
        parts = self._fit_parts(
            Xs, ya, ys, best.n_clusters, best.expert, (best.gate,), seed, quiet=False
        )
        L = int(parts.labels.max()) + 1
        self.labels_ = parts.labels
        self.n_clusters_ = L
        self.cluster_sizes_ = np.bincount(parts.labels, minlength=L)
        self.cluster_scores_: dict[int, float] = {}
        self.gate_name_ = best.gate if best.gate != "-" else self._gate_names()[0]
        self.gate_ = parts.gates[best.gate]
        self.expert_key_ = best.expert
        self.expert_names_ = list(parts.names)
        self._run_em(Xs, ya, parts, best.expert, seed)
        chosen = results.get(best.key)
        self.structure_ = {
            "chosen": best.key,
            "n_clusters": L,
            "expert": best.expert,
            "gate": best.gate,
            "how": (
                (
                    "fewest experts within one standard error of the lowest"
                    if self.selection == "one_se"
                    else "lowest"
                )
                + f" mean out-of-fold CRPS on {self._folds_used(cv_rows)} "
                f"contiguous folds ({cv_rows} rows)"
                + (", each candidate calibrated" if calibrate else "")
                if results
                else (note or "given (one candidate)")
            ),
            "scores": {k: r.score for k, r in results.items()},
            "uncalibrated": {k: r.uncalibrated for k, r in results.items()},
            "standard_errors": se,
            "rule": self.selection,
            "folds": self._folds_used(cv_rows) if results else 0,
            "cv_rows": int(cv_rows),
            "min_cluster_size": self._min_rows(best.expert, d),
            "merged": list(parts.merged),
            "shared": list(parts.shared),
            "failed": list(parts.failed),
            "simplified": list(parts.simplified),
        }
        if note and results:
            self.structure_["note"] = note
        self.cv_scores_ = {k: r.score for k, r in results.items()}
        tau = 1.0
        c = 1.0
        if chosen is not None and calibrate and self.gating == "soft":
            tau = chosen.temperature
        cal_note = ""
        if chosen is not None and self.calibration == "blocked_cv":
            c = chosen.coverage_scale
            cal_note = (
                f"c: split-conformal factor at level {self.calibration_level} "
                f"(at least 1) of the {cv_rows} out-of-fold rows of {best.key}; "
                f"tau: lowest out-of-fold CRPS (CRPS-optimal c was "
                f"{chosen.variance_scale:.4g})"
            )
            if not np.isfinite(c):
                c = chosen.variance_scale
                cal_note = (
                    f"too few out-of-fold rows ({cv_rows}) for a conformal "
                    f"factor at level {self.calibration_level}: c and tau by "
                    "the lowest out-of-fold CRPS"
                )
        elif self.calibration == "blocked_cv":
            cal_note = "too few rows for the blocked CV: not calibrated"
        self._set_calibration(
            c,
            np.full(L, c),
            tau,
            method=self.calibration,
            rows=int(cv_rows) if self.calibration == "blocked_cv" else 0,
            note=cal_note,
        )
        if self.calibration in RECALIBRATION_METHODS:
            self._fit_conformal(X_cal, y_cal)
            self.calibration_["block"] = (int(n), int(n_all))
        return self

    def lean(self, *, dtype: str = "float64", n_inducing: int | None = None) -> LeanCCR:
        """The predictive over plain arrays, numpy and torch twins (cached).

        See :mod:`bayes_ccr.ccr.lean`: the calibrated mixture of
        :meth:`predict_dist` (gate temperature and variance factors included),
        batched over leading dimensions, with ``mean_and_grad``; rebuilt after
        a refit or a recalibration.  ``n_inducing`` caps the points per GP expert (an
        approximation, ``LeanCCR.from_estimator``).
        """
        from bayes_ccr.ccr.lean import lean_ccr

        return lean_ccr(self, dtype=dtype, n_inducing=n_inducing)

    # ------------------------------------------------------------ state, files
    def state(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        """The fitted model as plain data: what :meth:`save` writes.

        Returns
        -------
        meta : dict
            Hyper-parameters (``"params"``), fitted scalars and lists, the
            scaler, the calibration and structure records, and each part's
            ``get_state`` meta (``"gate"``, ``"experts"``): numbers, strings,
            lists and dicts only.
        arrays : dict of str to ndarray
            The parts' arrays (``"gate.*"``, ``"expert<i>.*"``), the training
            ``"labels"`` and the ``"variance_scales"``.

        Raises
        ------
        NotFittedError
            If the model is not fitted.
        ValueError
            If the model uses a custom (callable) expert, which is not data.
        """
        check_is_fitted(self, "experts_")
        if callable(self.expert):
            raise ValueError("a model with a custom (callable) expert cannot be saved")
        arrays: dict[str, np.ndarray] = {}
        g_meta, g_arr = self.gate_.get_state()
        for k, a in g_arr.items():
            arrays[f"gate.{k}"] = np.asarray(a)
        e_metas = []
        for i, e in enumerate(self.experts_):
            m, arr = e.get_state()
            e_metas.append(m)
            for k, a in arr.items():
                arrays[f"expert{i}.{k}"] = np.asarray(a)
        arrays["labels"] = np.asarray(self.labels_, dtype=np.int64)
        arrays["variance_scales"] = np.asarray(self.variance_scales_, dtype=np.float64)
        names = getattr(self, "feature_names_in_", None)
        meta = {
            "params": {k: getattr(self, k) for k in _param_names()},
            "n_features_in": int(self.n_features_in_),
            "feature_names_in": None if names is None else [str(c) for c in names],
            "n_clusters": int(self.n_clusters_),
            "cluster_sizes": [int(s) for s in self.cluster_sizes_],
            "cluster_scores": {
                str(k): float(v) for k, v in self.cluster_scores_.items()
            },
            "expert_names": list(self.expert_names_),
            "loglik_history": [float(v) for v in self.loglik_history_],
            "em_status": self.em_status_,
            "em_rejected_loglik": self.em_rejected_loglik_,
            "em_rejected_steps": list(self.em_rejected_steps_),
            "variance_scale": float(self.variance_scale_),
            "gate_temperature": float(self.gate_temperature_),
            "calibration": self.calibration_,
            "structure": self.structure_,
            "gate_name": str(self.gate_name_),
            "expert_key": str(self.expert_key_),
            "scaler": self.scaler_.to_dict(),
            "gate": g_meta,
            "experts": e_metas,
        }
        return meta, arrays

    @classmethod
    def from_state(cls, meta: dict[str, Any], arrays: dict[str, np.ndarray]) -> Self:
        """The fitted model of a :meth:`state` (today's format).

        Raises
        ------
        ModelFormatError
            If the state is incomplete or inconsistent.
        """
        from bayes_ccr.ccr.experts import expert_from_state

        try:
            model = cls(**meta["params"])
            g_arr = {k[5:]: a for k, a in arrays.items() if k.startswith("gate.")}
            model.gate_ = gate_from_state(meta["gate"], g_arr)
            experts = []
            for i, em in enumerate(meta["experts"]):
                pre = f"expert{i}."
                e_arr = {
                    k[len(pre) :]: a for k, a in arrays.items() if k.startswith(pre)
                }
                experts.append(expert_from_state(em, e_arr))
            model.experts_ = experts
            model.n_features_in_ = int(meta["n_features_in"])
            if meta.get("feature_names_in") is not None:
                model.feature_names_in_ = np.asarray(
                    meta["feature_names_in"], dtype=object
                )
            model.scaler_ = RangeScaler.from_dict(meta["scaler"])
            model.n_clusters_ = int(meta["n_clusters"])
            model.cluster_sizes_ = np.asarray(meta["cluster_sizes"], dtype=np.int64)
            model.cluster_scores_ = {
                int(k): float(v) for k, v in meta["cluster_scores"].items()
            }
            model.labels_ = np.asarray(arrays["labels"], dtype=np.int64)
            model.expert_names_ = list(meta["expert_names"])
            model.loglik_history_ = [float(v) for v in meta["loglik_history"]]
            model.em_status_ = str(meta["em_status"])
            model.em_rejected_loglik_ = meta["em_rejected_loglik"]
            model.em_rejected_steps_ = list(meta["em_rejected_steps"])
            model.gate_name_ = str(meta["gate_name"])
            model.expert_key_ = str(meta["expert_key"])
            model.variance_scale_ = float(meta["variance_scale"])
            model.variance_scales_ = np.asarray(
                arrays["variance_scales"], dtype=np.float64
            )
            model.gate_temperature_ = float(meta["gate_temperature"])
            cal = dict(meta["calibration"])
            block = cal.get("block")
            cal["block"] = None if block is None else (int(block[0]), int(block[1]))
            model.calibration_ = cal
            structure: dict[str, Any] = dict(meta["structure"])
            model.structure_ = structure
            model.cv_scores_ = {
                str(k): float(v) for k, v in structure["scores"].items()
            }
        except (KeyError, TypeError) as exc:
            raise ModelFormatError(f"the state is incomplete: {exc!r}") from exc
        if len(experts) != model.n_clusters_:
            raise ModelFormatError(
                f"{len(experts)} experts for {model.n_clusters_} clusters"
            )
        return model

    def save(self, path: str | Path) -> None:
        """Save to the directory ``path`` (JSON + npz, no pickle; see ``io``)."""
        save_state(*self.state(), path)

    @classmethod
    def load(cls, path: str | Path) -> Self:
        """Load a model written by :meth:`save`; checks format version and integrity."""
        meta, arrays = load_state(path)
        try:
            return cls.from_state(meta, arrays)
        except ModelFormatError as exc:
            raise ModelFormatError(f"{path}: {exc}") from exc

    def __sklearn_tags__(self) -> Any:
        tags = super().__sklearn_tags__()
        tags.input_tags.allow_nan = False
        return tags


def _param_names() -> list[str]:
    """``BayesianCCR.__init__``'s parameters in their order (the saved order)."""
    sig = inspect.signature(BayesianCCR.__init__)
    return [p for p in sig.parameters if p != "self"]
