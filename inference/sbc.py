"""Simulation-based calibration (Talts, Betancourt, Simpson, Vehtari & Gelman 2018).

For each simulation: draw a truth from the prior, simulate data from it with noise,
run the inverse method on the problem with those data, and record the rank of the truth
among ``n_rank_draws`` posterior draws, per parameter. A calibrated method gives ranks
uniform on ``{0, ..., n_rank_draws}``; the rank histogram is tested with a chi-square
test, and the coverage of central bands is reported.

``stacked=True`` runs the method once on the product of all simulated problems (their
parameters side by side, see :func:`stack_problems`). The product posterior factorises,
so each block of a valid sampler's draws targets its own simulation's posterior and the
ranks are SBC ranks as before; the point is cost: one pyro NUTS run of a few hundred
dimensions instead of hundreds of short runs, each paying pyro's per-step overhead.
Step size and mass matrix are then adapted to the product, which is part of what is
tested.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy import stats

from inference._common import SeedLike, as_rng
from inference.posterior import Posterior
from inference.problem import InverseProblem

Array = npt.NDArray[np.floating[Any]]
Method = Callable[[InverseProblem, np.random.Generator], Posterior]
Mapper = Callable[[Callable[[Any], Any], list[Any]], Iterable[Any]]


def _run_one(job: tuple[Method, InverseProblem, np.random.Generator]) -> Array:
    """One simulation's posterior draws (module level, so that it pickles)."""
    method, problem, rng = job
    return method(problem, rng).draws


@dataclass(frozen=True)
class SBCResult:
    """Outcome of :func:`sbc`.

    Attributes
    ----------
    ranks : int array, shape (n_sims, n_params)
        Rank of the truth among the posterior draws, in ``0..n_rank_draws``.
    histogram : int array, shape (n_bins, n_params)
        Counts of ranks in ``n_bins`` equal-width bins.
    p_values : array, shape (n_params,)
        Chi-square test of uniformity of each histogram.
    coverage : dict of float to array (n_params,)
        Fraction of simulations whose truth fell inside the central band of each level.
    truths : array, shape (n_sims, n_params)
    n_rank_draws : int
    """

    ranks: npt.NDArray[np.int_]
    histogram: npt.NDArray[np.int_]
    p_values: Array
    coverage: dict[float, Array]
    truths: Array
    n_rank_draws: int

    @property
    def min_p_value(self) -> float:
        """Smallest per-parameter p-value."""
        return float(np.min(self.p_values))


def thinned(draws: Array, n: int) -> Array:
    """``n`` draws evenly spaced through the flattened chains (n, n_params)."""
    flat = draws.reshape(-1, draws.shape[-1])
    if flat.shape[0] < n:
        raise ValueError(
            f"need at least n_rank_draws={n} draws; the method gave {flat.shape[0]}"
        )
    idx = np.linspace(0, flat.shape[0] - 1, n).round().astype(int)
    return flat[idx]


def stack_problems(
    problem: InverseProblem, observations: npt.ArrayLike
) -> InverseProblem:
    """One problem made of ``S`` independent copies of ``problem`` with their own data.

    Parameters
    ----------
    problem : InverseProblem
    observations : array, shape (S, n_obs)

    Returns
    -------
    InverseProblem
        ``S * n_params`` parameters (copy ``s`` in columns ``s * n_params ...``) and
        ``S * n_obs`` observations; forward (numpy, torch and ``forward_vjp``),
        noise, prior, bounds and penalty are those of ``problem`` applied blockwise.
    """
    from scipy.linalg import block_diag

    obs = np.asarray(observations, dtype=float)
    n_copies, m = obs.shape
    p = problem.n_params

    def forward(x: Array) -> Array:
        y = problem.forward(np.asarray(x).reshape(-1, p))
        return np.asarray(y, dtype=float).reshape(x.shape[0], n_copies * m)

    torch_forward = None
    if problem.torch_forward is not None:
        inner = problem.torch_forward

        def torch_forward(x: Any) -> Any:
            return inner(x.reshape(-1, p)).reshape(x.shape[0], n_copies * m)

    forward_vjp = None
    if problem.forward_vjp is not None:
        inner_vjp = problem.forward_vjp

        def forward_vjp(x: Array) -> tuple[Array, Callable[[Array], Array]]:
            y, vjp = inner_vjp(np.asarray(x).reshape(-1, p))
            n = x.shape[0]

            def stacked_vjp(g: Array) -> Array:
                return np.asarray(vjp(np.asarray(g).reshape(-1, m))).reshape(n, -1)

            return np.asarray(y, dtype=float).reshape(n, n_copies * m), stacked_vjp

    log_penalty = None
    if problem.log_penalty is not None:
        pen = problem.log_penalty

        def log_penalty(x: Any) -> Any:
            return pen(x.reshape(-1, p)).reshape(x.shape[0], n_copies).sum(-1)

    def tile(value: object, n: int) -> object:
        if value is None:
            return None
        return np.tile(np.broadcast_to(np.asarray(value, dtype=float), (n,)), n_copies)

    noise_cov = problem.noise_cov
    prior_cov = problem.prior_cov
    return InverseProblem(
        forward=forward,
        observations=obs.reshape(-1),
        noise_std=tile(problem.noise_std, m),
        noise_cov=None if noise_cov is None else block_diag(*[noise_cov] * n_copies),
        prior_mean=tile(problem.prior_mean, p),
        prior_std=tile(problem.prior_std, p),
        prior_cov=None if prior_cov is None else block_diag(*[prior_cov] * n_copies),
        lower=tile(problem.lower, p),
        upper=tile(problem.upper, p),
        torch_forward=torch_forward,
        forward_vjp=forward_vjp,
        log_penalty=log_penalty,
        transform=problem.transform,
    )


