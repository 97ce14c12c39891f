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
mapped to the bounded parameters ``x`` by a bijection per parameter (scaled logit or
probit between two bounds, by ``transform``; ``exp`` on one side; identity;
:mod:`inference.transforms`). Densities in free space
include the log-Jacobian ``log |dx/dz|`` so that samplers targeting
``exp(-potential(z))`` produce draws of the bounded-space posterior.

Ensemble smoothers (``esmda``, ``lm_ies``) also work in free space: their prior ensemble
is drawn from the bounded prior above and mapped to free space, so the Gaussian prior
they assume there is the empirical Gaussian of that transformed ensemble (exact when
there are no bounds). Optimisers maximise the bounded-space density (no Jacobian).

One formula, two backends
-------------------------
The log-likelihood, the Gaussian prior, the transform and its log-Jacobian are written
once over an array backend (:mod:`inference.backend`): the numpy methods give numbers,
the ``torch_*`` methods a differentiable graph from the same lines. The numpy methods
add what only numbers need: ``-inf`` for failed rows and outside the box, and
clipping to the closed box.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy import stats

from inference import transforms, validation
from inference.backend import NUMPY, sigmoid, torch_ops

Array = npt.NDArray[np.floating[Any]]
SeedLike = int | np.random.Generator | None

# The former private names, still imported from here by inference.laplace.
_TWO_SIDED, _LOWER, _UPPER = transforms.TWO_SIDED, transforms.LOWER, transforms.UPPER
_sigmoid = sigmoid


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
    transform : {"logit", "probit"}
        The map of parameters with two finite bounds to free space:
        ``lower + (upper - lower) * sigmoid(z)`` or ``... * Phi(z)`` (standard
        normal CDF). The posterior over ``x`` is the same; the probit gives a
        Gaussian instead of an exponential free-space tail where the density is
        non-zero at a bound (:mod:`inference.transforms`).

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
    transform: str = "logit"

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
    _consts: dict[str, Array] = field(init=False, repr=False)  # what formulas read
    _torch_cache: dict[Any, dict[str, Any]] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        set_ = functools.partial(object.__setattr__, self)
        set_("_torch_cache", {})
        transforms.check_transform(self.transform)
        if not callable(self.forward):
            raise TypeError("forward must be callable: forward(X) -> Y")
        if self.forward_vjp is not None and not callable(self.forward_vjp):
            raise TypeError("forward_vjp must be callable: forward_vjp(X) -> (Y, vjp)")
        d = validation.observations(self.observations)
        set_("_d", d)
        diag, sd, chol = validation.noise(self.noise_std, self.noise_cov, d.size)
        set_("_noise_diag", diag)
        set_("_noise_sd", sd)
        set_("_noise_chol", chol)
        n_params = validation.n_params(
            self.prior_mean, self.prior_cov, self.prior_std, self.lower, self.upper
        )
        mean, psd, pchol = validation.gaussian_prior(
            self.prior_mean, self.prior_std, self.prior_cov, n_params
        )
        set_("_mean", mean)
        set_("_prior_sd", psd)
        set_("_prior_chol", pchol)
        lo, hi = validation.box(self.lower, self.upper, n_params, mean is not None)
        kind = transforms.kinds(lo, hi)
        set_("_lo", lo)
        set_("_hi", hi)
        set_("_kind", kind)
        set_("_consts", self._constants())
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
        return bool(np.any(self._kind != transforms.FREE))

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

    # ------------------------------------------------------------- formulas
    def _constants(self) -> dict[str, Array]:
        """The numpy arrays the formulas read (torch converts them once)."""
        c = transforms.box_constants(self._lo, self._hi, self._kind)
        c["d"] = self._d
        c["noise_sd"] = self._noise_sd
        if self._noise_chol is not None:
            c["noise_chol"] = self._noise_chol
        if self._mean is not None:
            c["mean"] = self._mean
            c["prior_sd"] = self._prior_sd
            if self._prior_chol is not None:
                c["prior_chol"] = self._prior_chol
        return c

    def _in(self, xp: Any) -> dict[str, Any]:
        """:meth:`_constants` in backend ``xp``."""
        return xp.constants(self._consts, self._torch_cache)

    def _whiten(self, r: Any, c: dict[str, Any], xp: Any) -> Any:
        """``L^{-1} r`` per row, ``C_D = L L^T``."""
        if self._noise_diag:
            return r / c["noise_sd"]
        return xp.solve_lower(c["noise_chol"], r)

    def _log_likelihood(self, y: Any, c: dict[str, Any], xp: Any) -> Any:
        """``-0.5 |L^{-1}(y - d)|^2`` per row (constant dropped)."""
        rw = self._whiten(y - c["d"], c, xp)
        return -0.5 * (rw**2).sum(-1)

    def _whiten_prior(self, dev: Any, c: dict[str, Any], xp: Any) -> Any:
        """``L_p^{-1} (x - m)`` per row, ``C = L_p L_p^T``; needs a Gaussian prior."""
        if self._prior_chol is None:
            return dev / c["prior_sd"]
        return xp.solve_lower(c["prior_chol"], dev)

    def _log_gaussian_prior(self, x: Any, c: dict[str, Any], xp: Any) -> Any:
        """``-0.5 (x - m)^T C^{-1} (x - m)`` per row; needs a Gaussian prior."""
        w = self._whiten_prior(x - c["mean"], c, xp)
        return -0.5 * (w**2).sum(-1)

    def _log_penalty(self, x: Any, n: int, xp: Any) -> Any:
        """``log_penalty(x)`` as a flat array of ``n`` rows, checked."""
        assert self.log_penalty is not None
        pen = xp.result(self.log_penalty(x), "log_penalty").reshape(-1)
        if tuple(pen.shape) != (n,):
            raise ValueError(
                f"log_penalty returned shape {tuple(pen.shape)}; expected ({n},)"
            )
        return pen

    # ------------------------------------------------------------- transforms
    def to_free(self, x: npt.ArrayLike) -> Array:
        """Map bounded-space parameters ``x`` (..., n_params) to free space."""
        x = np.asarray(x, dtype=float)
        return transforms.to_free(x, self._lo, self._hi, self._kind, self.transform)

    def to_bounded(self, z: npt.ArrayLike) -> Array:
        """Map free-space ``z`` (..., n_params) to the bounded space.

        Results are clipped to the closed box, so floating-point saturation of the
        sigmoid or ``Phi`` can reach a bound but never cross it.
        """
        z = np.asarray(z, dtype=float)
        if not self.has_bounds:
            return z.copy()
        with np.errstate(over="ignore"):
            x = transforms.to_bounded(z, self._consts, NUMPY, self.transform)
        return np.clip(x, self._lo, self._hi)

    def log_det_jacobian(self, z: npt.ArrayLike) -> Array:
        """``sum_i log |dx_i / dz_i|`` for free-space ``z`` (..., n_params) -> (...)."""
        z = np.asarray(z, dtype=float)
        return np.asarray(
            transforms.log_det_jacobian(z, self._consts, NUMPY, self.transform)
        )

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
        return self._whiten(np.asarray(r, dtype=float), self._consts, NUMPY)

    def log_likelihood_from_pred(self, y: npt.ArrayLike) -> Array:
        """Gaussian log-likelihood (constant dropped) of predictions (..., n_obs).

        Rows with non-finite predictions give ``-inf``.
        """
        ll = self._log_likelihood(np.asarray(y, dtype=float), self._consts, NUMPY)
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
            lp = self._log_gaussian_prior(x, self._consts, NUMPY)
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
            lp = lp + self._log_penalty(x, lp.shape[0], NUMPY)
        return np.where(np.isnan(lp), -np.inf, lp)

    def log_density_free(self, z: npt.ArrayLike) -> Array:
        """Log posterior density of free-space ``z`` (n, n_params), with Jacobian."""
        z = np.atleast_2d(np.asarray(z, dtype=float))
        return self.log_posterior(self.to_bounded(z)) + self.log_det_jacobian(z)

    def potential(self, z: npt.ArrayLike) -> Array:
        """Potential energy ``-log p(z | d)`` in free space (n, n_params) -> (n,)."""
        return -self.log_density_free(z)

    # ---------------------------------------------------------------- torch
    def torch_to_bounded(self, z: Any) -> Any:
        """Differentiable free -> bounded map for a torch tensor (..., n_params)."""
        xp = torch_ops(z)
        return transforms.to_bounded(z, self._in(xp), xp, self.transform)

    def torch_log_density_free(self, z: Any, *, jacobian: bool = True) -> Any:
        """Torch log posterior in free space, with Jacobian; (..., n_params) -> (...).

        Needs ``torch_forward``. Non-finite forward outputs give ``-inf``/NaN, which
        samplers treat as rejected proposals. ``jacobian=False`` leaves out the
        log-Jacobian: the bounded-space log posterior at ``to_bounded(z)``, which the
        optimisers maximise.
        """
        import torch

        if self.torch_forward is None:
            raise ValueError("this method needs InverseProblem(torch_forward=...)")
        xp = torch_ops(z)
        c = self._in(xp)
        batch = z.reshape(-1, self.n_params)
        bounded = self.has_bounds
        x = transforms.to_bounded(batch, c, xp, self.transform) if bounded else batch
        y = self.torch_forward(x)
        if not isinstance(y, torch.Tensor) or y.shape != (batch.shape[0], self.n_obs):
            shape = getattr(y, "shape", type(y))
            raise ValueError(
                f"torch_forward returned {shape}; expected a tensor of shape "
                f"({batch.shape[0]}, {self.n_obs})"
            )
        lp = self._log_likelihood(y, c, xp)
        if self._mean is not None:
            lp = lp + self._log_gaussian_prior(x, c, xp)
        if self.log_penalty is not None:
            lp = lp + self._log_penalty(x, batch.shape[0], xp)
        if bounded and jacobian:
            lp = lp + transforms.log_det_jacobian(batch, c, xp, self.transform)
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
