"""The first run's compile-ahead plan, numba-free: which kernel modules each command will
call, and the helper process forked *before* the command imports numba, scipy or its
stages, so that the second core compiles from the command's first second on.

:func:`imunav._jit.compile_ahead` forks its helper once the kernel modules are imported
(it needs their dispatchers to know what is missing from numba's cache). Imported, those
modules cost a first run 2-3 s of the run's own time before the helper could start; a
first run has nothing better to do with the second core meanwhile. :func:`early` forks
first: the helper imports the plan's modules itself, finds what is missing and compiles it
(:func:`imunav._jit.run_helper`), while the command imports and starts as usual.

Whether to fork at all is decided without numba: a **stamp** file, written once a helper
found every kernel of a plan in numba's cache, names the plan's source files (size and
modification time: what numba's own index checks), Python and numba. A matching stamp: the
cache is warm, nothing is forked (a warm run costs one ``stat`` per source file). No
stamp, or a stale one: the helper is forked and finds out exactly (a helper with nothing to
compile writes the stamp and leaves). A wrong "warm" (a cache deleted under a valid stamp)
only costs speed: :func:`imunav._jit.compile_ahead` inside the run checks exactly and forks
then. The stamp lives next to numba's cache: in ``$NUMBA_CACHE_DIR``, else in the
package's ``__pycache__``.
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib.util
import os
import shutil
import signal
import sys
import tempfile
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

__all__ = ["ANALYSIS", "IMPORT", "COMMAND_PLANS", "FORKED", "FORKED_OWN", "COMMAND_FORKED",
           "UNCALLED",
           "BACKGROUND_S", "early", "lower_helper", "log"]

IMPORT = ("imunav.io", "imunav.protocol")
"""Kernel modules of reading recordings (record walks and field extraction of bags)."""

ANALYSIS = ("imunav.gpsvel", "imunav.heading", "imunav.filters", "imunav.ahrs",
            "imunav.stationary", "imunav.velocity", "imunav.deadreckon", "imunav.fusion")
"""The modules whose compiled kernels the analysis calls, in the order it first reaches them
(``imunav.analyze.KERNEL_MODULES``)."""

FORKED = ("imunav.fusion",)
"""Kernel modules of the stages the analysis runs in a forked process (the fusion, from
the GPS stage on): a first run's helper compiles their kernels first, in declaration
order (the order the stage calls them). They are the longest compiles and the stage
cannot do without them, so the helper starts them at once and the forked stage loads
them instead of compiling them as a third process on two cores."""

FORKED_OWN = ("imunav.fusion.smoother.rts", "imunav.fusion.smoother.smoothed_trajectory")
"""Kernels of :data:`FORKED` that the helper does not reserve: the run's own process
compiles them once it has nothing left but to wait for the forked stage
(:func:`imunav._jit.compile_while_waiting`), while the helper compiles the filter
(``filter_run``, 9-11 CPU s). Reserved, the helper compiled them after the filter and the
stage waited for them 2.5 s more (a first demo's trace, session 7: 10.3 s for the
filter, then 2.1 s for ``rts`` and 0.4 s for ``smoothed_trajectory``, the run's own
process idle by then). Compiled by the stage while it waits (a third compiling process
while the run still compiles its AHRS filters), the helper's filter was ready 0.4-3.5 s
later: no gain."""

COMMAND_FORKED: dict[str, tuple[str, ...]] = {"demo": FORKED, "analyze": FORKED}
"""``imunav COMMAND``: :data:`FORKED` for the commands that run the analysis (``imunav
fuse`` runs the fusion in its own process: its helper meets it from the last kernel)."""

UNCALLED = ("imunav.ahrs._ypr_kernel", "imunav.ahrs._complementary_kernel")
"""Kernels of the plans' modules that no command's run calls (the public API's: the
attitude's Euler angles, the tilt-compensated complementary filter): compiled last, at
the lowest priority, with the twins (the stamp needs every kernel of the plan)."""

COMMAND_PLANS: dict[str, tuple[str, ...]] = {
    "demo": ANALYSIS,
    "analyze": IMPORT + ANALYSIS,
    "heading": IMPORT + ("imunav.gpsvel", "imunav.heading", "imunav.filters",
                         "imunav.stationary"),
    "velocity": IMPORT + ("imunav.gpsvel", "imunav.filters", "imunav.stationary",
                          "imunav.heading", "imunav.velocity"),
    "deadreckon": IMPORT + ("imunav.gpsvel", "imunav.filters", "imunav.stationary",
                            "imunav.heading", "imunav.velocity", "imunav.deadreckon"),
    "fuse": IMPORT + ("imunav.gpsvel", "imunav.filters", "imunav.stationary", "imunav.fusion"),
    "allan": IMPORT + ("imunav.allan",),
    "info": IMPORT,
    "export": IMPORT,
    "calibrate": IMPORT,
}
"""``imunav COMMAND``: the kernel modules it calls, in the order it reaches them."""

LOCK_DIR: list[str] = []
"""The lock folder of the compile-ahead helper running for this process (empty: none)."""

FIRST_RUN: list[bool] = []
"""Non-empty once this process forked a helper: callers with a numpy twin take it for
kernels still missing from the cache (:func:`imunav._jit.compiled`)."""

HELPER: list[int] = []
"""The helper's process id while it runs."""

DETACHED: list[int] = []
"""Helpers this process left to finish in the background (:func:`release_helper`), reaped
when found finished (a long-lived process, e.g. a test session, keeps no zombies)."""

BACKGROUND_S = 300.0
"""Wall seconds a helper left to finish in the background may still start a kernel
(``IMUNAV_BACKGROUND_S`` overrides; ``0``: the helper is stopped when the command ends, as
before session 7)."""

_DETACHED_MARK = "detached"
"""The file in a helper's lock folder that tells it the command has ended: it goes on (at
``nice`` 19) with what is left for the next run, within :data:`BACKGROUND_S`, and removes
its folder when it leaves."""

_END_LOCK = "end.lock"
"""Held by a helper from its last check of :data:`_DETACHED_MARK` to its exit."""


def log(event: str, name: str = "", seconds: float = 0.0) -> None:
    """``IMUNAV_JIT_LOG=PATH``: append one line ``unix-time pid event name seconds
    process-cpu-seconds`` to
    PATH (what the first run's processes compile, load, wait for or take a twin of, and
    when; ``benchmarks/bench_coldstart.py --trace`` reads it). Nothing without it."""
    path = os.environ.get("IMUNAV_JIT_LOG")
    if not path:
        return
    import time

    line = (f"{time.time():.3f} {os.getpid()} {event} {name or '-'} {seconds:.3f} "
            f"{time.process_time():.3f}\n")
    with contextlib.suppress(OSError):
        fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o600)
        try:
            os.write(fd, line.encode())  # one write of a short line: atomic with O_APPEND
        finally:
            os.close(fd)


