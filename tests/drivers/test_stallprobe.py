"""The machine-stall probe's attribution logic (synthetic intervals, a plain-loop oracle)
and, live, that a reader delayed on purpose is *not* excused: the check can fail."""

from __future__ import annotations

import os
import threading
import time

import numpy as np
import pytest
from _stallprobe import Stall, StallProbe, _merge, assert_every_line, attribute
from hypothesis import given, settings
from hypothesis import strategies as st

MS = 1_000_000


def test_prompt_lines_are_not_late_and_need_no_stall():
    att = attribute([0, 100 * MS], [1 * MS, 104 * MS], [])
    assert not att.late.any() and not att.unexplained.any()
    assert_every_line(att)


def test_a_late_line_without_a_stall_fails_the_check():
    att = attribute([0, 100 * MS], [1 * MS, 108 * MS], [])
    assert att.late.tolist() == [False, True] and att.unexplained.tolist() == [False, True]
    with pytest.raises(AssertionError, match=r"1 line\(s\) late .* lines \[1\] at 8.00 ms"):
        assert_every_line(att)


@pytest.mark.parametrize(("stall", "excused", "overlaps"), [
    ((101 * MS, 107 * MS), True, True),    # 6 of the 8 ms inside [emission, stamp]
    ((95 * MS, 104 * MS), True, True),     # began before the emission: 4 ms inside
    ((104 * MS, 120 * MS), True, True),    # went on after the stamp: 4 ms inside
    ((95 * MS, 101 * MS), False, True),    # only 1 ms inside: 7 ms left to explain
    ((90 * MS, 99 * MS), False, False),    # over before the line was written
    ((109 * MS, 130 * MS), False, False),  # began after the line was stamped
])
def test_a_late_line_is_excused_only_by_enough_stalled_time_in_its_interval(
        stall, excused, overlaps):
    att = attribute([100 * MS], [108 * MS], [stall])
    assert att.excused.tolist() == [excused] and att.unexplained.tolist() == [not excused]
    assert att.overlaps.tolist() == [overlaps]


def test_a_normal_priority_stall_is_the_second_excuse():
    machine = [(101 * MS, 102 * MS)]
    normal = [(102 * MS, 106 * MS)]
    att = attribute([100 * MS, 200 * MS], [108 * MS, 209 * MS], machine, normal)
    assert att.excused.tolist() == [False, False]
    assert att.excused_normal.tolist() == [True, False]  # 8 - 5 ms < 5 ms; 9 ms: none
    assert att.unexplained.tolist() == [False, True]
    assert att.uncovered_normal_ms.tolist() == pytest.approx([3.0, 9.0])


def test_stalled_time_is_counted_once_across_cpus():
    stalls = [Stall(0, 1 * MS, 6 * MS, 0, 0), Stall(1, 4 * MS, 8 * MS, 0, 0)]
    att = attribute([0], [10 * MS], stalls)
    assert att.uncovered_ms[0] == pytest.approx(10 - 7)  # the union 1..8 ms
    assert att.excused[0]
    # a short stall cannot explain a long delay: it overlaps, yet excuses nothing
    att = attribute([0], [30 * MS], stalls)
    assert att.overlaps[0] and not att.excused[0] and att.unexplained[0]
    assert att.uncovered_ms[0] == pytest.approx(23)
    assert att.worst_stall_ms == pytest.approx(5.0) and att.n_stalls == 2


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 200), st.integers(0, 40)), max_size=12),
       st.lists(st.tuples(st.integers(0, 200), st.integers(0, 40)), min_size=1, max_size=8))
def test_overlap_and_union_against_a_plain_loop(stalls, lines):
    """Times in ms on a 1 ms grid; the oracle marks every stalled millisecond."""
    iv = [(a * MS, (a + d) * MS) for a, d in stalls]
    e = np.array([a * MS for a, _ in lines])
    s = np.array([(a + d) * MS for a, d in lines])
    att = attribute(e, s, iv)
    grid = np.zeros(260, bool)
    for a, d in stalls:
        grid[a : a + d] = True
    for i, (a, d) in enumerate(lines):
        covered = grid[a : a + d].sum()
        assert att.uncovered_ms[i] == pytest.approx(d - covered)
        touches = any(a <= x + dx and x <= a + d for x, dx in stalls)
        assert att.overlaps[i] == touches
        assert att.excused[i] == (d >= 5 and d - covered < 5)
    ms, me = _merge(np.array([a for a, _ in iv], dtype=np.int64),
                    np.array([b for _, b in iv], dtype=np.int64))
    assert (np.diff(ms) > 0).all() and (ms[1:] > me[:-1]).all()
    assert (me - ms).sum() == grid.sum() * MS


@pytest.mark.slow
def test_a_reader_delayed_on_purpose_is_unexplained():
    """Deliberate corruption: a reader that sleeps 8 ms before stamping every third line
    leaves the CPUs free and the pty path quick, so no probe measures a stall for it and
    the check fails."""
    r, w = os.pipe()
    n, delayed = 30, set(range(0, 30, 3))
    emitted = np.zeros(n, np.int64)
    stamped = np.zeros(n, np.int64)

    def reader() -> None:
        for k in range(n):
            os.read(r, 1)
            if k in delayed:
                time.sleep(0.008)
            stamped[k] = time.time_ns()

    with (StallProbe() as probe, StallProbe(priority=0) as normal,
          StallProbe(period_s=0.002, pty=True) as pty):
        th = threading.Thread(target=reader)
        th.start()
        for k in range(n):
            emitted[k] = time.time_ns()
            os.write(w, b"x")
            time.sleep(0.02)
        th.join(10)
    os.close(r)
    os.close(w)
    att = attribute(emitted, stamped, probe.result.stalls,
                    normal.result.stalls + pty.result.stalls)
    d = sorted(delayed)
    assert att.late[d].all()
    # a machine stall may coincide with one of them now and then, hardly with most
    assert att.unexplained[d].sum() >= len(d) // 2, att.summary()
    with pytest.raises(AssertionError, match="late with no measured stall"):
        assert_every_line(att)
    assert probe.result.wakeups[0] > 500 and len(probe.result.wakeups) == len(probe.cpus)
    assert pty.result.wakeups[0] > 200


def test_the_tolerance_counts_unexplained_lines():
    """max_unexplained lets through that many unexplained lines, and not one more."""
    emit = np.array([0, 10, 20, 30], dtype=np.int64) * 1_000_000_000
    stamp = emit + np.array([1, 9, 9, 1]) * 1_000_000  # two lines 9 ms late, no stall
    att = attribute(emit, stamp, [], [])
    assert att.unexplained.sum() == 2
    assert_every_line(att, max_unexplained=2)
    with pytest.raises(AssertionError, match="2 line"):
        assert_every_line(att, max_unexplained=1)
