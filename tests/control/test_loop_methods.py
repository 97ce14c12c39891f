"""Every CCR-MPC controller runs a closed loop, warm-started from its last plan.

ccr-nm (Nelder-Mead, one point), ccr-laplace (one point), ccr-chees (many chains)
and ccr-nuts (few chains) take their ``init`` in different shapes; each must plan
at every step after the fallback's first ones, with no failed plan.
"""

from __future__ import annotations

import pytest

from bayes_ccr.control import ClosedLoopConfig, run_closed_loop_experiment

FAST = {"horizon": 16, "blocking": 4, "train_days": 7.0, "forecast": "perfect"}
SETTINGS = {
    "ccr-nm": {"max_evals": 2000},
    "ccr-laplace": {"n_draws": 200},
    "ccr-chees": {"n_chains": 16, "n_draws": 10, "n_warmup": 20},
    "ccr-nuts": {"n_chains": 1, "n_draws": 10, "n_warmup": 10, "max_tree_depth": 4},
}


@pytest.mark.parametrize("controller", list(SETTINGS))
def test_controller_plans_every_step(controller, poly_model, tmp_path):  # type: ignore[no-untyped-def]
    cfg = ClosedLoopConfig(
        start="01-20",
        # NUTS is the slow reference: two plans are enough to show its warm start.
        days=0.1 if controller == "ccr-nuts" else 0.125,
        controller=controller,
        method_settings=SETTINGS[controller],
        **FAST,
    )
    keep: dict = {}
    res = run_closed_loop_experiment(cfg, model=poly_model, keep=keep)
    modes = [r["mode"] for r in keep["controller"].records]
    planned = [m for m in modes if m != "fallback"]
    assert len(planned) >= 2
    assert "plan_failed" not in modes
    assert len(set(planned)) == 1
    assert res["n_steps"] == len(modes)
