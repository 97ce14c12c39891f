"""The control problem: bounds, price, comfort weight, guard, bad configurations."""

from __future__ import annotations

import numpy as np
import pytest

from bayes_ccr.control import ControlProblem, ControlWeights, plan
from tests.seeds import seeded

SETPOINT = np.r_[np.full(24, 17.5), np.full(72, 21.0)]


def make_problem(room, hist, forecast, **kw):
    args = {
        "model": room,
        "forecast": forecast,
        "setpoint": SETPOINT,
        "bounds": (0.0, 2.0),
        "horizon": 96,
        "blocking": 4,
        "history": hist,
        "price": 0.2,
    }
    args.update(kw)
    return ControlProblem(**args)


def test_forward_layout_and_torch_agree(room, history, forecast):
    import torch

    cp = make_problem(
        room, history, forecast, weights=ControlWeights(smoothness=0.5, guard=1.0)
    )
    rng = np.random.default_rng(0)
    theta = rng.uniform(0, 2, size=(3, cp.n_params))
    y = cp.forward(theta)
    layout = cp.residual_layout()
    assert y.shape == (3, layout["guard"].stop)
    assert cp.to_inverse_problem().n_obs == y.shape[1]
    yt = cp.torch_forward(torch.tensor(theta)).numpy()
    np.testing.assert_allclose(yt, y, atol=1e-5)
    # Energy residual squared over two is w·price·P·dt: the linear energy cost.
    half_sq = 0.5 * (y[:, layout["energy"]] ** 2).sum(axis=1)
    np.testing.assert_allclose(half_sq, cp.energy_cost(theta), rtol=1e-9)


@pytest.mark.parametrize("method", ["esmda", "lm_ies"])
def test_no_draw_leaves_bounds(room, history, forecast, method):
    cp = make_problem(room, history, forecast)
    p = plan(cp, method, seed=1, n_members=60)
    assert p.controls.min() >= 0.0
    assert p.controls.max() <= 2.0
    assert p.controls.shape[1:] == (96, 1)


def test_higher_price_lowers_planned_energy(room, history, forecast):
    # Lowering the room by δ K saves only a·δ of the heat per step (a = 0.02), so
    # the price must be high against comfort (σ = 1 K) before energy visibly drops.
    w = ControlWeights(comfort_std=1.0)
    cheap = make_problem(room, history, forecast, price=0.05, weights=w)
    dear = make_problem(room, history, forecast, price=200.0, weights=w)
    cheap = plan(cheap, "lm_ies", seed=2, n_members=80)
    dear = plan(dear, "lm_ies", seed=2, n_members=80)
    e_cheap = cheap.controls.sum(axis=(1, 2)).mean()
    e_dear = dear.controls.sum(axis=(1, 2)).mean()
    assert e_dear < 0.9 * e_cheap


def test_tighter_comfort_weight_narrows_temperature_intervals(room, history, forecast):
    loose = make_problem(
        room, history, forecast, weights=ControlWeights(comfort_std=2.0)
    )
    tight = make_problem(
        room, history, forecast, weights=ControlWeights(comfort_std=0.2)
    )
    pl = plan(loose, "lm_ies", seed=3, n_members=80)
    pt = plan(tight, "lm_ies", seed=3, n_members=80)
    dev_loose = np.abs(pl.temperature - SETPOINT).mean()
    dev_tight = np.abs(pt.temperature - SETPOINT).mean()
    assert dev_tight < dev_loose

    def width(p):
        q = p.temperature_quantiles()
        return q["0.95"] - q["0.05"]

    assert width(pt)[24:].mean() < width(pl)[24:].mean()


def test_tracking_beats_doing_nothing(room, history, forecast):
    cp = make_problem(room, history, forecast)
    p = plan(cp, "lm_ies", seed=4, n_members=100)
    med = p.temperature_quantiles()["0.5"]
    off = cp.forward(np.zeros((1, cp.n_params)))[0, :96]
    assert np.abs(med[30:] - 21.0).mean() < 0.5
    assert np.abs(off[30:] - 21.0).mean() > 3.0


def test_extrapolation_guard_keeps_inputs_in_training_range(
    make_room, history, forecast
):
    # Trained only up to 1 kW: without the guard the plan uses more.
    room = make_room(hi=np.array([15.0, 1.0, 1.0, 25.0]))
    free = make_problem(room, history, forecast, setpoint=np.full(96, 22.0))
    guarded = make_problem(
        room,
        history,
        forecast,
        setpoint=np.full(96, 22.0),
        weights=ControlWeights(guard=1e4),
    )
    pf = plan(free, "lm_ies", seed=5, n_members=80)
    pg = plan(guarded, "lm_ies", seed=5, n_members=80)
    assert np.median(pf.controls, axis=0).max() > 1.05
    assert np.median(pg.controls, axis=0).max() <= 1.05


