"""imunav._parallel.Helper with several calls: the answers are those of the calls made here
(the oracle), in their order, whatever their size, and a call the helper cannot answer
(it raised, or the process died) is made here."""

from __future__ import annotations

import os

import numpy as np
import pytest

from imunav._parallel import can_fork, fork_call, start_helper

needs_fork = pytest.mark.skipif(not can_fork(), reason="needs fork and two CPUs")


def _pid_and_sum(x: np.ndarray) -> tuple[int, float, np.ndarray]:
    return os.getpid(), float(np.sum(x)), x[::-1].copy()


def _fails(x: int) -> int:
    if os.environ.get("IMUNAV_TEST_IN_HELPER") == "1":
        raise ValueError("only in the helper")
    return x + 1


def _mark_helper() -> None:
    os.environ["IMUNAV_TEST_IN_HELPER"] = "1"


def _die(x: int) -> int:
    if os.environ.get("IMUNAV_TEST_IN_HELPER") == "1":
        os._exit(7)
    return 2 * x


@needs_fork
def test_calls_answered_in_order_by_the_helper_even_when_both_pipes_are_full():
    rng = np.random.default_rng(3)
    big = [rng.normal(size=n) for n in (3_000_000, 10, 2_000_000)]  # 24 MB, 16 MB answers
    with start_helper(lambda: None) as h:
        assert h.forked
        calls = [h.submit(_pid_and_sum, x) for x in big]  # no result read in between
        got = [c.result() for c in reversed(calls)][::-1]
    for x, (pid, total, rev) in zip(big, got, strict=True):
        assert pid != os.getpid()
        assert total == float(np.sum(x))
        np.testing.assert_array_equal(rev, x[::-1])


@needs_fork
def test_a_call_that_raises_or_kills_the_helper_is_made_here():
    with start_helper(_mark_helper) as h:
        first = h.submit(_fails, 1)
        second = h.submit(_pid_and_sum, np.arange(4.0))
        assert first.result() == 2  # raised in the helper: made here
        assert second.result()[0] != os.getpid()  # the helper went on
        dead = h.submit(_die, 5)
        after = h.submit(_pid_and_sum, np.arange(3.0))
        assert dead.result() == 10
        assert after.result()[0] == os.getpid()  # no helper left: here
        assert not h.forked


def test_without_fork_every_call_is_made_here(monkeypatch):
    monkeypatch.setenv("IMUNAV_FORK", "0")
    h = start_helper(_mark_helper)
    assert not h.forked
    assert h.submit(_pid_and_sum, np.ones(3)).result()[:2] == (os.getpid(), 3.0)
    assert h.result()[0] == os.getpid()  # the last call's answer
    assert fork_call(_pid_and_sum, np.ones(2)).result()[0] == os.getpid()


@needs_fork
def test_fork_call_answers_from_its_child():
    job = fork_call(_pid_and_sum, np.arange(5.0))
    pid, total, _ = job.result()
    assert pid != os.getpid() and total == 10.0
    assert not job.forked  # its process has been waited for


@needs_fork
def test_a_dropped_helper_is_stopped_at_once_and_its_call_made_here():
    h = start_helper(_mark_helper)
    pid = h._pid
    call = h.submit(_pid_and_sum, np.arange(3.0))
    del h  # nobody holds the helper: stopped now, not when a full collection finds it
    with pytest.raises(ChildProcessError):
        os.waitpid(pid, os.WNOHANG)  # already waited for
    assert call.result()[0] == os.getpid()
