"""The thin command-line interface: ``imunav COMMAND ...``.

Each command lives in its own module ``imunav.cli._<name>`` with ``register(subparsers)``
that adds its parser and sets ``func(args) -> int``. Library errors
(:class:`imunav.errors.ImunavError`) become one-line messages and exit code 2.
Tests call :func:`main` directly.
"""

from __future__ import annotations

import argparse
import contextlib
import gc
import importlib
import importlib.util
import io
import os
import sys
import warnings
from collections.abc import Iterator, Sequence
from pathlib import Path

from .._version import __version__
from ..errors import ImunavError

__all__ = ["main", "entry", "check_output_path"]

# Order as shown in --help. A command's module is imported only if it exists.
_COMMANDS = (
    "demo",
    "analyze",
    "batch",
    "info",
    "export",
    "simulate",
    "calibrate",
    "heading",
    "velocity",
    "deadreckon",
    "fuse",
    "allan",
    "record",
    "emulate",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="imunav",
        description="Vehicle navigation with a low-cost IMU (VN-100) and a GPS puck.",
    )
    parser.add_argument("--version", action="version", version=f"imunav {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in _COMMANDS:
        modname = f"{__name__}._{name}"
        if importlib.util.find_spec(modname) is None:
            continue
        importlib.import_module(modname).register(sub)
    return parser


def check_output_path(path: str | os.PathLike, kind: str) -> None:
    """Refuse, before any work, an output the user cannot write.

    ``kind`` is ``"file"`` (its folder must exist and be writable; it must not be a
    folder) or ``"dir"`` (it is created, so its nearest existing ancestor must be a
    writable folder; it must not be a file).
    """
    p = Path(path)
    if kind == "file":
        if p.is_dir():
            raise ImunavError(f"{p} is a folder; give a file name with -o")
        folder = p.parent if str(p.parent) else Path(".")
        if not folder.is_dir():
            raise ImunavError(f"{p}: the folder {folder} does not exist; create it or choose another -o")
        if not os.access(folder, os.W_OK | os.X_OK):
            raise ImunavError(f"{p}: the folder {folder} is not writable; choose another -o")
        return
    if p.exists() and not p.is_dir():
        raise ImunavError(f"{p} is a file, not a folder; choose another -o")
    anc = p
    while not anc.exists():
        anc = anc.parent
    if not anc.is_dir() or not os.access(anc, os.W_OK | os.X_OK):
        raise ImunavError(f"{p}: cannot create it ({anc} is not a writable folder); choose another -o")


def _check_outputs(args: argparse.Namespace) -> None:
    # Commands name a folder output ``out`` and a file output ``output``.
    out = getattr(args, "out", None)
    if isinstance(out, str | os.PathLike) and out:
        check_output_path(out, "dir")
    output = getattr(args, "output", None)
    if isinstance(output, str | os.PathLike) and output and str(output) != "-":
        check_output_path(output, "file")
    json_path = getattr(args, "json", None)
    if isinstance(json_path, str) and json_path and json_path != "-":
        check_output_path(json_path, "file")


def _one_line_warning(message, category, filename, lineno, file=None, line=None) -> None:
    text = " ".join(str(message).split())
    print(f"imunav: warning: {text}", file=file or sys.stderr)


def _compile_helper(modules: Sequence[str], folder: str,
                    forked: Sequence[str] = ()) -> None:  # pragma: no cover
    """The body of the first run's compile-ahead helper (a forked process)."""
    from .._jit import run_helper

    run_helper(modules, folder, forked)


def _prepare_helper(modules: Sequence[str]) -> None:
    """Before the first run's helper is forked: the imports and numba's start-up, once."""
    from .._jit import prepare_first_run

    prepare_first_run(modules)


_LONG_RUNNING = ("batch", "record", "emulate")
"""Commands whose process may run for hours (the others do one job of seconds)."""


@contextlib.contextmanager
def _no_full_collections() -> Iterator[None]:
    """The garbage collector's full (oldest-generation) collections held off while a
    command of seconds runs; the young generations are collected as always. A full
    collection walks every object the process holds (numba's, scipy's and rosbags'
    registries: some hundred thousand) to find the few cycles such a command leaves:
    0.1-0.15 s of ``imunav analyze``'s own CPU on a one-hour drive, in two collections
    while numba and rosbags build their registries. Restored at the end (tests run
    many commands in one process)."""
    old = gc.get_threshold()
    gc.set_threshold(old[0], old[1], 1 << 30)
    try:
        yield
    finally:
        gc.set_threshold(*old)


def _run(args: argparse.Namespace) -> int:
    """The command, with the common options carried out: ``--quiet`` (and ``--json -``,
    whose standard output is the JSON) silence its standard output; the result it handed
    to :func:`._common.set_result` is written where ``--json`` says."""
    from .._ahead import COMMAND_FORKED, COMMAND_PLANS, early
    from ._common import write_result

    out = args._stdout = sys.stdout
    silent = bool(getattr(args, "quiet", False)) or getattr(args, "json", None) == "-"
    # a first run (empty numba cache): the command's kernels start compiling on a second
    # core now, once this process has imported their modules and started numba's compiler
    # (the helper and the later forks inherit both; imunav._ahead.early)
    forked = COMMAND_FORKED.get(args.command, ())
    with early(COMMAND_PLANS.get(args.command, ()),
               lambda modules, folder: _compile_helper(modules, folder, forked),
               _prepare_helper), \
            contextlib.redirect_stdout(io.StringIO()) if silent else contextlib.nullcontext():
        rc = int(args.func(args) or 0)
    if rc == 0:
        write_result(args, out)
    return rc


def main(argv: Sequence[str] | None = None) -> int:
    """Run one command; returns the process exit code."""
    parser = build_parser()
    args = parser.parse_args(list(argv) if argv is not None else None)
    if not getattr(args, "func", None):
        parser.print_help(sys.stderr)
        return 2
    shown = warnings.showwarning
    # Library warnings reach the user as one line each, never with a source excerpt.
    warnings.showwarning = _one_line_warning
    try:
        from ._options import check_options

        check_options(args)
        _check_outputs(args)
        with (_no_full_collections() if args.command not in _LONG_RUNNING
              else contextlib.nullcontext()):
            return _run(args)
    except ImunavError as err:
        print(f"imunav {args.command}: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"imunav {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 1
    except OSError as err:
        # A file the library could not read or write (permissions, a full disk...).
        where = f"{err.filename}: " if err.filename else ""
        print(
            f"imunav {args.command}: error: {where}{err.strerror or err}; "
            "check the path, its permissions and the free disk space",
            file=sys.stderr,
        )
        return 2
    finally:
        warnings.showwarning = shown


def entry() -> None:
    """Console-script entry point: :func:`main`, then a quick exit (:func:`_exit_now`)."""
    _exit_now(main())


def _exit_now(code: int) -> None:
    """Leave the process with ``code`` once the standard streams are flushed and the
    ``atexit`` handlers (``weakref.finalize`` included) have run, without the interpreter's
    teardown: that frees the modules of numpy, scipy, numba and pyproj object by object,
    0.35-0.45 s of CPU after ``imunav analyze`` of the one-hour drive (7 % of the command),
    with nothing left for the user (every file is written and closed by then; the children
    this process forked leave with ``os._exit`` too, imunav._parallel)."""
    import atexit

    try:
        atexit._run_exitfuncs()  # what the interpreter runs first at exit (CPython)
    finally:
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except (OSError, ValueError):  # a closed pipe (`imunav ... | head`)
                code = code or 1
        os._exit(code)
