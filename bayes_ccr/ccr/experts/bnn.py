"""Bayesian neural-network expert (pyro): one tanh hidden layer, mean-field SVI.

Model, with y standardised internally (z) and inputs as given (min-max scaled
to about [0, 1] by the estimator):

    W1 ~ N(0, prior_scale²) (d, H),  b1 ~ N(0, prior_scale²) (H,)
    W2 ~ N(0, 1/H) (H,),             b2 ~ N(0, 1)
    (one flat latent site "theta" holding all four)
    σ ~ LogNormal(log 0.3, 1)        (observation noise, learned)
    z_i ~ N(tanh(x_i W1 + b1) · W2 + b2, σ²),  log-likelihood × w_i

Sample weights are powers of the likelihood (``poutine.scale``), the EM
M-step's weighted likelihood; rows with w < 1e-3 are dropped, so 0/1 weights
fit exactly the subset.

Inference: SVI with pyro's ``AutoNormal`` guide (a mean-field Gaussian over
every latent, σ in log space), ``Trace_ELBO``, ClippedAdam (learning rate
decaying 10x over the run) for ``n_steps`` steps,
full batch up to ``batch_size`` rows and minibatches (plate subsampling)
above. Initial locations are a prior draw for the weights (a draw breaks the
hidden units' symmetry) and σ = 0.3. All randomness (initialisation, ELBO
estimates, minibatches, the posterior draws) comes from one seed drawn from
``random_state``, applied inside ``torch.random.fork_rng`` so the caller's
torch stream is untouched; training runs in its own pyro param-store scope,
so two BNNs never share parameters.

Predictive: after training, ``n_draws`` weight vectors (W1, b1, W2, b2, σ)
are drawn from the guide once and stored. The predictive of y at x is the
equal-weight mixture over those draws of N(f_s(x), σ_s²);
``predict_moments`` returns its mean and variance (mean of σ_s² plus the
variance over draws of f_s(x)), ``predict_dist`` the mixture itself.
Predictions are therefore deterministic and differentiable in x.
``predict_moments`` / ``predict_dist`` run the forward pass in numpy (the
draws' first layers stacked into one (d, n_draws·H) matrix, so one matmul
and one tanh for all draws); ``predict_moments_torch`` is the torch version,
differentiable in x; they agree to rounding (tested).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar, Self

import numpy as np

from bayes_ccr.ccr.experts.base import (
    Expert,
    check_positive,
    check_X,
    check_X_torch,
    weighted_standardisation,
)
from bayes_ccr.ccr.experts.torch_utils import torch_seed
from bayes_ccr.ccr.predictive import MixturePredictive

if TYPE_CHECKING:
    import numpy.typing as npt
    import torch

__all__ = ["BNNExpert"]

_SITES = ("W1", "b1", "W2", "b2", "sigma")
_NOISE_LOC = math.log(0.3)


def _unpack(theta: torch.Tensor, d: int, h: int) -> dict[str, torch.Tensor]:
    """Split the flat weight vector(s) (..., P) into W1, b1, W2, b2."""
    sizes = (d * h, h, h, 1)
    W1, b1, W2, b2 = theta.split(sizes, dim=-1)
    return {
        "W1": W1.reshape(*theta.shape[:-1], d, h),
        "b1": b1,
        "W2": W2,
        "b2": b2[..., 0],
    }


def _prior_scales(d: int, h: int, prior_scale: float) -> torch.Tensor:
    import torch

    return torch.cat(
        [
            torch.full((d * h + h,), float(prior_scale), dtype=torch.float64),
            torch.full((h,), 1.0 / math.sqrt(h), dtype=torch.float64),
            torch.ones(1, dtype=torch.float64),
        ]
    )


def _bnn_model(
    x: torch.Tensor,
    z: torch.Tensor | None,
    w: torch.Tensor | None,
    n_hidden: int,
    prior_scale: float,
    batch_size: int,
) -> None:
    """The pyro model; ``z`` None means prior only (no likelihood).

    All network weights are one latent site "theta" (fewer sites, much less
    pyro overhead per step), unpacked into W1, b1, W2, b2.
    """
    import pyro
    import pyro.distributions as dist
    import torch

    d = x.shape[1]
    scales = _prior_scales(d, n_hidden, prior_scale)
    theta = pyro.sample(
        "theta", dist.Normal(torch.zeros_like(scales), scales).to_event(1)
    )
    sigma = pyro.sample(
        "sigma",
        dist.LogNormal(torch.tensor(_NOISE_LOC, dtype=torch.float64), 1.0),
    )
    if z is None or w is None:
        return
    p = _unpack(theta, d, n_hidden)
    n = x.shape[0]
    with pyro.plate("data", n, subsample_size=min(batch_size, n)) as idx:
        f = torch.tanh(x[idx] @ p["W1"] + p["b1"]) @ p["W2"] + p["b2"]
        with pyro.poutine.scale(scale=w[idx]):
            pyro.sample("obs", dist.Normal(f, sigma), obs=z[idx])


def _forward(x: torch.Tensor, draws: dict[str, torch.Tensor]) -> torch.Tensor:
    """Network outputs for every draw: (n_draws, n)."""
    import torch

    hidden = torch.tanh(
        torch.einsum("nd,sdh->snh", x, draws["W1"]) + draws["b1"][:, None]
    )
    return torch.einsum("snh,sh->sn", hidden, draws["W2"]) + draws["b2"][:, None]


@dataclass(eq=False, kw_only=True)
class BNNExpert(Expert):
    """Bayesian neural-network expert; predictive includes observation noise.

    Parameters
    ----------
    n_hidden : int, default 16
        Width H of the tanh hidden layer. 32 units fitted no better: under
        mean-field VI every extra weight costs its KL term.
    prior_scale : float, default 3.0
        Prior standard deviation of the first layer's weights and biases.
        Inputs are in [0, 1], so slopes of a few units per input are needed;
        a tighter prior (1 or 2) made the fit under-fit and the intervals
        too wide on the test functions.
    n_steps : int, default 2000
        SVI steps.
    lr : float, default 0.03
        Adam learning rate.
    batch_size : int, default 1024
        Full batch up to this many rows, minibatches above.
    n_draws : int, default 100
        Posterior draws kept for the predictive.
    random_state : int, Generator or None
        Seeds everything random in the fit (see the module docstring).

    Attributes
    ----------
    draws_ : dict of ndarray
        The stored posterior draws (W1 (S, d, H), b1 (S, H), W2 (S, H),
        b2 (S,), sigma (S,)), standardised-y units.
    elbo_ : list of float
        ELBO (per row) every 100 steps.
    """

    name: ClassVar[str] = "bnn"

    n_hidden: int = 16
    prior_scale: float = 3.0
    n_steps: int = 2000
    lr: float = 0.03
    batch_size: int = 1024
    n_draws: int = 100
    random_state: int | np.random.Generator | None = None

    @property
    def min_samples(self) -> int:
        """10 rows: the prior keeps it proper, but below that use "poly"."""
        return 10

    def _check_params(self) -> None:
        for key in ("n_hidden", "n_steps", "batch_size", "n_draws"):
            val = getattr(self, key)
            if (
                isinstance(val, bool)
                or not isinstance(val, (int, np.integer))
                or val < 1
            ):
                raise ValueError(f"{key} must be a positive integer, got {val!r}")
        if self.n_draws < 2:
            raise ValueError(f"n_draws must be >= 2, got {self.n_draws!r}")
        check_positive("prior_scale", self.prior_scale)
        check_positive("lr", self.lr)

    def _fit(self, Xa: np.ndarray, ya: np.ndarray, w: np.ndarray) -> None:
        """SVI fit, then ``n_draws`` posterior draws stored for prediction."""
        import pyro
        import torch
        from pyro.infer import SVI, Trace_ELBO
        from pyro.infer.autoguide import AutoNormal, init_to_sample, init_to_value

        Xk, yk, wk = self._kept_rows(Xa, ya, w)
        self.y_mean_, self.y_scale_ = weighted_standardisation(yk, wk)
        x = torch.as_tensor(Xk)
        z = torch.as_tensor((yk - self.y_mean_) / self.y_scale_)
        wt = torch.as_tensor(wk)
        args = (int(self.n_hidden), float(self.prior_scale), int(self.batch_size))

        def model(x_: torch.Tensor, z_: Any = None, w_: Any = None) -> None:
            _bnn_model(x_, z_, w_, *args)

        seed = torch_seed(self.random_state)
        trace: list[float] = []
        store = pyro.get_param_store()
        with torch.random.fork_rng(devices=[]), store.scope():
            torch.manual_seed(seed)
            init = init_to_value(
                values={"sigma": torch.tensor(0.3, dtype=torch.float64)},
                fallback=init_to_sample,
            )
            guide = AutoNormal(model, init_loc_fn=init, init_scale=0.05)
            # Learning rate decays 10x over the run: large steps first, then
            # small ones so the variational scales settle.
            decay = 0.1 ** (1.0 / int(self.n_steps))
            optim = pyro.optim.ClippedAdam({"lr": float(self.lr), "lrd": decay})
            svi = SVI(model, guide, optim, Trace_ELBO())
            n = x.shape[0]
            with pyro.validation_enabled(False):
                for step in range(int(self.n_steps)):
                    loss = svi.step(x, z, wt)
                    if step % 100 == 0 or step == int(self.n_steps) - 1:
                        trace.append(-float(loss) / n)
                with torch.no_grad():
                    samples = [guide(x) for _ in range(int(self.n_draws))]
        theta = torch.stack([s["theta"] for s in samples])
        draws = _unpack(theta, Xa.shape[1], int(self.n_hidden))
        draws["sigma"] = torch.stack([s["sigma"] for s in samples]).reshape(-1)
        self.draws_ = {k: draws[k].numpy().astype(np.float64) for k in _SITES}
        self.elbo_ = trace
        self._set_draws()

    def _set_draws(self) -> None:
        import torch

        self._draws_t = {k: torch.as_tensor(v) for k, v in self.draws_.items()}
        W1 = self.draws_["W1"]  # (S, d, H)
        s, d, h = W1.shape
        self._np = {
            "W1": W1.transpose(1, 0, 2).reshape(d, s * h).copy(),  # (d, S·H)
            "b1": self.draws_["b1"].reshape(s * h).copy(),
            "W2": self.draws_["W2"],
            "b2": self.draws_["b2"],
            "noise": self.y_scale_**2 * self.draws_["sigma"] ** 2,
        }

    def _components_numpy(self, X: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Numpy :meth:`predict_components_torch`: means (n, S), noise (S,)."""
        self._check_fitted()
        Xa = check_X(X, self.n_features_in_)
        c = self._np
        s, h = c["W2"].shape
        hidden = Xa @ c["W1"]
        hidden += c["b1"]
        np.tanh(hidden, out=hidden)
        # Second layer per draw as one batched product: (S, n, H) @ (S, H, 1).
        hidden = hidden.reshape(Xa.shape[0], s, h).transpose(1, 0, 2)
        f = np.matmul(hidden, c["W2"][:, :, None])[:, :, 0].T  # (n, S)
        f += c["b2"]
        return self.y_mean_ + self.y_scale_ * f, c["noise"]

    def predict_components_torch(
        self, X: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Per-draw means and noise variances in y units, both (n, n_draws)."""
        self._check_fitted()
        Xt = check_X_torch(X, self.n_features_in_)
        f = _forward(Xt, self._draws_t).T  # (n, S)
        noise = (self._draws_t["sigma"] ** 2).expand_as(f)
        return self.y_mean_ + self.y_scale_ * f, self.y_scale_**2 * noise

    def predict_moments_torch(
        self, X: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Mean and variance of the equal-weight mixture over draws, in torch."""
        means, noise = self.predict_components_torch(X)
        mean = means.mean(-1)
        dev = means - mean[:, None]
        return mean, noise.mean(-1) + (dev * dev).mean(-1)

    def predict_moments(self, X: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Predictive mean and variance (noise included), numpy float64 (n,)."""
        means, noise = self._components_numpy(X)
        mean = means.mean(-1)
        dev = means - mean[:, None]
        return mean, noise.mean() + np.einsum("ij,ij->i", dev, dev) / dev.shape[1]

    def predict_dist(self, X: npt.ArrayLike) -> MixturePredictive:  # type: ignore[override]
        """The equal-weight mixture over the stored posterior draws (predictive)."""
        means, noise = self._components_numpy(X)
        return MixturePredictive.equal_weights(
            means, np.broadcast_to(noise, means.shape).copy()
        )

    def get_state(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        """(meta, arrays): the stored posterior draws and the y scaling."""
        self._check_fitted()
        fitted = self._scaling_meta(elbo=list(self.elbo_))
        meta = self._state_meta(n_features_in=int(self.n_features_in_), fitted=fitted)
        return meta, {f"draw:{k}": v.copy() for k, v in self.draws_.items()}

    @classmethod
    def from_state(cls, meta: dict[str, Any], arrays: dict[str, np.ndarray]) -> Self:
        """Rebuild the fitted BNN from its stored draws."""
        self = cls._unfitted_from(meta)
        d = int(meta["n_features_in"])
        f = meta["fitted"]
        draws = {}
        for k in _SITES:
            if f"draw:{k}" not in arrays:
                raise ValueError(f"bnn expert state: draw array {k!r} missing")
            draws[k] = np.array(arrays[f"draw:{k}"], dtype=np.float64)
        s, h = draws["W2"].shape
        if draws["W1"].shape != (s, d, h) or draws["sigma"].shape != (s,):
            raise ValueError("bnn expert state arrays have inconsistent shapes")
        self.draws_ = draws
        self._set_scaling(f)
        self.elbo_ = [float(v) for v in f["elbo"]]
        self._set_draws()
        self.n_features_in_ = d
        return self
