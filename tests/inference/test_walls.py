"""Reflection at the walls of the box (inference.walls) and ChEES with it.

The posterior of the moment checks is a product of truncated normals (identity
forward, uniform prior on a box), so its means and sds are exact
(``scipy.stats.truncnorm``): one coordinate far from its walls, one whose mass
lies against a wall, one cut by a wall at 1.25 sds. Tolerances are the draws'
own Monte Carlo errors (``inference.testing.moment_check``). Negative
controls: the same draws shrunk, the untruncated Gaussian's moments, and a drift
that stops at a wall instead of reflecting (not volume-preserving) must fail.
"""

from __future__ import annotations

import importlib

import numpy as np
import pytest
from scipy import stats

import inference.hmc as hmc
from inference import InverseProblem, chees
from inference.hmc import Metric
from inference.potential import log_density_and_grad
from inference.testing import moment_check
from inference.walls import (
    PIN_SD,
    Walls,
    change_coordinates,
    choose_walls,
    reflect_drift,
)
from tests.seeds import seeded

D = np.array([1.5, -0.2, 0.5])  # data = posterior centre before truncation
SD = np.array([0.4, 0.3, 0.4])
LO = np.zeros(3)
HI = np.array([3.0, 3.0, 2.0])


def _box_problem(**overrides):  # type: ignore[no-untyped-def]
    def vjp(x: np.ndarray):  # type: ignore[no-untyped-def]
        return x.copy(), lambda c: np.asarray(c, dtype=float)

    args = {
        "forward": lambda x: x,
        "forward_vjp": vjp,
        "observations": D,
        "noise_std": SD,
        "lower": LO,
        "upper": HI,
        "transform": "probit",
    }
    args.update(overrides)
    return InverseProblem(**args)


def _truncnorm_moments() -> tuple[np.ndarray, np.ndarray]:
    a, b = (LO - D) / SD, (HI - D) / SD
    dist = stats.truncnorm(a, b, loc=D, scale=SD)
    return dist.mean(), dist.std()


def _shrunk(draws: np.ndarray, factor: float = 0.85) -> np.ndarray:
    centre = draws.mean(axis=(0, 1))
    return centre + factor * (draws - centre)


def _run(walls: str, seed: int):  # type: ignore[no-untyped-def]
    return chees(
        _box_problem(), n_chains=16, n_draws=300, n_warmup=150, seed=seed, walls=walls
    )


# --------------------------------------------------------------- the drift
def _dense_metric(rng: np.random.Generator) -> Metric:
    a = rng.normal(size=(3, 3))
    return Metric.from_cov(a @ a.T + 0.5 * np.eye(3))


def test_reflect_drift_is_reversible_and_keeps_the_kinetic_energy() -> None:
    rng = np.random.default_rng(seeded(0))
    metric = _dense_metric(rng)
    walls = Walls(
        np.array([True, True, False]), np.r_[LO[:2], -np.inf], np.r_[HI[:2], np.inf]
    )
    w0 = np.column_stack(
        [rng.uniform(0.1, 2.9, 64), rng.uniform(0.1, 2.9, 64), rng.normal(size=64)]
    )
    p0 = metric.sample_momentum(rng, 64)
    w1, p1 = reflect_drift(w0, p0, 2.0, metric, walls)
    # Long enough that most chains hit a wall (their momentum changed) ...
    assert np.mean(np.any(p1 != p0, axis=1)) > 0.5
    assert np.all((w1[:, :2] >= LO[:2]) & (w1[:, :2] <= HI[:2]))
    # ... yet the map is an involution with the momentum flipped, and |p|_Σ stays.
    kinetic = lambda p: np.sum(p * metric.velocity(p), axis=1)  # noqa: E731
    np.testing.assert_allclose(kinetic(p1), kinetic(p0), rtol=1e-11)
    w2, p2 = reflect_drift(w1, -p1, 2.0, metric, walls)
    np.testing.assert_allclose(w2, w0, atol=1e-9)
    np.testing.assert_allclose(-p2, p0, atol=1e-9)
    # Without walls it is the plain drift.
    free = Walls(np.zeros(3, bool), np.full(3, -np.inf), np.full(3, np.inf))
    w3, p3 = reflect_drift(w0, p0, 0.3, metric, free)
    np.testing.assert_allclose(w3, w0 + 0.3 * metric.velocity(p0), atol=1e-14)
    np.testing.assert_array_equal(p3, p0)


