"""MCMC samplers: pyro's NUTS on the torch forward, adaptive Metropolis for black boxes.

Both sample the free-space density of :class:`InverseProblem` (log-Jacobian included)
and return draws mapped back to the bounded space.

``nuts`` drives :class:`pyro.infer.mcmc.NUTS` with a ``potential_fn`` through
:class:`pyro.infer.mcmc.MCMC`, one chain at a time in this process (no multiprocessing),
each chain seeded from its own stream spawned from ``seed``. The caller's global torch,
numpy and ``random`` states are restored afterwards.

``random_walk`` is an adaptive Metropolis sampler (Haario, Saksman & Tamminen 2001,
Bernoulli 7:223), written here rather than taken from pyro's ``RandomWalkKernel``
because that kernel proposes from an isotropic Gaussian with one adapted scale and
evaluates one point per call: on correlated posteriors it mixes poorly, and a batched
black-box forward (e.g. an XGBoost-gated model) would be called once per chain per
step. Here all chains advance together with one batched forward call per step; during
warm-up the proposal covariance is learnt from the pooled chains (scaled by
``2.38^2 / n_params``, Gelman, Roberts & Gilks 1996) and its scale tuned towards a
0.234 acceptance rate; the proposal is frozen for the kept draws, so they come from a
valid Metropolis chain.
"""

from __future__ import annotations

import random
import time
from typing import Any

import numpy as np
import numpy.typing as npt

from inference._common import SeedLike, as_rng
from inference.errors import NonFiniteForwardError
from inference.posterior import Posterior
from inference.problem import InverseProblem

Array = npt.NDArray[np.floating[Any]]


def _initial_free(
    problem: InverseProblem,
    init: npt.ArrayLike | None,
    n_chains: int,
    rng: np.random.Generator,
    jitter: float = 0.1,
) -> Array:
    """Free-space starting points (n_chains, n_params).

    ``init`` None: prior draws. An array (n_params,) or (n_chains, n_params) in the
    bounded space: those points, each chain jittered by ``jitter`` in free space.
    """
    if init is None:
        return problem.to_free(problem.sample_prior(n_chains, rng))
    x0 = np.asarray(init, dtype=float)
    if x0.shape == (problem.n_params,):
        x0 = np.broadcast_to(x0, (n_chains, problem.n_params))
    if x0.shape != (n_chains, problem.n_params):
        raise ValueError(
            f"init must have shape ({problem.n_params},) or ({n_chains}, "
            f"{problem.n_params}); got {x0.shape}"
        )
    lo, hi = problem.bounds
    if np.any(x0 <= lo) or np.any(x0 >= hi):
        raise ValueError("init must lie strictly inside the bounds")
    return problem.to_free(x0) + jitter * rng.standard_normal(x0.shape)


