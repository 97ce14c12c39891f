"""Calibration of forward models: summaries on held-out data and recalibration.

- :mod:`bayes_ccr.calibration.report` — :func:`calibration_summary` (coverage,
  width, PIT, CRPS, interval score), binomial tolerances, the report folder.
- :mod:`bayes_ccr.calibration.conformal` — split-conformal and Mondrian
  (per-regime) conformal intervals, and the conformal margin itself.
- :mod:`bayes_ccr.calibration.isotonic` — isotonic CDF recalibration.
- :mod:`bayes_ccr.calibration.scaled` — the variance-scaled wrapper used as a
  negative control.
- :mod:`bayes_ccr.calibration.closed_loop` — coverage of the receding-horizon
  controller's planned intervals per lead time, with an honest effective
  sample size, and per-lead-time conformal recalibration of them.
- :mod:`bayes_ccr.calibration.predictive` — :class:`RecalibratedPredictive`,
  a predictive whose intervals come from one of these calibrators, for any
  model.  ``BayesianCCR(calibration=...)`` itself calibrates inside its
  mixture (variance factors, gate temperature: :mod:`bayes_ccr.ccr.structure`),
  so its ``predict_dist`` stays a mixture that samples.

Every calibrator works on predictive objects: ``fit(dist_cal, y_cal, groups)``
then ``interval(dist, level, groups)`` (isotonic also ``quantile`` and
``cdf``), with ``dist = model.predict_dist(X)``.
"""

from bayes_ccr.calibration.closed_loop import (
    LeadTimeConformal,
    effective_sample_size,
    lead_coverage,
    lead_table,
)
from bayes_ccr.calibration.conformal import (
    CalibrationWarning,
    ConformalCalibrator,
    MondrianCalibrator,
    conformal_margin,
    gate_taxonomy,
)
from bayes_ccr.calibration.isotonic import IsotonicCalibrator
from bayes_ccr.calibration.predictive import (
    RECALIBRATIONS,
    RecalibratedPredictive,
    crps_from_quantiles,
)
from bayes_ccr.calibration.report import (
    INTERVAL_LEVELS,
    calibration_summary,
    coverage_ok,
    coverage_tolerance,
    interval_summary,
    markdown_table,
    write_calibration_report,
)
from bayes_ccr.calibration.scaled import ScaledVariance

__all__ = [
    "INTERVAL_LEVELS",
    "RECALIBRATIONS",
    "CalibrationWarning",
    "ConformalCalibrator",
    "IsotonicCalibrator",
    "LeadTimeConformal",
    "MondrianCalibrator",
    "RecalibratedPredictive",
    "ScaledVariance",
    "calibration_summary",
    "conformal_margin",
    "coverage_ok",
    "coverage_tolerance",
    "crps_from_quantiles",
    "effective_sample_size",
    "gate_taxonomy",
    "interval_summary",
    "lead_coverage",
    "lead_table",
    "markdown_table",
    "write_calibration_report",
]
