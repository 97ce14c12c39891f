"""Reflection at the walls of a box: HMC in the bounded space, coordinate by coordinate.

A gradient sampler can meet a parameter with two finite bounds in two ways. It
can map it to free space (the problem's ``transform``: logit or probit) and
sample there, or sample it where it lives and reflect the trajectory at the
walls (Neal 2011, "MCMC using Hamiltonian dynamics", section 5.5.1.5; Afshar &
Domke 2015, "Reflection, refraction, and Hamiltonian Monte Carlo"). Which
mixes better depends on where the posterior mass lies:

* mass away from the walls: in the bounded space the density is close to
  Gaussian, while the map skews it (the probit's ``phi(z)`` Jacobian adds a
  long tail towards the nearer wall). Measured on two 24 h control problems
  (``benchmarks/bench_sampler.py``): excess kurtosis 2-6 in free space;
* mass against a wall (a control pinned at ``P = 0``): in the bounded space the
  density falls away from the wall like an exponential, and reflected HMC mixed
  such coordinates at a third of the others' bulk ESS per gradient; the probit
  makes them nearly Gaussian.

``walls="auto"`` therefore reflects a two-sided coordinate when its starting
ensemble's mean lies at least :data:`PIN_SD` standard deviations from both walls
(a Gaussian there has about 5 % of its mass beyond the nearer wall) and keeps the
transform for the others. :func:`inference.chees` applies the rule again to the
chains' pooled states at the end of each metric window of its warm-up: a
starting ensemble narrower than the posterior (LM-IES is under-dispersed) puts
a pinned control more sds from its wall than it is, and reflected it mixes
slowly. The sampler's coordinates ``w`` are then mixed: ``w_i =
x_i`` (bounded) where reflected, ``w_i = z_i`` (free) elsewhere.

The reflection. With inverse mass matrix ``Σ`` the velocity is ``v = Σ p``; when
``w_i`` reaches a wall after time ``τ`` of a position update, the position moves
there, the momentum's ``i``-th component becomes ``p_i - 2 v_i / Σ_ii`` (so the
velocity's ``i``-th component flips sign and the kinetic energy ``½ pᵀΣp`` is
unchanged), and the rest of the update runs on from the wall. This map is
reversible and volume-preserving, so the Metropolis correction stays exact.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from inference import transforms

if TYPE_CHECKING:
    from inference.hmc import Metric
    from inference.problem import InverseProblem

Array = npt.NDArray[np.floating[Any]]
BoolArray = npt.NDArray[np.bool_]

__all__ = [
    "MODES",
    "PIN_SD",
    "Walls",
    "change_coordinates",
    "check_mode",
    "choose_walls",
    "inside",
    "reflect_drift",
]

#: How a sampler treats two-sided bounds.
MODES = ("auto", "reflect", "transform")
#: ``walls="auto"``: reflect where the ensemble's mean is this many sds from both walls.
PIN_SD = 1.6
#: Most reflections of one chain in one position update (then it stops at a wall).
_MAX_REFLECTIONS = 100


@dataclass(frozen=True)
class Walls:
    """Which coordinates are sampled in the bounded space, and their walls.

    ``lo``/``hi`` are the bounds of the reflected coordinates and ``-inf``/``inf``
    elsewhere, so a drift never stops at a coordinate that is mapped.
    """

    reflected: BoolArray
    lo: Array
    hi: Array

    @property
    def any(self) -> bool:
        return bool(np.any(self.reflected))

    def to_sampler(self, problem: InverseProblem, z: Array) -> Array:
        """Free-space ``z`` to the sampler's coordinates (bounded where reflected)."""
        if not self.any:
            return z
        w = np.array(z, dtype=float)
        w[..., self.reflected] = problem.to_bounded(z)[..., self.reflected]
        return w

    def to_bounded(self, problem: InverseProblem, w: Array) -> Array:
        """The sampler's coordinates to the bounded space."""
        x = problem.to_bounded(w)
        if self.any:
            r = self.reflected
            x[..., r] = np.clip(w[..., r], self.lo[r], self.hi[r])
        return x


def check_mode(walls: Any) -> str:
    """``walls`` if it names a mode of :data:`MODES`, else a ``ValueError``."""
    if not isinstance(walls, str) or walls not in MODES:
        raise ValueError(
            f"walls must be one of {', '.join(map(repr, MODES))}; got {walls!r}"
        )
    return walls


