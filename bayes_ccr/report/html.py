"""A self-contained HTML page: inline CSS, PNGs beside it, nothing fetched.

The page has, in order: a contents list, the notes (skipped sections first), the run
configuration, the KPI table (one row per controller), every figure with its
caption, then every extra table. All text goes through :func:`html.escape`.
"""

from __future__ import annotations

import datetime as _dt
import html
import math
import re
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

__all__ = ["KPI_LABELS", "format_number", "write_report"]

#: results.json key -> column heading (with units) in the KPI table, in this order.
KPI_LABELS: dict[str, str] = {
    "discomfort_kh": "discomfort [K·h]",
    "discomfort_mse": "discomfort MSE [K²]",
    "energy_kwh": "energy [kWh]",
    "energy_cost": "energy cost [currency]",
    "total_cost": "total cost [currency]",
    "coverage_90": "one-step 90% coverage [-]",
    "peak_power_kw": "peak power [kW]",
    "n_switches": "switches [-]",
    "ener_tot_kwh_m2": "energy [kWh/m²]",
    "step_time_median_s": "median step time [s]",
    "n_steps": "steps [-]",
}

CSS = """
body{font-family:system-ui,-apple-system,"Segoe UI",Helvetica,Arial,sans-serif;
 max-width:1100px;margin:2em auto;padding:0 1em;color:#222;line-height:1.45}
h1{font-size:1.6em;border-bottom:2px solid #345;padding-bottom:.2em}
h2{font-size:1.25em;margin-top:2em;border-bottom:1px solid #ccc}
table{border-collapse:collapse;margin:.6em 0;font-size:.92em}
th,td{border:1px solid #ccc;padding:.25em .6em;vertical-align:top}
th{background:#eef2f6;text-align:left}
td.num{text-align:right;font-variant-numeric:tabular-nums;white-space:nowrap}
tr:nth-child(even) td{background:#fafbfc}
figure{margin:1em 0}
figure img{max-width:100%;height:auto;border:1px solid #ddd}
figcaption{font-size:.92em;color:#444;margin-top:.3em}
.notes li.skipped{color:#8a4b00}
.meta{color:#666;font-size:.9em}
nav ul{columns:2;font-size:.92em}
"""


def format_number(value: Any) -> str:
    """Format a table cell: about 4 significant digits, no noise, "–" for missing.

    Parameters
    ----------
    value : Any
        Number, bool, None, string or anything with ``str``.

    Returns
    -------
    str
        Unescaped text.
    """
    if value is None:
        return "–"
    if isinstance(value, (bool, np.bool_)):
        return "yes" if value else "no"
    if isinstance(value, (int, np.integer)):
        return f"{int(value):,}".replace(",", "\u2009")
    if isinstance(value, (float, np.floating)):
        v = float(value)
        if not math.isfinite(v):
            return "–" if math.isnan(v) else ("∞" if v > 0 else "−∞")
        if v == 0:
            return "0"
        a = abs(v)
        if a >= 1e6 or a < 1e-3:
            return f"{v:.3e}"
        decimals = max(0, 3 - math.floor(math.log10(a)))
        return f"{v:,.{decimals}f}".replace(",", "\u2009")
    if isinstance(value, (list, tuple, np.ndarray)):
        items = (
            list(np.asarray(value).ravel()) if isinstance(value, np.ndarray) else value
        )
        shown = ", ".join(format_number(v) for v in items[:8])
        return f"[{shown}{', …' if len(items) > 8 else ''}]"
    return str(value)


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(
        value, (bool, np.bool_)
    )


def _cell(value: Any, tag: str = "td") -> str:
    cls = ' class="num"' if _is_number(value) else ""
    return f"<{tag}{cls}>{html.escape(format_number(value))}</{tag}>"


def _slug(text: str, used: set[str]) -> str:
    base = re.sub(r"[^a-z0-9]+", "-", text.lower()).strip("-") or "section"
    slug, i = base, 2
    while slug in used:
        slug, i = f"{base}-{i}", i + 1
    used.add(slug)
    return slug


def _flatten(config: Mapping[str, Any], prefix: str = "") -> list[tuple[str, Any]]:
    rows: list[tuple[str, Any]] = []
    for key, value in config.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping) and value:
            rows.extend(_flatten(value, f"{name}."))
        else:
            rows.append((name, value))
    return rows


def _config_table(config: Mapping[str, Any]) -> str:
    rows = _flatten(config)
    # The seed first: it is what a reader needs to repeat the run.
    rows.sort(key=lambda kv: 0 if kv[0].split(".")[-1] == "seed" else 1)
    body = "".join(f"<tr><th>{html.escape(k)}</th>{_cell(v)}</tr>" for k, v in rows)
    return f"<table><tr><th>setting</th><th>value</th></tr>{body}</table>"


#: KPIs that are counts: shown as integers even when a JSON file stored a float.
COUNT_KEYS = frozenset({"n_steps", "n_switches"})


def _count(key: str, value: Any) -> Any:
    if key in COUNT_KEYS and isinstance(value, float) and value.is_integer():
        return int(value)
    return value