# ---------------------------------------------------------- the potential
def test_potential_with_bounded_coordinates() -> None:
    pb = _box_problem()
    rng = np.random.default_rng(seeded(1))
    mask = np.array([True, False, True])
    w = np.column_stack(
        [rng.uniform(0, 3, 5), rng.normal(size=5), rng.uniform(0, 2, 5)]
    )
    w[0, 0] = 0.0  # exactly on a wall
    lp, grad, bad = log_density_and_grad(pb, w, mask)
    assert not bad.any()
    x = w.copy()
    x[:, 1] = pb.to_bounded(w)[:, 1]
    # log p(x | d) in the bounded space plus the probit's log-Jacobian of coordinate 1
    jac = np.log(HI[1] - LO[1]) + stats.norm.logpdf(w[:, 1])
    expect = pb.log_posterior(x) + jac
    np.testing.assert_allclose(lp - lp[0], expect - expect[0], atol=1e-10)
    h = 1e-6
    for i in range(3):
        e = np.zeros(3)
        e[i] = h
        inside = w[1:]  # central differences need room on both sides
        up = log_density_and_grad(pb, inside + e, mask)[0]
        down = log_density_and_grad(pb, inside - e, mask)[0]
        np.testing.assert_allclose(
            grad[1:, i], (up - down) / (2 * h), rtol=1e-5, atol=1e-6
        )
    # No mask: the free-space route as before.
    z = pb.to_free(x)
    np.testing.assert_allclose(
        log_density_and_grad(pb, z)[0],
        log_density_and_grad(pb, z, np.zeros(3, bool))[0],
    )
    with pytest.raises(ValueError, match="bounded must have shape"):
        log_density_and_grad(pb, w, np.ones(2, bool))
    torch_only = _box_problem(forward_vjp=None, torch_forward=lambda x: x)
    with pytest.raises(ValueError, match="forward_vjp"):
        log_density_and_grad(torch_only, w, mask)


# ------------------------------------------------------ choosing the walls
def test_choose_walls_by_mode() -> None:
    pb = _box_problem(
        lower=[0.0, 0.0, -np.inf, 0.0],
        upper=[3.0, 3.0, 1.0, 3.0],
        observations=np.r_[D, 1.0],
        noise_std=np.r_[SD, 1.0],
        prior_mean=np.zeros(4),  # coordinate 2 has one bound: a proper prior
        prior_std=10.0,
    )
    rng = np.random.default_rng(seeded(2))

    def ensemble(room: float) -> tuple[np.ndarray, np.ndarray]:
        # Bounded-space ensemble: coordinate 0 central, 1 pinned at 0 (a
        # half-normal: mean / sd = 1.32), 2 with one bound only, 3 at exactly
        # ``room`` sds from its lower wall (a standardised uniform: it stays
        # inside the box, so no clipping moves its mean or sd).
        u = rng.uniform(size=400)
        u = (u - u.mean()) / u.std()
        x = np.column_stack(
            [
                rng.normal(1.5, 0.3, 400),
                np.abs(rng.normal(0.0, 0.1, 400)) + 1e-4,
                rng.normal(0.0, 0.3, 400),
                1.0 + u / room,
            ]
        )
        lo, hi = pb.bounds
        x = np.clip(x, lo + 1e-6, np.minimum(hi - 1e-6, 1e9))
        return x, pb.to_free(x)

    # just below the threshold, coordinate 3 keeps the transform
    low = choose_walls(pb, ensemble(0.95 * PIN_SD)[1], "auto")
    np.testing.assert_array_equal(low.reflected, [True, False, False, False])
    x, ens = ensemble(1.05 * PIN_SD)
    auto = choose_walls(pb, ens, "auto")
    np.testing.assert_array_equal(auto.reflected, [True, False, False, True])
    np.testing.assert_array_equal(auto.lo, [0.0, -np.inf, -np.inf, 0.0])
    assert not choose_walls(pb, ens, "transform").any
    np.testing.assert_array_equal(
        choose_walls(pb, ens, "reflect").reflected, [True, True, False, True]
    )
    # no spread: nothing to judge by
    assert not choose_walls(pb, np.repeat(ens[:1], 8, axis=0), "auto").any
    # the torch route cannot reflect
    assert not choose_walls(pb, ens, "auto", route="torch").any
    with pytest.raises(ValueError, match="forward_vjp"):
        choose_walls(pb, ens, "reflect", route="torch")
    with pytest.raises(ValueError, match="walls must be one of"):
        choose_walls(pb, ens, "mirror")
    # the round trip of the sampler's coordinates
    w = auto.to_sampler(pb, ens)
    np.testing.assert_allclose(w[:, 0], x[:, 0], rtol=1e-12)
    np.testing.assert_allclose(w[:, 1], ens[:, 1])
    np.testing.assert_allclose(auto.to_bounded(pb, w), x, rtol=1e-9, atol=1e-12)


# ------------------------------------------------------------- ChEES
@pytest.mark.parametrize("walls", ["reflect", "auto"])
def test_chees_with_walls_recovers_truncated_normals(walls: str) -> None:
    post = _run(walls, seeded(3))
    mean, sd = _truncnorm_moments()
    check = moment_check(post.draws, mean, sd)
    # Not sticky: over base seeds 0-11 the smallest bulk ESS was 1,615-3,435
    # of the 4,800 draws; a fifth of them is the floor.
    assert check.ess_bulk.min() > 0.2 * post.draws.shape[0] * post.draws.shape[1]
    assert check.ok, (check.z_mean, check.z_sd, check.z_crit)
    assert not moment_check(_shrunk(post.draws), mean, sd).ok
    assert not moment_check(post.draws, D, SD).ok  # the untruncated Gaussian
    assert np.all((post.draws >= LO) & (post.draws <= HI))
    assert post.info["walls"] == walls
    if walls == "reflect":
        assert post.info["reflected"] == [0, 1, 2]
    else:  # the central coordinate reflects (the rule: test_choose_walls_by_mode)
        assert 0 in post.info["reflected"]


