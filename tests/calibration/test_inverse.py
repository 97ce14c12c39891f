"""Inverse calibration: SBC of LM-IES, ES-MDA, NUTS and random-walk MCMC on control problems.

The forward model is a BayesianCCR (one degree-1 polynomial expert, softmax
gate, so it has a torch path for NUTS) fitted as a DynamicModel on 4 days of
emulator data; the control problem plans the heat-pump power over a short
horizon (uniform prior on [0, 1.5] kW per block).  SBC (Talts et al. 2018)
draws a control truth from the prior, simulates the pseudo-observations
(tracking, band and energy residuals) with their noise, runs the method and
ranks the truth among the posterior draws; the coverage of the posterior's
central control bands is the fraction of truths inside them.

Three sizes:

- 2 parameters (horizon 4, blocking 2): all four methods, so one table
  compares them; the MCMC methods are affordable here (a NUTS gradient through
  the 4-step torch rollout costs ~6 ms, so NUTS runs once on the stacked
  product of its 30 simulations, see ``inference.sbc``).  Posteriors are far
  narrower than the prior (contraction reported), so passing SBC is not
  trivial.  A negative control (LM-IES's posterior shrunk to half its spread)
  must fail the same check.  Measured (seed 11): pooled 90 % band coverage
  ES-MDA 0.87, LM-IES 0.86 (100 simulations), random walk 0.91 (40), NUTS
  0.88 (30); the shrunk control 0.45 (rank p = 6e-12); posterior sd about
  0.23 of the prior's.
- 2 parameters (horizon 8, blocking 4), 100 members: the ensembles cover as a
  calibrated method would.
- 8 parameters (horizon 16, blocking 2), 50 members: the ensembles' known
  under-dispersion shows.  Measured (seed 7, 100 simulations): pooled 90 %
  band coverage 2-D ES-MDA 0.87, LM-IES 0.89; 8-D ES-MDA 0.83, LM-IES 0.83.
  The 8-D numbers are reported, not asserted to be 0.9.

Tolerances: the pooled 90 % coverage over 2 parameters is a mean of 2·n_sims
indicators, correlated at most fully within a simulation, so n_eff >= n_sims:
``coverage_tolerance(n_sims, 0.9, z)``, with z (and the rank tests' p-value
threshold) the Bonferroni threshold of all of a test's checks at a
family-wise false-alarm rate of 1e-3 (``tests.tolerance``).
"""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np
import pytest

from bayes_ccr.calibration import coverage_tolerance
from inference import Posterior, esmda, lm_ies, nuts, random_walk, sbc
from tests.seeds import seeded
from tests.tolerance import p_crit, z_crit

N_SIMS = 100


