"""Ensemble kernels against their naive references."""

from __future__ import annotations

import numpy as np
import pytest

from inference.linalg import (
    Localization,
    anomalies,
    gain,
    gain_naive,
    gaspari_cohn,
    horizon_taper,
    localized_gain,
    localized_gain_naive,
    tsvd,
)


@pytest.mark.parametrize("seed", range(20))
def test_gain_equals_naive(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n, p, m = rng.integers(3, 40, size=3)
    dz = anomalies(rng.normal(size=(n, p)))
    dd = anomalies(rng.normal(size=(n, m)))
    alpha = float(rng.uniform(0.1, 10))
    np.testing.assert_allclose(
        gain(dz, dd, alpha), gain_naive(dz, dd, alpha), atol=1e-10
    )


def test_truncation_changes_the_gain() -> None:
    """Negative control: the equivalence above is not trivially true."""
    rng = np.random.default_rng(0)
    dz, dd = rng.normal(size=(30, 5)), rng.normal(size=(30, 8))
    assert not np.allclose(gain(dz, dd, 1.0, truncation=0.5), gain_naive(dz, dd, 1.0))


@pytest.mark.parametrize("seed", range(10))
def test_localized_gain_equals_naive(seed: int) -> None:
    rng = np.random.default_rng(100 + seed)
    n, p, m = 12, 6, 5
    dz, dd = anomalies(rng.normal(size=(n, p))), anomalies(rng.normal(size=(n, m)))
    loc = Localization.horizon(rng.uniform(0, 5, p), rng.uniform(0, 5, m), 3.0)
    a = rng.normal(size=(m, m))
    cd = a @ a.T + m * np.eye(m)
    np.testing.assert_allclose(
        localized_gain(dz, dd, 2.0, cd, loc),
        localized_gain_naive(dz, dd, 2.0, cd, loc),
        rtol=1e-9,
    )


def test_gaspari_cohn_known_values() -> None:
    assert gaspari_cohn(0.0) == pytest.approx(1.0)
    assert gaspari_cohn(2.0) == 0.0
    assert gaspari_cohn(5.0) == 0.0
    eps = 1e-9
    assert gaspari_cohn(1 - eps) == pytest.approx(gaspari_cohn(1 + eps), abs=1e-6)
    r = np.linspace(0, 2, 50)
    assert np.all(np.diff(gaspari_cohn(r)) <= 1e-12)  # decreasing


def test_horizon_taper_shape_and_support() -> None:
    rho = horizon_taper(np.repeat(np.arange(4.0), 2), np.arange(4.0), radius=2.0)
    assert rho.shape == (8, 4)
    assert rho[0, 0] == 1.0
    assert rho[0, 2] == 0.0


def test_tsvd_keeps_energy() -> None:
    m = np.diag([3.0, 2.0, 1.0, 0.1])
    _, s, _ = tsvd(m, 0.9)
    assert np.allclose(s, [3.0, 2.0])
    _, s, _ = tsvd(m, 1.0)
    assert s.size == 4
    with pytest.raises(ValueError, match="truncation"):
        tsvd(m, 0.0)


def test_localization_validates() -> None:
    with pytest.raises(ValueError, match="in \\[0, 1\\]"):
        Localization(param_obs=np.full((2, 2), 2.0))
