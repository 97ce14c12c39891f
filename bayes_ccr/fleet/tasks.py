"""One fleet task: a house under a controller, and how it runs.

One task is one (house, controller) pair: :class:`HouseTask` -> :func:`run_house`
-> a payload of plain data (the ``results.json`` dictionary, the trajectories as
CSV text, a summary of the warnings), pure and picklable, with no shared state.
:class:`FleetConfig` holds what every house of a fleet shares and
:func:`fleet_tasks` makes the tasks.

Seeds: house ``i`` runs with the second child of
``SeedSequence(seed).spawn(n)[i]`` (its first child drew the house, see
:mod:`bayes_ccr.fleet.houses`), the same for every controller, so controllers
meet the same training data and sensor noise on a house, and no number depends
on the engine, the number of workers or the order the tasks finish in.
"""

from __future__ import annotations

import tempfile
import warnings
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from bayes_ccr.fleet.houses import House, house_seeds
from bayes_ccr.jsonsafe import jsonable

__all__ = [
    "FleetConfig",
    "HouseTask",
    "fleet_tasks",
    "run_closed_loop_task",
    "run_house",
    "task_seed",
]

# ClosedLoopConfig fields a fleet sets per task; the rest may go in ``loop``.
_PER_TASK = (
    "weather",
    "start",
    "days",
    "controller",
    "heat_pump",
    "building",
    "heat_pump_size",
    "seed",
    "method_settings",
)


def task_seed(seed: int, n_houses: int, index: int) -> int:
    """The closed-loop seed of house ``index`` (second child of its sequence).

    Below 2**31, because a run also uses ``seed + 1`` and ``seed + 2``.
    """
    ss = house_seeds(seed, n_houses)[index].spawn(2)[1]
    return int(ss.generate_state(1, dtype=np.uint32)[0] >> 1)


@dataclass(frozen=True)
class HouseTask:
    """One house under one controller: everything its run depends on.

    Parameters
    ----------
    house : House
    controller : str
    weather, start : str
        Site (or weather CSV path) and first day ``MM-DD``.
    days : float
    seed : int
        The run's seed (:func:`task_seed`).
    loop : dict
        Further :class:`~bayes_ccr.control.ClosedLoopConfig` keywords (horizon,
        train_days, forecast, expert, ...), the same for every house.
    method_settings : dict
        The controller's inverse-method keywords (CCR controllers).
    """

    house: House
    controller: str
    weather: str
    start: str
    days: float
    seed: int
    loop: dict[str, Any] = field(default_factory=dict)
    method_settings: dict[str, Any] = field(default_factory=dict)

    @property
    def key(self) -> str:
        """``house_id/controller``: the task's name and its result folder."""
        return f"{self.house.house_id}/{self.controller}"

    def config(self) -> Any:
        """The :class:`~bayes_ccr.control.ClosedLoopConfig` of this task."""
        from bayes_ccr.control.closed_loop import ClosedLoopConfig

        return ClosedLoopConfig(
            weather=self.weather,
            start=self.start,
            days=self.days,
            controller=self.controller,
            heat_pump=self.house.heat_pump,
            building=dict(self.house.building) or None,
            heat_pump_size=self.house.heat_pump_size,
            seed=self.seed,
            method_settings=dict(self.method_settings),
            **self.loop,
        )

    def identity(self) -> dict[str, Any]:
        """The task as plain JSON (what resume compares)."""
        return jsonable(
            {
                "house": self.house.to_dict(),
                "controller": self.controller,
                "weather": self.weather,
                "start": self.start,
                "days": self.days,
                "seed": self.seed,
                "loop": self.loop,
                "method_settings": self.method_settings,
            }
        )


