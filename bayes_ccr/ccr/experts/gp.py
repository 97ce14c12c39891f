"""Exact Gaussian-process expert (gpytorch), hyper-parameters by marginal likelihood.

Model (gpytorch's split: model / likelihood / objective kept apart):

- model: ``ExactGP`` with ``ConstantMean`` and
  ``ScaleKernel(MaternKernel(nu=2.5, ard_num_dims=d))`` (``kernel="rbf"`` for
  the squared exponential). Matérn 5/2 is the default because the RBF's
  infinite smoothness makes it over-confident between the regimes of building
  data (heating on/off), while 5/2 is still twice differentiable, so the
  torch path has gradients for NUTS.
- likelihood: Gaussian, noise σ² >= ``noise_floor`` (in standardised-y
  units); on training row i the noise is σ²·w̄/w_i, with w_i the sample
  weight (EM responsibility) and w̄ their mean: weights are relative noise
  precisions, as in weighted least squares. Scaling all weights changes
  nothing, and σ² then estimates the weighted noise Σw r²/Σw, as the EM
  M-step's weighted likelihood does. Rows with w < 1e-3 are dropped.
- objective: ``ExactMarginalLogLikelihood`` plus the log-priors (MAP type-II),
  maximised by L-BFGS (strong Wolfe line search) for at most ``max_iter``
  iterations from a fixed initialisation. On clusters above
  ``hyper_subset`` rows (default 300) the hyper-parameters are learned on a
  random subset of that size (drawn from ``random_state``), since each
  gradient costs O(n³); the predictive then conditions on every row.

Priors, chosen for robustness on small clusters (inputs min-max scaled to
[0, 1], y standardised internally): lengthscale LogNormal(√2 + ½ log d, √3)
(the dimension-scaled prior of Hvarfner et al. 2024, BoTorch's default),
outputscale Gamma(2, 0.15), noise Gamma(1.1, 0.05) (BoTorch's); the
lengthscales start at 0.5·√d clipped to [0.2, 2], the noise at 0.1.
Shared strength (``prior_center``, what the estimator passes a cluster's GP):
log-normal priors of log-sd ``prior_width`` centred on another GP's
hyper-parameters (the GP of all rows), started there, with at most
``warm_max_iter`` iterations.

Predictions are computed exactly from a Cholesky factor of the training
covariance (no CG / Lanczos, no fast_pred_var), in float64, and equal
gpytorch's ``likelihood(model(x))`` (tested). ``predict_moments`` is a numpy
path (:func:`~bayes_ccr.ccr.experts.kernels.kernel_scaled` with the fitted
hyper-parameters, α = K⁻¹(z − m) and the Cholesky factor L cached at fit /
``from_state``, one
``scipy.linalg.solve_triangular`` per call); ``predict_moments_torch`` is the
differentiable torch path; the two agree to about 1e-10 (tested). The
variance costs O(n · n_train²) per call whatever the implementation (the
solve L⁻¹K(X_train, x)); measured faster than a product with a cached K⁻¹
(see ``benchmarks/bench_experts.py``). On one core that is about 1 ms per
100 rows at 500 training rows and 15 ms at 1,500: where a caller needs many
small predictions (a controller's rollouts), the sparse GP's O(n · M²) is the
cheaper expert (about 0.3 ms per 100 rows).

Size limit: above ``max_exact_samples`` rows (default 500) the exact GP's
O(n³) fit is replaced, with a :class:`LargeClusterWarning`, by the sparse GP
(:class:`~bayes_ccr.ccr.experts.sparse_gp.SparseGPExpert`, Titsias' SGPR with
128 inducing points by default); the expert keeps the name "gp" and delegates
to it.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, ClassVar, Self

import numpy as np
from scipy.linalg import solve_triangular

from bayes_ccr.ccr.experts.base import (
    Expert,
    check_at_least,
    check_X,
    check_X_torch,
    weighted_standardisation,
)
from bayes_ccr.ccr.experts.gp_prior import (
    center_json,
    check_gp_params,
    hyperparameter_dict,
    prior_forward,
    prior_iterations,
    prior_modules,
    standardised_center,
    training_tensors,
    weighted_likelihood,
)
from bayes_ccr.ccr.experts.kernels import kernel_scaled
from bayes_ccr.ccr.experts.sparse_gp import SparseGPExpert
from bayes_ccr.ccr.experts.torch_utils import (
    arrays_to_state_dict,
    state_dict_to_arrays,
)

if TYPE_CHECKING:
    import numpy.typing as npt
    import torch

__all__ = ["GPExpert", "LargeClusterWarning"]


class LargeClusterWarning(UserWarning):
    """An exact GP was asked to fit more rows than ``max_exact_samples``."""


def _exact_model(
    train_x: torch.Tensor,
    train_y: torch.Tensor,
    lik: Any,
    kernel: str,
    center: dict[str, Any] | None = None,
    width: float = 0.5,
):
    import gpytorch

    class ExactGPModel(gpytorch.models.ExactGP):
        def __init__(self) -> None:
            super().__init__(train_x, train_y, lik)
            self.mean_module, self.covar_module = prior_modules(
                kernel, train_x.shape[1], center, width
            )

        def forward(self, x: torch.Tensor) -> Any:
            return prior_forward(self, x)

    return ExactGPModel().double()


@dataclass(eq=False, kw_only=True)
class GPExpert(Expert):
    """Exact GP expert; predictive moments include the observation noise.

    Parameters
    ----------
    kernel : {"matern52", "rbf"}, default "matern52"
        Stationary ARD kernel (see the module docstring for why Matérn 5/2).
    noise_floor : float, default 1e-4
        Smallest noise variance, in units of the standardised y.
    max_iter : int, default 50
        L-BFGS iterations for the hyper-parameters.
    hyper_subset : int, default 300
        Most rows used to learn the hyper-parameters (a seeded random subset;
        300 of 500 rows cost a quarter of the time and about 1 % of held-out
        CRPS, measured on a smooth 12-input function).
    max_exact_samples : int, default 500
        Above this many training rows, switch to the sparse GP with a warning
        (its predictive costs O(M²) a row against the exact GP's O(n²): a
        planning rollout calls it 96 times per plan).
    random_state : int, Generator or None
        Seeds the hyper-parameter subset and the sparse GP a large cluster
        switches to; the fit is deterministic on clusters of at most
        ``hyper_subset`` rows whatever it is.
    sparse_params : dict or None
        Keyword arguments for that sparse GP.
    prior_center : dict or None
        Shared strength across clusters: ``{"lengthscale": (d,), "outputscale":
        float, "noise": float}`` in the units of y (what
        :meth:`hyperparameters` of another GP returns, e.g. the GP of all
        rows).  The priors become log-normal around these values (log-sd
        ``prior_width``) and the optimiser starts there, so a small cluster's
        GP stays near the global one unless its rows say otherwise.
        ``None``: the default priors of the module docstring.
    prior_width : float, default 0.5
        Log-sd of those priors.
    warm_max_iter : int, default 20
        L-BFGS iterations when started at ``prior_center`` (a warm start near
        the optimum: 20 gave the CRPS of 50 at a third of the time).

    Attributes
    ----------
    noise_ : float
        Fitted noise variance σ² in y units (the predictive adds it).
    lengthscale_ : ndarray (n_features_in_,)
        Fitted ARD lengthscales (inputs as given).
    delegate_ : SparseGPExpert or None
        The sparse GP used instead for a large cluster.
    """

    name: ClassVar[str] = "gp"

    kernel: str = "matern52"
    noise_floor: float = 1e-4
    max_iter: int = 50
    hyper_subset: int = 300
    max_exact_samples: int = 500
    random_state: int | np.random.Generator | None = None
    sparse_params: dict[str, Any] | None = None
    prior_center: dict[str, Any] | None = field(
        default=None, metadata={"json": center_json}
    )
    prior_width: float = 0.5
    warm_max_iter: int = 20

    @property
    def min_samples(self) -> int:
        """3 rows: fewer cannot inform a mean, a scale and a noise level."""
        return 3

    def _check_params(self) -> None:
        check_gp_params(self)
        check_at_least("max_exact_samples", self.max_exact_samples, self.min_samples)

    def hyperparameters(self) -> dict[str, Any]:
        """Fitted lengthscales (d,), outputscale and noise, in the units of y.

        What ``prior_center`` of another GP takes (the shared prior).
        """
        self._check_fitted()
        if self.delegate_ is not None:
            return self.delegate_.hyperparameters()
        return hyperparameter_dict(
            self.lengthscale_, self._np["outputscale"], self.y_scale_, self.noise_
        )

    def _fit(self, Xa: np.ndarray, ya: np.ndarray, w: np.ndarray) -> None:
        """Fit the hyper-parameters by MAP type-II and cache the Cholesky factor.

        ``sample_weight`` w_i sets the noise of row i to σ²·w̄/w_i; rows with
        w < 1e-3 are dropped, so 0/1 weights fit exactly the subset.
        """
        import gpytorch
        import torch

        Xk, yk, wk = self._kept_rows(Xa, ya, w)
        self.delegate_: SparseGPExpert | None = None
        if yk.size > int(self.max_exact_samples):
            warnings.warn(
                f"{yk.size} rows exceed max_exact_samples="
                f"{self.max_exact_samples} of the exact GP; fitting the sparse "
                "variational GP ('sparse_gp') instead",
                LargeClusterWarning,
                stacklevel=2,
            )
            params: dict[str, Any] = {
                "kernel": self.kernel,
                "noise_floor": self.noise_floor,
                "prior_center": self.prior_center,
                "prior_width": self.prior_width,
                "warm_max_iter": self.warm_max_iter,
            }
            params.update(self.sparse_params or {})
            self.delegate_ = SparseGPExpert(random_state=self.random_state, **params)
            self.delegate_.fit(Xa, ya, w)
            return
        self.y_mean_, self.y_scale_ = weighted_standardisation(yk, wk)
        train_x, train_z, train_w = training_tensors(
            Xk, yk, wk, self.y_mean_, self.y_scale_
        )
        sub = np.arange(train_x.shape[0])
        if sub.size > int(self.hyper_subset):
            rng = np.random.default_rng(self.random_state)
            sub = np.sort(rng.choice(sub.size, int(self.hyper_subset), replace=False))
        hx, hz, hw = train_x[sub], train_z[sub], train_w[sub]
        kc, nc = standardised_center(self.prior_center, self.y_scale_)
        lik = weighted_likelihood(float(self.noise_floor), nc, self.prior_width)
        model = _exact_model(hx, hz, lik, self.kernel, kc, self.prior_width)
        model.train()
        lik.train()
        mll = gpytorch.mlls.ExactMarginalLogLikelihood(lik, model)
        opt = torch.optim.LBFGS(
            model.parameters(),
            lr=1.0,
            max_iter=prior_iterations(
                self.max_iter, self.warm_max_iter, self.prior_center
            ),
            line_search_fn="strong_wolfe",
        )

        def closure() -> torch.Tensor:
            opt.zero_grad()
            loss = -mll(model(hx), hz, weights=hw)
            loss.backward()
            return loss

        with gpytorch.settings.max_cholesky_size(10**9):
            opt.step(closure)
            final = -mll(model(hx), hz, weights=hw)
        self.neg_mll_ = float(final.detach())
        model.set_train_data(inputs=train_x, targets=train_z, strict=False)
        self._set_fitted(model, train_x, train_z, train_w)

    def _set_fitted(
        self,
        model: Any,
        train_x: torch.Tensor,
        train_z: torch.Tensor,
        train_w: torch.Tensor,
    ) -> None:
        """Freeze the model and cache L (Cholesky) and α = K⁻¹(z - m)."""
        import torch

        model.eval()
        model.likelihood.eval()
        for p in model.parameters():
            p.requires_grad_(False)
        self.model_ = model
        self._train_x = train_x
        self._train_z = train_z
        self._train_w = train_w
        with torch.no_grad():
            noise = model.likelihood.noise.reshape(())
            K = model.covar_module(train_x).to_dense()
            K = K + torch.diag(noise / train_w)
            self._chol = torch.linalg.cholesky(K)
            resid = (train_z - model.mean_module.constant.reshape(())).unsqueeze(-1)
            self._alpha = torch.cholesky_solve(resid, self._chol).squeeze(-1)
        self.noise_ = float(noise) * self.y_scale_**2
        self.lengthscale_ = (
            model.covar_module.base_kernel.lengthscale.detach().numpy().ravel().copy()
        )
        # Numpy prediction cache: everything that depends on the training data.
        tx = train_x.numpy()
        center = tx.mean(axis=0)
        scaled = (tx - center) / self.lengthscale_
        self._np = {
            "center": center,
            "scaled": scaled,
            "scaled_sq": np.einsum("ij,ij->i", scaled, scaled),
            "alpha": self._alpha.numpy().copy(),
            "chol": self._chol.numpy().copy(),
            "const": float(model.mean_module.constant.reshape(())),
            "outputscale": float(model.covar_module.outputscale.reshape(())),
            "noise": float(noise),
        }

    def predict_moments_torch(
        self, X: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Predictive mean and variance (latent + noise), differentiable in X."""
        import torch

        self._check_fitted()
        if self.delegate_ is not None:
            return self.delegate_.predict_moments_torch(X)
        Xt = check_X_torch(X, self.n_features_in_)
        model = self.model_
        kern = model.covar_module
        k_star = kern(Xt, self._train_x).to_dense()  # (n, n_train)
        mean_z = model.mean_module.constant.reshape(()) + k_star @ self._alpha
        v = torch.linalg.solve_triangular(self._chol, k_star.T, upper=False)
        prior_var = kern(Xt, diag=True)
        latent = (prior_var - (v * v).sum(0)).clamp_min(0.0)
        var_z = latent + model.likelihood.noise.reshape(())
        return self.y_mean_ + self.y_scale_ * mean_z, self.y_scale_**2 * var_z

    def predict_moments(self, X: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Predictive mean and variance (noise included), numpy float64 (n,).

        The numpy path: no torch call, the training-data terms cached.
        """
        self._check_fitted()
        if self.delegate_ is not None:
            return self.delegate_.predict_moments(X)
        Xa = check_X(X, self.n_features_in_)
        c = self._np
        means, variances = [], []
        # Chunks keep the (n, n_train) cross-covariance small.
        for start in range(0, max(Xa.shape[0], 1), 4096):
            A = (Xa[start : start + 4096] - c["center"]) / self.lengthscale_
            k_star = kernel_scaled(
                self.kernel, A, c["scaled"], c["scaled_sq"], c["outputscale"]
            )  # (n, n_train)
            mean_z = c["const"] + k_star @ c["alpha"]
            v = solve_triangular(c["chol"], k_star.T, lower=True, check_finite=False)
            latent = c["outputscale"] - np.einsum("ij,ij->j", v, v)
            var_z = np.maximum(latent, 0.0) + c["noise"]
            means.append(self.y_mean_ + self.y_scale_ * mean_z)
            variances.append(self.y_scale_**2 * var_z)
        return np.concatenate(means), np.concatenate(variances)

    def predict_mean(self, X: npt.ArrayLike) -> np.ndarray:
        """Predictive mean only (n,): k*·α, without the O(n·n_train²) variance.

        Equal to ``predict_moments(X)[0]``; a planning rollout needs no more.
        """
        self._check_fitted()
        if self.delegate_ is not None:
            return self.delegate_.predict_moments(X)[0]
        Xa = check_X(X, self.n_features_in_)
        c = self._np
        out = []
        for start in range(0, max(Xa.shape[0], 1), 4096):
            A = (Xa[start : start + 4096] - c["center"]) / self.lengthscale_
            k_star = kernel_scaled(
                self.kernel, A, c["scaled"], c["scaled_sq"], c["outputscale"]
            )
            out.append(
                self.y_mean_ + self.y_scale_ * (c["const"] + k_star @ c["alpha"])
            )
        return np.concatenate(out)

    def get_state(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        """(meta, arrays): training rows, weights and hyper-parameters."""
        self._check_fitted()
        meta = self._state_meta(n_features_in=int(self.n_features_in_))
        if self.delegate_ is not None:
            sub_meta, sub_arrays = self.delegate_.get_state()
            meta["delegate"] = sub_meta
            return meta, sub_arrays
        meta["fitted"] = self._scaling_meta(neg_mll=self.neg_mll_)
        arrays = {
            "train_x": self._train_x.numpy().copy(),
            "train_z": self._train_z.numpy().copy(),
            "train_w": self._train_w.numpy().copy(),
        }
        arrays.update(state_dict_to_arrays(self.model_.state_dict(), "param:"))
        return meta, arrays

    @classmethod
    def from_state(cls, meta: dict[str, Any], arrays: dict[str, np.ndarray]) -> Self:
        """Rebuild the fitted GP; the Cholesky factor is recomputed identically."""
        import torch

        self = cls._unfitted_from(meta)
        self.n_features_in_ = int(meta["n_features_in"])
        if "delegate" in meta:
            self.delegate_ = SparseGPExpert.from_state(meta["delegate"], arrays)
            return self
        self.delegate_ = None
        f = meta["fitted"]
        self._set_scaling(f)
        self.neg_mll_ = float(f["neg_mll"])
        train_x = torch.as_tensor(np.array(arrays["train_x"], dtype=np.float64))
        train_z = torch.as_tensor(np.array(arrays["train_z"], dtype=np.float64))
        train_w = torch.as_tensor(np.array(arrays["train_w"], dtype=np.float64))
        if train_x.ndim != 2 or train_x.shape[1] != self.n_features_in_:
            raise ValueError("gp expert state: train_x has the wrong shape")
        kc, nc = standardised_center(self.prior_center, self.y_scale_)
        lik = weighted_likelihood(float(self.noise_floor), nc, self.prior_width)
        model = _exact_model(train_x, train_z, lik, self.kernel, kc, self.prior_width)
        model.load_state_dict(arrays_to_state_dict(arrays, "param:"), strict=True)
        self._set_fitted(model, train_x, train_z, train_w)
        return self
