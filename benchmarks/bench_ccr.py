"""BayesianCCR speed: ``python -m benchmarks.bench_ccr [--large]``.

Targets (issue 15), on 2 cores:

- ``fit`` with GP experts (``expert="gp"``, everything else the defaults: L and
  the gate chosen by blocked CV, blocked-CV calibration) on 10,000 rows x 7
  inputs in at most 30 s, and on 100,000 rows in at most 5 min (``--large``);
- ``predict_dist`` at least 200,000 rows/s on the fitted model (CPU time, best
  of 3);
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
replaced (``_before``: the forest gate by numpy traversal, each expert called
once on all rows), in the same run.  Measured on the 2 shared cores (load
average 4-6 from other jobs, ``OMP_NUM_THREADS=MKL_NUM_THREADS=
OPENBLAS_NUM_THREADS=1``, two runs), rows per CPU second on 10,000 rows::

    model                         gate     now          before      ratio
    defaults (BayesianCCR())      forest   146k-147k    37k-41k     3.6-4.0
    GP experts                    softmax  172k-197k    108k-147k   1.3-1.6
    GP experts                    xgboost  163k-165k    116k-118k   1.4
    poly (degree 3) experts       forest   161k-163k    41k-45k     3.6-4.0
    GP experts, 100k-row fit      forest   138k         29k         4.8

The 200,000 rows/s target is missed with every gate.  Where the default
model's CPU time goes per 10,000 rows: the forest gate 17 ms (scikit-learn's
compiled traversal of its 100 trees; 146 ms by the numpy traversal), its two
128-point sparse-GP experts about 22 ms each (two (rows, 128) x (128, 128)
products per expert at the BLAS's peak make 13 ms of it), mixture and
validation about 3 ms.  Writing the sparse GP's variance as one product
(k C kᵀ with C = L⁻ᵀ(S − I)L⁻¹) would save about 8 ms per expert but moved the
variances by 2e-6 relative (measured), far beyond the rounding the predictive
keeps.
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
N_REPEATS = 5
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


def _before(model, Xt):  # type: ignore[no-untyped-def]
    """``predict_dist`` as it was computed before the fast paths, for the ratio.

    The forest gate by the numpy traversal (``forest_predict_reference``), each
    expert called once on all rows, the gate probabilities computed again for
    the tempered weights: the same mixture to 1e-12 (tested in
    ``tests/ccr/test_predict_speed_path.py``).
    """
    import numpy as np

    from bayes_ccr.ccr.gates.trees import forest_predict_reference
    from bayes_ccr.ccr.predictive import MixturePredictive
    from bayes_ccr.ccr.structure import tempered

    Xs = model._scaled(Xt)
    gate, tau = model.gate_, model.gate_temperature_
    if gate.name == "forest" and gate._model is not None:
        G = gate._expand(forest_predict_reference(gate._model, Xs))
    else:
        G = gate.predict_proba(Xs)
    if model.gating == "hard" or tau == 1.0:
        W = model._weights(G)
    elif gate.name == "softmax":
        W = gate.predict_proba(Xs, temperature=tau)
    else:
        W = tempered(G, tau)
    mv = [e.predict_moments(Xs) for e in model.experts_]
    M = np.column_stack([m for m, _ in mv])
    V = np.column_stack([v for _, v in mv])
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
    # A tree gate's predict_proba walks every tree in numpy; the softmax gate
    # (the closed loop's) costs almost nothing beside the experts.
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
