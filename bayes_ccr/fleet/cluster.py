"""The dask.distributed engine, and the ``--scheduler`` switch that picks an engine.

:func:`make_engine` takes the ``--scheduler`` value:

``"none"``
    :class:`~bayes_ccr.fleet.engine.SerialEngine`, the tasks one after the
    other in this process (no dask needed).
``"local"``
    :class:`DaskEngine` on a ``LocalCluster`` of ``n_workers`` processes
    (default: the cores this process may use), one thread each.
an address (``tcp://host:8786``)
    :class:`DaskEngine` on a running dask scheduler; ``n_workers`` then means
    "wait until that many workers have joined".

Retries are dask's own (``Client.map(..., retries=)``). Tasks and results
travel as dask serialises them; nothing here unpickles bytes of its own.

dask is an optional extra: ``pip install 'bayes-ccr[dask]'``.
"""

from __future__ import annotations

import logging
import re
import time
import traceback
from collections.abc import Callable, Iterator
from typing import Any

from bayes_ccr.fleet.engine import (
    Engine,
    Outcome,
    SerialEngine,
    Timed,
    available_cores,
    describe,
    failed,
    pickled_size,
    pinned_call,
    succeeded,
)

__all__ = ["DaskEngine", "make_engine", "parse_scheduler", "tune_malloc"]

_ADDRESS = re.compile(r"^((tcp|tls|ws|wss|ucx|inproc)://)?[\w.\-\[\]:]+:\d+$")

_MALLOC_TUNED = False


def tune_malloc() -> bool:
    """Undo, in a dask worker, what ``MALLOC_TRIM_THRESHOLD_`` does to glibc.

    dask's nanny starts workers with ``MALLOC_TRIM_THRESHOLD_=65536`` (to hand
    freed memory back to the OS). Setting that variable also freezes glibc's
    mmap threshold at 128 KiB, so every larger temporary array is a fresh
    ``mmap`` whose pages fault in one by one: a CCR-MPC closed loop took 2.1
    million minor page faults and 1.6 times the wall time of the same run
    outside dask (measured on this machine; 9 thousand faults there). Raising
    both thresholds (arrays below 32 MiB from the heap, trim above 64 MiB)
    brings it back to the serial time. Linux/glibc only; returns whether it
    took effect (once per process).
    """
    global _MALLOC_TUNED
    if _MALLOC_TUNED:
        return True
    try:
        import ctypes

        libc = ctypes.CDLL("libc.so.6")
        m_trim_threshold, m_mmap_threshold = -1, -3
        ok = libc.mallopt(m_mmap_threshold, 32 * 2**20) == 1
        ok = libc.mallopt(m_trim_threshold, 64 * 2**20) == 1 and ok
    except (OSError, AttributeError):  # not glibc
        return False
    _MALLOC_TUNED = ok
    return ok


def _pinned_task(fn: Callable[[Any], Any], item: Any) -> Timed:
    """:func:`~bayes_ccr.fleet.engine.pinned_call` in a worker, malloc tuned."""
    tune_malloc()
    return pinned_call(fn, item)


