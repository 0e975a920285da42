"""The one place where a batch run meets the analysis: ``imunav analyze`` of one run.

A batch run must mean exactly ``imunav analyze --circles C --driving D -o OUT/runs/NAME
[batch options] [run options]``: the one definition of those options (their defaults,
checks and the settings they make) is the analyze command's parser, so the tokens are
parsed by it and the analysis is run by the command's own :func:`execute`. When the
analysis pipeline is restructured, this module is the only one of the batch package to
follow it.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ..errors import ImunavError

__all__ = ["analyze_args", "analyze_run", "fuse_run", "fusion_metrics"]


class _Parser(argparse.ArgumentParser):
    """argparse that raises instead of printing usage and exiting."""

    def error(self, message: str):  # type: ignore[override]
        raise ImunavError(message)


def analyze_args(circles: Sequence[str], driving: Sequence[str], out_dir: str | Path,
                 options: Sequence[str] = ()) -> argparse.Namespace:
    """The parsed ``imunav analyze`` arguments of one run (later options win); a bad
    option raises :class:`ImunavError` naming it."""
    from ..cli import _analyze

    root = _Parser(prog="imunav")
    sub = root.add_subparsers(dest="command", parser_class=_Parser)
    _analyze.register(sub)
    argv = ["analyze", "--circles", *map(str, circles), "--driving", *map(str, driving),
            "-o", str(out_dir), "--quiet", *options]
    with contextlib.redirect_stderr(io.StringIO()):
        try:
            args = root.parse_args(argv)
        except SystemExit as err:  # --help or a parser that exits anyway
            raise ImunavError(f"options {' '.join(options)!r}: not valid for "
                              "imunav analyze") from err
    _analyze.check_options(args)
    return args


def analyze_run(circles: Sequence[str], driving: Sequence[str], out_dir: str | Path,
                options: Sequence[str] = ()) -> dict[str, Any]:
    """Run ``imunav analyze`` on one run into ``out_dir``; returns its ``metrics.json``."""
    from ..cli._analyze import execute

    _, files = execute(analyze_args(circles, driving, out_dir, options))
    return json.loads(Path(files.metrics_json).read_text(encoding="utf-8"))


def _import_tokens(options: Sequence[str]) -> list[str]:
    """The import options among ``options`` (the ones ``imunav fuse`` shares)."""
    from ..cli._common import add_import_args

    p = argparse.ArgumentParser(add_help=False)
    add_import_args(p)
    takes = {s: a.nargs != 0 for a in p._actions for s in a.option_strings}
    out: list[str] = []
    it = iter(options)
    for t in it:
        flag = t.partition("=")[0]
        if flag in takes:
            out.append(t)
            if takes[flag] and "=" not in t:
                out.append(next(it, ""))
    return out


def fuse_run(driving: Sequence[str], out_dir: str | Path,
             options: Sequence[str] = ()) -> dict[str, Any]:
    """Run ``imunav fuse`` on the driving run into ``out_dir`` (with the import options of
    ``options``); returns ``fuse.json`` with the outage test as ``outage_<D>s`` blocks."""
    from ..cli import _fuse

    root = _Parser(prog="imunav")
    sub = root.add_subparsers(dest="command", parser_class=_Parser)
    _fuse.register(sub)
    with contextlib.redirect_stderr(io.StringIO()):
        args = root.parse_args(["fuse", *map(str, driving), "-o", str(out_dir),
                                *_import_tokens(options)])
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        _fuse.run(args)
    return fusion_metrics(out_dir)


def fusion_metrics(fuse_dir: str | Path) -> dict[str, Any]:
    """``fuse.json`` of an ``imunav fuse`` folder, plus its ``outages.json`` as one
    ``outage_<D>s`` block per outage length D; {} when there is none."""
    d = Path(fuse_dir)
    try:
        doc = json.loads((d / "fuse.json").read_text(encoding="utf-8"))
        outages = json.loads((d / "outages.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}
    doc.pop("settings", None)
    doc.pop("sources", None)
    for o in outages.get("durations") or ():
        doc[f"outage_{float(o.get('duration_s', 0)):g}s"] = o
    return doc