@pytest.fixture(scope="module")
def ccr_dynamic():  # type: ignore[no-untyped-def]
    from bayes_ccr.ccr import BayesianCCR
    from bayes_ccr.control import DynamicModel, default_spec
    from bayes_ccr.data.weather import load_weather
    from bayes_ccr.plant.generator import generate_dataset

    data = generate_dataset(
        load_weather("greensboro"), days=4, start="01-10", seed=seeded(3)
    )
    spec = default_spec()
    est = BayesianCCR(
        gate="softmax",
        expert="poly",
        n_clusters=1,
        random_state=seeded(0),
        expert_params={"degree": 1},
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = DynamicModel(est, spec).fit(data)
    return model, data


def _problem(ccr_dynamic, horizon: int, blocking: int):  # type: ignore[no-untyped-def]
    from bayes_ccr.control import ControlProblem, History

    model, data = ccr_dynamic
    spec = model.spec
    hist = History.from_frame(data.iloc[:200], spec)
    fc = data[list(spec.exogenous)].to_numpy()[200 : 200 + horizon]
    cp = ControlProblem(
        model=model,
        forecast=fc,
        setpoint=21.0,
        bounds=(0.0, 1.5),
        horizon=horizon,
        blocking=blocking,
        history=hist,
    )
    return cp.to_inverse_problem()


def _run(problem, n_members: int):  # type: ignore[no-untyped-def]
    methods = {
        "esmda": lambda p, rng: esmda(p, n_members=n_members, seed=rng),
        "lm_ies": lambda p, rng: lm_ies(p, n_members=n_members, seed=rng),
    }
    return {
        name: sbc(problem, fn, n_sims=N_SIMS, n_rank_draws=19, n_bins=5, seed=seeded(7))
        for name, fn in methods.items()
    }


def _report(label, results, capsys) -> dict:  # type: ignore[no-untyped-def]
    pooled = {}
    with capsys.disabled():
        print(f"\nSBC, {label}, {N_SIMS} simulations:")
        for name, res in results.items():
            pooled[name] = float(np.mean(res.coverage[0.9]))
            print(
                f"  {name:7s} 90% coverage per parameter "
                f"{res.coverage[0.9].round(2).tolist()} (pooled {pooled[name]:.3f}), "
                f"50% pooled {float(np.mean(res.coverage[0.5])):.3f}, "
                f"min rank p-value {res.min_p_value:.3g}"
            )
    return pooled


@pytest.mark.slow
def test_sbc_ensembles_on_a_two_block_control_problem(ccr_dynamic, capsys) -> None:  # type: ignore[no-untyped-def]
    """2 parameters, 100 members: the ensembles cover as a calibrated method would.

    The pooled 90 % coverage over 2 parameters is a mean of 200 indicators (two
    per simulation, correlated at most fully, so n_eff >= 100): tolerance
    z·sqrt(0.09/100) with z for 2 methods x (coverage + 2 rank tests).
    """
    problem = _problem(ccr_dynamic, horizon=8, blocking=4)
    assert problem.n_params == 2
    results = _run(problem, n_members=100)
    pooled = _report("2 parameters, 100 members", results, capsys)
    n_checks = 3 * len(results)
    tol = coverage_tolerance(N_SIMS, 0.9, z_crit(n_checks))
    for name, res in results.items():
        assert res.ranks.shape == (N_SIMS, 2)
        assert abs(pooled[name] - 0.9) <= tol, name
        assert res.min_p_value > p_crit(n_checks)


@pytest.mark.slow
def test_sbc_ensemble_under_dispersion_is_measured(ccr_dynamic, capsys) -> None:  # type: ignore[no-untyped-def]
    """8 parameters, 50 members: coverage measured and reported.

    Asserted only the direction known from theory (ensemble smoothers collapse
    their spread with few members per parameter, Evensen 2009): no method
    over-covers beyond the binomial tolerance of 0.9.
    """
    problem = _problem(ccr_dynamic, horizon=16, blocking=2)
    assert problem.n_params == 8
    results = _run(problem, n_members=50)
    pooled = _report("8 parameters, 50 members", results, capsys)
    for name, res in results.items():
        assert res.ranks.shape == (N_SIMS, 8)
        tol = coverage_tolerance(N_SIMS, 0.9, z_crit(len(results)))
        assert pooled[name] <= 0.9 + tol, name


# ------------------------------------------ all four methods, 2 parameters
TINY_SIMS = {"esmda": 100, "lm_ies": 100, "random_walk": 40, "nuts": 30}


def _recording(fn, sds):  # type: ignore[no-untyped-def]
    """Wrap a method so the posterior sd of every run is kept (contraction)."""

    def run(p, rng):  # type: ignore[no-untyped-def]
        post = fn(p, rng)
        flat = post.draws.reshape(-1, post.draws.shape[-1])
        sds.append(flat.std(axis=0))
        return post

    return run


def _kept(fn, kept):  # type: ignore[no-untyped-def]
    """Wrap a method so that each posterior is kept, in simulation order."""

    def run(p, rng):  # type: ignore[no-untyped-def]
        post = fn(p, rng)
        kept.append(post)
        return post

    return run


def _shrunk(kept):  # type: ignore[no-untyped-def]
    """The negative control: the kept LM-IES posteriors of the same simulations
    (same seed, so the same truths and data) shrunk to half their spread, at
    no second LM-IES run."""
    posts = iter(kept)

    def run(p, rng):  # type: ignore[no-untyped-def]
        post = next(posts)
        np.testing.assert_array_equal(post.observations, p.d)  # the same data
        m = post.draws.mean(axis=(0, 1))
        return Posterior(
            draws=m + 0.5 * (post.draws - m), method="overconfident", kind="ensemble"
        )

    return run


@pytest.mark.slow
def test_sbc_all_four_methods_on_a_tiny_control_problem(ccr_dynamic, capsys) -> None:  # type: ignore[no-untyped-def]
    problem = _problem(ccr_dynamic, horizon=4, blocking=2)
    assert problem.n_params == 2
    assert problem.torch_forward is not None
    prior_sd = 1.5 / np.sqrt(12.0)
    lm_posts: list = []
    methods = {
        "esmda": (lambda p, rng: esmda(p, n_members=100, seed=rng), False),
        "lm_ies": (
            _kept(lambda p, rng: lm_ies(p, n_members=100, seed=rng), lm_posts),
            False,
        ),
        "random_walk": (
            lambda p, rng: random_walk(
                p, n_chains=16, n_draws=50, n_warmup=400, seed=rng
            ),
            False,
        ),
        "nuts": (
            lambda p, rng: nuts(p, n_chains=1, n_draws=50, n_warmup=100, seed=rng),
            True,
        ),
        "shrunk lm_ies (negative control)": (_shrunk(lm_posts), False),
    }
    rows = {}
    for name, (fn, stacked) in methods.items():
        sds: list = []
        n_sims = TINY_SIMS.get(name, 100)
        res = sbc(
            problem,
            _recording(fn, sds),
            n_sims=n_sims,
            n_rank_draws=19,
            n_bins=5,
            seed=seeded(11),
            stacked=stacked,
        )
        sd = np.concatenate([np.ravel(v) for v in sds])
        rows[name] = (n_sims, res, float(np.mean(sd)) / prior_sd)
    # Four methods, each a coverage and two rank tests (the control reuses them).
    n_checks = 3 * 4
    z, p_min = z_crit(n_checks), p_crit(n_checks)
    lines = []
    for name, (n_sims, res, contraction) in rows.items():
        pooled = {lv: float(np.mean(res.coverage[lv])) for lv in (0.5, 0.9)}
        lines.append(
            f"| {name} | {n_sims} | {pooled[0.5]:.3f} | {pooled[0.9]:.3f} | "
            f"±{coverage_tolerance(n_sims, 0.9, z):.3f} | {res.min_p_value:.3g} | "
            f"{contraction:.3f} |"
        )
    with capsys.disabled():
        print(
            "\nSBC on a 2-parameter control problem (horizon 4, blocking 2):\n"
            "| method | sims | 50 % band coverage | 90 % band coverage | tolerance "
            "| min rank p | posterior sd / prior sd |\n"
            "| --- | --- | --- | --- | --- | --- | --- |\n" + "\n".join(lines)
        )
    for name, (n_sims, res, contraction) in rows.items():
        pooled = float(np.mean(res.coverage[0.9]))
        ok = (
            abs(pooled - 0.9) <= coverage_tolerance(n_sims, 0.9, z)
            and res.min_p_value > p_min
        )
        assert contraction < 0.5, name  # the data inform the controls
        if name.startswith("shrunk"):
            assert not ok, "the overconfident control must fail"
        else:
            assert ok, (name, pooled, res.min_p_value)


# ---------------------------------------- ChEES-HMC, 2 and 8 parameters
@pytest.mark.slow
@pytest.mark.parametrize(
    ("horizon", "blocking", "n_chains", "transform", "walls"),
    [
        (4, 2, 8, "logit", "auto"),
        (16, 2, 4, "logit", "auto"),
        (16, 2, 4, "probit", "auto"),
        (16, 2, 4, "probit", "reflect"),
    ],
    ids=["2p", "8p", "8p-probit", "8p-reflect"],
)
def test_sbc_chees_on_control_problems(  # type: ignore[no-untyped-def]
    ccr_dynamic, capsys, horizon, blocking, n_chains, transform, walls
) -> None:
    """ChEES-HMC (``inference.chees``) on the 2- and 8-parameter problems above,
    on the logit and (8 parameters) on the probit map that ``plan`` uses, with
    its default ``walls="auto"`` (controls away from their bounds reflected at
    the walls, the others mapped) and with every control reflected.

    One run on the stacked product of 30 simulations (60 or 240 parameters,
    all chains in lock-step; a torch gradient through the rollouts of all of
    them costs ~20 or ~40 ms). Where the ensembles under-cover (8 parameters)
    an MCMC method must not: pooled 50 % and 90 % band coverage (means of
    30·n_params indicators, n_eff >= 30) within z·sqrt(l (1 - l) / 30), every
    rank p-value above 1e-3 / n_checks, z the Bonferroni threshold of the
    test's n_checks = 2 + n_params checks at a family-wise rate of 1e-3.
    Measured (seed 11, torch gradients): 2 parameters, 90 % coverage 0.92,
    50 % 0.53; 8 parameters 0.89 and 0.49 (0.88 and 0.48 with the numpy
    adjoint; 8-parameter ensembles 0.83); on the probit, base seeds 0-2, 0.83-0.89
    and 0.47-0.55. Negative control: the same draws
    shrunk to half their spread per simulation fail the same checks (8
    parameters: 0.53 and 0.23).
    """
    from scipy import stats

    from inference import chees
    from tests.seeds import seeded

    problem = dataclasses.replace(
        _problem(ccr_dynamic, horizon=horizon, blocking=blocking), transform=transform
    )
    n_sims, p = 30, problem.n_params
    kept: dict[bytes, Posterior] = {}

    def method(pb, rng):  # type: ignore[no-untyped-def]
        key = pb.d.tobytes()
        if key not in kept:
            kept[key] = chees(
                pb, n_chains=n_chains, n_draws=50, n_warmup=150, seed=rng, walls=walls
            )
        return kept[key]

    def shrunk(pb, rng):  # type: ignore[no-untyped-def]
        post = method(pb, rng)
        blocks = post.draws.reshape(post.n_chains, post.n_draws, n_sims, p)
        centre = blocks.mean(axis=(0, 1))
        draws = centre + 0.5 * (blocks - centre)
        return Posterior(draws=draws.reshape(post.draws.shape), method="shrunk")

    kw = {"n_sims": n_sims, "n_rank_draws": 19, "n_bins": 5, "stacked": True}
    n_checks = 2 + p
    z = float(stats.norm.ppf(1 - 1e-3 / (2 * n_checks)))
    rows = {}
    for name, fn in (("chees", method), ("shrunk chees", shrunk)):
        res = sbc(problem, fn, seed=seeded(11), **kw)
        cov = {lv: float(np.mean(res.coverage[lv])) for lv in (0.5, 0.9)}
        ok = all(
            abs(cov[lv] - lv) <= coverage_tolerance(n_sims, lv, z) for lv in cov
        ) and bool(res.min_p_value > 1e-3 / n_checks)
        rows[name] = (cov, res.min_p_value, ok)
    with capsys.disabled():
        print(
            f"\nSBC of ChEES, {p} parameters ({transform}, walls {walls}), "
            f"{n_sims} stacked simulations, "
            f"{np.mean([len(k.info['reflected']) for k in kept.values()]):.0f} of "
            f"{n_sims * p} coordinates reflected:"
        )
        for name, (cov, p_min, ok) in rows.items():
            print(
                f"  {name:12s} 50 % coverage {cov[0.5]:.3f}, 90 % {cov[0.9]:.3f} "
                f"(tolerance ±{coverage_tolerance(n_sims, 0.9, z):.3f}), "
                f"min rank p {p_min:.3g}, passes {ok}"
            )
    assert rows["chees"][2], rows["chees"]
    assert not rows["shrunk chees"][2]
