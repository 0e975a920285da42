"""Arguments shared by the commands that read a recording."""

from __future__ import annotations

import argparse
import sys

__all__ = ["add_import_args", "import_options", "warn"]


def _choices(name: str) -> list[str]:
    """The values :class:`imunav.io.ImportOptions` accepts for ``name`` (one source)."""
    from ..io.options import allowed_values

    return list(allowed_values(name))


def add_import_args(p: argparse.ArgumentParser) -> None:
    """Override flags for every inference the importer makes."""
    g = p.add_argument_group("import overrides (each inference can be forced)")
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
