"""One engine for independent tasks: serial here, or dask.distributed.

:func:`make_engine` takes the ``--scheduler`` switch:

``"none"``
    :class:`SerialEngine`, the tasks one after the other in this process.
``"local"``
    :class:`DaskEngine` on a ``LocalCluster`` of ``n_workers`` processes
    (default: the cores this process may use), one thread each.
an address (``tcp://host:8786``)
    :class:`DaskEngine` on a running dask scheduler; ``n_workers`` then means
    "wait until that many workers have joined".

Both engines pin torch and BLAS to one thread inside every task (small dense
algebra is much slower multithreaded, see :func:`pin_threads`), retry a failed
task once (:meth:`Engine.run`), and report each task as an :class:`Outcome`
with its attempts, error, compute time and the bytes it shipped. The numbers a
task computes depend on its arguments only (seeds are spawned per task with
``numpy.random.SeedSequence`` by the callers), so they do not depend on the
engine, the number of workers or the order the tasks finish in.

dask is an optional extra: ``pip install 'bayes-ccr[dask]'``.
"""

from __future__ import annotations

import logging
import os
import pickle
import re
import socket
import time
import traceback
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = [
    "DaskEngine",
    "Engine",
    "Outcome",
    "SerialEngine",
    "TaskFailedError",
    "available_cores",
    "make_engine",
    "parse_scheduler",
    "pin_threads",
    "spawn_seeds",
    "tune_malloc",
]

_ADDRESS = re.compile(r"^((tcp|tls|ws|wss|ucx|inproc)://)?[\w.\-\[\]:]+:\d+$")


class TaskFailedError(RuntimeError):
    """A task of :meth:`Engine.map` failed on every attempt."""


@dataclass(frozen=True)
class Outcome:
    """What became of one task.

    Attributes
    ----------
    index : int
        Position of the task in the list given to :meth:`Engine.run`.
    ok : bool
    value : Any
        The task's return value (``None`` when it failed).
    error : str or None
        ``"ExceptionType: message"`` of the last attempt.
    traceback : str or None
        The last attempt's traceback, as text.
    attempts : int
        1, or 2 after a retry.
    compute_s : float
        Seconds inside the task function on the worker (last attempt).
    bytes_sent, bytes_returned : int
        Pickled size of the task (function and argument, as cloudpickle ships
        them) and of its return value: the bytes a cluster moves per task.
    cpu_s : float
        CPU seconds of the worker process in the task (last attempt); below
        ``compute_s`` when other jobs share the worker's core.
    started_at : float
        Unix time the last attempt started on its worker.
    worker : str
        ``host:pid`` of the process that ran the last attempt.
    """

    index: int
    ok: bool
    value: Any
    error: str | None
    traceback: str | None
    attempts: int
    compute_s: float
    bytes_sent: int
    bytes_returned: int
    cpu_s: float = 0.0
    started_at: float = 0.0
    worker: str = ""


def spawn_seeds(seed: int, n: int) -> list[int]:
    """``n`` task seeds from ``SeedSequence(seed).spawn(n)``, each below 2**31.

    Task ``i``'s seed depends on ``seed`` and ``i`` only (not on ``n``, the
    engine or the order tasks run in); below 2**31 so that a run may add small
    offsets (``seed + 1``) and hand it to libraries that take 32-bit seeds.
    """
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    children = np.random.SeedSequence(seed).spawn(n)
    return [int(c.generate_state(1, dtype=np.uint32)[0] >> 1) for c in children]


