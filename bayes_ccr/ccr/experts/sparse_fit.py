"""Fitting the sparse GP expert: the SVGP model, Titsias' collapsed bound, the ELBO.

The formulas are in :mod:`bayes_ccr.ccr.experts.sparse_gp`'s docstring:
``fit_sgpr`` maximises the collapsed bound over the kernel, mean and noise
(inducing inputs fixed), ``set_optimal_q`` sets the bound's optimal q(u) from
all rows, ``fit_svgp`` runs Adam on minibatches of the stochastic ELBO.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

from bayes_ccr.ccr.experts.gp_prior import prior_forward, prior_modules

if TYPE_CHECKING:
    import torch

__all__ = [
    "fit_sgpr",
    "fit_svgp",
    "set_optimal_q",
    "svgp_model",
    "variational_jitter",
]

#: Rows per chunk of the closed-form q(u) (bounds the (M, chunk) cross-covariance).
_CHUNK = 8192


def svgp_model(
    inducing: torch.Tensor,
    kernel: str,
    center: dict[str, Any] | None = None,
    width: float = 0.5,
) -> Any:
    import gpytorch

    class SVGPModel(gpytorch.models.ApproximateGP):
        def __init__(self) -> None:
            dist = gpytorch.variational.CholeskyVariationalDistribution(
                inducing.shape[0]
            )
            strategy = gpytorch.variational.VariationalStrategy(
                self, inducing, dist, learn_inducing_locations=True
            )
            super().__init__(strategy)
            self.mean_module, self.covar_module = prior_modules(
                kernel, inducing.shape[1], center, width
            )

        def forward(self, x: torch.Tensor) -> Any:
            return prior_forward(self, x)

    return SVGPModel().double()


def _log_prior(*modules: Any) -> torch.Tensor:
    """Sum of the log-priors registered on gpytorch modules (MAP type-II)."""
    total = 0.0
    for mod in modules:
        for _, sub, prior, closure, _ in mod.named_priors():
            total = total + prior.log_prob(closure(sub)).sum()
    return total  # type: ignore[return-value]


def _whitened_terms(
    model: Any, lik: Any, x: torch.Tensor, z: torch.Tensor, w: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """A = L⁻¹K_uf Λ^{-1/2}, Λ^{-1/2}(z − c), Λ and k(x, x) for rows x."""
    import torch

    strategy = model.variational_strategy
    kern = model.covar_module
    Z = strategy.inducing_points
    jitter = variational_jitter(strategy)
    K_uu = kern(Z).to_dense()
    K_uu = K_uu + jitter * torch.eye(K_uu.shape[0], dtype=K_uu.dtype)
    L = torch.linalg.cholesky(K_uu)
    lam = lik.noise.reshape(()) / w
    r = lam.rsqrt()
    A = torch.linalg.solve_triangular(L, kern(Z, x).to_dense(), upper=False) * r
    zr = (z - model.mean_module.constant.reshape(())) * r
    kdiag = kern(x, diag=True)
    return A, zr, lam, kdiag


def variational_jitter(strategy: Any) -> float:
    import gpytorch
    import torch

    j = strategy.jitter_val
    return float(
        gpytorch.settings.variational_cholesky_jitter.value(torch.float64)
        if j is None
        else j
    )


def _collapsed_bound(
    model: Any, lik: Any, x: torch.Tensor, z: torch.Tensor, w: torch.Tensor
) -> torch.Tensor:
    """Titsias' collapsed bound (module docstring), summed over the rows."""
    import torch

    A, zr, lam, kdiag = _whitened_terms(model, lik, x, z, w)
    m, n = A.shape
    B = torch.eye(m, dtype=A.dtype) + A @ A.T
    LB = torch.linalg.cholesky(B)
    c = torch.linalg.solve_triangular(LB, (A @ zr).unsqueeze(-1), upper=False)
    logdet = 2.0 * torch.log(torch.diagonal(LB)).sum() + torch.log(lam).sum()
    quad = (zr * zr).sum() - (c * c).sum()
    trace = (kdiag / lam).sum() - (A * A).sum()
    return -0.5 * (n * math.log(2.0 * math.pi) + logdet + quad + trace)


