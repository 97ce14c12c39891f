"""Inverse methods on the 192-parameter linear-Gaussian problem, in one run.

Run with ``python -m benchmarks.bench_inference`` (``--quick`` for a short version).
Prints, per method: wall time, forward evaluations, relative error of the mean
``|mean - m_post| / |m_post - m_prior|``, and the median (min, max) ratio of marginal
posterior standard deviations to the exact ones; NUTS effective samples per second;
LM-IES iterations to its stopping rule; a seed sweep of the ensemble thresholds; and
the ensemble algebra with BLAS limited to one thread against all cores.
"""

from __future__ import annotations

import argparse
import os
import time
from collections.abc import Callable

import numpy as np

from inference import (
    InverseProblem,
    Localization,
    Posterior,
    esmda,
    lbfgs,
    lm_ies,
    nelder_mead,
    nuts,
    random_walk,
    sbc,
)
from inference.testing import LinearGaussianCase, banana_problem, linear_gaussian_case


def row(case: LinearGaussianCase, name: str, post: Posterior, extra: str = "") -> str:
    rel = case.relative_error(post.mean() if post.map is None else post.map)
    if post.kind == "optimum":
        ratio = "-"
    else:
        r = case.std_ratios(post.std())
        ratio = f"{np.median(r):.2f} ({r.min():.2f}, {r.max():.2f})"
    return (
        f"| {name:<28} | {post.wall_time_s:8.2f} | {post.n_forward_evals:>9,} | "
        f"{rel:7.3f} | {ratio:<20} | {extra} |"
    )


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer draws and seeds")
    args = parser.parse_args(argv)
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:  # pragma: no cover
        pass
    case = linear_gaussian_case()
    pb = case.problem
    loc = Localization.horizon(case.param_positions, case.obs_positions, radius=4.0)
    nd = 100 if args.quick else 250
    print(f"# inference benchmark: {pb.n_params} parameters, {pb.n_obs} observations\n")
    print(
        "| method                       |   wall s | fwd evals | rel err | "
        "std ratio med (min, max) | notes |"
    )
    print("|---|---:|---:|---:|---|---|")
    runs: list[tuple[str, Callable[[], Posterior], Callable[[Posterior], str]]] = [
        ("lm_ies 100", lambda: lm_ies(pb, n_members=100, seed=0), _ies_note),
        ("lm_ies 500", lambda: lm_ies(pb, n_members=500, seed=0), _ies_note),
        (
            "lm_ies 100 + localisation",
            lambda: lm_ies(pb, 100, seed=0, localization=loc),
            _ies_note,
        ),
        ("esmda 100", lambda: esmda(pb, n_members=100, seed=0), lambda p: ""),
        ("esmda 500", lambda: esmda(pb, n_members=500, seed=0), lambda p: ""),
        (
            "esmda 100 + localisation",
            lambda: esmda(pb, 100, seed=0, localization=loc),
            lambda p: "",
        ),
        (
            "nelder_mead (20k evals)",
            lambda: nelder_mead(pb, seed=0, max_evals=20000),
            lambda p: "",
        ),
        ("lbfgs", lambda: lbfgs(pb, seed=0), lambda p: "MAP"),
    ]
    start = lbfgs(pb, seed=0).map
    runs.append(
        (
            f"nuts 4x{nd} (init MAP)",
            lambda: nuts(pb, n_chains=4, n_draws=nd, n_warmup=nd, seed=0, init=start),
            _ess_note,
        )
    )
    runs.append(
        (
            "random_walk 4x5000",
            lambda: random_walk(
                pb, n_chains=4, n_draws=5000, n_warmup=5000, seed=0, init=start
            ),
            _ess_note,
        )
    )
    for name, fn, note in runs:
        post = fn()
        print(row(case, name, post, note(post)), flush=True)

    seeds = range(3 if args.quick else 10)
    print("\n## ensemble thresholds over seeds (rel err; median std ratio)\n")
    print(
        "| setting | rel err min / median / max | std ratio min / median / max | pass |"
    )
    print("|---|---|---|---|")
    settings = {
        "esmda 500": (lambda s: esmda(pb, n_members=500, seed=s), 0.5, (0.8, 1.2)),
        "lm_ies 500": (lambda s: lm_ies(pb, n_members=500, seed=s), 0.5, (0.8, 1.2)),
        "esmda 100 loc": (
            lambda s: esmda(pb, 100, seed=s, localization=loc),
            0.3,
            (0.7, np.inf),
        ),
        "lm_ies 100 loc": (
            lambda s: lm_ies(pb, 100, seed=s, localization=loc),
            0.3,
            (0.7, np.inf),
        ),
    }
    for name, (fn, max_rel, (lo, hi)) in settings.items():
        rel, rat = [], []
        for s in seeds:
            post = fn(s)
            rel.append(case.relative_error(post.mean()))
            rat.append(float(np.median(case.std_ratios(post.std()))))
        ok = sum(r <= max_rel and lo <= q <= hi for r, q in zip(rel, rat, strict=True))
        print(
            f"| {name} | {min(rel):.3f} / {np.median(rel):.3f} / {max(rel):.3f} | "
            f"{min(rat):.2f} / {np.median(rat):.2f} / {max(rat):.2f} | "
            f"{ok}/{len(rel)} |"
        )

    print("\n## calibration on the 2-parameter banana problem (SBC, 19 rank draws)\n")
    print("| method | sims | chi-square p (theta0, theta1) | 90% coverage | wall s |")
    print("|---|---:|---|---|---:|")
    banana = banana_problem()
    n_sims = 40 if args.quick else 100
    sbc_methods: dict[
        str, Callable[[InverseProblem, np.random.Generator], Posterior]
    ] = {
        "esmda 100": lambda p, rng: esmda(p, n_members=100, seed=rng),
        "lm_ies 100": lambda p, rng: lm_ies(p, n_members=100, seed=rng),
        "random_walk 2x250": lambda p, rng: random_walk(
            p, n_chains=2, n_draws=250, n_warmup=250, seed=rng
        ),
    }
    for name, method in sbc_methods.items():
        t0 = time.perf_counter()
        res = sbc(banana, method, n_sims=n_sims, n_rank_draws=19, n_bins=5, seed=1)
        print(
            f"| {name} | {n_sims} | {res.p_values[0]:.3f}, {res.p_values[1]:.3f} | "
            f"{res.coverage[0.9][0]:.2f}, {res.coverage[0.9][1]:.2f} | "
            f"{time.perf_counter() - t0:.1f} |",
            flush=True,
        )

    print("\n## BLAS threads for the ensemble algebra (wall s, best of 3)\n")
    cores = os.cpu_count() or 1
    print(f"| run | 1 thread | {cores} threads |")
    print("|---|---:|---:|")
    for name, fn in {
        "esmda 500": lambda t: esmda(pb, n_members=500, seed=0, blas_threads=t),
        "lm_ies 100": lambda t: lm_ies(pb, n_members=100, seed=0, blas_threads=t),
        "lm_ies 100 + localisation": lambda t: lm_ies(
            pb, 100, seed=0, localization=loc, blas_threads=t
        ),
    }.items():
        times = {t: min(_timed(fn, t) for _ in range(3)) for t in (1, cores)}
        print(f"| {name} | {times[1]:.3f} | {times[cores]:.3f} |")


def _timed(fn: Callable[[int], Posterior], threads: int) -> float:
    t0 = time.perf_counter()
    fn(threads)
    return time.perf_counter() - t0


def _ies_note(post: Posterior) -> str:
    return f"{post.info['n_iterations']} iterations, stop: {post.info['stop_reason']}"


def _ess_note(post: Posterior) -> str:
    diag = post.diagnostics()
    ess = diag["ess_bulk"]
    return (
        f"bulk ESS min {ess.min():.0f} / median {np.median(ess):.0f}; "
        f"ESS/s min {ess.min() / post.wall_time_s:.1f}; "
        f"R-hat max {diag['r_hat'].max():.3f}"
    )


if __name__ == "__main__":
    main()
