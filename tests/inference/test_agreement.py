"""The agreement table of several posteriors against a reference."""

from __future__ import annotations

import numpy as np
import pytest

from inference import Posterior
from inference.agreement import agreement
from tests.seeds import seeded


def _post(draws: np.ndarray, method: str, kind: str = "mcmc", t: float = 1.0):  # type: ignore[no-untyped-def]
    return Posterior(draws=draws, method=method, kind=kind, wall_time_s=t)


def test_shift_and_scale_show_as_smd_and_sd_ratio() -> None:
    rng = np.random.default_rng(seeded(3))
    n, p = 4000, 3
    ref = rng.standard_normal((4, n // 4, p))
    other = 0.5 + 2.0 * rng.standard_normal((1, n, p))
    out = agreement(
        {"nuts": _post(ref, "nuts", t=2.0), "wide": _post(other, "x", "ensemble")}
    )
    assert [r["method"] for r in out.rows] == ["nuts", "wide"]
    self_row, wide = out.rows
    assert self_row["max_abs_smd"] == 0.0
    assert self_row["speed_vs_reference"] == pytest.approx(1.0)
    # SMD error: both means (sd 2/sqrt(n) and 1/sqrt(n)) and the reference sd
    # (relative sd 1/sqrt(2n), times 0.5): 6 standard errors of that sum.
    se = np.sqrt((4 + 1 + 0.25 / 2) / n)
    assert np.allclose(out.per_param["wide"]["smd"], 0.5, atol=6 * se)
    assert np.allclose(out.per_param["wide"]["sd_ratio"], 2.0, rtol=6 * np.sqrt(2 / n))
    assert "min_ess_bulk" not in wide  # an ensemble has no ESS
    assert np.all(out.smd_noise > 0)
    assert out.to_dict()["reference"] == "nuts"


def test_bad_inputs_name_the_problem() -> None:
    rng = np.random.default_rng(seeded(4))
    a = _post(rng.standard_normal((2, 50, 2)), "nuts")
    b = _post(rng.standard_normal((2, 50, 3)), "b")
    with pytest.raises(ValueError, match="reference 'nuts' is not"):
        agreement({"a": a})
    with pytest.raises(ValueError, match="'b' has 3 parameters"):
        agreement({"nuts": a, "b": b})
