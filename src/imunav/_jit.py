"""Compiled kernels: one declaration each (argument types + numba options), and a first run
that compiles the kernels it will need on a second core while the first ones run.

Every batch kernel of imunav is declared with :func:`kernel`: its one specialization
(``one dtype and layout per kernel``; :func:`imunav._arrays.kernel_array` makes the callers'
arrays match it) is written next to it, and it is compiled lazily on first use and cached
on disk by numba (``cache=True``: ``__pycache__`` next to the source, or
``$NUMBA_CACHE_DIR``). Loading a cached kernel costs milliseconds; compiling one costs
0.1-1.5 s of CPU, about 16 s for the ~27 kernels of ``imunav demo`` on a 2-core machine,
nearly all of it numba's own typing and lowering (in Python, under the GIL, so threads
cannot share it).

:func:`compile_ahead` (and :func:`imunav._ahead.early` around a whole command, after
:func:`prepare_first_run`) is the first run's remedy: around a run that will call the
kernels of some modules, it forks one helper process (POSIX only) that compiles the ones
missing from the disk cache (:func:`_helper_order`: first those of a stage the run forks,
whose locks it takes at once; then the others the run needs, starting from the **last**
stage while the run itself compiles from the first; then, at ``nice`` 19, those only the
next run needs); both write the same numba cache, so each kernel is compiled once and the
other process loads it from disk. A per-kernel file lock (``fcntl.flock``) makes
a process that reaches a kernel the other one is compiling wait for it and load the result,
instead of compiling it a second time. A kernel whose caller has a numpy twin (the same
numbers: ``kernel(..., twin=True)``, :func:`compiled`) is not compiled by the run at all
while it is missing: the twin runs, and the helper compiles the kernel for the next run
after the ones the run needs. With a warm cache (every planned kernel found on
disk) nothing is forked. A helper of a whole command (:func:`imunav._ahead.early`) that
is still compiling when the command ends is left to finish in the background
(:func:`imunav._ahead.release_helper`); one of :func:`compile_ahead` alone is stopped when
the run ends (what it finished stays cached). ``IMUNAV_COMPILE_AHEAD=0`` (or ``IMUNAV_FORK=0``, no forked process at all) turns
the helper off.
"""

from __future__ import annotations

import contextlib
import importlib
import os
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass

from numba import njit, types

from . import _ahead

__all__ = [
    "F8",
    "I8",
    "B1",
    "F8_1D",
    "F8_2D",
    "I8_1D",
    "I8_2D",
    "I1_1D",
    "I2_1D",
    "I2_2D",
    "B1_1D",
    "U1_1D",
    "U1_1D_RO",
    "U1_2D",
    "KernelSpec",
    "kernel",
    "kernels",
    "missing_from_cache",
    "compiled",
    "compile_ahead",
]

# argument types, as numba types the arrays the callers pass (C-contiguous, writable unless
# _RO: np.frombuffer of bytes is read-only, another numba type)
F8 = types.float64
I8 = types.int64
B1 = types.boolean
F8_1D = types.Array(types.float64, 1, "C")
F8_2D = types.Array(types.float64, 2, "C")
I8_1D = types.Array(types.int64, 1, "C")
I8_2D = types.Array(types.int64, 2, "C")
I1_1D = types.Array(types.int8, 1, "C")
I2_1D = types.Array(types.int16, 1, "C")
I2_2D = types.Array(types.int16, 2, "C")
B1_1D = types.Array(types.boolean, 1, "C")
U1_1D = types.Array(types.uint8, 1, "C")
U1_1D_RO = types.Array(types.uint8, 1, "C", readonly=True)
U1_2D = types.Array(types.uint8, 2, "C")


@dataclass(frozen=True)
class KernelSpec:
    """One declared kernel: its numba dispatcher and the argument types of its one
    specialization (a tuple of numba types, the key numba's disk cache files it under)."""

    dispatcher: object
    """the ``numba`` CPU dispatcher (what the module calls)"""
    argtypes: tuple
    """numba types of the arguments, in order"""
    compile: Callable
    """the dispatcher's own ``compile`` (before :func:`kernel` wrapped it in the lock)"""
    twin: bool = False
    """the caller has a numpy twin (the same numbers) it takes while the kernel is not
    compiled yet during a first run (:func:`compiled`); the helper compiles it last"""

    @property
    def name(self) -> str:
        """``module.qualname`` of the Python function."""
        f = self.dispatcher.py_func  # type: ignore[attr-defined]
        return f"{f.__module__}.{f.__qualname__}"


_KERNELS: list[KernelSpec] = []
"""Every kernel declared so far, in declaration (= import) order: the static table of the
package's kernels, filled once at import like numba's own registries."""

