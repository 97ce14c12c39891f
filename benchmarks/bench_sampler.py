"""Many-chain ChEES-HMC against pyro NUTS, and on the 24 h control problem.

Run: ``OMP_NUM_THREADS=1 python -m benchmarks.bench_sampler`` (``--quick`` for
fewer draws, ``--part a``, ``b`` or ``c`` for one part).

(a) The 192-parameter linear-Gaussian problem (``inference.testing``), ChEES and
    pyro NUTS (4 chains from the L-BFGS MAP) in the same process: relative error
    of the mean (target <= 0.05), ratios of marginal sds to the exact ones (target
    [0.85, 1.15]), max rank-normalised R-hat (target <= 1.01), nested R-hat, and
    bulk ESS per second, the smallest over parameters divided by the whole wall
    time, start included (target >= 200). ChEES runs twice: on the problem's torch
    forward (autograd) and on a numpy ``forward_vjp`` (``x @ G.T``, adjoint
    ``g @ G``).
(b) The 24 h control problem on the default closed-loop model (96 steps of 15
    min, blocking 4, so 24 block controls; built as ``bench_control`` does).
    First the CPU time of one gradient call for 16, 32 and 64 chains on each
    path, in the same process: the default numpy adjoint (``forward_vjp``), the
    same before its step kernel (``GPStep``: ``GPBlock.mean_grad`` on scaled
    inputs), the same with the lean GP gradient before its fusion
    (``GPBlock.mean_grad_reference``), the same through the lean model's
    gate-and-mixture path with the divergence guard's range checked at every
    step (before the one-block path of ``LeanCCR.mean_and_grad`` and the
    adjoint's block-wise check), with the float32 lean form, and torch
    autograd; and the float32 lean form's lp error at LM-IES members. Then CPU
    and wall time until every control has rank-normalised R-hat < 1.01 and bulk
    ESS >= 400 (target <= 10 s), for 16, 32 and 64 chains, 100 warm-up
    iterations, on the logit and on the probit map of the control box
    (``InverseProblem(transform=)``) side by side: each run ends by ``chees``'s
    stop rule (checked every 10 kept draws, the checks' cost included).

(c) The demo's first plan (``make demo``: Greensboro's peak-heating window,
    the GSHP house, the closed loop's default model fitted on the 24 days before
    the 4 calibration days): a second 24 h problem, of the same size as (b) but
    with several controls against their lower bound, solved as the demo and
    ``bayes-ccr control`` solve it, ``plan(problem, "chees")`` with the plan
    defaults (16 chains, stop rule, at most 600 draws) from the LM-IES plan's
    posterior. The 10 s target is for any such problem, so it is timed on both;
    ``--weather`` and ``--start`` give the same recipe at another site and window.

Measured with the walls chosen again from the chains at each metric window
(the same two commands, second machine below, quiet, 2026-12-25, CPU time):
(b) probit 6.4 / 5.1 / 6.9 / 6.0 / 8.1 s, median 6.4 s (1,285-1,667 calls at
4.0-6.0 ms, 170-260 draws; logit median 8.2 s, all five converged); (c)
11.4 / 8.0 / 6.7 / 6.8 / 7.9 s, median 7.9 s (1,394-2,640 calls at 3.8-4.9
ms). ``--part c --weather sandpoint --start 01-10``: median 7.7 s (5.8-8.0 s,
1,370-1,597 calls); ``--weather greensboro --start 12-20``: median 5.3 s
(4.6-7.5 s, 1,306-1,622 calls). Seeds 0-9 of (b) and (c), counting calls
only: median 1,909 -> 1,367 and 2,291 -> 1,734, 20 of 20 converged (19
before). Restarting the step size's iterate average at each metric window
instead: 1,957 and 2,229, 2 unconverged. Until then the mixture-path row of
the one-call table left the lean model's ``_direct_step`` cached as None, so
every (b) run after it went through the slower block path (a gradient call
about a quarter dearer, and draws 1e-8 off those of a fresh process); the
figures below measured with the step kernel (GPStep) were taken so.

Measured with reflection at the walls (``chees(walls="auto")``, the default)
and the step kernel writing in place (``--part b --quick --seeds 0,1,2,3,4``
then ``--part c --seeds 0,1,2,3,4``, load about 1, CPU time): (b) probit
6.6 / 6.6 / 8.3 / 6.3 / 10.1 s, median 6.6 s (1,720-2,668 calls, 250-490
draws, 3.7-3.8 ms a call); (c) 9.6 / 9.5 / 9.6 / 8.6 / 11.1 s, median 9.6 s
(2,227-2,898 calls, 230-350 draws, step size 0.24-0.28). Before the walls, in
this session: (c) 18.0 / 14.7 / 17.7 / 12.4 / 15.6 s, median 15.6 s (3,127-4,491
calls, step size 0.18-0.19). Warm-up of 75 iterations left 1 of 10 runs
unconverged after 600 draws, and 60 left 2 of 9, so it stays at 100.

The same two commands on a second machine (AMD EPYC, 2 cores, quiet,
2026-12-25, same code): (b) probit 11.6 / 10.9 / 10.4 / 10.6 / 12.0 s, median
10.9 s (2,000-2,332 calls at 5.1-5.6 ms; the one-call row said 3.7 ms, but
calls timed back to back for 12 s took 4.0-5.3 ms); (c) 10.6 / 13.6 / 15.8 /
10.7 / 12.7 s, median 12.7 s (2,074-3,343 calls; the model is fitted anew on
each machine, and seed 0 took 2,266 calls there against 2,521 on the first).
On that machine the 10 s target was missed before the walls were chosen
again (above). Fusing the Matérn step's two
products into one ([q | r² e^{-r}] @ [[wb, 0], [0, w3]]) was 11 % faster per
step in isolation
but made a whole gradient call slower (5.9 against 4.5 ms, interleaved), so it
is not used.

Measured with the step kernel and the vectorised stop-rule R-hat
(``--part b --quick --seeds 0,1,2,3,4``, load 2-4.5 from two other jobs, CPU
time): one gradient call at 16 / 32 / 64 chains 3.9 / 5.3 / 8.7 ms, against
4.7 / 6.0 / 9.3 ms on the block path in the same run; to max R-hat < 1.01 and
min ESS >= 400 at 16 chains, probit 7.6 / 7.8 / 9.5 / 10.8 / 10.3 s (median
9.5 s; 200-280 draws, 1,832-2,418 calls), logit median 12.6 s; rerun at load
0.6-2.4: probit 7.4 / 7.8 / 8.6 / 9.8 / 9.9 s (wall 7.5-10.1 s), median 8.6 s,
logit median 12.1 s.
Before these two changes the same five seeds took a median 13.4 s (quiet).

Earlier measurements (2 cores shared with other jobs, load about 5-7, so
absolute times are inflated; the ratios hold): (a) ChEES 64 x 500 with the numpy
adjoint 4.1 s,
relative error 0.011, sd ratios 0.985-1.020, max R-hat 1.005, 3383 bulk ESS/s
(torch gradients: 7.2 s, 1941 ESS/s, the same draws); NUTS 4 x 250 from the MAP
80 s, 0.028, 0.91-1.07, 1.018, 19.8 ESS/s. (b), ``--part b --quick`` three
times at load 4.5-7: one gradient call, CPU, for 16 / 32 / 64 chains 4.9-7.5 /
6.3-9.5 / 10.1-14.1 ms; the mixture path with the range checked per step (the
previous default), same runs, 6.6-10.1 / 8.1-12.8 / 11.8-19.2 ms, i.e. 11-36 %
more (both changes give the same numbers to the bit, so the same draws);
quieter, interleaved, 16 chains: 6.11 ms before, 5.21 ms with the one-block
path, 4.88 ms with the block-wise check too. GP gradient before its fusion
7.6-10.5 / 10.5-13.1 / 15.2-18.3 ms; float32 lean 5.3-9.8 / 6.5-11.7 /
10.8-15.8 ms, but its lp is off by 0.09 nats (sd; up to 0.35) at posterior
points and rough at 1e-4 steps, a bias of the target a Metropolis step would
take in, so it stays off; torch 94-147 / 119-134 / 138-163 ms. To max R-hat <
1.01 and min ESS >= 400 (seed 0, CPU): 16 chains probit 10.6 / 12.2 / 10.6 s
(wall 17.5 / 36.6 / 11.0 s; 220 draws, 1,990 gradient calls, the same draws as
last session's 13.2-13.8 s; 12.8 s in a fourth run beside another job), logit
14.6-16.2 s (290 draws, 2,496 calls); last session's full run: 32 chains logit
28.6-28.9 s (3,475 calls), probit 18.3-19.8 s (2,149 calls); 64 chains logit
43.1-48.8 s (3,433 calls), probit 28.1-31.4 s (2,306 calls). In all 7 pairs
measured the probit needed 9-38 % fewer gradient calls than the logit. Fewer
chains (probit, stop rule as above, seeds 0-2, before the two changes): 8
chains 12.7 / 14.3 / 13.1 s CPU (340 / 280 / 280 draws, 2,471 / 2,556 / 2,425
calls, 5.1-5.6 ms a call), 12 chains 20.2 / 13.1 / 11.9 s (330 / 210 / 230
draws, 2,899 / 2,084 / 2,197 calls), 16 chains 12.9 / 12.3 / 15.9 s (220 / 240
/ 260 draws, 1,990 / 1,926 / 2,406 calls), in the same process: neither 8 nor
12 is faster in every seed (8 needs more calls in all three, as its tail R-hat
needs 280-340 draws), so the chain list stays 16 / 32 / 64. Against a 32 x 800
reference (seed 123, max R-hat 1.002), the nine stopped runs' means and sds
agree within MCSE: the largest |z| over 24 controls is 1.4-2.2 for 12 and 16
chains and 1.7-3.05 for 8 chains (two |z| > 3 among its 144, against 0.4
expected), sd ratios 0.94-1.06; after the two changes 12 and 16 chains give the
same draws (12 chains 16.4 / 10.1 / 12.1 s, 16 chains 12.8 / 12.6 / 13.8 s
beside other jobs, the per-call cost moving with the load). The 10 s target is
still missed, by 1.06x at best: the folded (tail) R-hat passes last, after
about 200 kept draws per chain, and what is left of a gradient call is mostly
the GP gradient's numpy calls on (16 x 128) arrays. Over seeds, on a quiet
machine (load < 1.5), ``--part b --quick --seeds 0,1,2,3,4``: 16 chains probit
14.8 / 10.4 / 12.2 / 13.4 / 13.6 s CPU, median 13.4 s (220-280 draws, 1,926-2,418
calls, 5.1-7.4 ms each); logit 13.4 / 21.8 / 17.7 / 15.0 / 17.8 s, median
17.7 s; so one seed's figure is not the target's measure, and the median misses
10 s by 1.34x.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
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


def _control_problem() -> tuple[Any, InverseProblem]:
    from benchmarks.bench_control import _problem

    cp, _ = _problem(96, 4)
    return cp, cp.to_inverse_problem()


def _timed_run(run: Any) -> tuple[float, str, bool]:
    """CPU s of ``run()`` (a stop-rule ChEES run), its table cells from "draws
    kept" on, and whether the stop rule ended it."""
    t, cpu = time.perf_counter(), time.process_time()
    post = run()
    cpu, wall = time.process_time() - cpu, time.perf_counter() - t
    d = mcmc_diagnostics(post.draws)
    warm = int(post.iterations["n_steps"].sum())
    kept_calls = int(post.sample_stats["n_steps"][0].sum())
    i, calls = post.info, warm + kept_calls
    kept = post.n_draws if i["stopped_early"] else f"{post.n_draws} (not reached)"
    cells = (
        f"{kept} | {cpu:.1f} | {wall:.1f} | {np.max(d['r_hat']):.4f} | "
        f"{np.min(d['ess_bulk']):.0f} | {calls} ({warm} + {kept_calls}) | "
        f"{cpu / calls * 1e3:.2f} | {i['step_size']:.3f} | "
        f"{i['trajectory_length']:.2f} |"
    )
    return cpu, cells, bool(i["stopped_early"])


