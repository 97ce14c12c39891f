"""Laplace (Gauss-Newton, PSIS-checked, IMH-corrected) on the 24 h control problem.

Run: ``OMP_NUM_THREADS=1 python -m benchmarks.bench_laplace`` (``--quick`` for a
shorter reference run, ``--gauss-newton`` to time the Gauss-Newton-only mode search
against the default L-BFGS one).

The problem is bench_control's: the default closed-loop model (GP experts, softmax
gate) planning 96 steps of 15 min with blocking 4, i.e. 24 block controls in
[0, 1.5], through ``ControlProblem.to_inverse_problem()`` (numpy adjoint
``forward_vjp`` when the model has a lean predictor). Printed:

- CPU and wall time of ``laplace`` with each correction (target: at most 1 s), cold
  (mode search from the box centre) and warm (started at the mode, the floor a receding
  horizon's warm start approaches), with forward evaluations, k-hat, the ESS of
  the importance weights and the IMH acceptance rate;
- one Jacobian at the mode by each route (numpy vjp, torch forward and reverse mode);
- against a long ChEES-HMC reference run in the same process: the largest
  ``|mean - mean_ref| / sd_ref`` over the 24 controls (target at most 0.1 where
  k-hat < 0.5) and the range of ``sd / sd_ref`` (target [0.9, 1.1]), next to the
  reference's own Monte Carlo error in the same units.
"""

from __future__ import annotations

import argparse
import time
import warnings
from typing import Any

import numpy as np


def _compare(post: Any, ref_mean: np.ndarray, ref_sd: np.ndarray) -> str:
    d = np.abs(post.mean() - ref_mean) / ref_sd
    r = post.std() / ref_sd
    return (
        f"max |dmean|/sd {d.max():5.2f} (median {np.median(d):4.2f}), "
        f"sd ratio {r.min():4.2f}-{r.max():4.2f} (median {np.median(r):4.2f})"
    )


def main(argv: list[str] | None = None) -> None:
    import torch

    from benchmarks.bench_control import _problem
    from inference import chees, laplace
    from inference.arviz_io import mcmc_diagnostics
    from inference.gauss_newton import jacobian

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="shorter reference")
    parser.add_argument(
        "--gauss-newton", action="store_true", help="time optimizer='gauss_newton' too"
    )
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    warnings.simplefilter("ignore")  # k-hat warnings: the numbers are printed

    t = time.perf_counter()
    prob, _ = _problem(96, 4)
    ip = prob.to_inverse_problem()
    print(
        f"24 h control problem: {ip.n_params} block controls, {ip.n_obs} residuals, "
        f"forward_vjp {'yes' if ip.forward_vjp is not None else 'no'}, "
        f"built in {time.perf_counter() - t:.1f} s"
    )
    ip.log_density_free(ip.initial_free()[None])  # first-call costs out of the timings

    print(
        "\n| run | CPU s | wall s | mode s | evals | GN iters | k-hat | ESS(w) "
        "| accept |"
    )
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    cpu: dict[str, float] = {}
    posts: dict[str, Any] = {}
    for name, kw in [
        ("imh, cold", {"correction": "imh", "seed": 0}),
        ("imh, cold, seed 1", {"correction": "imh", "seed": 1}),
        ("importance, cold", {"correction": "importance", "seed": 2}),
        ("none (Gaussian), cold", {"correction": None, "seed": 3}),
    ]:
        c0 = time.process_time()
        posts[name] = laplace(ip, n_draws=1000, **kw)
        cpu[name] = time.process_time() - c0
    z_mode = posts["imh, cold"].map
    c0 = time.process_time()
    posts["imh, warm (init at mode)"] = laplace(
        ip, n_draws=1000, seed=4, init=z_mode, correction="imh"
    )
    cpu["imh, warm (init at mode)"] = time.process_time() - c0
    for name, post in posts.items():
        i = post.info
        acc = f"{i['acceptance_rate']:.3f}" if "acceptance_rate" in i else "-"
        print(
            f"| {name} | {cpu[name]:.2f} | {post.wall_time_s:.2f} | "
            f"{i['mode_wall_time_s']:.2f} | "
            f"{post.n_forward_evals} | {i['n_iterations']} | {i['khat']:.2f} | "
            f"{i['ess_weights']:.1f} | {acc} |"
        )
    if args.gauss_newton:
        c0 = time.process_time()
        post = laplace(ip, n_draws=1000, seed=0, optimizer="gauss_newton")
        i = post.info
        print(
            f"| imh, cold, optimizer=gauss_newton | {time.process_time() - c0:.2f} | "
            f"{post.wall_time_s:.2f} | "
            f"{i['mode_wall_time_s']:.2f} | {post.n_forward_evals} | "
            f"{i['n_iterations']} | {i['khat']:.2f} | {i['ess_weights']:.1f} | "
            f"{i['acceptance_rate']:.3f} |"
        )

    z_star = posts["imh, cold"].info["mode_free"]
    print("\nOne Jacobian (288 x 24) at the mode:")
    routes = (["vjp"] if ip.forward_vjp is not None else []) + ["jacfwd", "jacrev"]
    jacs = {}
    for route in routes:
        try:
            jacobian(ip, z_star, route, {"n": 0})  # warm-up (torch.func first call)
        except RuntimeError as err:
            # A numpy-only gate (tree models) cannot carry torch.func's dual tensors.
            print(f"  {route:7s} not available for this model ({err})")
            continue
        t, cpu = time.perf_counter(), time.process_time()
        jacs[route] = jacobian(ip, z_star, route, {"n": 0})
        print(
            f"  {route:7s} {time.perf_counter() - t:6.3f} s wall, "
            f"{time.process_time() - cpu:6.3f} s CPU"
        )
    done = list(jacs)
    for route in done[1:]:
        err = np.max(np.abs(jacs[route] - jacs[done[0]])) / np.max(
            np.abs(jacs[done[0]])
        )
        print(f"  max relative difference {route} vs {done[0]}: {err:.1e}")

    n_chains, n_each = (16, 100) if args.quick else (32, 200)
    t = time.perf_counter()
    ref = chees(ip, n_chains=n_chains, n_draws=n_each, n_warmup=n_each, seed=10)
    diag = mcmc_diagnostics(ref.draws)
    ref_mean, ref_sd = ref.mean(), ref.std()
    print(
        f"\nReference: chees {n_chains} chains x {n_each} draws ({n_each} warm-up), "
        f"{time.perf_counter() - t:.0f} s, max R-hat {np.max(diag['r_hat']):.3f}, "
        f"min bulk ESS {np.min(diag['ess_bulk']):.0f}: its own mean error is about "
        f"{1 / np.sqrt(np.min(diag['ess_bulk'])):.2f} sd"
    )
    for name, post in posts.items():
        k = post.info["khat"]
        applies = "targets apply" if k < 0.5 else "k-hat >= 0.5: targets do not apply"
        print(f"  {name:26s} k-hat {k:4.2f}: {_compare(post, ref_mean, ref_sd)}")
        print(f"  {'':26s} ({applies})")
    print(
        f"  {'free-space mode':26s} controls at the mode: "
        f"{np.array2string(posts['imh, cold'].map, precision=2, max_line_width=200)}"
    )


if __name__ == "__main__":
    main()
