"""Errors and warnings of the data layer."""


class DataError(ValueError):
    """Bad input data."""


class DataWarning(UserWarning):
    """Something in the data that the user should know about."""