def _kpi_table(kpis: Mapping[str, Mapping[str, Any]]) -> str:
    keys = [k for k in KPI_LABELS if any(k in r for r in kpis.values())]
    extra = sorted(
        {
            k
            for r in kpis.values()
            for k, v in r.items()
            if k not in KPI_LABELS
            and (_is_number(v) or v is None)
            and k != "discomfort_price_per_kh"
        }
    )
    cols = keys + extra
    head = (
        "<tr><th>controller</th>"
        + "".join(f"<th>{html.escape(KPI_LABELS.get(k, k))}</th>" for k in cols)
        + "</tr>"
    )
    body = "".join(
        f"<tr><th>{html.escape(str(name))}</th>"
        + "".join(_cell(_count(k, r.get(k))) for k in cols)
        + "</tr>"
        for name, r in kpis.items()
    )
    return f"<table>{head}{body}</table>"


def _records(
    table: pd.DataFrame | Sequence[Mapping[str, Any]],
) -> tuple[list[str], list[list[Any]]]:
    if isinstance(table, pd.DataFrame):
        df = table
        if not isinstance(df.index, pd.RangeIndex) or df.index.name is not None:
            df = df.reset_index()
        return [str(c) for c in df.columns], df.to_numpy(dtype=object).tolist()
    cols: list[str] = []
    for row in table:
        cols.extend(str(k) for k in row if str(k) not in cols)
    return cols, [[row.get(c) for c in cols] for row in table]


def _table(table: pd.DataFrame | Sequence[Mapping[str, Any]]) -> str:
    cols, rows = _records(table)
    head = "<tr>" + "".join(f"<th>{html.escape(c)}</th>" for c in cols) + "</tr>"
    body = "".join("<tr>" + "".join(_cell(v) for v in r) + "</tr>" for r in rows)
    return f"<table>{head}{body}</table>"


def write_report(
    out_dir: str | Path,
    *,
    title: str,
    config: Mapping[str, Any],
    kpis: Mapping[str, Mapping[str, Any]],
    figures: Iterable[tuple[str, str, str]] = (),
    tables: Iterable[tuple[str, pd.DataFrame | Sequence[Mapping[str, Any]]]] = (),
    notes: Iterable[str] = (),
    order: Sequence[str] | None = None,
) -> Path:
    """Write ``out_dir/index.html``.

    Parameters
    ----------
    out_dir : str or Path
        Folder of the report; the figures' PNG files must already lie in it.
    title : str
        Page title and heading.
    config : dict
        The run configuration (nested dicts are flattened to dotted keys); a
        ``seed`` entry is listed first.
    kpis : dict of str to dict
        Controller name -> results dictionary (``results.json``); numeric entries
        become columns, known ones (:data:`KPI_LABELS`) first, with units.
    figures : list of (title, png file name, caption)
        Each becomes a section with the image and its caption.
    tables : list of (title, DataFrame or list of dicts)
        Each becomes a section with the table (a DataFrame's named index is kept).
    notes : list of str
        Shown near the top; notes starting with "Skipped" are highlighted.
    order : list of str, optional
        Figure and table titles in the order they should appear; titles not in it
        follow in the order given (figures before tables).

    Returns
    -------
    Path
        The path of ``index.html``.

    Raises
    ------
    FileNotFoundError
        When a figure's PNG is not in ``out_dir``.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    figures, tables, notes = list(figures), list(tables), list(notes)
    for _, png, _ in figures:
        if Path(png).is_absolute() or not (out / png).is_file():
            raise FileNotFoundError(f"figure {png!r} is not a file in {out}")
    used: set[str] = set()
    sections: list[tuple[str, str, str]] = []  # (id, heading, body)

    def add(heading: str, body: str) -> None:
        sections.append((_slug(heading, used), heading, body))

    if notes:
        items = "".join(
            f'<li class="{"skipped" if n.lower().startswith("skipped") else "note"}">'
            f"{html.escape(n)}</li>"
            for n in notes
        )
        add("Notes", f'<ul class="notes">{items}</ul>')
    add("Run configuration", _config_table(config))
    add(
        "KPIs against the baselines",
        _kpi_table(kpis) if kpis else "<p>No closed-loop results were given.</p>",
    )
    parts: list[tuple[str, str]] = []
    for fig_title, png, caption in figures:
        src = html.escape(Path(png).as_posix(), quote=True)
        parts.append(
            (
                fig_title,
                f'<figure><img src="{src}" alt="{html.escape(fig_title, quote=True)}">'
                f"<figcaption>{html.escape(caption)}</figcaption></figure>",
            )
        )
    parts.extend((tab_title, _table(table)) for tab_title, table in tables)
    if order is not None:
        rank = {t: i for i, t in enumerate(order)}
        parts.sort(key=lambda p: rank.get(p[0], len(rank)))  # stable for the rest
    for heading, content in parts:
        add(heading, content)

    stamp = _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    nav = "".join(
        f'<li><a href="#{sid}">{html.escape(h)}</a></li>' for sid, h, _ in sections
    )
    body = "\n".join(
        f'<section id="{sid}"><h2>{html.escape(h)}</h2>\n{b}</section>'
        for sid, h, b in sections
    )
    page = (
        '<!DOCTYPE html>\n<html lang="en">\n<head>\n<meta charset="utf-8">\n'
        '<meta name="viewport" content="width=device-width, initial-scale=1">\n'
        f"<title>{html.escape(title)}</title>\n<style>{CSS}</style>\n</head>\n<body>\n"
        f"<h1>{html.escape(title)}</h1>\n"
        f'<p class="meta">Generated {stamp} by bayes-ccr. The figures are the PNG '
        "files beside this page.</p>\n"
        f"<nav><ul>{nav}</ul></nav>\n{body}\n</body>\n</html>\n"
    )
    path = out / "index.html"
    path.write_text(page, encoding="utf-8")
    return path
