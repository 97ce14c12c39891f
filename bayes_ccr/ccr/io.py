"""Save and load a fitted :class:`~bayes_ccr.ccr.estimator.BayesianCCR` as data.

A saved model is a directory with two files:

* ``model.json`` — format name and version, the estimator's hyper-parameters,
  fitted scalars, the scaler, and each part's JSON-safe meta (gate, experts);
  plus sha256 digests of the arrays and of the meta itself.
* ``arrays.npz`` — every numpy array of the parts (XGBoost gates keep their
  model in XGBoost's own JSON format, stored as bytes), written with
  ``np.savez`` and read with ``allow_pickle=False``.  A recalibrated model
  (``recalibration`` set, format version 2) also stores the base predictive of
  its calibration rows (``recal.weights/means/variances``), their targets
  (``recal.y``) and gate regimes (``recal.groups``); the calibrator is refitted
  from them on load, which gives the same margins / isotonic map exactly.

Nothing in either file is executed on load: no pickle, no class names looked up
outside the fixed registries of gates and experts.  Loading checks the format
name and version, then the digests, and raises :class:`ModelFormatError` (a
``ValueError``) naming what is wrong: another version, a changed array or
meta (tampered or corrupted), a missing, empty, truncated or foreign file (a
bare ``.npy`` renamed ``arrays.npz``).  The digests detect accidents and
edits, not a determined forger (who could recompute them).

Both files are written under temporary names and renamed into place, so an
interrupted save never leaves a half-written file under the final name.
:func:`saved_digest` gives one digest of a saved model's content, which
:class:`~bayes_ccr.control.model.DynamicModel` records to bind its own file to
the estimator beside it.
"""

from __future__ import annotations

import hashlib
import json
import os
import zipfile
import zlib
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from bayes_ccr.data.scaling import MinMaxScaler

if TYPE_CHECKING:
    from bayes_ccr.ccr.estimator import BayesianCCR

__all__ = [
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "READ_VERSIONS",
    "ModelFormatError",
    "load_model",
    "save_model",
    "saved_digest",
]

FORMAT_NAME = "bayes_ccr.BayesianCCR"
FORMAT_VERSION = 2
#: Versions this module reads: 1 (before recalibration) loads with none.
READ_VERSIONS = (1, 2)
_JSON = "model.json"
_NPZ = "arrays.npz"
_PARAMS = (
    "gate",
    "expert",
    "n_clusters",
    "gating",
    "em_iter",
    "random_state",
    "expert_params",
    "gate_params",
    "max_clusters",
    "cluster_weight",
    "small_cluster",
    "em_tol",
    "calibration",
    "calibration_folds",
    "recalibration",
    "recalibration_fraction",
)


class ModelFormatError(ValueError):
    """A saved model cannot be read: wrong format or version, tampered, missing."""


def _digest_arrays(arrays: dict[str, np.ndarray]) -> str:
    h = hashlib.sha256()
    for k in sorted(arrays):
        a = np.ascontiguousarray(arrays[k])
        h.update(k.encode())
        h.update(str(a.dtype.str).encode())
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def _digest_meta(meta: dict[str, Any]) -> str:
    return hashlib.sha256(
        json.dumps(meta, sort_keys=True, allow_nan=False).encode()
    ).hexdigest()


def _jsonable(v: Any) -> Any:
    if isinstance(v, np.integer):
        return int(v)
    if isinstance(v, np.floating):
        return float(v)
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_jsonable(x) for x in v]
    return v


