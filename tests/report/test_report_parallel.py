"""The report's figures drawn in forked processes are the figures drawn in one: the same
PNG bytes, figure by figure (the oracle is the serial rendering of the same analysis);
and imunav._parallel.fork_map returns what the list comprehension would, even when a child
dies."""

from __future__ import annotations

import os

import pytest

from imunav._parallel import can_fork, fork_map
from imunav.analyze import analyze
from imunav.report.document import build_report
from imunav.report.metrics import collect_metrics
from imunav.sim import simulate

needs_fork = pytest.mark.skipif(not can_fork(), reason="needs fork and two CPUs")


@needs_fork
def test_parallel_figures_are_byte_for_byte_the_serial_ones():
    c = simulate("circles", seed=4, duration_s=80.0)
    d = simulate("driving", seed=5, duration_s=240.0)
    a = analyze(c.recording, d.recording, truth=d.truth)
    m = collect_metrics(a)
    doc1, serial = build_report(a, m, workers=1)
    doc2, parallel = build_report(a, m, workers=3)
    assert len(serial) >= 9
    assert list(parallel) == list(serial)
    for key in serial:
        assert parallel[key] == serial[key], key
    assert ([(f.key, f.caption) for s in doc1.sections for f in s.figures]
            == [(f.key, f.caption) for s in doc2.sections for f in s.figures])


def _square(x: int) -> int:
    return x * x


@needs_fork
def test_fork_map_keeps_the_order():
    items = list(range(23))
    assert fork_map(_square, items, workers=4) == [x * x for x in items]
    assert fork_map(_square, [], workers=4) == []
    assert fork_map(_square, [5], workers=4) == [25]


@needs_fork
def test_fork_map_redoes_the_share_of_a_child_that_dies():
    parent = os.getpid()

    def fragile(x: int) -> int:
        if x == 5 and os.getpid() != parent:
            os._exit(3)  # a child killed mid-share sends nothing
        return x + 100

    items = list(range(12))
    assert fork_map(fragile, items, workers=3) == [x + 100 for x in items]


def test_fork_map_serial_when_forking_is_off(monkeypatch):
    monkeypatch.setenv("IMUNAV_FORK", "0")
    pids = fork_map(lambda _x: os.getpid(), list(range(6)), workers=3)
    assert set(pids) == {os.getpid()}


def test_no_fork_from_a_threaded_process():
    import threading

    stop = threading.Event()
    th = threading.Thread(target=stop.wait)
    th.start()
    try:
        assert not can_fork()  # another thread could hold a lock the child would need
        pids = fork_map(lambda _x: os.getpid(), list(range(4)), workers=2)
        assert set(pids) == {os.getpid()}
    finally:
        stop.set()
        th.join()