def _cpu_ms(fn: Any, reps: int = 5) -> float:
    """CPU milliseconds per call of ``fn()`` (one warm-up call first)."""
    fn()
    cpu = time.process_time()
    for _ in range(reps):
        fn()
    return (time.process_time() - cpu) / reps * 1e3


def _gradient_paths(cp: Any, pb: InverseProblem) -> dict[str, InverseProblem]:
    """The gradient paths timed per call, the default first."""
    from bayes_ccr.ccr.lean.experts import GPBlock

    paths: dict[str, InverseProblem] = {}
    if pb.forward_vjp is None:
        print("ControlProblem gives no forward_vjp here: torch path only\n")
    else:
        paths["numpy vjp"] = pb
        pred = cp.lean_predictor()

        def block_path(x: Any) -> Any:  # before the step kernel (GPStep)
            pred.__dict__["_direct_step"] = None
            try:
                return cp.forward_vjp(x)
            finally:
                pred.__dict__.pop("_direct_step", None)

        paths["numpy vjp, block path (before GPStep)"] = dataclasses.replace(
            pb, forward_vjp=block_path
        )

        def reference(x: Any) -> Any:  # the lean GP gradient before the fusion
            old = GPBlock.mean_grad
            GPBlock.mean_grad = GPBlock.mean_grad_reference  # type: ignore[method-assign]
            try:
                return block_path(x)
            finally:
                GPBlock.mean_grad = old  # type: ignore[method-assign]

        paths["numpy vjp, unfused GP gradient"] = dataclasses.replace(
            pb, forward_vjp=reference
        )

        def general(x: Any) -> Any:  # before the one-block path and block check
            from bayes_ccr.control import adjoint

            every = adjoint.CHECK_EVERY
            pred.__dict__["_direct_block"] = None
            adjoint.CHECK_EVERY = 1
            try:
                return cp.forward_vjp(x)
            finally:
                # _direct_step is derived from _direct_block: if it was computed
                # here (None), the default path would stay on the block path.
                pred.__dict__.pop("_direct_block", None)
                pred.__dict__.pop("_direct_step", None)
                adjoint.CHECK_EVERY = every

        paths["numpy vjp, mixture path, range checked per step"] = dataclasses.replace(
            pb, forward_vjp=general
        )
        p32 = cp.model.lean(dtype="float32")
        paths["numpy vjp, float32 lean"] = dataclasses.replace(
            pb, forward_vjp=lambda x: cp.forward_vjp(x, predictor=p32)
        )
    paths["torch"] = dataclasses.replace(pb, forward_vjp=None)
    return paths


