"""The CLI's progress report: one rewritten line on a terminal, plain lines in a log."""

from __future__ import annotations

import io
import itertools

import pytest

from bayes_ccr.commands import common
from bayes_ccr.commands.progress import Progress


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def _run(stream: io.StringIO, total: int, **kw) -> str:  # type: ignore[no-untyped-def]
    p = Progress("ccr-ies", stream=stream, **kw)
    for done in range(1, total + 1):
        p(done, total)
    return stream.getvalue()


@pytest.mark.parametrize("total", [1, 7, 192, 672])
def test_a_log_gets_plain_lines_every_few_percent(total: int) -> None:
    text = _run(io.StringIO(), total, every=4, percent=5.0)
    assert "\r" not in text
    lines = text.splitlines()
    assert lines[-1].startswith(f"ccr-ies: {total}/{total} steps")
    assert len(lines) <= min(total, 100 / 5 + 1)
    done = [int(line.split()[1].split("/")[0]) for line in lines]
    assert done == sorted(set(done))
    # Between two lines (the last excepted) at least 5 % of the steps pass,
    # and no gap is longer than 5 % plus one step.
    gaps = [b - a for a, b in itertools.pairwise(done)]
    assert all(g >= 0.05 * total - 1 for g in gaps[:-1])
    assert all(g <= 0.05 * total + 1 for g in gaps)


def test_a_terminal_gets_one_line_rewritten_in_place() -> None:
    text = _run(_Terminal(), 192, every=4)
    assert text.count("\r") == 192 // 4
    assert text.count("\n") == 1
    assert text.endswith("192/192 steps" + text.rsplit("steps", 1)[1])
    assert text.endswith("\n")


def test_the_demo_sized_log_stays_short() -> None:
    """The demo's log once held a 10 kB single line of \\r updates."""
    text = _run(io.StringIO(), 4 * 192, every=4)
    assert len(text) < 2500
    assert max(len(line) for line in text.splitlines()) < 100


def test_the_commands_use_this_progress() -> None:
    assert common.Progress is Progress


def test_bad_percent_is_refused() -> None:
    with pytest.raises(ValueError, match="percent"):
        Progress("x", percent=0.0)
