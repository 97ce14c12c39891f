"""Tree gates: XGBoost (the paper's choice) and a random forest kept as node arrays.

Soft labels train them by row duplication: each row appears once per class
with that class's probability as its sample weight (rows with weight below
1e-8 dropped), which is the weighted cross-entropy the EM M-step asks for.
Tree gates are piecewise constant in x: their torch path is not
differentiable (``supports_torch`` is False).

The forest's trees are kept as plain node arrays (children, feature, threshold,
class fractions) and predictions always use those arrays, so a saved gate
predicts exactly what the fitted one did, without pickle; XGBoost's booster is
kept in its own JSON format.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import Any, Self

import numpy as np

from bayes_ccr.ccr.cluster import _seed_int
from bayes_ccr.ccr.gates.base import Gate, check_X

__all__ = [
    "FOREST_KEYS",
    "SORTED_TRAVERSAL_ROWS",
    "CompiledForest",
    "ForestGate",
    "XGBoostGate",
    "booster_from_bytes",
    "booster_to_bytes",
    "forest_arrays",
    "forest_predict",
    "forest_predict_reference",
    "forest_trees",
    "xgboost_proba",
]

#: The node arrays of a forest gate (its saved state and its lean form).
FOREST_KEYS = ("offset", "left", "right", "feature", "threshold", "value")
#: From this many rows on :func:`forest_predict` sorts them before the traversal
#: (on the benchmark's gate the sort paid from 128 rows on and cost 2-4 % below).
SORTED_TRAVERSAL_ROWS = 128


def _duplicate(
    X: np.ndarray, R: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rows repeated once per class with the class probability as weight."""
    n, L = R.shape
    rows = np.repeat(np.arange(n), L)
    cls = np.tile(np.arange(L), n)
    w = R.reshape(-1)
    keep = w > 1e-8
    return X[rows[keep]], cls[keep], w[keep]


class _TreeGate(Gate):
    """Fit and predict of a tree gate around its trees (``_model``)."""

    #: The fitted trees: a booster or node arrays (None for a one-class gate).
    _model: Any = None

    def fit(
        self, X: np.ndarray, labels: np.ndarray, n_classes: int | None = None
    ) -> Self:
        """Fit on hard (n,) or soft (n, L) labels."""
        x, R = self._prepare(X, labels, n_classes)
        assert self.classes_ is not None
        self._model = None
        if self.classes_.size < 2:
            return self
        Rp = R[:, self.classes_]
        xd, cls, w = _duplicate(x, Rp / Rp.sum(axis=1, keepdims=True))
        self._model = self._fit_trees(xd, cls, w, self.classes_.size)
        return self

    def _fit_trees(
        self, X: np.ndarray, cls: np.ndarray, w: np.ndarray, n_present: int
    ) -> Any:
        """The fitted trees on duplicated rows (classes 0..n_present-1)."""
        raise NotImplementedError

    def _predict_trees(self, x: np.ndarray) -> np.ndarray:
        """Probabilities over the present classes, (n, n_present)."""
        raise NotImplementedError

    def predict_proba(self, X: np.ndarray) -> np.ndarray:
        """Gate probabilities g_l(x), shape (n_samples, n_classes), rows sum to 1."""
        self._check_fitted()
        x = check_X(X, self.n_features_)
        if self._model is None:
            return self._constant(x.shape[0])
        return self._expand(self._predict_trees(x))


def booster_to_bytes(booster: Any) -> np.ndarray:
    """An XGBoost booster as its JSON model, uint8 bytes (data, not pickle)."""
    raw = booster.save_raw(raw_format="json")
    return np.frombuffer(bytes(raw), dtype=np.uint8).copy()


def booster_from_bytes(data: np.ndarray) -> Any:
    """Inverse of :func:`booster_to_bytes` (one thread)."""
    import xgboost as xgb

    booster = xgb.Booster(params={"nthread": 1})
    booster.load_model(bytearray(np.asarray(data).tobytes()))
    return booster


def xgboost_proba(booster: Any, x: np.ndarray) -> np.ndarray:
    """The booster's class probabilities at float64 rows x, (n, n_present)."""
    import xgboost as xgb

    P = booster.predict(xgb.DMatrix(x, nthread=1))
    return np.asarray(P, dtype=np.float64).reshape(x.shape[0], -1)