def fit_sgpr(
    model: Any,
    lik: Any,
    x: torch.Tensor,
    z: torch.Tensor,
    w: torch.Tensor,
    max_iter: int,
) -> list[float]:
    """Hyper-parameters and inducing inputs by L-BFGS on the collapsed bound."""
    import torch

    n = x.shape[0]
    params = [
        p
        for name, p in [*model.named_parameters(), *lik.named_parameters()]
        if "variational_distribution" not in name and "inducing_points" not in name
    ]
    opt = torch.optim.LBFGS(
        params, lr=1.0, max_iter=int(max_iter), line_search_fn="strong_wolfe"
    )

    def objective() -> torch.Tensor:
        return -(_collapsed_bound(model, lik, x, z, w) + _log_prior(model, lik)) / n

    def closure() -> torch.Tensor:
        opt.zero_grad()
        loss = objective()
        loss.backward()
        return loss

    with torch.no_grad():
        start = -float(objective())
    opt.step(closure)
    with torch.no_grad():
        end = -float(objective())
    return [start, end]


def set_optimal_q(
    model: Any, lik: Any, x: torch.Tensor, z: torch.Tensor, w: torch.Tensor
) -> None:
    """The bound's optimal whitened q(v) = N(B⁻¹A Λ^{-1/2} z, B⁻¹), all rows."""
    import torch

    with torch.no_grad():
        m = model.variational_strategy.inducing_points.shape[0]
        B = torch.eye(m, dtype=torch.float64)
        b = torch.zeros(m, dtype=torch.float64)
        for start in range(0, x.shape[0], _CHUNK):
            sl = slice(start, start + _CHUNK)
            A, zr, _, _ = _whitened_terms(model, lik, x[sl], z[sl], w[sl])
            B += A @ A.T
            b += A @ zr
        LB = torch.linalg.cholesky(B)
        mean = torch.cholesky_solve(b.unsqueeze(-1), LB).squeeze(-1)
        eye = torch.eye(m, dtype=torch.float64)
        S = torch.cholesky_solve(eye, LB)
        S = 0.5 * (S + S.T)
        dist = model.variational_strategy._variational_distribution
        dist.variational_mean.copy_(mean)
        dist.chol_variational_covar.copy_(torch.linalg.cholesky(S))
        model.variational_strategy.variational_params_initialized.fill_(1)


def fit_svgp(
    model: Any,
    lik: Any,
    train_x: torch.Tensor,
    train_z: torch.Tensor,
    train_w: torch.Tensor,
    *,
    seed: int,
    lr: float,
    batch_size: int,
    n_steps: int,
    tol: float,
) -> list[float]:
    """Adam on minibatches of the ELBO, with early stopping (module docstring).

    Minibatch order from a torch.Generator seeded by ``seed``; stops when the
    mean ELBO of the last 100 steps improves by less than ``tol`` per row on
    the 100 before. Returns the ELBO every 100 steps.
    """
    import gpytorch
    import torch

    n = train_x.shape[0]
    elbo = gpytorch.mlls.VariationalELBO(lik, model, num_data=n)
    opt = torch.optim.Adam([*model.parameters(), *lik.parameters()], lr=lr)
    gen = torch.Generator().manual_seed(seed)
    bs = min(int(batch_size), n)
    perm = torch.randperm(n, generator=gen)
    pos = 0
    trace: list[float] = []
    window: list[float] = []
    last_mean: float | None = None
    for step in range(int(n_steps)):
        if pos + bs > n:
            perm = torch.randperm(n, generator=gen)
            pos = 0
        idx = perm[pos : pos + bs]
        pos += bs
        opt.zero_grad()
        loss = -elbo(model(train_x[idx]), train_z[idx], weights=train_w[idx])
        loss.backward()
        opt.step()
        window.append(-float(loss.detach()))
        if step % 100 == 0 or step == int(n_steps) - 1:
            trace.append(window[-1])
        if len(window) == 100:
            mean = float(np.mean(window))
            window = []
            if last_mean is not None and mean - last_mean < float(tol):
                break
            last_mean = mean
    return trace