def _narrow_start(walls: str = "auto", **sizes: int):  # type: ignore[no-untyped-def]
    """ChEES from a start far narrower than the posterior: sd 0.01 around an
    interior point, which puts the pinned coordinate 1 a hundred sds from its
    wall."""
    rng = np.random.default_rng(seeded(4))
    init = np.array([1.5, 1.0, 0.5]) + 0.01 * rng.standard_normal((16, 3))
    kw = {"n_draws": 300, "n_warmup": 150, **sizes}
    return chees(
        _box_problem(), n_chains=16, seed=seeded(5), init=init, walls=walls, **kw
    )


def test_auto_walls_are_chosen_again_from_the_chains() -> None:
    """The narrow start reflects every coordinate. The chains' pooled states at
    the first metric window show coordinate 1's mass against its wall (mean
    about 1.3 sds from it), so it is mapped from then on, and the draws keep
    the exact moments."""
    post = _narrow_start()
    assert post.info["reflected_start"] == [0, 1, 2]
    assert 0 in post.info["reflected"]
    assert 1 not in post.info["reflected"]
    assert post.info["wall_changes"] >= 1
    mean, sd = _truncnorm_moments()
    check = moment_check(post.draws, mean, sd)
    assert check.ok, (check.z_mean, check.z_sd, check.z_crit)
    assert not moment_check(_shrunk(post.draws), mean, sd).ok
    # Without "auto" nothing is chosen again.
    fixed = _narrow_start("reflect", n_draws=20, n_warmup=40)
    assert fixed.info["reflected"] == [0, 1, 2]
    assert fixed.info["wall_changes"] == 0


def test_a_new_wall_choice_that_breaks_the_density_is_not_taken(monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """Where the chains' states are not finite in the new coordinates, the
    sampler keeps the old ones (and still samples the right moments)."""
    # the module: ``inference.chees`` itself names the function
    chees_module = importlib.import_module("inference.chees")

    def broken(problem, w, old, new):  # type: ignore[no-untyped-def]
        out = np.array(w, dtype=float)
        out[0] = np.nan
        return out

    monkeypatch.setattr(chees_module, "change_coordinates", broken)
    post = _narrow_start()
    assert post.info["wall_changes"] == 0
    assert post.info["reflected"] == post.info["reflected_start"] == [0, 1, 2]
    mean, sd = _truncnorm_moments()
    assert moment_check(post.draws, mean, sd).ok


def test_change_coordinates_keeps_the_point() -> None:
    pb = _box_problem()
    rng = np.random.default_rng(seeded(6))
    old = choose_walls(pb, pb.to_free(np.full((4, 3), 1.0)), "reflect")
    new = Walls(
        np.array([True, False, False]),
        np.r_[LO[0], -np.inf, -np.inf],
        np.r_[HI[0], np.inf, np.inf],
    )
    w = np.column_stack(
        [rng.uniform(0, 3, 6), rng.uniform(0, 3, 6), rng.uniform(0, 2, 6)]
    )
    w[0, 1] = 0.0  # on a wall: moved inside, so its free image is finite
    out = change_coordinates(pb, w, old, new)
    np.testing.assert_array_equal(out[:, 0], w[:, 0])  # unchanged coordinate
    assert np.all(np.isfinite(out))
    np.testing.assert_allclose(new.to_bounded(pb, out)[1:], w[1:], rtol=1e-12)
    np.testing.assert_allclose(new.to_bounded(pb, out)[0, 1], 3e-6, rtol=1e-9)
    back = change_coordinates(pb, out, new, old)
    np.testing.assert_allclose(back[1:], w[1:], rtol=1e-12)
    np.testing.assert_array_equal(change_coordinates(pb, w, old, old), w)


def test_a_drift_that_stops_at_the_wall_is_caught(monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """Negative control: clipping at the wall instead of reflecting."""

    def clip(w, mom, eps, metric, walls):  # type: ignore[no-untyped-def]
        return np.clip(w + eps * metric.velocity(mom), walls.lo, walls.hi), mom

    monkeypatch.setattr(hmc, "reflect_drift", clip)
    post = _run("reflect", seeded(3))
    mean, sd = _truncnorm_moments()
    assert not moment_check(post.draws, mean, sd).ok


def test_chees_walls_bad_input() -> None:
    pb = _box_problem()
    with pytest.raises(ValueError, match="walls must be one of"):
        chees(pb, n_chains=4, n_draws=5, n_warmup=5, walls="mirror")
    with pytest.raises(ValueError, match="init_cov"):
        chees(
            pb, n_chains=4, n_draws=5, n_warmup=5, walls="reflect", init_cov=np.ones(3)
        )
    torch_only = _box_problem(forward_vjp=None, torch_forward=lambda x: x)
    with pytest.raises(ValueError, match="forward_vjp"):
        chees(torch_only, n_chains=4, n_draws=5, n_warmup=5, walls="reflect")
