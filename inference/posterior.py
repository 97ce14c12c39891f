"""One result type for every inverse method."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from inference.diagnostics import nested_rhat

if TYPE_CHECKING:
    import arviz

    from inference.problem import InverseProblem

Array = npt.NDArray[np.floating[Any]]

KINDS = ("mcmc", "ensemble", "optimum")


@dataclass(eq=False)
class Posterior:
    """Draws of the parameters and what it took to get them.

    Parameters
    ----------
    draws : array, shape (n_chains, n_draws, n_params)
        Posterior draws in the problem's bounded space. An ensemble smoother gives one
        chain whose draws are its members; an optimiser gives one draw, the MAP.
    method : str
        Name of the method that produced the draws.
    kind : {"mcmc", "ensemble", "optimum"}
        MCMC draws get R-hat and ESS diagnostics; the others do not.
    seed : int or None
        The seed the method was called with (None when a Generator or nothing was
        passed).
    n_forward_evals : int
        Forward evaluations, counted per parameter vector (a batched call with ``n``
        rows counts ``n``; a gradient evaluation of the torch forward counts one).
    wall_time_s : float
        Wall-clock time of the method.
    map : array of shape (n_params,), optional
        Maximum a posteriori point in the bounded space, where the method knows it.
    sample_stats : dict of str to array (n_chains, n_draws)
        Per-draw statistics named as arviz uses them (``lp``, ``acceptance_rate``,
        ``diverging``, ``step_size``, ``tree_depth``, ...).
    iterations : dict of str to array (n_iterations,)
        Per-iteration records of smoothers (``objective``, ``data_mismatch``, ...).
    observations : array of shape (n_obs,), optional
        The data the posterior conditions on.
    info : dict
        Method-specific scalars (stopping reason, rejected members, ...).
    """

    draws: Array
    method: str
    kind: str = "mcmc"
    seed: int | None = None
    n_forward_evals: int = 0
    wall_time_s: float = 0.0
    map: Array | None = None
    sample_stats: dict[str, npt.NDArray[Any]] = field(default_factory=dict)
    iterations: dict[str, Array] = field(default_factory=dict)
    observations: Array | None = None
    predictive: Array | None = None
    info: dict[str, Any] = field(default_factory=dict)
    problem: InverseProblem | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        self.draws = np.asarray(self.draws, dtype=float)
        if self.draws.ndim != 3:
            raise ValueError(
                "draws must have shape (n_chains, n_draws, n_params); "
                f"got {self.draws.shape}"
            )
        if self.kind not in KINDS:
            raise ValueError(f"kind must be one of {KINDS}; got {self.kind!r}")
        if self.map is not None:
            self.map = np.asarray(self.map, dtype=float)

    # ---------------------------------------------------------------- shapes
    @property
    def n_chains(self) -> int:
        """Number of chains."""
        return int(self.draws.shape[0])

    @property
    def n_draws(self) -> int:
        """Draws per chain."""
        return int(self.draws.shape[1])

    @property
    def n_params(self) -> int:
        """Number of parameters."""
        return int(self.draws.shape[2])

    def flat_draws(self) -> Array:
        """All draws stacked, shape (n_chains * n_draws, n_params)."""
        return self.draws.reshape(-1, self.n_params)

    # ------------------------------------------------------------- summaries
    def mean(self) -> Array:
        """Posterior mean per parameter, shape (n_params,)."""
        return self.flat_draws().mean(0)

    def std(self) -> Array:
        """Posterior standard deviation per parameter (ddof=1; 0 for a single draw)."""
        flat = self.flat_draws()
        if flat.shape[0] < 2:
            return np.zeros(self.n_params)
        return flat.std(0, ddof=1)

    def bands(self, levels: float | Sequence[float] = (0.5, 0.9)) -> dict[float, Array]:
        """Central credible bands per parameter.

        Parameters
        ----------
        levels : float or sequence of float in (0, 1)
            Probability mass of each central band.

        Returns
        -------
        dict
            ``{level: array of shape (2, n_params)}``, rows the lower and upper ends
            (empirical quantiles ``(1 - level) / 2`` and ``(1 + level) / 2``).
        """
        seq = [levels] if isinstance(levels, int | float) else list(levels)
        flat = self.flat_draws()
        out: dict[float, Array] = {}
        for raw in seq:
            level = float(raw)
            if not 0 < level < 1:
                raise ValueError(f"levels must lie in (0, 1); got {level}")
            q = np.quantile(flat, [(1 - level) / 2, (1 + level) / 2], axis=0)
            out[level] = q
        return out

    def posterior_predictive(
        self,
        problem: InverseProblem | None = None,
        *,
        include_noise: bool = True,
        seed: int | np.random.Generator | None = None,
    ) -> Array:
        """Predictions at every draw, shape (n_chains, n_draws, n_obs); also kept.

        One batched forward call. ``include_noise=True`` adds observation noise (the
        predictive of new data); False gives the latent forward. The result is stored
        in ``self.predictive`` so :meth:`to_arviz` includes it.
        """
        problem = problem if problem is not None else self.problem
        if problem is None:
            raise ValueError(
                "pass the InverseProblem: this Posterior does not hold one"
            )
        y = problem.evaluate(self.flat_draws())
        if include_noise:
            y = y + problem.sample_noise(y.shape[0], seed)
        self.predictive = y.reshape(self.n_chains, self.n_draws, problem.n_obs)
        return self.predictive

    def diagnostics(self) -> dict[str, Any]:
        """Method cost and, for MCMC, convergence diagnostics per parameter.

        Returns
        -------
        dict
            ``n_forward_evals``, ``wall_time_s`` always; for MCMC also ``r_hat``,
            ``ess_bulk`` and ``ess_tail`` (arrays of shape (n_params,), from arviz),
            ``divergences`` when the sampler records them, and ``nested_r_hat``
            (:func:`inference.diagnostics.nested_rhat`) when ``info`` names 2 or more
            ``n_superchains`` (consecutive blocks of chains that started together).
        """
        out: dict[str, Any] = {
            "n_forward_evals": self.n_forward_evals,
            "wall_time_s": self.wall_time_s,
        }
        if self.kind == "mcmc" and self.n_draws >= 4:
            # arviz loads on first use, so that `import inference` stays light.
            from inference.arviz_io import mcmc_diagnostics

            out.update(mcmc_diagnostics(self.draws))
            if "diverging" in self.sample_stats:
                out["divergences"] = int(np.sum(self.sample_stats["diverging"]))
            n_super = int(self.info.get("n_superchains", 0))
            if n_super >= 2 and self.n_chains % n_super == 0:
                out["nested_r_hat"] = nested_rhat(self.draws, n_super)
        return out

    # ------------------------------------------------------------------ I/O
    def to_arviz(self) -> arviz.InferenceData:
        """The posterior as an arviz ``InferenceData`` (see ``inference.arviz_io``)."""
        from inference.arviz_io import to_inference_data

        return to_inference_data(self)

    def to_netcdf(self, path: str | Path) -> Path:
        """Write :meth:`to_arviz` to a NetCDF file; returns the path."""
        path = Path(path)
        self.to_arviz().to_netcdf(str(path), engine="h5netcdf")
        return path

    @classmethod
    def from_netcdf(cls, path: str | Path) -> Posterior:
        """Read a file written by :meth:`to_netcdf`."""
        from inference.arviz_io import from_netcdf

        return cls(**from_netcdf(path))