def sbc(
    problem: InverseProblem,
    method: Method,
    n_sims: int = 200,
    n_rank_draws: int = 99,
    n_bins: int = 10,
    levels: Sequence[float] = (0.5, 0.9),
    seed: SeedLike = None,
    *,
    stacked: bool = False,
    mapper: Mapper | None = None,
) -> SBCResult:
    """Run simulation-based calibration of ``method`` on ``problem``'s prior.

    Parameters
    ----------
    problem : InverseProblem
        Supplies the forward, noise and prior; its observations are replaced by each
        simulated data set (``dataclasses.replace``).
    method : callable
        ``method(problem, rng) -> Posterior``; ``rng`` is a Generator spawned per
        simulation. Draws should be roughly independent: thin MCMC output so that the
        ``n_rank_draws`` used are (they are taken evenly spaced over all draws).
    n_sims : int
        Number of simulated data sets.
    n_rank_draws : int
        Draws used for each rank, so ranks take ``n_rank_draws + 1`` values.
    n_bins : int
        Histogram bins; must divide ``n_rank_draws + 1``.
    levels : sequence of float
        Central band levels whose coverage is reported (bands from all draws).
    seed : int, Generator or None
    stacked : bool
        Run the method once on :func:`stack_problems` of all simulations.
    mapper : callable, optional
        ``mapper(fn, items) -> iterable of results in the order of items``, the
        way the simulations are run (default: the built-in ``map``, one after
        the other). Pass an engine's map, e.g. ``bayes_ccr.fleet``'s
        ``make_engine("local").map``, to spread them over processes or a
        cluster; ``fn`` and each item (problem, method, Generator) are then
        pickled. Each simulation has its own spawned Generator, so the result
        does not depend on the mapper. Not with ``stacked=True`` (one run).

    Returns
    -------
    SBCResult
    """
    if stacked and mapper is not None:
        raise ValueError("stacked=True runs the method once: there is nothing to map")
    if (n_rank_draws + 1) % n_bins:
        raise ValueError(
            f"n_bins={n_bins} must divide n_rank_draws + 1 = {n_rank_draws + 1}"
        )
    rng, _ = as_rng(seed)
    truths = problem.sample_prior(n_sims, rng)
    noise = problem.sample_noise(n_sims, rng)
    data = problem.evaluate(truths) + noise
    ranks = np.empty((n_sims, problem.n_params), dtype=int)
    covered = {
        float(lv): np.zeros((n_sims, problem.n_params), dtype=bool) for lv in levels
    }
    if stacked:
        post = method(stack_problems(problem, data), rng.spawn(1)[0])
        blocks = post.draws.reshape(
            post.n_chains, post.n_draws, n_sims, problem.n_params
        )
        per_sim = [blocks[:, :, i] for i in range(n_sims)]
    else:
        child_seeds = rng.spawn(n_sims)
        jobs = [
            (method, dataclasses.replace(problem, observations=data[i]), child_seeds[i])
            for i in range(n_sims)
        ]
        per_sim = list((map if mapper is None else mapper)(_run_one, jobs))
        if len(per_sim) != n_sims:
            raise ValueError(
                f"mapper returned {len(per_sim)} results for {n_sims} simulations"
            )
    for i, draws_i in enumerate(per_sim):
        ranks[i] = np.sum(thinned(draws_i, n_rank_draws) < truths[i], axis=0)
        flat = draws_i.reshape(-1, problem.n_params)
        for level in covered:
            lo, hi = np.quantile(flat, [(1 - level) / 2, (1 + level) / 2], axis=0)
            covered[level][i] = (lo <= truths[i]) & (truths[i] <= hi)
    width = (n_rank_draws + 1) // n_bins
    hist = np.stack(
        [
            np.bincount(ranks[:, j] // width, minlength=n_bins)
            for j in range(problem.n_params)
        ],
        axis=1,
    )
    p_values = np.array(
        [stats.chisquare(hist[:, j]).pvalue for j in range(problem.n_params)]
    )
    return SBCResult(
        ranks=ranks,
        histogram=hist,
        p_values=p_values,
        coverage={lv: c.mean(0) for lv, c in covered.items()},
        truths=truths,
        n_rank_draws=n_rank_draws,
    )
