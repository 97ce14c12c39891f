"""Small helpers shared by the methods: seeds, BLAS threads, failed forward rows."""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np
import numpy.typing as npt

from inference.errors import NonFiniteForwardError, NonFiniteForwardWarning
from inference.problem import InverseProblem
from inference.threads import blas_limit as blas_limit  # re-exported for the methods

Array = npt.NDArray[np.floating[Any]]
SeedLike = int | np.random.Generator | None


def as_rng(seed: SeedLike) -> tuple[np.random.Generator, int | None]:
    """The Generator to draw from, and the seed to record (None unless an int)."""
    if isinstance(seed, bool) or not (
        seed is None or isinstance(seed, int | np.integer | np.random.Generator)
    ):
        raise TypeError(f"seed must be an int, a numpy Generator or None; got {seed!r}")
    record = int(seed) if isinstance(seed, int | np.integer) else None
    return np.random.default_rng(seed), record


def nonfinite_rows(y: Array) -> npt.NDArray[np.int_]:
    """Indices of rows holding NaN or inf."""
    return np.flatnonzero(~np.all(np.isfinite(y), axis=1))


def warn_rejected(method: str, member_ids: npt.ArrayLike, what: str) -> None:
    """Warn that members were rejected because their forward was not finite."""
    ids = np.asarray(member_ids).tolist()
    warnings.warn(
        f"{method}: forward returned NaN/inf for members {ids}; {what}",
        NonFiniteForwardWarning,
        stacklevel=3,
    )


def evaluate_and_drop(
    problem: InverseProblem,
    method: str,
    x: Array,
    member_ids: npt.NDArray[np.int_],
    *,
    min_members: int = 2,
) -> tuple[Array, npt.NDArray[np.bool_]]:
    """Evaluate an ensemble; return predictions and the mask of members kept.

    Members with non-finite predictions are rejected (dropped from the ensemble) with a
    :class:`NonFiniteForwardWarning` naming them; if fewer than ``min_members`` or fewer
    than half remain, :class:`NonFiniteForwardError` is raised instead.
    """
    y = problem.evaluate(x)
    bad = nonfinite_rows(y)
    keep = np.ones(x.shape[0], dtype=bool)
    if bad.size:
        keep[bad] = False
        n_left = int(keep.sum())
        if n_left < max(min_members, x.shape[0] / 2):
            raise NonFiniteForwardError(
                f"{method}: forward returned NaN/inf for members "
                f"{member_ids[bad].tolist()} ({bad.size} of {x.shape[0]}); too few left"
            )
        warn_rejected(method, member_ids[bad], "they are dropped from the ensemble")
    return y, keep
