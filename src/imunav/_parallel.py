"""Work shared among processes forked from this one (POSIX): the report's figures, the
first run's compile-ahead helper (:mod:`imunav._jit`), a helper that prepares itself while
the run goes on (:func:`start_helper`: the figures' renderer, which imports matplotlib and
warms its caches while the run reads and analyses its data).

Forked, not spawned: a child starts with this process' imports (matplotlib, numba) and
values already in memory, so nothing is imported again and no argument is pickled; only
results travel back, through a pipe. Python threads cannot do this work in parallel
(matplotlib's drawing and numba's compiler hold the GIL). Where ``fork`` is unavailable
(Windows) or one CPU is available, everything runs in this process, in the same order,
with the same results.
"""

from __future__ import annotations

import contextlib
import gc
import os
import pickle
import select
import signal
import struct
import sys
import threading
import warnings
import weakref
from collections.abc import Callable, Sequence
from typing import TypeVar

__all__ = ["cpus_available", "can_fork", "fork", "fork_map", "Helper", "Call",
           "start_helper", "fork_call"]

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
    (BLAS's pool): the children here only draw or compile and leave with ``os._exit``.

    The child starts with every object it inherits frozen (``gc.freeze``, as Python's
    documentation advises before a fork): its garbage collections skip them. The
    parent's are never garbage in the child, yet a full collection walked all of them
    (and wrote to their pages): the renderer's processes spent 0.3-0.4 s each in the
    collector drawing a one-hour drive's figures. The parent's own collector is as
    before (``gc.unfreeze`` right after the fork)."""
    sys.stdout.flush()
    sys.stderr.flush()
    fonts = _font_offsets()
    gc.freeze()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)
            pid = os.fork()
    except BaseException:
        gc.unfreeze()
        raise
    if pid == 0:
        _own_font_files(fonts)
    else:
        gc.unfreeze()
    return pid


_FONT_SUFFIXES = (".ttf", ".otf", ".ttc", ".pfb", ".pfa", ".afm")


def _font_offsets() -> dict[int, tuple[str, int]]:
    """The font files this process has open (``{fd: (path, offset)}``), read before a
    fork while no other code of this process can move their offsets (Linux's
    ``/proc/self/fd``; empty elsewhere)."""
    out: dict[int, tuple[str, int]] = {}
    with contextlib.suppress(OSError):
        for name in os.listdir("/proc/self/fd"):
            with contextlib.suppress(OSError, ValueError):
                fd = int(name)
                path = os.readlink(f"/proc/self/fd/{name}")
                if path.lower().endswith(_FONT_SUFFIXES) and os.path.isfile(path):
                    out[fd] = (path, os.lseek(fd, 0, os.SEEK_CUR))
    return out


def _own_font_files(fonts: dict[int, tuple[str, int]]) -> None:
    """In a forked child: each inherited font file descriptor replaced by a new open file
    description of the same file at the same offset. A descriptor inherited through
    ``fork`` shares its offset with the parent, and FreeType (matplotlib's ``FT2Font``)
    reads glyphs by seek-then-read on it: matplotlib empties its font cache in a child
    (``os.register_at_fork``), but fonts held elsewhere (its mathtext font sets) are
    used again, and a parent and a child drawing at once moved each other's offsets
    (glyphs read from the wrong place: ``FT_Load_Glyph ... invalid outline``, ``too many
    hints``, a figure of the report lost)."""
    for fd, (path, offset) in fonts.items():
        with contextlib.suppress(OSError):
            new = os.open(path, os.O_RDONLY | getattr(os, "O_CLOEXEC", 0))
            try:
                os.lseek(new, offset, os.SEEK_SET)
                os.dup2(new, fd, inheritable=os.get_inheritable(fd))
            finally:
                os.close(new)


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
        r, w = _pipe()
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


def _pipe() -> tuple[int, int]:
    """``os.pipe()`` with room for 1 MiB where Linux allows it (``F_SETPIPE_SZ``, up to
    ``/proc/sys/fs/pipe-max-size``): the values sent to a helper (the analysis of a
    one-hour drive pickles to 54 MB) otherwise go through the default 64 KiB, a switch
    between the two processes each time, 0.2-0.35 s of waiting on a busy machine."""
    r, w = os.pipe()
    with contextlib.suppress(AttributeError, OSError):
        import fcntl

        fcntl.fcntl(w, fcntl.F_SETPIPE_SZ, 1 << 20)
    return r, w


_WORD = struct.Struct("<Q")


def _message(obj: object) -> list[memoryview]:
    """The pieces of one message carrying ``obj`` on a helper's pipes: a header (the
    number of parts, then each part's length, 8-byte words), the pickle stream, and the
    out-of-band buffers of pickle protocol 5 (numpy arrays' data, sent as they lie in
    memory: no copy of the 54 MB of a one-hour drive's analysis into a pickle string)."""
    bufs: list[pickle.PickleBuffer] = []
    data = pickle.dumps(obj, protocol=5, buffer_callback=bufs.append)
    try:
        parts = [memoryview(data), *(b.raw() for b in bufs)]
    except BufferError:  # a buffer that is not contiguous: everything in the stream
        parts = [memoryview(pickle.dumps(obj, protocol=5))]
    head = struct.pack(f"<{len(parts) + 1}Q", len(parts), *(p.nbytes for p in parts))
    return [memoryview(head), *parts]


_EMPTY = [memoryview(_WORD.pack(0))]
"""The message of a call that raised: no parts (the parent makes the call itself)."""


def _write_parts(fd: int, parts: Sequence[memoryview]) -> None:
    """``parts`` written whole to ``fd`` (blocking)."""
    for view in parts:
        view = view.cast("B")
        while view:
            view = view[os.write(fd, view):]


def _read_into(fd: int, buf: memoryview) -> bool:
    """``buf`` filled from ``fd``; False at the end of the stream before it is full."""
    got = 0
    while got < buf.nbytes:
        n = os.readv(fd, [buf[got:]])
        if n == 0:
            return False
        got += n
    return True


_NO_ANSWER = object()
"""What :func:`_read_message` gives for an empty message."""


def _read_message(fd: int):
    """One message's object from ``fd`` (:data:`_NO_ANSWER` for an empty one), or None at
    the end of the stream. The out-of-band buffers are read straight into the memory the
    unpickled arrays then use."""
    word = bytearray(_WORD.size)
    if not _read_into(fd, memoryview(word)):
        return None
    k = _WORD.unpack(word)[0]
    if k == 0:
        return _NO_ANSWER
    sizes = bytearray(k * _WORD.size)
    if not _read_into(fd, memoryview(sizes)):
        return None
    bufs = [bytearray(n) for n in struct.unpack(f"<{k}Q", sizes)]
    for b in bufs:
        if not _read_into(fd, memoryview(b)):
            return None
    return pickle.loads(bufs[0], buffers=bufs[1:])


def _parse_message(inbox: bytearray) -> tuple[int, object] | None:
    """(its length, its object or :data:`_NO_ANSWER`) of the first whole message in
    ``inbox``, or None while it is incomplete."""
    if len(inbox) < _WORD.size:
        return None
    k = _WORD.unpack_from(inbox)[0]
    end = _WORD.size * (k + 1)
    if len(inbox) < end:
        return None
    sizes = struct.unpack_from(f"<{k}Q", inbox, _WORD.size)
    if len(inbox) < end + sum(sizes):
        return None
    if k == 0:
        return end, _NO_ANSWER
    view, parts = memoryview(inbox), []
    for n in sizes:
        parts.append(bytearray(view[end:end + n]))
        end += n
    del view
    return end, pickle.loads(parts[0], buffers=parts[1:])


def _answer(fd: int, fn: Callable, args: tuple) -> None:
    """In a forked child: ``(fn(*args),)`` written into the pipe ``fd`` as one message, or
    an empty message when the call raised (the parent then makes the call itself)."""
    try:
        answer = _message((fn(*args),))
    except Exception:  # noqa: BLE001 - redone in the parent, where its error is seen
        answer = _EMPTY
    _write_parts(fd, answer)


class Call:
    """One call handed to a :class:`Helper` (:meth:`Helper.submit`): :meth:`result` waits
    for its answer, or makes the call here when the helper could not (or was dropped: a
    call does not keep its helper alive, so a helper nobody holds is stopped at once)."""

    def __init__(self, helper: Helper, fn: Callable, args: tuple):
        self._helper, self._fn, self._args = weakref.ref(helper), fn, args
        self._done, self._value = False, None

    def result(self):
        """The call's answer (computed here if the helper died, raised or answered
        nothing readable)."""
        helper = self._helper()
        if not self._done and helper is not None:
            helper._wait_for(self)
        if not self._done:
            self._value, self._done = self._fn(*self._args), True
        return self._value


class Helper:
    """Calls run by a process forked earlier (:func:`start_helper`, :func:`fork_call`), or
    here.

    :meth:`submit` hands ``fn(*args)`` to the helper (``fn`` and ``args`` pickled: ``fn``
    a module-level function, by name) and returns its :class:`Call` at once; the helper
    runs the calls in the order they were submitted, and ``call.result()`` waits for the
    pickled answer. Without a helper process (no ``fork``, one CPU, ``IMUNAV_FORK=0``, a
    threaded host), or if the helper dies, raises or answers nothing readable, a call runs
    here, with the same code on the same values. The helper is stopped by :meth:`close`
    (the ``with`` block's end): a call still running there is dropped.

    While a request is written, the answers of earlier calls are read as they come, so
    that neither process waits for the other with a full pipe."""

    def __init__(self, pid: int | None = None, request_fd: int | None = None,
                 answer_fd: int | None = None):
        self._pid, self._request_fd, self._answer_fd = pid, request_fd, answer_fd
        self._calls: list[Call] = []
        """Calls handed to the process and not answered yet, in their order."""
        self._inbox = bytearray()
        self._last: Call | None = None

    @property
    def forked(self) -> bool:
        """Whether a helper process is waiting for (or running) calls."""
        return self._pid is not None

    def submit(self, fn: Callable[..., R], *args) -> Call:
        """Hand ``fn(*args)`` over; returns its :class:`Call` (then ``.result()``)."""
        call = self._last = Call(self, fn, args)
        if self._pid is not None and self._request_fd is not None:
            try:
                self._send(_message((fn, args)))
            except Exception:  # noqa: BLE001 - unpicklable or a dead helper: run it here
                self._stop()
            else:
                self._calls.append(call)
        return call

    def result(self):
        """The answer of the last call submitted (or of :func:`fork_call`'s call)."""
        if self._last is None:
            raise RuntimeError("nothing was submitted")
        return self._last.result()

    def _send(self, parts: Sequence[memoryview]) -> None:
        """A message written to the helper's request pipe, the answers that arrive
        meanwhile read into the inbox (a helper writing a long answer waits for them to
        be read)."""
        os.set_blocking(self._request_fd, False)  # a write never waits for the helper
        for view in parts:
            view = view.cast("B")
            while view:
                readable, writable, _ = select.select([self._answer_fd], [self._request_fd],
                                                      [])
                if readable and not self._receive():
                    raise BrokenPipeError("the helper process ended")
                if writable:
                    with contextlib.suppress(BlockingIOError):
                        view = view[os.write(self._request_fd, view):]
        self._deliver()

    def _receive(self) -> bool:
        """What the answer pipe holds now, appended to the inbox; False at its end."""
        chunk = os.read(self._answer_fd, 1 << 20)
        self._inbox += chunk
        return bool(chunk)

    def _deliver(self) -> None:
        """Each whole answer in the inbox given to its call (in order)."""
        while self._calls:
            try:
                got = _parse_message(self._inbox)
            except Exception:  # noqa: BLE001 - unreadable: this call and the rest made here
                self._stop()
                return
            if got is None:
                return
            n, answer = got
            del self._inbox[:n]
            call = self._calls.pop(0)
            if answer is not _NO_ANSWER:
                call._value, call._done = answer[0], True

    def _wait_for(self, call: Call) -> None:
        """Read answers until ``call``'s has come (or the helper has ended)."""
        while call in self._calls and self._pid is not None:
            if not self._receive():
                self._stop()
                return
            self._deliver()
        if self._request_fd is None and not self._calls and self._pid is not None:
            self._stop()  # fork_call's process, its one answer read: it has left

    def _stop(self) -> None:
        if self._pid is None:
            return
        for fd in (self._request_fd, self._answer_fd):
            if fd is not None:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self._request_fd = self._answer_fd = None
        self._calls.clear()
        with contextlib.suppress(OSError):
            os.kill(self._pid, signal.SIGTERM)
        with contextlib.suppress(OSError):
            os.waitpid(self._pid, 0)
        self._pid = None

    def close(self) -> None:
        """Stop the helper process (a call still running there is dropped)."""
        self._stop()

    def __del__(self) -> None:  # nobody will read its answers (an error in between): stopped
        with contextlib.suppress(Exception):
            self._stop()

    def __enter__(self) -> Helper:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def start_helper(prepare: Callable[[], object]) -> Helper:
    """A :class:`Helper` whose process is forked now and runs ``prepare()`` (imports, warm
    caches; its errors are ignored: the call then pays for what it left undone) while
    this process goes on, then runs the calls :meth:`Helper.submit` hands it, one after
    the other, until the :class:`Helper` is closed. Forked only where :func:`can_fork`
    allows; otherwise the calls run here."""
    if not can_fork():
        return Helper()
    req_r, req_w = _pipe()
    ans_r, ans_w = _pipe()
    try:
        pid = fork()
    except OSError:
        for fd in (req_r, req_w, ans_r, ans_w):
            os.close(fd)
        return Helper()
    if pid == 0:  # pragma: no cover - the child (coverage does not follow a fork)
        code = 0
        try:
            os.close(req_w)
            os.close(ans_r)
            with contextlib.suppress(Exception):
                prepare()
            gc.freeze()  # what it prepared lives as long as it does: out of the collector's way
            while (request := _read_message(req_r)) is not None:  # until the parent closes
                _answer(ans_w, *request)
        except BaseException:  # noqa: BLE001 - never return into the parent's code
            code = 1
        os._exit(code)
    os.close(req_r)
    os.close(ans_w)
    return Helper(pid, req_w, ans_r)


def fork_call(fn: Callable[..., R], *args) -> Helper:
    """``fn(*args)`` started now in a forked process, while this one goes on; the
    :class:`Helper`'s :meth:`~Helper.result` waits for its pickled answer. The child starts
    with this process' values (``fn`` and ``args`` are not pickled), so a result needs no
    more than what ``fn`` returns to travel back. Where :func:`can_fork` does not allow it,
    or the child dies or answers nothing readable, the call runs here at :meth:`result`
    with the same code on the same values."""
    h = Helper()
    call = h._last = Call(h, fn, args)
    if not can_fork():
        return h
    ans_r, ans_w = _pipe()
    try:
        pid = fork()
    except OSError:
        os.close(ans_r)
        os.close(ans_w)
        return h
    if pid == 0:  # pragma: no cover - the child (coverage does not follow a fork)
        code = 0
        try:
            os.close(ans_r)
            _answer(ans_w, fn, args)
        except BaseException:  # noqa: BLE001 - never return into the parent's code
            code = 1
        os._exit(code)
    os.close(ans_w)
    h._pid, h._answer_fd = pid, ans_r
    h._calls.append(call)
    return h
