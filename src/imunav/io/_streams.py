"""Format-independent half of the importer: clocks, units, cleaning, stream records.

Every reader (bags, CSV, text logs) gathers raw arrays in the file's units and hands
them to :func:`build_imu` / :func:`build_gps`, which choose the clock, infer the units,
sort, drop duplicates, count what was wrong and return the SI records with their
:class:`~imunav.model.StreamInfo`. Pure functions on arrays; nothing here reads files.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from ..errors import FormatError
from ..geo import latlon_to_utm
from ..model import GpsData, ImuData, Recording, StreamInfo, estimate_rate, find_gaps
from .options import ImportOptions

__all__ = [
    "RawImu",
    "RawGps",
    "choose_clock",
    "infer_mag_scale",
    "infer_angle_scale",
    "stamp_scale",
    "ns_to_seconds",
    "build_imu",
    "build_gps",
    "quat_to_ypr",
    "pair_by_time",
    "concat_streams",
    "skipped_warning",
]

EPOCH_MIN_S = 946_684_800.0  # 2000-01-01
EPOCH_MAX_S = 4_102_444_800.0  # 2100-01-01
RAD_PER_DEG = np.pi / 180.0
"""The factor the importer applies to angles in degrees (the export writes for it)."""
CONSISTENT_S = 5.0
"""Header and receive stamps that differ by more than this (median) are inconsistent."""

_MAG_UNITS: dict[str, float] = {
    "tesla": 1.0,
    "gauss": 1e-4,
    "milligauss": 1e-7,
    "microtesla": 1e-6,
    "nanotesla": 1e-9,
}
# Earth's field is 25-65 uT; allow for hard iron and a car body: a factor ~4 either side.
_MAG_BANDS: tuple[tuple[str, float, float], ...] = (
    ("tesla", 5e-6, 4e-4),
    ("gauss", 0.05, 4.0),
    ("microtesla", 5.0, 150.0),
    ("milligauss", 150.0, 4000.0),
    ("nanotesla", 5000.0, 400000.0),
)


@dataclass
class RawImu:
    """IMU arrays as read from a file, before clock choice, unit conversion and cleaning."""

    source: str
    topic: str | None
    msgtype: str | None
    acc: np.ndarray
    """(N, 3) m/s^2 (NaN where absent)."""
    gyro: np.ndarray
    """(N, 3) rad/s (NaN where absent)."""
    mag: np.ndarray
    """(N, 3) in the file's unit (``mag_units`` or inferred); NaN where absent."""
    ypr: np.ndarray | None = None
    """(N, 3) yaw/pitch/roll in the file's angle unit, or None."""
    ypr_units: str | None = None
    """'deg' / 'rad' when the reader knows (e.g. parsed from $VNYMR), None to infer."""
    ypr_recorded_units: str | None = None
    """The unit the file recorded yaw/pitch/roll in, when the reader already converted them
    (``$VNYMR`` carries degrees, its parser returns radians); None: ``ypr_units``."""
    ypr_units_source: str = "the format"
    """What states ``ypr_units`` (e.g. "the $VNYMR format", "the quaternion conversion")."""
    mag_units: str | None = None
    """The unit of ``mag`` when the reader knows it, None to infer."""
    mag_recorded_units: str | None = None
    """The unit the file recorded the field in, when the reader already converted it
    (``$VNYMR`` carries gauss, its parser returns tesla); None: ``mag_units``."""
    mag_units_source: str = "the format"
    """What states ``mag_units`` (e.g. "the $VNYMR format", "the column name 'mag_x_gauss'")."""
    header_ns: np.ndarray | None = None
    """(N,) int64 header stamps (bags) or None."""
    receive_ns: np.ndarray | None = None
    """(N,) int64 bag receive stamps or None."""
    file_stamp_s: np.ndarray | None = None
    """(N,) float64 stamps from a CSV/log column (files without receive times)."""
    file_clock: str = "csv"
    valid: np.ndarray | None = None
    """(N,) bool or None: False for records with no usable data at all (e.g. only a raw
    line that failed its checksum); they are dropped (already counted by the parser)."""
    inferences: list[str] = field(default_factory=list)
    skipped: dict[str, int] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)


