"""Cluster step of CCR (Etienam et al. §2.4, Eqn 23-25 with the Eqn 28 scaling).

K-means runs on the stacked pair ``[x_scaled, C·y_scaled]`` built by
:func:`bayes_ccr.data.scaling.cluster_features`: inputs and target are min-max
scaled to [0, 1] and the target is weighted by C = 10·d, so the jumps of y (the
regimes CCR is meant for) dominate the cluster geometry.

Choosing L automatically
------------------------
:class:`~bayes_ccr.ccr.estimator.BayesianCCR` does not use this rule: it
chooses L (1 included) by out-of-fold predictive skill
(:mod:`bayes_ccr.ccr.structure`) and calls :func:`fit_clusters` with L given.
A clustering criterion is blind to predictive skill (on smooth data without
regimes it still splits, tested).  For callers of :func:`fit_clusters` with
``n_clusters=None`` the number of clusters is chosen by the **mean
silhouette** of the K-means partition over L = 2 .. ``max_clusters``.  Why the
silhouette and not the elbow or a BIC:

* the elbow has no objective rule for where the bend is;
* a BIC needs a density model of the clustering features, and a spherical or
  diagonal Gaussian is a poor one here (x is roughly uniform, the weighted y is
  multi-modal), so BIC keeps adding clusters to fit the shape of the uniform
  inputs rather than regimes of y;
* the silhouette measures exactly what CCR wants — points closer to their own
  regime than to the next — and is scale-free once Eqn 28 fixed the scales.

The silhouette cannot score L = 1, and K-means finds a silhouette of about
0.25 in structureless data too (Gaussian noise in three dimensions gives
0.22-0.27 across seeds), so an absolute threshold alone cannot tell regimes
from noise.  Each candidate L is therefore also scored on a **null reference**:
Gaussian data with the same mean and covariance as the clustering features,
the same number of rows, ``n_reference`` seeded draws (in the spirit of the gap
statistic, Tibshirani, Walther & Hastie 2001, with a Gaussian rather than a
uniform reference because the weighted y stretches the features along one
axis).  An L qualifies when its silhouette is at least ``min_silhouette``
(default 0.25, Kaufman & Rousseeuw's "no substantial structure" threshold) and
exceeds the reference's by ``min_excess`` (default 0.1: structureless data
stays within about 0.04 of its reference, a step in y exceeds it by about
0.4).  The qualified L with the best silhouette is used; with none, one
cluster is used and CCR reduces to its single expert.
Silhouettes are computed on a seeded subsample of at most 2,000 rows (the exact
score is O(n²)).  Candidate L are limited so that an average cluster still has
``min_cluster_size`` rows.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np
from sklearn.cluster import KMeans
from sklearn.metrics import silhouette_score

from bayes_ccr.data.scaling import cluster_features

__all__ = [
    "ClusterResult",
    "SmallClusterWarning",
    "fit_clusters",
    "merge_small_clusters",
]

_SILHOUETTE_SAMPLE = 2000


class SmallClusterWarning(UserWarning):
    """A cluster had fewer rows than its expert needs and was merged or simplified."""


@dataclass
class ClusterResult:
    """Outcome of the cluster step.

    Attributes
    ----------
    labels : ndarray of int, shape (n_samples,)
        Cluster index of each training row, in 0 .. n_clusters - 1.
    centers : ndarray of shape (n_clusters, n_features + 1)
        K-means centres in the clustering space ``[x_scaled, C·y_scaled]``.
    n_clusters : int
    scores : dict
        Mean silhouette per candidate L when L was chosen automatically.
    reference_scores : dict
        Mean silhouette of the same L on the Gaussian null reference.
    """

    labels: np.ndarray
    centers: np.ndarray
    n_clusters: int
    scores: dict[int, float] = field(default_factory=dict)
    reference_scores: dict[int, float] = field(default_factory=dict)


def _kmeans(Z: np.ndarray, n_clusters: int, seed: int, n_init: int) -> KMeans:
    km = KMeans(n_clusters=n_clusters, n_init=n_init, random_state=seed)
    return km.fit(Z)


def fit_clusters(
    X_scaled: np.ndarray,
    y_scaled: np.ndarray,
    n_clusters: int | None = None,
    *,
    max_clusters: int = 8,
    min_cluster_size: int = 10,
    min_silhouette: float = 0.25,
    min_excess: float = 0.1,
    n_reference: int = 2,
    weight: float | None = None,
    n_init: int = 10,
    random_state: int | np.random.Generator | None = None,
) -> ClusterResult:
    """K-means on the Eqn 28 features, with L given or chosen by silhouette.

    Parameters
    ----------
    X_scaled : ndarray of shape (n_samples, n_features)
        Inputs min-max scaled to about [0, 1].
    y_scaled : ndarray of shape (n_samples,)
        Target min-max scaled to about [0, 1].
    n_clusters : int or None
        L; ``None`` chooses it by mean silhouette (see the module docstring).
    max_clusters : int
        Largest L tried when choosing automatically.
    min_cluster_size : int
        Candidate L are capped at ``n_samples // min_cluster_size``.
    min_silhouette : float
        An L qualifies only with at least this silhouette.
    min_excess : float
        An L qualifies only when its silhouette exceeds the null reference's
        by this much (see the module docstring).
    n_reference : int
        Null-reference draws averaged per L.
    weight : float or None
        C of Eqn 28; ``None`` is the paper's 10·d.
    n_init : int
        K-means restarts (fixed, so results do not depend on sklearn defaults).
    random_state : int, Generator or None
        Seed of K-means and of the silhouette subsample.

    Returns
    -------
    ClusterResult
    """
    Z = cluster_features(X_scaled, y_scaled, weight=weight)
    n = Z.shape[0]
    seed = _seed_int(random_state)
    if n_clusters is not None:
        if isinstance(n_clusters, bool) or not isinstance(n_clusters, int | np.integer):
            raise TypeError(f"n_clusters must be an int or None, got {n_clusters!r}")
        if n_clusters < 1:
            raise ValueError(f"n_clusters must be >= 1, got {n_clusters}")
        if n_clusters > n:
            raise ValueError(
                f"n_clusters={n_clusters} is larger than the number of rows ({n})"
            )
        km = _kmeans(Z, int(n_clusters), seed, n_init)
        return _relabel(km.labels_, km.cluster_centers_, {})
    if max_clusters < 2:
        raise ValueError(f"max_clusters must be >= 2, got {max_clusters}")
    top = min(max_clusters, n // max(min_cluster_size, 1))
    if top < 2:
        return _one_cluster(Z)
    if n_reference < 1:
        raise ValueError(f"n_reference must be >= 1, got {n_reference}")
    rng = np.random.default_rng(seed)
    sub = rng.choice(n, size=_SILHOUETTE_SAMPLE, replace=False) if n > 2000 else None
    refs = [
        rng.multivariate_normal(Z.mean(axis=0), np.cov(Z.T), size=n)
        for _ in range(n_reference)
    ]
    scores: dict[int, float] = {}
    ref_scores: dict[int, float] = {}
    fits: dict[int, KMeans] = {}
    for L in range(2, top + 1):
        km = _kmeans(Z, L, seed, n_init)
        s = _silhouette(Z, km.labels_, sub)
        if s is None:
            continue
        ref = [_silhouette(R, _kmeans(R, L, seed, n_init).labels_, sub) for R in refs]
        scores[L] = s
        ref_scores[L] = float(np.mean([r for r in ref if r is not None] or [-1.0]))
        fits[L] = km
    ok = [
        L
        for L in scores
        if scores[L] >= min_silhouette and scores[L] - ref_scores[L] >= min_excess
    ]
    if not ok:
        res = _one_cluster(Z)
    else:
        best = max(ok, key=lambda k: (scores[k], -k))
        res = _relabel(fits[best].labels_, fits[best].cluster_centers_, scores)
    res.scores, res.reference_scores = scores, ref_scores
    return res


def _silhouette(
    Z: np.ndarray, labels: np.ndarray, sub: np.ndarray | None
) -> float | None:
    """Mean silhouette on the subsample, or None where it is undefined (one label)."""
    zs, ls = (Z, labels) if sub is None else (Z[sub], labels[sub])
    if np.unique(ls).size < 2:
        return None
    return float(silhouette_score(zs, ls))


def merge_small_clusters(
    labels: np.ndarray, Z: np.ndarray, min_size: int
) -> tuple[np.ndarray, list[tuple[int, int]]]:
    """Merge clusters below ``min_size`` rows into the nearest cluster.

    The nearest cluster is the one whose centre (mean of its rows in the
    clustering space ``Z``) is closest to the small cluster's centre.  Repeats
    from the smallest cluster until every cluster has ``min_size`` rows or only
    one is left.  Labels are renumbered 0 .. L' - 1 in order of first centre.

    Returns
    -------
    labels : ndarray of int
        New labels.
    merges : list of (int, int)
        ``(size, into_size)`` of each merge, for the warning message.
    """
    lab = np.asarray(labels).copy()
    merges: list[tuple[int, int]] = []
    while True:
        ids, counts = np.unique(lab, return_counts=True)
        if ids.size <= 1 or counts.min() >= min_size:
            break
        small = ids[np.argmin(counts)]
        centres = np.stack([Z[lab == i].mean(axis=0) for i in ids])
        d = np.linalg.norm(centres - centres[ids == small][0], axis=1)
        d[ids == small] = np.inf
        target = ids[np.argmin(d)]
        merges.append((int(counts.min()), int(counts[ids == target][0])))
        lab[lab == small] = target
    _, lab = np.unique(lab, return_inverse=True)
    return lab.astype(np.int64), merges


def _one_cluster(Z: np.ndarray) -> ClusterResult:
    return ClusterResult(
        labels=np.zeros(Z.shape[0], dtype=np.int64),
        centers=Z.mean(axis=0, keepdims=True),
        n_clusters=1,
    )


def _relabel(
    labels: np.ndarray, centers: np.ndarray, scores: dict[int, float]
) -> ClusterResult:
    """Order clusters by their (weighted) target centre, so labels are stable."""
    present = np.unique(labels)
    if present.size < centers.shape[0]:
        warnings.warn(
            f"K-means left {centers.shape[0] - present.size} empty cluster(s); "
            "they are dropped",
            SmallClusterWarning,
            stacklevel=3,
        )
    centers = centers[present]
    order = np.argsort(centers[:, -1], kind="stable")
    remap = np.empty(int(present.max()) + 1, dtype=np.int64)
    remap[present[order]] = np.arange(present.size)
    return ClusterResult(
        labels=remap[labels],
        centers=centers[order],
        n_clusters=int(present.size),
        scores=scores,
    )


def _seed_int(random_state: int | np.random.Generator | None) -> int:
    """One integer seed from an int, a Generator or None (None gives 0)."""
    if random_state is None:
        return 0
    if isinstance(random_state, np.random.Generator):
        return int(random_state.integers(0, 2**31 - 1))
    if isinstance(random_state, bool) or not isinstance(random_state, int | np.integer):
        raise TypeError(
            "random_state must be an int, a numpy Generator or None, "
            f"got {random_state!r}"
        )
    return int(random_state)
