"""Data layer: loaders, validation, Eqn 28 scaling, calendar inputs, blocked splits."""

from bayes_ccr.data.calendar import CALENDAR_FEATURES, calendar_features
from bayes_ccr.data.dataset import Dataset
from bayes_ccr.data.errors import DataError, DataWarning
from bayes_ccr.data.loaders import load_csv
from bayes_ccr.data.scaling import RangeScaler, cluster_features, cluster_weight
from bayes_ccr.data.splits import blocked_splits, distinct_prefix, weather_groups

__all__ = [
    "CALENDAR_FEATURES",
    "DataError",
    "DataWarning",
    "Dataset",
    "RangeScaler",
    "blocked_splits",
    "calendar_features",
    "cluster_features",
    "cluster_weight",
    "distinct_prefix",
    "load_csv",
    "weather_groups",
]
