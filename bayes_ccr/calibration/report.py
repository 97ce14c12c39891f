"""Calibration summaries of a predictive distribution on held-out data.

:func:`calibration_summary` gathers, for one set of held-out observations and
the model's predictive distribution for them, the measures of DESIGN.md
("Measures"): empirical coverage and mean width of central intervals, PIT
uniformity (chi-square statistic and p-value), CRPS and the 90 % interval
score.  :func:`interval_summary` does the same for intervals alone (what a
recalibration wrapper returns).  :func:`coverage_tolerance` is the binomial
tolerance every calibration test uses, and :func:`write_calibration_report`
writes the JSON, the reliability diagram, the PIT histogram and a Markdown
table into one folder.

A conformally recalibrated predictive
(:class:`~bayes_ccr.calibration.RecalibratedPredictive` with method
"conformal" or "mondrian") defines intervals but no CDF or CRPS: its coverage,
widths and interval score are the recalibrated ones, while the PIT and the
CRPS are those of its uncalibrated ``base``, and the summary says so under
``scores_of``.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from bayes_ccr.jsonsafe import jsonable
from bayes_ccr.metrics import coverage, interval_score, mean_width, pit_uniformity

__all__ = [
    "INTERVAL_LEVELS",
    "calibration_summary",
    "coverage_ok",
    "coverage_tolerance",
    "interval_summary",
    "markdown_table",
    "write_calibration_report",
]

#: Central-interval levels summarised and calibrated by default.
INTERVAL_LEVELS: tuple[float, ...] = (0.5, 0.8, 0.9, 0.95)


def _key(level: float) -> str:
    """The JSON key of a level: 0.5 -> "0.5", 0.95 -> "0.95"."""
    return f"{float(level):g}"


def coverage_tolerance(n: int, level: float, z: float = 3.0) -> float:
    """Binomial tolerance of an empirical coverage: z·sqrt(level (1 - level) / n).

    A calibrated model's coverage of ``n`` independent held-out values is
    Binomial(n, level) / n, with standard deviation sqrt(level (1 - level) / n);
    ``z = 3`` makes a false alarm about 0.3 % per level.  Serially correlated
    values (time series) scatter more: use the effective sample size there.
    """
    if n < 1:
        raise ValueError(f"n must be positive, got {n}")
    if not 0.0 < level < 1.0:
        raise ValueError(f"level must lie in (0, 1), got {level}")
    return float(z * math.sqrt(level * (1.0 - level) / n))


def coverage_ok(
    summary: Mapping[str, Any], z: float = 3.0, n: int | None = None
) -> dict[str, bool]:
    """Whether each level's coverage lies within :func:`coverage_tolerance`.

    Parameters
    ----------
    summary : dict
        From :func:`calibration_summary` or :func:`interval_summary`.
    z : float
    n : int, optional
        Sample size for the tolerance (default ``summary["n"]``; pass an
        effective size for correlated data).

    Returns
    -------
    dict level key -> bool
    """
    nn = int(summary["n"] if n is None else n)
    return {
        k: abs(float(v) - float(k)) <= coverage_tolerance(nn, float(k), z)
        for k, v in summary["coverage"].items()
    }


def interval_summary(
    y: npt.ArrayLike,
    intervals: Mapping[float, tuple[npt.ArrayLike, npt.ArrayLike]],
) -> dict[str, Any]:
    """Coverage, mean width and interval score of given central intervals.

    Parameters
    ----------
    y : array (n,)
        Held-out observations.
    intervals : mapping level -> (lower (n,), upper (n,))

    Returns
    -------
    dict
        ``coverage``, ``width`` and ``interval_score`` (each a mapping from the
        level as a string, e.g. "0.9") and ``n``.
    """
    ya = np.asarray(y, dtype=float)
    cov, wid, isc = {}, {}, {}
    for lv, (lo, hi) in sorted(intervals.items()):
        k = _key(lv)
        cov[k] = coverage(ya, lo, hi)
        wid[k] = mean_width(lo, hi)
        isc[k] = interval_score(ya, lo, hi, float(lv))
    return {"coverage": cov, "width": wid, "interval_score": isc, "n": int(ya.size)}


def _score_dist(dist: Any) -> tuple[Any, str | None]:
    """The predictive whose CDF/CRPS are scored, and a note when it is not ``dist``."""
    base = getattr(dist, "base", None)
    if base is None or getattr(dist, "method", None) == "isotonic":
        return dist, None
    return base, (
        f"uncalibrated base model: {dist.method} recalibration calibrates the "
        "intervals only (coverage, width and interval score are recalibrated)"
    )


def calibration_summary(
    y: npt.ArrayLike, dist: Any, levels: Sequence[float] = INTERVAL_LEVELS
) -> dict[str, Any]:
    """Forward-calibration measures of a predictive distribution on held-out data.

    Parameters
    ----------
    y : array (n,)
        Held-out observations (n >= 25 for the PIT test).
    dist : GaussianPredictive or MixturePredictive
        The predictive for the same rows (``interval``, ``cdf``, ``crps``).
    levels : sequence of float
        Nominal levels of the central intervals.

    Returns
    -------
    dict
        ``coverage`` and ``width`` (mappings from the level as a string, e.g.
        "0.5", to the empirical coverage and the mean width), ``pit_statistic``
        and ``pit_pvalue`` (chi-square test of the PIT values against uniform),
        ``crps`` (mean), ``interval_score`` (mean, 90 % intervals), ``n``;
        ``scores_of`` when PIT and CRPS come from a conformal predictive's base.
    """
    ya = np.asarray(y, dtype=float)
    if ya.ndim != 1 or ya.size != len(dist):
        raise ValueError(
            f"y must be (n,) with n = {len(dist)} rows of the predictive, "
            f"got shape {ya.shape}"
        )
    ints = {float(lv): dist.interval(float(lv)) for lv in levels}
    if 0.9 not in ints:
        ints[0.9] = dist.interval(0.9)
    summ = interval_summary(ya, ints)
    scored, note = _score_dist(dist)
    pit = np.clip(np.asarray(scored.cdf(ya), dtype=float), 0.0, 1.0)
    stat, pval = pit_uniformity(pit)
    keys = {_key(lv) for lv in levels}
    out = {
        "coverage": {k: v for k, v in summ["coverage"].items() if k in keys},
        "width": {k: v for k, v in summ["width"].items() if k in keys},
        "pit_statistic": stat,
        "pit_pvalue": pval,
        "crps": float(np.mean(scored.crps(ya))),
        "interval_score": float(summ["interval_score"]["0.9"]),
        "n": int(ya.size),
    }
    if note is not None:
        out["scores_of"] = note
    return out


def markdown_table(summary: Mapping[str, Any], title: str = "Calibration") -> str:
    """A Markdown table of coverage and width per level, then the scores.

    Parameters
    ----------
    summary : dict
        From :func:`calibration_summary`.
    title : str

    Returns
    -------
    str
    """
    n = int(summary["n"])
    lines = [
        f"# {title}",
        "",
        f"{n} held-out values; tolerance = 3·sqrt(level(1 - level)/n).",
        "",
        "| nominal | empirical coverage | tolerance | mean width |",
        "| --- | --- | --- | --- |",
    ]
    for k, v in summary["coverage"].items():
        tol = coverage_tolerance(n, float(k))
        w = summary.get("width", {}).get(k, float("nan"))
        lines.append(f"| {k} | {v:.3f} | ±{tol:.3f} | {w:.4g} |")
    lines += [
        "",
        "| measure | value |",
        "| --- | --- |",
    ]
    for name in ("pit_statistic", "pit_pvalue", "crps", "interval_score"):
        if name in summary:
            lines.append(f"| {name} | {float(summary[name]):.4g} |")
    if "scores_of" in summary:
        lines += ["", f"PIT and CRPS: {summary['scores_of']}."]
    return "\n".join(lines) + "\n"


def write_calibration_report(
    y: npt.ArrayLike,
    dist: Any,
    out: str | Path,
    levels: Sequence[float] = INTERVAL_LEVELS,
    extra: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """Write ``calibration.json``, ``reliability.png``, ``pit.png``, ``calibration.md``.

    Parameters
    ----------
    y : array (n,)
    dist : predictive distribution for the same rows
    out : str or Path
        Folder (created).
    levels : sequence of float
        Levels of the summary (the reliability diagram adds a grid 0.1..0.98).
    extra : dict, optional
        Merged into the JSON (e.g. the model and data paths).  A
        ``"recalibration"`` entry with a ``"before"`` summary adds that table
        to ``calibration.md``.

    Returns
    -------
    dict
        The summary written to ``calibration.json`` (with ``files``).
    """
    from bayes_ccr.report.calibration_figures import plot_pit, plot_reliability

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    ya = np.asarray(y, dtype=float)
    summary = calibration_summary(ya, dist, levels)
    grid = sorted({*np.round(np.linspace(0.1, 0.9, 9), 2).tolist(), 0.95, 0.98})
    emp = [coverage(ya, *dist.interval(lv)) for lv in grid]
    plot_reliability(grid, emp, summary["n"], out / "reliability.png")
    plot_pit(np.clip(_score_dist(dist)[0].cdf(ya), 0.0, 1.0), out / "pit.png")
    md = markdown_table(summary)
    before = dict(extra or {}).get("recalibration", {}).get("before")
    if before is not None:
        md += "\n" + markdown_table(before, "Before recalibration (same rows)")
    (out / "calibration.md").write_text(md)
    summary = {
        **summary,
        "reliability": {"nominal": grid, "empirical": emp},
        "files": ["calibration.json", "reliability.png", "pit.png", "calibration.md"],
        **dict(extra or {}),
    }
    # NaN/inf as null, as every results file the toolkit writes.
    text = json.dumps(jsonable(summary), indent=2, allow_nan=False)
    (out / "calibration.json").write_text(text, encoding="utf-8")
    return summary
