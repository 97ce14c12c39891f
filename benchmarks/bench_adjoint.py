"""Value and gradient of the control posterior for many chains: numpy adjoint vs torch.

Run: ``OMP_NUM_THREADS=1 python -m benchmarks.bench_adjoint``

The 24 h problem of :mod:`benchmarks.bench_control` (default closed-loop model:
softmax gate, GP experts; horizon 96, blocking 4, 24 block controls). For 64
chains at once, the free-space log posterior (log-Jacobian included) and its
gradient by

- ``forward_vjp``: the numpy mean rollout through ``LeanCCR.mean_and_grad``
  and its hand-written adjoint (:mod:`bayes_ccr.control.adjoint`), then the
  chain rule through the likelihood and the bounded transform;
- torch autograd: ``problem.torch_log_density_free(z).sum().backward()``
  through ``torch_forward``, the baseline.

Same process, single-threaded, median of repeated calls; the ratio is the
point (target: the vjp route at most 30 ms). Also: agreement of the two
gradients, ``forward_vjp``'s Y against ``forward``, and where the time goes.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np

N_CHAINS = 64


def _median_ms(fn: Callable[[], Any], reps: int, clock: str = "wall") -> float:
    """Median milliseconds per call; ``clock="cpu"``: this process's CPU time.

    CPU time does not count waiting for a core, so on a shared machine it is
    the load-independent cost (wall time is what a user waits for).
    """
    tick = time.perf_counter if clock == "wall" else time.process_time
    fn()  # warm caches (lean form, torch constants)
    times = []
    for _ in range(reps):
        t = tick()
        fn()
        times.append(tick() - t)
    return 1e3 * float(np.median(times))


def value_and_grad_vjp(ip: Any, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Free-space log posterior and gradient via ``forward_vjp``.

    Written out for the control problem's case (uniform prior on a box, every
    coordinate two-sided, diagonal noise); ``inference.potential`` does the
    general one.
    """
    lo, hi = np.asarray(ip.lower, float), np.asarray(ip.upper, float)
    s = 1.0 / (1.0 + np.exp(-z))
    x = lo + (hi - lo) * s
    Y, vjp = ip.forward_vjp(x)
    sd = ip.noise_std
    r = (Y - ip.observations) / sd
    log_jac = np.log(hi - lo) + np.log(s) + np.log1p(-s)
    lp = -0.5 * (r**2).sum(-1) + log_jac.sum(-1)
    dx = vjp(-r / sd)
    return lp, dx * (hi - lo) * s * (1.0 - s) + (1.0 - 2.0 * s)


def main() -> None:
    import torch

    from bayes_ccr.control.adjoint import TorchMeanGrad, rollout_mean_vjp
    from benchmarks.bench_control import _problem

    torch.set_num_threads(1)
    t0 = time.perf_counter()
    prob, model = _problem(96, 4)
    print(
        f"default model fitted and problem built in {time.perf_counter() - t0:.1f} s: "
        f"horizon {prob.horizon}, blocking {prob.blocking}, {prob.n_params} controls, "
        f"{N_CHAINS} chains, features {prob.spec.n_features}"
    )
    ip = prob.to_inverse_problem()
    if ip.forward_vjp is None:
        raise SystemExit("the default model has no lean predictor: no forward_vjp")
    if not (np.all(np.isfinite(ip.lower)) and np.all(np.isfinite(ip.upper))):
        raise SystemExit("value_and_grad_vjp is written for a box on every control")
    rng = np.random.default_rng(0)
    z = ip.to_free(ip.sample_prior(N_CHAINS, rng))

    def torch_route() -> tuple[np.ndarray, np.ndarray]:
        zt = torch.tensor(z, requires_grad=True)
        lp = ip.torch_log_density_free(zt)
        lp.sum().backward()
        assert zt.grad is not None
        return lp.detach().numpy(), zt.grad.numpy()

    lp_v, g_v = value_and_grad_vjp(ip, z)
    lp_t, g_t = torch_route()
    theta = ip.to_bounded(z)
    Y, _ = ip.forward_vjp(theta)
    y_err = float(np.nanmax(np.abs(Y - prob.forward(theta))))
    ok = np.isfinite(lp_v)
    g_err = float(np.max(np.abs(g_v[ok] - g_t[ok])) / np.max(np.abs(g_t[ok])))
    print(
        f"agreement: |Y - forward| max {y_err:.1e}; log density max diff "
        f"{np.max(np.abs(lp_v[ok] - lp_t[ok])):.1e}; gradient max rel diff "
        f"{g_err:.1e}; finite chains {int(ok.sum())} of {N_CHAINS}"
    )

    for clock in ("wall", "cpu"):
        t_vjp = _median_ms(lambda: value_and_grad_vjp(ip, z), 30, clock)
        t_torch = _median_ms(torch_route, 10, clock)
        print(
            f"value+gradient, {N_CHAINS} chains ({clock} time): forward_vjp "
            f"{t_vjp:6.1f} ms, torch autograd {t_torch:6.1f} ms, ratio "
            f"{t_torch / t_vjp:4.1f}x (target: vjp <= 30 ms: "
            f"{'met' if t_vjp <= 30 else 'NOT met'})"
        )

    try:
        from inference.potential import log_density_and_grad
    except ImportError:
        pass
    else:
        t_pot = _median_ms(lambda: log_density_and_grad(ip, z), 30, "cpu")
        print(
            f"  inference.potential.log_density_and_grad (vjp route, cpu time): "
            f"{t_pot:.1f} ms"
        )

    # Where the time goes.
    U = prob.expand(theta)
    fc = prob._cache["forecast_mean"]
    lean = prob.lean_predictor()
    X = np.ascontiguousarray(
        rollout_mean_vjp(lean, prob.spec, prob.hist, fc, U)[1][:, 0]
    )
    t_mg = _median_ms(lambda: lean.mean_and_grad(X), 200, "cpu")
    t_mean = _median_ms(lambda: lean.mean(X), 200, "cpu")
    t_fwd = _median_ms(lambda: prob.forward(theta), 20, "cpu")
    t_roll = _median_ms(
        lambda: rollout_mean_vjp(lean, prob.spec, prob.hist, fc, U), 20, "cpu"
    )
    _, _, vjp = rollout_mean_vjp(lean, prob.spec, prob.hist, fc, U)
    gT = rng.standard_normal((N_CHAINS, prob.horizon))
    t_back = _median_ms(lambda: vjp(gT), 50, "cpu")
    print(
        f"  where it goes (cpu time): per step LeanCCR.mean {1e3 * t_mean:.0f} us, "
        f"mean_and_grad {1e3 * t_mg:.0f} us (x {prob.horizon} steps = "
        f"{t_mg * prob.horizon:.1f} ms)"
    )
    print(
        f"  rollout forward with gradients {t_roll:.1f} ms, backward (adjoint) "
        f"{t_back:.2f} ms; numpy forward() alone {t_fwd:.1f} ms"
    )
    slow = prob.forward_vjp
    t_slow = _median_ms(
        lambda: slow(theta, predictor=TorchMeanGrad(model))[1](np.ones_like(Y)),
        3,
        "cpu",
    )
    print(
        f"  forward_vjp with the estimator's torch path per step (cpu time): "
        f"{t_slow:.1f} ms"
    )


if __name__ == "__main__":
    main()
