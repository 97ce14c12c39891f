"""Ensemble linear algebra shared by the smoothers, with naive references for tests.

All ensembles are rows first: parameters ``(n_members, n_params)``, predictions
``(n_members, n_obs)``. Predictions are whitened by the noise Cholesky factor before
they reach these kernels, so the noise covariance is the identity here (``C_D = I``).

The Kalman-type gain of both smoothers is

    K = dZ^T dD (dD^T dD + alpha I)^{-1}            (n_params, n_obs)

with ``dZ``, ``dD`` the ensemble anomalies scaled by ``1/sqrt(n_members - 1)``. With the
thin SVD ``dD = V S U^T`` this equals ``dZ^T V diag(s / (s^2 + alpha)) U^T`` exactly;
truncating the SVD (keeping a fraction of the energy ``sum s^2``) regularises it. That
is :func:`gain`; :func:`gain_naive` forms and solves the dense system, for tests.

Localisation (:class:`Localization`) tapers the covariances the gain is made of,
elementwise (Schur products, Houtekamer & Mitchell 2001):

    K = (rho_zd o C_ZD) (rho_dd o C_DD + alpha C_D)^{-1}

with ``rho_zd`` (n_params, n_obs) and, optionally, ``rho_dd`` (n_obs, n_obs) in [0, 1].
:meth:`Localization.horizon` builds both from positions in time with the Gaspari-Cohn
(1999) function. Tapering ``C_DD`` as well as ``C_ZD`` matters: with as many members as
observations the sample ``C_DD`` is too noisy to invert untapered (on the 192-parameter
test problem tapering only the gain left about 0.05 more relative error).
:func:`localized_gain` is that gain, :func:`localized_gain_naive` its reference.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

Array = npt.NDArray[np.floating[Any]]


def anomalies(ensemble: Array) -> Array:
    """Centred ensemble scaled by ``1/sqrt(n_members - 1)``, same shape."""
    n = ensemble.shape[0]
    return (ensemble - ensemble.mean(0)) / np.sqrt(n - 1)


def tsvd(matrix: Array, truncation: float) -> tuple[Array, Array, Array]:
    """Thin SVD keeping the leading singular values with ``truncation`` of the energy.

    Parameters
    ----------
    matrix : array, shape (a, b)
    truncation : float in (0, 1]
        Fraction of ``sum(s**2)`` to keep; 1 keeps every non-negligible value.

    Returns
    -------
    u, s, vt : arrays of shapes (a, r), (r,), (r, b)
    """
    if not 0 < truncation <= 1:
        raise ValueError(f"truncation must be in (0, 1]; got {truncation}")
    u, s, vt = np.linalg.svd(matrix, full_matrices=False)
    if s.size == 0 or s[0] == 0:
        return u[:, :0], s[:0], vt[:0]
    energy = np.cumsum(s**2) / np.sum(s**2)
    r = int(np.searchsorted(energy, truncation - 1e-12) + 1)
    # Drop values at round-off level whatever the truncation.
    r = min(r, int(np.sum(s > s[0] * 1e-12)))
    return u[:, :r], s[:r], vt[:r]


def gain(dz: Array, dd: Array, alpha: float, truncation: float = 1.0) -> Array:
    """Ensemble gain ``dZ^T dD (dD^T dD + alpha I)^{-1}`` via a truncated SVD.

    Parameters
    ----------
    dz : array, shape (n_members, n_params)
        Parameter anomalies.
    dd : array, shape (n_members, n_obs)
        Whitened prediction anomalies.
    alpha : float
        Positive multiple of the (identity) noise covariance: the ES-MDA inflation
        factor, or ``1 + lambda`` in LM-IES.
    truncation : float
        Energy fraction kept in the SVD of ``dd``.

    Returns
    -------
    array, shape (n_params, n_obs)
    """
    if alpha <= 0:
        raise ValueError(f"alpha must be > 0; got {alpha}")
    v, s, ut = tsvd(dd, truncation)  # dd = v diag(s) ut
    return (dz.T @ v) * (s / (s**2 + alpha)) @ ut


def gain_naive(dz: Array, dd: Array, alpha: float) -> Array:
    """Reference for :func:`gain` (no truncation): dense solve of the n_obs system."""
    m = dd.shape[1]
    c_dd = dd.T @ dd + alpha * np.eye(m)
    return np.linalg.solve(c_dd, (dz.T @ dd).T).T


def gaspari_cohn(r: npt.ArrayLike) -> Array:
    """Gaspari & Cohn (1999, Eqn 4.10) compactly supported correlation function.

    ``r`` is distance divided by the half-width ``c``; the function is 1 at 0 and 0 for
    ``r >= 2``.
    """
    dist: Array = np.abs(np.asarray(r, dtype=float))
    out = np.zeros_like(dist)
    a = dist <= 1
    b = (dist > 1) & (dist < 2)
    ra = dist[a]
    out[a] = -0.25 * ra**5 + 0.5 * ra**4 + 0.625 * ra**3 - 5 / 3 * ra**2 + 1
    rb = dist[b]
    out[b] = (
        rb**5 / 12
        - 0.5 * rb**4
        + 0.625 * rb**3
        + 5 / 3 * rb**2
        - 5 * rb
        + 4
        - 2 / (3 * rb)
    )
    return np.clip(out, 0.0, 1.0)


def horizon_taper(
    param_positions: npt.ArrayLike, obs_positions: npt.ArrayLike, radius: float
) -> Array:
    """Gaspari-Cohn taper between parameter and observation positions in time.

    Parameters
    ----------
    param_positions : array_like, shape (n_params,)
        Time (or any 1-D coordinate) each parameter acts at, e.g. the step of a control.
    obs_positions : array_like, shape (n_obs,)
        Time of each observation.
    radius : float
        Distance at which the taper reaches zero (``2c`` in Gaspari-Cohn's notation).

    Returns
    -------
    array, shape (n_params, n_obs)
        Values in [0, 1], 1 where the distance is 0. Pass it as ``localization=`` to
        :func:`inference.esmda` or :func:`inference.lm_ies`.
    """
    if not radius > 0:
        raise ValueError(f"radius must be > 0; got {radius}")
    p = np.asarray(param_positions, dtype=float).reshape(-1, 1)
    o = np.asarray(obs_positions, dtype=float).reshape(1, -1)
    return gaspari_cohn(np.abs(p - o) / (radius / 2))


def _check_taper(taper: npt.ArrayLike, shape: tuple[int, int], name: str) -> Array:
    rho = np.asarray(taper, dtype=float)
    if rho.shape != shape:
        raise ValueError(f"{name} must have shape {shape}; got {rho.shape}")
    if not np.all(np.isfinite(rho)) or np.any(rho < 0) or np.any(rho > 1):
        raise ValueError(f"{name} entries must lie in [0, 1]")
    return rho


@dataclass(frozen=True, eq=False)
class Localization:
    """Tapers for covariance localisation of an ensemble gain.

    Parameters
    ----------
    param_obs : array, shape (n_params, n_obs)
        Taper of the parameter-prediction cross-covariance ``C_ZD``.
    obs_obs : array, shape (n_obs, n_obs), optional
        Taper of the prediction covariance ``C_DD``; None leaves it untapered.

    Examples
    --------
    >>> loc = Localization.horizon(param_times, obs_times, radius=4.0)  # doctest: +SKIP
    """

    param_obs: Array
    obs_obs: Array | None = None

    def __post_init__(self) -> None:
        po = np.asarray(self.param_obs, dtype=float)
        if po.ndim != 2:
            raise ValueError(f"param_obs must be 2-D (n_params, n_obs); got {po.shape}")
        object.__setattr__(self, "param_obs", _check_taper(po, po.shape, "param_obs"))
        if self.obs_obs is not None:
            m = po.shape[1]
            object.__setattr__(
                self, "obs_obs", _check_taper(self.obs_obs, (m, m), "obs_obs")
            )

    @classmethod
    def horizon(
        cls,
        param_positions: npt.ArrayLike,
        obs_positions: npt.ArrayLike,
        radius: float,
    ) -> Localization:
        """Gaspari-Cohn tapers from positions in time (see :func:`horizon_taper`)."""
        return cls(
            param_obs=horizon_taper(param_positions, obs_positions, radius),
            obs_obs=horizon_taper(obs_positions, obs_positions, radius),
        )

    def check(self, n_params: int, n_obs: int) -> Localization:
        """Raise unless the tapers fit a problem of this size; returns self."""
        if self.param_obs.shape != (n_params, n_obs):
            raise ValueError(
                "localization.param_obs must have shape (n_params, n_obs) = "
                f"({n_params}, {n_obs}); got {self.param_obs.shape}"
            )
        return self


def as_localization(
    localization: Localization | npt.ArrayLike | None, n_params: int, n_obs: int
) -> Localization | None:
    """Accept a :class:`Localization`, a bare ``param_obs`` taper array, or None."""
    if localization is None:
        return None
    if not isinstance(localization, Localization):
        localization = Localization(param_obs=np.asarray(localization, dtype=float))
    return localization.check(n_params, n_obs)


def localized_gain(
    dz: Array, dd: Array, alpha: float, noise_cov: Array, loc: Localization
) -> Array:
    """``(rho_zd o dZ^T dD)(rho_dd o dD^T dD + alpha C_D)^{-1}``, raw predictions.

    Parameters
    ----------
    dz : array, shape (n_members, n_params)
    dd : array, shape (n_members, n_obs)
        Prediction anomalies in the observations' own units.
    alpha : float
    noise_cov : array, shape (n_obs, n_obs)
    loc : Localization

    Returns
    -------
    array, shape (n_params, n_obs)
    """
    c_zd = loc.param_obs * (dz.T @ dd)
    c_dd = dd.T @ dd
    if loc.obs_obs is not None:
        c_dd = loc.obs_obs * c_dd
    from scipy.linalg import cho_factor, cho_solve

    # Both terms are symmetric positive (semi-)definite, and alpha C_D is definite.
    factor = cho_factor(c_dd + alpha * noise_cov, lower=True)
    return cho_solve(factor, c_zd.T).T


def localized_gain_naive(
    dz: Array, dd: Array, alpha: float, noise_cov: Array, loc: Localization
) -> Array:
    """Reference for :func:`localized_gain`: explicit inverse, loops over entries."""
    n_params, n_obs = loc.param_obs.shape
    c_zd = np.zeros((n_params, n_obs))
    c_dd = np.zeros((n_obs, n_obs))
    n = dz.shape[0]
    for j in range(n):
        c_zd += np.outer(dz[j], dd[j])
        c_dd += np.outer(dd[j], dd[j])
    c_zd *= loc.param_obs
    if loc.obs_obs is not None:
        c_dd *= loc.obs_obs
    return c_zd @ np.linalg.inv(c_dd + alpha * noise_cov)