def available_cores() -> int:
    """Cores this process may run on (its affinity mask where the OS has one)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - macOS, Windows
        return os.cpu_count() or 1


def pin_threads(n: int = 1) -> None:
    """Pin torch and the BLAS/OpenMP pools of this process to ``n`` threads."""
    import torch
    from threadpoolctl import threadpool_limits

    if torch.get_num_threads() != n:
        torch.set_num_threads(n)
    threadpool_limits(n)


_Timed = tuple[Any, float, float, float, str]


def _pinned_call(fn: Callable[[Any], Any], item: Any) -> _Timed:
    """Run ``fn(item)`` single-threaded.

    Returns the value, wall and CPU seconds, the Unix start time and ``host:pid``.
    """
    pin_threads(1)
    start, tic, cpu = time.time(), time.perf_counter(), time.process_time()
    value = fn(item)
    wall, cpu = time.perf_counter() - tic, time.process_time() - cpu
    return value, wall, cpu, start, f"{socket.gethostname()}:{os.getpid()}"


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


def _pinned_task(fn: Callable[[Any], Any], item: Any) -> _Timed:
    """:func:`_pinned_call` in a dask worker, with glibc's thresholds tuned."""
    tune_malloc()
    return _pinned_call(fn, item)


def _size(obj: Any) -> int:
    """Pickled bytes of ``obj`` (cloudpickle, as dask ships it, where installed)."""
    try:
        import cloudpickle

        return len(cloudpickle.dumps(obj))
    except ImportError:  # pragma: no cover - the serial engine without dask
        try:
            return len(pickle.dumps(obj))
        except Exception:  # a lambda: no size without cloudpickle
            return -1


