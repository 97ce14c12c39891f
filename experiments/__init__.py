"""Runnable experiments; each writes its tables under ``reports/``."""
