"""Plant emulator: an RC house with a heat pump on real weather.

``RCBuilding`` (Bacher & Madsen 2011 four-state model, exact discretisation),
``HeatPump`` (GSHP / ASHP, Staffell et al. 2012 COP curves), ``Scenario``
(setpoints, comfort band, price, gains, sensor noise), ``Plant`` with
``make_step(u) -> y`` and ``run_closed_loop``, the baselines ``Thermostat`` and
``PIController``, BOPTEST-style ``heating_windows``, price series
(``load_prices``: a CSV or BOPTEST's profiles), and ``generate_dataset`` for the
paper's experiment-2 schema.
"""

from bayes_ccr.plant.building import INPUTS, STATES, DiscreteModel, RCBuilding
from bayes_ccr.plant.controllers import PIController, Thermostat
from bayes_ccr.plant.generator import (
    EXPERIMENT2_COLUMNS,
    ExcitationController,
    generate_dataset,
    write_dataset,
)
from bayes_ccr.plant.heat_pump import COP_COEFFICIENTS, HeatPump, admissible_power
from bayes_ccr.plant.kpis import closed_loop_kpis
from bayes_ccr.plant.plant import Controller, Plant, run_closed_loop
from bayes_ccr.plant.prices import BOPTEST_PROFILES, PriceSeries, load_prices
from bayes_ccr.plant.scenario import Scenario
from bayes_ccr.plant.windows import ScenarioWindow, heating_windows, scenario_window

__all__ = [
    "BOPTEST_PROFILES",
    "COP_COEFFICIENTS",
    "EXPERIMENT2_COLUMNS",
    "INPUTS",
    "STATES",
    "Controller",
    "DiscreteModel",
    "ExcitationController",
    "HeatPump",
    "PIController",
    "Plant",
    "PriceSeries",
    "RCBuilding",
    "Scenario",
    "ScenarioWindow",
    "Thermostat",
    "admissible_power",
    "closed_loop_kpis",
    "generate_dataset",
    "heating_windows",
    "load_prices",
    "run_closed_loop",
    "scenario_window",
    "write_dataset",
]
