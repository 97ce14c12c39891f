"""The lean form of a ``trend_gp`` expert: a polynomial block plus a GP block.

:class:`~bayes_ccr.ccr.experts.trend_gp.TrendGPExpert` predicts mean = trend
mean + residual-GP mean and variance = the trend's latent variance + the GP's
predictive variance.  :class:`TrendGPBlock` holds the two parts as the blocks
of :mod:`bayes_ccr.ccr.lean.experts` (a one-member :class:`GPBlock` and a
:class:`PolyBlock`) and combines their outputs with the same formula, in numpy
or torch by ``xp``; the mean's gradient is the sum of the parts' gradients.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any

import numpy as np

from bayes_ccr.ccr.experts.trend_gp import TrendGPExpert
from bayes_ccr.ccr.lean.experts import (
    ArrayBlock,
    GPBlock,
    PolyBlock,
    expert_spec,
    gp_block,
)
from bayes_ccr.ccr.lean.ops import NP, cast

__all__ = ["TrendGPBlock", "trend_gp_block"]


@dataclass(frozen=True, eq=False)
class TrendGPBlock(ArrayBlock):
    """One trend_gp expert: its polynomial and residual-GP blocks.

    ``arrays`` lists both parts' arrays (prefixed ``trend.`` / ``residual.``)
    for inspection; :meth:`forward` uses the parts' own arrays or tensors.
    ``noise`` is the trend's noise term y_scale²·(b_n/a_n)·ν/(ν − 2), taken off
    its predictive variance to leave the latent part.
    """

    trend: PolyBlock
    residual: GPBlock
    noise: float

    @functools.cached_property
    def tensors(self) -> dict[str, Any]:
        return {"trend": self.trend.tensors, "residual": self.residual.tensors}

    def forward(
        self, p: dict[str, Any], Xs: Any, xp: Any, want_var: bool
    ) -> tuple[Any, Any]:
        """Mean and variance (n, 1) (variance None without ``want_var``)."""
        torch_side = xp is not NP
        pt = self.trend.tensors if torch_side else self.trend.arrays
        pr = self.residual.tensors if torch_side else self.residual.arrays
        m_t, v_t = self.trend.forward(pt, Xs, xp, want_var)
        m_r, v_r = self.residual.forward(pr, Xs, xp, want_var)
        if not want_var:
            return m_t + m_r, None
        return m_t + m_r, xp.clamp0(v_t - self.noise) + v_r

    def mean_np(self, Xs: np.ndarray) -> np.ndarray:
        """Means (n, 1) without variances."""
        m_t, _ = self.trend.forward(self.trend.arrays, Xs, NP, False)
        return m_t + self.residual.mean_np(Xs)

    def mean_grad(self, Xs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Means (n, 1) and their gradients in the scaled inputs (n, 1, d)."""
        m_t, g_t = self.trend.mean_grad(Xs)
        m_r, g_r = self.residual.mean_grad(Xs)
        return m_t + m_r, g_t + g_r


def trend_gp_block(col: int, e: TrendGPExpert, dtype: str) -> TrendGPBlock:
    """The lean block of a fitted trend_gp expert, mixture column ``col``."""
    _, poly_arrays = expert_spec(e.trend_)
    _, kernel, sparse, gp_arrays = expert_spec(e.residual_)
    trend = PolyBlock((col,), cast(poly_arrays, dtype))
    residual = gp_block(kernel, sparse, [(col, gp_arrays)], dtype)
    arrays = {f"trend.{k}": v for k, v in trend.arrays.items()}
    arrays.update({f"residual.{k}": v for k, v in residual.arrays.items()})
    return TrendGPBlock(
        cols=(col,),
        arrays=arrays,
        trend=trend,
        residual=residual,
        noise=float(e.trend_latent_var_factor()),
    )