@dataclass
class RawGps:
    """GPS arrays as read from a file, before clock choice and cleaning."""

    source: str
    topic: str | None
    msgtype: str | None
    lat_deg: np.ndarray
    lon_deg: np.ndarray
    alt_m: np.ndarray | None = None
    hdop: np.ndarray | None = None
    fix_quality: np.ndarray | None = None
    num_sats: np.ndarray | None = None
    speed_mps: np.ndarray | None = None
    course_rad: np.ndarray | None = None
    utm_e_m: np.ndarray | None = None
    """UTM easting as recorded (checked against lat/lon, never used directly)."""
    utm_n_m: np.ndarray | None = None
    lon_hemisphere: np.ndarray | None = None
    """(M,) int8: -1 where the raw sentence says W, +1 for E, 0 unknown."""
    lat_hemisphere: np.ndarray | None = None
    utc_s: np.ndarray | None = None
    """(M,) float64 GPS UTC seconds of day, when known."""
    utm_zone_stated: np.ndarray | None = None
    """(M,) float64: the UTM zone number the file records (hemisphere evidence), or None."""
    utm_band_stated: list[str] | None = None
    """(M,) the UTM latitude band letters the file records, or None."""
    merged: np.ndarray | None = None
    """(M,) bool or None: True for records folded into another (the RMC of a GGA's
    second); dropped, not counted as skipped (the data is kept in the other record)."""
    header_ns: np.ndarray | None = None
    receive_ns: np.ndarray | None = None
    file_stamp_s: np.ndarray | None = None
    file_clock: str = "csv"
    inferences: list[str] = field(default_factory=list)
    skipped: dict[str, int] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)


# ----------------------------------------------------------------------------- clock


