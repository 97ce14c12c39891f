"""ChEES-HMC: many chains in lock-step, with adapted step size and trajectory length.

Hoffman, M. D., Radul, A. & Sountsov, P. (2021), "An Adaptive-MCMC Scheme for Setting
Trajectory Lengths in Hamiltonian Monte Carlo", AISTATS, PMLR 130:3907-3915.

All ``C`` chains run Hamiltonian Monte Carlo on the free-space density of an
:class:`~inference.problem.InverseProblem` with one shared step size ``ε`` and one
shared number of leapfrog steps per iteration, so each leapfrog step is one batched
potential-and-gradient call for every chain (:mod:`inference.potential`). Per
iteration ``n``:

* **jitter**: the trajectory length is ``t_n = u_n T``, ``u_n`` the ``n``-th point of
  the base-2 Halton (van der Corput) sequence (or uniform on (0, 1)), and the number of
  leapfrog steps ``ceil(t_n / ε)`` (at least 1, at most ``max_leapfrog``). Jitter
  avoids the resonances of a fixed length (paper, section 3.3).
* **step size**: dual averaging (Hoffman & Gelman 2014, Algorithm 5: ``γ = 0.05``,
  ``t0 = 10``, ``κ = 0.75``, ``μ = log(10 ε_0)``) drives the *harmonic mean* over
  chains of the Metropolis acceptance probabilities towards ``δ = 0.651`` (paper,
  section 3.4: the harmonic mean is dominated by the worst chains, so no chain is left
  stuck with a step that is too long for it).
* **trajectory length**: ``T`` maximises the ChEES criterion
  ``ChEES = ¼ E[(|x' - E x|² - |x - E x|²)²]`` (the change in the estimator of the
  expected square; paper Eqn 4), the expectation estimated across chains with
  ``E x`` the chain mean of the current states and ``E x'`` the acceptance-weighted mean
  of the proposals. Its gradient in ``t`` for chain ``i`` is
  ``(|x'_i - Ex'|² - |x_i - Ex|²) <x'_i - Ex', v'_i>`` (``v'`` the velocity at the end
  of the trajectory), times ``u_n`` (since ``t_n = u_n T``), averaged over chains with
  their acceptance probabilities as weights (paper Eqn 7). ``log T`` takes an Adam step
  with ``β1 = 0``, ``β2 = 0.95`` (RMSProp with bias correction, as the paper's
  reference code in TFP) and learning rate ``learning_rate``, clipped to ±0.35; the
  value used after warm-up is the iterate average of ``log T`` with weights
  ``t^(-1/2)``.

Where this departs from the paper
---------------------------------
* Preconditioning. The paper uses an identity mass matrix. Here the inverse mass matrix
  ``Σ`` is a covariance of the *starting ensemble* in free space (an LM-IES ensemble by
  default: chains start where the ensemble already is), dense (Ledoit-Wolf shrinkage to
  its diagonal) when there are at least ``10 n_params`` points, else diagonal. With
  ``adapt_mass`` it is re-estimated twice from the chains' pooled states, of warm-up
  iterations [15 %, 30 %) and [30 %, 60 %) (directions the starting ensemble got too
  narrow widen once the chains move with the first estimate; with 4 chains on 240
  parameters a single window left some stuck), each time restarting the Adam state
  and iterate average of ``T``; dual averaging runs on through warm-up (restarting it
  too, as Stan does after a metric window, tripled the warm-up divergences in short
  warm-ups and changed nothing else measured). ``ε``, ``T`` and the ChEES criterion
  live in the whitened coordinates ``w = L^{-1} z`` (``Σ = L L^T``), where the
  velocity is ``L^T p``, so the criterion does not depend on how the metric scales
  the free coordinates.
* The default starting ensemble has ``max(n_chains, n_params + 1)`` members rather
  than ``n_chains``: with fewer members than parameters LM-IES collapses in most
  directions (8 members on 240 independent Gaussian parameters: the diagonal metric
  was 1/17 of the posterior sd at the median, and 150 warm-up iterations left max
  R-hat 1.6-1.8; with 241 members 1.1). Its forward calls cost no gradients.
* Bounds. The paper samples unconstrained targets. A parameter with two finite
  bounds is sampled either in free space (the problem's ``transform``) or in
  the bounded space with the trajectory reflected at the walls (Neal 2011,
  section 5.5.1.5; :mod:`inference.walls`), chosen per parameter from the
  starting ensemble (``walls="auto"``): reflected where its mass lies away from
  the walls, mapped where it lies against one. ``ε``, ``T``, the metric and the
  criterion then live in these mixed coordinates. On the two 24 h control
  problems of ``benchmarks/bench_sampler.py`` (parts b and c) the mapped
  posterior's skewed tails held the step size at 0.18-0.19 on one of them;
  with ``"auto"`` it adapts to 0.24-0.28 there and converges in 2,200-2,900
  gradient calls instead of 3,100-4,500. The LM-IES ensemble is narrower than
  the posterior, so it puts pinned controls more sds from their wall than they
  are, and reflected they mixed slowly (the last parameter to reach R-hat 1.01,
  or none by 600 draws). So ``"auto"`` applies its rule again to the chains'
  pooled states at the end of each metric window, before the metric is
  estimated from them; where the choice changes, the chains' states move to the
  new coordinates (one extra gradient call). On the same two problems, seeds
  0-9, that cut the median gradient calls to the stop rule from 1,909 to 1,367
  and from 2,291 to 1,734, and all 20 runs converged (one did not before).
* Starting trajectory length ``T = 1`` (one standard deviation of the starting ensemble,
  in whitened units) instead of one step, so a short warm-up suffices.
* Divergences: a chain whose energy error exceeds 1000 (checked at every leapfrog step)
  stops integrating; its proposal is rejected and recorded in ``diverging``. A chain
  whose forward returns NaN/inf stops likewise; its proposal is rejected and counted in
  ``info["n_nonfinite"]`` (density zero, not a divergence). Both get acceptance 0 and
  are left out of the harmonic mean and the criterion (as blackjax does for
  divergences), so a NaN region does not shrink the step size.

Superchains (nested R-hat, Margossian et al. 2024, :func:`inference.diagnostics.
nested_rhat`): chains are grouped in ``n_superchains`` consecutive blocks of
``M = n_chains / n_superchains`` chains; the chains of a block start from the same
point (one ensemble member), as nested R-hat requires; ``Posterior.diagnostics()``
reports ``nested_r_hat``.

How the work is split: once, the starting ensemble and the metric; per iteration, one
momentum draw and ``n_steps`` batched gradient calls (chains that failed or diverged
are dropped from the batch for the rest of their trajectory); per warm-up iteration the
step-size and trajectory-length updates from cross-chain statistics (a few vector
operations); with ``stop_rhat``, every ``stop_every`` kept iterations the stop rule
(arviz R-hat and bulk ESS of the kept draws, a few ms). The modules: this one (the
loop and the starting points), :mod:`inference.hmc` (metric and leapfrog) and
:mod:`inference.chees_adapt` (the adaptation rules and the stop rule).

Where the time goes (24 h control problem, 24 block controls, 16-32 chains, 100
warm-up iterations; ``benchmarks/bench_sampler.py --part b``): nearly all of it in
the batched gradient calls (about 4 ms each at 16 chains, the numpy rollout and
its adjoint), 500-800 of them in warm-up and 3-7 per kept iteration; the stop
rule's checks (:func:`inference.diagnostics.rank_rhat`) about 3 %. The free-space
shape depends on the
problem's ``transform``: under the logit, the marginals of controls near a bound are
skewed and heavy-tailed (excess kurtosis 6-22 measured); the probit makes those
tails Gaussian (kurtosis 3-8), allows a 15-35 % longer step and reached the stop
rule in 9-38 % fewer gradient calls (``plan(problem, "chees")`` uses it). Even
under the probit, controls whose mass sits one or two sds from a bound keep a
skewed free-space marginal (skew -1.1 to -1.4, kurtosis 2-6 on the demo's first
plan); ``walls="auto"`` samples those in the bounded space instead. The folded
(tail) R-hat is the last check to pass 1.01, after 180-310 kept iterations per
chain (seeds 0-4 of both problems). The stop rule ends a run there instead of
at ``n_draws``.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import numpy.typing as npt

from inference._common import SeedLike, as_rng, blas_limit
from inference.chees_adapt import (
    TARGET_ACCEPT,
    DualAveraging,
    TrajectoryAdam,
    chees_gradient,
    converged,
    halton,
    metric_windows,
)
from inference.errors import NonFiniteForwardError
from inference.hmc import (
    Metric,
    as_cov,
    harmonic_mean,
    initial_step_size,
    trajectory,
)
from inference.posterior import Posterior
from inference.potential import gradient_route, log_density_and_grad
from inference.problem import InverseProblem
from inference.walls import (
    Walls,
    change_coordinates,
    check_mode,
    choose_walls,
    inside,
)

Array = npt.NDArray[np.floating[Any]]

__all__ = ["chees"]


def chees(
    problem: InverseProblem,
    n_chains: int = 64,
    n_draws: int = 200,
    n_warmup: int = 200,
    seed: SeedLike = None,
    init: npt.ArrayLike | Posterior | None = None,
    *,
    n_superchains: int | None = None,
    init_cov: npt.ArrayLike | None = None,
    target_accept: float = TARGET_ACCEPT,
    max_leapfrog: int = 1000,
    jitter: str = "halton",
    adapt_mass: bool = True,
    learning_rate: float = 0.025,
    stop_rhat: float | None = None,
    stop_ess: float = 400.0,
    stop_every: int = 10,
    walls: str = "auto",
    blas_threads: int | None = 1,
) -> Posterior:
    """Sample with ChEES-HMC, all chains advanced by one batched gradient per step.

    Parameters
    ----------
    problem : InverseProblem
        Needs ``forward_vjp`` or ``torch_forward`` (see :mod:`inference.potential`).
    n_chains : int
        Chains (at least 2: the adaptation uses cross-chain statistics).
    n_draws : int
        Kept draws per chain (after warm-up; no thinning).
    n_warmup : int
        Warm-up iterations (adaptation; draws discarded).
    seed : int, Generator or None
    init : None, array_like or Posterior
        Where the chains start. ``None``: an :func:`inference.lm_ies` ensemble of
        ``max(n_chains, n_params + 1)`` members (its ``log_penalty``-free
        posterior), superchain ``k`` starting at member ``k``. An array
        (n_chains, n_params) or (n_params,) in the bounded space: each chain at its
        row (all at one point for a vector). A :class:`Posterior`:
        ``n_superchains`` of its flat draws, chosen at random. The metric comes from
        the whole ensemble (the posterior's flat draws, or the rows of the array).
    n_superchains : int, optional
        Number of superchains (must divide ``n_chains``). Default: ``n_chains // 4``
        when ``n_chains`` is a multiple of 4 of at least 8, else ``n_chains``; with an
        array ``init``, ``n_chains`` (each chain its own), or 1 for a single point.
        With an array the chains of each superchain must start at identical rows.
    init_cov : array_like, optional
        Free-space covariance (n_params, n_params) or variances (n_params,) for the
        initial inverse mass matrix, instead of the starting ensemble's.
    target_accept : float
        Harmonic-mean acceptance the step size is tuned to.
    max_leapfrog : int
        Most leapfrog steps in one trajectory.
    jitter : {"halton", "uniform"}
        How the trajectory length is jittered.
    adapt_mass : bool
        Re-estimate the metric from the pooled chains during warm-up (needs
        ``n_warmup >= 20``; see the module docstring).
    learning_rate : float
        Adam learning rate for ``log T``.
    stop_rhat : float, optional
        Stop rule: end sampling at the first check where every parameter's
        rank-normalised R-hat (arviz) is below ``stop_rhat`` and its bulk ESS at
        least ``stop_ess``; ``n_draws`` is then the most kept draws. None: always
        ``n_draws``. Stopping on a diagnostic is the usual "run until converged"
        practice; it is not part of the paper.
    stop_ess : float
        Bulk ESS the stop rule asks of every parameter.
    stop_every : int
        Kept iterations between checks of the stop rule.
    walls : {"auto", "reflect", "transform"}
        How coordinates with two finite bounds are sampled
        (:mod:`inference.walls`): ``"transform"`` in free space through the
        problem's ``transform``; ``"reflect"`` in the bounded space, the
        trajectories reflected at the walls; ``"auto"``: reflected where the
        starting ensemble's mean lies at least ``inference.walls.PIN_SD`` sds
        from both walls, transformed elsewhere, and chosen again from the
        chains' pooled states at the end of each metric window (with
        ``adapt_mass``). Reflection needs
        ``forward_vjp`` and a metric from the ensemble: with only
        ``torch_forward``, or with ``init_cov`` (a free-space covariance),
        ``"auto"`` reflects nothing and ``"reflect"`` is an error.
    blas_threads : int or None
        BLAS threads while sampling (None: leave as set).

    Returns
    -------
    Posterior
        ``kind="mcmc"``, draws (n_chains, n_draws, n_params) in the bounded space.
        ``sample_stats``: ``lp`` (log density in the sampler's coordinates: the
        Jacobian of the mapped ones included, none for the reflected ones),
        ``acceptance_rate`` (Metropolis probability), ``diverging``, ``nonfinite``
        (proposal rejected because the forward failed), ``step_size`` and ``n_steps``
        (leapfrog steps of the iteration). ``n_forward_evals`` counts gradient
        evaluations, one per chain and leapfrog step, plus the forward calls of the
        starting ensemble. ``info``: ``n_warmup``, ``n_nonfinite`` (rejected proposals
        whose forward failed, warm-up included), ``n_divergent_warmup``,
        ``trajectory_length`` (final ``T``, whitened units), ``step_size`` (final
        ``ε``), ``n_grad_evals``, ``n_superchains``, ``metric`` (``"dense"`` /
        ``"diag"``), ``gradient`` (``"vjp"`` / ``"torch"``), ``walls`` (the
        mode applied), ``reflected`` (indices of the reflected parameters at
        the end; ``reflected_start``, those of the start), ``wall_changes``
        (metric windows where ``"auto"`` changed them), ``init``,
        ``warmup_wall_time_s``, ``stopped_early`` (the stop rule ended sampling
        before ``n_draws``; the draws axis is then shorter). ``iterations``, per
        warm-up iteration:
        ``step_size``, ``trajectory_length``, ``harmonic_mean_accept`` and
        ``n_steps``.
    """
    route = gradient_route(problem)
    _check_int("n_chains", n_chains, 2)
    _check_int("n_draws", n_draws, 1)
    _check_int("n_warmup", n_warmup, 0)
    _check_int("max_leapfrog", max_leapfrog, 1)
    if jitter not in ("halton", "uniform"):
        raise ValueError(f"jitter must be 'halton' or 'uniform'; got {jitter!r}")
    if not 0 < target_accept < 1:
        raise ValueError(f"target_accept must lie in (0, 1); got {target_accept}")
    if not learning_rate > 0:
        raise ValueError(f"learning_rate must be > 0; got {learning_rate}")
    _check_int("stop_every", stop_every, 1)
    if stop_rhat is not None and not stop_rhat > 1:
        raise ValueError(f"stop_rhat must be > 1; got {stop_rhat}")
    t0 = time.perf_counter()
    rng, seed_record = as_rng(seed)
    p = problem.n_params

    check_mode(walls)
    if walls == "reflect" and init_cov is not None:
        raise ValueError(
            "walls='reflect' takes its metric from the starting ensemble; init_cov "
            "is a free-space covariance: use walls='transform' with init_cov"
        )
    z0, ensemble, n_super, init_kind, n_init_evals = _starting_points(
        problem, init, n_chains, n_superchains, rng
    )
    mode = "transform" if init_cov is not None else walls
    box = choose_walls(problem, ensemble, mode, route)
    # The sampler's coordinates: bounded where reflected, free elsewhere.
    z0 = box.to_sampler(problem, z0)
    metric = (
        Metric.from_cov(as_cov(init_cov, p))
        if init_cov is not None
        else Metric.from_samples(box.to_sampler(problem, ensemble))
    )
    counter = {"grad": 0}

    def potential(
        z: Array, walls: Walls | None = None
    ) -> tuple[Array, Array, npt.NDArray[np.bool_]]:
        """Log density and gradient in the coordinates of ``walls`` (default:
        the current ``box``)."""
        w = box if walls is None else walls
        counter["grad"] += z.shape[0]
        with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
            return log_density_and_grad(problem, z, w.reflected if w.any else None)

    with blas_limit(blas_threads):
        z = z0.copy()
        lp, grad, bad = potential(z)
        if np.any(bad):
            raise NonFiniteForwardError(
                "chees: the log density is not finite at the start of chains "
                f"{np.flatnonzero(bad).tolist()}"
            )
        eps = initial_step_size(potential, metric, z, lp, grad, rng, target_accept, box)
        da = DualAveraging(eps)
        traj = TrajectoryAdam(1.0, learning_rate)
        # Metric windows [start, end) of warm-up iterations; the metric is
        # re-estimated from each window's pooled states at its end.
        windows = metric_windows(n_warmup) if adapt_mass else []
        window: list[Array] = []
        n_total = n_warmup + n_draws
        draws = np.empty((n_chains, n_draws, p))
        stats = {k: np.empty((n_chains, n_draws)) for k in ("lp", "acc", "eps", "n")}
        flags = {
            k: np.zeros((n_chains, n_draws), dtype=bool) for k in ("div", "nonfinite")
        }
        n_nonfinite = 0
        n_div_warm = 0
        n_wall_changes = 0
        reflected_start = np.flatnonzero(box.reflected).tolist()
        trace: dict[str, list[float]] = {
            "step_size": [],
            "trajectory_length": [],
            "harmonic_mean_accept": [],
            "n_steps": [],
        }
        t_warm = time.perf_counter()
        n_kept = n_draws
        for it in range(n_total):
            warm = it < n_warmup
            if it == n_warmup:
                eps, t_len = da.final, traj.final
                t_warm = time.perf_counter()
            elif warm:
                eps = da.current
                t_len = traj.current
            u = halton(it + 1) if jitter == "halton" else float(rng.random())
            n_steps = int(np.clip(np.ceil(u * t_len / eps), 1, max_leapfrog))
            mom = metric.sample_momentum(rng, n_chains)
            res = trajectory(potential, metric, z, lp, grad, mom, eps, n_steps, box)
            log_u = np.log(rng.random(n_chains))
            move = log_u < res.log_accept
            acc = np.exp(res.log_accept)
            n_nonfinite += int(res.failed.sum())
            if warm:
                n_div_warm += int(res.diverged.sum())
                ok = ~(res.failed | res.diverged)
                hm = harmonic_mean(acc[ok])
                trace["step_size"].append(eps)
                trace["trajectory_length"].append(t_len)
                trace["harmonic_mean_accept"].append(hm)
                trace["n_steps"].append(n_steps)
                da.update(target_accept - hm)
                g = chees_gradient(metric, z, res.z, res.p, acc, ok) * u
                traj.update(g, max_len=max_leapfrog * da.current)
            z = np.where(move[:, None], res.z, z)
            lp = np.where(move, res.lp, lp)
            grad = np.where(move[:, None], res.grad, grad)
            if windows and windows[0][0] <= it < windows[0][1]:
                window.append(z.copy())
            if windows and it == windows[0][1] - 1:
                pooled = np.concatenate(window)
                new_box = _rechoose_walls(problem, box, pooled, mode, route)
                if new_box is not None:
                    z_new = change_coordinates(problem, z, box, new_box)
                    lp_new, grad_new, bad = potential(z_new, new_box)
                    if not np.any(bad):  # else keep the old coordinates
                        pooled = change_coordinates(problem, pooled, box, new_box)
                        box, z, lp, grad = new_box, z_new, lp_new, grad_new
                        n_wall_changes += 1
                metric = Metric.from_samples(pooled)
                window = []
                windows.pop(0)
                traj = TrajectoryAdam(traj.current, learning_rate)
            if not warm:
                k = it - n_warmup
                draws[:, k] = z
                stats["lp"][:, k] = lp
                stats["acc"][:, k] = acc
                stats["eps"][:, k] = eps
                stats["n"][:, k] = n_steps
                flags["div"][:, k] = res.diverged
                flags["nonfinite"][:, k] = res.failed
                if (
                    stop_rhat is not None
                    and (k + 1) % stop_every == 0
                    and converged(
                        box.to_bounded(problem, draws[:, : k + 1]),
                        stop_rhat,
                        stop_ess,
                    )
                ):
                    n_kept = k + 1
                    break
        final_eps, final_t = eps, t_len
        draws = draws[:, :n_kept]
        stats = {k: v[:, :n_kept] for k, v in stats.items()}
        flags = {k: v[:, :n_kept] for k, v in flags.items()}
    wall = time.perf_counter() - t0
    return Posterior(
        draws=box.to_bounded(problem, draws),
        method="chees",
        kind="mcmc",
        seed=seed_record,
        n_forward_evals=int(counter["grad"] + n_init_evals),
        wall_time_s=wall,
        sample_stats={
            "lp": stats["lp"],
            "acceptance_rate": stats["acc"],
            "diverging": flags["div"],
            "nonfinite": flags["nonfinite"],
            "step_size": stats["eps"],
            "n_steps": stats["n"],
        },
        iterations={k: np.asarray(v, dtype=float) for k, v in trace.items()},
        observations=problem.d,
        info={
            "n_warmup": int(n_warmup),
            "n_nonfinite": n_nonfinite,
            "n_divergent_warmup": n_div_warm,
            "trajectory_length": float(final_t),
            "step_size": float(final_eps),
            "n_grad_evals": int(counter["grad"]),
            "n_init_forward_evals": int(n_init_evals),
            "n_superchains": int(n_super),
            "metric": metric.kind,
            "gradient": route,
            "transform": problem.transform,
            "walls": mode,
            "reflected": np.flatnonzero(box.reflected).tolist(),
            "reflected_start": reflected_start,
            "wall_changes": n_wall_changes,
            "init": init_kind,
            "warmup_wall_time_s": float(t_warm - t0),
            "stopped_early": bool(n_kept < n_draws),
        },
        problem=problem,
    )


# ----------------------------------------------------------------- walls
def _rechoose_walls(
    problem: InverseProblem, box: Walls, pooled: Array, mode: str, route: str
) -> Walls | None:
    """``walls="auto"``'s choice made again from warm-up states (sampler
    coordinates), or None when it is unchanged or the mode is not "auto"."""
    if mode != "auto":
        return None
    free = problem.to_free(inside(problem, box.to_bounded(problem, pooled)))
    new = choose_walls(problem, free, mode, route)
    return None if np.array_equal(new.reflected, box.reflected) else new


# ----------------------------------------------------------------- starting
def _starting_points(
    problem: InverseProblem,
    init: npt.ArrayLike | Posterior | None,
    n_chains: int,
    n_superchains: int | None,
    rng: np.random.Generator,
) -> tuple[Array, Array, int, str, int]:
    """Free-space starts (n_chains, p), metric ensemble, superchains, kind, evals."""
    p = problem.n_params
    if n_superchains is not None:
        _check_int("n_superchains", n_superchains, 1)
        if n_chains % n_superchains:
            raise ValueError(
                f"n_superchains={n_superchains} must divide n_chains={n_chains}"
            )
    if init is None or isinstance(init, Posterior):
        k = n_superchains
        if k is None:
            k = n_chains // 4 if n_chains % 4 == 0 and n_chains >= 8 else n_chains
        n_evals = 0
        if init is None:
            from inference.ies import lm_ies

            # At least n_params + 1 members: a smaller ensemble collapses in most
            # directions and its diagonal metric with it (see the docstring).
            n_members = max(n_chains, p + 1)
            ens_post = lm_ies(
                problem, n_members=n_members, seed=rng, ignore_log_penalty=True
            )
            n_evals = ens_post.n_forward_evals
            kind = "lm_ies"
            flat = ens_post.flat_draws()
        else:
            if init.n_params != p:
                raise ValueError(
                    f"init Posterior has {init.n_params} parameters; the problem "
                    f"has {p}"
                )
            kind = "posterior"
            flat = init.flat_draws()
        ensemble = problem.to_free(inside(problem, flat))
        if init is None:
            rows = np.arange(k) % ensemble.shape[0]
        else:
            rows = rng.choice(ensemble.shape[0], size=k, replace=ensemble.shape[0] < k)
        z0 = np.repeat(ensemble[rows], n_chains // k, axis=0)
        return z0, ensemble, k, kind, n_evals
    x0 = np.asarray(init, dtype=float)
    single = x0.shape == (p,)
    if single:
        x0 = np.broadcast_to(x0, (n_chains, p))
    if x0.shape != (n_chains, p):
        raise ValueError(
            f"init must have shape ({p},) or ({n_chains}, {p}); got {x0.shape}"
        )
    lo, hi = problem.bounds
    if np.any(x0 <= lo) or np.any(x0 >= hi):
        raise ValueError("init must lie strictly inside the bounds")
    k = n_superchains if n_superchains is not None else (1 if single else n_chains)
    blocks = x0.reshape(k, n_chains // k, p)
    if not np.all(blocks == blocks[:, :1]):
        raise ValueError(
            "the chains of a superchain must start at the same point: with "
            f"n_superchains={k}, rows of init must be identical in blocks of "
            f"{n_chains // k}"
        )
    z0 = problem.to_free(x0)
    return z0.copy(), z0.copy(), k, "array", 0


def _check_int(name: str, value: Any, minimum: int) -> None:
    if isinstance(value, bool) or int(value) != value or value < minimum:
        raise ValueError(f"{name} must be an int >= {minimum}; got {value!r}")
