"""The risk options `bayes-ccr control` and `bayes-ccr closed-loop` share.

``--epsilon`` (a chance constraint), ``--cvar-alpha`` (CVaR of discomfort),
``--risk-calibration`` (closed loop only: the chance constraint's online
correction),
``--scenarios`` (S), ``--decision`` (median | mean | map | risk),
``--energy-weight`` and ``--prices`` (a BOPTEST profile or a CSV), checked
before any work: an epsilon outside (0, 1), both risk terms at once, the risk
rule without a risk term, or a method that cannot honour the term fail with
one line naming the option.
"""

from __future__ import annotations

import math
from typing import Annotated, Any

import typer

from bayes_ccr.commands.common import check_choice, fail

__all__ = [
    "RISK_ENERGY_WEIGHT",
    "CvarAlpha",
    "Decision",
    "EnergyWeight",
    "Epsilon",
    "Prices",
    "RiskCalibration",
    "RiskOptions",
    "Scenarios",
    "check_risk_calibration",
    "check_risk_options",
]

# The options themselves, one definition for both commands.
Prices = Annotated[
    str | None,
    typer.Option(
        help="Electricity prices: constant | dynamic | highly_dynamic "
        "(BOPTEST's profiles) or a CSV with a time column (path, or "
        "path.csv:column); default: the time-of-use tariff."
    ),
]
Epsilon = Annotated[
    float | None,
    typer.Option(
        help="Chance constraint: P(outside the comfort band) <= EPSILON at "
        "each step, in (0, 1), in place of setpoint tracking."
    ),
]
RiskCalibration = Annotated[
    str | None,
    typer.Option(
        "--risk-calibration",
        help="How a closed loop corrects its chance constraint from its own "
        "past errors: conformal (default; distribution-free margins once "
        "enough errors exist) | gaussian | off. Needs --epsilon.",
    ),
]
CvarAlpha = Annotated[
    float | None,
    typer.Option("--cvar-alpha", help="CVaR_alpha of discomfort instead, in (0, 1)."),
]
Scenarios = Annotated[
    int, typer.Option(help="Scenario rollouts per plan of a risk term.")
]
Decision = Annotated[
    str,
    typer.Option(
        help="median | mean | map | risk (the most probable draw that keeps "
        "the risk term on fresh scenarios)."
    ),
]
EnergyWeight = Annotated[
    float | None,
    typer.Option(
        "--energy-weight",
        help="Weight on the energy cost (default 1; 30 with a risk term).",
    ),
]

#: ``--energy-weight`` default with a risk term: without setpoint tracking only
#: the energy cost concentrates the posterior (see bayes_ccr.control.risk).
RISK_ENERGY_WEIGHT = 30.0

RiskOptions = dict[str, Any]


def check_risk_calibration(value: str | None, epsilon: float | None) -> str:
    """``--risk-calibration`` checked: a known value, and only with ``--epsilon``."""
    from bayes_ccr.control.loop_config import RISK_CALIBRATIONS
    from bayes_ccr.control.risk import RiskSpec

    if value is None:
        return RiskSpec.calibration  # the default correction, one home
    check_choice("--risk-calibration", value, RISK_CALIBRATIONS)
    if epsilon is None:
        fail("--risk-calibration corrects a chance constraint: give --epsilon too")
    return value


def check_risk_options(
    *,
    method: str | None,
    settings: dict[str, Any],
    epsilon: float | None,
    cvar_alpha: float | None,
    scenarios: int,
    decision: str,
    energy_weight: float | None,
    prices: str | None,
    control_step: str = "15min",
) -> RiskOptions:
    """Check the risk options; return the keywords they give.

    Returns
    -------
    dict
        ``risk`` (a RiskSpec or None), ``decision``, ``weights``
        (ControlWeights) and ``prices`` (the source string or None), for
        :func:`~bayes_ccr.commands.planning.plan_at` or
        :class:`~bayes_ccr.control.ClosedLoopConfig`.
    """
    from bayes_ccr.control.problem import ControlWeights
    from bayes_ccr.control.risk import DECISIONS, RiskSpec, check_method
    from bayes_ccr.data.errors import DataError

    for name, v in (("--epsilon", epsilon), ("--cvar-alpha", cvar_alpha)):
        if v is not None and not (math.isfinite(v) and 0 < v < 1):
            fail(f"{name} must lie in (0, 1), got {v:g}")
    if epsilon is not None and cvar_alpha is not None:
        fail("give --epsilon (a chance constraint) or --cvar-alpha, not both")
    check_choice("--decision", decision, DECISIONS)
    if scenarios < 4:
        fail(f"--scenarios must be at least 4, got {scenarios}")
    if energy_weight is not None and not (
        math.isfinite(energy_weight) and energy_weight >= 0
    ):
        fail(f"--energy-weight must be finite and >= 0, got {energy_weight:g}")
    risk = None
    if epsilon is not None:
        from bayes_ccr.plant import Scenario

        risk = RiskSpec(
            objective="chance",
            epsilon=epsilon,
            n_scenarios=scenarios,
            sensor_noise_std=Scenario().noise_std,  # the room has no sensor noise
        )
    elif cvar_alpha is not None:
        risk = RiskSpec(objective="cvar", alpha=cvar_alpha, n_scenarios=scenarios)
    if decision == "risk" and risk is None:
        fail("--decision risk needs a risk term: give --epsilon or --cvar-alpha")
    if risk is not None and method is not None:
        try:
            check_method(method, settings, risk)
        except ValueError as exc:
            fail(str(exc))
    if energy_weight is None:
        energy_weight = RISK_ENERGY_WEIGHT if risk is not None else 1.0
    if prices is not None:
        from bayes_ccr.plant.prices import load_prices

        try:
            load_prices(prices, control_step=control_step)
        except DataError as exc:
            fail(f"--prices: {exc}")
    return {
        "risk": risk,
        "decision": decision,
        "weights": ControlWeights(energy=energy_weight),
        "prices": prices,
    }
