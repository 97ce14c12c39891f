"""Scoring of the risk campaign (:mod:`experiments.risk_campaign`): KPI
distributions over house-windows, pooled violation frequencies against the
epsilon each controller promised, the targets of issue 16, the markdown table
and the promise figure. Pure functions of the campaign's saved results, so
``--summarize-only`` and the tests use them without running a loop.
"""

from __future__ import annotations

import itertools
import math
from pathlib import Path
from typing import Any

import numpy as np

KPIS = ("discomfort_kh", "energy_kwh", "energy_cost", "total_cost")
EPSILONS = (0.01, 0.05, 0.2)
PRIMARY_EPSILON = 0.05


def risk_label(epsilon: float) -> str:
    """``ccr-risk-0.05``."""
    return f"ccr-risk-{epsilon:g}"


def _dist(x: list[float]) -> dict[str, float | None]:
    a = np.asarray([v for v in x if v is not None], dtype=float)
    a = a[np.isfinite(a)]
    if a.size == 0:
        return {"median": None, "q90": None, "mean": None, "n": 0}
    return {
        "median": float(np.median(a)),
        "q90": float(np.quantile(a, 0.9)),
        "mean": float(a.mean()),
        "n": int(a.size),
    }


def pooled_violation(
    runs: list[dict[str, Any]], epsilon: float | None
) -> dict[str, float | None]:
    """Pooled frequency of steps outside the band and its tolerance at ε.

    The runs are independent house-windows, so their effective numbers of
    independent steps add up.
    """
    from bayes_ccr.control.decisions import promise_check

    n = sum(r["violation"]["n_steps"] for r in runs)
    k = sum(r["violation"]["n_violations"] for r in runs)
    n_eff = sum(r["violation"]["n_eff"] for r in runs)
    freq = k / n if n else math.nan
    out: dict[str, float | None] = {
        "frequency": freq,
        "n_steps": float(n),
        "n_eff": float(n_eff),
        "epsilon": epsilon,
    }
    if epsilon is not None:
        out.update(promise_check(freq, epsilon, n_eff))
    return out


#: ``steps["corrected"]`` code of a step under the conformal margins
#: (:attr:`bayes_ccr.control.decisions.LeadErrorCalibration.CONFORMAL`).
CONFORMAL = 2