def _describe(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {' '.join(str(exc).split())}"


class Engine:
    """Runs independent tasks; subclasses say where.

    Attributes
    ----------
    scheduler : str
        ``"none"``, ``"local"`` or the scheduler address.
    n_workers : int
        Workers the tasks are spread over.
    dashboard_link : str or None
        The dask dashboard, where there is one.
    """

    scheduler: str = "none"
    n_workers: int = 1
    dashboard_link: str | None = None

    def run(
        self,
        fn: Callable[[Any], Any],
        items: Sequence[Any],
        *,
        retries: int = 1,
        keys: Sequence[str] | None = None,
    ) -> Iterator[Outcome]:
        """Run ``fn(item)`` for every item; yield outcomes as tasks finish.

        A task that raises (or whose worker is lost) is run again up to
        ``retries`` times; then its :class:`Outcome` carries the error and the
        other tasks go on. ``fn`` must be importable or picklable by
        cloudpickle, and so must the items and the return values.

        Parameters
        ----------
        fn : callable
        items : sequence
        retries : int
            Extra attempts of a failed task (default 1).
        keys : sequence of str, optional
            Names of the tasks (dask keys, shown on the dashboard).
        """
        raise NotImplementedError

    def map(self, fn: Callable[[Any], Any], items: Sequence[Any]) -> list[Any]:
        """``[fn(x) for x in items]`` through the engine, in the order of items.

        Raises
        ------
        TaskFailedError
            When a task failed on every attempt (after the others finished).
        """
        items = list(items)
        values: list[Any] = [None] * len(items)
        failed: list[Outcome] = []
        for out in self.run(fn, items):
            if out.ok:
                values[out.index] = out.value
            else:
                failed.append(out)
        if failed:
            first = min(failed, key=lambda o: o.index)
            raise TaskFailedError(
                f"{len(failed)} of {len(items)} tasks failed; task {first.index}: "
                f"{first.error}\n{first.traceback or ''}"
            )
        return values

    def close(self) -> None:
        """Release the workers (a no-op for the serial engine)."""

    def __enter__(self) -> Engine:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class SerialEngine(Engine):
    """The tasks one after the other in this process (``--scheduler none``)."""

    scheduler = "none"
    n_workers = 1

    def run(
        self,
        fn: Callable[[Any], Any],
        items: Sequence[Any],
        *,
        retries: int = 1,
        keys: Sequence[str] | None = None,
    ) -> Iterator[Outcome]:
        """See :meth:`Engine.run`; outcomes come in the order of ``items``."""
        for i, item in enumerate(items):
            sent = _size((fn, item))
            for attempt in range(1, retries + 2):
                try:
                    value, seconds, cpu, start, where = _pinned_call(fn, item)
                except Exception as exc:
                    err, tb = _describe(exc), traceback.format_exc()
                    if attempt <= retries:
                        continue
                    yield Outcome(i, False, None, err, tb, attempt, 0.0, sent, 0)
                else:
                    yield Outcome(
                        i,
                        True,
                        value,
                        None,
                        None,
                        attempt,
                        seconds,
                        sent,
                        _size(value),
                        cpu,
                        start,
                        where,
                    )
                break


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
    On a ``LocalCluster`` the scheduler gives up on a task at its first lost
    worker (``distributed.scheduler.allowed-failures = 0``), so that a lost
    worker counts as one failed attempt of :meth:`Engine.run`'s retry, as an
    exception does, a worker holds one task at a time
    (``distributed.scheduler.worker-saturation = 1.0``: the next goes to
    whichever worker frees up first) and the workers' sampling profiler is off
    (``distributed.worker.profile.enabled = False``). A remote scheduler keeps
    its own setting (dask's default reschedules a task 3 times) before the
    task's error reaches us. On every worker, local or remote, the first task
    calls :func:`tune_malloc`.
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
                "distributed.scheduler.allowed-failures": 0,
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

    def run(
        self,
        fn: Callable[[Any], Any],
        items: Sequence[Any],
        *,
        retries: int = 1,
        keys: Sequence[str] | None = None,
    ) -> Iterator[Outcome]:
        """See :meth:`Engine.run`; outcomes come as tasks finish."""
        from dask.distributed import as_completed

        items = list(items)
        stamp = f"{time.time_ns():x}"
        names = [f"task-{i}" for i in range(len(items))] if keys is None else keys
        if len(names) != len(items):
            raise ValueError(f"{len(names)} keys for {len(items)} tasks")
        # dask serialises each task itself (cloudpickle where plain pickle cannot,
        # by value for modules registered with cloudpickle.register_pickle_by_value);
        # nothing here unpickles bytes of its own.
        sent = [_size((fn, x)) for x in items]

        # Keys share one prefix (dask's task group: the function's name, then the
        # hex stamp), so the scheduler sees one group of like tasks, learns their
        # duration and queues them, handing each to the next free worker; with a
        # prefix per task it assigned them up front and left a worker idle (one
        # ran 5 of 8 houses, the other 3). A fresh key per attempt: dask would
        # hand back a failed key's error.
        group = re.sub(r"\W", "_", getattr(fn, "__name__", "task")).strip("_")

        def key(i: int, attempt: int) -> str:
            return f"{group or 'task'}-{stamp}-{i}-a{attempt}-{names[i]}"

        futures = self.client.map(
            _pinned_task,
            [fn] * len(items),
            items,
            key=[key(i, 1) for i in range(len(items))],
            pure=False,
        )
        index: dict[Any, tuple[int, int]] = {
            f.key: (i, 1) for i, f in enumerate(futures)
        }
        pending = as_completed(futures)
        for fut in pending:
            i, attempt = index.pop(fut.key)
            if fut.status == "finished":
                value, seconds, cpu, start, where = fut.result()
                yield Outcome(
                    i,
                    True,
                    value,
                    None,
                    None,
                    attempt,
                    seconds,
                    sent[i],
                    _size(value),
                    cpu,
                    start,
                    where,
                )
                fut.release()
                continue
            try:
                exc: BaseException = fut.exception()
                tb = fut.traceback()
            except Exception as cancelled:  # cancelled futures have no exception
                exc, tb = cancelled, None
            text = "".join(traceback.format_tb(tb)) if tb is not None else None
            fut.release()
            if attempt <= retries:
                again = self.client.submit(
                    _pinned_task, fn, items[i], key=key(i, attempt + 1), pure=False
                )
                index[again.key] = (i, attempt + 1)
                pending.add(again)
                continue
            yield Outcome(
                i, False, None, _describe(exc), text, attempt, 0.0, sent[i], 0
            )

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
