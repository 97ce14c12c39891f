"""The hyper-parameters of :class:`~bayes_ccr.ccr.estimator.BayesianCCR`.

Their allowed values, their validation, and what they name: the expert
families and gates the structure search tries (:class:`Candidate`), the
experts each family builds, the rows a cluster needs, the rows a conformal
calibration holds out.  The estimator's other parts (fitting, prediction,
calibration) read the hyper-parameters only through this class.
"""

from __future__ import annotations

import functools
import inspect
from collections.abc import Callable
from typing import Any

import numpy as np

from bayes_ccr.ccr.cluster import _seed_int
from bayes_ccr.ccr.experts.registry import EXPERT_NAMES
from bayes_ccr.ccr.gates import GATES, make_gate
from bayes_ccr.ccr.structure import Candidate

__all__ = [
    "AUTO_EXPERTS",
    "AUTO_GATES",
    "AUTO_SINGLE",
    "CALIBRATIONS",
    "DEFAULT_CALIBRATION_LEVEL",
    "EXPERT_NAMES",
    "MIN_RECALIBRATION_ROWS",
    "MONDRIAN_MIN_ROWS",
    "RECALIBRATION_METHODS",
]

#: Expert families ``expert="auto"`` chooses among: key -> (registry name, params).
AUTO_EXPERTS: dict[str, tuple[str, dict[str, Any]]] = {
    "gp": ("gp", {}),
    "poly2": ("poly", {"degree": 2}),
}
# Not among them: "trend_gp" (a GP on a quadratic's residuals).  Added to the
# search on the paper's files (blocked 6-fold CV, issue 15) it was chosen for
# the April block of GSHP.csv, where its residual GP extrapolates a regime
# seen on four days (CRPS 2.33 there, 1.32 with the quadratic), and the
# pooled CRPS of the default rose from 0.68 to 0.85.  It stays an
# ``expert="trend_gp"`` option.
#: Families ``expert="auto"`` tries as one expert on all rows only.  A
#: quadratic fitted on one cluster extrapolates its parabola wherever the gate
#: still gives it weight: on Box.csv (blocked CV, issue 15) a 3-quadratic
#: mixture chosen in one fold scored CRPS 2.2 where one quadratic scored 1.1.
AUTO_SINGLE = frozenset({"poly2"})
#: Gates ``gate="auto"`` chooses among.
AUTO_GATES = ("softmax", "forest", "xgboost")
_FALLBACK = ("poly", {"degree": 1})
_GP_NAMES = ("gp", "sparse_gp", "trend_gp")

#: Values of ``BayesianCCR(calibration=...)``.
CALIBRATIONS = ("blocked_cv", "conformal", "mondrian", None)
#: The calibrations fitted on a held-out last block (``recalibrate`` refits them).
RECALIBRATION_METHODS = ("conformal", "mondrian")
#: Fewest held-out rows a conformal calibration is fitted on: the 95 %
#: split-conformal factor needs 19 scores (⌈(n + 1)·0.95⌉ <= n).
MIN_RECALIBRATION_ROWS = 20
#: Rows per regime below which a Mondrian factor falls back to the global one.
MONDRIAN_MIN_ROWS = 30
#: ``calibration_level``'s default (also the level older saved models are
#: converted at: they stored none).
DEFAULT_CALIBRATION_LEVEL = 0.9


def _make_expert_by_name(name: str, params: dict[str, Any]) -> Any:
    from bayes_ccr.ccr.experts import make_expert

    return make_expert(name, **params)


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


class _Options:
    """Hyper-parameters as ``BayesianCCR.__init__`` stores them, and their rules."""

    gate: str
    expert: str | Callable[..., Any]
    n_clusters: int | None
    gating: str
    em_iter: int
    random_state: int | None
    expert_params: dict[str, Any] | None
    gate_params: dict[str, Any] | None
    max_clusters: int
    cluster_weight: float | None
    small_cluster: str
    min_cluster_size: int | None
    sharing: str | None
    em_tol: float
    calibration: str | None
    cv_folds: int
    cv_max_rows: int
    calibration_fraction: float
    calibration_level: float
    selection: str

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
        for pname, by, keys in (
            ("expert_params", "candidate", list(AUTO_EXPERTS)),
            ("gate_params", "gate", list(AUTO_GATES)),
        ):
            given = getattr(self, pname)
            bad = set(given or {}) - set(keys)
            if getattr(self, pname.split("_")[0]) == "auto" and bad:
                raise ValueError(
                    f"unknown {pname} keys {sorted(bad)} for "
                    f"{pname.split('_')[0]}='auto': it is keyed by {by}, {keys}"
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

    def _folds_used(self, n_rows: int) -> int:
        return int(min(int(self.cv_folds), max(n_rows // 10, 2)))

    def _is_gp(self, key: str) -> bool:
        spec = self._expert_specs()[key]
        return not callable(spec) and spec[0] in _GP_NAMES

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

    def _weights(self, G: np.ndarray) -> np.ndarray:
        if self.gating == "hard":
            H = np.zeros_like(G)
            H[np.arange(G.shape[0]), np.argmax(G, axis=1)] = 1.0
            return H
        return G
