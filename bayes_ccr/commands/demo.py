"""``bayes-ccr demo``: the main job on the embedded default."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from bayes_ccr.commands.common import (
    Config,
    Progress,
    check_count,
    check_out_dir,
    check_span,
    fail,
    limit_threads,
    staged_dir,
)
from bayes_ccr.commands.options import MaxIter

__all__ = ["demo"]


def demo(
    out: Annotated[Path, typer.Option("--out", help="Report directory.")] = Path(
        "reports/demo"
    ),
    days: Annotated[float, typer.Option(help="Days of closed loop.")] = 2.0,
    horizon: Annotated[
        int, typer.Option(help="CCR-MPC horizon (steps of 15 min).")
    ] = 96,
    members: Annotated[int, typer.Option(help="LM-IES ensemble size.")] = 100,
    max_iter: MaxIter = 10,
    chains: Annotated[
        int, typer.Option(help="ChEES-HMC chains on the 24 h planning step.")
    ] = 16,
    draws: Annotated[
        int, typer.Option(help="ChEES-HMC draws per chain, at most.")
    ] = 600,
    warmup: Annotated[int, typer.Option(help="ChEES-HMC warm-up iterations.")] = 100,
    stop_rhat: Annotated[
        float,
        typer.Option(
            help="Stop ChEES-HMC once max R-hat is below this and every bulk ESS "
            "is >= 400 (0: run all draws)."
        ),
    ] = 1.01,
    nuts_draws: Annotated[
        int, typer.Option(help="NUTS reference draws (and warm-up) per chain.")
    ] = 50,
    nuts_chains: Annotated[int, typer.Option(help="NUTS reference chains.")] = 2,
    seed: Annotated[int, typer.Option(help="Seed of everything.")] = 0,
    config: Config = None,
) -> None:
    """Simulate the default house on real TMY weather, fit the forecaster and
    BayesianCCR with GP experts, run receding-horizon CCR-MPC with LM-IES, sample
    the first plan's 24 h problem with ChEES-HMC and Laplace beside a short NUTS
    reference, judge the loop against the thermostat, PI and the oracle, and
    write an HTML report (under a temporary name, renamed into OUT at the end).
    """
    check_out_dir(out)
    check_span("--days", days)
    check_count("--horizon", horizon)
    if horizon % 4:
        fail(f"--horizon {horizon} must be a multiple of the demo's 4-step blocks")
    check_count("--members", members, 2)
    check_count("--max-iter", max_iter)
    check_count("--chains", chains, 2)
    check_count("--draws", draws, 4)
    check_count("--warmup", warmup)
    if not (stop_rhat == 0 or 1.0 < stop_rhat < 2.0):
        fail(f"--stop-rhat must be 0 (off) or in (1, 2), got {stop_rhat}")
    check_count("--nuts-draws", nuts_draws, 4)
    check_count("--nuts-chains", nuts_chains)
    check_count("--seed", seed, 0)
    from bayes_ccr.demo import run_demo

    limit_threads()
    try:
        with staged_dir(out) as tmp:
            res = run_demo(
                tmp,
                days=days,
                horizon=horizon,
                members=members,
                max_iter=max_iter,
                mcmc_chains=chains,
                mcmc_draws=draws,
                mcmc_warmup=warmup,
                mcmc_stop_rhat=stop_rhat or None,
                nuts_draws=nuts_draws,
                nuts_chains=nuts_chains,
                seed=seed,
                log=lambda m: typer.echo(m, err=True),
                progress=lambda name: Progress(f"      {name}", every=4),
            )
            report = out / Path(res["report"]).relative_to(tmp)
    except (ValueError, OSError) as exc:
        fail(str(exc))
    typer.echo(f"\nreport: {report}")
    typer.echo(f"{'controller':12s} {'K·h':>7s} {'kWh':>7s} {'cost':>7s} {'cov90':>6s}")
    for name, k in res["kpis"].items():
        cov = "-" if k["coverage_90"] is None else f"{k['coverage_90']:.2f}"
        typer.echo(
            f"{name:12s} {k['discomfort_kh']:7.2f} {k['energy_kwh']:7.1f} "
            f"{k['total_cost']:7.2f} {cov:>6s}"
        )
