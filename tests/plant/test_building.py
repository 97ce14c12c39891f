"""RC building: exact discretisation, steady state, time constants, energy balance."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from bayes_ccr.plant.building import RCBuilding

B = RCBuilding()
# Documented time constants (h): eigenvalues of A, and Bacher & Madsen's Ce·Rea.
DOCUMENTED_TAU = np.array([0.0102, 0.105, 0.788, 19.34])


def test_time_constants_match_documented():
    np.testing.assert_allclose(B.time_constants(), DOCUMENTED_TAU, rtol=5e-3)
    assert B.ce * B.rea == pytest.approx(14.54, abs=0.01)
    assert B.ua == pytest.approx(1 / 5.277, rel=1e-6)


def test_steady_state_equals_analytic_rc_solution():
    """At equilibrium all heat Q = Φh + Aw·G + Φint leaves through Rie then Rea.

    So Te = Ta + Q·Rea, Ti = Ts = Ta + Q·(Rea + Rie), Th = Ti + Φh·Rih.
    """
    ta, g, qh, qint = -3.0, 0.2, 4.0, 0.3
    q = qh + B.window_area * g + qint
    te = ta + q * B.rea
    ti = ta + q * (B.rea + B.rie)
    want = np.array([ti, te, ti + qh * B.rih, ti])
    u = np.array([ta, g, qh, qint])
    np.testing.assert_allclose(B.steady_state(u), want, rtol=1e-12)
    # The discrete map converges to the same point: 500 h is 26 slowest time constants.
    m = B.discretize(0.25)
    x = np.full(4, 20.0)
    for _ in range(2000):
        x = m.ad @ x + m.bd @ u
    np.testing.assert_allclose(x, want, atol=1e-9)


@pytest.mark.parametrize("dt", [0.25, 1.0 / 12, 1.0])
def test_discrete_step_equals_fine_reference(dt):
    rng = np.random.default_rng(11)
    x0 = rng.uniform(10, 25, 4)
    u = np.array([rng.uniform(-10, 10), rng.uniform(0, 0.8), rng.uniform(0, 8), 0.3])
    a, b = B.a, B.b
    sol = solve_ivp(
        lambda t, x: a @ x + b @ u, (0, dt), x0, method="Radau", rtol=1e-12, atol=1e-12
    )
    m = B.discretize(dt)
    # Radau at rtol 1e-12 on temperatures of order 20 °C: agreement to 1e-9 K.
    np.testing.assert_allclose(m.ad @ x0 + m.bd @ u, sol.y[:, -1], atol=1e-9)


def test_step_response_slowest_time_constant():
    """After the fast modes decay, Ts approaches steady state as exp(-t/τ_slow)."""
    dt = 0.25
    m = B.discretize(dt)
    u0 = np.array([0.0, 0.0, 2.0, 0.0])
    u1 = np.array([0.0, 0.0, 3.0, 0.0])
    x = B.steady_state(u0)
    x_end = B.steady_state(u1)
    ts = []
    for _ in range(int(60 / dt)):
        x = m.ad @ x + m.bd @ u1
        ts.append(x[3])
    gap = x_end[3] - np.array(ts)
    t = dt * np.arange(1, len(ts) + 1)
    sel = (t >= 10) & (t <= 40)  # the 0.79 h mode is below e^-12 of its start here
    slope = np.polyfit(t[sel], np.log(gap[sel]), 1)[0]
    assert -1 / slope == pytest.approx(B.time_constants()[-1], rel=1e-6)
    assert -1 / slope == pytest.approx(19.34, rel=5e-3)


def test_energy_balance_closes_exactly():
    """Σ heat in = Σ C ΔT + ∫ (Te - Ta)/Rea dt over a run with changing inputs."""
    rng = np.random.default_rng(3)
    dt = 0.25
    m = B.discretize(dt)
    x = np.array([20.0, 15.0, 22.0, 20.0])
    x_start = x.copy()
    heat_in = 0.0
    loss = 0.0
    for _ in range(960):
        u = np.array(
            [rng.uniform(-15, 15), rng.uniform(0, 0.9), rng.uniform(0, 10), 0.4]
        )
        te_int = m.int_x[1] @ x + m.int_u[1] @ u  # ∫ Te dt over the step (K·h)
        loss += (te_int - u[0] * dt) / B.rea
        heat_in += (u[2] + B.window_area * u[1] + u[3]) * dt
        x = m.ad @ x + m.bd @ u
    storage = float(B.capacities @ (x - x_start))
    scale = heat_in
    assert abs(heat_in - storage - loss) < 1e-10 * scale


def test_integral_map_matches_quadrature():
    dt = 0.5
    m = B.discretize(dt)
    x0 = np.array([21.0, 12.0, 26.0, 20.5])
    u = np.array([-5.0, 0.3, 5.0, 0.2])
    a, b = B.a, B.b
    sol = solve_ivp(
        lambda t, z: np.concatenate([a @ z[:4] + b @ u, z[:4]]),
        (0, dt),
        np.concatenate([x0, np.zeros(4)]),
        method="Radau",
        rtol=1e-12,
        atol=1e-12,
    )
    np.testing.assert_allclose(m.int_x @ x0 + m.int_u @ u, sol.y[4:, -1], atol=1e-9)


def test_discretisation_is_cached():
    assert B.discretize(0.25) is B.discretize(0.25)
    assert RCBuilding(ci=0.1).discretize(0.25) is not B.discretize(0.25)


@pytest.mark.parametrize(
    ("name", "value"),
    [("ci", 0.0), ("rea", -1.0), ("window_area", -1.0), ("ce", float("nan"))],
)
def test_bad_parameters(name, value):
    with pytest.raises(ValueError, match=name):
        RCBuilding(**{name: value})


@pytest.mark.parametrize("dt", [0.0, -0.25, float("inf")])
def test_bad_step(dt):
    with pytest.raises(ValueError, match="dt_hours"):
        B.discretize(dt)


def test_bad_input_vector():
    with pytest.raises(ValueError, match="4 finite inputs"):
        B.steady_state(np.array([1.0, np.nan, 0.0, 0.0]))