class XGBoostGate(_TreeGate):
    """Gradient-boosted tree classifier gate (the paper's choice).

    Objective ``multi:softprob`` for every L >= 2, ``nthread=1``, fixed seed.

    Parameters
    ----------
    n_estimators, max_depth, learning_rate, subsample, min_child_weight, reg_lambda
        XGBoost parameters (``num_boost_round`` is ``n_estimators``).
    random_state : int, Generator or None
        Seed of XGBoost (``None`` is 0).
    """

    name = "xgboost"

    def __init__(
        self,
        random_state: int | np.random.Generator | None = None,
        *,
        n_estimators: int = 100,
        max_depth: int = 3,
        learning_rate: float = 0.1,
        subsample: float = 1.0,
        min_child_weight: float = 1.0,
        reg_lambda: float = 1.0,
    ) -> None:
        super().__init__(random_state)
        self.n_estimators = n_estimators
        self.max_depth = max_depth
        self.learning_rate = learning_rate
        self.subsample = subsample
        self.min_child_weight = min_child_weight
        self.reg_lambda = reg_lambda

    def _params(self, n_present: int) -> dict[str, Any]:
        return {
            "objective": "multi:softprob",
            "num_class": n_present,
            "max_depth": int(self.max_depth),
            "eta": float(self.learning_rate),
            "subsample": float(self.subsample),
            "min_child_weight": float(self.min_child_weight),
            "lambda": float(self.reg_lambda),
            "nthread": 1,
            "seed": _seed_int(self.random_state),
            "tree_method": "hist",
            "verbosity": 0,
        }

    def _fit_trees(
        self, X: np.ndarray, cls: np.ndarray, w: np.ndarray, n_present: int
    ) -> Any:
        import xgboost as xgb

        dtrain = xgb.DMatrix(X, label=cls, weight=w, nthread=1)
        return xgb.train(
            self._params(n_present), dtrain, num_boost_round=int(self.n_estimators)
        )

    def _predict_trees(self, x: np.ndarray) -> np.ndarray:
        return xgboost_proba(self._model, x)

    def get_state(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        """JSON-safe meta and arrays; the booster is stored in XGBoost's JSON format."""
        self._check_fitted()
        arrays: dict[str, np.ndarray] = {}
        if self._model is not None:
            arrays["xgboost_json"] = booster_to_bytes(self._model)
        return self._base_meta(), arrays

    @classmethod
    def from_state(
        cls, meta: dict[str, Any], arrays: dict[str, np.ndarray]
    ) -> XGBoostGate:
        """Rebuild a gate saved by :meth:`get_state`."""
        gate = cls._unfitted_from(meta)
        if "xgboost_json" in arrays:
            gate._model = booster_from_bytes(arrays["xgboost_json"])
        return gate


class ForestGate(_TreeGate):
    """Random-forest classifier gate, predicting from plain node arrays.

    Parameters
    ----------
    n_estimators, max_depth, min_samples_leaf, max_features
        scikit-learn ``RandomForestClassifier`` parameters.
    random_state : int, Generator or None
    """

    name = "forest"

    def __init__(
        self,
        random_state: int | np.random.Generator | None = None,
        *,
        n_estimators: int = 100,
        max_depth: int | None = 8,
        min_samples_leaf: int = 2,
        max_features: str | float | None = "sqrt",
    ) -> None:
        super().__init__(random_state)
        self.n_estimators = n_estimators
        self.max_depth = max_depth
        self.min_samples_leaf = min_samples_leaf
        self.max_features = max_features

    def _fit_trees(
        self, X: np.ndarray, cls: np.ndarray, w: np.ndarray, n_present: int
    ) -> Any:
        from sklearn.ensemble import RandomForestClassifier

        rf = RandomForestClassifier(
            n_estimators=int(self.n_estimators),
            max_depth=self.max_depth,
            min_samples_leaf=int(self.min_samples_leaf),
            max_features=self.max_features,
            random_state=_seed_int(self.random_state),
            n_jobs=1,
        ).fit(X, cls, sample_weight=w)
        return forest_arrays(rf, n_present)

    def _predict_trees(self, x: np.ndarray) -> np.ndarray:
        return forest_predict(self._model, x, self._compiled())

    def _compiled(self) -> CompiledForest | None:
        """:func:`forest_trees` of the node arrays, built once per fit or load."""
        cache = self.__dict__.get("_trees_cache")
        if cache is None or cache[0] is not self._model:
            assert self.n_features_ is not None
            cache = (self._model, forest_trees(self._model, self.n_features_))
            self.__dict__["_trees_cache"] = cache
        return cache[1]

    def get_state(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        """JSON-safe meta and the trees' node arrays."""
        self._check_fitted()
        return self._base_meta(), dict(self._model or {})

    @classmethod
    def from_state(
        cls, meta: dict[str, Any], arrays: dict[str, np.ndarray]
    ) -> ForestGate:
        """Rebuild a gate saved by :meth:`get_state`."""
        gate = cls._unfitted_from(meta)
        if arrays:
            missing = [k for k in FOREST_KEYS if k not in arrays]
            if missing:
                raise ValueError(f"forest gate state lacks arrays {missing}")
            gate._model = {k: np.asarray(arrays[k]) for k in FOREST_KEYS}
            # Damaged node arrays are refused on load (forest_trees checks them).
            gate._compiled()
        return gate


def forest_arrays(rf: Any, n_classes: int) -> dict[str, np.ndarray]:
    """Concatenate the node arrays of all trees, child indices made global."""
    lefts, rights, feats, thrs, vals, offs = [], [], [], [], [], []
    start = 0
    for est in rf.estimators_:
        t = est.tree_
        left = t.children_left.astype(np.int64)
        right = t.children_right.astype(np.int64)
        leaf = left < 0
        lefts.append(np.where(leaf, -1, left + start))
        rights.append(np.where(leaf, -1, right + start))
        feats.append(np.where(leaf, 0, t.feature).astype(np.int64))
        thrs.append(t.threshold.astype(np.float64))
        v = np.zeros((t.node_count, n_classes))
        cls = est.classes_.astype(np.int64)
        raw = t.value[:, 0, :]
        v[:, cls] = raw / raw.sum(axis=1, keepdims=True)
        vals.append(v)
        offs.append(start)
        start += t.node_count
    return {
        "offset": np.asarray(offs, dtype=np.int64),
        "left": np.concatenate(lefts),
        "right": np.concatenate(rights),
        "feature": np.concatenate(feats),
        "threshold": np.concatenate(thrs),
        "value": np.concatenate(vals),
    }


@dataclass(frozen=True)
class CompiledForest:
    """A forest's trees as scikit-learn ``Tree`` objects (:func:`forest_trees`).

    Iterates and indexes like the list of its trees.

    Attributes
    ----------
    trees : tuple of sklearn.tree._tree.Tree
    sort_feature : int
        The input :func:`forest_predict` orders rows by before the traversal:
        the one the trees split on most, each split weighted by 2^-depth (the
        share of rows that reach it in a balanced tree).
    """

    trees: tuple[Any, ...]
    sort_feature: int

    def __iter__(self) -> Any:
        return iter(self.trees)

    def __len__(self) -> int:
        return len(self.trees)

    def __getitem__(self, i: int) -> Any:
        return self.trees[i]


def forest_trees(
    nodes: dict[str, np.ndarray], n_features: int
) -> CompiledForest | None:
    """The forest's node arrays as scikit-learn ``Tree`` objects, or None.

    scikit-learn's compiled traversal is what ``RandomForestClassifier`` itself
    predicts with: about 8 times faster than :func:`forest_predict_reference`
    on the benchmark's gate (100 trees, depth 8), with the same numbers
    (float32 split test, same leaf fractions; tested bit for bit).  The trees
    are rebuilt from the arrays through ``Tree.__setstate__`` (plain arrays:
    nothing is unpickled); None where this scikit-learn's ``Tree`` does not
    accept them, and callers then use the reference.

    Raises
    ------
    ValueError
        If the arrays do not describe trees over ``n_features`` inputs (a child
        outside its tree or not after its parent, a feature out of range):
        compiled code would read out of bounds or never stop, so a damaged
        saved gate is refused here.
    """
    left = np.asarray(nodes["left"], dtype=np.int64)
    right = np.asarray(nodes["right"], dtype=np.int64)
    feature = np.asarray(nodes["feature"], dtype=np.int64)
    value = np.asarray(nodes["value"], dtype=np.float64)
    bounds = [*np.asarray(nodes["offset"], dtype=np.int64).tolist(), left.size]
    _check_nodes(left, right, feature, value, bounds, n_features)
    try:
        from sklearn.tree._tree import NODE_DTYPE, Tree
    except ImportError:  # pragma: no cover - a scikit-learn without them
        return None
    n_classes = np.array([value.shape[1]], dtype=np.intp)
    trees = []
    try:
        for a, b in itertools.pairwise(bounds):
            leaf = left[a:b] < 0
            rec = np.zeros(b - a, dtype=NODE_DTYPE)
            rec["left_child"] = np.where(leaf, -1, left[a:b] - a)
            rec["right_child"] = np.where(leaf, -1, right[a:b] - a)
            rec["feature"] = np.where(leaf, -2, feature[a:b])
            rec["threshold"] = np.where(leaf, -2.0, nodes["threshold"][a:b])
            rec["n_node_samples"] = 1
            rec["weighted_n_node_samples"] = 1.0
            tree = Tree(int(n_features), n_classes, 1)
            tree.__setstate__(
                {
                    "max_depth": _depth(rec["left_child"], rec["right_child"]),
                    "node_count": b - a,
                    "nodes": rec,
                    "values": np.ascontiguousarray(value[a:b, None, :]),
                }
            )
            trees.append(tree)
    except (TypeError, ValueError, KeyError):  # pragma: no cover - other layouts
        return None
    return CompiledForest(
        tuple(trees), _sort_feature(left, right, feature, bounds, n_features)
    )


def _sort_feature(
    left: np.ndarray,
    right: np.ndarray,
    feature: np.ndarray,
    bounds: list[int],
    n_features: int,
) -> int:
    """The feature of most splits, each weighted by 2^-depth, level by level
    over all trees at once (children come after their parents)."""
    weight = np.zeros(n_features)
    level, share = np.asarray(bounds[:-1], dtype=np.int64), 1.0
    while level.size:
        inner = level[left[level] >= 0]
        weight += share * np.bincount(feature[inner], minlength=n_features)
        level = np.concatenate([left[inner], right[inner]])
        share *= 0.5
    return int(np.argmax(weight))


def _check_nodes(
    left: np.ndarray,
    right: np.ndarray,
    feature: np.ndarray,
    value: np.ndarray,
    bounds: list[int],
    n_features: int,
) -> None:
    """Refuse node arrays that are not trees over ``n_features`` inputs."""
    n = left.size
    if not (right.size == feature.size == n and value.ndim == 2 and len(value) == n):
        raise ValueError("forest node arrays differ in length")
    if len(bounds) < 2 or bounds[0] != 0 or np.any(np.diff(bounds) < 1):
        raise ValueError("forest offsets must start at 0 and increase")
    end = np.repeat(bounds[1:], np.diff(bounds))  # each node's tree end
    idx = np.arange(n)
    inner = left >= 0
    bad = inner & (
        (left <= idx)
        | (right <= idx)
        | (left >= end)
        | (right >= end)
        | (feature < 0)
        | (feature >= n_features)
    )
    if np.any(bad) or np.any(~inner & (right >= 0)):
        raise ValueError(
            f"forest node arrays are not trees over {n_features} features "
            f"(node {int(np.argmax(bad))})"
        )


def _depth(left: np.ndarray, right: np.ndarray) -> int:
    """Depth of one tree from its local child indices, level by level (children
    come after their parents, so this ends)."""
    level, depth = np.zeros(1, dtype=np.int64), -1
    while level.size:
        depth += 1
        inner = level[left[level] >= 0]
        level = np.concatenate([left[inner], right[inner]])
    return depth


def forest_predict(
    nodes: dict[str, np.ndarray],
    X: np.ndarray,
    trees: CompiledForest | None = None,
) -> np.ndarray:
    """Mean class fractions over the trees at rows X, (n, n_classes).

    ``trees``: :func:`forest_trees` of ``nodes`` (built here when not given;
    callers that predict often keep them); None from it: the reference.

    From :data:`SORTED_TRAVERSAL_ROWS` rows on, the rows are traversed in the
    order of their ``sort_feature`` and put back in place: each row's result is
    the same bit for bit, but the branches of the splits on that feature become
    predictable for the CPU (on the benchmark's 100-tree gate and 10,000 rows
    in random order, 18 -> 13 ms of CPU; rows already close to that order, such
    as a time series, should gain less: not measured).
    """
    if trees is None:
        trees = forest_trees(nodes, X.shape[1])
    if trees is None:  # pragma: no cover - see forest_trees
        return forest_predict_reference(nodes, X)
    n = X.shape[0]
    order = None
    if n >= SORTED_TRAVERSAL_ROWS:
        # Any order gives the same rows; the default (vectorised) sort is fast.
        order = np.argsort(X[:, trees.sort_feature])
        X = np.take(X, order, axis=0)
    x32 = np.ascontiguousarray(X, dtype=np.float32)
    acc = np.array(trees[0].predict(x32).reshape(n, -1))
    for tree in trees.trees[1:]:
        acc += tree.predict(x32).reshape(n, -1)
    acc /= len(trees)
    if order is None:
        return acc
    out = np.empty_like(acc)
    out[order] = acc
    return out


def forest_predict_reference(nodes: dict[str, np.ndarray], X: np.ndarray) -> np.ndarray:
    """Mean class fractions over trees, by vectorised traversal in numpy (float32
    split test as in scikit-learn): the reference of :func:`forest_predict`."""
    x32 = X.astype(np.float32)
    left, right = nodes["left"], nodes["right"]
    feat, thr = nodes["feature"], nodes["threshold"]
    n, T = X.shape[0], nodes["offset"].size
    node = np.broadcast_to(nodes["offset"], (n, T)).copy()
    rows = np.broadcast_to(np.arange(n)[:, None], (n, T))
    while True:
        inner = left[node] >= 0
        if not inner.any():
            break
        go_left = x32[rows, feat[node]] <= thr[node]
        nxt = np.where(go_left, left[node], right[node])
        node = np.where(inner, nxt, node)
    return nodes["value"][node].mean(axis=1)
