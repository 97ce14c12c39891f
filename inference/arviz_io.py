"""All conversion between :class:`~inference.posterior.Posterior` and arviz lives here.

The import points one way: :mod:`inference.posterior` calls this module (lazily, so
``import inference`` does not load arviz), and this module knows a posterior only by
the fields it reads (:class:`PosteriorFields`) and hands back the keyword arguments
that rebuild one.

arviz 0.23 (the newest for Python 3.11) keeps groups in an ``InferenceData``; arviz 1.x
moves to ``xarray.DataTree``. Keeping every arviz call in this module means such a move
touches one file.

Layout of the ``InferenceData``:

* ``posterior``: ``theta`` (chain, draw, param), bounded-space draws.
* ``posterior_predictive``: ``y`` (chain, draw, obs), when it was computed.
* ``observed_data``: ``y`` (obs).
* ``sample_stats``: per-draw statistics named as arviz uses them (``lp``,
  ``acceptance_rate``, ``diverging``, ``step_size``, ``tree_depth``, ``n_steps``).
* ``smoother_iterations`` (custom group): per-iteration records of ensemble smoothers
  along the dimension ``iteration``.
* root attributes: ``method``, ``kind``, ``seed`` (``"none"`` when not an int),
  ``n_forward_evals``, ``wall_time_s``, ``map`` (when known) and ``info`` (JSON).
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path
from typing import Any, Protocol

import arviz as az
import numpy as np
import numpy.typing as npt
import xarray as xr

Array = npt.NDArray[np.floating[Any]]
ITER_GROUP = "smoother_iterations"


class PosteriorFields(Protocol):
    """The fields of :class:`~inference.posterior.Posterior` that arviz output holds."""

    draws: Array
    method: str
    kind: str
    seed: int | None
    n_forward_evals: int
    wall_time_s: float
    map: Array | None
    sample_stats: dict[str, npt.NDArray[Any]]
    iterations: dict[str, Array]
    observations: Array | None
    predictive: Array | None
    info: dict[str, Any]


def _per_param(draws: Array, stats: dict[str, Any]) -> dict[str, Array]:
    """Each arviz statistic ``name -> f(dataset)`` per parameter of ``draws``."""
    with warnings.catch_warnings():
        # One chain: arviz warns that R-hat needs several; the value is still returned.
        # Many short chains (ChEES): arviz guesses the axes are swapped; they are not.
        warnings.simplefilter("ignore", UserWarning)
        ds = az.convert_to_dataset(
            {"theta": np.asarray(draws)}, dims={"theta": ["param"]}
        )
        warnings.simplefilter("ignore", RuntimeWarning)
        return {name: f(ds)["theta"].values for name, f in stats.items()}


_MCMC_STATS: dict[str, Any] = {
    "r_hat": az.rhat,
    "ess_bulk": lambda ds: az.ess(ds, method="bulk"),
    "ess_tail": lambda ds: az.ess(ds, method="tail"),
}


def mcmc_diagnostics(
    draws: Array, which: tuple[str, ...] = ("r_hat", "ess_bulk", "ess_tail")
) -> dict[str, Array]:
    """Rank-normalised split R-hat and bulk / tail ESS per parameter (arviz).

    Parameters
    ----------
    draws : array, shape (n_chains, n_draws, n_params)
    which : names of the statistics to compute (a subset of the default)
    """
    return _per_param(draws, {k: _MCMC_STATS[k] for k in which})


def mcse_mean_sd(draws: Array) -> dict[str, Array]:
    """Monte Carlo standard errors of each parameter's mean and sd (arviz ``mcse``).

    Parameters
    ----------
    draws : array, shape (n_chains, n_draws, n_params)
    """
    return _per_param(
        draws,
        {
            "mcse_mean": lambda ds: az.mcse(ds, method="mean"),
            "mcse_sd": lambda ds: az.mcse(ds, method="sd"),
        },
    )


def to_inference_data(post: PosteriorFields) -> az.InferenceData:
    """Build the arviz ``InferenceData`` of a posterior (layout in the module doc)."""
    attrs: dict[str, Any] = {
        "method": post.method,
        "kind": post.kind,
        "seed": int(post.seed) if post.seed is not None else "none",
        "n_forward_evals": int(post.n_forward_evals),
        "wall_time_s": float(post.wall_time_s),
        "info": json.dumps(post.info, default=_jsonable),
    }
    if post.map is not None:
        attrs["map"] = np.asarray(post.map, dtype=float)
    kwargs: dict[str, Any] = {
        "posterior": {"theta": post.draws},
        "dims": {"theta": ["param"], "y": ["obs"]},
        "attrs": attrs,
    }
    if post.sample_stats:
        kwargs["sample_stats"] = {
            k: np.asarray(v) for k, v in post.sample_stats.items()
        }
    if post.predictive is not None:
        kwargs["posterior_predictive"] = {"y": post.predictive}
    if post.observations is not None:
        kwargs["observed_data"] = {"y": np.asarray(post.observations, dtype=float)}
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", "More chains", UserWarning)
        idata = az.from_dict(**kwargs)
    if post.iterations:
        ds = xr.Dataset(
            {k: ("iteration", np.asarray(v)) for k, v in post.iterations.items()}
        )
        idata.add_groups({ITER_GROUP: ds})
    return idata


def from_inference_data(idata: az.InferenceData) -> dict[str, Any]:
    """Read :func:`to_inference_data` output back.

    Returns
    -------
    dict
        The keyword arguments of :class:`~inference.posterior.Posterior` that rebuild
        the posterior (all but ``problem``).
    """
    groups: Any = idata  # arviz attaches groups as dynamic attributes
    attrs = dict(idata.attrs)
    draws = groups.posterior["theta"].transpose("chain", "draw", "param").values
    stats: dict[str, Array] = {}
    if "sample_stats" in idata.groups():
        stats = {str(k): v.values for k, v in groups.sample_stats.data_vars.items()}
    iterations: dict[str, Array] = {}
    if ITER_GROUP in idata.groups():
        iterations = {str(k): v.values for k, v in groups[ITER_GROUP].data_vars.items()}
    pred = None
    if "posterior_predictive" in idata.groups():
        pred = groups.posterior_predictive["y"].transpose("chain", "draw", "obs").values
    obs = (
        groups.observed_data["y"].values if "observed_data" in idata.groups() else None
    )
    seed = attrs.get("seed", "none")
    return {
        "draws": draws,
        "method": str(attrs["method"]),
        "kind": str(attrs.get("kind", "mcmc")),
        "seed": None if isinstance(seed, str) else int(seed),
        "n_forward_evals": int(attrs.get("n_forward_evals", 0)),
        "wall_time_s": float(attrs.get("wall_time_s", 0.0)),
        "map": np.asarray(attrs["map"], dtype=float) if "map" in attrs else None,
        "sample_stats": stats,
        "iterations": iterations,
        "observations": obs,
        "predictive": pred,
        "info": json.loads(attrs.get("info", "{}")),
    }


def from_netcdf(path: str | Path) -> dict[str, Any]:
    """Read a NetCDF file written by :meth:`Posterior.to_netcdf`.

    Returns
    -------
    dict
        As :func:`from_inference_data`: the keyword arguments of ``Posterior``.
    """
    idata = az.from_netcdf(str(path), engine="h5netcdf")
    return from_inference_data(idata)


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"cannot store {type(obj).__name__} in Posterior.info")