def part_b(quick: bool, seeds: tuple[int, ...] = (0,)) -> None:
    t0 = time.perf_counter()
    cp, pb = _control_problem()
    print(
        f"\n(b) 24 h control problem: {pb.n_params} block controls, {pb.n_obs} "
        f"residuals (model and problem built in {time.perf_counter() - t0:.1f} s)\n"
    )
    chains = (16, 32, 64)
    paths = _gradient_paths(cp, pb)
    print("one gradient call, CPU ms (same process):\n")
    print("| gradient | " + " | ".join(f"{c} chains" for c in chains) + " |")
    print("|---|" + "---:|" * len(chains))
    for name, p in paths.items():
        ms = []
        for c in chains:
            z = p.to_free(p.sample_prior(c, np.random.default_rng(0)))
            ms.append(_cpu_ms(lambda p=p, z=z: log_density_and_grad(p, z)))
        print(f"| {name} | " + " | ".join(f"{m:.1f}" for m in ms) + " |", flush=True)
    if "numpy vjp, float32 lean" in paths:
        # The float32 lean form's lp at posterior-like points (LM-IES members):
        # its error against float64 is what a Metropolis step would see.
        from inference import lm_ies
        from inference.walls import inside

        ens = lm_ies(pb, n_members=64, seed=0).flat_draws()
        z = pb.to_free(inside(pb, ens))
        lp64 = log_density_and_grad(pb, z)[0]
        lp32 = log_density_and_grad(paths["numpy vjp, float32 lean"], z)[0]
        err = lp32 - lp64
        print(
            f"\nfloat32 lean, lp error at 64 LM-IES members (lp {lp64.min():.0f} to "
            f"{lp64.max():.0f}): mean {err.mean():+.3f}, sd {err.std():.3f}, max "
            f"|err| {np.abs(err).max():.3f} nats"
        )
    print(
        "\n| transform | chains | seed | warm-up | draws kept | CPU s | wall s "
        "| max R-hat | min bulk ESS | gradient calls (warm-up + kept) | "
        "CPU ms / call | step size | T |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    # Real runs on the default gradient path, each ended by the stop rule
    # (R-hat < 1.01 and ESS >= 400, checked every 10 kept draws, its cost
    # included), both free-space transforms of the control box per chain count.
    # One seed's run-to-convergence time is noisy (250-490 draws per chain for
    # seeds 0-4), so --seeds gives the spread and the median per setting.
    from bayes_ccr.control.methods import SAMPLER_DEFAULTS

    defaults = SAMPLER_DEFAULTS["chees"]
    cpu_s: dict[tuple[str, int], list[float]] = {}
    for c, transform, seed in itertools.product(
        chains[:1] if quick else chains, ("logit", "probit"), seeds
    ):
        p = dataclasses.replace(pb, transform=transform)
        # The plan defaults (draw cap, warm-up, stop rule), at c chains.
        kw = {**defaults, "n_chains": c}
        cpu, cells, stopped = _timed_run(
            lambda p=p, kw=kw, seed=seed: chees(p, seed=seed, **kw)
        )
        print(f"| {transform} | {c} | {seed} | {kw['n_warmup']} | {cells}", flush=True)
        if stopped:
            cpu_s.setdefault((transform, c), []).append(cpu)
    if len(seeds) > 1:
        print("\nmedian CPU s to convergence over seeds (runs that converged):")
        for (transform, c), v in cpu_s.items():
            print(f"  {transform}, {c} chains: {np.median(v):.1f} s ({len(v)} runs)")


def _demo_plan_problem(
    seed: int = 0, weather: str = "greensboro", start: str | None = None
) -> tuple[Any, Posterior]:
    """The demo's first plan: its ControlProblem and the LM-IES posterior
    (another site or window's with ``weather`` and ``start``, MM-DD)."""
    from bayes_ccr.control.closed_loop import (
        ClosedLoopConfig,
        run_closed_loop_experiment,
    )
    from bayes_ccr.demo import fit_demo_model

    dm = fit_demo_model(weather, start, seed=seed)  # run_demo's defaults
    cfg = ClosedLoopConfig(
        weather=weather,
        start=dm.start,
        days=0.1,
        controller="ccr-ies",
        horizon=96,
        blocking=4,
        method_settings={"n_members": 100, "max_iter": 10},
        seed=seed,
        keep_plans=True,
    )
    keep: dict[str, Any] = {}
    run_closed_loop_experiment(cfg, model=dm.model, keep=keep)
    first = keep["controller"].plans[0]
    return first.problem, first.posterior


def part_c(
    seeds: tuple[int, ...] = (0,), weather: str = "greensboro", start: str | None = None
) -> None:
    from bayes_ccr.control import plan

    t0 = time.perf_counter()
    problem, init = _demo_plan_problem(weather=weather, start=start)
    pb = problem.to_inverse_problem(transform="probit")
    where = "" if (weather, start) == ("greensboro", None) else f" ({weather}, {start})"
    print(
        f"\n(c) the demo's first plan{where}: {pb.n_params} block controls, "
        f"{pb.n_obs} residuals (model, closed loop and problem in "
        f"{time.perf_counter() - t0:.1f} s)"
    )
    z = pb.to_free(pb.sample_prior(16, np.random.default_rng(0)))
    ms = _cpu_ms(lambda: log_density_and_grad(pb, z), reps=20)
    print(f"one gradient call at 16 chains: {ms:.2f} ms CPU\n")
    print(
        "| seed | draws kept | CPU s | wall s | max R-hat | min bulk ESS | "
        "gradient calls (warm-up + kept) | CPU ms / call | step size | T |"
    )
    print("|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    cpu_s = []
    for seed in seeds:
        cpu, cells, stopped = _timed_run(
            lambda seed=seed: plan(problem, "chees", seed=seed, init=init).posterior
        )
        print(f"| {seed} | {cells}", flush=True)
        if stopped:
            cpu_s.append(cpu)
    if cpu_s:
        print(
            f"\nmedian CPU s to convergence: {np.median(cpu_s):.1f} s "
            f"({len(cpu_s)} of {len(seeds)} runs converged)"
        )


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer draws")
    parser.add_argument("--part", choices=["a", "b", "c", "all"], default="all")
    parser.add_argument(
        "--seeds", default="0", help="parts b, c: comma-separated seeds (e.g. 0,1,2)"
    )
    parser.add_argument(
        "--weather", default="greensboro", help="part c: the site of the window"
    )
    parser.add_argument(
        "--start",
        default=None,
        help="part c: the window's first day, MM-DD (default: the site's peak "
        "heating, as the demo)",
    )
    # parse_known_args: `python -m benchmarks sampler` leaves its own argv.
    args, _ = parser.parse_known_args(argv)
    import torch

    torch.set_num_threads(1)
    with blas_limit(1):
        if args.part in ("a", "all"):
            part_a(args.quick)
        try:
            seeds = tuple(int(x) for x in args.seeds.split(","))
        except ValueError:
            parser.error(f"--seeds: comma-separated integers, got {args.seeds!r}")
        if args.part in ("b", "all"):
            part_b(args.quick, seeds)
        if args.part in ("c", "all"):
            part_c(seeds, args.weather, args.start)


if __name__ == "__main__":
    main()
