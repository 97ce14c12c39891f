"""The Bayesian Cluster-Classify-Regress estimator (Etienam et al. §2.4, Eqn 29).

Fit, in the order of the paper, with the structure chosen by predictive skill:

1. **Scale** — X is min-max scaled (Eqn 28,
   :class:`~bayes_ccr.data.scaling.MinMaxScaler`); y is min-max scaled for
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

   * ``"blocked_cv"`` (default): the variance factor c and the gate
     temperature τ that minimise the out-of-fold CRPS of step 2 (no extra
     fits when the structure was chosen; ``cv_folds`` fits otherwise);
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

import functools
import inspect
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from sklearn.base import BaseEstimator, RegressorMixin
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
from bayes_ccr.ccr.structure import (
    Candidate,
    CVResult,
    conformal_scale,
    fit_blocked_cv,
    mondrian_scales,
    select,
    tempered,
)
from bayes_ccr.data.scaling import MinMaxScaler, cluster_features

if TYPE_CHECKING:
    from pathlib import Path

    import numpy.typing as npt
    import torch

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
    "upgrade_params",
]

# Numerical failures of an expert fit (a GP's Cholesky, a solver): caught,
# warned about, and answered with the shared expert of the same family.
# NotPSDError of linear_operator is a RuntimeError.
NUMERICAL_ERRORS = (RuntimeError, np.linalg.LinAlgError, FloatingPointError)


class ExpertFitWarning(UserWarning):
    """An expert failed to fit numerically and the shared expert took its place."""


EXPERT_NAMES = ("gp", "sparse_gp", "bnn", "poly")
#: Expert families ``expert="auto"`` chooses among: key -> (registry name, params).
AUTO_EXPERTS: dict[str, tuple[str, dict[str, Any]]] = {
    "gp": ("gp", {}),
    "poly2": ("poly", {"degree": 2}),
}
#: Families ``expert="auto"`` tries as one expert on all rows only.  A
#: quadratic fitted on one cluster extrapolates its parabola wherever the gate
#: still gives it weight: on Box.csv (blocked CV, issue 15) a 3-quadratic
#: mixture chosen in one fold scored CRPS 2.2 where one quadratic scored 1.1.
AUTO_SINGLE = frozenset({"poly2"})
#: Gates ``gate="auto"`` chooses among.
AUTO_GATES = ("softmax", "forest", "xgboost")
_FALLBACK = ("poly", {"degree": 1})
_GP_NAMES = ("gp", "sparse_gp")

#: Values of ``BayesianCCR(calibration=...)``.
CALIBRATIONS = ("blocked_cv", "conformal", "mondrian", None)
#: The calibrations fitted on a held-out last block (``recalibrate`` refits them).
RECALIBRATION_METHODS = ("conformal", "mondrian")
#: Fewest held-out rows a conformal calibration is fitted on: the 95 %
#: split-conformal factor needs 19 scores (⌈(n + 1)·0.95⌉ <= n).
MIN_RECALIBRATION_ROWS = 20
#: Rows per regime below which a Mondrian factor falls back to the global one.
MONDRIAN_MIN_ROWS = 30


def upgrade_params(params: dict[str, Any]) -> tuple[dict[str, Any], str | None]:
    """Constructor arguments of an older saved model, in today's names.

    Format 1-2 models had ``calibration`` in {None, "blocked_cv"} with
    ``calibration_folds``, and a separate ``recalibration`` in {"conformal",
    "mondrian", "isotonic"} with ``recalibration_fraction``.  Today there is
    one knob: ``recalibration`` becomes ``calibration`` (``"isotonic"``, whose
    recalibrated CDF is not a Gaussian mixture, becomes ``"conformal"``),
    ``recalibration_fraction`` becomes ``calibration_fraction`` and
    ``calibration_folds`` becomes ``cv_folds``.

    Returns
    -------
    params : dict
        Arguments ``BayesianCCR(**params)`` accepts.
    legacy : str or None
        The old ``recalibration`` method, if there was one.
    """
    p = dict(params)
    legacy = p.pop("recalibration", None)
    frac = p.pop("recalibration_fraction", None)
    folds = p.pop("calibration_folds", None)
    if folds is not None:
        p.setdefault("cv_folds", int(folds))
    if legacy is not None:
        p["calibration"] = "conformal" if legacy == "isotonic" else legacy
        if frac is not None:
            p["calibration_fraction"] = float(frac)
    return p, legacy


def _make_expert_by_name(name: str, params: dict[str, Any]) -> Any:
    from bayes_ccr.ccr.experts import make_expert

    return make_expert(name, **params)


@dataclass
class _Parts:
    """A structure fitted on some rows: labels, experts, gates and notes."""

    labels: np.ndarray
    experts: list[Any]
    names: list[str]
    gates: dict[str, Any]
    shared: list[int] = field(default_factory=list)
    merged: list[int] = field(default_factory=list)
    failed: list[dict[str, Any]] = field(default_factory=list)
    simplified: list[int] = field(default_factory=list)
    global_expert: Any = None


class BayesianCCR(RegressorMixin, BaseEstimator):
    """Bayesian Cluster-Classify-Regress regressor with a mixture predictive.

    Parameters
    ----------
    gate : {"auto", "softmax", "forest", "xgboost"}
        Classifier giving g_l(x); ``"auto"`` chooses among the three by
        out-of-fold skill (the paper used XGBoost).
    expert : {"auto", "gp", "sparse_gp", "bnn", "poly"} or callable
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
        Central-interval level the conformal factor is exact for.
    selection : {"one_se", "best"}
        Which candidate is refitted: the one with the fewest experts among
        those within one standard error of the best out-of-fold score
        (default), or the best score (:func:`~bayes_ccr.ccr.structure.select`).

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
        calibration_level: float = 0.9,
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

    # ------------------------------------------------------------------ checks
    def _validate_params_ccr(self) -> None:
        if self.gate != "auto" and self.gate not in GATES:
            raise ValueError(
                f"unknown gate {self.gate!r}; choose 'auto' or one of {sorted(GATES)}"
            )
        if (
            not callable(self.expert)
            and self.expert != "auto"
            and self.expert not in EXPERT_NAMES
        ):
            raise ValueError(
                f"unknown expert {self.expert!r}; choose 'auto', one of "
                f"{list(EXPERT_NAMES)} or pass a callable"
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
        for pname in ("em_iter", "max_clusters", "cv_folds", "cv_max_rows"):
            v = getattr(self, pname)
            if isinstance(v, bool) or not isinstance(v, int | np.integer):
                raise TypeError(f"{pname} must be an int, got {v!r}")
        if self.em_iter < 0:
            raise ValueError(f"em_iter must be >= 0, got {self.em_iter}")
        if self.max_clusters < 1:
            raise ValueError(f"max_clusters must be >= 1, got {self.max_clusters}")
        if self.cv_folds < 2:
            raise ValueError(f"cv_folds must be >= 2, got {self.cv_folds}")
        if self.cv_max_rows < 20:
            raise ValueError(f"cv_max_rows must be >= 20, got {self.cv_max_rows}")
        if self.small_cluster not in ("merge", "shared", "simplify"):
            raise ValueError(
                "small_cluster must be 'merge', 'shared' or 'simplify', "
                f"got {self.small_cluster!r}"
            )
        m = self.min_cluster_size
        if m is not None and (
            isinstance(m, bool) or not isinstance(m, int | np.integer) or m < 1
        ):
            raise ValueError(
                f"min_cluster_size must be a positive int or None, got {m!r}"
            )
        if self.sharing not in ("prior", None):
            raise ValueError(f"sharing must be 'prior' or None, got {self.sharing!r}")
        for pname in ("expert_params", "gate_params"):
            v = getattr(self, pname)
            if v is not None and not isinstance(v, dict):
                raise TypeError(
                    f"{pname} must be a dict or None, got {type(v).__name__}"
                )
        if self.expert == "auto" and self.expert_params:
            bad = set(self.expert_params) - set(AUTO_EXPERTS)
            if bad:
                raise ValueError(
                    f"unknown expert_params keys {sorted(bad)} for expert='auto': "
                    f"it is keyed by candidate, {sorted(AUTO_EXPERTS)}"
                )
        if self.gate == "auto" and self.gate_params:
            bad = set(self.gate_params) - set(AUTO_GATES)
            if bad:
                raise ValueError(
                    f"unknown gate_params keys {sorted(bad)} for gate='auto': it "
                    f"is keyed by gate, {list(AUTO_GATES)}"
                )
        for g in self._gate_names():
            make_gate(g, **self._gate_kwargs(g))  # checks gate_params
        if self.selection not in ("one_se", "best"):
            raise ValueError(
                f"selection must be 'one_se' or 'best', got {self.selection!r}"
            )
        if self.calibration not in CALIBRATIONS:
            raise ValueError(
                f"calibration must be one of {list(CALIBRATIONS)}, "
                f"got {self.calibration!r}"
            )
        for pname in ("calibration_fraction", "calibration_level"):
            f = getattr(self, pname)
            if (
                isinstance(f, bool)
                or not isinstance(f, int | float | np.floating)
                or not 0.0 < float(f) < 1.0
            ):
                raise ValueError(f"{pname} must be a number in (0, 1), got {f!r}")

    # -------------------------------------------------------------- candidates
    def _gate_names(self) -> tuple[str, ...]:
        return AUTO_GATES if self.gate == "auto" else (str(self.gate),)

    def _gate_kwargs(self, name: str) -> dict[str, Any]:
        params = dict(self.gate_params or {})
        if self.gate == "auto":
            return dict(params.get(name) or {})
        return params

    def _expert_specs(self) -> dict[str, Any]:
        """Expert family key -> (registry name, params) or the callable."""
        if callable(self.expert):
            return {"custom": self.expert}
        if self.expert == "auto":
            over = dict(self.expert_params or {})
            return {
                k: (name, {**p, **dict(over.get(k) or {})})
                for k, (name, p) in AUTO_EXPERTS.items()
            }
        return {str(self.expert): (str(self.expert), dict(self.expert_params or {}))}

    def _new_expert(
        self, key: str, prior: dict[str, Any] | None = None
    ) -> tuple[str, Any]:
        """(registry name, unfitted expert) of family ``key``."""
        spec = self._expert_specs()[key]
        if callable(spec):
            return "custom", spec(**dict(self.expert_params or {}))
        name, params = spec
        params = dict(params)
        if self.random_state is not None and _accepts(name, "random_state"):
            params.setdefault("random_state", _seed_int(self.random_state))
        if prior is not None and name in _GP_NAMES:
            params["prior_center"] = prior
        return name, _make_expert_by_name(name, params)

    def _fallback_expert(self) -> tuple[str, Any]:
        return _FALLBACK[0], _make_expert_by_name(_FALLBACK[0], dict(_FALLBACK[1]))

    def _min_rows(self, key: str, n_features: int) -> int:
        if self.min_cluster_size is not None:
            return int(self.min_cluster_size)
        return max(int(self._new_expert(key)[1].min_samples), 5 * int(n_features))

    def _candidates(self, n: int, d: int) -> list[Candidate]:
        out: list[Candidate] = []
        for key in self._expert_specs():
            m = self._min_rows(key, d)
            if self.n_clusters is not None:
                Ls = [int(self.n_clusters)]
            else:
                top = max(1, min(int(self.max_clusters), n // max(2 * m, 1)))
                Ls = list(range(1, top + 1))
            if self.expert == "auto" and key in AUTO_SINGLE:
                Ls = [1]
            for L in Ls:
                gates = self._gate_names() if L > 1 else ("-",)
                out.extend(Candidate(L, key, g) for g in gates)
        return out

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
        self.scaler_ = MinMaxScaler().fit(Xa)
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
        if chosen is not None and self.calibration == "blocked_cv":
            c = chosen.variance_scale
        self._set_calibration(
            c,
            np.full(L, c),
            tau,
            method=self.calibration,
            rows=int(cv_rows) if self.calibration == "blocked_cv" else 0,
            note=""
            if chosen is not None or self.calibration != "blocked_cv"
            else "too few rows for the blocked CV: not calibrated",
        )
        if self.calibration in RECALIBRATION_METHODS:
            self._fit_conformal(X_cal, y_cal)
            self.calibration_["block"] = (int(n), int(n_all))
        return self

    def _folds_used(self, n_rows: int) -> int:
        return int(min(int(self.cv_folds), max(n_rows // 10, 2)))

    def _run_em(
        self, Xs: np.ndarray, ya: np.ndarray, parts: _Parts, key: str, seed: int | None
    ) -> None:
        prior = self._prior_of(parts.global_expert)

        def new_expert(c: int) -> Any:
            if c in parts.simplified:
                return self._fallback_expert()[1]
            return self._new_expert(key, prior)[1]

        em = run_em(
            Xs,
            ya,
            self.gate_,
            parts.experts,
            new_gate=lambda: make_gate(
                self.gate_name_, random_state=seed, **self._gate_kwargs(self.gate_name_)
            ),
            new_expert=new_expert,
            max_iter=int(self.em_iter),
            tol=float(self.em_tol),
        )
        self.gate_ = em.gate
        self.experts_ = em.experts
        self.loglik_history_ = [float(v) for v in em.loglik_history]
        self.em_status_ = em.status
        self.em_rejected_loglik_ = em.rejected_loglik
        self.em_rejected_steps_ = list(em.rejected_steps)

    # ------------------------------------------------------- fit a structure
    def _prior_of(self, expert: Any) -> dict[str, Any] | None:
        if self.sharing != "prior" or expert is None:
            return None
        get = getattr(expert, "hyperparameters", None)
        return get() if callable(get) else None

    def _fit_parts(
        self,
        Xs: np.ndarray,
        y: np.ndarray,
        ys: np.ndarray,
        L: int,
        key: str,
        gates: tuple[str, ...],
        seed: int | None,
        *,
        quiet: bool,
        global_expert: Any = None,
    ) -> _Parts:
        """Cluster into L, handle small clusters, fit experts and the gates.

        ``global_expert`` (the same family fitted on these rows) is reused when
        given; otherwise fitted when L > 1 needs it (sharing, shared clusters,
        a failed fit).
        """
        n, d = Xs.shape
        min_n = self._min_rows(key, d)
        fb_min = int(self._fallback_expert()[1].min_samples)
        if L > 1:
            res = fit_clusters(
                Xs,
                ys,
                int(L),
                max_clusters=max(int(self.max_clusters), 2),
                min_cluster_size=max(min_n, 2),
                weight=self.cluster_weight,
                random_state=seed,
            )
            labels = res.labels
        else:
            labels = np.zeros(n, dtype=np.int64)
        Z = cluster_features(Xs, ys, weight=self.cluster_weight)
        sizes = np.bincount(labels)
        merged: list[int] = []
        small: set[int] = set()
        if sizes.min() < min_n and sizes.size > 1:
            if self.small_cluster == "merge":
                labels, merges = merge_small_clusters(labels, Z, min_n)
                merged = [m[0] for m in merges]
                if not quiet:
                    warnings.warn(
                        f"{len(merges)} cluster(s) smaller than the {min_n} rows an "
                        f"expert of its own needs were merged into their nearest "
                        f"cluster (sizes {merged}); {int(labels.max()) + 1} "
                        "cluster(s) remain",
                        SmallClusterWarning,
                        stacklevel=3,
                    )
            else:
                if self.small_cluster == "simplify":
                    # Below even the fallback's minimum: merge those first.
                    labels, merges = merge_small_clusters(labels, Z, fb_min)
                    merged = [m[0] for m in merges]
                sizes = np.bincount(labels)
                small = {int(i) for i in np.flatnonzero(sizes < min_n)}
                if not quiet and small:
                    what = (
                        "the shared expert (fitted on all rows)"
                        if self.small_cluster == "shared"
                        else "a Bayesian polynomial expert of degree 1"
                    )
                    warnings.warn(
                        f"cluster(s) {sorted(small)} with sizes "
                        f"{[int(sizes[i]) for i in sorted(small)]} are smaller than "
                        f"the {min_n} rows an expert of its own needs; they use "
                        f"{what}",
                        SmallClusterWarning,
                        stacklevel=3,
                    )
        L = int(labels.max()) + 1
        parts = _Parts(labels, [], [], {}, merged=merged)
        parts.global_expert = global_expert
        needs_global = (
            L == 1
            or (self.small_cluster == "shared" and bool(small))
            or (self.sharing == "prior" and self._is_gp(key))
        )
        if parts.global_expert is None and needs_global:
            parts.global_expert = self._fit_global(Xs, y, key)
        prior = self._prior_of(parts.global_expert) if L > 1 else None
        for c in range(L):
            rows = labels == c
            if L == 1:
                name, e = self._new_expert(key)[0], parts.global_expert
            elif c in small and self.small_cluster == "shared":
                name, e = self._new_expert(key)[0], parts.global_expert
                parts.shared.append(c)
            elif c in small:
                name, e = self._fallback_expert()
                e = e.fit(Xs[rows], y[rows])
                parts.simplified.append(c)
            else:
                name, e = self._new_expert(key, prior)
                try:
                    e = e.fit(Xs[rows], y[rows])
                except NUMERICAL_ERRORS as exc:
                    if parts.global_expert is None:
                        parts.global_expert = self._fit_global(Xs, y, key)
                    e = parts.global_expert
                    parts.shared.append(c)
                    parts.failed.append(
                        {"cluster": c, "rows": int(rows.sum()), "error": repr(exc)}
                    )
                    if not quiet:
                        warnings.warn(
                            f"the {name!r} expert of cluster {c} ({int(rows.sum())} "
                            f"rows) failed to fit ({type(exc).__name__}: {exc}); it "
                            "uses the shared expert of the same family (fitted on "
                            "all rows) instead",
                            ExpertFitWarning,
                            stacklevel=3,
                        )
            parts.experts.append(e)
            parts.names.append(name)
        for g in gates:
            gname = g if g != "-" else self._gate_names()[0]
            parts.gates[g] = make_gate(
                gname, random_state=seed, **self._gate_kwargs(gname)
            ).fit(Xs, labels, n_classes=L)
        return parts

    def _is_gp(self, key: str) -> bool:
        spec = self._expert_specs()[key]
        return not callable(spec) and spec[0] in _GP_NAMES

    def _fit_global(self, Xs: np.ndarray, y: np.ndarray, key: str) -> Any:
        """The expert of family ``key`` on all these rows (the shared expert).

        Its numerical failure is raised: there is no expert of the same family
        to fall back to, and another family would change the model silently.
        """
        name, e = self._new_expert(key)
        try:
            return e.fit(Xs, y)
        except NUMERICAL_ERRORS as exc:
            raise type(exc)(
                f"the {name!r} expert fitted on all {Xs.shape[0]} rows (the shared "
                f"expert) failed numerically: {exc}; try another expert or "
                "expert_params (e.g. a larger noise_floor)"
            ) from exc

    # --------------------------------------------------------- cross-validate
    def _cross_validate(
        self,
        Xs: np.ndarray,
        y: np.ndarray,
        ys: np.ndarray,
        cands: list[Candidate],
        seed: int | None,
    ) -> tuple[dict[str, CVResult], int, str]:
        """Out-of-fold predictive of every candidate; each one's calibration."""
        from sklearn.model_selection import KFold

        from bayes_ccr.ccr.experts.gp import LargeClusterWarning

        n = Xs.shape[0]
        rows = np.arange(n)
        if n > int(self.cv_max_rows):
            rows = np.unique(np.linspace(0, n - 1, int(self.cv_max_rows)).round())
            rows = rows.astype(np.int64)
        k = self._folds_used(rows.size)
        fewest = min(int(self._new_expert(c.expert)[1].min_samples) for c in cands)
        if rows.size - rows.size // k - 1 < max(fewest, 2) or rows.size < 2 * k:
            return (
                {},
                0,
                (
                    f"too few rows ({rows.size}) for {k}-fold cross-validation: "
                    "the simplest candidate"
                ),
            )
        groups: dict[tuple[int, str], list[str]] = {}
        for c in cands:
            groups.setdefault((c.n_clusters, c.expert), []).append(c.gate)
        oof: dict[str, list[tuple[np.ndarray, np.ndarray, np.ndarray]]] = {
            c.key: [] for c in cands
        }
        failed: dict[str, str] = {}
        y_parts = []
        for tr, te in KFold(k, shuffle=False).split(rows):
            a, b = rows[tr], rows[te]
            y_parts.append(y[b])
            globals_: dict[str, Any] = {}
            for (L, key), gates in groups.items():
                cand_keys = [Candidate(L, key, g).key for g in gates]
                if any(ck in failed for ck in cand_keys):
                    continue
                try:
                    with warnings.catch_warnings():
                        # The outer fit reports small clusters and the like once.
                        for w in (
                            SmallClusterWarning,
                            ExpertFitWarning,
                            LargeClusterWarning,
                        ):
                            warnings.simplefilter("ignore", w)
                        if key not in globals_ and (L == 1 or self._is_gp(key)):
                            globals_[key] = self._fit_global(Xs[a], y[a], key)
                        parts = self._fit_parts(
                            Xs[a],
                            y[a],
                            ys[a],
                            L,
                            key,
                            tuple(gates),
                            seed,
                            quiet=True,
                            global_expert=globals_.get(key),
                        )
                        mv = [e.predict_moments(Xs[b]) for e in parts.experts]
                except (*NUMERICAL_ERRORS, ValueError) as exc:
                    for ck in cand_keys:
                        failed[ck] = f"{type(exc).__name__}: {exc}"
                    continue
                M = np.column_stack([m for m, _ in mv])
                V = np.column_stack([v for _, v in mv])
                for g, ck in zip(gates, cand_keys, strict=True):
                    G = self._weights(parts.gates[g].predict_proba(Xs[b]))
                    oof[ck].append((G, M, V))
        y_oof = np.concatenate(y_parts)
        results: dict[str, CVResult] = {}
        for ck, pieces in oof.items():
            if ck in failed or len(pieces) != k:
                continue
            Lmax = max(p[0].shape[1] for p in pieces)

            def pad(a: np.ndarray, fill: float, width: int = Lmax) -> np.ndarray:
                out = np.full((a.shape[0], width), fill)
                out[:, : a.shape[1]] = a
                return out

            G = np.vstack([pad(p[0], 0.0) for p in pieces])
            M = np.vstack([pad(p[1], 0.0) for p in pieces])
            V = np.vstack([pad(p[2], 1.0) for p in pieces])
            results[ck] = fit_blocked_cv(
                G, M, V, y_oof, calibrate=self.calibration is not None
            )
        note = ""
        if failed:
            note = "failed in the cross-validation: " + "; ".join(
                f"{k_}: {v}" for k_, v in failed.items()
            )
        return results, int(rows.size), note

    # ------------------------------------------------------------ calibration
    def _n_held_out(self, n: int) -> int:
        """Rows held out at the end for a conformal calibration (0 without)."""
        if self.calibration not in RECALIBRATION_METHODS:
            return 0
        n_cal = round(float(self.calibration_fraction) * n)
        if n_cal < MIN_RECALIBRATION_ROWS:
            raise ValueError(
                f"calibration={self.calibration!r} holds out the last "
                f"{n_cal} of n_samples = {n} rows (calibration_fraction="
                f"{self.calibration_fraction}); it needs at least "
                f"{MIN_RECALIBRATION_ROWS} (the 95 % conformal factor needs 19): "
                "give more rows or a larger calibration_fraction"
            )
        if n - n_cal < 2:
            raise ValueError(
                f"calibration_fraction={self.calibration_fraction} of "
                f"n_samples = {n} rows leaves {n - n_cal} rows to fit the model on"
            )
        return int(n_cal)

    def _set_calibration(
        self,
        c: float,
        scales: np.ndarray,
        tau: float,
        *,
        method: str | None,
        rows: int,
        note: str = "",
        fallbacks: list[int] | None = None,
        block: tuple[int, int] | None = None,
    ) -> None:
        self.variance_scale_ = float(c)
        self.variance_scales_ = np.asarray(scales, dtype=np.float64).copy()
        self.gate_temperature_ = float(tau)
        self.calibration_: dict[str, Any] = {
            "method": method,
            "variance_scale": float(c),
            "variance_scales": [float(v) for v in self.variance_scales_],
            "gate_temperature": float(tau),
            "rows": int(rows),
            "block": block,
            "level": float(self.calibration_level)
            if method in RECALIBRATION_METHODS
            else None,
            "fallbacks": list(fallbacks or []),
            "note": note,
        }

    def recalibrate(self, X_cal: npt.ArrayLike, y_cal: npt.ArrayLike) -> BayesianCCR:
        """Refit a conformal calibration on held-out rows (model unchanged).

        ``fit`` calls it on its last block for ``calibration="conformal"`` or
        ``"mondrian"``; call it directly to recalibrate a fitted (or loaded)
        model on rows of your choice, e.g. after
        ``set_params(calibration="conformal")``.  The gate temperature is kept;
        the variance factors are replaced.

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
        if self.calibration not in RECALIBRATION_METHODS:
            raise ValueError(
                f"recalibrate needs calibration 'conformal' or 'mondrian', got "
                f"{self.calibration!r}: set_params(calibration='conformal') first"
            )
        self._fit_conformal(X_cal, y_cal)
        return self

    def _fit_conformal(self, X_cal: npt.ArrayLike, y_cal: npt.ArrayLike) -> None:
        Xa = validate_data(self, X_cal, reset=False, dtype=np.float64)
        ya = np.asarray(y_cal, dtype=np.float64)
        if ya.shape != (Xa.shape[0],) or not np.all(np.isfinite(ya)):
            raise ValueError(
                f"y_cal must be finite with shape ({Xa.shape[0]},), got {ya.shape}"
            )
        if Xa.shape[0] < MIN_RECALIBRATION_ROWS:
            raise ValueError(
                f"a conformal calibration needs at least {MIN_RECALIBRATION_ROWS} "
                f"held-out rows, got {Xa.shape[0]}"
            )
        Xs = self.scaler_.transform(Xa)
        G, W = self._gate_weights(Xs, calibrated=True)
        M, V = self._moments(Xs)
        level = float(self.calibration_level)
        tau = self.gate_temperature_
        if self.calibration == "mondrian":
            groups = np.argmax(G, axis=1).astype(np.int64)
            c, scales, fb = mondrian_scales(
                W, M, V, ya, groups, level, MONDRIAN_MIN_ROWS
            )
            if fb:
                from bayes_ccr.calibration.conformal import CalibrationWarning

                warnings.warn(
                    f"Mondrian calibration: regime(s) {fb} have fewer than "
                    f"{MONDRIAN_MIN_ROWS} held-out rows; they use the global "
                    f"factor {c:.4g}",
                    CalibrationWarning,
                    stacklevel=3,
                )
            self._set_calibration(
                c, scales, tau, method="mondrian", rows=ya.size, fallbacks=fb
            )
        else:
            c = conformal_scale(W, M, V, ya, level)
            self._set_calibration(
                c, np.full(self.n_clusters_, c), tau, method="conformal", rows=ya.size
            )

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

    def _moments(self, Xs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        mv = [e.predict_moments(Xs) for e in self.experts_]
        return np.column_stack([m for m, _ in mv]), np.column_stack([v for _, v in mv])

    def _gate_weights(
        self, Xs: np.ndarray, *, calibrated: bool
    ) -> tuple[np.ndarray, np.ndarray]:
        """Gate probabilities G and the mixture weights W (τ applied if asked).

        The softmax gate tempers its logits, softmax(z/τ), as the lean form
        does (the same numbers, not just the same mathematics); a tree gate's
        probabilities are raised to 1/τ and renormalised.
        """
        G = self.gate_.predict_proba(Xs)
        tau = float(getattr(self, "gate_temperature_", 1.0))
        if self.gating == "hard" or not calibrated or tau == 1.0:
            return G, self._weights(G)
        from bayes_ccr.ccr.gates import SoftmaxGate

        if isinstance(self.gate_, SoftmaxGate):
            return G, self.gate_.predict_proba(Xs, temperature=tau)
        return G, tempered(G, tau)

    def gate_proba(self, X: npt.ArrayLike) -> np.ndarray:
        """Gate probabilities g_l(x), shape (n_samples, n_clusters_) (τ not applied)."""
        return self.gate_.predict_proba(self._scaled(X))

    def predict_dist(
        self, X: npt.ArrayLike, *, calibrated: bool = True
    ) -> MixturePredictive:
        """Mixture predictive Σ_l w_l(x) N(μ_l(x), c_l σ_l²(x)), noise included.

        ``w`` are the gate probabilities tempered by ``gate_temperature_``
        (``gating="soft"``) or one-hot on the argmax (``"hard"``), c the
        ``variance_scales_``.  ``calibrated=False``: c = τ = 1, the mixture
        before calibration (for a before/after report).
        """
        Xs = self._scaled(X)
        _, W = self._gate_weights(Xs, calibrated=calibrated)
        M, V = self._moments(Xs)
        if not calibrated:
            return MixturePredictive(W, M, V)
        return MixturePredictive(W, M, V * self.variance_scales_)

    def predict(self, X: npt.ArrayLike) -> np.ndarray:
        """Predictive mean, shape (n_samples,).

        Computes only what the mean needs: experts with a ``predict_mean``
        (the GPs: no variance solve) skip their variances.
        """
        Xs = self._scaled(X)
        _, W = self._gate_weights(Xs, calibrated=True)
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
        tau = float(self.gate_temperature_)
        if self.gating == "hard" or not self.gate_.supports_torch:
            with torch.no_grad():
                _, Wn = self._gate_weights(Xs.detach().cpu().numpy(), calibrated=True)
            W = torch.as_tensor(Wn, dtype=torch.float64, device=X.device)
        else:
            # softmax(z/τ): the logits divided by the gate temperature.
            W = self.gate_.predict_proba_torch(Xs, temperature=tau)
        mv = [e.predict_moments_torch(Xs) for e in self.experts_]
        M = torch.stack([m for m, _ in mv], dim=1)
        scales = torch.as_tensor(self.variance_scales_, dtype=torch.float64)
        V = torch.stack([v for _, v in mv], dim=1) * scales
        mean, var = mixture_moments(W, M, V)
        return mean, var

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


@functools.lru_cache(maxsize=64)
def _accepts(name: str, param: str) -> bool:
    """Whether expert ``name``'s class takes keyword ``param`` (cached: the
    structure search builds hundreds of experts)."""
    try:
        from bayes_ccr.ccr.experts import EXPERTS
    except ImportError:  # pragma: no cover - experts package without a registry
        return param != "random_state" or name != "poly"
    cls = EXPERTS.get(name)
    if cls is None:
        return False
    return param in inspect.signature(cls).parameters