def lock_path(folder: str, name: str) -> str:
    """The lock file of the kernel ``name`` (``module.qualname``) in ``folder``."""
    return os.path.join(folder, name + ".lock")


def try_lock(path: str, *, block: bool = False) -> int | None:
    """Take an exclusive ``flock`` on ``path``: its file descriptor (hand it to
    :func:`unlock`), or None when ``block`` is False and another process holds it."""
    import fcntl

    fd = os.open(path, os.O_CREAT | os.O_RDWR, 0o600)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | (0 if block else fcntl.LOCK_NB))
    except BlockingIOError:
        os.close(fd)
        return None
    except BaseException:
        os.close(fd)
        raise
    return fd


def unlock(fd: int) -> None:
    """Release a lock of :func:`try_lock` (closing its descriptor releases it)."""
    os.close(fd)


@contextlib.contextmanager
def flock(path: str, *, block: bool) -> Iterator[bool]:
    """An exclusive ``flock`` on ``path`` while the block runs; yields False (and holds
    nothing) when ``block`` is False and another process holds it."""
    fd = try_lock(path, block=block)
    if fd is None:
        yield False
        return
    try:
        yield True
    finally:
        unlock(fd)


def helper_allowed() -> bool:
    """POSIX fork with two CPUs and one thread (:func:`imunav._parallel.can_fork`), and
    neither ``IMUNAV_COMPILE_AHEAD=0`` nor ``IMUNAV_FORK=0``."""
    if os.environ.get("IMUNAV_COMPILE_AHEAD", "1").strip().lower() in ("0", "no", "false", "off"):
        return False
    try:
        import fcntl  # noqa: F401
    except ImportError:  # pragma: no cover - POSIX has it
        return False
    from ._parallel import can_fork

    return can_fork()


# --------------------------------------------------------------------------- the stamp


def _sources(modules: Sequence[str]) -> list[Path]:
    """The source files of ``modules`` (a package: every ``.py`` under it), found without
    importing them (imunav's from the package's folder; another top-level module by
    :func:`importlib.util.find_spec`)."""
    root = Path(__file__).resolve().parent
    out: list[Path] = []
    for m in modules:
        if m.split(".")[0] == root.name:
            base = root.joinpath(*m.split(".")[1:])
        else:
            spec = importlib.util.find_spec(m) if "." not in m else None
            if spec is None or not spec.origin:
                continue
            base = Path(spec.origin).with_suffix("")
            if base.name == "__init__":
                base = base.parent
        if base.is_dir():
            out += sorted(base.rglob("*.py"))
        elif base.with_suffix(".py").is_file():
            out.append(base.with_suffix(".py"))
    return out


