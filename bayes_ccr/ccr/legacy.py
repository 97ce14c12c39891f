"""Saved models of formats 1-2, turned into today's state (format 3).

Format 1-2 models had ``calibration`` in {None, "blocked_cv"} with one variance
factor, and a separate ``recalibration`` (conformal, Mondrian or isotonic
intervals around the mixture, a predictive that could not sample).  A
recalibrated one stored the base predictive of its calibration rows
(``recal.weights/means/variances``, ``recal.y``, ``recal.groups``); that block
is used to fit today's calibration of the same name (an isotonic one becomes
``"conformal"``), so an old recalibrated model samples and plans
(``calibration_["note"]`` says what was converted).  Format 1 is format 2
without recalibration.  :mod:`bayes_ccr.ccr.io` calls :func:`upgrade_state`
on every file older than format 3.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from bayes_ccr.ccr.calibrating import calibration_record
from bayes_ccr.ccr.options import DEFAULT_CALIBRATION_LEVEL
from bayes_ccr.ccr.structure import conformal_scale, mondrian_scales

__all__ = ["upgrade_params", "upgrade_state"]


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


def upgrade_state(
    meta: dict[str, Any], arrays: dict[str, np.ndarray]
) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """The meta and arrays of a format 1-2 model in the shape of format 3.

    Parameters
    ----------
    meta, arrays : dict
        As read from the files (``model.json``'s ``meta``, ``arrays.npz``).

    Returns
    -------
    meta, arrays : dict
        What ``BayesianCCR.from_state`` reads: today's parameter names, the
        calibration record, the gate temperature (1) and the per-component
        variance factors.
    """
    raw = meta["params"]
    params, legacy = upgrade_params(raw)
    L = int(meta["n_clusters"])
    c = float(meta["variance_scale"])
    level = float(params.get("calibration_level", DEFAULT_CALIBRATION_LEVEL))
    scales = np.full(L, c)
    method = raw.get("calibration") if legacy is None else None
    record = calibration_record(c, scales, 1.0, method=method, rows=0, level=level)
    recal = meta.get("recalibration")
    if legacy is not None and recal is not None:
        # The stored base predictive already carries the old variance factor c.
        W = np.asarray(arrays["recal.weights"], dtype=np.float64)
        M = np.asarray(arrays["recal.means"], dtype=np.float64)
        V = np.asarray(arrays["recal.variances"], dtype=np.float64)
        y = np.asarray(arrays["recal.y"], dtype=np.float64)
        if legacy == "mondrian":
            g = np.asarray(arrays["recal.groups"], dtype=np.int64)
            q, per, fb = mondrian_scales(W, M, V, y, g, level)
            c, scales = c * q, c * per
            record = calibration_record(
                c,
                scales,
                1.0,
                method="mondrian",
                rows=y.size,
                level=level,
                fallbacks=fb,
            )
        else:
            q = conformal_scale(W, M, V, y, level)
            c, scales = c * q, np.full(L, c * q)
            record = calibration_record(
                c, scales, 1.0, method="conformal", rows=y.size, level=level
            )
        block = recal.get("calibration_block")
        record["block"] = None if block is None else (int(block[0]), int(block[1]))
        record["note"] = (
            f"converted on load from the format-2 {legacy!r} recalibration: the "
            f"{'per-regime ' if legacy == 'mondrian' else ''}conformal variance "
            f"factor at level {level} on its {y.size} stored calibration rows"
        )
    out = dict(meta)
    out.update(
        params=params,
        gate_name=str(meta.get("gate_name", raw.get("gate"))),
        expert_key=str(meta.get("expert_key", raw.get("expert"))),
        variance_scale=c,
        gate_temperature=1.0,
        calibration=record,
        structure={
            "chosen": None,
            "how": "saved in format 1-2 (no record)",
            "scores": {},
        },
    )
    return out, {**arrays, "variance_scales": np.asarray(scales, dtype=np.float64)}
