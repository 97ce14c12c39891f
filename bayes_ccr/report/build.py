"""``build_report``: every figure, table and data file of one uncertainty report.

What lands in ``out_dir``:

* ``index.html``: the page (see :func:`bayes_ccr.report.html.write_report`);
* one PNG per figure it could draw (the names are in :data:`FIGURE_FILES`);
* ``kpis.json``: the KPIs as given (NaN and infinities written as ``null``);
* ``posterior_ies.nc`` / ``posterior_mcmc.nc``: the arviz ``InferenceData`` of each
  posterior given (:meth:`inference.posterior.Posterior.to_netcdf`).

A section whose input is None is left out, and the page says so in its notes
("Skipped: ..."), so a reader never mistakes a missing figure for a missing result.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from bayes_ccr.control.records import interval_keys
from bayes_ccr.jsonsafe import jsonable
from bayes_ccr.report.calibration_figures import plot_pit, plot_reliability
from bayes_ccr.report.html import write_report
from bayes_ccr.report.inference_figures import plot_ies_objective, plot_mcmc_diagnostics
from bayes_ccr.report.loop_figures import plot_closed_loop, plot_one_step_intervals
from bayes_ccr.report.plan_figures import plot_control_bands, plot_temperature_intervals

__all__ = ["FIGURE_FILES", "SECTION_TITLES", "build_report", "jsonable"]

#: Section key -> heading on the page, in page order (after the notes, the run
#: configuration and the KPI table).
SECTION_TITLES: dict[str, str] = {
    "control_bands": "Posterior control bands over the horizon",
    "scenario_fan": "Scenario fan: weather paths and the temperatures they give",
    "temperature_intervals": "Predicted temperature intervals over the horizon",
    "closed_loop": "Closed loop: room temperature and power per controller",
    "one_step": "CCR-MPC one-step-ahead intervals in closed loop",
    "reliability": "Forward-model calibration: reliability diagram",
    "pit": "Forward-model calibration: PIT histogram",
    "calibration_scores": "Forward-model calibration: scores",
    "ies_objective": "LM-IES objective per iteration",
    "mcmc": "MCMC diagnostics: trace and rank plots",
    "mcmc_table": "MCMC diagnostics: R-hat and ESS",
    "agreement": "Inverse methods beside the NUTS reference",
    "agreement_table": "Inverse methods beside the NUTS reference: table",
    "cost": "Inverse-method cost",
}

#: Section key -> PNG file name.
FIGURE_FILES: dict[str, str] = {
    "control_bands": "control_bands.png",
    "scenario_fan": "scenario_fan.png",
    "temperature_intervals": "temperature_intervals.png",
    "closed_loop": "closed_loop.png",
    "one_step": "one_step_intervals.png",
    "reliability": "reliability.png",
    "pit": "pit.png",
    "ies_objective": "ies_objective.png",
    "mcmc": "mcmc_diagnostics.png",
    "agreement": "agreement.png",
}

RHAT_OK = 1.01


def _lead1_frame(
    trajectories: Mapping[str, pd.DataFrame],
) -> tuple[str, pd.DataFrame] | None:
    lo, hi = interval_keys(1, 0.9)
    for name, df in trajectories.items():
        if {lo, hi} <= set(df.columns) and df[lo].notna().any():
            return name, df
    return None


def _cost_row(label: str, post: Any) -> dict[str, Any]:
    diag = post.diagnostics()
    return {
        "role": label,
        "method": str(post.method),
        "kind": str(post.kind),
        "chains": int(post.draws.shape[0]),
        "draws per chain": int(post.draws.shape[1]),
        "parameters": int(post.draws.shape[2]),
        "forward evaluations": int(post.n_forward_evals),
        "wall time [s]": float(post.wall_time_s),
        "divergences": diag.get("divergences"),
    }


def _mcmc_table(post: Any) -> list[dict[str, Any]] | None:
    diag = post.diagnostics()
    if "r_hat" not in diag:
        return None
    rows = []
    for i, (rh, bulk, tail) in enumerate(
        zip(diag["r_hat"], diag["ess_bulk"], diag["ess_tail"], strict=True)
    ):
        rows.append(
            {
                "parameter": f"theta[{i}]",
                "R-hat": float(rh),
                "bulk ESS": float(bulk),
                "tail ESS": float(tail),
                f"R-hat < {RHAT_OK}": bool(rh < RHAT_OK),
            }
        )
    return rows


def _draw_fan(fan: Mapping[str, Any], prob: Any, figure: Any) -> None:
    """The plan's scenarios under its applied controls, beside its bands."""
    from bayes_ccr.report.risk_figures import plot_scenario_fan

    own = getattr(prob, "risk", None) is not None
    plot_scenario_fan(
        fan,
        figure(
            "scenario_fan",
            f"{len(fan['temperature'])} scenarios "
            + ("of the plan's risk term" if own else "drawn for this figure")
            + ": forecast weather paths (ambient temperature, top), the room "
            "temperature each gives under the applied controls with the model's "
            "noise (middle, mean path in black) against the comfort band, and "
            "the share of scenarios outside the band at each step (bottom).",
        ),
        step_hours=float(prob.step_hours),
    )