def stamp_path(modules: Sequence[str]) -> Path:
    """Where the stamp of the plan ``modules`` is: numba's cache folder
    (``$NUMBA_CACHE_DIR``, else the package's ``__pycache__``)."""
    folder = os.environ.get("NUMBA_CACHE_DIR") or str(Path(__file__).resolve().parent
                                                        / "__pycache__")
    key = hashlib.sha1("\n".join(modules).encode()).hexdigest()[:12]
    return Path(folder) / f"imunav-kernels-{key}.stamp"


def stamp_text(modules: Sequence[str]) -> str:
    """What the stamp of a complete cache of ``modules`` says: Python, numba's version and
    every source file's size and modification time (numba's own index checks the version
    and the source's content). numba by its version file's digest, not by where it is
    installed: the kernel build of ``pip install -e`` (:mod:`imunav._prebuild`) runs the
    same numba version from the build environment and its stamps must hold for the
    install."""
    spec = importlib.util.find_spec("numba")
    nb = Path(spec.origin).with_name("_version.py") if spec is not None and spec.origin else None
    try:
        version = hashlib.sha1(nb.read_bytes()).hexdigest() if nb else "none"
    except OSError:
        version = "unknown"
    lines = [sys.version, f"numba {version}"]
    for p in _sources(modules):
        st = p.stat()
        lines.append(f"{p} {st.st_size} {st.st_mtime_ns}")
    return "\n".join(lines) + "\n"


def cache_is_warm(modules: Sequence[str]) -> bool:
    """Whether the stamp of ``modules`` says every kernel is in numba's cache."""
    try:
        return stamp_path(modules).read_text() == stamp_text(modules)
    except OSError:
        return False


def write_stamp(modules: Sequence[str]) -> None:
    """Record that every kernel of ``modules`` is in numba's cache (best effort)."""
    with contextlib.suppress(OSError):
        p = stamp_path(modules)
        p.parent.mkdir(parents=True, exist_ok=True)
        tmp = p.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(stamp_text(modules))
        os.replace(tmp, p)


# --------------------------------------------------------------------------- the helper


def start(body: Callable[[str], None]) -> bool:
    """Fork the helper, which runs ``body(lock folder)`` and leaves (its lock folder in
    :data:`LOCK_DIR`, its pid in :data:`HELPER`); False if no process could be forked."""
    from ._parallel import fork

    folder = tempfile.mkdtemp(prefix="imunav-jit-")
    LOCK_DIR.append(folder)  # the helper's nested compiles lock too
    try:
        pid = fork()
    except OSError:  # no process left to fork: compile in the run, as without a helper
        LOCK_DIR.clear()
        shutil.rmtree(folder, ignore_errors=True)
        return False
    if pid == 0:  # pragma: no cover - the helper process (coverage does not follow a fork)
        code = 0
        try:
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, 1)
            os.dup2(devnull, 2)
            signal.signal(signal.SIGINT, signal.SIG_DFL)
            body(folder)
        except BaseException:  # noqa: BLE001 - never run the parent's code after a fork
            code = 1
        with contextlib.suppress(BaseException):
            # the end lock: the command either sees this process at its end (and removes
            # the folder itself once it has exited) or marks it detached before this check
            try_lock(os.path.join(folder, _END_LOCK), block=True)  # released by the exit
            if os.path.exists(os.path.join(folder, _DETACHED_MARK)):
                log("helper-left", str(os.getpid()))
                shutil.rmtree(folder, ignore_errors=True)  # the command has left it
        os._exit(code)
    HELPER.append(pid)
    log("helper-forked", str(pid))
    if not FIRST_RUN:
        FIRST_RUN.append(True)
    return True


def stop_helper() -> None:
    """Stop the helper (SIGTERM; what it finished stays in the cache) and forget it."""
    for pid in HELPER:
        log("helper-stopped", str(pid))
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGTERM)
        with contextlib.suppress(ChildProcessError):
            os.waitpid(pid, 0)
    HELPER.clear()
    for folder in LOCK_DIR:
        shutil.rmtree(folder, ignore_errors=True)
    LOCK_DIR.clear()


def _background_s() -> float:
    try:
        return max(float(os.environ.get("IMUNAV_BACKGROUND_S", BACKGROUND_S)), 0.0)
    except ValueError:
        return BACKGROUND_S


def _reap_detached() -> None:
    for pid in list(DETACHED):
        with contextlib.suppress(ChildProcessError):
            if os.waitpid(pid, os.WNOHANG)[0] == 0:
                continue  # still compiling
        DETACHED.remove(pid)