def ns_to_seconds(ns: np.ndarray) -> np.ndarray:
    """float64 seconds of int64 nanoseconds, correctly rounded (one rounding: within half
    an ulp of the exact value, 0.12 us at today's epoch).

    ``ns / 1e9`` rounds twice (``ns`` to float64: 256 ns steps at 1.7e18, then the
    quotient) and is up to 0.24 us off; the whole seconds and the nanosecond remainder are
    each exact in float64, so only their sum rounds.
    """
    ns = np.asarray(ns, dtype=np.int64)
    return (ns // 1_000_000_000) + (ns % 1_000_000_000) * 1e-9


def stamp_scale(values: np.ndarray) -> tuple[float, str]:
    """(factor to seconds, description) of a numeric stamp column from its magnitude.

    Epoch seconds ~1.7e9, milliseconds ~1.7e12, microseconds ~1.7e15, nanoseconds ~1.7e18.
    """
    v = np.abs(values[np.isfinite(values)])
    if v.size == 0:
        return 1.0, "seconds"
    med = float(np.median(v))
    for factor, name in ((1e-9, "nanoseconds"), (1e-6, "microseconds"), (1e-3, "milliseconds")):
        if EPOCH_MIN_S <= med * factor <= EPOCH_MAX_S:
            return factor, name
    return 1.0, "seconds"


def _describe_stamps(stamp_s: np.ndarray) -> tuple[bool, str]:
    """(plausible epoch, reason if not) of float-second stamps."""
    finite = stamp_s[np.isfinite(stamp_s)]
    if finite.size == 0:
        return False, "no stamps"
    if np.all(finite == 0):
        return False, "the header stamps are all zero"
    med = float(np.median(finite))
    if 0 < med < 86400.5 and np.all((finite >= 0) & (finite < 86400.5)):
        return False, "the stamps are below 86400 s: UTC seconds of day, not epoch time"
    if 1e14 < med < 1e17:
        return False, "the stamps are ~1e15: microseconds, not seconds"
    if not (EPOCH_MIN_S <= med <= EPOCH_MAX_S):
        return False, f"the stamps (median {med:.6g}) are not epoch seconds in 2000-2100"
    if finite.size > 3 and np.all(np.mod(finite, 1.0) == 0.0):
        # whole seconds are fine for a 1 Hz GPS (fix times); with several samples per
        # second they repeat and cannot time the samples
        if np.unique(finite).size < 0.9 * finite.size:
            return False, "the stamps are whole seconds (the fraction is always 0) and repeat"
        return True, "whole seconds"
    return True, ""


def choose_clock(
    header_ns: np.ndarray | None,
    receive_ns: np.ndarray | None,
    option: str = "auto",
) -> tuple[np.ndarray, str, str]:
    """(stamp_s, clock, reason) for a bag stream with header and/or receive stamps.

    ``auto``: the header stamp when it is plausible epoch time, consistent with the
    receive time (median difference below :data:`CONSISTENT_S`) and monotonic
    (fewer than 1 % backward steps); otherwise the receive time.
    """
    if header_ns is None and receive_ns is None:
        raise FormatError("no stamps at all")
    if option == "header":
        if header_ns is None:
            raise FormatError("--clock header: this stream has no header stamps")
        return ns_to_seconds(header_ns), "header", "header stamps (forced by --clock header)"
    if option == "receive":
        if receive_ns is None:
            raise FormatError("--clock receive: this stream has no receive stamps")
        return ns_to_seconds(receive_ns), "receive", "receive stamps (forced by --clock receive)"
    if header_ns is None:
        return ns_to_seconds(receive_ns), "receive", "the messages have no header stamp"
    h = ns_to_seconds(header_ns)
    ok, why = _describe_stamps(h)
    note = " (whole seconds: fix times on the second)" if ok and why == "whole seconds" else ""
    if receive_ns is None:
        if ok:
            return h, "header", f"header stamps are epoch time{note} (no receive time recorded)"
        return h, "header", f"header stamps kept although {why} (no receive time recorded)"
    if not ok:
        return ns_to_seconds(receive_ns), "receive", f"receive time used: {why}"
    r = ns_to_seconds(receive_ns)
    r_ok, r_why = _describe_stamps(r)
    if not r_ok and r_why != "whole seconds":
        return h, "header", f"header stamps are epoch time{note}; the receive times are not ({r_why})"
    diff = float(np.median(np.abs(h - r)))
    if diff > CONSISTENT_S:
        return r, "receive", (
            f"receive time used: header stamps differ from the receive time by {diff:.3g} s "
            f"(median, limit {CONSISTENT_S:g} s)"
        )
    back = int(np.count_nonzero(np.diff(h) < 0)) if h.size > 1 else 0
    if h.size > 1 and back > 0.01 * (h.size - 1):
        return r, "receive", f"receive time used: header stamps step back {back} times"
    return h, "header", (
        f"header stamps are epoch time{note} and within {diff * 1e3:.3g} ms (median) of the "
        "receive time"
    )


def _file_clock(stamp_s: np.ndarray, clock: str) -> tuple[np.ndarray, str, str]:
    what = {"csv": "the file's stamp column", "log": "the log lines' leading stamps"}.get(
        clock, f"the {clock} stamps")
    ok, why = _describe_stamps(stamp_s)
    if ok:
        extra = ", whole seconds" if why == "whole seconds" else ""
        return stamp_s, clock, f"{what} (epoch seconds{extra})"
    return stamp_s, clock, f"{what}, kept although {why}"


# ----------------------------------------------------------------------------- units


def infer_mag_scale(
    mag: np.ndarray,
    option: str,
    known: str | None,
    *,
    recorded: str | None = None,
    stated_by: str = "the format",
) -> tuple[float, str | None, str]:
    """(factor from ``mag``'s values to tesla, unit the file recorded (None: no values to
    infer it from), inference sentence).

    ``known``: the unit of ``mag`` when the reader knows it; ``recorded``: the unit the file
    recorded the field in when the reader already converted the values (e.g. ``$VNYMR``:
    gauss on the wire, tesla from the parser); ``stated_by`` names what states the unit.
    A forced ``option`` is the file's unit: it replaces ``recorded`` (or ``known``).
    """
    file_unit = recorded if recorded is not None else known
    if option != "auto":
        if known is None or option == file_unit:
            factor = _MAG_UNITS[known or option]
        else:  # converted from ``file_unit`` by the reader: undo that, apply ``option``
            factor = _MAG_UNITS[known] / _MAG_UNITS[file_unit or known] * _MAG_UNITS[option]
        return factor, option, f"magnetometer in {option} (forced by --mag-units)"
    if known is not None:
        return _MAG_UNITS[known], file_unit or known, (
            f"magnetometer recorded in {file_unit or known} (stated by {stated_by})")
    with np.errstate(over="ignore", invalid="ignore"):  # a garbage value is inf: dropped
        norm = np.linalg.norm(mag, axis=1)
    norm = norm[np.isfinite(norm) & (norm > 0)]
    if norm.size == 0:
        return 1.0, None, "no magnetometer values"
    med = float(np.median(norm))
    for name, lo, hi in _MAG_BANDS:
        if lo <= med <= hi:
            return _MAG_UNITS[name], name, (
                f"magnetometer in {name}: median field magnitude {med:.4g} "
                f"(Earth's field is 25-65 uT); override with --mag-units"
            )
    raise FormatError(
        f"the magnetometer's median magnitude {med:.4g} fits no unit (tesla, gauss, uT, nT, "
        "mG); pass --mag-units"
    )


def _to_rad(unit: str) -> float:
    return RAD_PER_DEG if unit == "deg" else 1.0


def infer_angle_scale(ypr: np.ndarray, option: str, known: str | None, *,
                      recorded: str | None = None, stated_by: str = "the format"
                      ) -> tuple[float, str, str]:
    """(factor from ``ypr``'s values to radians, 'deg'|'rad' as the file recorded them,
    inference sentence) of yaw/pitch/roll; ``known``, ``recorded``, ``stated_by`` as in
    :func:`infer_mag_scale`."""
    file_unit = recorded if recorded is not None else known
    if option != "auto":
        if known is None or option == file_unit:
            f = _to_rad(known or option)
        else:  # converted from ``file_unit`` by the reader: undo that, apply ``option``
            f = _to_rad(known) / _to_rad(file_unit or known) * _to_rad(option)
        return f, option, f"yaw/pitch/roll in {option} (forced by --angle-units)"
    if known is not None:
        return _to_rad(known), file_unit or known, (
            f"yaw/pitch/roll recorded in {file_unit or known} (stated by {stated_by})")
    a = np.abs(ypr[np.all(np.isfinite(ypr), axis=1)])
    if a.size == 0:
        return 1.0, "rad", "no yaw/pitch/roll values"
    amax = float(a.max())
    if amax > 2.0 * np.pi + 0.01:
        return RAD_PER_DEG, "deg", (
            f"yaw/pitch/roll in degrees: values reach {amax:.4g} (> 2 pi); "
            "override with --angle-units"
        )
    return 1.0, "rad", (
        f"yaw/pitch/roll in radians: all values within +/-{amax:.3g} (<= 2 pi); "
        "override with --angle-units"
    )


def quat_to_ypr(q_xyzw: np.ndarray) -> np.ndarray:
    """(N, 3) yaw, pitch, roll (rad, ZYX intrinsic) of (N, 4) quaternions x, y, z, w."""
    x, y, z, w = (q_xyzw[:, i] for i in range(4))
    yaw = np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    pitch = np.arcsin(np.clip(2.0 * (w * y - z * x), -1.0, 1.0))
    roll = np.arctan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    return np.column_stack([yaw, pitch, roll])


def pair_by_time(
    t_imu: np.ndarray, t_other: np.ndarray, values: np.ndarray, tol_s: float
) -> tuple[np.ndarray, int]:
    """For each IMU stamp, the ``values`` row of the nearest ``t_other`` within ``tol_s``.

    Returns (N, k) values (NaN where none is close enough) and the number paired.
    """
    order = np.argsort(t_other, kind="stable")
    to = t_other[order]
    vo = values[order]
    out = np.full((t_imu.shape[0], values.shape[1]), np.nan)
    if to.size == 0:
        return out, 0
    j = np.clip(np.searchsorted(to, t_imu), 1, max(to.size - 1, 1))
    j0 = np.clip(j - 1, 0, to.size - 1)
    j1 = np.clip(j, 0, to.size - 1)
    pick = np.where(np.abs(to[j0] - t_imu) <= np.abs(to[j1] - t_imu), j0, j1)
    close = np.abs(to[pick] - t_imu) <= tol_s
    out[close] = vo[pick[close]]
    return out, int(np.count_nonzero(close))


# ----------------------------------------------------------------------------- cleaning


def _order_and_dedupe(
    stamp_s: np.ndarray, skipped: dict[str, int], warnings: list[str], label: str
) -> np.ndarray:
    """Indices that sort the stream and drop NaN and exact duplicate stamps."""
    n = stamp_s.shape[0]
    finite = np.isfinite(stamp_s)
    if not finite.all():
        skipped["no_stamp"] = skipped.get("no_stamp", 0) + int(n - finite.sum())
    idx = np.flatnonzero(finite) if not finite.all() else np.arange(n)
    s = stamp_s[idx] if idx.size != n else stamp_s
    step = np.diff(s)
    back = int(np.count_nonzero(step < 0)) if s.size > 1 else 0
    if back:
        warnings.append(
            f"{label}: {back} stamps step back in time; the samples were sorted by time "
            "(none dropped)"
        )
        order = idx[np.argsort(s, kind="stable")]
        s = stamp_s[order]
        step = np.diff(s)
    else:
        order = idx
    dup = np.zeros(s.shape[0], dtype=bool)
    if s.size > 1:
        dup[1:] = step == 0
    ndup = int(dup.sum())
    if ndup:
        skipped["duplicate_stamp"] = skipped.get("duplicate_stamp", 0) + ndup
        return order[~dup]
    return order


_GLOSS = {
    "no_stamp": "no valid time stamp",
    "duplicate_stamp": "the same stamp as the previous record, the first kept",
    "no_position": "no valid position",
    "undecodable": "messages cut or corrupt",
    "unparsable_values": "cells that are not numbers, read as NaN",
}


def skipped_warning(label: str, skipped: dict[str, int]) -> str | None:
    """The one warning line of a stream's skipped records, with the count of each reason
    (``vnymr_checksum``: a raw sentence that failed its checksum), or None."""
    items = [(k, v) for k, v in skipped.items() if v]
    if not items:
        return None

    def gloss(k: str) -> str:
        if k in _GLOSS:
            return f" ({_GLOSS[k]})"
        head, _, why = k.partition("_")
        if head in ("vnymr", "nmea", "gga") and why:
            return f" (raw {'$VNYMR' if head == 'vnymr' else 'NMEA'} sentences: {why.replace('_', ' ')})"
        return ""

    return f"{label}: records skipped: " + ", ".join(f"{k} {v}{gloss(k)}" for k, v in items)


def _garbage_to_nan(a: np.ndarray, limit: float, name: str, counts: dict[str, int]) -> np.ndarray:
    """``a`` with values beyond +/-limit (garbage, e.g. uninitialised memory) set to NaN."""
    a = np.asarray(a, dtype=float)
    with np.errstate(invalid="ignore"):
        bad = np.abs(a) > limit  # NaN compares False
    if not bad.any():
        return a
    rows = np.any(bad, axis=1)
    counts[f"{name}_out_of_range"] = int(rows.sum())
    a = a.copy()
    a[bad] = np.nan
    return a


def build_imu(raw: RawImu, options: ImportOptions) -> tuple[ImuData, StreamInfo, list[str]]:
    """The SI :class:`ImuData` and its :class:`StreamInfo` from raw arrays."""
    inferences = list(raw.inferences)
    warnings = list(raw.warnings)
    skipped = dict(raw.skipped)
    label = f"{raw.source}{' ' + raw.topic if raw.topic else ''}"
    if raw.header_ns is not None or raw.receive_ns is not None:
        stamp, clock, reason = choose_clock(raw.header_ns, raw.receive_ns, options.clock)
    elif raw.file_stamp_s is not None:
        stamp, clock, reason = _file_clock(raw.file_stamp_s, raw.file_clock)
    else:
        raise FormatError(f"{label}: no time stamps found; pass --columns with stamp_s=INDEX")
    inferences.append(f"clock: {reason}")
    mag_f, mag_units, why = infer_mag_scale(raw.mag, options.mag_units, raw.mag_units,
                                            recorded=raw.mag_recorded_units,
                                            stated_by=raw.mag_units_source)
    if np.isfinite(raw.mag).any():
        inferences.append(why)
    mag = raw.mag * mag_f
    ypr = None
    if raw.ypr is not None and np.isfinite(raw.ypr).any():
        f, _, why = infer_angle_scale(raw.ypr, options.angle_units, raw.ypr_units,
                                      recorded=raw.ypr_recorded_units,
                                      stated_by=raw.ypr_units_source)
        inferences.append(why)
        ypr = raw.ypr * f
    counts: dict[str, int] = {}
    acc = _garbage_to_nan(raw.acc, 2000.0, "acc", counts)  # 200 g
    gyro = _garbage_to_nan(raw.gyro, 100.0, "gyro", counts)  # 5700 deg/s
    mag = _garbage_to_nan(mag, 1e-2, "mag", counts)  # 100 gauss
    if raw.valid is not None and not raw.valid.all():
        stamp = np.where(raw.valid, stamp, np.nan)
        skipped["no_stamp"] = skipped.get("no_stamp", 0) - int(np.count_nonzero(~raw.valid))
    keep = _order_and_dedupe(stamp, skipped, warnings, label)
    if skipped.get("no_stamp") == 0:
        del skipped["no_stamp"]
    line = skipped_warning(label, skipped)
    if line:
        warnings.append(line)
    if keep.size == 0 and stamp.size:
        raise FormatError(f"{label}: none of the {stamp.size} records has a valid time stamp; "
                          "check the stamp column or pass --columns with stamp_s=INDEX")
    identity = keep.size == stamp.size and (keep.size == 0 or (keep[0] == 0 and bool(np.all(np.diff(keep) == 1))))
    for name, arr in (("acc", acc), ("gyro", gyro), ("mag", mag)):
        kept = arr if identity else arr[keep]
        nan_rows = int(np.count_nonzero(~np.all(np.isfinite(kept), axis=1)))
        if 0 < nan_rows < keep.size:
            counts[f"{name}_nan"] = nan_rows
    if counts:
        warnings.append(
            f"{label}: samples kept with missing or out-of-range values set to NaN: "
            + ", ".join(f"{k} {v}" for k, v in sorted(counts.items()))
        )

    def pick(a: np.ndarray | None) -> np.ndarray | None:
        if a is None:
            return None
        return np.ascontiguousarray(a) if identity else np.ascontiguousarray(a[keep])

    imu = ImuData(
        stamp_s=np.ascontiguousarray(pick(stamp), dtype=np.float64),
        acc_b=pick(acc),
        gyro_b=pick(gyro),
        mag_b=pick(mag),
        ypr=pick(ypr),
        header_stamp_ns=pick(raw.header_ns),
        receive_stamp_ns=pick(raw.receive_ns),
    )
    info = _stream_info("imu", raw, imu.stamp_s, clock, reason, inferences, {**skipped, **counts},
                        mag_units=mag_units if np.isfinite(raw.mag).any() else None)
    return imu, info, warnings


def build_gps(raw: RawGps, options: ImportOptions) -> tuple[GpsData, StreamInfo, list[str]]:
    """The :class:`GpsData` (UTM recomputed from lat/lon) and its :class:`StreamInfo`."""
    inferences = list(raw.inferences)
    warnings = list(raw.warnings)
    skipped = dict(raw.skipped)
    label = f"{raw.source}{' ' + raw.topic if raw.topic else ''}"
    m = raw.lat_deg.shape[0]
    if raw.header_ns is not None or raw.receive_ns is not None:
        stamp, clock, reason = choose_clock(raw.header_ns, raw.receive_ns, options.clock)
    elif raw.file_stamp_s is not None:
        stamp, clock, reason = _file_clock(raw.file_stamp_s, raw.file_clock)
    elif raw.utc_s is not None:
        stamp, clock, reason = raw.utc_s, "gps_utc", "GPS UTC seconds of day (no other stamp)"
    else:
        raise FormatError(f"{label}: no time stamps found; pass --columns with stamp_s=INDEX")
    inferences.append(f"clock: {reason}")

    def opt(a: np.ndarray | None, fill: float, dtype: type = float) -> np.ndarray:
        return np.full(m, fill, dtype=dtype) if a is None else np.asarray(a, dtype=dtype)

    lat = np.asarray(raw.lat_deg, float).copy()
    lon = np.asarray(raw.lon_deg, float).copy()
    # the latitude: fix by fix where the raw sentence's N/S disagrees; the longitude: fix
    # by fix where some sentences disagree, all at once by the weighed evidence
    from ._lonsign import at_import, inference_lines, relative

    for arr, hemi, name, letters in (
        (lon, raw.lon_hemisphere, "longitude", "W/E"),
        (lat, raw.lat_hemisphere, "latitude", "S/N"),
    ):
        if hemi is None:
            continue
        wrong = (hemi != 0) & np.isfinite(arr) & (arr != 0) & (np.sign(arr) != hemi)
        right = (hemi != 0) & np.isfinite(arr) & (arr != 0) & (np.sign(arr) == hemi)
        nw = int(wrong.sum())
        if nw and (name == "latitude" or right.any()):
            arr[wrong] = -arr[wrong]
            warnings.append(
                f"{label}: {nw} fixes had a {name} whose sign disagrees with the raw "
                f"sentence's {letters} hemisphere; the sign was corrected"
            )
            inferences.append(f"{name} sign corrected from the raw sentence on {nw} fixes")
    lon, lon_dec, _ = at_import(lat, lon, lon_hemisphere=raw.lon_hemisphere, utm_e=raw.utm_e_m,
                                utm_n=raw.utm_n_m, zone=raw.utm_zone_stated,
                                band=raw.utm_band_stated, option=options.lon_sign)
    lon_evidence = relative(lon_dec)
    inferences.extend(inference_lines(lon_evidence))
    if lon_dec.reason and lon_dec.status != "kept":
        warnings.append(f"{label}: {lon_dec.reason}")
    nofix = ~(np.isfinite(lat) & np.isfinite(lon)) | ((lat == 0) & (lon == 0))
    nofix |= (np.abs(lat) > 90) | (np.abs(lon) > 180)
    if raw.merged is not None:
        nofix &= ~raw.merged  # folded into another record: not a skipped one
    if nofix.any():
        skipped["no_position"] = skipped.get("no_position", 0) + int(nofix.sum())
    good = np.flatnonzero(~nofix if raw.merged is None else ~nofix & ~raw.merged)
    keep = good[_order_and_dedupe(stamp[good], skipped, warnings, label)]
    if keep.size == 0 and good.size:
        raise FormatError(f"{label}: none of the {good.size} fixes has a valid time stamp; "
                          "check the stamp column or pass --columns with stamp_s=INDEX")
    line = skipped_warning(label, skipped)
    if line:
        warnings.append(line)
    lat, lon = lat[keep], lon[keep]
    e, n, zone, band = latlon_to_utm(lat, lon)
    if raw.utm_e_m is not None and raw.utm_n_m is not None and keep.size:
        from ._lonsign import utm_fields_evidence

        re_, rn = np.asarray(raw.utm_e_m, float)[keep], np.asarray(raw.utm_n_m, float)[keep]
        ev, dmed = utm_fields_evidence(lat, lon, re_, rn)
        if dmed is not None and dmed > 10.0 and not ev:
            warnings.append(
                f"{label}: the recorded UTM fields disagree with latitude/longitude by "
                f"{dmed:.3g} m (median); UTM recomputed from latitude/longitude"
            )
        elif dmed is not None and dmed <= 10.0:
            inferences.append(
                f"recorded UTM fields agree with latitude/longitude ({dmed:.2g} m median); "
                "UTM recomputed from latitude/longitude"
            )

    def pick(a: np.ndarray | None) -> np.ndarray | None:
        return None if a is None else np.ascontiguousarray(a[keep])

    gps = GpsData(
        stamp_s=np.ascontiguousarray(stamp[keep], dtype=np.float64),
        lat_deg=lat,
        lon_deg=lon,
        alt_m=opt(raw.alt_m, np.nan)[keep],
        utm_e_m=e,
        utm_n_m=n,
        utm_zone=int(zone),
        utm_band=band,
        fix_quality=opt(raw.fix_quality, -1, np.int16)[keep],
        hdop=opt(raw.hdop, np.nan)[keep],
        num_sats=opt(raw.num_sats, -1, np.int16)[keep],
        speed_mps=opt(raw.speed_mps, np.nan)[keep],
        course_rad=opt(raw.course_rad, np.nan)[keep],
        header_stamp_ns=pick(raw.header_ns),
        receive_stamp_ns=pick(raw.receive_ns),
    )
    info = replace(_stream_info("gps", raw, gps.stamp_s, clock, reason, inferences, skipped),
                   lon_evidence=lon_evidence)
    return gps, info, warnings


def _timing(stamp_s: np.ndarray) -> dict:
    """The :class:`StreamInfo` fields measured on the stamps: count, rate, duration, gaps."""
    n = int(stamp_s.shape[0])
    return {"count": n, "rate_hz": estimate_rate(stamp_s),
            "duration_s": float(stamp_s[-1] - stamp_s[0]) if n else 0.0,
            "gaps": find_gaps(stamp_s)}


def _stream_info(kind: str, raw: RawImu | RawGps, stamp_s: np.ndarray, clock: str, reason: str,
                 inferences: list[str], skipped: dict[str, int], mag_units: str | None = None
                 ) -> StreamInfo:
    return StreamInfo(kind=kind, source=raw.source, topic=raw.topic, msgtype=raw.msgtype,
                      **_timing(stamp_s), clock=clock, clock_reason=reason,
                      mag_units=mag_units, inferences=tuple(inferences), skipped=skipped)


def _same_source(a: StreamInfo, b: StreamInfo) -> bool:
    return a.kind == b.kind and a.topic == b.topic and a.msgtype == b.msgtype


def _concat(a, b):
    """Two ImuData/GpsData of one stream, b strictly after a, as one."""
    from dataclasses import fields, replace

    vals = {}
    for f in fields(a):
        va, vb = getattr(a, f.name), getattr(b, f.name)
        if isinstance(va, np.ndarray) and isinstance(vb, np.ndarray):
            vals[f.name] = np.concatenate([va, vb])
        elif isinstance(va, np.ndarray) or isinstance(vb, np.ndarray):
            vals[f.name] = None  # present in one piece only
    if "utm_zone" in vals or hasattr(a, "utm_zone"):
        lat, lon = vals["lat_deg"], vals["lon_deg"]
        e, n, zone, band = latlon_to_utm(lat, lon)
        vals.update(utm_e_m=e, utm_n_m=n, utm_zone=int(zone), utm_band=band)
    return replace(a, **vals)


def concat_streams(a: Recording, b: Recording) -> Recording | None:
    """``a`` and ``b`` joined when they are consecutive pieces of the same streams.

    Every stream of ``b`` must continue a stream of ``a`` (same kind, topic and type) and
    start after it ends; otherwise None (the recordings are not pieces of one).
    """
    from dataclasses import replace

    if not b.streams or not a.streams:
        return None
    pairs = []
    for sb in b.streams:
        sa = next((s for s in a.streams if _same_source(s, sb)), None)
        data_a = a.imu if sb.kind == "imu" else a.gps
        data_b = b.imu if sb.kind == "imu" else b.gps
        if sa is None or data_a is None or data_b is None or not len(data_a) or not len(data_b):
            return None
        if data_b.stamp_s[0] <= data_a.stamp_s[-1]:
            return None
        pairs.append((sa, sb, data_a, data_b))
    imu, gps = a.imu, a.gps
    streams = list(a.streams)
    for sa, sb, da, db in pairs:
        joined = _concat(da, db)
        if sb.kind == "imu":
            imu = joined
        else:
            gps = joined
        skipped = dict(sa.skipped)
        for k, v in sb.skipped.items():
            skipped[k] = skipped.get(k, 0) + v
        info = replace(
            sa,
            source=f"{sa.source} + {sb.source}",
            **_timing(joined.stamp_s),
            skipped=skipped,
            inferences=sa.inferences + (f"joined with the next piece {sb.source}",),
        )
        streams[streams.index(sa)] = info
    return Recording(imu=imu, gps=gps, streams=tuple(streams),
                     warnings=a.warnings + b.warnings, sources=a.sources + b.sources,
                     topics=a.topics + b.topics)
