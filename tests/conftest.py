"""Shared fixtures: paths to the paper's datasets and thread limits."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

# Small dense algebra is far faster single-threaded on 2 shared cores.
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")
os.environ.setdefault("MPLBACKEND", "Agg")

ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = ROOT.parent / "shared" / "data"


@pytest.fixture(scope="session", autouse=True)
def _torch_threads() -> None:
    try:
        import torch
    except ImportError:  # pragma: no cover
        return
    torch.set_num_threads(1)


def pytest_report_header(config: pytest.Config) -> str:
    from tests.seeds import BASE_SEED

    return f"bayes-ccr base seed: {BASE_SEED} (BAYES_CCR_TEST_SEED)"


def shared_csv(name: str) -> Path:
    """Path of a seed dataset in ../shared/data, or skip with the reason."""
    path = SHARED_DATA / name
    if not path.exists():
        pytest.skip(f"{path} not present (the paper's datasets live in ../shared/data)")
    return path


@pytest.fixture
def gshp_path() -> Path:
    return shared_csv("GSHP.csv")


@pytest.fixture
def box_path() -> Path:
    return shared_csv("Box.csv")