_LOCK_DIR = _ahead.LOCK_DIR
"""The lock folder of the helper running for this process (empty: none); shared with
:mod:`imunav._ahead`, which may have forked it before numba was imported."""

_RESERVED: set[str] = set()
"""Kernels whose locks this process (the helper) took ahead, before compiling them: a
nested call from another kernel's compile must not wait for its own lock."""

_FIRST_RUN = _ahead.FIRST_RUN
"""Non-empty once this process started a helper (here or in :mod:`imunav._ahead`): the
rest of the process (the report after the analysis) keeps taking the numpy twins of
kernels still missing from the cache instead of compiling them."""


def kernel(*argtypes, twin: bool = False, **options) -> Callable:
    """Decorator: ``numba.njit(cache=True, **options)`` with the kernel's one signature
    declared (``argtypes``: numba types, e.g. ``F8_1D, I8``). Compiled lazily on the first
    call (a call with other types still compiles, as a plain ``njit`` would); registered for
    :func:`compile_ahead`. ``twin``: its caller asks :func:`compiled` first and has a numpy
    path giving the same numbers."""

    def wrap(fn):
        disp = njit(cache=True, **options)(fn)
        spec = KernelSpec(disp, tuple(argtypes), disp.compile, twin)
        disp._imunav_kernel = spec  # for compiled(): the dispatcher is what callers hold

        # numba calls self.compile(sig) on every miss: the run's own compile of this kernel
        # waits for the helper if it is compiling it, then loads it from the disk cache
        # instead of compiling it again
        disp.compile = locked_compile(spec.name, lambda sig: _logged_compile(spec, sig))
        _KERNELS.append(spec)
        return disp

    return wrap


def locked_compile(name: str, compile_fn: Callable) -> Callable:
    """``compile_fn(sig)`` (a numba dispatcher's ``compile``) under the per-kernel lock of
    ``name`` in a first run (a compile-ahead helper running): a process reaching it while
    another compiles it waits, then loads it from the disk cache. Outside a first run, or
    inside this process's own compile of it, the plain compile."""

    def compile_locked(sig):
        if not _LOCK_DIR or name in _RESERVED:
            return compile_fn(sig)
        t0 = time.perf_counter()
        with _flock(_ahead.lock_path(_LOCK_DIR[0], name), block=True):
            waited = time.perf_counter() - t0
            if waited > 1e-3:  # numba asks at every call site it types: log real waits
                _ahead.log("waited", name, waited)
            _RESERVED.add(name)
            try:
                return compile_fn(sig)
            finally:
                _RESERVED.discard(name)

    return compile_locked


def compile_if_free(name: str, compile_fn: Callable[[], object]) -> bool:
    """In a first run: ``compile_fn()`` under the lock of ``name`` if no other process
    holds it (False: held, or the compile failed; the caller's later call compiles it)."""
    if not _LOCK_DIR:
        return False
    t0 = time.perf_counter()
    with _flock(_ahead.lock_path(_LOCK_DIR[0], name), block=False) as mine:
        if not mine:
            return False
        _RESERVED.add(name)
        try:
            compile_fn()
        except Exception:  # noqa: BLE001 - compiled again (and reported) where it is called
            return False
        finally:
            _RESERVED.discard(name)
        _ahead.log("compiled", name, time.perf_counter() - t0)
        return True


def compile_while_waiting() -> int:
    """A first run's process with nothing to do but wait for its forked stage (the analysis
    waiting for the fusion, which waits for the helper's filter): compile the kernels of
    :data:`imunav._ahead.FORKED_OWN` that are still missing and that nobody holds, each
    under its lock, into the cache the stage will load them from. Returns how many were
    compiled; nothing without a helper (a warm cache). The stage itself would compile
    them only after the filter (2.5 s more of waiting), and the helper only after the
    filter too."""
    if not _LOCK_DIR:
        return 0
    own = [k for k in _KERNELS if k.name in _ahead.FORKED_OWN and not k.dispatcher.overloads]
    return sum(compile_if_free(k.name, lambda k=k: k.compile(k.argtypes))
               for k in missing_from_cache(own))


def _logged_compile(spec: KernelSpec, sig):
    """``spec.compile(sig)``, logged (``IMUNAV_JIT_LOG``, :func:`imunav._ahead.log`) as
    ``compiled`` or ``loaded`` (a disk-cache hit) with its seconds."""
    if not os.environ.get("IMUNAV_JIT_LOG"):
        return spec.compile(sig)
    hits = sum(spec.dispatcher.stats.cache_hits.values())  # type: ignore[attr-defined]
    t0 = time.perf_counter()
    try:
        return spec.compile(sig)
    finally:
        hit = sum(spec.dispatcher.stats.cache_hits.values()) > hits  # type: ignore[attr-defined]
        _ahead.log("loaded" if hit else "compiled", spec.name, time.perf_counter() - t0)


