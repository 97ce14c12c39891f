"""Bayesian polynomial regression with a conjugate Normal-Inverse-Gamma prior.

The paper's experts are polynomials of degree 5 and 9 fitted by least squares;
this is their Bayesian version. With features φ(x) (monomials of x) and y
standardised internally,

    σ² ~ InvGamma(a0, b0),   β | σ² ~ N(0, σ²/α · I),
    y_i | β, σ² ~ N(φ(x_i)ᵀβ, σ²/w_i)          (w_i = sample_weight)

has the closed-form posterior NIG(μ_n, Λ_n, a_n, b_n) (Bishop 2006 §3.3;
Murphy 2007 "Conjugate Bayesian analysis of the Gaussian distribution" §9):

    Λ_n = ΦᵀWΦ + αI,  μ_n = Λ_n⁻¹ΦᵀWy,  a_n = a0 + Σw/2,
    b_n = b0 + (yᵀWy − μ_nᵀΛ_nμ_n)/2,

and the predictive of a new y is a Student-t with ν = 2a_n degrees of
freedom, location φᵀμ_n and scale² s² = (b_n/a_n)(1 + φᵀΛ_n⁻¹φ). The weights
enter as powers of the likelihood, Σ w_i log N(...), so 0/1 weights give
exactly the fit on the rows of weight 1, and a_n counts Σw "observations"
(the EM M-step of CCR-MM).

Departures / choices:

- The prior precision α is set by maximising the closed-form evidence (type-II
  maximum likelihood, as sklearn's BayesianRidge does for its Gaussian
  prior): a grid over log α in [1e-8, 1e8], then a bounded 1-D refinement; it
  costs one eigendecomposition of ΦᵀWΦ.
- ``predict_moments`` returns the Student-t moments, var = s²·ν/(ν − 2)
  (ν > 2 always, since a0 >= 1 and Σw > 0). The CCR mixture uses the
  moment-matched Gaussian N(mean, var) of each expert; the exact t is
  available from :meth:`PolyExpert.predict_student_t`.
- Features: all monomials up to ``degree`` ("full") explode with the number of
  inputs (d = 13, degree 5: 8,568 columns). ``features="auto"`` (default) uses
  the full set when it has at most ``max_features`` columns and otherwise the
  "additive" set: intercept, pure powers x_j^k (k <= degree) and the pairwise
  products x_i x_j (no interaction above degree 2). ``features="full"`` with
  too many columns raises a ValueError. The set used is in ``features_``.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, ClassVar, Self

import numpy as np
from scipy import optimize, special

from bayes_ccr.ccr.experts.base import (
    Expert,
    check_at_least,
    check_X,
    check_X_torch,
    weighted_standardisation,
)

if TYPE_CHECKING:
    import numpy.typing as npt
    import torch

__all__ = ["PolyExpert", "polynomial_powers"]

_FEATURE_SETS = ("auto", "full", "additive")


def _n_full(n_inputs: int, degree: int) -> int:
    return math.comb(n_inputs + degree, degree)


def polynomial_powers(n_inputs: int, degree: int, features: str) -> np.ndarray:
    """Exponent matrix (n_terms, n_inputs) of the monomials of a feature set.

    Row k holds the exponents of term k: φ_k(x) = Π_j x_j^{P_kj}. The first
    row is the intercept (all zeros).

    Parameters
    ----------
    n_inputs : int
        Number of input columns d.
    degree : int
        Highest total degree (full) or highest pure power (additive).
    features : {"full", "additive"}
        "full": every monomial of total degree <= degree; "additive":
        intercept, x_j^k for k = 1..degree, and x_i x_j for i < j.
    """
    if features == "full":
        rows = [np.zeros(n_inputs, dtype=np.int64)]
        for deg in range(1, degree + 1):
            for combo in itertools.combinations_with_replacement(range(n_inputs), deg):
                r = np.zeros(n_inputs, dtype=np.int64)
                for j in combo:
                    r[j] += 1
                rows.append(r)
        return np.array(rows)
    if features == "additive":
        rows = [np.zeros(n_inputs, dtype=np.int64)]
        for j in range(n_inputs):
            for k in range(1, degree + 1):
                r = np.zeros(n_inputs, dtype=np.int64)
                r[j] = k
                rows.append(r)
        if degree >= 2:
            for i, j in itertools.combinations(range(n_inputs), 2):
                r = np.zeros(n_inputs, dtype=np.int64)
                r[i] = r[j] = 1
                rows.append(r)
        return np.array(rows)
    raise ValueError(f"features must be 'full' or 'additive', got {features!r}")


def _design_numpy(X: np.ndarray, powers: np.ndarray) -> np.ndarray:
    deg = int(powers.max(initial=0))
    # xp[:, j, k] = x_j^k by repeated products (exact, and no 0**0 issues).
    xp = np.ones((X.shape[0], X.shape[1], deg + 1))
    for k in range(1, deg + 1):
        xp[:, :, k] = xp[:, :, k - 1] * X
    phi = np.ones((X.shape[0], powers.shape[0]))
    for j in range(X.shape[1]):
        phi *= xp[:, j, powers[:, j]]
    return phi


def _design_torch(X: torch.Tensor, powers: np.ndarray) -> torch.Tensor:
    import torch

    deg = int(powers.max(initial=0))
    cols = [torch.ones_like(X)]
    for _ in range(deg):
        cols.append(cols[-1] * X)
    xp = torch.stack(cols, dim=-1)  # (n, d, deg + 1)
    phi = torch.ones(X.shape[0], powers.shape[0], dtype=X.dtype)
    for j in range(X.shape[1]):
        phi = phi * xp[:, j, torch.as_tensor(powers[:, j])]
    return phi


@dataclass(eq=False, kw_only=True)
class PolyExpert(Expert):
    """Bayesian polynomial expert (conjugate NIG prior, Student-t predictive).

    ``sample_weight`` multiplies each row's log-likelihood (precision
    w_i/σ²); rows of weight 0 are ignored exactly.

    Parameters
    ----------
    degree : int, default 3
        Polynomial degree (the paper used 5 and 9).
    features : {"auto", "full", "additive"}, default "auto"
        Monomial set; see the module docstring.
    max_features : int, default 1000
        Largest number of feature columns allowed.
    noise_shape, noise_rate : float, default 1.0 and 0.1
        a0 and b0 of the InvGamma prior on the noise variance, in units of the
        standardised y (a0 >= 1 keeps the predictive variance finite).
    alpha : float or None, default None
        Prior precision of the coefficients; None = maximise the evidence.
    random_state : ignored
        Accepted so that every expert takes the same arguments; the fit is
        deterministic.

    Attributes
    ----------
    powers_ : ndarray (n_terms, n_features_in_)
        Exponents of the features used.
    features_ : str
        "full" or "additive", the set actually used.
    alpha_ : float
        Prior precision used (fixed or evidence-maximised).
    coef_ : ndarray (n_terms,)
        Posterior mean μ_n (standardised y units).
    log_evidence_ : float
        Log marginal likelihood of the standardised y at ``alpha_``.
    """

    name: ClassVar[str] = "poly"

    degree: int = field(default=3, kw_only=False)
    features: str = "auto"
    max_features: int = 1000
    noise_shape: float = 1.0
    noise_rate: float = 0.1
    alpha: float | None = None
    random_state: int | np.random.Generator | None = None

    @property
    def min_samples(self) -> int:
        """2 rows: the prior keeps the fit proper, y needs a spread to scale."""
        return 2

    def _check_params(self) -> None:
        if isinstance(self.degree, bool) or not isinstance(
            self.degree, (int, np.integer)
        ):
            raise ValueError(f"degree must be an integer >= 1, got {self.degree!r}")
        if self.degree < 1:
            raise ValueError(f"degree must be an integer >= 1, got {self.degree!r}")
        if self.features not in _FEATURE_SETS:
            raise ValueError(
                f"features must be one of {_FEATURE_SETS}, got {self.features!r}"
            )
        check_at_least("max_features", self.max_features, 1)
        if not self.noise_shape >= 1.0:
            raise ValueError(f"noise_shape must be >= 1, got {self.noise_shape!r}")
        if not self.noise_rate > 0.0:
            raise ValueError(f"noise_rate must be positive, got {self.noise_rate!r}")
        if self.alpha is not None and not self.alpha > 0.0:
            raise ValueError(f"alpha must be positive or None, got {self.alpha!r}")

    def _choose_features(self, n_inputs: int) -> str:
        n_full = _n_full(n_inputs, int(self.degree))
        if self.features == "auto":
            return "full" if n_full <= self.max_features else "additive"
        if self.features == "full" and n_full > self.max_features:
            raise ValueError(
                f"features='full' with degree={self.degree} and {n_inputs} inputs "
                f"gives {n_full} columns, above max_features={self.max_features}; "
                "use features='additive' (or 'auto'), a lower degree, or raise "
                "max_features"
            )
        return str(self.features)

    def _fit(self, Xa: np.ndarray, ya: np.ndarray, w: np.ndarray) -> None:
        """Posterior of the coefficients and noise (module docstring)."""
        self._check_min_samples(w)
        feats = self._choose_features(Xa.shape[1])
        powers = polynomial_powers(Xa.shape[1], int(self.degree), feats)
        if powers.shape[0] > self.max_features:
            raise ValueError(
                f"{powers.shape[0]} feature columns even with features='additive', "
                f"above max_features={self.max_features}; lower the degree or "
                "raise max_features"
            )
        y_mean, y_scale = weighted_standardisation(ya, w)
        z = (ya - y_mean) / y_scale
        keep = w > 0
        phi = _design_numpy(Xa[keep], powers)
        wk, zk = w[keep], z[keep]
        A = phi.T @ (wk[:, None] * phi)
        A = 0.5 * (A + A.T)
        b = phi.T @ (wk * zk)
        lam, V = np.linalg.eigh(A)
        lam = np.clip(lam, 0.0, None)
        c = V.T @ b
        n_eff = float(np.sum(wk))
        zwz = float(np.sum(wk * zk * zk))
        a0, b0 = float(self.noise_shape), float(self.noise_rate)
        a_n = a0 + 0.5 * n_eff

        def log_evidence(log_alpha: float) -> float:
            al = math.exp(log_alpha)
            quad = float(np.sum(c * c / (lam + al)))
            b_n = b0 + 0.5 * max(zwz - quad, 0.0)
            return (
                0.5 * lam.size * log_alpha
                - 0.5 * float(np.sum(np.log(lam + al)))
                + a0 * math.log(b0)
                - a_n * math.log(b_n)
                + special.gammaln(a_n)
                - special.gammaln(a0)
                - 0.5 * n_eff * math.log(2.0 * math.pi)
            )

        if self.alpha is None:
            grid = np.linspace(math.log(1e-8), math.log(1e8), 65)
            vals = np.array([log_evidence(g) for g in grid])
            i = int(np.argmax(vals))
            lo, hi = grid[max(i - 1, 0)], grid[min(i + 1, grid.size - 1)]
            res = optimize.minimize_scalar(
                lambda g: -log_evidence(g), bounds=(lo, hi), method="bounded"
            )
            log_alpha = float(res.x) if -res.fun >= vals[i] else float(grid[i])
        else:
            log_alpha = math.log(float(self.alpha))
        alpha = math.exp(log_alpha)
        inv = 1.0 / (lam + alpha)
        self.coef_ = V @ (inv * c)
        # Λ_n⁻¹ kept whole: predictions need φᵀΛ_n⁻¹φ.
        self.coef_cov_ = (V * inv) @ V.T
        quad = float(np.sum(c * c * inv))
        self.a_n_ = a_n
        self.b_n_ = b0 + 0.5 * max(zwz - quad, 0.0)
        self.alpha_ = alpha
        self.log_evidence_ = log_evidence(log_alpha)
        self.powers_ = powers
        self.features_ = feats
        self.y_mean_ = y_mean
        self.y_scale_ = y_scale

    def _scale2(self) -> float:
        return self.b_n_ / self.a_n_

    def predict_student_t(
        self, X: npt.ArrayLike
    ) -> tuple[np.ndarray, np.ndarray, float]:
        """Exact predictive: Student-t (loc (n,), scale (n,), df) in y units."""
        self._check_fitted()
        Xa = check_X(X, self.n_features_in_)
        phi = _design_numpy(Xa, self.powers_)
        loc = phi @ self.coef_
        # φᵀΛ_n⁻¹φ row by row, as one BLAS product (einsum here is 50x slower).
        lev = np.sum((phi @ self.coef_cov_) * phi, axis=1)
        scale2 = self._scale2() * (1.0 + lev)
        return (
            self.y_mean_ + self.y_scale_ * loc,
            self.y_scale_ * np.sqrt(scale2),
            2.0 * self.a_n_,
        )

    def predict_moments(self, X: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Predictive mean and variance of the Student-t, var = s²ν/(ν − 2)."""
        loc, scale, df = self.predict_student_t(X)
        return loc, scale * scale * df / (df - 2.0)

    def predict_moments_torch(
        self, X: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Torch version of :meth:`predict_moments`, differentiable in X."""
        import torch

        self._check_fitted()
        Xt = check_X_torch(X, self.n_features_in_)
        phi = _design_torch(Xt, self.powers_)
        coef = torch.as_tensor(self.coef_, dtype=torch.float64)
        cov = torch.as_tensor(self.coef_cov_, dtype=torch.float64)
        loc = phi @ coef
        lev = ((phi @ cov) * phi).sum(-1)
        df = 2.0 * self.a_n_
        var = self._scale2() * (1.0 + lev) * df / (df - 2.0)
        return self.y_mean_ + self.y_scale_ * loc, self.y_scale_**2 * var

    def get_state(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        """(meta, arrays) for saving; see :class:`Expert`."""
        self._check_fitted()
        meta = self._state_meta(
            fitted={
                "a_n": self.a_n_,
                "b_n": self.b_n_,
                "alpha": self.alpha_,
                "log_evidence": self.log_evidence_,
                "features": self.features_,
                "y_mean": self.y_mean_,
                "y_scale": self.y_scale_,
                "n_features_in": int(self.n_features_in_),
            }
        )
        arrays = {
            "coef": self.coef_.copy(),
            "coef_cov": self.coef_cov_.copy(),
            "powers": self.powers_.copy(),
        }
        return meta, arrays

    @classmethod
    def from_state(cls, meta: dict[str, Any], arrays: dict[str, np.ndarray]) -> Self:
        """Rebuild a fitted expert from :meth:`get_state`'s output."""
        self = cls._unfitted_from(meta)
        f = meta["fitted"]
        d = int(f["n_features_in"])
        powers = np.asarray(arrays["powers"], dtype=np.int64)
        coef = np.asarray(arrays["coef"], dtype=np.float64)
        cov = np.asarray(arrays["coef_cov"], dtype=np.float64)
        p = powers.shape[0]
        if powers.shape != (p, d) or coef.shape != (p,) or cov.shape != (p, p):
            raise ValueError("poly expert state arrays have inconsistent shapes")
        self.a_n_ = float(f["a_n"])
        self.b_n_ = float(f["b_n"])
        self.alpha_ = float(f["alpha"])
        self.log_evidence_ = float(f["log_evidence"])
        self.features_ = str(f["features"])
        self.y_mean_ = float(f["y_mean"])
        self.y_scale_ = float(f["y_scale"])
        self.powers_, self.coef_, self.coef_cov_ = powers, coef, cov
        self.n_features_in_ = d
        return self
