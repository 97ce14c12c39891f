"""Warnings and errors of the inference package."""

from __future__ import annotations


class InferenceWarning(UserWarning):
    """Base class of warnings issued by :mod:`inference`."""


class NonFiniteForwardWarning(InferenceWarning):
    """The forward returned NaN or inf for some members, which were rejected."""


class NonFiniteForwardError(ValueError):
    """The forward returned NaN or inf where the method cannot reject the point."""
