"""BayesianCCR speed: ``python -m benchmarks.bench_ccr [--large]``.

Targets (issue 15), on 2 cores:

- ``fit`` with GP experts (``expert="gp"``, everything else the defaults: L and
  the gate chosen by blocked CV, blocked-CV calibration) on 10,000 rows x 7
  inputs in at most 30 s, and on 100,000 rows in at most 5 min (``--large``);
- ``predict_dist`` at least 200,000 rows/s on the fitted model (CPU time, best
  of ``N_REPEATS``);
- the defaults (``BayesianCCR()``, expert family chosen too) reported beside.

The data is a synthetic regime-switching function (a heat-pump on/off step in
one input plus smooth weather terms).  Clusters above 500 rows get the sparse
GP, fitted by SGPR (Titsias' collapsed bound, L-BFGS on a 500-row subset, the
optimal q(u) in closed form on all rows, inducing points initialised by
k-means, cluster GPs warm-started at the global GP's hyper-parameters).  The
same run times one sparse expert on 10,000 rows both ways: ``method="sgpr"``
against gpytorch's stochastic ``VariationalELBO`` with minibatches and early
stopping (``method="svgp"``, the previous default), so the ratio carries over
to another machine.  Torch and BLAS use ``OMP_NUM_THREADS`` threads (2 when
unset, the target machine; on a machine shared with other jobs run it with
``OMP_NUM_THREADS=1``: two threads on busy cores spin and slow the fit down
several times, measured).

The last table times ``predict_dist`` for every fitted model beside the path it
replaced (``_before``: the forest's compiled trees on the rows in their given
order, the sparse GP by two full (n, M) x (M, M) products), in the same run.
Measured on the 2 shared cores (``OMP_NUM_THREADS=MKL_NUM_THREADS=
OPENBLAS_NUM_THREADS=1``), rows per CPU second on 10,000 rows; ``--large`` at
load average 5, best of 9::

    model                         gate     now     before   ratio
    defaults (BayesianCCR())      forest   197k    131k     1.50
    GP experts (same structure)   forest   208k    135k     1.54
    GP experts                    softmax  294k    185k     1.59
    GP experts                    xgboost  214k    154k     1.39
    poly (degree 3) experts       forest   163k    163k     1.00
    GP experts, 100k-row fit      forest   243k    157k     1.54

The default model's structure (two sparse GPs, forest gate) was fitted three
times in that run and measured 197k, 208k and 221k: under load the CPU time
inflates (other jobs share the caches) and the ratio, 1.50-1.54, is the stable
figure.  The saved default model, timed alone (best of 5): 210k-224k at load
5 (3 runs), 227k at load 2.5; softmax gate 259k-308k, xgboost gate 222k-228k.

Where the default model's CPU time goes per 10,000 rows (load 2.5, 43 ms in
all): the forest gate 13 ms (scikit-learn's compiled traversal of its 100
trees, the rows ordered by the feature the trees split on most so that the
branches predict: 18 ms in random order), its two 128-point sparse-GP experts
14 ms each (the kernel from one distance product, then two triangular
products, ``dtrmm``: 23 ms with two full products), tempering, validation and
the mixture (``MixturePredictive``, 0.5 ms) about 2 ms.
Writing the sparse GP's variance as one product (k C kᵀ with
C = L⁻ᵀ(S − I)L⁻¹) would now save nothing (one full product has the flops of
the two triangular ones) and moves the variances by 1.4e-6 to 2.6e-6 relative
on this model (8e-10 on sparse GPs fitted to GSHP.csv), so it is not used.
"""

from __future__ import annotations

import argparse
import os
import time
import warnings

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "2")

FIT_TARGET_S = 30.0
FIT_LARGE_TARGET_S = 300.0
PREDICT_TARGET_ROWS_S = 200_000.0
N_ROWS = 10_000
N_LARGE = 100_000
N_INPUTS = 7
N_REPEATS = 9
#: (name, fitted model, predict_dist rows/s, rows/s of the pre-change path).
RATES: list[tuple[str, object, float, float]] = []


def _data(n: int, seed: int):  # type: ignore[no-untyped-def]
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


