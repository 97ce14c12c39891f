"""CCR-MPC modes: re-planning interval (every step, every k steps, batch), the
fallback when a plan fails, which plans are kept, and the actuator's rule."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from bayes_ccr.control import MPCSettings
from bayes_ccr.control.mpc import CCRMPC
from bayes_ccr.plant import HeatPump, Scenario


def _constant_weather(origin, times, rng):
    return np.full((len(times), 1), 2.0)


class _Fixed:
    def __init__(self, u=0.5):
        self.u = u

    def make_step(self, y):
        return self.u


def _run(
    room,
    replan_every,
    n_steps=14,
    horizon=8,
    fallback=True,
    keep_plans=True,
    admissible=None,
    fallback_u=0.5,
):
    settings = MPCSettings(
        horizon=horizon,
        blocking=2,
        method="esmda",
        method_settings={"n_members": 30},
        n_predictive=20,
        replan_every=replan_every,
        keep_plans=keep_plans,
    )
    mpc = CCRMPC(
        room,
        _constant_weather,
        Scenario(),
        start=pd.Timestamp("2001-01-15 08:00"),
        bounds=(0.0, 2.0),
        settings=settings,
        fallback=_Fixed(fallback_u) if fallback else None,
        seed=3,
        admissible=admissible,
    )
    y = 20.0
    applied = []
    for _ in range(n_steps):
        u = mpc.make_step(y)
        applied.append(u)
        y = y + 0.02 * (2.0 - y) + 0.5 * u  # the room itself, noise-free
    return mpc, applied


def test_every_kth_step_plans_and_the_steps_between_apply_that_plan(room) -> None:
    mpc, applied = _run(room, replan_every=3)
    modes = [r["mode"] for r in mpc.records]
    assert modes[0] == "fallback"  # one applied control is needed first
    planned = [r["k"] for r in mpc.records if r["mode"] == "esmda"]
    assert planned == list(range(1, 14, 3))
    assert modes.count("replay") == 14 - 1 - len(planned)
    assert len(mpc.plans) == len(planned)
    for plan, k0 in zip(mpc.plans, planned, strict=True):
        for j in range(3):
            if k0 + j < len(applied):
                want = np.clip(plan.control_at(j), 0.0, 2.0)[0]
                assert applied[k0 + j] == pytest.approx(want)


def test_batch_mode_plans_once_per_horizon(room) -> None:
    mpc, _ = _run(room, replan_every=100, n_steps=12, horizon=8)
    planned = [r["k"] for r in mpc.records if r["mode"] == "esmda"]
    # One open-loop plan over the horizon; a new one only when it runs out.
    assert planned == [1, 9]


def test_receding_horizon_plans_every_step(room) -> None:
    mpc, _ = _run(room, replan_every=1, n_steps=5)
    assert [r["mode"] for r in mpc.records] == ["fallback"] + ["esmda"] * 4


@pytest.mark.parametrize("bad", [0, -1, 1.5])
def test_bad_replan_interval_is_refused(bad) -> None:
    with pytest.raises(ValueError, match="replan_every"):
        MPCSettings(replan_every=bad)


def test_control_at_checks_the_step(room) -> None:
    mpc, _ = _run(room, replan_every=1, n_steps=2)
    plan = mpc.plans[0]
    assert np.allclose(plan.control_at(0), plan.first_control())
    with pytest.raises(ValueError, match="step must lie"):
        plan.control_at(plan.controls.shape[1])


def test_a_diverging_model_hands_the_step_to_the_fallback(make_room) -> None:
    """An explosive model (y_t = 2 y_{t-1} - ...) leaves the plausible range for
    every member: the step is the fallback's, and the record says so."""
    room = make_room(a=-1.0)
    mpc, applied = _run(room, replan_every=1, n_steps=3)
    modes = [r["mode"] for r in mpc.records]
    assert modes == ["fallback", "plan_failed", "plan_failed"]
    assert applied == [0.5, 0.5, 0.5]
    assert "NaN" in mpc.records[1]["error"]


def test_a_diverging_model_without_fallback_raises(make_room) -> None:
    from inference.errors import NonFiniteForwardError

    mpc, _ = _run(make_room(), replan_every=1, n_steps=2)
    mpc.model = make_room(a=-1.0)
    mpc.fallback = None
    with pytest.raises(NonFiniteForwardError):
        mpc.make_step(20.0)


def test_plans_are_kept_only_as_asked(room) -> None:
    """Summaries always; full plans (each holding its problem) only on request."""
    every, _ = _run(room, replan_every=1, n_steps=6, keep_plans=True)
    none, applied = _run(room, replan_every=1, n_steps=6, keep_plans=False)
    last2, _ = _run(room, replan_every=1, n_steps=6, keep_plans=2)
    assert len(every.plans) == 5
    assert none.plans == []
    assert len(none.records) == 6
    assert [r["u"] for r in none.records] == applied  # the same run, same seed
    assert "lead1_lo90" in none.records[-1]
    assert none._last is not None  # the latest plan is still used (replay, warm start)
    assert len(last2.plans) == 2
    for kept, full in zip(last2.plans, every.plans[-2:], strict=True):
        np.testing.assert_array_equal(kept.controls, full.controls)


@pytest.mark.parametrize("bad", [-1, 1.5, "all"])
def test_bad_keep_plans_is_refused(bad) -> None:
    with pytest.raises(ValueError, match="keep_plans"):
        MPCSettings(keep_plans=bad)


def test_a_minimum_power_is_respected_by_the_actuator_rule(room) -> None:
    """p_min = 0.8 kW: the room needs about 0.7 kW, so the plans' medians fall in
    (0, p_min) (the negative control, without the rule, applies them); with
    the heat pump's rule every applied power is 0 or at least p_min."""
    hp = HeatPump.gshp(p_max=2.0, p_min=0.8)
    _, raw = _run(room, replan_every=2, n_steps=10, fallback_u=0.0)
    assert any(0 < u < hp.p_min for u in raw)
    mpc, ok = _run(
        room, replan_every=2, n_steps=10, fallback_u=0.0, admissible=hp.admissible
    )
    assert all(u == 0.0 or hp.p_min <= u <= hp.p_max for u in ok)
    for u in ok:
        hp.check_power(u)  # what the plant would refuse
    assert [r["u"] for r in mpc.records] == ok
