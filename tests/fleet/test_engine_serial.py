"""The serial engine: retry once, failures reported, order kept; option checks."""

from __future__ import annotations

import pytest

from bayes_ccr.fleet import (
    SerialEngine,
    TaskFailedError,
    make_engine,
    parse_scheduler,
)


class Flaky:
    """Fails the first ``fails`` calls for each item, then returns item * 10."""

    def __init__(self, fails: int) -> None:
        self.fails = fails
        self.calls: dict[int, int] = {}

    def __call__(self, item: int) -> int:
        n = self.calls[item] = self.calls.get(item, 0) + 1
        if item == 2 and n <= self.fails:
            raise ValueError(f"planted failure {n} of item {item}")
        return item * 10


def test_a_failed_task_is_retried_once_then_reported_and_the_others_kept():
    once = Flaky(fails=1)
    outs = list(SerialEngine().run(once, [0, 1, 2, 3]))
    assert [o.value for o in outs] == [0, 10, 20, 30]
    assert [o.attempts for o in outs] == [1, 1, 2, 1]
    assert once.calls == {0: 1, 1: 1, 2: 2, 3: 1}

    always = Flaky(fails=5)
    outs = list(SerialEngine().run(always, [0, 1, 2, 3]))
    bad = [o for o in outs if not o.ok]
    assert [o.index for o in bad] == [2]
    assert bad[0].attempts == 2
    assert always.calls[2] == 2
    assert bad[0].error == "ValueError: planted failure 2 of item 2"
    assert "planted failure" in (bad[0].traceback or "")
    assert [o.value for o in outs if o.ok] == [0, 10, 30]

    no_retry = Flaky(fails=1)
    outs = list(SerialEngine().run(no_retry, [2], retries=0))
    assert not outs[0].ok
    assert no_retry.calls[2] == 1


def test_map_keeps_order_and_raises_after_all_tasks():
    eng = SerialEngine()
    assert eng.map(lambda x: x * x, [3, 1, 2]) == [9, 1, 4]
    flaky = Flaky(fails=5)
    with pytest.raises(TaskFailedError, match="1 of 4 tasks failed; task 2"):
        eng.map(flaky, [0, 1, 2, 3])
    assert flaky.calls[3] == 1  # the task after the failed one still ran


def test_outcomes_measure_bytes_and_time():
    (out,) = SerialEngine().run(lambda x: "y" * x, [10_000])
    assert out.bytes_returned > 10_000 > out.bytes_sent > 0
    assert out.compute_s >= 0
    (busy,) = SerialEngine().run(lambda n: sum(range(n)), [3_000_000])
    assert 0 < busy.cpu_s <= busy.compute_s * 1.05 + 1e-3


def test_scheduler_values_are_checked():
    assert parse_scheduler("none") == "none"
    assert parse_scheduler("local") == "local"
    assert parse_scheduler("10.0.0.5:8786") == "tcp://10.0.0.5:8786"
    assert parse_scheduler("tls://sched.example:8786") == "tls://sched.example:8786"
    for bad in ("lokal", "tcp://", "http//x", ""):
        with pytest.raises(ValueError, match="--scheduler must be local, none"):
            parse_scheduler(bad)
    with pytest.raises(ValueError, match="--workers 2 needs a cluster"):
        make_engine("none", 2)
    with pytest.raises(ValueError, match="--workers must be a positive"):
        make_engine("local", 0)
    assert isinstance(make_engine("none"), SerialEngine)


def test_sbc_takes_a_mapper_and_refuses_one_when_stacked():
    from inference import esmda, sbc
    from inference.testing import linear_gaussian_case

    problem = linear_gaussian_case(horizon=2, n_controls=1, seed=1).problem

    def method(p, rng):  # type: ignore[no-untyped-def]
        return esmda(p, n_members=40, seed=rng)

    seen = []

    def mapper(fn, items):  # type: ignore[no-untyped-def]
        seen.append(len(items))
        return SerialEngine().map(fn, items)

    kw = {"n_sims": 4, "n_rank_draws": 19, "n_bins": 5, "seed": 2}
    plain = sbc(problem, method, **kw)
    mapped = sbc(problem, method, mapper=mapper, **kw)
    assert seen == [4]
    assert (plain.ranks == mapped.ranks).all()
    with pytest.raises(ValueError, match="nothing to map"):
        sbc(problem, method, mapper=mapper, stacked=True, **kw)
    with pytest.raises(ValueError, match="mapper returned 3 results for 4"):
        sbc(problem, method, mapper=lambda fn, items: map(fn, items[:3]), **kw)