def choose_walls(
    problem: InverseProblem, ensemble: Array, mode: str, route: str = "vjp"
) -> Walls:
    """The coordinates to reflect, from a free-space ``ensemble`` (n, n_params).

    ``"transform"``: none; ``"reflect"``: every two-sided one; ``"auto"``: the
    two-sided ones whose ensemble mean (in the bounded space) lies at least
    :data:`PIN_SD` ensemble sds from both walls (none where the ensemble has no
    spread). Reflection needs the numpy
    adjoint (``route == "vjp"``): ``"auto"`` reflects nothing without it, and
    ``"reflect"`` raises.
    """
    check_mode(mode)
    lo, hi = problem.bounds
    two = problem._kind == transforms.TWO_SIDED
    if mode == "reflect" and route != "vjp":
        raise ValueError(
            "walls='reflect' needs the problem's forward_vjp (the numpy adjoint); "
            "this problem has only torch_forward: use walls='transform'"
        )
    if mode == "transform" or route != "vjp" or not np.any(two):
        reflected = np.zeros(problem.n_params, dtype=bool)
    elif mode == "reflect":
        reflected = two.copy()
    else:
        x = problem.to_bounded(ensemble)
        m, s = x.mean(0), x.std(0)
        with np.errstate(divide="ignore", invalid="ignore"):
            room = np.minimum(m - lo, hi - m) / s
        # No spread (every chain at one point, up to rounding): nothing to judge by.
        spread = s > 1e-9 * np.where(two, hi - lo, 1.0)
        reflected = two & spread & (room >= PIN_SD)
    return Walls(
        reflected,
        np.where(reflected, lo, -np.inf),
        np.where(reflected, hi, np.inf),
    )


def inside(problem: InverseProblem, x: Array) -> Array:
    """Points moved strictly inside the box, so that the free map stays finite."""
    lo, hi = problem.bounds
    span = np.where(np.isfinite(hi - lo), hi - lo, 1.0)
    return np.clip(x, lo + 1e-6 * span, hi - 1e-6 * span)


def change_coordinates(
    problem: InverseProblem, w: Array, old: Walls, new: Walls
) -> Array:
    """Points in ``old``'s sampler coordinates, written in ``new``'s.

    A coordinate whose treatment changes goes through the bounded space (moved
    :func:`inside` the box first, so a point on a wall gets a finite free
    image); the others are returned as they are.
    """
    moved = old.reflected != new.reflected
    out = np.array(w, dtype=float)
    if moved.any():
        x = inside(problem, old.to_bounded(problem, out))
        out[..., moved] = new.to_sampler(problem, problem.to_free(x))[..., moved]
    return out


def reflect_drift(
    w: Array, mom: Array, eps: float, metric: Metric, walls: Walls
) -> tuple[Array, Array]:
    """A position update of length ``eps``, reflecting at the walls.

    Returns the new positions and momenta (new arrays). Each chain runs to its
    first wall crossing, reflects there and goes on, until ``eps`` is used up.
    """
    w, mom = w.copy(), mom.copy()
    lo, hi = walls.lo, walls.hi
    var = metric.sd**2  # Σ_ii
    rows = np.arange(w.shape[0])
    left = np.full(w.shape[0], float(eps))
    for _ in range(_MAX_REFLECTIONS):
        v = metric.velocity(mom)
        with np.errstate(divide="ignore", invalid="ignore"):
            t_hit = np.where(v > 0, (hi - w) / v, np.where(v < 0, (lo - w) / v, np.inf))
        t_hit = np.maximum(t_hit, 0.0)  # a chain on a wall, moving out of the box
        j = np.argmin(t_hit, axis=1)
        t_first = t_hit[rows, j]
        hit = t_first < left
        step = np.where(hit, t_first, left)
        w += step[:, None] * v
        left -= step
        if not hit.any():
            break
        r, c = rows[hit], j[hit]
        w[r, c] = np.where(v[r, c] > 0, hi[c], lo[c])  # exactly on the wall
        mom[r, c] -= 2.0 * v[r, c] / var[c]
    return np.clip(w, lo, hi), mom
