"""Import of recordings: ROS 1 / ROS 2 bags, CSV exports, raw text logs.

``load(paths)`` detects the format of each path, reads its IMU and GPS streams into the
one model (:class:`imunav.model.Recording`: SI units, FRD body frame, UNIX seconds) and
combines several files of the same run (e.g. an IMU CSV and a GPS bag).

Formats
    ROS 1 ``.bag``; ROS 2 bag folders, ``.db3`` and ``.mcap`` files (message definitions
    from the file, ``ImportOptions.msg_dir``, or a common driver layout that decodes every
    byte); CSV exports (named columns, header-less flattenings recognised by content, or a
    ``columns`` spec); text logs of ``$VNYMR`` / NMEA lines with or without leading stamps.

Inferences (each reported in :attr:`StreamInfo.inferences`, each overridable)
    which topics are the IMU / magnetometer / GPS (by message structure, not topic name:
    ``imu_topic`` / ``gps_topic``); magnetometer units from the field magnitude
    (``mag_units``); yaw/pitch/roll degrees or radians (``angle_units``); the clock of each
    stream (header stamp if plausible epoch time consistent with the receive time, else
    the receive time: ``clock``); the CSV layout (``columns``).

Cleaning (counted in :attr:`StreamInfo.skipped`, summarised in ``Recording.warnings``)
    samples sorted by time; exact duplicate stamps dropped; NaN / out-of-range values set
    to NaN with the sample kept; bad sentences (checksum, fields) and undecodable messages
    skipped; a damaged or truncated bag read up to the damage; a lost longitude sign and
    UTM fields that disagree with latitude/longitude detected (UTM is always recomputed).

Bags are decoded in bulk (all messages of a topic at once, from the byte offsets the
message definition gives), several times faster than per-message deserialisation; see
``benchmarks/bench_import.py``.
"""

from __future__ import annotations

from collections.abc import Sequence
from os import PathLike
from pathlib import Path

from ..errors import FormatError
from ..model import Recording, combine
from ._export import export_tables, info_json, info_text
from .options import DEFAULT_OPTIONS, ImportOptions

__all__ = [
    "ImportOptions",
    "load",
    "load_one",
    "detect_format",
    "info_json",
    "info_text",
    "export_tables",
]

PathArg = str | PathLike[str]


def detect_format(path: Path) -> str:
    """'bag1', 'bag2', 'csv' or 'log' from the path and the first bytes."""
    if path.is_dir():
        from ._bag import is_bag

        if is_bag(path):
            return "bag2"
        raise FormatError(f"{path}: a folder without metadata.yaml, .mcap or .db3 files; "
                          "pass a ROS 2 bag directory or a file")
    with path.open("rb") as f:
        head = f.read(4096)
    if head.startswith(b"#ROSBAG V2.0"):
        return "bag1"
    if head.startswith(b"\x89MCAP") or head.startswith(b"SQLite format 3\x00"):
        return "bag2"
    if path.suffix in (".bag",):
        return "bag1"
    if path.suffix in (".mcap", ".db3"):
        return "bag2"
    if b"\x00" in head:
        raise FormatError(f"{path}: a binary file that is not a ROS bag (no #ROSBAG, MCAP or "
                          "SQLite header); pass a bag, a CSV file or a text log")
    from ._csv import looks_like_log

    return "log" if looks_like_log(head) else "csv"


def load_one(path: PathArg, options: ImportOptions = DEFAULT_OPTIONS) -> Recording:
    """One file (or ROS 2 bag directory) as a :class:`Recording`."""
    p = Path(path)
    if not p.exists():
        raise FormatError(f"{p}: no such file or directory")
    if p.name == "metadata.yaml":  # a ROS 2 bag given by its metadata file: the folder
        p = p.parent
    fmt = detect_format(p)
    if fmt in ("bag1", "bag2"):
        from ._bag import read_bag

        return read_bag(p, options)
    if fmt == "log":
        from ._log import read_log

        return read_log(p, options)
    from ._csv import read_csv

    return read_csv(p, options)


def load(
    paths: PathArg | Sequence[PathArg], options: ImportOptions = DEFAULT_OPTIONS
) -> Recording:
    """Read one or several files of the same run into one :class:`Recording`.

    Args:
        paths: a path, or several (e.g. an IMU CSV and a GPS bag of the same run): ROS 1
            ``.bag``, ROS 2 bag directory, ``.db3`` or ``.mcap``, CSV, or a text log of
            ``$VNYMR`` / NMEA lines.
        options: overrides of the importer's inferences.

    Raises:
        FormatError: a missing, unreadable or corrupt file (the message names it).
        StreamNotFoundError: a bag with neither an IMU nor a GPS stream.
    """
    from ._align import date_gps_seconds_of_day, share_time_zone
    from ._lonsign import with_imu

    paths = [paths] if isinstance(paths, (str, PathLike)) else list(paths)
    if not paths:
        raise FormatError("no input file given")
    recs = share_time_zone([load_one(p, options) for p in paths], paths, options, load_one)
    rec = recs[0] if len(recs) == 1 else combine(_join_splits(recs))
    return with_imu(date_gps_seconds_of_day(rec), options.lon_sign)


def _join_splits(recs: list[Recording]) -> list[Recording]:
    """Consecutive pieces of one stream (``rosbag record --split``: same topic and type,
    time ranges that do not overlap) joined into one, so that none is dropped."""
    from ._streams import concat_streams

    out: list[Recording] = []
    for rec in recs:
        merged = False
        for i, prev in enumerate(out):
            joined = concat_streams(prev, rec) or concat_streams(rec, prev)
            if joined is not None:
                out[i] = joined
                merged = True
                break
        if not merged:
            out.append(rec)
    return out