def nuts(
    problem: InverseProblem,
    n_chains: int = 4,
    n_draws: int = 500,
    n_warmup: int = 500,
    seed: SeedLike = None,
    init: npt.ArrayLike | None = None,
    full_mass: bool = False,
    *,
    max_tree_depth: int = 10,
    target_accept_prob: float = 0.8,
    dtype: str = "float64",
) -> Posterior:
    """Sample with pyro's NUTS on the free-space potential (needs a gradient route).

    Parameters
    ----------
    problem : InverseProblem
        Must have ``torch_forward`` or ``forward_vjp`` (the numpy adjoint is used
        when given).
    n_chains, n_draws, n_warmup : int
        Chains (run one after another), kept draws per chain, warm-up steps per chain.
    seed : int, Generator or None
    init : array_like, optional
        Starting point(s) in the bounded space, (n_params,) or (n_chains, n_params),
        e.g. an ensemble smoother's mean or the L-BFGS MAP. Default: prior draws.
    full_mass : bool
        Adapt a dense mass matrix (helps when parameters are correlated along the
        horizon) instead of a diagonal one. It needs ``n_warmup`` well above
        ``n_params``: with 250 warm-up steps on the 192-parameter test problem the
        early dense estimates were so poor that the run did not finish in minutes.
    max_tree_depth, target_accept_prob :
        Passed to :class:`pyro.infer.mcmc.NUTS`.
    dtype : {"float64", "float32"}

    Returns
    -------
    Posterior
        ``kind="mcmc"``; ``sample_stats``: ``lp`` (free-space log density, Jacobian
        included, as Stan's ``lp__``), ``acceptance_rate`` (1 where the draw moved to
        a point of the new trajectory, 0 where it stayed: pyro's acceptance count, whose
        mean over draws is its "acceptance rate"; pyro keeps the mean Metropolis
        probability over the tree only in private attributes), ``diverging`` (from
        ``MCMC.diagnostics()``), ``step_size``, ``n_steps`` (leapfrog steps) and
        ``tree_depth`` (``ceil(log2(n_steps + 1))``, derived from ``n_steps``).
    """
    if problem.torch_forward is None and problem.forward_vjp is None:
        raise ValueError(
            "nuts needs gradients: build the InverseProblem with torch_forward=... "
            "or forward_vjp=..., or use random_walk for a black-box forward"
        )
    import pyro
    import torch
    from pyro.infer.mcmc import MCMC, NUTS

    _check_counts(n_chains=n_chains, n_draws=n_draws, n_warmup=n_warmup)
    t0 = time.perf_counter()
    rng, seed_record = as_rng(seed)
    tdtype = {"float64": torch.float64, "float32": torch.float32}[dtype]
    z_init = _initial_free(problem, init, n_chains, rng)
    chain_seeds = rng.integers(0, 2**31 - 1, size=n_chains)
    counter = {"n": 0}

    log_density = _torch_log_density(problem)
    # Energies of the points evaluated since the last draw, by value of z: a draw is
    # one of them (or the previous draw), so its lp needs no extra forward call.
    energies: dict[bytes, float] = {}

    def potential_fn(params: dict[str, Any]) -> Any:
        counter["n"] += 1
        energy = -log_density(params["z"])
        # NaN/inf from the forward: infinite energy, so NUTS marks the leaf divergent
        # and never moves there (a NaN would compare False and slip through).
        energy = torch.where(
            torch.isfinite(energy), energy, torch.full_like(energy, float("inf"))
        )
        energies[_key(params["z"])] = float(energy.detach())
        return energy

    draws = np.empty((n_chains, n_draws, problem.n_params))
    stats = {
        name: np.empty((n_chains, n_draws))
        for name in ("lp", "acceptance_rate", "step_size", "n_steps")
    }
    diverging = np.zeros((n_chains, n_draws), dtype=bool)
    # pyro.set_rng_seed seeds the global torch / numpy / random generators; keep the
    # caller's states and put them back.
    saved = (torch.get_rng_state(), np.random.get_state(), random.getstate())  # noqa: NPY002
    try:
        for c in range(n_chains):
            pyro.set_rng_seed(int(chain_seeds[c]))
            kernel = NUTS(
                potential_fn=potential_fn,
                full_mass=full_mass,
                max_tree_depth=max_tree_depth,
                target_accept_prob=target_accept_prob,
            )
            z0 = torch.as_tensor(z_init[c], dtype=tdtype)
            if not torch.isfinite(potential_fn({"z": z0})):
                raise NonFiniteForwardError(
                    f"nuts: the log density is not finite at the start of chain {c}"
                )
            state: dict[str, Any] = {"count": counter["n"], "z": z0}

            def hook(
                kern: Any,
                params: Any,
                stage: str,
                i: int,
                c: int = c,
                state: dict[str, Any] = state,
            ) -> None:
                # Only public pieces: the draw, the step size, our own counter and
                # energies (pyro's per-step statistics are private attributes).
                z = params["z"].detach()
                key = _key(z)
                n_calls = counter["n"] - state["count"]
                if key not in energies:  # not met since the last draw: evaluate it
                    potential_fn({"z": z.clone()})
                state["count"] = counter["n"]
                energy = energies[key]
                energies.clear()
                energies[key] = energy
                if stage.startswith("Sample"):
                    draws[c, i] = z.numpy()
                    moved = not torch.equal(z, state["z"])
                    stats["acceptance_rate"][c, i] = float(moved)
                    stats["step_size"][c, i] = float(kern.step_size)
                    stats["n_steps"][c, i] = n_calls
                    stats["lp"][c, i] = -energy
                state["z"] = z

            mcmc = MCMC(
                kernel,
                num_samples=n_draws,
                warmup_steps=n_warmup,
                initial_params={"z": z0},
                num_chains=1,
                hook_fn=hook,
                disable_progbar=True,
            )
            mcmc.run()
            for idx in mcmc.diagnostics()["divergences"]["chain 0"]:
                if 0 <= idx < n_draws:
                    diverging[c, idx] = True
    finally:
        torch.set_rng_state(saved[0])
        np.random.set_state(saved[1])  # noqa: NPY002
        random.setstate(saved[2])
    sample_stats = dict(stats)
    sample_stats["diverging"] = diverging
    sample_stats["tree_depth"] = np.ceil(np.log2(stats["n_steps"] + 1))
    return Posterior(
        draws=problem.to_bounded(draws),
        method="nuts",
        kind="mcmc",
        seed=seed_record,
        n_forward_evals=int(counter["n"]),
        wall_time_s=time.perf_counter() - t0,
        sample_stats=sample_stats,
        observations=problem.d,
        info={"n_warmup": n_warmup, "full_mass": full_mass},
        problem=problem,
    )


