"""The options every command takes, from one place.

:func:`add_common_args` gives a command ``-q/--quiet`` (print nothing but errors and
warnings), ``--json PATH`` (its machine-readable result as JSON; ``-`` for standard
output, which then carries only the JSON) and, for a command that reads recordings, the
import options (:func:`add_import_args`: every inference of the importer can be forced).
:func:`imunav.cli.main` carries both out: it silences the command's standard output under
``--quiet`` (or ``--json -``) and writes the result the command handed to
:func:`set_result`. ``tests/test_cli_family.py`` checks every registered command.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

__all__ = ["add_common_args", "add_import_args", "import_options", "set_result", "data_out",
           "write_result", "warn", "COMMON_TITLE", "IMPORT_TITLE"]

COMMON_TITLE = "common options (every command)"
"""Title of the argument group :func:`add_common_args` adds."""
IMPORT_TITLE = "import overrides (each inference can be forced)"
"""Title of the argument group :func:`add_import_args` adds."""


def add_common_args(p: argparse.ArgumentParser, *, imports: bool) -> None:
    """``--quiet``, ``--json PATH`` and (``imports``: the command reads recordings) the
    import options."""
    g = p.add_argument_group(COMMON_TITLE)
    g.add_argument("-q", "--quiet", action="store_true",
                   help="print nothing but errors and warnings")
    g.add_argument("--json", nargs="?", const="-", default=None, metavar="PATH",
                   help="write the command's machine-readable result as JSON to PATH "
                        "(no PATH or '-': to standard output, instead of the text)")
    p.set_defaults(_result=None)
    if imports:
        add_import_args(p)


def data_out(args: argparse.Namespace):
    """The real standard output, for a command whose data goes there (a manifest on
    stdout): not silenced by ``--quiet``, which silences its messages."""
    return getattr(args, "_stdout", None) or sys.stdout


def set_result(args: argparse.Namespace, result: dict) -> None:
    """Hand the command's machine-readable result to ``--json`` (written by
    :func:`imunav.cli.main` after the command returns)."""
    args._result = result


def _finite(x):
    """NaN and infinities as null (strict JSON), recursively."""
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_finite(v) for v in x]
    return x


def write_result(args: argparse.Namespace, stdout) -> None:
    """Write the result of :func:`set_result` where ``--json`` says (nothing without it;
    an empty object for a command that handed none)."""
    dest = getattr(args, "json", None)
    if not dest:
        return
    from ..errors import ImunavError

    result = getattr(args, "_result", None)
    text = json.dumps(_finite(result if result is not None else {}), indent=2,
                      allow_nan=False, default=_default) + "\n"
    if dest == "-":
        stdout.write(text)
        return
    try:
        Path(dest).write_text(text, encoding="utf-8")
    except OSError as err:
        raise ImunavError(f"--json {dest}: cannot write ({err.strerror})") from err


def _default(x):
    """numpy scalars and arrays, paths."""
    if hasattr(x, "tolist"):
        return x.tolist()
    if isinstance(x, Path):
        return str(x)
    raise TypeError(f"not JSON: {type(x).__name__}")


def _choices(name: str) -> list[str]:
    """The values :class:`imunav.io.ImportOptions` accepts for ``name`` (one source)."""
    from ..io.options import allowed_values

    return list(allowed_values(name))


def add_import_args(p: argparse.ArgumentParser) -> None:
    """Override flags for every inference the importer makes."""
    g = p.add_argument_group(IMPORT_TITLE)
    g.add_argument("--mag-units", choices=_choices("mag_units"), default="auto",
                   help="magnetometer units in the file (default: inferred from the field "
                        "magnitude)")
    g.add_argument("--angle-units", choices=_choices("angle_units"), default="auto",
                   help="units of the unit's own yaw/pitch/roll (default: inferred)")
    g.add_argument("--clock", choices=_choices("clock"), default="auto",
                   help="which stamp to use per stream (default: header if plausible epoch)")
    g.add_argument("--imu-topic", default=None, help="IMU topic (default: found by structure)")
    g.add_argument("--gps-topic", default=None, help="GPS topic (default: found by structure)")
    g.add_argument("--msg-dir", default=None,
                   help="folder of .msg definitions for bags that do not embed them")
    g.add_argument("--columns", default=None,
                   help="column spec for header-less CSV, e.g. 'stamp_sec=0,stamp_nsec=1,mag_x=47'")
    g.add_argument("--on-error", choices=_choices("on_error"), default="skip",
                   help="bad records: skip and count them (default) or stop at the first")
    g.add_argument("--timezone", default=None,
                   help="time zone of date-time text in tables (MATLAB, pandas), e.g. "
                        "America/New_York or -04:00 (default: inferred from another clock)")
    g.add_argument("--lon-sign", choices=_choices("lon_sign"), default="auto",
                   help="GPS longitude sign: auto checks it against the raw sentences, UTM zone "
                        "and magnetometer and fixes a lost sign (default); keep; east; west")


def import_options(args: argparse.Namespace):
    """The :class:`imunav.io.ImportOptions` from parsed arguments."""
    from ..io import ImportOptions

    return ImportOptions(
        mag_units=args.mag_units,
        angle_units=args.angle_units,
        clock=args.clock,
        imu_topic=args.imu_topic,
        gps_topic=args.gps_topic,
        msg_dir=args.msg_dir,
        columns=args.columns,
        on_error=args.on_error,
        timezone=getattr(args, "timezone", None),
        lon_sign=getattr(args, "lon_sign", "auto"),
    )


def warn(message: str) -> None:
    print(f"imunav: warning: {message}", file=sys.stderr)
