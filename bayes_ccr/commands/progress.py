"""Progress of a long run (closed loop, demo) on stderr, for a terminal or a log.

On a terminal one line is rewritten in place (``\\r``). Anywhere else (a CI
log, a file) a carriage return does not rewind, and a run of a few hundred
steps once left a 10 kB single line in the demo's log: there the report is a
plain line each time another few percent of the steps is done.
"""

from __future__ import annotations

import math
import sys
import time
from typing import Any

__all__ = ["Progress"]


class Progress:
    """A progress report with ETA on stderr (or ``stream``).

    On a terminal, one line rewritten in place every ``every`` steps.
    Elsewhere, plain lines, one each time another ``percent`` of the steps is
    done, plus the last: at most ``100 / percent + 1`` lines a run.

    Parameters
    ----------
    label : str
    every : int
        Steps between terminal updates.
    percent : float
        Share of the steps (in %) between plain lines, in (0, 100].
    stream : text stream, optional
        Where to write (default ``sys.stderr`` at the time of each call).
    """

    def __init__(
        self,
        label: str,
        every: int = 1,
        percent: float = 5.0,
        stream: Any = None,
    ) -> None:
        if not 0 < percent <= 100:
            raise ValueError(f"percent must lie in (0, 100], got {percent}")
        self.label = label
        self.every = max(1, every)
        self.percent = float(percent)
        self.stream = stream
        self.t0 = time.perf_counter()
        self._mark = 0  # plain mode: the next line comes at mark * percent %

    @staticmethod
    def _is_terminal(stream: Any) -> bool:
        isatty = getattr(stream, "isatty", None)
        try:
            return bool(isatty()) if callable(isatty) else False
        except ValueError:  # a closed stream
            return False

    def __call__(self, done: int, total: int) -> None:
        stream = sys.stderr if self.stream is None else self.stream
        tty = self._is_terminal(stream)
        if tty:
            if done % self.every and done != total:
                return
        elif 100 * done < self._mark * self.percent * total - 1e-9 and done != total:
            return
        el = time.perf_counter() - self.t0
        eta = el / done * (total - done) if done else float("nan")
        text = (
            f"{self.label}: {done}/{total} steps, {el:5.0f} s elapsed, ETA {eta:5.0f} s"
        )
        if tty:
            stream.write("\r" + text + ("\n" if done == total else ""))
        else:
            stream.write(text + "\n")
            pct = 100 * done / total if total else 100.0
            self._mark = math.floor(pct / self.percent + 1e-9) + 1
        stream.flush()
