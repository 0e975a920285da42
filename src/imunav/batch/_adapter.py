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

__all__ = ["analyze_args", "analyze_run"]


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
