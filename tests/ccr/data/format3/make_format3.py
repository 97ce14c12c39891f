"""How the format-3 models beside this file were written (kept as a record).

They were saved by bayes_ccr at commit 947a402 (model format 3, before the
estimator exported its fitted state through ``state()``), from the repository
root::

    python tests/ccr/data/format3/make_format3.py tests/ccr/data/format3

Each directory holds the saved model and ``expected.npz``: 11 input rows and
that version's predictive mixture (weights, means, variances) on them.  Today's
code must load every one and give the same mixture (``tests/ccr/test_io.py``).
"""

from __future__ import annotations

import sys
import warnings

import numpy as np


def main(out: str) -> None:
    """Fit and save the three models with the bayes_ccr on the path."""
    from bayes_ccr.ccr import BayesianCCR

    rng = np.random.default_rng(5)
    X = rng.uniform(size=(160, 2))
    y = 3.0 * (X[:, 0] > 0.5) + np.sin(2 * np.pi * X[:, 1])
    y = y + 0.1 * rng.standard_normal(160)
    cases = {
        "softmax_gp_mondrian": {
            "gate": "softmax",
            "expert": "gp",
            "calibration": "mondrian",
            "calibration_fraction": 0.25,
        },
        "xgboost_poly_conformal": {
            "gate": "xgboost",
            "expert": "poly",
            "calibration": "conformal",
        },
        "forest_sparse_gp_blocked_cv": {"gate": "forest", "expert": "sparse_gp"},
    }
    Xt = np.linspace(0, 1, 11)[:, None].repeat(2, 1)
    for name, kw in cases.items():
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            m = BayesianCCR(n_clusters=2, random_state=0, **kw).fit(X, y)
        m.save(f"{out}/v3_{name}")
        d = m.predict_dist(Xt)
        np.savez(
            f"{out}/v3_{name}/expected.npz",
            X=Xt,
            weights=d.weights,
            means=d.means,
            variances=d.variances,
        )


if __name__ == "__main__":
    main(sys.argv[1])
