"""Clocks of the files of one run brought together (the step of :func:`imunav.io.load`
after each file is read, before the streams are combined and checked).

* A table whose date-time text said nothing of its zone (taken as UTC, with a warning) is
  read again in the zone another file of the same run told (e.g. a MATLAB IMU table
  without epoch stamps next to its GPS table, whose local time against the fixes' UTC
  seconds of day gives the zone).
* GPS stamps that are UTC seconds of day without a date (a driver that put the GGA time in
  the header, a log without RMC) are dated by the IMU's epoch stamps: the UTC day that puts
  the fixes over the IMU's time span.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace

import numpy as np

from ..model import Recording
from ._datetime import format_offset
from .options import ImportOptions

__all__ = ["share_time_zone", "date_gps_seconds_of_day"]


def share_time_zone(recs: list[Recording], paths: list, options: ImportOptions,
                    read: Callable[[object, ImportOptions], Recording]) -> list[Recording]:
    """``recs`` with every table of unknown zone read again in the zone another told."""
    if options.timezone is not None:
        return recs
    known = [(r, s.utc_offset_s) for r in recs for s in r.streams
             if s.utc_offset_s is not None and np.isfinite(s.utc_offset_s)]
    if not known:
        return recs
    src, off = known[0]
    out = []
    for rec, path in zip(recs, paths, strict=True):
        unknown = any(s.utc_offset_s is not None and not np.isfinite(s.utc_offset_s)
                      for s in rec.streams)
        if not unknown:
            out.append(rec)
            continue
        again = read(path, replace(options, timezone=format_offset(off).replace("UTC", "")))
        note = (f"the zone of the date-time text, {format_offset(off)}, is the one "
                f"{', '.join(src.sources)} told")
        streams = tuple(replace(s, inferences=s.inferences + (note,)) for s in again.streams)
        out.append(replace(again, streams=streams))
    return out


def date_gps_seconds_of_day(rec: Recording) -> Recording:
    """``rec`` with GPS stamps in UTC seconds of day put on the UTC day of the IMU's epoch
    stamps (unchanged when either is not so, or no day puts the fixes over the IMU)."""
    from ._streams import _describe_stamps

    imu, gps = rec.imu, rec.gps
    if imu is None or gps is None or not len(imu) or not len(gps):
        return rec
    g = gps.stamp_s
    if not (np.all(np.isfinite(g)) and g[0] >= 0 and g[-1] < 2 * 86400.0):
        return rec
    if not _describe_stamps(imu.stamp_s)[0]:
        return rec
    t0, t1 = float(imu.stamp_s[0]), float(imu.stamp_s[-1])
    day0 = np.floor(t0 / 86400.0) * 86400.0
    best, best_overlap = None, 0.0
    for day in (day0 - 86400.0, day0, day0 + 86400.0):
        a, b = day + g[0], day + g[-1]
        overlap = min(b, t1) - max(a, t0)
        if overlap > best_overlap:
            best, best_overlap = day, overlap
    if best is None:
        return rec
    gps = replace(gps, stamp_s=g + best)
    date = np.datetime64(int(best), "s").astype("datetime64[D]")
    note = (f"the GPS stamps are UTC seconds of day: dated {date} by the IMU's epoch stamps "
            f"({best_overlap:.0f} s of overlap)")
    streams = tuple(replace(s, inferences=s.inferences + (note,)) if s.kind == "gps" else s
                    for s in rec.streams)
    return replace(rec, gps=gps, streams=streams)