def _pooled_promises(
    runs: list[dict[str, Any]], *, conformal_only: bool = False
) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Over the steps a chance-constrained plan covered, pooled over runs: the
    promised P(too cold), whether the room was too cold, and each step's
    weight in effective independent steps (its run's n_eff / n).
    ``conformal_only``: only the steps whose plan had its conformal margins
    in force (not the fallback before there were enough past errors)."""
    p_all, v_all, w_all = [], [], []
    for r in runs:
        st = r.get("steps") or {}
        if "p_cold" not in st:
            continue
        p = np.asarray(st["p_cold"], dtype=float)
        v = np.asarray(st["room"], dtype=float) < np.asarray(st["lower"], dtype=float)
        ok = np.isfinite(p)
        if conformal_only:
            ok &= np.asarray(st.get("corrected", np.zeros(p.size))) == CONFORMAL
        viol = r.get("violation_cold") or r["violation"]
        ratio = float(viol["n_eff"]) / max(float(viol["n_steps"]), 1.0)
        p_all.append(p[ok])
        v_all.append(v[ok])
        w_all.append(np.full(int(ok.sum()), ratio))
    if not p_all:
        return None
    return np.concatenate(p_all), np.concatenate(v_all), np.concatenate(w_all)


def promise_summary(
    runs: list[dict[str, Any]], epsilon: float | None
) -> dict[str, Any] | None:
    """The chance constraint's promise per step against what the room did.

    Pooled over the runs' steps that a chance-constrained plan covered:
    ``promised`` the mean promised P(too cold) and ``realised`` the frequency
    of too-cold steps (their difference is the constraint's calibration,
    whether it binds or not), both also over the ``binding`` steps, where the
    promise lay within a factor 2 of ε (ε/2 <= p <= 2ε: the constraint held
    the plan there), with that subset's binomial tolerance at its mean
    promise (its effective steps: the run's n_eff/n times its count).
    ``conformal``: the same over the steps whose plan had the conformal
    margins in force (absent when none had).
    """
    if epsilon is None:
        return None
    out = _promise_stats(_pooled_promises(runs), epsilon)
    if out is not None:
        conf = _promise_stats(_pooled_promises(runs, conformal_only=True), epsilon)
        if conf is not None:
            out["conformal"] = conf
    return out


def _promise_stats(
    pooled: tuple[np.ndarray, np.ndarray, np.ndarray] | None, epsilon: float
) -> dict[str, Any] | None:
    """:func:`promise_summary` of one pooled set of steps."""
    if pooled is None or pooled[0].size == 0:
        return None
    p, v, w = pooled
    b = (p >= 0.5 * epsilon) & (p <= 2.0 * epsilon)
    out: dict[str, Any] = {
        "n_steps": int(p.size),
        "promised": float(p.mean()) if p.size else None,
        "realised": float(v.mean()) if p.size else None,
        "n_binding": int(b.sum()),
        "binding_fraction": float(b.mean()) if p.size else None,
    }
    if b.any():
        pb = float(p[b].mean())
        n_eff = float(w[b].sum())
        out.update(
            promised_binding=pb,
            realised_binding=float(v[b].mean()),
            n_eff_binding=n_eff,
        )
        from bayes_ccr.control.decisions import promise_check

        chk = promise_check(float(v[b].mean()), pb, n_eff)
        out.update(
            tolerance_binding=chk["tolerance"], calibrated_binding=chk["calibrated"]
        )
    return out


def summarize(results: list[dict[str, Any]], labels: list[str]) -> dict[str, Any]:
    """Per-controller KPI distributions, pooled violation, and the targets."""
    per: dict[str, Any] = {}
    values: dict[str, dict[str, list[float]]] = {}
    for lab in labels:
        runs = [r["runs"][lab] for r in results if lab in r["runs"]]
        values[lab] = {k: [r[k] for r in runs] for k in KPIS}
        eps = runs[0]["epsilon"] if runs else None
        cold = [r["violation_cold"] | {} for r in runs if "violation_cold" in r]
        per[lab] = {k: _dist(values[lab][k]) for k in KPIS} | {
            "violation": pooled_violation(runs, eps) if runs else None,
            "violation_cold": (
                pooled_violation([{"violation": c} for c in cold], eps)
                if cold
                else None
            ),
            "promise": promise_summary(runs, eps),
            "n_house_windows": len(runs),
            "n_plan_failures": int(sum(r["n_plan_failures"] for r in runs)),
        }
    return {
        "controllers": per,
        "targets": targets(per),
        "n_house_windows": len(results),
        "values": values,
    }


def _get(per: dict[str, Any], lab: str, kpi: str, stat: str) -> float:
    v = per.get(lab, {}).get(kpi, {}).get(stat)
    return math.nan if v is None else float(v)


def targets(per: dict[str, Any]) -> list[dict[str, Any]]:
    """The issue's targets, each with its numbers and whether it is met."""
    out: list[dict[str, Any]] = []
    risk = risk_label(PRIMARY_EPSILON)
    for lab, row in per.items():
        for key, what in (
            ("violation", "realised violation"),
            ("violation_cold", "too-cold steps (P(T < lower) <= ε)"),
        ):
            v = row.get(key) or {}
            if v.get("epsilon") is not None:
                out.append(
                    {
                        "target": f"{lab}: {what} within tolerance of ε",
                        "value": v["frequency"],
                        "bound": f"{v['epsilon']:g} ± {v['tolerance']:.3f}",
                        "met": bool(v["calibrated"]),
                    }
                )
        pr = row.get("promise") or {}
        for sub, where in ((pr, ""), (pr.get("conformal") or {}, " (conformal)")):
            if sub.get("promised_binding") is None:
                continue
            out.append(
                {
                    "target": f"{lab}: too-cold where the constraint binds{where}, "
                    "within tolerance of the promise there",
                    "value": sub["realised_binding"],
                    "bound": f"{sub['promised_binding']:.3f} ± "
                    f"{sub['tolerance_binding']:.3f} "
                    f"({sub['n_binding']} steps)",
                    "met": bool(sub["calibrated_binding"]),
                }
            )
    if risk in per and "ccr-mean" in per:
        for kpi, stat, what, factor in (
            ("discomfort_kh", "q90", "90th-pct K·h", 0.5),
            ("energy_kwh", "mean", "mean energy", 1.03),
        ):
            a = _get(per, risk, kpi, stat)
            b = _get(per, "ccr-mean", kpi, stat)
            out.append(
                {
                    "target": f"{risk} {what} <= {factor:g} x ccr-mean's",
                    "value": a,
                    "bound": factor * b,
                    "met": bool(a <= factor * b),
                }
            )
    if risk in per and "oracle" in per:
        a = _get(per, risk, "total_cost", "median")
        b = _get(per, "oracle", "total_cost", "median")
        out.append(
            {
                "target": f"{risk} median total cost within 5 % of the oracle's",
                "value": a,
                "bound": f"{0.95 * b:.3f} .. {1.05 * b:.3f}",
                "met": bool(abs(a - b) <= 0.05 * abs(b)),
            }
        )
    if risk in per and "ccr-paper" in per:
        worse = [
            k
            for k in KPIS
            if not _get(per, risk, k, "median") < _get(per, "ccr-paper", k, "median")
        ]
        out.append(
            {
                "target": f"{risk} beats ccr-paper on every KPI's median",
                "value": "worse or equal on " + (", ".join(worse) or "none"),
                "bound": "all four lower",
                "met": not worse,
            }
        )
    if risk in per and "thermostat" in per:
        ca = _get(per, risk, "energy_cost", "mean")
        cb = _get(per, "thermostat", "energy_cost", "mean")
        ka = _get(per, risk, "discomfort_kh", "mean")
        kb = _get(per, "thermostat", "discomfort_kh", "mean")
        out.append(
            {
                "target": f"{risk} mean energy cost >= 10 % below the thermostat's "
                "at no more mean K·h",
                "value": f"cost {ca:.3f}, K·h {ka:.3f}",
                "bound": f"cost <= {0.9 * cb:.3f}, K·h <= {kb:.3f}",
                "met": bool(ca <= 0.9 * cb and ka <= kb),
            }
        )
    return out


def markdown(summary: dict[str, Any], labels: list[str]) -> str:
    """The summary table and the targets, as Markdown."""
    per = summary["controllers"]
    lines = [
        "| controller | K·h median / p90 / mean | kWh median / p90 / mean | "
        "energy cost median / p90 / mean | total cost median / p90 / mean | "
        "outside band (ε) | too cold | promised / realised too cold |",
        "|---|---|---|---|---|---|---|---|",
    ]

    def cell(d: dict[str, Any], fmt: str) -> str:
        if d["median"] is None:
            return "-"
        return " / ".join(format(d[s], fmt) for s in ("median", "q90", "mean"))

    for lab in labels:
        row = per[lab]
        v = row["violation"]
        viol = "-"
        if v is not None:
            viol = f"{v['frequency']:.3f}"
            if v.get("epsilon") is not None:
                viol += f" ({v['epsilon']:g} ± {v['tolerance']:.3f})"
        c = row.get("violation_cold")
        cold = "-" if c is None else f"{c['frequency']:.3f}"
        pr = row.get("promise")
        prom = "-"
        if pr is not None and pr.get("promised") is not None:
            prom = f"{pr['promised']:.3f} / {pr['realised']:.3f}"
            if pr.get("promised_binding") is not None:
                prom += (
                    f"; binding ({pr['binding_fraction']:.0%} of steps) "
                    f"{pr['promised_binding']:.3f} / {pr['realised_binding']:.3f}"
                )
            cf = pr.get("conformal")
            if cf is not None and cf.get("promised_binding") is not None:
                prom += (
                    f"; conformal binding ({cf['n_binding']} steps) "
                    f"{cf['promised_binding']:.3f} / {cf['realised_binding']:.3f}"
                )
        lines.append(
            f"| {lab} | {cell(row['discomfort_kh'], '.2f')} | "
            f"{cell(row['energy_kwh'], '.1f')} | {cell(row['energy_cost'], '.2f')} | "
            f"{cell(row['total_cost'], '.2f')} | {viol} | {cold} | {prom} |"
        )
    lines += ["", "| target | value | bound | met |", "|---|---|---|---|"]
    for t in summary["targets"]:
        val = t["value"]
        val = f"{val:.3f}" if isinstance(val, float) else str(val)
        bound = t["bound"]
        bound = f"{bound:.3f}" if isinstance(bound, float) else str(bound)
        lines.append(
            f"| {t['target']} | {val} | {bound} | {'yes' if t['met'] else 'no'} |"
        )
    lines.append("")
    lines.append(f"{summary['n_house_windows']} house-windows.")
    return "\n".join(lines) + "\n"


RELIABILITY_EDGES = (0.0, 0.002, 0.01, 0.03, 0.07, 0.15, 0.3, 1.0)


def reliability(
    runs: list[dict[str, Any]], edges: tuple[float, ...] = RELIABILITY_EDGES
) -> list[dict[str, float]]:
    """Promised P(too cold) in bins against the realised frequency in each.

    Per bin: ``promised`` (mean), ``realised``, ``n`` steps and ``tolerance``
    (two binomial standard errors at the mean promise over the bin's
    effective steps: each run's n_eff/n times its count).
    """
    pooled = _pooled_promises(runs)
    if pooled is None:
        return []
    p, v, w = pooled
    out = []
    for a, b in itertools.pairwise(edges):
        m = (p >= a) & (p < b) if b < 1.0 else (p >= a)
        if not m.any():
            continue
        pm = float(p[m].mean())
        n_eff = max(float(w[m].sum()), 1.0)
        out.append(
            {
                "promised": pm,
                "realised": float(v[m].mean()),
                "n": int(m.sum()),
                "tolerance": 2.0 * math.sqrt(max(pm * (1 - pm), 1e-12) / n_eff),
            }
        )
    return out


def plot_promise(
    summary: dict[str, Any],
    results: list[dict[str, Any]],
    epsilons: tuple[float, ...],
    path: Path,
) -> Path:
    """Left: realised frequency against ε (all steps, too cold, where binding,
    and where binding under the conformal margins). Right: promised P(too
    cold) per step against the realised frequency."""
    from bayes_ccr.report.canvas import new_figure, save_png

    fig, ax = new_figure(1, 2, (10.0, 4.5))
    a, b = ax[0, 0], ax[0, 1]
    per = summary["controllers"]
    top = 1.3 * max(epsilons)
    a.plot([0, top], [0, top], color="k", lw=1, label="realised = promised")
    for i, e in enumerate(epsilons):
        row = per.get(risk_label(e)) or {}
        v, c, pr = row.get("violation"), row.get("violation_cold"), row.get("promise")
        if v is None:
            continue
        a.errorbar(
            [e],
            [e],
            yerr=[v["tolerance"]],
            fmt="none",
            ecolor="tab:gray",
            capsize=6,
            label="tolerance at ε" if i == 0 else None,
        )
        a.plot(
            [e],
            [v["frequency"]],
            "o",
            color="tab:red",
            label="outside the band, all steps" if i == 0 else None,
        )
        if c is not None:
            a.plot(
                [e],
                [c["frequency"]],
                "s",
                color="tab:blue",
                mfc="none",
                label="too cold, all steps" if i == 0 else None,
            )
        if pr and pr.get("promised_binding") is not None:
            a.errorbar(
                [pr["promised_binding"]],
                [pr["realised_binding"]],
                yerr=[pr["tolerance_binding"]],
                fmt="D",
                color="tab:green",
                capsize=3,
                label="too cold where it binds (x: promise)" if i == 0 else None,
            )
        cf = (pr or {}).get("conformal") or {}
        if cf.get("promised_binding") is not None:
            a.errorbar(
                [cf["promised_binding"]],
                [cf["realised_binding"]],
                yerr=[cf["tolerance_binding"]],
                fmt="^",
                color="tab:purple",
                mfc="none",
                capsize=3,
                label="same, under the conformal margins" if i == 0 else None,
            )
        top = max(top, 1.1 * v["frequency"])
    a.set_xlim(0, top)
    a.set_ylim(0, top)
    a.set_xlabel("promised ε (or the mean promise where the constraint binds)")
    a.set_ylabel("realised frequency of steps")
    a.legend(fontsize=7, loc="upper left")
    a.grid(alpha=0.3)
    b.plot([1e-4, 1], [1e-4, 1], color="k", lw=1)
    for e, col in zip(
        epsilons, ("tab:purple", "tab:orange", "tab:green"), strict=False
    ):
        runs = [r["runs"][risk_label(e)] for r in results if risk_label(e) in r["runs"]]
        rel = reliability(runs)
        if not rel:
            continue
        x = np.array([q["promised"] for q in rel])
        y = np.array([q["realised"] for q in rel])
        t = np.array([q["tolerance"] for q in rel])
        hit = y > 0
        b.errorbar(
            x[hit],
            y[hit],
            yerr=[np.minimum(t[hit], 0.9 * y[hit]), t[hit]],
            fmt="o-",
            color=col,
            capsize=3,
            label=f"ε = {e:g}",
        )
        # bins without a too-cold step: a marker on the floor, upper error bar
        b.errorbar(
            x[~hit],
            np.full(int((~hit).sum()), 1.2e-4),
            yerr=[np.zeros(int((~hit).sum())), t[~hit]],
            fmt="v",
            color=col,
            capsize=3,
        )
        b.axvline(e, color=col, lw=0.8, ls=":")
    b.set_xscale("log")
    b.set_yscale("log")
    b.set_xlim(1e-4, 1)
    b.set_ylim(1e-4, 1)
    b.set_xlabel("promised P(too cold) at the step (binned; ▼: none too cold)")
    b.set_ylabel("realised frequency of too-cold steps")
    b.legend(fontsize=7, loc="upper left")
    b.grid(alpha=0.3, which="both")
    return save_png(fig, path)
