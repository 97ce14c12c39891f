"""Many-chain ChEES-HMC against pyro NUTS, and on the 24 h control problem.

Run: ``OMP_NUM_THREADS=1 python -m benchmarks.bench_sampler`` (``--quick`` for
fewer draws, ``--part a`` or ``--part b`` for one half).

(a) The 192-parameter linear-Gaussian problem (``inference.testing``), ChEES and
    pyro NUTS (4 chains from the L-BFGS MAP) in the same process: relative error
    of the mean (target <= 0.05), ratios of marginal sds to the exact ones (target
    [0.85, 1.15]), max rank-normalised R-hat (target <= 1.01), nested R-hat, and
    bulk ESS per second, the smallest over parameters divided by the whole wall
    time, start included (target >= 200). ChEES runs twice: on the problem's torch
    forward (autograd) and on a numpy ``forward_vjp`` (``x @ G.T``, adjoint
    ``g @ G``).
(b) The 24 h control problem on the default closed-loop model (96 steps of 15
    min, blocking 4, so 24 block controls; built as ``bench_control`` does):
    CPU and wall time until every control has rank-normalised R-hat < 1.01 and
    bulk ESS >= 400 (target <= 10 s), for 16, 32 and 64 chains and 100 warm-up
    iterations: each run ends by ``chees``'s stop rule (checked every 10 kept
    draws, the checks' cost included). Each gradient path the problem provides
    is timed per call (torch autograd; the numpy adjoint ``forward_vjp`` when
    ``ControlProblem`` has one); the sampler runs on the faster one and the
    other's time is estimated from the same number of gradient calls.

Measured (2 cores shared with other jobs, load about 5, so absolute times are
inflated; the ratios hold): (a) ChEES 64 x 500 with the numpy adjoint 4.1 s,
relative error 0.011, sd ratios 0.985-1.020, max R-hat 1.005, 3383 bulk ESS/s
(torch gradients: 7.2 s, 1941 ESS/s, the same draws); NUTS 4 x 250 from the MAP
80 s, 0.028, 0.91-1.07, 1.018, 19.8 ESS/s. (b) re-measured with the stop rule
(one thread, CPU time; wall on a shared machine): one gradient call for 16 / 32 /
64 chains 8.2 / 10.7 / 16.9 ms CPU; to max R-hat < 1.01 and min ESS >= 400: 16
chains 23.7 s CPU (390 draws, 2624 gradient calls), 32 chains 35.4 s (180 draws,
3075 calls), 64 chains 70 s (170 draws, 3890 calls). The folded (tail) R-hat of
the controls near a bound passes last; even a fixed kernel tuned on a long run,
started at stationarity, needed 220-280 draws per chain (see inference.chees), so
the 10 s target needs a cheaper gradient call rather than a different warm-up.
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from typing import Any

import numpy as np

from inference import InverseProblem, Posterior, chees, lbfgs, nuts
from inference._common import blas_limit
from inference.arviz_io import mcmc_diagnostics
from inference.potential import log_density_and_grad
from inference.testing import LinearGaussianCase, linear_gaussian_case


def _row(name: str, case: LinearGaussianCase, post: Posterior) -> str:
    diag = post.diagnostics()
    ratio = case.std_ratios(post.std())
    ess = float(np.min(diag["ess_bulk"]))
    nested = diag.get("nested_r_hat")
    nested_s = "-" if nested is None else f"{np.max(nested):.4f}"
    grads = post.info.get("n_grad_evals", post.n_forward_evals)
    return (
        f"| {name:<30} | {post.n_chains}x{post.n_draws} | {post.wall_time_s:7.2f} | "
        f"{grads:>9,} | {case.relative_error(post.mean()):.4f} | "
        f"{np.median(ratio):.3f} ({ratio.min():.3f}, {ratio.max():.3f}) | "
        f"{np.max(diag['r_hat']):.4f} | {nested_s} | {ess:8.0f} | "
        f"{ess / post.wall_time_s:8.1f} |"
    )


def part_a(quick: bool) -> None:
    case = linear_gaussian_case()
    pb = case.problem
    g = case.G
    pb_vjp = dataclasses.replace(pb, forward_vjp=lambda x: (x @ g.T, lambda c: c @ g))
    n_nuts = 100 if quick else 250
    n_chees = 200 if quick else 500
    print(f"(a) linear-Gaussian, {pb.n_params} parameters, {pb.n_obs} observations\n")
    print(
        "| method | chains x draws | wall s | grad evals | rel err | "
        "sd ratio med (min, max) | max R-hat | max nested R-hat | min bulk ESS | "
        "bulk ESS / s |"
    )
    print("|---|---|---:|---:|---:|---|---:|---:|---:|---:|")
    runs: list[tuple[str, Any]] = [
        (
            "chees 64 chains, numpy vjp",
            lambda: chees(pb_vjp, n_chains=64, n_draws=n_chees, n_warmup=200, seed=0),
        ),
        (
            "chees 64 chains, torch",
            lambda: chees(pb, n_chains=64, n_draws=n_chees, n_warmup=200, seed=0),
        ),
    ]

    def run_nuts() -> Posterior:
        t0 = time.perf_counter()
        start = lbfgs(pb, seed=0).map
        post = nuts(pb, n_chains=4, n_draws=n_nuts, n_warmup=n_nuts, seed=0, init=start)
        post.wall_time_s = time.perf_counter() - t0  # the MAP start included
        return post

    runs.append(("nuts 4 chains (pyro, from MAP)", run_nuts))
    for name, fn in runs:
        post = fn()
        print(_row(name, case, post), flush=True)
        if name.startswith("chees"):
            i = post.info
            print(
                f"|   ChEES: step size {i['step_size']:.3f}, trajectory length "
                f"{i['trajectory_length']:.2f}, metric {i['metric']}, "
                f"warm-up {i['warmup_wall_time_s']:.2f} s, divergences in warm-up "
                f"{i['n_divergent_warmup']}, after "
                f"{int(post.sample_stats['diverging'].sum())} | | | | | | | | | |"
            )


def _control_problem() -> InverseProblem:
    from benchmarks.bench_control import _problem

    cp, _ = _problem(96, 4)
    return cp.to_inverse_problem()


def part_b(quick: bool) -> None:
    t0 = time.perf_counter()
    pb = _control_problem()
    print(
        f"\n(b) 24 h control problem: {pb.n_params} block controls, {pb.n_obs} "
        f"residuals (model and problem built in {time.perf_counter() - t0:.1f} s)\n"
    )
    routes = {"torch": dataclasses.replace(pb, forward_vjp=None)}
    if pb.forward_vjp is not None:
        routes = {"numpy vjp": pb, **routes}
    else:
        print("ControlProblem gives no forward_vjp here: torch path only\n")
    chains = (16, 32, 64)
    per_call: dict[tuple[str, int], float] = {}
    per_cpu: dict[tuple[str, int], float] = {}
    for name, p in routes.items():
        for c in chains:
            z = p.to_free(p.sample_prior(c, np.random.default_rng(0)))
            log_density_and_grad(p, z)
            t, cpu = time.perf_counter(), time.process_time()
            for _ in range(3):
                log_density_and_grad(p, z)
            per_call[name, c] = (time.perf_counter() - t) / 3
            per_cpu[name, c] = (time.process_time() - cpu) / 3
        ms = ", ".join(
            f"{c} chains {per_call[name, c] * 1e3:.1f} ms "
            f"(CPU {per_cpu[name, c] * 1e3:.1f})"
            for c in chains
        )
        print(f"one gradient call, {name}, wall: {ms}")
    print(
        "\n| gradient | chains | warm-up | draws kept | CPU s | wall s "
        "| max R-hat | min bulk ESS | gradient calls | step size | T | "
        "leapfrog / iter |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    # Sampling runs on the fastest path with the stop rule (R-hat < 1.01 and
    # ESS >= 400, checked every 10 kept draws); a slower path's time is estimated
    # as the same gradient calls at its measured cost per call.
    name, p = next(iter(routes.items()))
    n_max = 600
    for c in chains[:1] if quick else chains:
        t, cpu = time.perf_counter(), time.process_time()
        post = chees(p, n_chains=c, n_draws=n_max, n_warmup=100, seed=0, stop_rhat=1.01)
        cpu, wall = time.process_time() - cpu, time.perf_counter() - t
        d = mcmc_diagnostics(post.draws)
        calls = int(post.iterations["n_steps"].sum()) + int(
            post.sample_stats["n_steps"][0].sum()
        )
        i = post.info
        kept = post.n_draws if i["stopped_early"] else f"{n_max} (not reached)"
        print(
            f"| {name} | {c} | 100 | {kept} | {cpu:.1f} | {wall:.1f} | "
            f"{np.max(d['r_hat']):.4f} | {np.min(d['ess_bulk']):.0f} | {calls} | "
            f"{i['step_size']:.3f} | {i['trajectory_length']:.2f} | "
            f"{post.sample_stats['n_steps'][0].mean():.1f} |",
            flush=True,
        )
        for other in routes:
            if other != name:
                est = calls * per_call[other, c]
                print(
                    f"| {other} (estimated: {calls} calls x "
                    f"{per_call[other, c] * 1e3:.0f} ms) | {c} | 100 | - | - | "
                    f"~{est:.0f} | - | - | {calls} | - | - | - |"
                )


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer draws")
    parser.add_argument("--part", choices=["a", "b", "both"], default="both")
    # parse_known_args: `python -m benchmarks sampler` leaves its own argv.
    args, _ = parser.parse_known_args(argv)
    import torch

    torch.set_num_threads(1)
    with blas_limit(1):
        if args.part in ("a", "both"):
            part_a(args.quick)
        if args.part in ("b", "both"):
            part_b(args.quick)


if __name__ == "__main__":
    main()
