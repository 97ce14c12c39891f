"""Thread pools of torch and BLAS: one place that sets them.

Small dense algebra (ensemble updates, 100-row GP predictions, one CCR-MPC
step) was measured tens of times slower with several threads than with one on
a 2-core machine, so the methods limit BLAS while they run
(:func:`blas_limit`), and a process that runs many such jobs (a command, a
dask worker) pins everything once (:func:`pin_threads`).
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

__all__ = ["blas_limit", "pin_threads"]


def pin_threads(n: int = 1) -> None:
    """Pin torch and every BLAS/OpenMP pool of this process to ``n`` threads.

    Process-wide and lasting (not undone); calling it again with the same
    ``n`` costs nothing.

    Parameters
    ----------
    n : int
        Threads per pool (default 1).
    """
    import torch
    from threadpoolctl import threadpool_limits

    if torch.get_num_threads() != n:
        torch.set_num_threads(n)
    threadpool_limits(n)


@contextlib.contextmanager
def blas_limit(threads: int | None) -> Iterator[None]:
    """Limit the BLAS threads inside the block (``None`` leaves them as they are).

    Parameters
    ----------
    threads : int or None
        Threads of every BLAS pool while the block runs; restored after it.
    """
    if threads is None:
        yield
        return
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=int(threads), user_api="blas"):
        yield
