"""plan() with the gradient methods: ChEES-HMC and Laplace beside NUTS.

The linear room of conftest.py has a torch path only (no lean form, so no numpy
adjoint): the gradient samplers then take torch autograd. Short runs: what is
checked here is the wiring (shapes, bounds, the gradient routes, the error for a
model with neither), not calibration, which tests/inference and
tests/calibration/test_inverse.py check.
"""

from __future__ import annotations

import numpy as np
import pytest

from bayes_ccr.control import plan
from tests.control.conftest import control_problem
from tests.seeds import seeded

SETPOINT = np.r_[np.full(8, 17.5), np.full(8, 21.0)]


def _problem(room, hist, forecast):  # type: ignore[no-untyped-def]
    return control_problem(
        room, hist, forecast, setpoint=SETPOINT, horizon=16, price=0.2
    )


@pytest.mark.parametrize(
    ("method", "settings"),
    [
        ("chees", {"n_chains": 16, "n_draws": 40, "n_warmup": 40}),
        ("laplace", {"n_draws": 200}),
    ],
)
def test_gradient_methods_plan(room, history, forecast, method, settings):  # type: ignore[no-untyped-def]
    cp = _problem(room, history, forecast)
    p = plan(cp, method, seed=seeded(1), n_predictive=50, **settings)
    assert p.method == method
    assert p.controls.shape[1:] == (16, 1)
    assert np.all((p.controls >= 0.0) & (p.controls <= 2.0))
    assert p.temperature.shape == (50, 16)
    assert p.posterior.std().min() > 0  # a distribution, not a point
    # The room is cold before the setpoint step: the plan heats more after it.
    q = p.control_quantiles()["0.5"][:, 0]
    assert q[8:].mean() > q[:4].mean()


def test_gradient_methods_need_a_gradient_route(make_room, history, forecast):  # type: ignore[no-untyped-def]
    room = make_room()
    room.supports_torch = False
    for method in ("chees", "laplace", "nuts"):
        with pytest.raises(ValueError, match=f"{method} needs gradients.*lm_ies"):
            plan(_problem(room, history, forecast), method)


def test_chees_plans_on_the_probit_unless_told(room, history, forecast):  # type: ignore[no-untyped-def]
    """``plan`` builds ChEES's problem with the probit map of the control box
    (planning.TRANSFORMS), the other methods with the logit; ``transform=``
    overrides it, and a map that does not exist is named."""
    cp = _problem(room, history, forecast)
    kw = {"n_chains": 8, "n_draws": 10, "n_warmup": 10, "n_predictive": 10}
    assert plan(cp, "chees", seed=seeded(2), **kw).posterior.info["transform"] == (
        "probit"
    )
    logit = plan(cp, "chees", seed=seeded(2), transform="logit", **kw)
    assert logit.posterior.info["transform"] == "logit"
    assert plan(cp, "lm_ies", seed=0, n_members=20).posterior.problem.transform == (
        "logit"
    )
    with pytest.raises(ValueError, match=r"transform must be one of.*'tanh'"):
        plan(cp, "chees", transform="tanh", **kw)


def test_chees_without_sizes_runs_the_plan_defaults(room, history, forecast):  # type: ignore[no-untyped-def]
    """plan(problem, "chees") given no chain or draw counts runs
    SAMPLER_DEFAULTS' 16 chains under the stop rule (at most 600 draws), as
    ``bayes-ccr control`` does; any size given leaves chees's own defaults."""
    from bayes_ccr.control.methods import SAMPLER_DEFAULTS

    cp = _problem(room, history, forecast)
    d = SAMPLER_DEFAULTS["chees"]
    post = plan(cp, "chees", seed=seeded(3), n_predictive=10).posterior
    assert post.n_draws <= d["n_draws"]
    assert post.draws.shape[0] == d["n_chains"]
    given = plan(cp, "chees", seed=seeded(3), n_draws=6, n_warmup=6, n_predictive=5)
    assert given.posterior.n_draws == 6
    assert given.posterior.draws.shape[0] != d["n_chains"]  # chees's own default
