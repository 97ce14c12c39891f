"""BayesianCCR speed: ``python -m benchmarks.bench_ccr``.

Targets (issue 4): ``fit`` on 10,000 rows x 7 inputs in under 60 s and
``predict_dist`` on 10,000 rows in under 1 s, on 2 cores, for polynomial and
GP experts.  The data is a synthetic regime-switching function (a heat-pump
on/off step in one input plus smooth weather terms), so K-means finds
several clusters; GP clusters above the exact GP's ``max_exact_samples``
(2,000 rows) are fitted by the sparse variational GP, as the GP expert does
on its own.  Torch is limited to 2 threads (the target machine).
"""

from __future__ import annotations

import os
import time
import warnings

os.environ.setdefault("OMP_NUM_THREADS", "2")

FIT_TARGET_S = 60.0
PREDICT_TARGET_S = 1.0
N_ROWS = 10_000
N_INPUTS = 7


def _data(n: int, seed: int):
    import numpy as np

    rng = np.random.default_rng(seed)
    X = rng.uniform(size=(n, N_INPUTS))
    on = X[:, 0] > 0.6
    y = (
        4.0 * on
        + np.sin(2 * np.pi * X[:, 1])
        + X[:, 2] ** 2
        - 0.5 * X[:, 3] * X[:, 4]
        + 0.1 * rng.standard_normal(n)
    )
    return X, y


def main() -> None:
    """Print the timing table."""
    import torch

    from bayes_ccr.ccr import BayesianCCR

    torch.set_num_threads(2)
    X, y = _data(N_ROWS, 0)
    Xt, _ = _data(N_ROWS, 1)
    configs = {
        "poly (degree 5), xgboost gate": {
            "expert": "poly",
            "expert_params": {"degree": 5},
        },
        "poly (degree 3), xgboost gate": {
            "expert": "poly",
            "expert_params": {"degree": 3},
        },
        "gp, xgboost gate": {"expert": "gp"},
    }
    print(
        f"{N_ROWS} rows x {N_INPUTS} inputs; targets: fit < {FIT_TARGET_S:.0f} s, "
        f"predict_dist < {PREDICT_TARGET_S:.0f} s"
    )
    print(f"{'model':34s} {'L':>2s} {'experts':24s} {'fit s':>7s} {'predict s':>10s}")
    for name, kw in configs.items():
        model = BayesianCCR(random_state=0, **kw)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            t0 = time.perf_counter()
            model.fit(X, y)
            fit_s = time.perf_counter() - t0
        model.predict_dist(Xt[:10])  # warm-up (lazy imports)
        t0 = time.perf_counter()
        model.predict_dist(Xt)
        pred_s = time.perf_counter() - t0
        sizes = ",".join(str(int(s)) for s in model.cluster_sizes_)
        ok = "ok" if fit_s < FIT_TARGET_S and pred_s < PREDICT_TARGET_S else "MISSED"
        print(
            f"{name:34s} {model.n_clusters_:2d} {sizes:24s} {fit_s:7.1f} "
            f"{pred_s:10.3f}  {ok}",
            flush=True,
        )


if __name__ == "__main__":
    main()