def save_model(model: BayesianCCR, path: str | Path) -> None:
    """Write ``model`` to the directory ``path`` (created if needed).

    Raises
    ------
    NotFittedError
        If the model is not fitted.
    ValueError
        If the model uses a custom (callable) expert, which cannot be saved as data.
    """
    from sklearn.utils.validation import check_is_fitted

    check_is_fitted(model, "experts_")
    if callable(model.expert):
        raise ValueError("a model with a custom (callable) expert cannot be saved")
    arrays: dict[str, np.ndarray] = {}
    g_meta, g_arr = model.gate_.get_state()
    for k, a in g_arr.items():
        arrays[f"gate.{k}"] = np.asarray(a)
    e_metas = []
    for i, e in enumerate(model.experts_):
        m, arr = e.get_state()
        e_metas.append(m)
        for k, a in arr.items():
            arrays[f"expert{i}.{k}"] = np.asarray(a)
    arrays["labels"] = np.asarray(model.labels_, dtype=np.int64)
    recal = None
    cal_dist = getattr(model, "calibration_predictive_", None)
    if getattr(model, "recalibrator_", None) is not None and cal_dist is not None:
        arrays["recal.weights"] = np.asarray(cal_dist.weights)
        arrays["recal.means"] = np.asarray(cal_dist.means)
        arrays["recal.variances"] = np.asarray(cal_dist.variances)
        arrays["recal.y"] = np.asarray(model.calibration_y_, dtype=np.float64)
        arrays["recal.groups"] = np.asarray(model.calibration_groups_, dtype=np.int64)
        block = model.calibration_block_
        recal = {
            "method": model.recalibration_method_,
            "n_calibration": int(model.n_calibration_),
            "calibration_block": None if block is None else [int(b) for b in block],
        }
    for k, a in arrays.items():
        if a.dtype == object:
            raise ValueError(f"array {k!r} has dtype object and cannot be saved safely")
    meta = {
        "params": _jsonable({k: getattr(model, k) for k in _PARAMS}),
        "n_features_in": int(model.n_features_in_),
        "feature_names_in": (
            [str(c) for c in model.feature_names_in_]
            if hasattr(model, "feature_names_in_")
            else None
        ),
        "n_clusters": int(model.n_clusters_),
        "cluster_sizes": [int(s) for s in model.cluster_sizes_],
        "cluster_scores": {str(k): float(v) for k, v in model.cluster_scores_.items()},
        "expert_names": list(model.expert_names_),
        "loglik_history": [float(v) for v in model.loglik_history_],
        "em_status": model.em_status_,
        "em_rejected_loglik": model.em_rejected_loglik_,
        "em_rejected_steps": list(model.em_rejected_steps_),
        "variance_scale": float(model.variance_scale_),
        "recalibration": recal,
        "scaler": model.scaler_.to_dict(),
        "gate": _jsonable(g_meta),
        "experts": _jsonable(e_metas),
    }
    doc = {
        "format": FORMAT_NAME,
        "format_version": FORMAT_VERSION,
        "meta": meta,
        "meta_sha256": _digest_meta(meta),
        "arrays_sha256": _digest_arrays(arrays),
    }
    p = Path(path)
    p.mkdir(parents=True, exist_ok=True)
    text = json.dumps(doc, indent=1, allow_nan=False)
    tmp_npz, tmp_json = p / f".{_NPZ}.tmp", p / f".{_JSON}.tmp"
    try:
        with tmp_npz.open("wb") as f:  # a file object: savez adds no suffix
            np.savez(f, **arrays)  # type: ignore[arg-type]
        tmp_json.write_text(text)
        os.replace(tmp_npz, p / _NPZ)
        os.replace(tmp_json, p / _JSON)
    finally:
        tmp_npz.unlink(missing_ok=True)
        tmp_json.unlink(missing_ok=True)


