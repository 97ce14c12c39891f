"""Save and load a fitted :class:`~bayes_ccr.ccr.estimator.BayesianCCR` as data.

A saved model is a directory with two files:

* ``model.json`` — format name and version, the estimator's hyper-parameters,
  fitted scalars, the scaler, and each part's JSON-safe meta (gate, experts);
  plus sha256 digests of the arrays and of the meta itself.
* ``arrays.npz`` — every numpy array of the parts (XGBoost gates keep their
  model in XGBoost's own JSON format, stored as bytes), written with
  ``np.savez`` and read with ``allow_pickle=False``.  Format 3 keeps the
  calibration as numbers in ``model.json`` (variance factors, gate
  temperature) with the chosen structure and its scores.

Older formats still load.  Format 1-2 models had one variance factor and a
separate ``recalibration`` (conformal, Mondrian or isotonic intervals around
the mixture, a predictive that could not sample); they stored the base
predictive of their calibration rows (``recal.weights/means/variances``,
``recal.y``, ``recal.groups``).  On load that block is used to fit today's
calibration of the same name (an isotonic one becomes ``"conformal"``), so an
old recalibrated model samples and plans (:func:`bayes_ccr.ccr.estimator.
upgrade_params`; ``calibration_["note"]`` says what was converted).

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
FORMAT_VERSION = 3
#: Versions this module reads: 1 (before recalibration) loads with none, 2 with
#: its recalibration converted (module docstring).
READ_VERSIONS = (1, 2, 3)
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
    "min_cluster_size",
    "sharing",
    "em_tol",
    "calibration",
    "cv_folds",
    "cv_max_rows",
    "calibration_fraction",
    "calibration_level",
    "selection",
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
    arrays["variance_scales"] = np.asarray(model.variance_scales_, dtype=np.float64)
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
        "gate_temperature": float(model.gate_temperature_),
        "calibration": _jsonable(model.calibration_),
        "structure": _jsonable(model.structure_),
        "gate_name": str(model.gate_name_),
        "expert_key": str(model.expert_key_),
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
    from bayes_ccr.ccr.estimator import BayesianCCR, upgrade_params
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
        params, legacy = upgrade_params(meta["params"])
        model = BayesianCCR(**params)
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
        model.gate_ = gate
        model.experts_ = experts
        _load_calibration(model, meta, arrays, legacy)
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


def _load_calibration(
    model: BayesianCCR,
    meta: dict[str, Any],
    arrays: dict[str, np.ndarray],
    legacy: str | None,
) -> None:
    """Calibration and structure fields; older formats converted (module doc)."""
    L = int(meta["n_clusters"])
    c = float(meta["variance_scale"])
    params = meta["params"]
    model.gate_name_ = str(meta.get("gate_name", params.get("gate")))
    model.expert_key_ = str(meta.get("expert_key", params.get("expert")))
    if "calibration" in meta:  # format 3
        scales = np.asarray(arrays["variance_scales"], dtype=np.float64)
        cal = dict(meta["calibration"])
        block = cal.get("block")
        cal["block"] = None if block is None else (int(block[0]), int(block[1]))
        model.variance_scale_ = c
        model.variance_scales_ = scales
        model.gate_temperature_ = float(meta["gate_temperature"])
        model.calibration_ = cal
        structure: dict[str, Any] = dict(meta["structure"])
        model.structure_ = structure
        model.cv_scores_ = {str(k): float(v) for k, v in structure["scores"].items()}
        return
    model.structure_ = {
        "chosen": None,
        "how": f"saved in format {meta.get('format_version', '1-2')} (no record)",
        "scores": {},
    }
    model.cv_scores_ = {}
    method = params.get("calibration")
    model._set_calibration(
        c, np.full(L, c), 1.0, method=method if legacy is None else None, rows=0
    )
    recal = meta.get("recalibration")
    if legacy is None or recal is None:
        return
    from bayes_ccr.ccr.structure import conformal_scale, mondrian_scales

    # The stored base predictive already carries the old variance factor c.
    W = np.asarray(arrays["recal.weights"], dtype=np.float64)
    M = np.asarray(arrays["recal.means"], dtype=np.float64)
    V = np.asarray(arrays["recal.variances"], dtype=np.float64)
    y = np.asarray(arrays["recal.y"], dtype=np.float64)
    level = float(model.calibration_level)
    if legacy == "mondrian":
        g = np.asarray(arrays["recal.groups"], dtype=np.int64)
        q, scales, fb = mondrian_scales(W, M, V, y, g, level)
        model._set_calibration(
            c * q, c * scales, 1.0, method="mondrian", rows=y.size, fallbacks=fb
        )
    else:
        q = conformal_scale(W, M, V, y, level)
        model._set_calibration(
            c * q, np.full(L, c * q), 1.0, method="conformal", rows=y.size
        )
    block = recal.get("calibration_block")
    model.calibration_["block"] = (
        None if block is None else (int(block[0]), int(block[1]))
    )
    model.calibration_["note"] = (
        f"converted on load from the format-2 {legacy!r} recalibration: the "
        f"{'per-regime ' if legacy == 'mondrian' else ''}conformal variance "
        f"factor at level {level} on its {y.size} stored calibration rows"
    )
