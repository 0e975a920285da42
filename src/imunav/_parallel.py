"""Work shared among processes forked from this one (POSIX): the report's figures, the
first run's compile-ahead helper (:mod:`imunav._jit`).

Forked, not spawned: a child starts with this process' imports (matplotlib, numba) and
values already in memory, so nothing is imported again and no argument is pickled; only
results travel back, through a pipe. Python threads cannot do this work in parallel
(matplotlib's drawing and numba's compiler hold the GIL). Where ``fork`` is unavailable
(Windows) or one CPU is available, everything runs in this process, in the same order,
with the same results.
"""

from __future__ import annotations

import os
import pickle
import sys
import threading
import warnings
from collections.abc import Callable, Sequence
from typing import TypeVar

__all__ = ["cpus_available", "can_fork", "fork", "fork_map"]

T = TypeVar("T")
R = TypeVar("R")


def cpus_available() -> int:
    """CPUs this process may run on (its affinity mask where the OS has one)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - macOS
        return os.cpu_count() or 1


def can_fork() -> bool:
    """Whether work can be shared with forked processes here: POSIX ``fork``, at least two
    CPUs, this process running one Python thread (a child inherits no other thread, so a
    lock another one holds at the fork, numba's compiler lock or a logging lock, would
    never be released in it: in a threaded host such as a Dask worker, everything stays
    in this process), and not turned off by ``IMUNAV_FORK=0``."""
    if os.environ.get("IMUNAV_FORK", "1").strip().lower() in ("0", "no", "false", "off"):
        return False
    return (hasattr(os, "fork") and sys.platform != "win32" and cpus_available() >= 2
            and threading.active_count() == 1)


def fork() -> int:
    """``os.fork()`` with stdout/stderr flushed first (a child must not write the parent's
    buffered output again). Python >= 3.12 warns on forking a process that has threads
    (BLAS's pool): the children here only draw or compile and leave with ``os._exit``."""
    sys.stdout.flush()
    sys.stderr.flush()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        return os.fork()


def fork_map(fn: Callable[[T], R], items: Sequence[T], *, workers: int | None = None) -> list[R]:
    """``[fn(x) for x in items]``, the items dealt round-robin among this process and up
    to ``workers - 1`` forked children (default: one process per available CPU). Results
    come back pickled, in the order of ``items``. ``fn`` should catch its own errors: a
    child that dies or sends nothing readable has its share done again here, serially."""
    n = min(workers or cpus_available(), len(items))
    if n <= 1 or not can_fork():
        return [fn(x) for x in items]
    kids: list[tuple[int, int, int]] = []  # (pid, read end, share index)
    for i in range(1, n):
        r, w = os.pipe()
        try:
            pid = fork()
        except OSError:  # no process left: the parent does this share
            os.close(r)
            os.close(w)
            break
        if pid == 0:  # pragma: no cover - the child (coverage does not follow a fork)
            code = 0
            try:
                os.close(r)
                data = pickle.dumps([fn(x) for x in items[i::n]], protocol=pickle.HIGHEST_PROTOCOL)
                with os.fdopen(w, "wb") as f:
                    f.write(data)
            except BaseException:  # noqa: BLE001 - never return into the parent's code
                code = 1
            os._exit(code)
        os.close(w)
        kids.append((pid, r, i))
    out: list = [None] * len(items)
    done = {k[2] for k in kids}
    for i in range(n):
        if i not in done:
            out[i::n] = [fn(x) for x in items[i::n]]
    for pid, r, i in kids:
        with os.fdopen(r, "rb") as f:
            data = f.read()
        _, status = os.waitpid(pid, 0)
        try:
            share = pickle.loads(data) if status == 0 else None
        except Exception:  # noqa: BLE001 - a truncated message: redo the share here
            share = None
        if share is None or len(share) != len(items[i::n]):
            share = [fn(x) for x in items[i::n]]
        out[i::n] = share
    return out