def test_plan_json_content(room, history, forecast):
    p = plan(make_problem(room, history, forecast), "esmda", seed=0, n_members=40)
    d = p.to_dict()
    for key in ("0.05", "0.25", "0.5", "0.75", "0.95"):
        assert np.shape(d["control_bands"][key]) == (96, 1)
        assert np.shape(d["temperature_intervals"][key]) == (96,)
    assert d["bounds"] == [[0.0], [2.0]]
    assert d["n_forward_evals"] > 0
    assert d["method"] == "esmda"
    q = d["temperature_intervals"]
    assert np.all(np.asarray(q["0.05"]) <= np.asarray(q["0.95"]))


def test_same_seed_same_plan(room, history, forecast):
    cp = make_problem(room, history, forecast)
    a = plan(cp, "esmda", seed=7, n_members=30)
    b = plan(cp, "esmda", seed=7, n_members=30)
    np.testing.assert_array_equal(a.controls, b.controls)
    np.testing.assert_array_equal(a.temperature, b.temperature)


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"horizon": 200}, "longer than the forecast"),
        ({"bounds": (2.0, 1.0)}, "infeasible control bounds"),
        ({"bounds": (-1.0, 1.0)}, ">= 0"),
        ({"blocking": 5}, "does not divide the horizon"),
        ({"history": None}, "history is required"),
        ({"setpoint": np.zeros(10)}, "setpoint must be a scalar or cover"),
        ({"comfort_band": (1.0, 2.0)}, "below <= 0 <= above"),
        ({"price": np.nan}, "price contains NaN or inf"),
        ({"step": "soon"}, "not a time step"),
    ],
)
def test_bad_configurations(room, history, forecast, kw, match):
    with pytest.raises(ValueError, match=match):
        make_problem(room, history, forecast, **kw).to_inverse_problem()


def test_unknown_method(room, history, forecast):
    with pytest.raises(
        ValueError, match="unknown method 'magic'; choose one of lm_ies"
    ):
        plan(make_problem(room, history, forecast), "magic")


def test_gradient_method_needs_torch_path(make_room, history, forecast):
    room = make_room()
    room.supports_torch = False
    with pytest.raises(ValueError, match="nuts needs gradients"):
        plan(make_problem(room, history, forecast), "nuts")


def test_diverging_nominal_rollout_still_gives_a_problem(make_room, history, forecast):
    # An unstable model: the nominal rollout blows up, yet the problem is usable
    # (its model variance falls back to the largest finite one).
    cp = make_problem(make_room(a=-0.2), history, forecast)
    sd = cp.noise_std()
    assert np.all(np.isfinite(sd))
    assert np.all(sd > 0)
    cp.to_inverse_problem()


def test_negative_price_energy_residual_is_cost_plus_constant(room, history, forecast):
    """At a negative price the residual is sqrt(2 w |price| dt (P_max - P)): half
    its square is the energy cost plus a constant, so the posterior is unchanged."""
    price = 0.1 + 0.3 * np.sin(np.linspace(0.0, 4 * np.pi, 96))
    assert (price < 0).any()
    w = ControlWeights(energy=1.7)
    cp = make_problem(room, history, forecast, price=price, weights=w)
    theta = np.random.default_rng(seeded(3)).uniform(0, 2, size=(5, cp.n_params))
    y = cp.forward(theta)
    assert np.isfinite(y).all()
    e = y[:, cp.residual_layout()["energy"]]
    assert (e >= 0).all()
    half_sq = 0.5 * (e**2).sum(axis=1)
    const = -1.7 * (np.abs(price) * (price < 0)).sum() * 2.0 * cp.step_hours
    assert cp.energy_offset() == pytest.approx(const, rel=1e-12)
    np.testing.assert_allclose(
        half_sq + cp.energy_offset(), 1.7 * cp.energy_cost(theta), rtol=1e-9
    )
    # Negative control: the old residual sqrt(2 w price dt P) is not real here.
    with np.errstate(invalid="ignore"):
        old = np.sqrt(2 * 1.7 * price * cp.step_hours * cp.expand(theta)[..., 0])
    assert np.isnan(old).any()


def test_negative_price_mirrors_the_positive_posterior(make_room, history, forecast):
    """With comfort out of the way the energy posterior is exp(-w·price·P·dt)
    on [0, P_max]: a price of -c gives the mirror image P -> P_max - P of +c.
    Paid to consume, the plan runs the heat pump near full power."""
    room = make_room(b=0.05, c=0.03)  # full power all day stays plausible
    loose = {
        "weights": ControlWeights(comfort_std=100.0, energy=5.0),
        "comfort_band": (np.full(96, -50.0), np.full(96, 150.0)),
    }
    med = {}
    for sign in (1.0, -1.0):
        cp = make_problem(room, history, forecast, price=sign * 0.3, **loose)
        p = plan(cp, "lm_ies", seed=seeded(2), n_members=100)
        med[sign] = float(np.median(p.controls))
    assert med[1.0] < 0.8 < 1.2 < med[-1.0]
    assert abs(med[-1.0] - (2.0 - med[1.0])) < 0.3
