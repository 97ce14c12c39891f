"""A GP around a Bayesian polynomial trend: interpolates like a GP, extrapolates
like the polynomial.

Model (explicit basis functions, Rasmussen & Williams 2006 §2.7, fitted in two
stages):

    y(x) = h(x)ᵀβ + f(x) + ε,   β ~ posterior of a Bayesian polynomial,
    f ~ GP(c, k),  ε ~ N(0, σ²),

1. the trend h(x)ᵀβ is a :class:`~bayes_ccr.ccr.experts.poly.PolyExpert`
   (conjugate normal-inverse-gamma, prior precision by evidence; degree 2 by
   default) fitted on the rows;
2. the residual GP is a :class:`~bayes_ccr.ccr.experts.gp.GPExpert` fitted on
   the in-sample residuals (y − h(x)ᵀβ̂)/√(1 − h_i) (h_i the trend's hat
   values, capped at 0.5: internally studentised, so their variance is the
   noise's, not σ²(1 − h_i)), hyper-parameters by marginal likelihood as that
   expert does (it carries the observation noise).

Predictive (noise included): mean = h(x)ᵀβ̂ + μ_f(x), variance = the trend's
*latent* variance (its Student-t variance without the noise part,
s²·h(x)ᵀΛ⁻¹h(x)·ν/(ν − 2)) + the GP's predictive variance.  Near the data the
GP corrects the trend (a regime the quadratic misses); far from it the GP
reverts to its constant and the mean follows the polynomial, whose leverage
widens the interval — where a plain GP reverts to a constant with a
lengthscale-dependent confidence.

Departures from the exact treatment of §2.7 (which marginalises β inside the
GP's covariance, k + hᵀBh): β and the GP are fitted one after the other, and
the trend's uncertainty is added as an independent term (the covariance
between β̂ and the GP's residuals is ignored).  The two-stage fit keeps each
part's closed forms and costs one GP fit more than a polynomial.

``sample_weight`` is passed to both stages (the polynomial's weighted least
squares and the GP's noise σ²·w̄/w_i).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, ClassVar, Self

import numpy as np

from bayes_ccr.ccr.experts.base import Expert, check_X, check_X_torch
from bayes_ccr.ccr.experts.gp import GPExpert
from bayes_ccr.ccr.experts.gp_prior import center_json
from bayes_ccr.ccr.experts.poly import PolyExpert

if TYPE_CHECKING:
    import numpy.typing as npt
    import torch

__all__ = ["TrendGPExpert"]


@dataclass(eq=False, kw_only=True)
class TrendGPExpert(Expert):
    """GP on the residuals of a Bayesian polynomial trend (module docstring).

    Parameters
    ----------
    degree : int, default 2
        Degree of the polynomial trend (its ``features="auto"`` set).
    kernel : {"matern52", "rbf"}, default "matern52"
        The residual GP's kernel.
    noise_floor : float, default 1e-2
        The residual GP's smallest noise variance, in units of the
        standardised residuals (1 % of their variance; the GP's own 1e-4
        gave a ``NotPSDError`` on a blocked fold of GSHP.csv and 1e-3 a NaN
        Cholesky on a 40-row fit: a trend's residuals are mostly noise, and
        the marginal likelihood can drive the noise to the floor).
    max_iter : int, default 50
        L-BFGS iterations of the residual GP.
    max_exact_samples : int, default 500
        Above this many rows the residual GP is the sparse GP (as "gp").
    random_state : int, Generator or None
        Seeds the residual GP (hyper-parameter subset, sparse switch).
    prior_center : dict or None
        Shared strength: the residual GP's priors centred on these
        hyper-parameters (what :meth:`hyperparameters` of another
        ``trend_gp`` returns).
    prior_width : float, default 0.5
        Log-sd of those priors.

    Attributes
    ----------
    trend_ : PolyExpert
        The fitted polynomial.
    residual_ : GPExpert
        The GP fitted on the trend's residuals.
    """

    name: ClassVar[str] = "trend_gp"

    degree: int = 2
    kernel: str = "matern52"
    noise_floor: float = 1e-2
    max_iter: int = 50
    max_exact_samples: int = 500
    random_state: int | np.random.Generator | None = None
    prior_center: dict[str, Any] | None = field(
        default=None, metadata={"json": center_json}
    )
    prior_width: float = 0.5

    @property
    def min_samples(self) -> int:
        """3 rows, as the residual GP."""
        return 3

    def _check_params(self) -> None:
        self._new_trend()._check_params()
        self._new_residual()._check_params()

    def _new_trend(self) -> PolyExpert:
        return PolyExpert(degree=self.degree)

    def _new_residual(self) -> GPExpert:
        return GPExpert(
            kernel=self.kernel,
            noise_floor=self.noise_floor,
            max_iter=self.max_iter,
            max_exact_samples=self.max_exact_samples,
            random_state=self.random_state,
            prior_center=self.prior_center,
            prior_width=self.prior_width,
        )

    def hyperparameters(self) -> dict[str, Any]:
        """The residual GP's hyper-parameters (what ``prior_center`` takes)."""
        self._check_fitted()
        return self.residual_.hyperparameters()

    def _fit(self, Xa: np.ndarray, ya: np.ndarray, w: np.ndarray) -> None:
        self._check_min_samples(w)
        self.trend_ = self._new_trend().fit(Xa, ya, w)
        t = self.trend_
        loc, scale, _ = t.predict_student_t(Xa)
        # Hat values h_i = w_i·φ_iᵀΛ⁻¹φ_i: in-sample residuals have variance
        # σ²(1 − h_i), so the residual GP would under-estimate the noise by
        # the trend's p/n (a third on 13 inputs and 300 rows); dividing by
        # √(1 − h_i) (internally studentised residuals) undoes it.  The cap
        # (0.5: a residual at most √2 times its raw value) keeps a few rows
        # of high leverage from dominating the GP; with a cap of 0.9 the
        # residual GP's fit failed (NotPSDError) on a blocked fold of GSHP.csv.
        lev = (scale / t.y_scale_) ** 2 / (t.b_n_ / t.a_n_) - 1.0
        hat = np.clip(w * np.maximum(lev, 0.0), 0.0, 0.5)
        resid = (ya - loc) / np.sqrt(1.0 - hat)
        self.residual_ = self._new_residual().fit(Xa, resid, w)

    def trend_latent_var_factor(self) -> float:
        """f with latent var = f·hᵀΛ⁻¹h: y_scale²·(b_n/a_n)·ν/(ν − 2)."""
        t = self.trend_
        df = 2.0 * t.a_n_
        return float(t.y_scale_**2 * (t.b_n_ / t.a_n_) * df / (df - 2.0))

    def predict_moments(self, X: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Predictive mean and variance (noise included), numpy float64 (n,)."""
        self._check_fitted()
        Xa = check_X(X, self.n_features_in_)
        m_t, v_t = self.trend_.predict_moments(Xa)
        m_r, v_r = self.residual_.predict_moments(Xa)
        # The trend's latent part: its predictive minus its noise term.
        latent = np.maximum(v_t - self.trend_latent_var_factor(), 0.0)
        return m_t + m_r, latent + v_r

    def predict_moments_torch(
        self, X: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Torch version of :meth:`predict_moments`, differentiable in X."""
        self._check_fitted()
        Xt = check_X_torch(X, self.n_features_in_)
        m_t, v_t = self.trend_.predict_moments_torch(Xt)
        m_r, v_r = self.residual_.predict_moments_torch(Xt)
        latent = (v_t - self.trend_latent_var_factor()).clamp_min(0.0)
        return m_t + m_r, latent + v_r

    def get_state(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        """(meta, arrays): the two parts' states, arrays prefixed by part."""
        self._check_fitted()
        t_meta, t_arr = self.trend_.get_state()
        r_meta, r_arr = self.residual_.get_state()
        meta = self._state_meta(
            n_features_in=int(self.n_features_in_), trend=t_meta, residual=r_meta
        )
        arrays = {f"trend.{k}": v for k, v in t_arr.items()}
        arrays.update({f"residual.{k}": v for k, v in r_arr.items()})
        return meta, arrays

    @classmethod
    def from_state(cls, meta: dict[str, Any], arrays: dict[str, np.ndarray]) -> Self:
        """Rebuild the fitted expert from :meth:`get_state`'s output."""
        self = cls._unfitted_from(meta)

        def part(prefix: str) -> dict[str, np.ndarray]:
            n = len(prefix)
            return {k[n:]: v for k, v in arrays.items() if k.startswith(prefix)}

        self.trend_ = PolyExpert.from_state(meta["trend"], part("trend."))
        self.residual_ = GPExpert.from_state(meta["residual"], part("residual."))
        self.n_features_in_ = int(meta["n_features_in"])
        return self
