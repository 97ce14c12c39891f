"""The inverse methods a control problem can be solved with, and their signatures.

One registry for the planner (:func:`bayes_ccr.control.planning.plan`), the
receding-horizon controller (warm starts) and the risk checks: each looks a
method up here instead of importing :mod:`inference` by hand.
"""

from __future__ import annotations

import importlib
import inspect
from collections.abc import Callable, Mapping
from typing import Any

__all__ = [
    "GRADIENT_METHODS",
    "LOOP_SETTINGS",
    "METHODS",
    "POINT_INIT_METHODS",
    "SAMPLER_DEFAULTS",
    "TORCH_METHODS",
    "method_parameters",
    "solver",
]

#: method name -> (module, function) in the model-agnostic inference package
METHODS = {
    "lm_ies": ("inference.ies", "lm_ies"),
    "esmda": ("inference.esmda", "esmda"),
    "chees": ("inference.chees", "chees"),
    "laplace": ("inference.laplace", "laplace"),
    "nuts": ("inference.mcmc", "nuts"),
    "random_walk": ("inference.mcmc", "random_walk"),
    "nelder_mead": ("inference.optimize", "nelder_mead"),
    "lbfgs": ("inference.optimize", "lbfgs"),
}
# Methods that need the torch forward, and those that take either gradient route
# (a numpy adjoint, ``forward_vjp``, or torch autograd).
TORCH_METHODS = {"lbfgs"}
# Methods whose ``init`` is one point (n_params,), not members or chains.
POINT_INIT_METHODS = {"laplace", "lbfgs", "nelder_mead"}
GRADIENT_METHODS = TORCH_METHODS | {"chees", "laplace", "nuts"}

#: Keywords of each method for one receding-horizon step: what `closed-loop`,
#: `fleet` and `experiments.closed_loop_weeks` use unless told otherwise, and
#: what the README's closed-loop rows were measured with. The samplers restart
#: each step from the previous step's posterior shifted by one step (warm start),
#: which is what lets a short warm-up do; NUTS and Nelder-Mead are the slow
#: references (run them re-planning every few steps).
LOOP_SETTINGS: dict[str, dict[str, int]] = {
    "lm_ies": {"n_members": 100, "max_iter": 10},
    "esmda": {"n_members": 100},
    "chees": {"n_chains": 32, "n_warmup": 30, "n_draws": 10},
    "laplace": {"n_draws": 400},
    "nuts": {"n_chains": 1, "n_warmup": 50, "n_draws": 50, "max_tree_depth": 6},
    "nelder_mead": {"max_evals": 3000},
}


#: Chains and draws of each sampler for one plan when the caller gives none of
#: these keywords: what ``plan(problem, method)`` and ``bayes-ccr control`` use.
#: ChEES runs until max R-hat < 1.01 and every bulk ESS >= 400 (its stop rule),
#: at most 600 draws (a cap; with reflection at the walls the rule was met after
#: 230-490 draws per chain on the two 24 h problems of
#: ``benchmarks.bench_sampler``, parts b and c); chees's own defaults (64 chains
#: x 200 draws after 200 warm-up) took 31-38 s on the 24 h problem and stayed at
#: R-hat 1.010-1.011 (seeds 0-1, before the walls).
SAMPLER_DEFAULTS: dict[str, dict[str, Any]] = {
    "chees": {"n_chains": 16, "n_draws": 600, "n_warmup": 100, "stop_rhat": 1.01},
    "nuts": {"n_chains": 2, "n_draws": 200, "n_warmup": 200},
    "random_walk": {"n_chains": 4, "n_draws": 2000, "n_warmup": 2000},
}


def solver(method: str) -> Callable[..., Any]:
    """The inference function of ``method`` (a key of :data:`METHODS`)."""
    module, name = METHODS[method]
    return getattr(importlib.import_module(module), name)


def method_parameters(method: str) -> Mapping[str, inspect.Parameter]:
    """The keyword parameters (with their defaults) of ``method``'s function."""
    return inspect.signature(solver(method)).parameters
