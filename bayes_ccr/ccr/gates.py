"""Gates g_l(x) of CCR (Etienam et al. Eqn 26, 29e): classifiers giving probabilities.

Three gates, all with one interface (``make_gate(name, random_state, **params)``):

* ``"xgboost"`` (:class:`XGBoostGate`): gradient-boosted trees, the paper's choice;
  objective ``multi:softprob`` for every L >= 2, ``nthread=1``, fixed seed.
* ``"forest"`` (:class:`ForestGate`): a scikit-learn random forest.  After fitting,
  the trees are kept as plain node arrays (children, feature, threshold, class
  fractions) and predictions always use those arrays, so a saved gate predicts
  exactly what the fitted one did, without pickle.
* ``"softmax"`` (:class:`SoftmaxGate`): a small torch network (one tanh hidden
  layer, or linear softmax with ``hidden=0``), float64, differentiable in x,
  initialised from a seeded ``torch.Generator`` and trained by full-batch L-BFGS.

Labels are hard (n,) ints in 0..L-1 or soft (n, L) probabilities (the EM
responsibilities).  Soft labels train the tree gates by row duplication: each row
appears once per class with that class's probability as its sample weight
(rows with weight below 1e-8 dropped), which is the weighted cross-entropy the EM
M-step asks for; the softmax gate uses cross-entropy with soft targets directly.

Edge cases: a class absent from the labels (possible after EM) gets probability
0 from tree gates; if only one class is present, the gate is constant (that class
with probability 1).  Tree gates are piecewise constant in x: their torch path is
not differentiable (``supports_torch`` is False).
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
import torch

from bayes_ccr.ccr.cluster import _seed_int

__all__ = [
    "GATES",
    "ForestGate",
    "SoftmaxGate",
    "XGBoostGate",
    "make_gate",
]


def _check_X(X: np.ndarray, n_features: int | None = None) -> np.ndarray:
    x = np.asarray(X, dtype=np.float64)
    if x.ndim != 2:
        raise ValueError(f"X must be 2-D (n_samples, n_features), got shape {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError("X contains NaN or infinite values")
    if n_features is not None and x.shape[1] != n_features:
        raise ValueError(
            f"X has {x.shape[1]} features, the gate was fitted on {n_features}"
        )
    return x


def soft_labels(labels: np.ndarray, n_rows: int, n_classes: int | None) -> np.ndarray:
    """Turn hard labels (n,) or soft labels (n, L) into an (n, L) probability array."""
    lab = np.asarray(labels)
    if lab.ndim == 1:
        if lab.shape[0] != n_rows:
            raise ValueError(f"labels has {lab.shape[0]} rows, X has {n_rows}")
        if lab.size and not np.issubdtype(lab.dtype, np.integer):
            if not np.all(lab == np.round(lab)):
                raise ValueError("hard labels must be integers")
            lab = lab.astype(np.int64)
        if lab.size and lab.min() < 0:
            raise ValueError("labels must be >= 0")
        L = int(lab.max()) + 1 if n_classes is None else int(n_classes)
        if lab.size and lab.max() >= L:
            raise ValueError(f"label {int(lab.max())} >= n_classes={L}")
        R = np.zeros((n_rows, L))
        R[np.arange(n_rows), lab] = 1.0
        return R
    if lab.ndim != 2 or lab.shape[0] != n_rows:
        raise ValueError(
            f"labels must be (n_samples,) or (n_samples, n_classes), got {lab.shape}"
        )
    R = np.asarray(lab, dtype=np.float64)
    if not np.all(np.isfinite(R)) or np.any(R < 0):
        raise ValueError("soft labels must be finite and non-negative")
    s = R.sum(axis=1)
    if np.any(np.abs(s - 1.0) > 1e-6):
        raise ValueError("soft label rows must sum to 1")
    return R / s[:, None]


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


def _normalise(P: np.ndarray) -> np.ndarray:
    P = np.clip(P, 0.0, None)
    return P / P.sum(axis=1, keepdims=True)


class _Gate:
    """Shared bookkeeping: classes present, constant single-class case."""

    name: ClassVar[str] = ""
    supports_torch: ClassVar[bool] = False

    def __init__(self, random_state: int | np.random.Generator | None = None) -> None:
        # One integer seed, drawn once, so a Generator gives a reproducible gate.
        self.random_state = None if random_state is None else _seed_int(random_state)
        self.n_classes_: int | None = None
        self.n_features_: int | None = None
        self.classes_: np.ndarray | None = None  # classes with nonzero mass

    def _prepare(
        self, X: np.ndarray, labels: np.ndarray, n_classes: int | None
    ) -> tuple[np.ndarray, np.ndarray]:
        x = _check_X(X)
        if x.shape[0] == 0:
            raise ValueError("cannot fit a gate on zero rows")
        R = soft_labels(labels, x.shape[0], n_classes)
        self.n_classes_ = R.shape[1]
        self.n_features_ = x.shape[1]
        self.classes_ = np.flatnonzero(R.sum(axis=0) > 0)
        return x, R

    def _check_fitted(self) -> None:
        if self.n_classes_ is None:
            from sklearn.exceptions import NotFittedError

            raise NotFittedError(f"{type(self).__name__} is not fitted; call fit first")

    def _constant(self, n: int) -> np.ndarray:
        assert self.n_classes_ is not None
        assert self.classes_ is not None
        P = np.zeros((n, self.n_classes_))
        P[:, self.classes_[0]] = 1.0
        return P

    def _expand(self, P: np.ndarray) -> np.ndarray:
        """Put probabilities over present classes into all n_classes columns."""
        assert self.n_classes_ is not None
        assert self.classes_ is not None
        out = np.zeros((P.shape[0], self.n_classes_))
        out[:, self.classes_] = P
        return _normalise(out)

    def _base_meta(self) -> dict[str, Any]:
        assert self.n_classes_ is not None
        assert self.classes_ is not None
        return {
            "name": self.name,
            "n_classes": int(self.n_classes_),
            "n_features": int(self.n_features_ or 0),
            "classes": [int(c) for c in self.classes_],
        }

    def _set_base(self, meta: dict[str, Any]) -> None:
        self.n_classes_ = int(meta["n_classes"])
        self.n_features_ = int(meta["n_features"])
        self.classes_ = np.asarray(meta["classes"], dtype=np.int64)

    def predict_proba_torch(self, X: torch.Tensor) -> torch.Tensor:
        """Probabilities as a float64 tensor (constant in X for tree gates)."""
        P = self.predict_proba(X.detach().cpu().numpy())  # type: ignore[attr-defined]
        return torch.as_tensor(P, dtype=torch.float64, device=X.device)


class XGBoostGate(_Gate):
    """Gradient-boosted tree classifier gate (the paper's choice).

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
        self._booster: Any = None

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

    def fit(
        self, X: np.ndarray, labels: np.ndarray, n_classes: int | None = None
    ) -> XGBoostGate:
        """Fit on hard (n,) or soft (n, L) labels."""
        import xgboost as xgb

        x, R = self._prepare(X, labels, n_classes)
        assert self.classes_ is not None
        self._booster = None
        if self.classes_.size < 2:
            return self
        Rp = R[:, self.classes_]
        xd, cls, w = _duplicate(x, Rp / Rp.sum(axis=1, keepdims=True))
        dtrain = xgb.DMatrix(xd, label=cls, weight=w, nthread=1)
        self._booster = xgb.train(
            self._params(self.classes_.size),
            dtrain,
            num_boost_round=int(self.n_estimators),
        )
        return self

    def predict_proba(self, X: np.ndarray) -> np.ndarray:
        """Gate probabilities g_l(x), shape (n_samples, n_classes), rows sum to 1."""
        self._check_fitted()
        x = _check_X(X, self.n_features_)
        if self._booster is None:
            return self._constant(x.shape[0])
        import xgboost as xgb

        P = self._booster.predict(xgb.DMatrix(x, nthread=1))
        P = np.asarray(P, dtype=np.float64).reshape(x.shape[0], -1)
        return self._expand(P)

    def get_state(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        """JSON-safe meta and arrays; the booster is stored in XGBoost's JSON format."""
        self._check_fitted()
        meta = self._base_meta()
        meta["params"] = _hyper(self)
        arrays: dict[str, np.ndarray] = {}
        if self._booster is not None:
            raw = self._booster.save_raw(raw_format="json")
            arrays["xgboost_json"] = np.frombuffer(bytes(raw), dtype=np.uint8).copy()
        return meta, arrays

    @classmethod
    def from_state(
        cls, meta: dict[str, Any], arrays: dict[str, np.ndarray]
    ) -> XGBoostGate:
        """Rebuild a gate saved by :meth:`get_state`."""
        import xgboost as xgb

        gate = cls(**meta["params"])
        gate._set_base(meta)
        if "xgboost_json" in arrays:
            booster = xgb.Booster(params={"nthread": 1})
            booster.load_model(bytearray(arrays["xgboost_json"].tobytes()))
            gate._booster = booster
        return gate


class ForestGate(_Gate):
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
        self._nodes: dict[str, np.ndarray] | None = None

    def fit(
        self, X: np.ndarray, labels: np.ndarray, n_classes: int | None = None
    ) -> ForestGate:
        """Fit on hard (n,) or soft (n, L) labels."""
        from sklearn.ensemble import RandomForestClassifier

        x, R = self._prepare(X, labels, n_classes)
        assert self.classes_ is not None
        self._nodes = None
        if self.classes_.size < 2:
            return self
        Rp = R[:, self.classes_]
        xd, cls, w = _duplicate(x, Rp / Rp.sum(axis=1, keepdims=True))
        rf = RandomForestClassifier(
            n_estimators=int(self.n_estimators),
            max_depth=self.max_depth,
            min_samples_leaf=int(self.min_samples_leaf),
            max_features=self.max_features,
            random_state=_seed_int(self.random_state),
            n_jobs=1,
        ).fit(xd, cls, sample_weight=w)
        self._nodes = _forest_arrays(rf, self.classes_.size)
        return self

    def predict_proba(self, X: np.ndarray) -> np.ndarray:
        """Gate probabilities g_l(x), shape (n_samples, n_classes), rows sum to 1."""
        self._check_fitted()
        x = _check_X(X, self.n_features_)
        if self._nodes is None:
            return self._constant(x.shape[0])
        return self._expand(_forest_predict(self._nodes, x))

    def get_state(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        """JSON-safe meta and the trees' node arrays."""
        self._check_fitted()
        meta = self._base_meta()
        meta["params"] = _hyper(self)
        return meta, dict(self._nodes or {})

    @classmethod
    def from_state(
        cls, meta: dict[str, Any], arrays: dict[str, np.ndarray]
    ) -> ForestGate:
        """Rebuild a gate saved by :meth:`get_state`."""
        gate = cls(**meta["params"])
        gate._set_base(meta)
        if arrays:
            keys = ("offset", "left", "right", "feature", "threshold", "value")
            missing = [k for k in keys if k not in arrays]
            if missing:
                raise ValueError(f"forest gate state lacks arrays {missing}")
            gate._nodes = {k: np.asarray(arrays[k]) for k in keys}
        return gate


def _forest_arrays(rf: Any, n_classes: int) -> dict[str, np.ndarray]:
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


def _forest_predict(nodes: dict[str, np.ndarray], X: np.ndarray) -> np.ndarray:
    """Mean class fractions over trees, by vectorised traversal (float32 split test
    as in scikit-learn)."""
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


class SoftmaxGate(_Gate):
    """Softmax network gate in torch, differentiable in x.

    ``p(l | x) = softmax(W2 tanh(W1 x + b1) + b2)`` (or ``softmax(W x + b)`` with
    ``hidden=0``), float64, weights initialised from ``torch.Generator`` seeded by
    ``random_state``, trained by full-batch L-BFGS on the (soft-target)
    cross-entropy plus ``weight_decay``·||W||².

    Parameters
    ----------
    hidden : int
        Hidden units (0: linear softmax).
    weight_decay : float
        L2 penalty on weights (not biases), per row of data.
    max_iter : int
        L-BFGS iterations (100: gate probabilities within about 1e-3 of 200
        iterations' on the step data, at half the cost; the estimator fits a
        gate per fold and candidate when it chooses its structure).
    random_state : int, Generator or None
    """

    name = "softmax"
    supports_torch = True

    def __init__(
        self,
        random_state: int | np.random.Generator | None = None,
        *,
        hidden: int = 16,
        weight_decay: float = 1e-4,
        max_iter: int = 100,
    ) -> None:
        super().__init__(random_state)
        self.hidden = hidden
        self.weight_decay = weight_decay
        self.max_iter = max_iter
        self._params_t: list[torch.Tensor] | None = None

    def _init_params(self, d: int, L: int) -> list[torch.Tensor]:
        g = torch.Generator().manual_seed(_seed_int(self.random_state))
        h = int(self.hidden)
        if h < 0:
            raise ValueError(f"hidden must be >= 0, got {h}")
        if h == 0:
            return [
                torch.randn(d, L, generator=g, dtype=torch.float64) * 0.1,
                torch.zeros(L, dtype=torch.float64),
            ]
        return [
            torch.randn(d, h, generator=g, dtype=torch.float64) / np.sqrt(d),
            torch.randn(h, generator=g, dtype=torch.float64) * 0.1,
            torch.randn(h, L, generator=g, dtype=torch.float64) / np.sqrt(h),
            torch.zeros(L, dtype=torch.float64),
        ]

    @staticmethod
    def _logits(params: list[torch.Tensor], X: torch.Tensor) -> torch.Tensor:
        if len(params) == 2:
            return X @ params[0] + params[1]
        return torch.tanh(X @ params[0] + params[1]) @ params[2] + params[3]

    def fit(
        self, X: np.ndarray, labels: np.ndarray, n_classes: int | None = None
    ) -> SoftmaxGate:
        """Fit on hard (n,) or soft (n, L) labels by L-BFGS."""
        x, R = self._prepare(X, labels, n_classes)
        assert self.classes_ is not None
        assert self.n_classes_ is not None
        self._params_t = None
        if self.classes_.size < 2:
            return self
        xt = torch.as_tensor(x, dtype=torch.float64)
        rt = torch.as_tensor(R, dtype=torch.float64)
        params = [
            p.requires_grad_(True) for p in self._init_params(x.shape[1], R.shape[1])
        ]
        weights = params[0::2]
        opt = torch.optim.LBFGS(
            params,
            lr=1.0,
            max_iter=int(self.max_iter),
            tolerance_grad=1e-9,
            tolerance_change=1e-12,
            history_size=20,
            line_search_fn="strong_wolfe",
        )
        wd = float(self.weight_decay)

        def closure() -> torch.Tensor:
            opt.zero_grad()
            logp = torch.log_softmax(self._logits(params, xt), dim=1)
            loss = -(rt * logp).sum(dim=1).mean()
            loss = loss + wd * sum((w**2).sum() for w in weights)
            loss.backward()
            return loss

        opt.step(closure)
        self._params_t = [p.detach().clone() for p in params]
        return self

    def predict_proba_torch(
        self, X: torch.Tensor, temperature: float = 1.0
    ) -> torch.Tensor:
        """Gate probabilities as a float64 tensor, differentiable in ``X``.

        ``temperature`` τ: softmax(z/τ) of the logits z (the estimator's
        calibrated gate; equal to the probabilities to the power 1/τ,
        renormalised).
        """
        self._check_fitted()
        if X.ndim != 2 or X.shape[1] != self.n_features_:
            raise ValueError(
                f"X must be (n, {self.n_features_}), got shape {tuple(X.shape)}"
            )
        if self._params_t is None:
            P = torch.as_tensor(self._constant(X.shape[0]), dtype=torch.float64)
            return P + 0.0 * X.sum()
        assert self.n_classes_ is not None
        logits = self._logits(self._params_t, X.to(torch.float64))
        if temperature != 1.0:
            logits = logits / float(temperature)
        return torch.softmax(logits, dim=1)

    def predict_proba(self, X: np.ndarray, temperature: float = 1.0) -> np.ndarray:
        """Gate probabilities g_l(x), shape (n_samples, n_classes), rows sum to 1.

        ``temperature`` τ: softmax(z/τ) of the logits (see
        :meth:`predict_proba_torch`).
        """
        self._check_fitted()
        x = _check_X(X, self.n_features_)
        if self._params_t is None:
            return self._constant(x.shape[0])
        with torch.no_grad():
            P = self.predict_proba_torch(
                torch.as_tensor(x, dtype=torch.float64), temperature
            )
        return P.numpy().astype(np.float64)

    def get_state(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        """JSON-safe meta and the network weights."""
        self._check_fitted()
        meta = self._base_meta()
        meta["params"] = _hyper(self)
        arrays = {}
        if self._params_t is not None:
            arrays = {f"p{i}": p.numpy().copy() for i, p in enumerate(self._params_t)}
        return meta, arrays

    @classmethod
    def from_state(
        cls, meta: dict[str, Any], arrays: dict[str, np.ndarray]
    ) -> SoftmaxGate:
        """Rebuild a gate saved by :meth:`get_state`."""
        gate = cls(**meta["params"])
        gate._set_base(meta)
        if arrays:
            n = len(arrays)
            if n not in (2, 4) or any(f"p{i}" not in arrays for i in range(n)):
                raise ValueError("softmax gate state has wrong weight arrays")
            gate._params_t = [
                torch.as_tensor(np.asarray(arrays[f"p{i}"], dtype=np.float64))
                for i in range(n)
            ]
        return gate


GATES: dict[str, type[_Gate]] = {
    "xgboost": XGBoostGate,
    "forest": ForestGate,
    "softmax": SoftmaxGate,
}

_HYPER = {
    "xgboost": (
        "n_estimators",
        "max_depth",
        "learning_rate",
        "subsample",
        "min_child_weight",
        "reg_lambda",
    ),
    "forest": ("n_estimators", "max_depth", "min_samples_leaf", "max_features"),
    "softmax": ("hidden", "weight_decay", "max_iter"),
}


def _hyper(gate: _Gate) -> dict[str, Any]:
    out: dict[str, Any] = {k: getattr(gate, k) for k in _HYPER[gate.name]}
    out["random_state"] = gate.random_state
    return out


def make_gate(
    name: str, random_state: int | np.random.Generator | None = None, **params: Any
) -> XGBoostGate | ForestGate | SoftmaxGate:
    """Build a gate by name: ``"xgboost"``, ``"forest"`` or ``"softmax"``.

    Raises
    ------
    ValueError
        On an unknown name or an unknown parameter for that gate.
    """
    if name not in GATES:
        raise ValueError(f"unknown gate {name!r}; choose one of {sorted(GATES)}")
    unknown = set(params) - set(_HYPER[name])
    if unknown:
        raise ValueError(
            f"unknown gate_params {sorted(unknown)} for gate {name!r}; "
            f"allowed: {list(_HYPER[name])}"
        )
    return GATES[name](random_state, **params)  # type: ignore[return-value]


def gate_from_state(
    meta: dict[str, Any], arrays: dict[str, np.ndarray]
) -> XGBoostGate | ForestGate | SoftmaxGate:
    """Rebuild any gate from :meth:`get_state` output."""
    name = meta.get("name")
    if name not in GATES:
        raise ValueError(f"unknown gate {name!r} in saved state")
    return GATES[name].from_state(meta, arrays)  # type: ignore[attr-defined]