def kernels(modules: Sequence[str] | None = None) -> list[KernelSpec]:
    """The declared kernels of ``modules`` (a name or a package prefix, in the given order;
    within one, in declaration order), or all of them (``None``). Only kernels of modules
    already imported are known."""
    if modules is None:
        return list(_KERNELS)
    out: list[KernelSpec] = []
    for m in modules:
        out += [k for k in _KERNELS
                if k not in out and (k.dispatcher.py_func.__module__ == m  # type: ignore[attr-defined]
                                     or k.dispatcher.py_func.__module__.startswith(m + "."))]  # type: ignore[attr-defined]
    return out


def missing_from_cache(specs: Sequence[KernelSpec]) -> list[KernelSpec]:
    """The kernels of ``specs`` neither compiled in this process nor in numba's disk cache
    for their declared signature (reads each kernel's small index file)."""
    out = []
    for k in specs:
        d = k.dispatcher
        if k.argtypes in d.overloads:  # type: ignore[attr-defined]
            continue
        try:
            cache = d._cache  # type: ignore[attr-defined]
            key = cache._index_key(k.argtypes, d.targetctx.codegen())  # type: ignore[attr-defined]
            if key in cache._cache_file._load_index():
                continue
        except Exception:  # noqa: BLE001 - a numba without these internals: treat as missing
            pass
        out.append(k)
    return out


def compiled(dispatcher) -> bool:
    """Whether a caller with a numpy twin should call the compiled kernel ``dispatcher``.

    False while this process runs inside (or, for the rest of the process, after) a
    :func:`compile_ahead` that started its helper, and the kernel is neither compiled here
    nor in numba's disk cache: then the twin computes the
    same numbers at once, instead of the run waiting 0.1-1 s for the compiler (numpy is as
    fast on a run of minutes; the compiled pass pays on hours), and the helper compiles
    the kernel for the next run. Always False with ``IMUNAV_KERNELS=numpy`` (every twin;
    for comparisons), always True outside a first run (the kernel compiles on its first
    call, as any numba function)."""
    if os.environ.get("IMUNAV_KERNELS", "").strip().lower() == "numpy":
        return False
    if not (_LOCK_DIR or _FIRST_RUN) or dispatcher.overloads:
        return True
    spec = getattr(dispatcher, "_imunav_kernel", None)
    if spec is None or not missing_from_cache([spec]):
        return True
    _ahead.log("twin", spec.name)
    return False


def _lock_path(folder: str, spec: KernelSpec) -> str:
    return _ahead.lock_path(folder, spec.name)


_flock = _ahead.flock


def _of(spec: KernelSpec, modules: Sequence[str]) -> bool:
    m = spec.dispatcher.py_func.__module__  # type: ignore[attr-defined]
    return any(m == p or m.startswith(p + ".") for p in modules)


@dataclass(frozen=True)
class _Order:
    """What a first run's helper compiles, in three parts (:func:`_helper_order`)."""

    reserved: tuple[KernelSpec, ...]
    """the forked stages' kernels, in the order the stage calls them: their locks are
    taken at once, so that the stage waits for the helper instead of compiling them on a
    third process"""
    first: tuple[KernelSpec, ...]
    """then the other kernels the run compiles (no twin), last stage first"""
    later: tuple[KernelSpec, ...]
    """at the lowest priority, for the next run: the twins and the uncalled kernels"""


def _helper_order(specs: Sequence[KernelSpec], forked: Sequence[str] = ()) -> _Order:
    """The helper's order: what the run waits for, then what only the next run needs.

    First the kernels of the modules of the stages the run forks (``forked``,
    :data:`imunav._ahead.FORKED`: the fusion, the longest compiles), in declaration order
    (the order the stage calls them);
    then the other kernels the run must compile (no twin), last stage first (the run
    compiles from the first: they meet, nobody waits). Then the ones with a numpy twin and
    those the run never calls (:data:`imunav._ahead.UNCALLED`), for the next run."""
    ahead = [k for k in specs if _of(k, forked) and k.name not in _ahead.FORKED_OWN]
    back = [k for k in specs if k not in ahead][::-1]
    later = [k for k in back if k.twin or k.name in _ahead.UNCALLED]
    return _Order(tuple(ahead), tuple(k for k in back if k not in later), tuple(later))


def _helper(specs: Sequence[KernelSpec], folder: str) -> None:
    """Compile ``specs`` in order into numba's disk cache, skipping a kernel another
    process holds the lock of (it is compiling it)."""
    for k in specs:
        if _ahead.background_expired(folder):
            return  # the command has ended and the time it left is over
        with _flock(_lock_path(folder, k), block=False) as mine:
            if mine and missing_from_cache([k]):
                with contextlib.suppress(Exception):  # the run compiles it and reports
                    _logged_compile(k, k.argtypes)
            elif not mine:
                _ahead.log("skipped", k.name)


