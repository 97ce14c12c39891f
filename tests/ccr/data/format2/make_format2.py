"""How the format-2 models beside this file were written (kept as a record).

They were saved by bayes_ccr at commit beb1e6d (model format 2, before the one
``calibration`` knob), from a source tree of that commit::

    git archive beb1e6d bayes_ccr | tar -x -C /tmp/headsrc
    python tests/ccr/data/format2/make_format2.py /tmp/headsrc tests/ccr/data/format2

Each directory holds the saved model and ``expected.npz``: 11 input rows and
that version's predictive mean and 90 % interval on them.  Today's code must
load every one (``tests/ccr/test_recalibration_option.py``).  Not run by the
tests: the code that wrote them is gone.
"""

from __future__ import annotations

import sys

import numpy as np


def main(src: str, out: str) -> None:
    """Fit and save the five models with the bayes_ccr found under ``src``."""
    sys.path.insert(0, src)
    from bayes_ccr.ccr import BayesianCCR

    rng = np.random.default_rng(5)
    X = rng.uniform(size=(300, 2))
    y = 3.0 * (X[:, 0] > 0.5) + np.sin(2 * np.pi * X[:, 1])
    y = y + 0.1 * rng.standard_normal(300)
    kw = {
        "gate": "softmax",
        "expert": "poly",
        "expert_params": {"degree": 3},
        "n_clusters": 2,
        "random_state": 0,
    }
    for name, extra in [
        ("plain", {}),
        ("blocked_cv", {"calibration": "blocked_cv"}),
        ("conformal", {"recalibration": "conformal"}),
        ("mondrian", {"recalibration": "mondrian"}),
        ("isotonic", {"recalibration": "isotonic"}),
    ]:
        m = BayesianCCR(**kw, **extra).fit(X, y)
        m.save(f"{out}/v2_{name}")
        Xt = np.linspace(0, 1, 11)[:, None].repeat(2, 1)
        d = m.predict_dist(Xt)
        lo, hi = d.interval(0.9)
        np.savez(f"{out}/v2_{name}/expected.npz", X=Xt, mean=d.mean, lo=lo, hi=hi)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