def _rate(predict, Xt) -> float:  # type: ignore[no-untyped-def]
    """Rows per CPU second of ``predict(Xt)``, best of ``N_REPEATS`` (warmed up)."""
    predict(Xt[:10])  # warm-up (lazy imports, compiled trees, caches)
    best = float("inf")
    for _ in range(N_REPEATS):  # CPU time, best of several: the machine is shared
        t0 = time.process_time()
        predict(Xt)
        best = min(best, time.process_time() - t0)
    return Xt.shape[0] / best


def _sparse_two_products(e, X):  # type: ignore[no-untyped-def]
    """A sparse GP's moments by the two full (n, M) x (M, M) products of before."""
    import numpy as np

    from bayes_ccr.ccr.experts.kernels import kernel_numpy

    c = e._np
    K = kernel_numpy(
        e.kernel, X, c["inducing"], c["lengthscale"], c["outputscale"], c["center"]
    )
    T = K @ c["L_inv_T"]
    quad = np.einsum("ij,ij->i", T @ c["S"], T) - np.einsum("ij,ij->i", T, T)
    var_z = c["outputscale"] + c["jitter"] + quad + c["noise"]
    return e.y_mean_ + e.y_scale_ * (c["const"] + T @ c["m"]), e.y_scale_**2 * var_z


def _before(model, Xt):  # type: ignore[no-untyped-def]
    """``predict_dist`` as it was computed before the last speed step, for the ratio.

    The forest's compiled trees on the rows in their given order, the sparse GP
    by two full products (:func:`_sparse_two_products`), the experts in
    ``BLOCK_ROWS`` blocks: the same mixture to 1e-10 (the sparse GP's forms
    are tested against each other in ``tests/ccr/test_predict_speed_path.py``).
    """
    import numpy as np

    from bayes_ccr.ccr.experts.sparse_gp import SparseGPExpert
    from bayes_ccr.ccr.predicting import BLOCK_ROWS
    from bayes_ccr.ccr.predictive import MixturePredictive

    Xs = model._scaled(Xt)
    gate = model.gate_
    if gate.name == "forest" and gate._compiled() is not None:
        x32 = np.ascontiguousarray(Xs, dtype=np.float32)
        trees = gate._compiled().trees
        acc = np.array(trees[0].predict(x32).reshape(len(Xs), -1))
        for tree in trees[1:]:
            acc += tree.predict(x32).reshape(len(Xs), -1)
        G = gate._expand(acc / len(trees))
    else:
        G = gate.predict_proba(Xs)
    W = model._mixture_weights(Xs, calibrated=True, proba=G)
    experts = [getattr(e, "delegate_", None) or e for e in model.experts_]
    M, V = np.empty((len(Xs), len(experts))), np.empty((len(Xs), len(experts)))
    for start in range(0, len(Xs), BLOCK_ROWS):
        rows = slice(start, start + BLOCK_ROWS)
        for col, e in enumerate(experts):
            if isinstance(e, SparseGPExpert):
                M[rows, col], V[rows, col] = _sparse_two_products(e, Xs[rows])
            else:
                M[rows, col], V[rows, col] = e.predict_moments(Xs[rows])
    return MixturePredictive(W, M, V * model.variance_scales_)


def _row(name: str, model, X, y, Xt, yt) -> tuple[float, float]:  # type: ignore[no-untyped-def]
    import numpy as np

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        t0 = time.perf_counter()
        model.fit(X, y)
        fit_s = time.perf_counter() - t0
    rate = _rate(model.predict_dist, Xt)
    RATES.append((name, model, rate, _rate(lambda x: _before(model, x), Xt)))
    d = model.predict_dist(Xt)
    lo, hi = d.interval(0.9)
    cov = float(np.mean((yt >= lo) & (yt <= hi)))
    s = model.structure_
    print(
        f"{name:28s} {X.shape[0]:7d} {s['chosen']:18s} "
        f"{','.join(str(int(v)) for v in model.cluster_sizes_):20s} {fit_s:7.1f} "
        f"{rate:12.0f} {float(d.crps(yt).mean()):7.4f} {cov:6.3f}",
        flush=True,
    )
    return fit_s, rate


