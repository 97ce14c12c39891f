"""Fitting a CCR structure on rows, and scoring candidates out of fold.

:class:`_Fitting` holds the steps 3-8 of :mod:`bayes_ccr.ccr.estimator`'s
module docstring for one candidate (cluster, small clusters, shared strength,
gate, experts, EM) and the blocked cross-validation of step 2 that scores
every candidate.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from bayes_ccr.ccr.cluster import (
    SmallClusterWarning,
    fit_clusters,
    merge_small_clusters,
)
from bayes_ccr.ccr.em import run_em
from bayes_ccr.ccr.gates import make_gate
from bayes_ccr.ccr.options import _Options
from bayes_ccr.ccr.structure import Candidate, CVResult, fit_blocked_cv
from bayes_ccr.data.scaling import cluster_features

__all__ = ["NUMERICAL_ERRORS", "ExpertFitWarning"]


# Numerical failures of an expert fit (a GP's Cholesky, a solver): caught,
# warned about, and answered with the shared expert of the same family.
# NotPSDError of linear_operator is a RuntimeError.
NUMERICAL_ERRORS = (RuntimeError, np.linalg.LinAlgError, FloatingPointError)


class ExpertFitWarning(UserWarning):
    """An expert failed to fit numerically and the shared expert took its place."""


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


class _Fitting(_Options):
    """Fit one structure (:meth:`_fit_parts`), score candidates, run EM."""

    gate_: Any
    gate_name_: str
    experts_: list[Any]
    loglik_history_: list[float]
    em_status_: str
    em_rejected_loglik_: float | None
    em_rejected_steps_: list[str]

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
                G,
                M,
                V,
                y_oof,
                calibrate=self.calibration is not None,
                level=(
                    float(self.calibration_level)
                    if self.calibration == "blocked_cv"
                    else None
                ),
            )
        note = ""
        if failed:
            note = "failed in the cross-validation: " + "; ".join(
                f"{k_}: {v}" for k_, v in failed.items()
            )
        return results, int(rows.size), note
