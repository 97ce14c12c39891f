"""The inverse problem: forward model, observations, noise, prior and bounds.

An :class:`InverseProblem` is everything an inverse method needs and nothing more. It
knows no physics: the forward is a batched callable ``forward(X) -> Y`` with ``X``
shaped ``(n_members, n_params)`` and ``Y`` shaped ``(n_members, n_obs)``.

Priors
------
* Gaussian prior only (``prior_mean``, ``prior_std`` or ``prior_cov``): that Gaussian.
* Box bounds only (``lower`` and ``upper``, both finite for every parameter): uniform on
  the box.
* Gaussian prior and bounds (bounds may be one-sided or infinite for some parameters):
  the Gaussian truncated to the box, i.e. density proportional to the Gaussian inside
  the box and zero outside.

Free space
----------
Every method except the ensemble update itself works on unconstrained coordinates ``z``
mapped to the bounded parameters ``x`` by a bijection, per parameter:

* two finite bounds: ``x = lower + (upper - lower) * sigmoid(z)`` (scaled logit),
* only a lower bound: ``x = lower + exp(z)``,
* only an upper bound: ``x = upper - exp(-z)``,
* no bound: ``x = z``.

Densities in free space include the log-Jacobian ``log |dx/dz|`` so that samplers
targeting ``exp(-potential(z))`` produce draws of the bounded-space posterior.

Ensemble smoothers (``esmda``, ``lm_ies``) also work in free space: their prior ensemble
is drawn from the bounded prior above and mapped to free space, so the Gaussian prior
they assume there is the empirical Gaussian of that transformed ensemble (exact when
there are no bounds). Optimisers maximise the bounded-space density (no Jacobian).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy import stats

Array = npt.NDArray[np.floating[Any]]
SeedLike = int | np.random.Generator | None

_TWO_SIDED, _LOWER, _UPPER, _FREE = 0, 1, 2, 3


def _as_vector(value: Any, n: int, name: str) -> Array:
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    if arr.shape != (n,):
        raise ValueError(
            f"{name} must be a scalar or have shape ({n},); got {arr.shape}"
        )
    return arr


def _cholesky(cov: Array, name: str) -> Array:
    if not np.all(np.isfinite(cov)):
        raise ValueError(f"{name} contains non-finite values")
    if not np.allclose(cov, cov.T, rtol=1e-10, atol=1e-12):
        raise ValueError(f"{name} must be symmetric")
    try:
        return np.linalg.cholesky(cov)
    except np.linalg.LinAlgError:
        raise ValueError(f"{name} must be positive definite") from None


@dataclass(frozen=True, eq=False)
class InverseProblem:
    """A Bayesian inverse problem with a batched forward model.

    Parameters
    ----------
    forward : callable
        ``forward(X) -> Y``, ``X`` a float array of shape (n_members, n_params) in the
        bounded (physical) space, ``Y`` of shape (n_members, n_obs). Rows whose output
        is NaN or inf are failed evaluations for every method (never averaged).
    observations : array_like, shape (n_obs,)
        The data ``d``.
    noise_std : float or array_like of shape (n_obs,), optional
        Standard deviation of independent Gaussian observation noise.
    noise_cov : array_like, shape (n_obs, n_obs), optional
        Full noise covariance ``C_D``. Give one of ``noise_std`` / ``noise_cov``.
    prior_mean : array_like, shape (n_params,), optional
        Mean of the Gaussian prior (before truncation by the bounds).
    prior_std : float or array_like of shape (n_params,), optional
        Independent prior standard deviations; alternative to ``prior_cov``.
    prior_cov : array_like, shape (n_params, n_params), optional
        Full prior covariance.
    lower, upper : float or array_like of shape (n_params,), optional
        Box bounds (``-inf`` / ``inf`` for none). With a Gaussian prior they truncate
        it; without one they define a uniform prior and must then be finite everywhere.
    torch_forward : callable, optional
        Differentiable torch version of ``forward`` with the same shapes (tensors in,
        tensors out). Needed by gradient methods (``nuts``, ``lbfgs``).
    forward_vjp : callable, optional
        ``forward_vjp(X) -> (Y, vjp)``: the numpy forward together with its
        vector-Jacobian product, ``vjp(G) -> dX`` with ``G`` shaped like ``Y`` and
        ``dX[i] = G[i] @ dY[i]/dX[i]`` (rows are independent). Gradient methods use
        it instead of ``torch_forward`` when given: a hand-derived adjoint in numpy
        avoids eager torch's per-operation dispatch on long rollouts.
    log_penalty : callable, optional
        Extra log-density terms ``log_penalty(X) -> (n_members,)`` added to the log
        posterior (e.g. ``-w * energy(X)``, smoothness of controls). It is called with
        numpy arrays, and with torch tensors on the torch path, so write it with
        operations both support (``**``, ``.sum(-1)``, ``abs``, slicing).

    Notes
    -----
    Prior: the Gaussian truncated to the box when both are given, uniform on the box
    when only bounds are, the Gaussian when only it is (see the module docstring).
    The noise is ``N(0, C_D)``: the log-likelihood is
    ``-0.5 * (d - forward(x))^T C_D^{-1} (d - forward(x))`` (constant dropped).
    Log densities are unnormalised.
    """

    forward: Callable[[Array], Any]
    observations: Any
    noise_std: Any = None
    noise_cov: Any = None
    prior_mean: Any = None
    prior_std: Any = None
    prior_cov: Any = None
    lower: Any = None
    upper: Any = None
    torch_forward: Callable[[Any], Any] | None = None
    forward_vjp: Callable[[Array], tuple[Array, Callable[[Array], Array]]] | None = None
    log_penalty: Callable[[Any], Any] | None = None

    # Derived, validated arrays (set in __post_init__).
    _d: Array = field(init=False, repr=False)
    _noise_chol: Array | None = field(init=False, repr=False)  # None: diagonal
    _noise_diag: bool = field(init=False, repr=False)
    _noise_sd: Array = field(init=False, repr=False)
    _mean: Array | None = field(init=False, repr=False)
    _prior_chol: Array | None = field(init=False, repr=False)
    _prior_sd: Array = field(init=False, repr=False)
    _lo: Array = field(init=False, repr=False)
    _hi: Array = field(init=False, repr=False)
    _kind: npt.NDArray[np.int_] = field(init=False, repr=False)
    _torch_cache: dict[Any, dict[str, Any]] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        set_ = functools.partial(object.__setattr__, self)
        set_("_torch_cache", {})
        if not callable(self.forward):
            raise TypeError("forward must be callable: forward(X) -> Y")
        if self.forward_vjp is not None and not callable(self.forward_vjp):
            raise TypeError("forward_vjp must be callable: forward_vjp(X) -> (Y, vjp)")
        d = np.asarray(self.observations, dtype=float)
        if d.ndim != 1 or d.size == 0:
            raise ValueError(
                f"observations must be a non-empty 1-D array; got {d.shape}"
            )
        if not np.all(np.isfinite(d)):
            raise ValueError("observations contain NaN or inf")
        n_obs = d.size
        set_("_d", d)

        # Noise model.
        if (self.noise_std is None) == (self.noise_cov is None):
            raise ValueError("give exactly one of noise_std or noise_cov")
        if self.noise_std is not None:
            sd = _as_vector(self.noise_std, n_obs, "noise_std")
            if not np.all(np.isfinite(sd)) or np.any(sd <= 0):
                raise ValueError("noise_std must be finite and > 0")
            set_("_noise_diag", True)
            set_("_noise_sd", sd)
            # No dense (n_obs, n_obs) factor: a kept problem would carry it.
            set_("_noise_chol", None)
        else:
            cov = np.asarray(self.noise_cov, dtype=float)
            if cov.shape != (n_obs, n_obs):
                raise ValueError(
                    f"noise_cov must have shape ({n_obs}, {n_obs}); got {cov.shape}"
                )
            chol = _cholesky(cov, "noise_cov")
            set_("_noise_diag", False)
            set_("_noise_sd", np.sqrt(np.diag(cov)))
            set_("_noise_chol", chol)

        # Dimension from whatever defines it.
        n_params = None
        for name in ("prior_mean", "prior_cov", "prior_std", "lower", "upper"):
            value = getattr(self, name)
            if value is None:
                continue
            arr = np.asarray(value, dtype=float)
            if arr.ndim >= 1:
                n_params = arr.shape[0]
                break
        if n_params is None or n_params == 0:
            raise ValueError(
                "cannot tell n_params: give prior_mean or lower/upper as arrays"
            )

        # Gaussian prior.
        has_gauss = self.prior_mean is not None
        if has_gauss:
            mean = _as_vector(self.prior_mean, n_params, "prior_mean")
            if not np.all(np.isfinite(mean)):
                raise ValueError("prior_mean contains NaN or inf")
            if (self.prior_std is None) == (self.prior_cov is None):
                raise ValueError(
                    "prior_mean needs exactly one of prior_std or prior_cov"
                )
            if self.prior_std is not None:
                psd = _as_vector(self.prior_std, n_params, "prior_std")
                if not np.all(np.isfinite(psd)) or np.any(psd <= 0):
                    raise ValueError("prior_std must be finite and > 0")
                set_("_prior_sd", psd)
                set_("_prior_chol", None)
            else:
                pcov = np.asarray(self.prior_cov, dtype=float)
                if pcov.shape != (n_params, n_params):
                    raise ValueError(
                        f"prior_cov must have shape ({n_params}, {n_params}); "
                        f"got {pcov.shape}"
                    )
                set_("_prior_chol", _cholesky(pcov, "prior_cov"))
                set_("_prior_sd", np.sqrt(np.diag(pcov)))
            set_("_mean", mean)
        else:
            if self.prior_std is not None or self.prior_cov is not None:
                raise ValueError("prior_std / prior_cov given without prior_mean")
            set_("_mean", None)
            set_("_prior_sd", np.ones(n_params))  # unused without a Gaussian prior
            set_("_prior_chol", None)

        # Bounds.
        lo = (
            np.full(n_params, -np.inf)
            if self.lower is None
            else _as_vector(self.lower, n_params, "lower")
        )
        hi = (
            np.full(n_params, np.inf)
            if self.upper is None
            else _as_vector(self.upper, n_params, "upper")
        )
        if np.any(np.isnan(lo)) or np.any(np.isnan(hi)):
            raise ValueError("lower / upper contain NaN (use -inf / inf for no bound)")
        if np.any(lo == np.inf) or np.any(hi == -np.inf):
            raise ValueError("lower must be < inf and upper > -inf")
        bad = np.flatnonzero(lo >= hi)
        if bad.size:
            raise ValueError(
                f"lower must be < upper; violated for parameters {bad.tolist()}"
            )
        if not has_gauss and not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            missing = np.flatnonzero(~(np.isfinite(lo) & np.isfinite(hi)))
            raise ValueError(
                "without prior_mean the prior is uniform on the box, so lower and "
                "upper "
                f"must be finite; parameters {missing.tolist()} are unbounded"
            )
        kind = np.full(n_params, _FREE)
        fl, fh = np.isfinite(lo), np.isfinite(hi)
        kind[fl & fh] = _TWO_SIDED
        kind[fl & ~fh] = _LOWER
        kind[~fl & fh] = _UPPER
        set_("_lo", lo)
        set_("_hi", hi)
        set_("_kind", kind)
        if self.torch_forward is not None and not callable(self.torch_forward):
            raise TypeError("torch_forward must be callable")
        if self.log_penalty is not None and not callable(self.log_penalty):
            raise TypeError("log_penalty must be callable")

    # ------------------------------------------------------------------ sizes
    @property
    def n_params(self) -> int:
        """Number of parameters."""
        return int(self._lo.size)

    @property
    def n_obs(self) -> int:
        """Number of observations."""
        return int(self._d.size)

    @property
    def d(self) -> Array:
        """Observations as a float array of shape (n_obs,)."""
        return self._d.copy()

    @property
    def bounds(self) -> tuple[Array, Array]:
        """``(lower, upper)`` arrays with ``-inf`` / ``inf`` where unbounded."""
        return self._lo.copy(), self._hi.copy()

    @property
    def has_bounds(self) -> bool:
        """Whether any parameter is bounded."""
        return bool(np.any(self._kind != _FREE))

    @property
    def has_gaussian_prior(self) -> bool:
        """Whether a Gaussian prior (possibly truncated) is given."""
        return self._mean is not None

    @property
    def noise_covariance(self) -> Array:
        """The noise covariance ``C_D``, shape (n_obs, n_obs)."""
        chol = self.noise_chol
        return chol @ chol.T

    @property
    def noise_chol(self) -> Array:
        """Lower Cholesky factor ``L`` of the noise covariance ``C_D = L L^T``."""
        if self._noise_chol is None:
            return np.diag(self._noise_sd)
        return self._noise_chol.copy()

    # ------------------------------------------------------------- transforms
    def to_free(self, x: npt.ArrayLike) -> Array:
        """Map bounded-space parameters ``x`` (..., n_params) to free space."""
        x = np.asarray(x, dtype=float)
        z = x.copy()
        lo, hi, k = self._lo, self._hi, self._kind
        with np.errstate(divide="ignore", invalid="ignore"):
            m = k == _TWO_SIDED
            if np.any(m):
                u = (x[..., m] - lo[m]) / (hi[m] - lo[m])
                z[..., m] = np.log(u) - np.log1p(-u)
            m = k == _LOWER
            if np.any(m):
                z[..., m] = np.log(x[..., m] - lo[m])
            m = k == _UPPER
            if np.any(m):
                z[..., m] = -np.log(hi[m] - x[..., m])
        return z

    def to_bounded(self, z: npt.ArrayLike) -> Array:
        """Map free-space ``z`` (..., n_params) to the bounded space.

        Results are clipped to the closed box, so floating-point saturation of the
        sigmoid can reach a bound but never cross it.
        """
        z = np.asarray(z, dtype=float)
        x = z.copy()
        lo, hi, k = self._lo, self._hi, self._kind
        with np.errstate(over="ignore"):
            m = k == _TWO_SIDED
            if np.any(m):
                x[..., m] = lo[m] + (hi[m] - lo[m]) * _sigmoid(z[..., m])
            m = k == _LOWER
            if np.any(m):
                x[..., m] = lo[m] + np.exp(z[..., m])
            m = k == _UPPER
            if np.any(m):
                x[..., m] = hi[m] - np.exp(-z[..., m])
        return np.clip(x, lo, hi)

    def log_det_jacobian(self, z: npt.ArrayLike) -> Array:
        """``sum_i log |dx_i / dz_i|`` for free-space ``z`` (..., n_params) -> (...)."""
        z = np.asarray(z, dtype=float)
        out = np.zeros(z.shape[:-1])
        lo, hi, k = self._lo, self._hi, self._kind
        m = k == _TWO_SIDED
        if np.any(m):
            zm = z[..., m]
            # log sigmoid(z) + log sigmoid(-z) = -softplus(-z) - softplus(z)
            out += np.sum(
                np.log(hi[m] - lo[m]) - np.logaddexp(0, -zm) - np.logaddexp(0, zm), -1
            )
        m = k == _LOWER
        if np.any(m):
            out += np.sum(z[..., m], -1)
        m = k == _UPPER
        if np.any(m):
            out += np.sum(-z[..., m], -1)
        return out

    # ---------------------------------------------------------------- numpy
    def evaluate(self, x: npt.ArrayLike) -> Array:
        """Call the forward on a batch ``x`` (n_members, n_params), checking shapes.

        Non-finite rows are returned as they are; callers decide what to do.
        """
        x = np.atleast_2d(np.asarray(x, dtype=float))
        if x.shape[-1] != self.n_params:
            raise ValueError(f"x must have {self.n_params} columns; got {x.shape}")
        y = np.asarray(self.forward(x), dtype=float)
        if y.shape != (x.shape[0], self.n_obs):
            raise ValueError(
                f"forward returned shape {y.shape}; "
                f"expected ({x.shape[0]}, {self.n_obs})"
            )
        return y

    def whiten(self, r: npt.ArrayLike) -> Array:
        """Apply ``L^{-1}`` to residuals or data (..., n_obs), ``C_D = L L^T``."""
        r = np.asarray(r, dtype=float)
        if self._noise_diag:
            return r / self._noise_sd
        from scipy.linalg import solve_triangular

        flat = r.reshape(-1, self.n_obs)
        out = solve_triangular(self._noise_chol, flat.T, lower=True).T
        return out.reshape(r.shape)

    def log_likelihood_from_pred(self, y: npt.ArrayLike) -> Array:
        """Gaussian log-likelihood (constant dropped) of predictions (..., n_obs).

        Rows with non-finite predictions give ``-inf``.
        """
        rw = self.whiten(np.asarray(y, dtype=float) - self._d)
        ll = -0.5 * np.sum(rw**2, -1)
        return np.where(np.isfinite(ll), ll, -np.inf)

    def log_prior(self, x: npt.ArrayLike) -> Array:
        """Unnormalised log prior density, bounded space, (..., n_params) -> (...).

        Gaussian (truncated by the bounds when both are given) or uniform on the box;
        ``-inf`` outside the box.
        """
        x = np.asarray(x, dtype=float)
        inside = np.all((x >= self._lo) & (x <= self._hi), -1)
        if self._mean is None:
            lp = np.zeros(x.shape[:-1])
        else:
            dev = x - self._mean
            if self._prior_chol is None:
                w = dev / self._prior_sd
            else:
                from scipy.linalg import solve_triangular

                flat = dev.reshape(-1, self.n_params)
                w = solve_triangular(self._prior_chol, flat.T, lower=True).T.reshape(
                    dev.shape
                )
            lp = -0.5 * np.sum(w**2, -1)
        return np.where(inside, lp, -np.inf)

    def log_posterior(self, x: npt.ArrayLike) -> Array:
        """Unnormalised log posterior in the bounded space for a batch (n, n_params).

        Calls the forward once. Non-finite forward rows give ``-inf``.
        """
        x = np.atleast_2d(np.asarray(x, dtype=float))
        return self.log_posterior_from_pred(x, self.evaluate(x))

    def log_posterior_from_pred(self, x: npt.ArrayLike, y: npt.ArrayLike) -> Array:
        """Log posterior of ``x`` given already computed predictions ``y``."""
        x = np.atleast_2d(np.asarray(x, dtype=float))
        lp = self.log_likelihood_from_pred(y) + self.log_prior(x)
        if self.log_penalty is not None:
            pen = np.asarray(self.log_penalty(x), dtype=float).reshape(-1)
            if pen.shape != lp.shape:
                raise ValueError(
                    f"log_penalty returned shape {pen.shape}; expected {lp.shape}"
                )
            lp = lp + pen
        return np.where(np.isnan(lp), -np.inf, lp)

    def log_density_free(self, z: npt.ArrayLike) -> Array:
        """Log posterior density of free-space ``z`` (n, n_params), with Jacobian."""
        z = np.atleast_2d(np.asarray(z, dtype=float))
        return self.log_posterior(self.to_bounded(z)) + self.log_det_jacobian(z)

    def potential(self, z: npt.ArrayLike) -> Array:
        """Potential energy ``-log p(z | d)`` in free space (n, n_params) -> (n,)."""
        return -self.log_density_free(z)

    def log_density_and_grad_free(
        self, z: npt.ArrayLike
    ) -> tuple[Array, Array, npt.NDArray[np.bool_]]:
        """Free-space log density, its gradient and the failed rows, for a batch.

        See :func:`inference.potential.log_density_and_grad` (uses ``forward_vjp``
        when given, else ``torch_forward``).
        """
        from inference.potential import log_density_and_grad

        return log_density_and_grad(self, z)

    # ---------------------------------------------------------------- torch
    def _torch_consts(self, like: Any) -> dict[str, Any]:
        import torch

        key = (like.dtype, like.device)
        cached = self._torch_cache.get(key)
        if cached is not None:
            return cached

        def t(a: Array) -> Any:
            return torch.as_tensor(a, dtype=like.dtype, device=like.device)

        out: dict[str, Any] = {
            "d": t(self._d),
            "lo": t(np.where(np.isfinite(self._lo), self._lo, 0.0)),
            "hi": t(np.where(np.isfinite(self._hi), self._hi, 0.0)),
            "kind": torch.as_tensor(self._kind, device=like.device),
            "noise_sd": t(self._noise_sd),
        }
        if self._noise_chol is not None:
            out["noise_chol"] = t(self._noise_chol)
        if self._mean is not None:
            out["mean"] = t(self._mean)
            out["prior_sd"] = t(self._prior_sd)
            out["prior_chol"] = (
                None if self._prior_chol is None else t(self._prior_chol)
            )
        self._torch_cache[key] = out  # a cache, not state: values never change
        return out

    def torch_to_bounded(self, z: Any) -> Any:
        """Differentiable free -> bounded map for a torch tensor (..., n_params)."""
        import torch

        c = self._torch_consts(z)
        k = c["kind"]
        two = c["lo"] + (c["hi"] - c["lo"]) * torch.sigmoid(z)
        low = c["lo"] + torch.exp(torch.where(k == _LOWER, z, torch.zeros_like(z)))
        up = c["hi"] - torch.exp(torch.where(k == _UPPER, -z, torch.zeros_like(z)))
        return torch.where(
            k == _TWO_SIDED,
            two,
            torch.where(k == _LOWER, low, torch.where(k == _UPPER, up, z)),
        )

    def torch_log_density_free(self, z: Any) -> Any:
        """Torch log posterior in free space, with Jacobian; (..., n_params) -> (...).

        Needs ``torch_forward``. Non-finite forward outputs give ``-inf``/NaN, which
        samplers treat as rejected proposals.
        """
        import torch
        import torch.nn.functional as F

        if self.torch_forward is None:
            raise ValueError("this method needs InverseProblem(torch_forward=...)")
        c = self._torch_consts(z)
        batch = z.reshape(-1, self.n_params)
        bounded = self.has_bounds
        x = self.torch_to_bounded(batch) if bounded else batch
        y = self.torch_forward(x)
        if not isinstance(y, torch.Tensor) or y.shape != (batch.shape[0], self.n_obs):
            shape = getattr(y, "shape", type(y))
            raise ValueError(
                f"torch_forward returned {shape}; expected a tensor of shape "
                f"({batch.shape[0]}, {self.n_obs})"
            )
        r = y - c["d"]
        if self._noise_diag:
            rw = r / c["noise_sd"]
        else:
            rw = torch.linalg.solve_triangular(c["noise_chol"], r.T, upper=False).T
        lp = -0.5 * (rw**2).sum(-1)
        if self._mean is not None:
            dev = x - c["mean"]
            if c["prior_chol"] is None:
                w = dev / c["prior_sd"]
            else:
                w = torch.linalg.solve_triangular(c["prior_chol"], dev.T, upper=False).T
            lp = lp - 0.5 * (w**2).sum(-1)
        if self.log_penalty is not None:
            pen = self.log_penalty(x)
            if not isinstance(pen, torch.Tensor):
                raise TypeError(
                    "log_penalty must return a torch tensor when called with one "
                    "(it is used on the torch path)"
                )
            lp = lp + pen.reshape(-1)
        if bounded:
            k = c["kind"]
            jac = torch.where(
                k == _TWO_SIDED,
                torch.log(c["hi"] - c["lo"] + (k != _TWO_SIDED).to(z.dtype))
                - F.softplus(-batch)
                - F.softplus(batch),
                torch.where(
                    k == _LOWER, batch, torch.where(k == _UPPER, -batch, 0 * batch)
                ),
            )
            lp = lp + jac.sum(-1)
        return lp.reshape(z.shape[:-1])

    # --------------------------------------------------------------- random
    def sample_prior(self, n: int, seed: SeedLike = None) -> Array:
        """Draw ``n`` parameter vectors from the prior, shape (n, n_params).

        Truncated Gaussian: exact per-coordinate inverse-CDF draws for independent
        priors; rejection sampling for a full covariance (an error if the box holds
        less than 0.1% of the Gaussian's mass).
        """
        rng = np.random.default_rng(seed)
        p, lo, hi = self.n_params, self._lo, self._hi
        if self._mean is None:
            return lo + (hi - lo) * rng.random((n, p))
        if self._prior_chol is None:
            if not self.has_bounds:
                return self._mean + self._prior_sd * rng.standard_normal((n, p))
            a = (lo - self._mean) / self._prior_sd
            b = (hi - self._mean) / self._prior_sd
            u = stats.truncnorm.rvs(a, b, size=(n, p), random_state=rng)
            return np.clip(self._mean + self._prior_sd * u, lo, hi)
        out: list[Array] = []
        got, tried = 0, 0
        while got < n:
            batch = max(2 * (n - got), 256)
            cand = self._mean + rng.standard_normal((batch, p)) @ self._prior_chol.T
            ok = np.all((cand >= lo) & (cand <= hi), -1)
            out.append(cand[ok])
            got += int(ok.sum())
            tried += batch
            if tried > 1000 * n and got < 1e-3 * tried:
                raise ValueError(
                    "the bounds hold too little prior mass for rejection sampling of "
                    "the "
                    "truncated Gaussian prior (acceptance < 0.1%)"
                )
        return np.concatenate(out)[:n]

    def sample_noise(self, n: int, seed: SeedLike = None) -> Array:
        """Draw ``n`` noise vectors ``N(0, C_D)``, shape (n, n_obs)."""
        rng = np.random.default_rng(seed)
        z = rng.standard_normal((n, self.n_obs))
        if self._noise_chol is None:
            return z * self._noise_sd  # the same numbers as z @ diag(sd)
        return z @ self._noise_chol.T

    def initial_free(self) -> Array:
        """A default free-space starting point: the prior mean (or box centre)."""
        if self._mean is None:
            x = 0.5 * (self._lo + self._hi)
        else:
            x = np.clip(self._mean, self._lo, self._hi)
            # A mean on or outside a bound maps to +-inf: step inside.
            span = np.where(np.isfinite(self._hi - self._lo), self._hi - self._lo, 1.0)
            x = np.clip(x, self._lo + 1e-3 * span, self._hi - 1e-3 * span)
        return self.to_free(x)


def _sigmoid(z: Array) -> Array:
    out = np.empty_like(z)
    pos = z >= 0
    out[pos] = 1.0 / (1.0 + np.exp(-z[pos]))
    ez = np.exp(z[~pos])
    out[~pos] = ez / (1.0 + ez)
    return out