def _one(x):  # pragma: no cover (compiled)
    return x + 1.0


def prepare_first_run(modules: Sequence[str]) -> None:
    """What a first run does before it forks its helper (:func:`imunav._ahead.early`):
    import ``modules`` (their kernels register) and start numba's compiler by compiling a
    one-line function (not cached): its typing and lowering registries, LLVM, and
    ``scipy.linalg`` for its BLAS check, about 0.7 CPU s that every process pays before its
    first compile or cache load. Done here once, the helper and every process forked later
    (the fusion stage) inherit it; the run pays it anyway at its own first kernel."""
    for m in modules:
        with contextlib.suppress(ImportError):
            importlib.import_module(m)
    with contextlib.suppress(Exception):  # a compiler that fails here fails in the run too
        njit(cache=False)(_one)(1.0)


def run_helper(modules: Sequence[str], folder: str, forked: Sequence[str] = ()) -> None:
    """The body of a helper forked by :func:`imunav._ahead.early`: import ``modules`` (their
    kernels register; :func:`prepare_first_run` may have done it before the fork), compile
    what is missing from the cache (:func:`_run_order`; ``forked``: the modules of the
    stages the run forks, :func:`_helper_order`), and stamp the plan once nothing is
    missing."""
    for m in modules:
        with contextlib.suppress(ImportError):
            importlib.import_module(m)
    specs = kernels(modules)
    _ahead.log("helper-imported", str(len(specs)))
    _run_order(_helper_order(missing_from_cache(specs), forked), folder)
    # a kernel the helper skipped because the run held its lock may still be compiling
    # there: wait for the run to release it (it writes the cache first), or the stamp
    # would be left for the next run's helper to write
    for k in missing_from_cache(specs):
        if _ahead.background_expired(folder):
            break
        with _flock(_lock_path(folder, k), block=True):
            pass
    if not missing_from_cache(specs):
        _ahead.write_stamp(modules)
    _ahead.log("helper-done")


def _run_order(order: _Order, folder: str) -> None:
    """The helper process: the reserved kernels (their locks all taken first, each released
    once compiled: a process that needs one meanwhile waits for it and loads it), then the
    rest of what the run waits for, then, at the lowest priority (``nice`` 19: on CPU time
    the run and its forks leave idle), what only the next run needs."""
    held = {}
    for k in order.reserved:
        fd = _ahead.try_lock(_lock_path(folder, k))
        if fd is not None:
            held[k.name] = fd
            _RESERVED.add(k.name)
    try:
        for k in order.reserved:
            fd = held.pop(k.name, None)
            if fd is None:
                _ahead.log("skipped", k.name)
                continue
            try:
                if missing_from_cache([k]) and not _ahead.background_expired(folder):
                    with contextlib.suppress(Exception):  # the stage compiles it and reports
                        _logged_compile(k, k.argtypes)
            finally:
                _RESERVED.discard(k.name)
                _ahead.unlock(fd)
    finally:
        for name, fd in held.items():
            _RESERVED.discard(name)
            _ahead.unlock(fd)
    _helper(order.first, folder)
    if order.later:
        _ahead.lower_self()
        _helper(order.later, folder)


@contextlib.contextmanager
def compile_ahead(modules: Sequence[str], forked: Sequence[str] = ()) -> Iterator[int]:
    """Around a run that will call the kernels of ``modules`` (given in the order the run
    reaches them; imported here if they are not yet): fork a helper that compiles the ones
    missing from the disk cache, last module first, while the run goes on (see the module
    docstring; ``forked``: the modules of the stages the run forks, compiled first,
    :func:`_helper_order`). Yields the number of kernels given to the helper (0: none
    missing, helper off, or one already running).

    The helper is stopped (SIGTERM) when the block ends; the kernels it finished stay in
    the cache for the next run. Inside a helper started earlier (:func:`imunav._ahead.early`,
    around the whole command), the block's end only lowers that helper's priority: the
    kernels are no longer awaited, the rest of the command goes first."""
    if _LOCK_DIR:
        try:
            yield 0
        finally:
            _ahead.lower_helper()
        return
    if not _ahead.helper_allowed():
        yield 0
        return
    for m in modules:  # the run imports them anyway; their kernels register on import
        importlib.import_module(m)
    todo = missing_from_cache(kernels(modules))
    if not todo:
        _ahead.write_stamp(modules)
    if len(todo) < 2:  # one kernel: nothing to share
        yield 0
        return
    order = _helper_order(todo, forked)
    if not _ahead.start(lambda folder: _run_order(order, folder)):
        yield 0
        return
    try:
        yield len(todo)
    finally:
        _ahead.stop_helper()