def _key(z: Any) -> bytes:
    """A point's identity by value (its bytes), for the energy memo of ``nuts``."""
    return bytes(z.detach().numpy().tobytes())


def _torch_log_density(problem: InverseProblem) -> Any:
    """``z -> log p(z | d)`` for pyro, differentiable in ``z``.

    With ``forward_vjp`` the value and gradient come from the numpy adjoint
    (:func:`inference.potential.log_density_and_grad`) wrapped as one autograd
    node: the same density as the torch path without eager torch's per-operation
    cost through a long rollout. Otherwise autograd through ``torch_forward``.
    """
    import torch

    if problem.forward_vjp is None:
        return problem.torch_log_density_free

    from inference.potential import log_density_and_grad

    class _LogDensity(torch.autograd.Function):
        @staticmethod
        def forward(ctx: Any, z: Any) -> Any:
            lp, grad, _ = log_density_and_grad(problem, z.detach().numpy()[None])
            ctx.save_for_backward(torch.as_tensor(grad[0], dtype=z.dtype))
            return torch.as_tensor(lp[0], dtype=z.dtype)

        @staticmethod
        def backward(ctx: Any, g: Any) -> Any:
            (grad,) = ctx.saved_tensors
            return g * grad

    return _LogDensity.apply


def random_walk(
    problem: InverseProblem,
    n_chains: int = 4,
    n_draws: int = 2000,
    n_warmup: int = 2000,
    seed: SeedLike = None,
    init: npt.ArrayLike | None = None,
    *,
    thin: int = 1,
    target_accept_prob: float = 0.234,
) -> Posterior:
    """Adaptive Metropolis with all chains advanced by one batched forward call.

    Parameters
    ----------
    problem : InverseProblem
        Only the numpy ``forward`` is used.
    n_chains, n_draws, n_warmup : int
        Chains, kept draws per chain (after thinning), warm-up steps.
    seed : int, Generator or None
    init : array_like, optional
        Starting point(s) in the bounded space; default prior draws.
    thin : int
        Keep every ``thin``-th step.
    target_accept_prob : float
        Acceptance rate the proposal scale is tuned to during warm-up.

    Returns
    -------
    Posterior
        ``kind="mcmc"``; ``sample_stats``: ``lp`` (free-space log density),
        ``acceptance_rate`` (the Metropolis probability of the step), ``step_size``
        (the proposal scale). A proposal whose forward is NaN/inf has density zero
        and is rejected; their number is ``info["n_nonfinite"]``.
    """
    _check_counts(n_chains=n_chains, n_draws=n_draws, n_warmup=n_warmup)
    if int(thin) != thin or thin < 1:
        raise ValueError(f"thin must be a positive int; got {thin}")
    t0 = time.perf_counter()
    rng, seed_record = as_rng(seed)
    p = problem.n_params
    z = _initial_free(problem, init, n_chains, rng)
    lp = _log_density(problem, z)
    n_evals = n_chains
    if not np.all(np.isfinite(lp)):
        bad = np.flatnonzero(~np.isfinite(lp)).tolist()
        raise NonFiniteForwardError(
            f"random_walk: the log density is not finite at the start of chains {bad}"
        )
    # Proposal: N(0, scale^2 * (cov + eps I)), Haario et al. (2001).
    cov = np.eye(p) * 0.01
    log_scale = np.log(2.38 / np.sqrt(p))
    hist_mean = np.zeros(p)
    hist_m2 = np.zeros((p, p))
    n_hist = 0
    n_total = n_warmup + n_draws * thin
    draws = np.empty((n_chains, n_draws, p))
    out_lp = np.empty((n_chains, n_draws))
    out_acc = np.empty((n_chains, n_draws))
    out_scale = np.empty((n_chains, n_draws))
    n_nonfinite = 0
    chol = np.linalg.cholesky(cov)
    for t in range(n_total):
        warm = t < n_warmup
        scale = np.exp(log_scale)
        prop = z + scale * rng.standard_normal((n_chains, p)) @ chol.T
        lp_prop = _log_density(problem, prop)
        n_evals += n_chains
        n_nonfinite += int(np.sum(~np.isfinite(lp_prop)))
        with np.errstate(over="ignore", invalid="ignore"):
            acc = np.where(
                np.isfinite(lp_prop), np.minimum(1.0, np.exp(lp_prop - lp)), 0.0
            )
        move = rng.random(n_chains) < acc
        z = np.where(move[:, None], prop, z)
        lp = np.where(move, lp_prop, lp)
        if warm:
            # Robbins-Monro on the log scale, then pooled running covariance.
            log_scale += (np.mean(acc) - target_accept_prob) / np.sqrt(t + 1)
            # Batched Welford update (Chan, Golub & LeVeque 1979) with all chains.
            batch_mean = z.mean(0)
            centred = z - batch_mean
            delta = batch_mean - hist_mean
            n_new = n_hist + n_chains
            hist_mean = hist_mean + delta * (n_chains / n_new)
            hist_m2 += centred.T @ centred + np.outer(delta, delta) * (
                n_hist * n_chains / n_new
            )
            n_hist = n_new
            if t >= 2 * p and (t % 10 == 0 or t == n_warmup - 1) and n_hist > p + 1:
                emp = hist_m2 / (n_hist - 1)
                cov = emp + 1e-8 * np.trace(emp) / p * np.eye(p)
                chol = np.linalg.cholesky(cov)
        else:
            k, r = divmod(t - n_warmup, thin)
            if r == thin - 1:
                draws[:, k] = z
                out_lp[:, k] = lp
                out_acc[:, k] = acc
                out_scale[:, k] = scale
    return Posterior(
        draws=problem.to_bounded(draws),
        method="random_walk",
        kind="mcmc",
        seed=seed_record,
        n_forward_evals=n_evals,
        wall_time_s=time.perf_counter() - t0,
        sample_stats={"lp": out_lp, "acceptance_rate": out_acc, "step_size": out_scale},
        observations=problem.d,
        info={"n_warmup": n_warmup, "thin": thin, "n_nonfinite": n_nonfinite},
        problem=problem,
    )


def _log_density(problem: InverseProblem, z: Array) -> Array:
    """Free-space log density; non-finite forward rows give -inf (rejection)."""
    with np.errstate(invalid="ignore", over="ignore"):
        lp = problem.log_density_free(z)
    return np.where(np.isfinite(lp), lp, -np.inf)


def _check_counts(**counts: int) -> None:
    for name, value in counts.items():
        if int(value) != value or value < (0 if name == "n_warmup" else 1):
            raise ValueError(f"{name} must be a positive int; got {value}")
