"""Expert prediction speed: ``python -m benchmarks.bench_experts``.

Why: the controller rolls a fitted BayesianCCR over a 96-step horizon with
``predict_dist`` on ~100 rows (one per ensemble member) per step, 5-20
rollouts per control step, so the per-call cost of each expert's
``predict_moments`` on 100 rows is what matters.

Setting: d = 6 inputs uniform on [0, 1] (the estimator's min-max scaling), a
smooth regime-switching target, clusters of 500 and 1,500 rows. Training
settings that do not change the prediction cost are cut to keep the run
short (sparse GP and BNN steps); the shapes that do (inducing points, draws,
hidden units, training rows) are the defaults.

Columns: ``before`` is the previous ``predict_moments`` (the torch path under
``no_grad`` in 4,096-row chunks; for poly the unchanged numpy path), ``after``
the numpy ``predict_moments``; milliseconds per call, median of repeats, one
thread (OMP_NUM_THREADS=1, torch.set_num_threads(1)). A second table times
the two ways of computing the exact GP's variance term.
"""

from __future__ import annotations

import os
import time
import warnings

os.environ.setdefault("OMP_NUM_THREADS", "1")

N_INPUTS = 6
CLUSTER_SIZES = (500, 1500)
TEST_ROWS = (100, 10_000)
EXPERTS: dict[str, dict] = {
    "poly": {},
    "gp": {},
    "sparse_gp": {"n_steps": 100},
    "bnn": {"n_steps": 100},
}


def _data(n: int, seed: int):
    import numpy as np

    rng = np.random.default_rng(seed)
    X = rng.uniform(size=(n, N_INPUTS))
    y = (
        2.0 * (X[:, 0] > 0.6)
        + np.sin(2 * np.pi * X[:, 1])
        + X[:, 2] ** 2
        - 0.5 * X[:, 3] * X[:, 4]
        + 0.1 * rng.standard_normal(n)
    )
    return X, y


def _time_ms(fn, min_total_s: float = 0.3, max_reps: int = 200) -> float:
    """Median milliseconds per call of ``fn()`` (one warm-up call first)."""
    import numpy as np

    fn()
    times: list[float] = []
    start = time.perf_counter()
    while len(times) < max_reps and (
        len(times) < 3 or time.perf_counter() - start < min_total_s
    ):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(times))


def _before(expert):
    """The previous predict_moments: torch path under no_grad, 4,096-row chunks."""
    import numpy as np
    import torch

    if expert.name == "poly":
        return expert.predict_moments

    def run(X):
        out_m, out_v = [], []
        with torch.no_grad():
            for s in range(0, X.shape[0], 4096):
                m, v = expert.predict_moments_torch(torch.as_tensor(X[s : s + 4096]))
                out_m.append(m.numpy())
                out_v.append(v.numpy())
        return np.concatenate(out_m), np.concatenate(out_v)

    return run


def _variance_options(expert, X):
    """Exact GP: triangular solve per call vs a product with a cached K⁻¹."""
    import numpy as np
    from scipy.linalg import cho_solve, solve_triangular

    from bayes_ccr.ccr.experts.kernels import kernel_numpy

    c = expert._np
    L = c["chol"]
    K_inv = cho_solve((L, True), np.eye(L.shape[0]))
    train = expert._train_x.numpy()
    ks = kernel_numpy(
        expert.kernel, X, train, expert.lengthscale_, c["outputscale"], c["center"]
    )

    def solve():
        v = solve_triangular(L, ks.T, lower=True, check_finite=False)
        return np.einsum("ij,ij->j", v, v)

    def product():
        return np.einsum("ij,ij->i", ks @ K_inv, ks)

    err = float(np.max(np.abs(solve() - product()) / (c["outputscale"] + c["noise"])))
    return _time_ms(solve), _time_ms(product), err


def _end_to_end() -> None:
    """BayesianCCR.predict_dist on 100 rows, experts' old vs new predict_moments."""
    import numpy as np

    from bayes_ccr.ccr import BayesianCCR

    X, y = _data(2000, seed=7)
    Xt = _data(100, seed=8)[0]
    print()
    print("BayesianCCR(n_clusters=2).predict_dist on 100 rows, ms per call")
    print(
        f"{'expert':<10} {'clusters':>10} {'before':>8} {'after':>8} {'x':>6} "
        f"{'gate':>8}"
    )
    for name, params in EXPERTS.items():
        est = BayesianCCR(
            expert=name, n_clusters=2, random_state=0, expert_params=params
        ).fit(X, y)
        sizes = "/".join(str(int(n)) for n in np.bincount(est.labels_))
        t_new = _time_ms(lambda est=est: est.predict_dist(Xt))
        for e in est.experts_:
            e.predict_moments = _before(e)
        t_old = _time_ms(lambda est=est: est.predict_dist(Xt))
        Xs = est.scaler_.transform(Xt)
        t_gate = _time_ms(lambda est=est, Xs=Xs: est.gate_.predict_proba(Xs))
        print(
            f"{name:<10} {sizes:>10} {t_old:>8.3f} {t_new:>8.3f} "
            f"{t_old / t_new:>6.1f} {t_gate:>8.3f}"
        )


def main() -> None:
    import numpy as np
    import torch

    from bayes_ccr.ccr.experts import make_expert

    torch.set_num_threads(1)
    warnings.simplefilter("ignore")
    X_test = {n: _data(n, seed=100 + n)[0] for n in TEST_ROWS}
    print(
        f"predict_moments, ms per call, d={N_INPUTS}, 1 thread "
        "(before = torch path under no_grad; poly unchanged)"
    )
    header = f"{'expert':<10} {'n_train':>7}"
    for n in TEST_ROWS:
        header += f" {f'before@{n}':>13} {f'after@{n}':>12} {'x':>6}"
    header += f" {'max diff':>9}"
    print(header)
    fitted = {}
    for name, params in EXPERTS.items():
        for n_train in CLUSTER_SIZES:
            X, y = _data(n_train, seed=n_train)
            t0 = time.perf_counter()
            e = make_expert(name, random_state=0, **params).fit(X, y)
            fit_s = time.perf_counter() - t0
            fitted[name, n_train] = e
            row = f"{name:<10} {n_train:>7}"
            diff = 0.0
            for n in TEST_ROWS:
                Xt = X_test[n]
                old, new = _before(e), e.predict_moments
                t_old = _time_ms(lambda f=old, Xt=Xt: f(Xt))
                t_new = _time_ms(lambda f=new, Xt=Xt: f(Xt))
                row += f" {t_old:>13.3f} {t_new:>12.3f} {t_old / t_new:>6.1f}"
                (m0, v0), (m1, v1) = old(Xt), new(Xt)
                # Mean error in predictive sds, variance error relative.
                rel = max(
                    np.max(np.abs(m0 - m1) / np.sqrt(v0)), np.max(abs(v0 - v1) / v0)
                )
                diff = max(diff, float(rel))
            print(f"{row} {diff:>9.1e}   (fit {fit_s:.1f} s)")
    print("max diff: largest |Δmean|/sd and |Δvar|/var between before and after")
    _end_to_end()
    print()
    print("exact GP variance term on 100 rows, ms per call")
    print(f"{'n_train':>7} {'triangular solve':>16} {'K_inv matmul':>13} {'diff':>9}")
    for n_train in CLUSTER_SIZES:
        t_solve, t_prod, err = _variance_options(fitted["gp", n_train], X_test[100])
        print(f"{n_train:>7} {t_solve:>16.3f} {t_prod:>13.3f} {err:>9.1e}")


if __name__ == "__main__":
    main()
