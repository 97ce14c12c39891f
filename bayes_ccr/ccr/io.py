"""Files of a saved :class:`~bayes_ccr.ccr.estimator.BayesianCCR`, and back.

The estimator exports its fitted state as plain data, ``(meta, arrays)``
(``BayesianCCR.state`` / ``BayesianCCR.from_state``); this module only turns
that pair into files and back (:func:`save_state`, :func:`load_state`).  A
saved model is a directory with two files:

* ``model.json`` — format name and version, the estimator's hyper-parameters,
  fitted scalars, the scaler, and each part's JSON-safe meta (gate, experts);
  plus sha256 digests of the arrays and of the meta itself.
* ``arrays.npz`` — every numpy array of the parts (XGBoost gates keep their
  model in XGBoost's own JSON format, stored as bytes), written with
  ``np.savez`` and read with ``allow_pickle=False``.  Format 3 keeps the
  calibration as numbers in ``model.json`` (variance factors, gate
  temperature) with the chosen structure and its scores.

Older formats still load: :func:`load_state` turns a format 1-2 file into
today's state (:func:`bayes_ccr.ccr.legacy.upgrade_state`).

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
from typing import Any

import numpy as np

from bayes_ccr.ccr.legacy import upgrade_state

__all__ = [
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "READ_VERSIONS",
    "ModelFormatError",
    "load_state",
    "save_state",
    "saved_digest",
]

FORMAT_NAME = "bayes_ccr.BayesianCCR"
FORMAT_VERSION = 3
#: Versions this module reads: 1 (before recalibration) loads with none, 2 with
#: its recalibration converted (module docstring).
READ_VERSIONS = (1, 2, 3)
_JSON = "model.json"
_NPZ = "arrays.npz"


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


def save_state(
    meta: dict[str, Any], arrays: dict[str, np.ndarray], path: str | Path
) -> None:
    """Write a model's state to the directory ``path`` (created if needed).

    Parameters
    ----------
    meta : dict
        Plain data (numbers, strings, lists, dicts; numpy scalars allowed),
        written to ``model.json``.
    arrays : dict of str to ndarray
        Written to ``arrays.npz``.

    Raises
    ------
    ValueError
        If an array has dtype object (it could not be read without pickle).
    """
    for k, a in arrays.items():
        if a.dtype == object:
            raise ValueError(f"array {k!r} has dtype object and cannot be saved safely")
    meta = _jsonable(meta)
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


def load_state(path: str | Path) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Read the state written by :func:`save_state`, in today's format.

    Returns
    -------
    meta, arrays : dict
        As ``BayesianCCR.from_state`` takes them; a format 1-2 file is
        upgraded (module docstring).

    Raises
    ------
    ModelFormatError
        Missing files, another format or version, or digests that do not match.
    """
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
    if version == FORMAT_VERSION:
        return meta, arrays
    try:
        return upgrade_state(meta, arrays)
    except (KeyError, TypeError) as exc:
        raise ModelFormatError(f"{p} is incomplete: {exc!r}") from exc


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