def saved_digest(path: str | Path) -> str:
    """One sha256 of a saved model's meta and arrays digests (from model.json).

    Raises
    ------
    ModelFormatError
        When ``model.json`` is missing or holds no digests.
    """
    p = Path(path) / _JSON
    try:
        doc = json.loads(p.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ModelFormatError(f"{p} cannot be read: {exc}") from exc
    if not isinstance(doc, dict) or not all(
        isinstance(doc.get(k), str) for k in ("meta_sha256", "arrays_sha256")
    ):
        raise ModelFormatError(f"{p} holds no digests; not a saved model")
    both = f"{doc['meta_sha256']}:{doc['arrays_sha256']}"
    return hashlib.sha256(both.encode()).hexdigest()


def load_model(path: str | Path) -> BayesianCCR:
    """Read a model written by :func:`save_model`.

    Raises
    ------
    ModelFormatError
        Missing files, another format or version, or digests that do not match.
    """
    from bayes_ccr.ccr.estimator import BayesianCCR
    from bayes_ccr.ccr.experts import expert_from_state
    from bayes_ccr.ccr.gates import gate_from_state

    p = Path(path)
    for f in (_JSON, _NPZ):
        if not (p / f).is_file():
            raise ModelFormatError(f"no saved model at {p}: {f} is missing")
    try:
        doc = json.loads((p / _JSON).read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ModelFormatError(f"{p / _JSON} is not valid JSON: {exc}") from exc
    except OSError as exc:
        raise ModelFormatError(f"{p / _JSON} cannot be read: {exc}") from exc
    if not isinstance(doc, dict) or doc.get("format") != FORMAT_NAME:
        raise ModelFormatError(f"{p / _JSON} is not a saved {FORMAT_NAME} model")
    version = doc.get("format_version")
    if version not in READ_VERSIONS:
        raise ModelFormatError(
            f"{p} has format version {version!r}; this bayes_ccr reads versions "
            f"{', '.join(map(str, READ_VERSIONS))}"
        )
    meta = doc.get("meta")
    if not isinstance(meta, dict) or _digest_meta(meta) != doc.get("meta_sha256"):
        raise ModelFormatError(
            f"{p / _JSON} was modified after saving (meta sha256 does not match)"
        )
    arrays = _read_npz(p / _NPZ)
    if _digest_arrays(arrays) != doc.get("arrays_sha256"):
        raise ModelFormatError(
            f"{p / _NPZ} was modified after saving (arrays sha256 does not match)"
        )
    try:
        model = BayesianCCR(**meta["params"])
        g_arr = {k[5:]: a for k, a in arrays.items() if k.startswith("gate.")}
        gate = gate_from_state(meta["gate"], g_arr)
        experts = []
        for i, em in enumerate(meta["experts"]):
            pre = f"expert{i}."
            e_arr = {k[len(pre) :]: a for k, a in arrays.items() if k.startswith(pre)}
            experts.append(expert_from_state(em, e_arr))
        model.n_features_in_ = int(meta["n_features_in"])
        if meta.get("feature_names_in") is not None:
            model.feature_names_in_ = np.asarray(meta["feature_names_in"], dtype=object)
        model.scaler_ = MinMaxScaler.from_dict(meta["scaler"])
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
        model.variance_scale_ = float(meta["variance_scale"])
        model.calibration_scores_ = {}
        model.gate_ = gate
        model.experts_ = experts
        _load_recalibration(model, meta.get("recalibration"), arrays)
    except (KeyError, TypeError) as exc:
        raise ModelFormatError(f"{p} is incomplete: {exc!r}") from exc
    if len(experts) != model.n_clusters_:
        raise ModelFormatError(
            f"{p}: {len(experts)} experts for {model.n_clusters_} clusters"
        )
    return model


def _read_npz(path: Path) -> dict[str, np.ndarray]:
    """Every array of an npz archive, or a ModelFormatError saying why not."""
    if path.stat().st_size == 0:
        raise ModelFormatError(f"{path} is empty (0 bytes); save the model again")
    if not zipfile.is_zipfile(path):
        raise ModelFormatError(
            f"{path} is not an npz archive (a truncated file, or a bare .npy?)"
        )
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except (
        OSError,
        ValueError,
        EOFError,
        KeyError,
        zipfile.BadZipFile,
        zlib.error,
    ) as exc:  # truncated or corrupted members fail in these ways
        raise ModelFormatError(
            f"{path} cannot be read safely ({type(exc).__name__}: "
            f"{' '.join(str(exc).split())[:120]})"
        ) from exc


def _load_recalibration(
    model: BayesianCCR, recal: dict[str, Any] | None, arrays: dict[str, np.ndarray]
) -> None:
    """Refit the stored calibrator from its calibration predictive (exact)."""
    import warnings

    from bayes_ccr.calibration.recalibrate import CalibrationWarning
    from bayes_ccr.ccr.predictive import MixturePredictive

    model._clear_recalibration()
    if recal is None:
        return
    if recal["method"] != model.recalibration:
        raise ModelFormatError(
            f"the stored calibrator is {recal['method']!r} but the model's "
            f"recalibration is {model.recalibration!r}"
        )
    dist = MixturePredictive(
        arrays["recal.weights"], arrays["recal.means"], arrays["recal.variances"]
    )
    with warnings.catch_warnings():
        # The Mondrian fallbacks were warned about when the model was fitted.
        warnings.simplefilter("ignore", CalibrationWarning)
        model._set_recalibrator(
            dist,
            np.asarray(arrays["recal.y"], dtype=np.float64),
            np.asarray(arrays["recal.groups"], dtype=np.int64),
        )
    block = recal.get("calibration_block")
    model.calibration_block_ = None if block is None else (int(block[0]), int(block[1]))