def release_helper() -> None:
    """The command has ended without an error: a helper that has finished is reaped; one
    still compiling is left to finish what the next run needs, in the background at
    ``nice`` 19 (a mark in its lock folder tells it; it starts no kernel after
    :data:`BACKGROUND_S` and removes its folder when it leaves). Otherwise every command
    shorter than a kernel's compile (the demo from a cache that a regular ``pip
    install .`` left empty, at its fourth run: 1.9 s of ``imunav.deadreckon._lab_kernel``
    at ``nice`` 19) stopped its helper mid-compile and the cache never became complete:
    every run was a first run (helper, twins: the demo 3.0-3.9 s instead of 2.2-2.6 s)."""
    import time

    limit = _background_s()
    keep = []
    for pid, folder in zip(HELPER, LOCK_DIR):
        if limit <= 0:
            keep.append(pid)
            continue
        try:
            end = try_lock(os.path.join(folder, _END_LOCK))
        except OSError:
            keep.append(pid)
            continue
        if end is None:  # the helper is at its end, past its last look at the mark
            with contextlib.suppress(ChildProcessError):
                os.waitpid(pid, 0)
            continue  # its folder is removed below
        try:
            with contextlib.suppress(ChildProcessError):
                if os.waitpid(pid, os.WNOHANG)[0] != 0:
                    continue  # done
            with open(os.path.join(folder, _DETACHED_MARK), "w") as fh:
                fh.write(f"{time.time() + limit:.3f}\n")
        except OSError:
            keep.append(pid)
            continue
        finally:
            unlock(end)
        with contextlib.suppress(OSError):
            os.setpriority(os.PRIO_PROCESS, pid, 19)
        log("helper-detached", str(pid))
        DETACHED.append(pid)
    mine = [f for f in LOCK_DIR if not os.path.exists(os.path.join(f, _DETACHED_MARK))]
    HELPER[:] = keep
    LOCK_DIR[:] = mine  # a detached helper's folder is its own to remove
    stop_helper()  # the helpers kept (none left behind) and this command's folders


def background_expired(folder: str) -> bool:
    """In a helper: whether the command that forked it has ended and the time it left for
    the background (:func:`release_helper`) is over, or its lock folder is gone (a test's
    temporary folder, deleted): start no further kernel."""
    mark = os.path.join(folder, _DETACHED_MARK)
    try:
        with open(mark) as fh:
            until = float(fh.read().strip() or 0.0)
    except FileNotFoundError:
        return not os.path.isdir(folder)
    except (OSError, ValueError):
        return True
    import time

    cache = os.environ.get("NUMBA_CACHE_DIR")
    return time.time() > until or bool(cache and not os.path.isdir(cache))


def lower_self() -> None:
    """The helper, once it has compiled what the run waits for: the rest at ``nice`` 19."""
    with contextlib.suppress(OSError):
        os.setpriority(os.PRIO_PROCESS, 0, 19)
    log("helper-lowered")


def lower_helper() -> None:
    """The part of the run that needed the kernels is over: the helper goes on compiling
    what is left for the next run at the lowest priority (``nice`` 19), on CPU time the
    rest of the run (the report's figure processes) leaves idle."""
    for pid in HELPER:
        with contextlib.suppress(OSError):
            os.setpriority(os.PRIO_PROCESS, pid, 19)


@contextlib.contextmanager
def early(modules: Sequence[str], run: Callable[[Sequence[str], str], None],
          prepare: Callable[[Sequence[str]], None] | None = None) -> Iterator[bool]:
    """Around a whole command that will call the kernels of ``modules``: unless their stamp
    says the cache is warm, fork the helper now; it runs ``run(modules, lock folder)``
    (:func:`imunav._jit.run_helper`). When the block ends without an error, a helper that
    is still compiling is left to finish, in the background at ``nice`` 19, what the next
    run needs (:func:`release_helper`); an error or an interrupt stops it. Yields whether a
    helper runs.

    ``prepare(modules)`` (:func:`imunav._jit.prepare_first_run`), if given, runs here first,
    in this process: what the helper and the run would each do before their first compile
    (importing the modules, numba's own start-up), done once and inherited by the helper
    and by every process forked later (the fusion stage), instead of paid by each."""
    log("command-start")
    _reap_detached()
    if not modules or LOCK_DIR or cache_is_warm(modules) or not helper_allowed():
        yield False
        return
    if prepare is not None:
        prepare(modules)
        log("prepared")
    if not start(lambda folder: run(modules, folder)):
        yield False
        return
    try:
        yield True
    except BaseException:
        stop_helper()  # an error or an interrupt: nothing is left running
        raise
    release_helper()
