"""Sparse variational GP expert (gpytorch SVGP) for clusters too large for the exact GP.

Model (Hensman et al. 2013, "Gaussian processes for big data"), in gpytorch's
parts:

- model: ``ApproximateGP`` with a whitened ``VariationalStrategy`` over M
  inducing points (``CholeskyVariationalDistribution``,
  ``learn_inducing_locations=True``), the inducing inputs initialised at the
  k-means centres of the training inputs (seeded; weighted by sample_weight);
  ``ConstantMean`` and the same ARD kernel and priors as the exact GP
  (:func:`~bayes_ccr.ccr.experts.kernels.build_kernel`).
- likelihood: Gaussian, noise σ² >= ``noise_floor``, σ²·w̄/w_i on training
  row i (as the exact GP: weights are relative noise precisions; rows with
  w < 1e-3 dropped).
- objective, ``method="sgpr"`` (default): Titsias' (2009) collapsed bound
  log N(z | 0, Q_ff + Λ) − ½ tr(Λ⁻¹(K_ff − Q_ff)), Q_ff = K_fu K_uu⁻¹ K_uf,
  Λ = diag(σ²·w̄/w_i), plus the log-priors, maximised over the kernel, the
  mean and the noise by L-BFGS (strong Wolfe line search, at most
  ``max_iter`` iterations) on a seeded subset of at most ``hyper_subset``
  rows, the inducing inputs kept at their k-means centres (learning them too
  gave the same held-out CRPS on the benchmark function at 1.3x the time);
  then the optimal q(u) of the bound is computed in
  closed form on **all** rows (in chunks, O(n M²)): whitened, u = L v,
  q(v) = N(B⁻¹A Λ^{-1/2} z, B⁻¹), A = L⁻¹K_uf Λ^{-1/2}, B = I + A Aᵀ.  It
  is set as the variational distribution, so prediction, saving and the lean
  form are those of the SVGP below.  Deterministic given ``random_state``,
  and about 30x faster than the stochastic fit on 10,000 rows.
- objective, ``method="svgp"``: ``VariationalELBO`` with ``num_data`` = the
  number of rows kept, maximised by Adam on minibatches of ``batch_size``
  rows for at most ``n_steps`` steps (early stop when the mean ELBO of the
  last 100 steps improves by less than ``tol`` per row on the 100 before);
  minibatch order from a torch.Generator seeded by ``random_state``.

The predictive is gpytorch's ``likelihood(model(x))``: latent SVGP variance
plus σ². ``predict_moments_torch`` calls gpytorch (differentiable);
``predict_moments`` is a numpy path with the same formulas (whitened
strategy, L = chol(K_uu + jitter)): with T = K_xu L⁻ᵀ (n, M),

    mean = c + T m,   latent var = k(x, x) + jitter + rowsum((T S) ∘ T) − rowsum(T ∘ T),

m, S the whitened variational mean and covariance; L⁻¹, m and S are cached
at fit / ``from_state``.  The two paths agree to about 1e-10 (tested).

Speed of the numpy path (issue 15): L⁻ᵀ is upper triangular and S = R Rᵀ is
kept by gpytorch as its lower Cholesky factor R, so T and T R are two
triangular products (BLAS ``dtrmm``, half the flops of a full product each),
rowsum((T S) ∘ T) is computed as rowsum((T R)²), the kernel's outputscale is
folded into L⁻ᵀ, and K_xu comes from
:func:`~bayes_ccr.ccr.experts.kernels.unit_cross_kernel` in the layout dtrmm
takes.  Same mathematics, other rounding: against the two full products the
moments moved by 2e-11 relative on the benchmark's 128-point experts, the
size of either form's own error against an 80-bit evaluation (1.7e-11 and
2.4e-11); 23 -> 15 ms of CPU per 10,000 rows and expert.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, ClassVar, Self

import numpy as np
from scipy.linalg import solve_triangular
from scipy.linalg.blas import dtrmm

from bayes_ccr.ccr.experts.base import (
    Expert,
    check_at_least,
    check_positive,
    check_X,
    check_X_torch,
    weighted_standardisation,
)
from bayes_ccr.ccr.experts.gp_prior import (
    center_json,
    check_gp_params,
    hyperparameter_dict,
    prior_iterations,
    standardised_center,
    training_tensors,
    weighted_likelihood,
)
from bayes_ccr.ccr.experts.kernels import (
    cross_kernel_points,
    kernel_numpy,
    unit_cross_kernel,
)
from bayes_ccr.ccr.experts.sparse_fit import (
    fit_sgpr,
    fit_svgp,
    set_optimal_q,
    svgp_model,
    variational_jitter,
)
from bayes_ccr.ccr.experts.torch_utils import (
    arrays_to_state_dict,
    state_dict_to_arrays,
    torch_seed,
)

if TYPE_CHECKING:
    import numpy.typing as npt
    import torch

__all__ = ["SparseGPExpert"]

_METHODS = ("sgpr", "svgp")


@dataclass(eq=False, kw_only=True)
class SparseGPExpert(Expert):
    """Sparse variational GP expert; predictive moments include observation noise.

    Parameters
    ----------
    n_inducing : int, default 128
        Number of inducing points M (at most the number of training rows).
    kernel : {"matern52", "rbf"}, default "matern52"
        ARD kernel, as for the exact GP.
    noise_floor : float, default 1e-4
        Smallest noise variance, in units of the standardised y.
    method : {"sgpr", "svgp"}, default "sgpr"
        Collapsed bound with L-BFGS and the closed-form q(u), or the
        stochastic ELBO with Adam on minibatches (module docstring).
    max_iter : int, default 30
        L-BFGS iterations (``"sgpr"``; 30 and 50 gave the same held-out CRPS
        on the benchmark function).
    hyper_subset : int, default 500
        Rows (a seeded subset) the ``"sgpr"`` hyper-parameters and inducing
        inputs are learned on; q(u) then conditions on every row.
    n_steps : int, default 600
        Most Adam steps (``"svgp"``).
    batch_size : int, default 256
        Minibatch size (``"svgp"``).
    lr : float, default 0.03
        Adam learning rate (``"svgp"``).
    tol : float, default 1e-4
        Early-stopping threshold of ``"svgp"`` (ELBO per row per 100 steps).
    prior_center, prior_width, warm_max_iter :
        The shared prior around another GP's hyper-parameters and the
        iterations from that warm start, as for
        :class:`~bayes_ccr.ccr.experts.gp.GPExpert`.
    random_state : int, Generator or None
        Seeds the k-means initialisation, the subset and the minibatch order.

    Attributes
    ----------
    noise_ : float
        Fitted noise variance σ² in y units.
    elbo_ : list of float
        ``"svgp"``: ELBO per 100 steps; ``"sgpr"``: the collapsed bound at the
        start and at the end (per row, standardised y), for diagnostics.
    """

    name: ClassVar[str] = "sparse_gp"

    n_inducing: int = 128
    kernel: str = "matern52"
    noise_floor: float = 1e-4
    method: str = "sgpr"
    max_iter: int = 30
    hyper_subset: int = 500
    n_steps: int = 600
    batch_size: int = 256
    lr: float = 0.03
    tol: float = 1e-4
    prior_center: dict[str, Any] | None = field(
        default=None, metadata={"json": center_json}
    )
    prior_width: float = 0.5
    warm_max_iter: int = 20
    random_state: int | np.random.Generator | None = None

    @property
    def min_samples(self) -> int:
        """10 rows: below that an exact GP or a polynomial is the right tool."""
        return 10

    def _check_params(self) -> None:
        check_gp_params(self)
        check_at_least("n_inducing", self.n_inducing, 1)
        check_at_least("n_steps", self.n_steps, 1)
        check_at_least("batch_size", self.batch_size, 1)
        check_positive("lr", self.lr)
        if self.method not in _METHODS:
            raise ValueError(f"method must be one of {_METHODS}, got {self.method!r}")
        if not self.tol >= 0:
            raise ValueError(f"tol must be >= 0, got {self.tol!r}")

    def hyperparameters(self) -> dict[str, Any]:
        """Fitted lengthscales (d,), outputscale and noise, in the units of y."""
        self._check_fitted()
        c = self._np
        return hyperparameter_dict(
            c["lengthscale"], c["outputscale"], self.y_scale_, self.noise_
        )

    def _fit(self, Xa: np.ndarray, ya: np.ndarray, w: np.ndarray) -> None:
        """Fit by the collapsed bound (``"sgpr"``) or the stochastic ELBO.

        ``sample_weight`` w_i sets the noise of row i to σ²·w̄/w_i; rows with
        w < 1e-3 are dropped, so 0/1 weights fit exactly the subset.
        """
        import torch
        from sklearn.cluster import KMeans

        Xk, yk, wk = self._kept_rows(Xa, ya, w)
        n = Xk.shape[0]
        self.y_mean_, self.y_scale_ = weighted_standardisation(yk, wk)
        seed = torch_seed(self.random_state)
        # No more inducing points than distinct rows: duplicates make K_uu singular.
        m = min(int(self.n_inducing), int(np.unique(Xk, axis=0).shape[0]))
        sub = np.arange(n)
        if self.method == "sgpr" and n > int(self.hyper_subset):
            rng = np.random.default_rng(seed)
            sub = np.sort(rng.choice(n, int(self.hyper_subset), replace=False))
            m = min(m, int(np.unique(Xk[sub], axis=0).shape[0]))
        km = KMeans(n_clusters=m, n_init=1, random_state=seed % (2**32))
        km.fit(Xk[sub], sample_weight=wk[sub])
        inducing = torch.as_tensor(km.cluster_centers_, dtype=torch.float64)
        kc, nc = standardised_center(self.prior_center, self.y_scale_)
        train_x, train_z, train_w = training_tensors(
            Xk, yk, wk, self.y_mean_, self.y_scale_
        )
        # gpytorch jitters the initial variational mean with the global torch
        # RNG: seed it, inside fork_rng so the caller's stream is untouched.
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            lik = weighted_likelihood(float(self.noise_floor), nc, self.prior_width)
            model = svgp_model(inducing, self.kernel, kc, self.prior_width)
            model.train()
            lik.train()
            if self.method == "sgpr":
                s_ = torch.as_tensor(sub)
                iters = prior_iterations(
                    self.max_iter, self.warm_max_iter, self.prior_center
                )
                trace = fit_sgpr(
                    model, lik, train_x[s_], train_z[s_], train_w[s_], iters
                )
                set_optimal_q(model, lik, train_x, train_z, train_w)
            else:
                trace = fit_svgp(
                    model,
                    lik,
                    train_x,
                    train_z,
                    train_w,
                    seed=seed,
                    lr=self.lr,
                    batch_size=self.batch_size,
                    n_steps=self.n_steps,
                    tol=self.tol,
                )
        self.elbo_ = trace
        self._set_fitted(model, lik)

    def _set_fitted(self, model: Any, lik: Any) -> None:
        model.eval()
        lik.eval()
        for p in [*model.parameters(), *lik.parameters()]:
            p.requires_grad_(False)
        self.model_ = model
        self.likelihood_ = lik
        self.noise_ = float(lik.noise.reshape(())) * self.y_scale_**2
        self.inducing_points_ = (
            model.variational_strategy.inducing_points.detach().numpy().copy()
        )
        self._set_numpy_cache()

    def _set_numpy_cache(self) -> None:
        """Cache what the numpy predictive needs (see the module docstring)."""
        import torch
        from linear_operator.utils.cholesky import psd_safe_cholesky

        model, strategy = self.model_, self.model_.variational_strategy
        kern = model.covar_module
        jitter = variational_jitter(strategy)
        Z = self.inducing_points_
        lengthscale = kern.base_kernel.lengthscale.detach().numpy().ravel().copy()
        outputscale = float(kern.outputscale.reshape(()))
        K_uu = kernel_numpy(self.kernel, Z, Z, lengthscale, outputscale)
        K_uu[np.diag_indices_from(K_uu)] += jitter
        # gpytorch's own safe Cholesky (adds more jitter only if this fails).
        L = psd_safe_cholesky(torch.as_tensor(K_uu)).numpy()
        dist = strategy.variational_distribution
        center = Z.mean(axis=0)
        self.__dict__.pop("_torch_cache", None)  # rebuilt from _np on first use
        L_inv_T = solve_triangular(L, np.eye(L.shape[0]), lower=True).T.copy()
        m = dist.mean.detach().numpy().astype(np.float64, copy=True)
        S = dist.covariance_matrix.detach().numpy().astype(np.float64, copy=True)
        # S = R Rᵀ with R the distribution's own lower Cholesky factor (what
        # gpytorch multiplies out for covariance_matrix).
        chol = strategy._variational_distribution.chol_variational_covar
        R = np.tril(chol.detach().numpy().astype(np.float64))
        self._np = {
            "center": center,
            "inducing": Z,
            "lengthscale": lengthscale,
            "outputscale": outputscale,
            "jitter": jitter,
            "L_inv_T": L_inv_T,
            "m": m,
            "S": S,
            "const": float(model.mean_module.constant.reshape(())),
            "noise": float(self.likelihood_.noise.reshape(())),
            # The fast numpy path's forms (module docstring), Fortran order
            # for dtrmm.
            "points": cross_kernel_points(self.kernel, Z, lengthscale, center),
            "U_os": np.asfortranarray(outputscale * L_inv_T),
            "R": np.asfortranarray(R),
        }

    def predict_moments_torch(
        self, X: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Predictive mean and variance (latent + noise), differentiable in X.

        The same cached formulas as the numpy path, in torch: a planning rollout
        calls this once per step and gpytorch's own predictive costs several
        milliseconds a call (it rebuilds the whitened strategy every time).
        """
        import torch

        self._check_fitted()
        Xt = check_X_torch(X, self.n_features_in_)
        c = self._np
        t = self.__dict__.get("_torch_cache")
        if t is None:
            t = {
                k: torch.as_tensor(np.asarray(v)) for k, v in c.items() if k != "kernel"
            }
            self.__dict__["_torch_cache"] = t
        A = (Xt - t["center"]) / t["lengthscale"]
        B = (t["inducing"] - t["center"]) / t["lengthscale"]
        d2 = (
            (A * A).sum(1)[:, None] + (B * B).sum(1)[None, :] - 2.0 * A @ B.T
        ).clamp_min(0.0)
        if self.kernel == "rbf":
            K_xu = c["outputscale"] * torch.exp(-0.5 * d2)
        else:
            # sqrt'(0) is infinite: a floor far below rounding keeps gradients finite.
            r = math.sqrt(5.0) * torch.sqrt(d2 + 1e-300)
            K_xu = c["outputscale"] * (1.0 + r + (5.0 / 3.0) * d2) * torch.exp(-r)
        T = K_xu @ t["L_inv_T"]
        mean_z = c["const"] + T @ t["m"]
        quad = ((T @ t["S"]) * T).sum(1) - (T * T).sum(1)
        var_z = c["outputscale"] + c["jitter"] + quad + c["noise"]
        return self.y_mean_ + self.y_scale_ * mean_z, self.y_scale_**2 * var_z

    def predict_moments(self, X: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Predictive mean and variance (noise included), numpy float64 (n,)."""
        self._check_fitted()
        Xa = check_X(X, self.n_features_in_)
        c = self._np
        means, variances = [], []
        for start in range(0, max(Xa.shape[0], 1), 4096):
            # K_xu / outputscale, (n, M) in Fortran order.
            K = unit_cross_kernel(
                self.kernel,
                Xa[start : start + 4096],
                c["points"],
                c["lengthscale"],
                c["center"],
            )
            # T = K_xu L⁻ᵀ = (K_xu / os)(os L⁻ᵀ), (K_uu^{-1/2} K_ux)ᵀ, in place.
            T = dtrmm(1.0, c["U_os"], K, side=1, lower=0, overwrite_b=1)
            mean_z = c["const"] + T @ c["m"]
            tt = np.einsum("ij,ij->i", T, T)
            TR = dtrmm(1.0, c["R"], T, side=1, lower=1, overwrite_b=1)  # T R
            quad = np.einsum("ij,ij->i", TR, TR) - tt  # rowsum((T S) ∘ T − T ∘ T)
            var_z = c["outputscale"] + c["jitter"] + quad + c["noise"]
            means.append(self.y_mean_ + self.y_scale_ * mean_z)
            variances.append(self.y_scale_**2 * var_z)
        return np.concatenate(means), np.concatenate(variances)

    def get_state(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        """(meta, arrays): model and likelihood parameters."""
        self._check_fitted()
        fitted = self._scaling_meta(elbo=list(self.elbo_))
        meta = self._state_meta(n_features_in=int(self.n_features_in_), fitted=fitted)
        arrays = state_dict_to_arrays(self.model_.state_dict(), "model:")
        arrays.update(state_dict_to_arrays(self.likelihood_.state_dict(), "lik:"))
        return meta, arrays

    @classmethod
    def from_state(cls, meta: dict[str, Any], arrays: dict[str, np.ndarray]) -> Self:
        """Rebuild the fitted sparse GP from :meth:`get_state`'s output."""
        import torch

        self = cls._unfitted_from(meta)
        d = int(meta["n_features_in"])
        f = meta["fitted"]
        self._set_scaling(f)
        self.elbo_ = [float(v) for v in f["elbo"]]
        key = "model:variational_strategy.inducing_points"
        if key not in arrays or np.ndim(arrays[key]) != 2 or arrays[key].shape[1] != d:
            raise ValueError("sparse_gp expert state: inducing points missing or wrong")
        kc, nc = standardised_center(self.prior_center, self.y_scale_)
        model = svgp_model(
            torch.as_tensor(np.array(arrays[key])), self.kernel, kc, self.prior_width
        )
        model.load_state_dict(arrays_to_state_dict(arrays, "model:"), strict=True)
        lik = weighted_likelihood(float(self.noise_floor), nc, self.prior_width)
        lik.load_state_dict(arrays_to_state_dict(arrays, "lik:"), strict=True)
        self._set_fitted(model, lik)
        self.n_features_in_ = d
        return self