def _sparse_methods(X, y, Xt, yt) -> None:  # type: ignore[no-untyped-def]
    from bayes_ccr.ccr.experts import make_expert

    print("\none sparse GP expert (128 inducing points), 10,000 rows:")
    times = {}
    for method in ("sgpr", "svgp"):
        e = make_expert("sparse_gp", method=method, random_state=0)
        t0 = time.perf_counter()
        e.fit(X, y)
        times[method] = time.perf_counter() - t0
        crps = float(e.predict_dist(Xt).crps(yt).mean())
        print(f"  {method}: fit {times[method]:6.1f} s, held-out CRPS {crps:.4f}")
    print(f"  sgpr is {times['svgp'] / times['sgpr']:.1f}x faster (same run)")


def main(argv: list[str] | None = None) -> None:
    """Print the timing table."""
    import torch

    from bayes_ccr.ccr import BayesianCCR

    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--large", action="store_true", help="also 100,000 rows")
    args = parser.parse_args(argv)
    torch.set_num_threads(int(os.environ["OMP_NUM_THREADS"]))
    X, y = _data(N_ROWS, 0)
    Xt, yt = _data(N_ROWS, 1)
    print(
        f"{torch.get_num_threads()} thread(s), load average "
        f"{os.getloadavg()[0]:.1f}; {N_INPUTS} inputs; targets: GP fit <= "
        f"{FIT_TARGET_S:.0f} s at {N_ROWS} rows"
        f" (<= {FIT_LARGE_TARGET_S:.0f} s at {N_LARGE}), predict_dist >= "
        f"{PREDICT_TARGET_ROWS_S:.0f} rows/s"
    )
    print(
        f"{'model':28s} {'rows':>7s} {'chosen':18s} {'cluster sizes':20s} "
        f"{'fit s':>7s} {'predict r/s':>12s} {'CRPS':>7s} {'cov90':>6s}"
    )
    fit_s, rate = _row(
        "gp experts", BayesianCCR(expert="gp", random_state=0), X, y, Xt, yt
    )
    ok = fit_s <= FIT_TARGET_S and rate >= PREDICT_TARGET_ROWS_S
    print(f"  {'ok' if ok else 'MISSED'} (fit {fit_s:.1f} s, {rate:.0f} rows/s)")
    _row("defaults (BayesianCCR())", BayesianCCR(random_state=0), X, y, Xt, yt)
    # A tree gate's traversal is a third of the default's predict_dist; the
    # softmax gate (the closed loop's) costs almost nothing beside the experts.
    for gate in ("softmax", "forest", "xgboost"):
        _row(
            f"gp experts, {gate} gate",
            BayesianCCR(expert="gp", gate=gate, random_state=0),
            X,
            y,
            Xt,
            yt,
        )
    _row(
        "poly (degree 3) experts",
        BayesianCCR(expert="poly", expert_params={"degree": 3}, random_state=0),
        X,
        y,
        Xt,
        yt,
    )
    if args.large:
        XL, yL = _data(N_LARGE, 2)
        fit_l, rate_l = _row(
            "gp experts", BayesianCCR(expert="gp", random_state=0), XL, yL, Xt, yt
        )
        ok = fit_l <= FIT_LARGE_TARGET_S and rate_l >= PREDICT_TARGET_ROWS_S
        print(
            f"  {'ok' if ok else 'MISSED'} (fit {fit_l:.1f} s at {N_LARGE} rows, "
            f"{rate_l:.0f} rows/s)"
        )
    _predict_table(Xt.shape[0])
    _sparse_methods(X, y, Xt, yt)


def _predict_table(n: int) -> None:
    print(
        f"\npredict_dist on {n} rows, CPU time, best of {N_REPEATS}; 'before': the "
        "pre-change path (_before) timed in the same run:"
    )
    print(f"{'model':28s} {'gate':8s} {'rows/s':>9s} {'before':>9s} {'ratio':>6s}")
    for name, model, rate, before in RATES:
        flag = "ok" if rate >= PREDICT_TARGET_ROWS_S else "MISSED"
        print(
            f"{name:28s} {model.gate_name_:8s} {rate:9.0f} {before:9.0f} "  # type: ignore[attr-defined]
            f"{rate / before:6.2f} {flag}"
        )


if __name__ == "__main__":
    main()