def build_report(
    out_dir: str | Path,
    *,
    config: Mapping[str, Any],
    kpis: Mapping[str, Mapping[str, Any]],
    trajectories: Mapping[str, pd.DataFrame] | None,
    plan: Any = None,
    scenario_fan: Mapping[str, Any] | None = None,
    applied: Any = None,
    realised: Any = None,
    ies_posterior: Any = None,
    mcmc_posterior: Any = None,
    calibration: Mapping[str, Any] | None = None,
    agreement: Any = None,
    title: str = "bayes-ccr uncertainty report",
) -> Path:
    """Draw every figure the inputs allow and write the report into ``out_dir``.

    Parameters
    ----------
    out_dir : str or Path
        Created if needed; files of the same names are overwritten.
    config : dict
        The run's configuration, seed included (shown as a table).
    kpis : dict of str to dict
        Controller -> closed-loop results (``results.json`` of each run); written to
        ``kpis.json`` and shown as the KPI table.
    trajectories : dict of str to DataFrame, or None
        Controller -> ``trajectories.csv`` frame. The first frame with
        ``lead1_lo90`` / ``lead1_hi90`` columns (a CCR-MPC run) also gives the
        one-step interval figure.
    plan : bayes_ccr.control.Plan, optional
        One planning step: control bands and temperature intervals over its horizon.
        Anything with ``control_quantiles()``, ``temperature_quantiles()`` and a
        ``problem`` with ``step_hours``, ``setpoint_path``, ``band_path`` and
        ``control_bounds`` will do.
    scenario_fan : dict, optional
        The plan's scenario fan (:func:`bayes_ccr.control.decisions.scenario_fan`:
        weather paths and the temperature paths they give under the applied
        controls); computed here from ``plan`` when it is a
        :class:`~bayes_ccr.control.Plan`.
    applied : array of shape (n_applied,) or (n_applied, n_controls), optional
        The control applied over the first ``n_applied`` steps of that horizon
        (``plan.first_control()`` in a receding-horizon loop).
    realised : array of shape (horizon,), optional
        The plant's room temperature over that horizon.
    ies_posterior, mcmc_posterior : inference.posterior.Posterior, optional
        LM-IES and MCMC (ChEES-HMC, NUTS, ...) posteriors (I-ES objective
        figure; MCMC figure and R-hat / ESS table); each is also written as NetCDF.
    calibration : dict, optional
        Forward-model calibration on held-out data: ``nominal``, ``empirical``
        (coverage per nominal level), ``n`` (held-out values), ``pit`` (array),
        ``crps`` and ``interval_score`` (floats).
    agreement : inference.agreement.Agreement, optional
        Several methods' posteriors of one planning problem against a reference
        (figure, table, and ``agreement.json``).
    title : str
        Page title.

    Returns
    -------
    Path
        The path of ``index.html``.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    figures: list[tuple[str, str, str]] = []
    tables: list[tuple[str, Any]] = []
    notes: list[str] = []
    written: list[str] = []

    def skip(key: str, why: str) -> None:
        notes.append(f"Skipped: {SECTION_TITLES[key]} ({why}).")

    def figure(key: str, caption: str) -> Path:
        figures.append((SECTION_TITLES[key], FIGURE_FILES[key], caption))
        return out / FIGURE_FILES[key]

    prices = {
        float(r["discomfort_price_per_kh"])
        for r in kpis.values()
        if r.get("discomfort_price_per_kh") is not None
    }
    if len(prices) == 1:
        notes.append(
            "Total cost = energy cost + "
            f"{next(iter(prices)):g} currency units per K·h of discomfort "
            "(the same price for every controller)."
        )
    (out / "kpis.json").write_text(
        json.dumps(jsonable(kpis), indent=2, allow_nan=False), encoding="utf-8"
    )
    written.append("kpis.json")

    # --- one planning step
    if plan is not None:
        prob = plan.problem
        cq = plan.control_quantiles()
        horizon = len(np.asarray(cq["0.5"]))
        times = np.arange(horizon) * float(prob.step_hours)
        plot_control_bands(
            times,
            cq,
            figure(
                "control_bands",
                "Posterior of the heat-pump power over the planning horizon: median, "
                "50% and 90% bands (held over each step), the control bounds (dashed)"
                + (
                    " and the control that was applied (black)."
                    if applied is not None
                    else "."
                ),
            ),
            applied=applied,
            bounds=prob.control_bounds,
            xlabel="time ahead [h]",
        )
        fan = scenario_fan
        if fan is None and hasattr(plan, "control_at") and hasattr(prob, "model"):
            from bayes_ccr.control.decisions import scenario_fan as make_fan

            fan = make_fan(plan)
        if fan is not None:
            _draw_fan(fan, prob, figure)
        else:
            skip("scenario_fan", "the plan has no model to roll its scenarios")
        lower, upper = prob.band_path
        plot_temperature_intervals(
            times,
            plan.temperature_quantiles(),
            prob.setpoint_path,
            lower,
            upper,
            figure(
                "temperature_intervals",
                "Posterior predictive room temperature under the planned controls "
                "(50% and 90% intervals, median) against the setpoint and the "
                "comfort band"
                + (
                    ", with what the plant's room temperature did (black)."
                    if realised is not None
                    else "."
                ),
            ),
            realised=realised,
            xlabel="time ahead [h]",
        )
    else:
        skip("control_bands", "no planning step was given")
        skip("scenario_fan", "no planning step was given")
        skip("temperature_intervals", "no planning step was given")

    # --- closed loop
    if trajectories:
        plot_closed_loop(
            trajectories,
            figure(
                "closed_loop",
                "Room temperature of each controller on the plant emulator (top) "
                "against the setpoint and comfort band, and its electrical power "
                "(bottom).",
            ),
        )
        lead = _lead1_frame(trajectories)
        if lead is not None:
            name, frame = lead
            plot_one_step_intervals(
                frame,
                figure(
                    "one_step",
                    f"{name}: the one-step-ahead predictive interval made at each "
                    "step against the measurement read at the next step (top), and "
                    "the same centred on the predictive median (bottom); red points "
                    "fall outside the 90% interval.",
                ),
            )
        else:
            skip("one_step", "no trajectory holds one-step-ahead intervals")
    else:
        skip("closed_loop", "no closed-loop trajectories were given")
        skip("one_step", "no closed-loop trajectories were given")

    # --- forward-model calibration
    if calibration is not None:
        plot_reliability(
            calibration["nominal"],
            calibration["empirical"],
            int(calibration["n"]),
            figure(
                "reliability",
                "Empirical coverage of the forward model's central predictive "
                "intervals on held-out data against their nominal level; a "
                "calibrated model stays inside the grey binomial band.",
            ),
        )
        pit = np.asarray(calibration["pit"], dtype=float)
        plot_pit(
            pit,
            figure(
                "pit",
                "PIT values of the held-out data under the forward model's "
                "predictive distribution; flat within the grey band when calibrated "
                "(U-shaped: too narrow, hump: too wide, slope: biased).",
            ),
        )
        scores: list[dict[str, Any]] = [
            {"score": "held-out values", "value": int(calibration["n"])},
            {"score": "mean CRPS [°C]", "value": calibration.get("crps")},
            {
                "score": "mean interval score [°C]",
                "value": calibration.get("interval_score"),
            },
        ]
        finite = pit[np.isfinite(pit)]
        if finite.size >= 25:
            from bayes_ccr.metrics import pit_uniformity

            _, pval = pit_uniformity(np.clip(finite, 0.0, 1.0))
            scores.append({"score": "PIT chi-square p-value", "value": pval})
        for nom, emp in zip(
            np.ravel(calibration["nominal"]),
            np.ravel(calibration["empirical"]),
            strict=True,
        ):
            scores.append(
                {
                    "score": f"coverage of the {float(nom):.0%} interval",
                    "value": float(emp),
                }
            )
        tables.append((SECTION_TITLES["calibration_scores"], scores))
    else:
        for key in ("reliability", "pit", "calibration_scores"):
            skip(key, "no calibration results were given")

    # --- inverse methods
    if ies_posterior is not None:
        ies_posterior.to_netcdf(out / "posterior_ies.nc")
        written.append("posterior_ies.nc")
        iters = getattr(ies_posterior, "iterations", None) or {}
        if "objective" in iters or "data_mismatch" in iters:
            plot_ies_objective(
                iters,
                figure(
                    "ies_objective",
                    "Mean objective of the LM-IES ensemble and its normalised data "
                    "mismatch per iteration (log scale); a cross marks a rejected "
                    "trial step, after which the damping grows and the state is kept.",
                ),
                method="LM-IES"
                if ies_posterior.method == "lm_ies"
                else str(ies_posterior.method),
            )
        else:
            skip("ies_objective", "the posterior records no iterations")
    else:
        skip("ies_objective", "no LM-IES posterior was given")

    if mcmc_posterior is not None:
        from bayes_ccr.report.agreement import method_label

        sampler = method_label(mcmc_posterior.method)
        mcmc_posterior.to_netcdf(out / "posterior_mcmc.nc")
        written.append("posterior_mcmc.nc")
        table = _mcmc_table(mcmc_posterior)
        if table is not None:
            plot_mcmc_diagnostics(
                mcmc_posterior.to_arviz(),
                figure(
                    "mcmc",
                    f"{sampler}: traces (left) and rank histograms per chain "
                    "(right, arviz) of "
                    "the first control parameters (theta[i]: heat-pump power of "
                    "control block i); well-mixed chains give flat, overlapping "
                    "rank histograms.",
                ),
                unit="kW",
            )
            tables.append((SECTION_TITLES["mcmc_table"], table))
            bad = [r["parameter"] for r in table if not r[f"R-hat < {RHAT_OK}"]]
            if bad:
                notes.append(
                    f"R-hat is {RHAT_OK} or more for {', '.join(bad)}: the {sampler} "
                    "chains have not mixed; treat its bands with care."
                )
        else:
            why = "the MCMC posterior has too few draws or is not MCMC"
            skip("mcmc", why)
            skip("mcmc_table", why)
    else:
        skip("mcmc", "no MCMC posterior was given")
        skip("mcmc_table", "no MCMC posterior was given")

    if agreement is not None:
        from bayes_ccr.report.agreement import agreement_table, plot_agreement

        plot_agreement(
            agreement,
            figure(
                "agreement",
                "Posterior mean and 5-95 % band of each control block by each "
                "method (top), and each method's standardised mean difference from "
                f"the reference {agreement.reference} (bottom; grey: the "
                "reference's own Monte Carlo noise).",
            ),
        )
        tables.append((SECTION_TITLES["agreement_table"], agreement_table(agreement)))
        (out / "agreement.json").write_text(
            json.dumps(jsonable(agreement.to_dict()), indent=2, allow_nan=False),
            encoding="utf-8",
        )
        written.append("agreement.json")
    else:
        skip("agreement", "no method comparison was given")
        skip("agreement_table", "no method comparison was given")

    cost: list[dict[str, Any]] = []
    seen: set[int] = set()
    for label, post in (
        ("planning step", getattr(plan, "posterior", None)),
        ("LM-IES", ies_posterior),
        ("MCMC", mcmc_posterior),
    ):
        if post is not None and id(post) not in seen and hasattr(post, "draws"):
            seen.add(id(post))
            cost.append(_cost_row(label, post))
    if cost:
        tables.append((SECTION_TITLES["cost"], cost))

    notes.append(
        "Files beside this page: "
        + ", ".join(written + [png for _, png, _ in figures])
        + "."
    )
    return write_report(
        out,
        title=title,
        config=config,
        kpis=kpis,
        figures=figures,
        tables=tables,
        notes=notes,
        order=list(SECTION_TITLES.values()),
    )
