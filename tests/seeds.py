"""The suite's base seed: ``BAYES_CCR_TEST_SEED=N make test`` reruns it on new paths.

Statistical tests take their seeds from :func:`seeded`, so one variable moves every
sampling path at once; CI runs the default (0), which leaves each test's own seed
as written. A test that fails for some base seed has a tolerance that is not derived
from its sample size.
"""

from __future__ import annotations

import os

BASE_SEED = int(os.environ.get("BAYES_CCR_TEST_SEED", "0"))


def seeded(seed: int) -> int:
    """A test's own ``seed`` moved by the base seed (unchanged for base seed 0)."""
    return int(seed) + 7919 * BASE_SEED
