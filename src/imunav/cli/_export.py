"""``imunav export PATH... -o DIR [--parquet]``: tables any tool can read, units in the
column names."""

from __future__ import annotations

import argparse

from ._common import add_common_args, import_options, set_result, warn

__all__ = ["register", "run"]


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "export",
        help="write DIR/imu.csv and DIR/gps.csv (UNIX seconds; units in the column names) "
             "from recordings",
        description="Import recordings and write imu.csv / gps.csv (and .parquet): stamp_s "
                    "UNIX seconds, acc m/s^2, gyro rad/s, mag gauss, yaw/pitch/roll degrees; "
                    "GPS lat/lon degrees, alt and UTM metres. Empty cells where absent.",
    )
    p.add_argument("paths", nargs="+", metavar="PATH",
                   help="bag (.bag, ROS 2 folder, .db3, .mcap), CSV or text log")
    p.add_argument("-o", "--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--parquet", action="store_true", help="also write .parquet files")
    add_common_args(p, imports=True)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..io import export_tables, load

    rec = load(args.paths, import_options(args))
    for w in rec.warnings:
        warn(w)
    written = export_tables(rec, args.out, parquet=args.parquet)
    for p in written:
        print(p)
    set_result(args, {"files": [str(p) for p in written],
                      "imu_samples": len(rec.imu) if rec.imu is not None else 0,
                      "gps_fixes": len(rec.gps) if rec.gps is not None else 0})
    return 0
