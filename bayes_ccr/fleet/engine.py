"""One engine for independent tasks: what every engine shares, and the serial one.

An :class:`Engine` runs ``fn(item)`` for every item and reports each task as an
:class:`Outcome` with its attempts, error, compute time and the bytes it
shipped; a failed task is retried (once by default) and the other tasks go on.
:class:`SerialEngine` runs the tasks one after the other in this process;
:class:`~bayes_ccr.fleet.cluster.DaskEngine` spreads them over a
dask.distributed cluster, and :func:`~bayes_ccr.fleet.cluster.make_engine`
picks one from the ``--scheduler`` switch.

Every task runs with torch and BLAS pinned to one thread (small dense algebra
is much slower multithreaded, see :func:`inference.threads.pin_threads`). The
numbers a task computes depend on its arguments only (seeds are spawned per
task with ``numpy.random.SeedSequence`` by the callers, :func:`spawn_seeds`),
so they do not depend on the engine, the number of workers or the order the
tasks finish in.
"""

from __future__ import annotations

import os
import pickle
import socket
import time
import traceback
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from inference.threads import pin_threads

__all__ = [
    "Engine",
    "Outcome",
    "SerialEngine",
    "TaskFailedError",
    "available_cores",
    "spawn_seeds",
]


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
        1, or more after retries.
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


#: What a task hands back: value, wall and CPU seconds, Unix start, ``host:pid``.
Timed = tuple[Any, float, float, float, str]


def pinned_call(fn: Callable[[Any], Any], item: Any) -> Timed:
    """Run ``fn(item)`` single-threaded and time it (see :data:`Timed`)."""
    pin_threads(1)
    start, tic, cpu = time.time(), time.perf_counter(), time.process_time()
    value = fn(item)
    wall, cpu = time.perf_counter() - tic, time.process_time() - cpu
    return value, wall, cpu, start, f"{socket.gethostname()}:{os.getpid()}"


def pickled_size(obj: Any) -> int:
    """Pickled bytes of ``obj`` (cloudpickle, as dask ships it, where installed)."""
    try:
        import cloudpickle

        return len(cloudpickle.dumps(obj))
    except ImportError:  # pragma: no cover - the serial engine without dask
        try:
            return len(pickle.dumps(obj))
        except Exception:  # a lambda: no size without cloudpickle
            return -1


def describe(exc: BaseException) -> str:
    """``"ExceptionType: message"`` on one line."""
    return f"{type(exc).__name__}: {' '.join(str(exc).split())}"


def succeeded(index: int, attempts: int, timed: Timed, sent: int) -> Outcome:
    """The :class:`Outcome` of a task that returned (``timed`` from its call)."""
    value, seconds, cpu, start, where = timed
    return Outcome(
        index,
        True,
        value,
        None,
        None,
        attempts,
        seconds,
        sent,
        pickled_size(value),
        cpu,
        start,
        where,
    )


def failed(index: int, attempts: int, error: str, tb: str | None, sent: int) -> Outcome:
    """The :class:`Outcome` of a task that failed on its last attempt."""
    return Outcome(index, False, None, error, tb, attempts, 0.0, sent, 0)


class Engine:
    """Runs independent tasks; subclasses say where (:meth:`_outcomes`).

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
        items = list(items)
        names = [f"task-{i}" for i in range(len(items))] if keys is None else keys
        if len(names) != len(items):
            raise ValueError(f"{len(names)} keys for {len(items)} tasks")
        return self._outcomes(fn, items, retries, list(names))

    def _outcomes(
        self,
        fn: Callable[[Any], Any],
        items: list[Any],
        retries: int,
        names: list[str],
    ) -> Iterator[Outcome]:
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
        failures: list[Outcome] = []
        for out in self.run(fn, items):
            if out.ok:
                values[out.index] = out.value
            else:
                failures.append(out)
        if failures:
            first = min(failures, key=lambda o: o.index)
            raise TaskFailedError(
                f"{len(failures)} of {len(items)} tasks failed; task {first.index}: "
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
    """The tasks one after the other in this process (``--scheduler none``).

    Outcomes come in the order of the items; needs no dask.
    """

    scheduler = "none"
    n_workers = 1

    def _outcomes(
        self,
        fn: Callable[[Any], Any],
        items: list[Any],
        retries: int,
        names: list[str],
    ) -> Iterator[Outcome]:
        for i, item in enumerate(items):
            sent = pickled_size((fn, item))
            for attempt in range(1, retries + 2):
                try:
                    timed = pinned_call(fn, item)
                except Exception as exc:
                    if attempt <= retries:
                        continue
                    tb = traceback.format_exc()
                    yield failed(i, attempt, describe(exc), tb, sent)
                else:
                    yield succeeded(i, attempt, timed, sent)
                break
