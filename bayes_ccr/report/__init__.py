"""Uncertainty reports: figures (PNG), a self-contained HTML page, data files.

* :func:`build_report` draws every figure its inputs allow and writes the report
  (``index.html``, PNGs, ``kpis.json``, ``posterior_*.nc``) into one folder.
* :func:`write_report` writes the HTML page alone from figures and tables.
* ``plot_*``: one function per figure, plain arrays in, a PNG out.
"""

from bayes_ccr.report.build import build_report
from bayes_ccr.report.figures import (
    plot_closed_loop,
    plot_control_bands,
    plot_ies_objective,
    plot_mcmc_diagnostics,
    plot_one_step_intervals,
    plot_pit,
    plot_reliability,
    plot_temperature_intervals,
)
from bayes_ccr.report.html import write_report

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
