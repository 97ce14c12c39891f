"""How far each method's posterior lies from a reference posterior (NUTS by default).

For a problem solved by several methods, :func:`agreement` lines every posterior up
against the reference one, parameter by parameter: the mean, the 5 % and 95 %
quantiles, the standardised mean difference ``(mean - mean_ref) / sd_ref`` and the
sd ratio ``sd / sd_ref``; and per method the largest |SMD|, the range of sd ratios,
the wall time and, for MCMC, the smallest bulk ESS per second and the speed ratio
against the reference at equal ESS. Differences below the reference's own Monte
Carlo error are noise: ``smd_noise`` is the reference's MCSE of the mean in units
of its sd, so an |SMD| of that size says nothing.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from inference.posterior import Posterior

Array = npt.NDArray[np.floating[Any]]

__all__ = ["Agreement", "agreement"]


@dataclass(frozen=True)
class Agreement:
    """Per-method summary rows and per-parameter arrays against a reference.

    Attributes
    ----------
    reference : str
        Name of the reference posterior.
    rows : list of dict
        One per method (reference first): ``method``, ``wall_time_s``,
        ``n_forward_evals``, ``max_abs_smd``, ``sd_ratio_min``, ``sd_ratio_max``,
        and for MCMC ``min_ess_bulk``, ``max_r_hat``, ``ess_per_s`` and
        ``speed_vs_reference`` (its bulk ESS per second over the reference's).
    per_param : dict of str to dict of str to array (n_params,)
        Method -> ``mean``, ``sd``, ``q05``, ``q95``, ``smd``, ``sd_ratio``.
    smd_noise : array (n_params,)
        The reference's MCSE of each mean in units of its sd (NaN without ESS).
    """

    reference: str
    rows: list[dict[str, Any]]
    per_param: dict[str, dict[str, Array]] = field(repr=False)
    smd_noise: Array = field(repr=False)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready content (lists)."""
        return {
            "reference": self.reference,
            "rows": self.rows,
            "per_param": {
                m: {k: v.tolist() for k, v in d.items()}
                for m, d in self.per_param.items()
            },
            "smd_noise": self.smd_noise.tolist(),
        }


def _ess(post: Posterior) -> tuple[Array | None, Array | None]:
    if post.kind != "mcmc" or post.n_draws < 4:
        return None, None
    diag = post.diagnostics()
    return np.asarray(diag["ess_bulk"], float), np.asarray(diag["r_hat"], float)


def agreement(
    posteriors: Mapping[str, Posterior],
    reference: str = "nuts",
    levels: tuple[float, float] = (0.05, 0.95),
) -> Agreement:
    """Compare every posterior in ``posteriors`` with ``posteriors[reference]``.

    Parameters
    ----------
    posteriors : mapping of str to Posterior
        Posteriors of the same problem (same number of parameters), by name.
    reference : str
        The key of the reference posterior.
    levels : (lower, upper)
        Quantile levels of the bands reported per parameter.

    Returns
    -------
    Agreement
    """
    if reference not in posteriors:
        raise ValueError(
            f"reference {reference!r} is not among the posteriors "
            f"({', '.join(posteriors)})"
        )
    ref = posteriors[reference]
    p = ref.n_params
    for name, post in posteriors.items():
        if post.n_params != p:
            raise ValueError(
                f"posterior {name!r} has {post.n_params} parameters, the reference "
                f"{reference!r} has {p}"
            )
    if ref.draws.shape[0] * ref.draws.shape[1] < 2:
        raise ValueError(f"the reference {reference!r} has fewer than two draws")
    ref_mean, ref_sd = ref.mean(), ref.std()
    ref_sd_safe = np.where(ref_sd > 0, ref_sd, np.nan)
    ref_ess, _ = _ess(ref)
    smd_noise = (
        np.full(p, np.nan) if ref_ess is None else 1.0 / np.sqrt(np.maximum(ref_ess, 1))
    )
    ref_rate = None
    if ref_ess is not None and ref.wall_time_s > 0:
        ref_rate = float(np.min(ref_ess)) / ref.wall_time_s
    order = [reference, *[m for m in posteriors if m != reference]]
    rows: list[dict[str, Any]] = []
    per_param: dict[str, dict[str, Array]] = {}
    for name in order:
        post = posteriors[name]
        flat = post.flat_draws()
        mean, sd = post.mean(), post.std()
        q = np.quantile(flat, levels, axis=0)
        smd = (mean - ref_mean) / ref_sd_safe
        ratio = sd / ref_sd_safe
        per_param[name] = {
            "mean": mean,
            "sd": sd,
            "q05": q[0],
            "q95": q[1],
            "smd": smd,
            "sd_ratio": ratio,
        }
        row: dict[str, Any] = {
            "method": name,
            "wall_time_s": float(post.wall_time_s),
            "n_forward_evals": int(post.n_forward_evals),
            "max_abs_smd": float(np.nanmax(np.abs(smd))),
            "sd_ratio_min": float(np.nanmin(ratio)),
            "sd_ratio_max": float(np.nanmax(ratio)),
        }
        ess, rhat = _ess(post)
        if ess is not None and rhat is not None:
            rate = float(np.min(ess)) / post.wall_time_s if post.wall_time_s else None
            row.update(
                min_ess_bulk=float(np.min(ess)),
                max_r_hat=float(np.max(rhat)),
                ess_per_s=rate,
                speed_vs_reference=(
                    rate / ref_rate if rate is not None and ref_rate else None
                ),
            )
        rows.append(row)
    return Agreement(
        reference=reference, rows=rows, per_param=per_param, smd_noise=smd_noise
    )
