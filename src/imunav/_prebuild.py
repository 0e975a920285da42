"""Compile every declared kernel into numba's disk cache ahead of any run: what
``pip install -e`` does after building the editable wheel (the in-tree build backend,
``_build/imunav_build.py``), so that a fresh install's first ``imunav demo`` loads its
kernels instead of waiting for the compiler.

The kernels of every command plan (:data:`imunav._ahead.COMMAND_PLANS`) are compiled for
their declared signature (:func:`imunav._jit.kernel`) by one forked process per CPU, each
taking the next kernel no other process holds (the per-kernel ``flock`` of the first run's
helper, :func:`imunav._jit._helper`), the costly ones without a numpy twin first. numba
writes them where the run will look: ``$NUMBA_CACHE_DIR`` if set (the build backend unsets
it: the cache goes into the ``__pycache__`` folders next to the sources, numba's in-tree
locator, whose index is keyed by the source file's content hash and the numba version),
then every plan whose kernels are all cached gets its stamp (:mod:`imunav._ahead`), so the
first run forks no helper either.

Run as ``python -m imunav._prebuild [MODULE ...]`` (no modules: every plan's); prints one
line and exits 0 whatever happened: a kernel that did not compile is compiled by the first
run that needs it, as without this step.
"""

from __future__ import annotations

import contextlib
import importlib
import os
import shutil
import sys
import tempfile
import time
import traceback
from collections.abc import Sequence
from dataclasses import dataclass

from . import _ahead

__all__ = ["PrebuildResult", "planned_modules", "prebuild", "main"]


@dataclass(frozen=True)
class PrebuildResult:
    """What :func:`prebuild` did."""

    modules: tuple[str, ...]
    """the kernel modules asked for, in plan order"""
    not_imported: tuple[str, ...]
    """those of ``modules`` that failed to import (their kernels are unknown, not compiled)"""
    kernels: int
    """declared kernels of the imported modules"""
    compiled: int
    """kernels missing from the cache before, found in it after"""
    missing: tuple[str, ...]
    """``module.qualname`` of the kernels still missing from the cache after"""
    processes: int
    """forked compile processes"""
    wall_s: float
    """wall seconds of the whole step (imports, compiles, stamps)"""

    def line(self) -> str:
        """The one line the install prints."""
        if not self.missing and not self.not_imported:
            return (f"imunav: {self.compiled} of {self.kernels} kernels compiled into numba's "
                    f"cache in {self.wall_s:.1f} s ({self.processes} processes); the rest "
                    f"were cached already" if self.compiled < self.kernels else
                    f"imunav: {self.kernels} kernels compiled into numba's cache in "
                    f"{self.wall_s:.1f} s ({self.processes} processes)")
        what = ([f"{len(self.missing)} of {self.kernels} kernels not compiled "
                 f"(first: {self.missing[0]})"] if self.missing else []) + (
            [f"modules not imported: {', '.join(self.not_imported)}"]
            if self.not_imported else [])
        return f"imunav: {'; '.join(what)}: the first run will compile them instead"


def planned_modules() -> tuple[str, ...]:
    """Every kernel module of every command plan, each once, in plan order."""
    out: list[str] = []
    for plan in _ahead.COMMAND_PLANS.values():
        out += [m for m in plan if m not in out]
    return tuple(out)


def _order(specs):
    """The order the processes take the kernels in: longest first (the schedule whose last
    kernel ends soonest), by the size of the Python bytecode numba types and lowers (its
    compile cost follows the amount of code: ``filter_run``, about half of all the compile
    time, is the largest and starts at once while the other CPUs take the rest); the
    kernels with a numpy twin after those without (a first run waits only for those)."""
    return sorted(specs, key=lambda k: (k.twin, -len(k.dispatcher.py_func.__code__.co_code)))


def _worker(order, folder: str) -> None:  # pragma: no cover - runs in a forked process
    from ._jit import _helper

    _helper(order, folder)


def prebuild(modules: Sequence[str] | None = None, *,
             processes: int | None = None) -> PrebuildResult:
    """Compile the declared kernels of ``modules`` (default :func:`planned_modules`) that
    numba's disk cache lacks, in ``processes`` forked processes (default: one per CPU, at
    most one per kernel), then stamp every complete plan. Never raises for a kernel that
    fails to compile or a module that fails to import: the result lists them."""
    t0 = time.perf_counter()
    mods = tuple(modules) if modules else planned_modules()
    bad: list[str] = []
    for m in mods:
        try:
            importlib.import_module(m)
        except Exception:  # noqa: BLE001 - any import failure: its kernels stay uncompiled
            bad.append(m)
    from . import _jit

    specs = _jit.kernels([m for m in mods if m not in bad])
    todo = _jit.missing_from_cache(specs)
    n = 0
    if todo:
        n = max(1, min(processes or os.cpu_count() or 1, len(todo)))
        order = _order(todo)
        folder = tempfile.mkdtemp(prefix="imunav-prebuild-")
        _ahead.LOCK_DIR.append(folder)  # nested kernel compiles wait for each other too
        try:
            pids = []
            if hasattr(os, "fork") and n > 1:
                from ._parallel import fork

                for _ in range(n):
                    pid = fork()
                    if pid == 0:  # pragma: no cover - the forked compile process
                        code = 0
                        try:
                            _worker(order, folder)
                        except BaseException:  # noqa: BLE001 - never return into the parent
                            code = 1
                        os._exit(code)
                    pids.append(pid)
                for pid in pids:
                    with contextlib.suppress(ChildProcessError):
                        os.waitpid(pid, 0)
            else:
                n = 1
                _worker(order, folder)
        finally:
            _ahead.LOCK_DIR.remove(folder)
            shutil.rmtree(folder, ignore_errors=True)
    left = _jit.missing_from_cache(specs)
    for plan in _ahead.COMMAND_PLANS.values():
        if set(plan) <= set(mods) and not set(plan) & set(bad) \
                and not _jit.missing_from_cache(_jit.kernels(plan)):
            _ahead.write_stamp(plan)
    return PrebuildResult(mods, tuple(bad), len(specs), len(todo) - len(left),
                          tuple(k.name for k in left), n, time.perf_counter() - t0)


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m imunav._prebuild [MODULE ...]``: :func:`prebuild`, its one line on
    stdout; exit status 0 whatever happened (a failure only means the first run compiles)."""
    args = list(sys.argv[1:] if argv is None else argv)
    try:
        print(prebuild(args or None).line(), flush=True)
    except Exception as err:  # noqa: BLE001 - the install must go on
        last = traceback.format_exception_only(err)[-1].strip()
        print(f"imunav: kernels not compiled ({last}): the first run will compile them "
              f"instead", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