class DaskEngine(Engine):
    """Tasks on a dask.distributed cluster: a ``LocalCluster`` or an address.

    Parameters
    ----------
    scheduler : str
        ``"local"`` for a ``LocalCluster`` (processes, one thread each), or a
        scheduler address such as ``tcp://10.0.0.5:8786``.
    n_workers : int, optional
        Local: worker processes (default :func:`available_cores`). Address:
        wait until this many workers have joined (default: do not wait).
    timeout_s : float
        How long to wait for a remote scheduler or its workers.

    Notes
    -----
    A task that raises is run again by the scheduler up to ``retries`` times
    (dask's task retries). A task whose worker is lost is rescheduled under
    dask's ``distributed.scheduler.allowed-failures``: once on a
    ``LocalCluster`` (set here), dask's default of 3 on a remote scheduler
    unless it sets its own. :attr:`Outcome.attempts` counts both, read from
    the scheduler's record of the task. On a ``LocalCluster`` a worker also
    holds one task at a time (``distributed.scheduler.worker-saturation =
    1.0``: the next goes to whichever worker frees up first) and the workers'
    sampling profiler is off (``distributed.worker.profile.enabled = False``).
    On every worker, local or remote, the first task calls :func:`tune_malloc`.
    """

    def __init__(
        self,
        scheduler: str = "local",
        n_workers: int | None = None,
        timeout_s: float = 60.0,
    ) -> None:
        try:
            import dask
            from dask.distributed import Client, LocalCluster
        except ImportError as exc:  # pragma: no cover - depends on the install
            raise ImportError(
                "the dask engine needs the optional extra: pip install "
                "'bayes-ccr[dask]' (or run with --scheduler none)"
            ) from exc
        if n_workers is not None and n_workers < 1:
            raise ValueError(f"n_workers must be >= 1, got {n_workers}")
        self._cluster: Any = None
        if scheduler == "local":
            n = available_cores() if n_workers is None else int(n_workers)
            # No sampling profiler on the workers: it wakes every 10 ms, takes the
            # GIL and walks the task's stack (there is no dashboard to show it).
            # One task in flight per worker thread (saturation 1.0, not 1.1): a
            # second task waiting behind a long one on a busy worker while
            # another worker idles costs more than a round trip per task.
            local = {
                "distributed.scheduler.allowed-failures": 1,
                "distributed.scheduler.worker-saturation": 1.0,
                "distributed.worker.profile.enabled": False,
            }
            with dask.config.set(local):
                self._cluster = LocalCluster(
                    n_workers=n,
                    threads_per_worker=1,
                    processes=True,
                    dashboard_address=None,
                    silence_logs=logging.ERROR,
                )
                self.client: Any = Client(self._cluster)
            self.n_workers = n
        else:
            address = parse_scheduler(scheduler)
            self.client = Client(address, timeout=timeout_s)
            if n_workers is not None:
                self.client.wait_for_workers(n_workers, timeout=timeout_s)
            self.n_workers = len(self.client.scheduler_info()["workers"])
            if self.n_workers < 1:
                self.client.close()
                raise ValueError(f"the scheduler at {address} has no workers")
            self.dashboard_link = self.client.dashboard_link
        self.scheduler = scheduler

    def _outcomes(
        self,
        fn: Callable[[Any], Any],
        items: list[Any],
        retries: int,
        names: list[str],
    ) -> Iterator[Outcome]:
        """Outcomes as tasks finish (see :meth:`Engine.run`)."""
        from dask.distributed import as_completed

        sent = [pickled_size((fn, x)) for x in items]
        # Keys share one prefix (dask's task group: the function's name, then the
        # hex stamp), so the scheduler sees one group of like tasks, learns their
        # duration and queues them, handing each to the next free worker; with a
        # prefix per task it assigned them up front and left a worker idle (one
        # ran 5 of 8 houses, the other 3).
        group = re.sub(r"\W", "_", getattr(fn, "__name__", "task")).strip("_")
        stamp = f"{time.time_ns():x}"
        futures = self.client.map(
            _pinned_task,
            [fn] * len(items),
            items,
            key=[f"{group or 'task'}-{stamp}-{i}-{n}" for i, n in enumerate(names)],
            pure=False,
            retries=retries,
        )
        index = {f.key: i for i, f in enumerate(futures)}

        # Defined here, not at module level, so that cloudpickle ships it by
        # value: a remote scheduler need not have bayes_ccr installed.
        def tries_on_scheduler(
            dask_scheduler: Any, keys: list[str]
        ) -> dict[str, tuple[int, int]]:
            """Per key: (retries used after exceptions, workers lost running it)."""
            tasks = dask_scheduler.tasks
            return {
                k: (retries - tasks[k].retries, tasks[k].suspicious)
                for k in keys
                if k in tasks
            }

        for batch in as_completed(futures).batches():
            tries = self.client.run_on_scheduler(
                tries_on_scheduler, keys=[f.key for f in batch]
            )
            for fut in batch:
                i = index[fut.key]
                retried, lost = tries.get(fut.key, (0, 0))
                if fut.status == "finished":
                    yield succeeded(i, 1 + retried + lost, fut.result(), sent[i])
                    fut.release()
                    continue
                try:
                    exc: BaseException = fut.exception()
                    tb = fut.traceback()
                except Exception as cancelled:  # cancelled futures have none
                    exc, tb = cancelled, None
                text = "".join(traceback.format_tb(tb)) if tb is not None else None
                fut.release()
                # KilledWorker: the last lost worker was the last attempt.
                last = 0 if type(exc).__name__ == "KilledWorker" else 1
                yield failed(i, retried + lost + last, describe(exc), text, sent[i])

    def close(self) -> None:
        """Close the client and a local cluster."""
        self.client.close()
        if self._cluster is not None:
            self._cluster.close()


def parse_scheduler(value: str) -> str:
    """Check a ``--scheduler`` value: ``local``, ``none`` or ``host:port``.

    Returns the value (an address with ``tcp://`` added when no protocol is given).
    """
    if value in ("local", "none"):
        return value
    if not isinstance(value, str) or not _ADDRESS.match(value):
        raise ValueError(
            "--scheduler must be local, none or a dask scheduler address such as "
            f"tcp://10.0.0.5:8786, got {value!r}"
        )
    return value if "://" in value else f"tcp://{value}"


def make_engine(scheduler: str = "local", n_workers: int | None = None) -> Engine:
    """The engine for a ``--scheduler`` value (see the module docstring).

    Parameters
    ----------
    scheduler : str
        ``"none"``, ``"local"`` or a scheduler address.
    n_workers : int, optional
        Workers of a local cluster (default: the cores), or how many workers
        to wait for at an address. ``"none"`` takes only 1.

    Returns
    -------
    Engine
        Close it when done (or use it as a context manager).
    """
    scheduler = parse_scheduler(scheduler)
    if n_workers is not None and (
        isinstance(n_workers, bool) or not isinstance(n_workers, int) or n_workers < 1
    ):
        raise ValueError(f"--workers must be a positive integer, got {n_workers!r}")
    if scheduler == "none":
        if n_workers not in (None, 1):
            raise ValueError(
                f"--workers {n_workers} needs a cluster: --scheduler none runs the "
                "tasks one after the other in this process"
            )
        return SerialEngine()
    return DaskEngine(scheduler, n_workers)