@dataclass(frozen=True)
class FleetConfig:
    """What every house of a fleet shares (the ``bayes-ccr fleet`` options).

    Parameters
    ----------
    weather : str
        "greensboro", "sandpoint" or a weather CSV path (readable by the workers).
    start : str
        First day ``MM-DD`` of the evaluation window.
    days : float
    controllers : tuple of str
        Each house runs under each of them (one task per pair).
    seed : int
        Fleet seed (houses and runs, see the module docstring).
    loop : dict
        :class:`~bayes_ccr.control.ClosedLoopConfig` keywords for every run,
        other than the ones a fleet sets per task.
    method_settings : dict of str to dict
        Inverse-method keywords per controller (e.g. ``{"ccr-ies":
        {"n_members": 100}}``); controllers left out use the method's defaults.
    """

    weather: str = "greensboro"
    start: str = "01-15"
    days: float = 1.0
    controllers: tuple[str, ...] = ("thermostat",)
    seed: int = 0
    loop: dict[str, Any] = field(default_factory=dict)
    method_settings: dict[str, dict[str, Any]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        from bayes_ccr.control.closed_loop import CONTROLLERS, ClosedLoopConfig

        if not self.controllers:
            raise ValueError("give at least one controller")
        bad = [c for c in self.controllers if c not in CONTROLLERS]
        if bad:
            raise ValueError(
                f"unknown controller(s) {', '.join(map(repr, bad))}; "
                f"choose from {', '.join(CONTROLLERS)}"
            )
        dup = sorted({c for c in self.controllers if self.controllers.count(c) > 1})
        if dup:
            raise ValueError(f"controller(s) given twice: {', '.join(dup)}")
        known = {f.name for f in fields(ClosedLoopConfig)} - set(_PER_TASK)
        unknown = sorted(set(self.loop) - known)
        if unknown:
            raise ValueError(
                f"unknown closed-loop option(s) {', '.join(unknown)}; "
                f"a fleet passes on {', '.join(sorted(known))}"
            )
        stray = sorted(set(self.method_settings) - set(self.controllers))
        if stray:
            raise ValueError(
                "method settings for controller(s) not in the fleet: "
                f"{', '.join(stray)}"
            )
        if isinstance(self.seed, bool) or not isinstance(self.seed, int):
            raise ValueError(f"seed must be an integer, got {self.seed!r}")
        # The shared options on the default house: a bad option fails here, once,
        # rather than in every task.
        for c in self.controllers:
            ClosedLoopConfig(
                weather=self.weather,
                start=self.start,
                days=self.days,
                controller=c,
                seed=self.seed,
                method_settings=dict(self.method_settings.get(c, {})),
                **self.loop,
            )


def fleet_tasks(houses: Sequence[House], config: FleetConfig) -> list[HouseTask]:
    """One task per house and controller, houses first (``h0/c0, h0/c1, ...``)."""
    ids = [h.house_id for h in houses]
    dup = sorted({i for i in ids if ids.count(i) > 1})
    if dup:
        raise ValueError(f"duplicate house_id(s) {', '.join(dup)}")
    seeds = [task_seed(config.seed, len(houses), i) for i in range(len(houses))]
    return [
        HouseTask(
            house=h,
            controller=c,
            weather=config.weather,
            start=config.start,
            days=config.days,
            seed=s,
            loop=dict(config.loop),
            method_settings=dict(config.method_settings.get(c, {})),
        )
        for h, s in zip(houses, seeds, strict=True)
        for c in config.controllers
    ]


def _warning_summary(caught: list[warnings.WarningMessage]) -> list[dict[str, Any]]:
    """Warnings of a run by category: count and the first message (shortened)."""
    counts: Counter[str] = Counter()
    first: dict[str, str] = {}
    for w in caught:
        name = w.category.__name__
        counts[name] += 1
        first.setdefault(name, " ".join(str(w.message).split())[:300])
    return [
        {"category": k, "count": n, "first_message": first[k]}
        for k, n in sorted(counts.items())
    ]


def run_closed_loop_task(config: Any) -> dict[str, Any]:
    """Run one closed loop and return it as plain data (a pure, picklable task).

    Parameters
    ----------
    config : ClosedLoopConfig

    Returns
    -------
    dict
        ``results`` (the results.json dictionary), ``trajectories_csv`` (text)
        and ``warnings`` (category, count, first message), nothing written.
    """
    from bayes_ccr.control.closed_loop import run_closed_loop_experiment

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with tempfile.TemporaryDirectory(prefix="bayes-ccr-task-") as tmp:
            results = run_closed_loop_experiment(config, out_dir=tmp)
            traj = (Path(tmp) / "trajectories.csv").read_text()
    return {
        "results": jsonable(results),
        "trajectories_csv": traj,
        "warnings": _warning_summary(caught),
    }


def run_house(task: HouseTask) -> dict[str, Any]:
    """The engine's task: one house under one controller (see the module doc)."""
    payload = run_closed_loop_task(task.config())
    payload["task"] = task.identity()
    return payload
