"""Uncertainty reports: figures (PNG), a self-contained HTML page, data files.

* :func:`build_report` draws every figure its inputs allow and writes the report
  (``index.html``, PNGs, ``kpis.json``, ``posterior_*.nc``) into one folder.
* :func:`write_report` writes the HTML page alone from figures and tables.
* ``plot_*``: one function per figure, plain arrays in, a PNG out, grouped by
  what they show: :mod:`~bayes_ccr.report.plan_figures` (one plan over the
  horizon), :mod:`~bayes_ccr.report.loop_figures` (a closed-loop run),
  :mod:`~bayes_ccr.report.calibration_figures` (forward calibration),
  :mod:`~bayes_ccr.report.inference_figures` (the inverse methods),
  :mod:`~bayes_ccr.report.risk_figures` (risk and the scenario campaign), on
  the shared plumbing of :mod:`~bayes_ccr.report.canvas`.
"""

from bayes_ccr.report.build import build_report
from bayes_ccr.report.calibration_figures import plot_pit, plot_reliability
from bayes_ccr.report.html import write_report
from bayes_ccr.report.inference_figures import plot_ies_objective, plot_mcmc_diagnostics
from bayes_ccr.report.loop_figures import plot_closed_loop, plot_one_step_intervals
from bayes_ccr.report.plan_figures import plot_control_bands, plot_temperature_intervals

__all__ = [
    "build_report",
    "plot_closed_loop",
    "plot_control_bands",
    "plot_ies_objective",
    "plot_mcmc_diagnostics",
    "plot_one_step_intervals",
    "plot_pit",
    "plot_reliability",
    "plot_temperature_intervals",
    "write_report",
]
