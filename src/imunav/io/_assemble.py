"""From named columns (bag fields or CSV columns) to :class:`RawImu` / :class:`RawGps`.

Bags and CSV files both end up as "role -> column" (roles from :mod:`._names`:
``acc_x``, ``mag_y``, ``quat_w``, ``lat``, ``stamp_sec``, ...) plus the raw ``$VNYMR``
/ ``$GPGGA`` strings when the file carries them. The raw strings fill what the parsed
fields lack (absent or all zero) and check what they have, with the drivers' parsers in
:mod:`imunav.protocol`.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ._streams import RawGps, RawImu, ns_to_seconds, quat_to_ypr

__all__ = ["imu_from_columns", "gps_from_columns", "column_stamp", "parse_gga_lines",
           "rmc_of_gga"]


def _stack(cols: dict[str, np.ndarray], prefix: str, n: int, axes: str = "xyz") -> np.ndarray | None:
    keys = [f"{prefix}_{a}" for a in axes]
    if not any(k in cols for k in keys):
        return None
    out = np.full((n, len(axes)), np.nan)
    for j, k in enumerate(keys):
        if k in cols:
            out[:, j] = np.asarray(cols[k], dtype=float)
    return out


def _absent(a: np.ndarray | None) -> bool:
    """No value at all: None, all NaN or all zero (an unfilled message field)."""
    if a is None:
        return True
    head = a[:4096]
    if np.any(np.isfinite(head) & (head != 0)):
        return False
    return not np.any(np.isfinite(a) & (a != 0))


def column_stamp(cols: dict[str, np.ndarray]) -> tuple[np.ndarray | None, str]:
    """(stamp ns as int64 or None, how) from stamp roles: split sec/nsec, ns, or float s."""
    if "stamp_sec" in cols and "stamp_nsec" in cols:
        sec = np.asarray(cols["stamp_sec"], dtype=np.float64)
        nsec = np.asarray(cols["stamp_nsec"], dtype=np.float64)
        ok = np.isfinite(sec) & np.isfinite(nsec)
        ns = np.where(ok, sec, 0).astype(np.int64) * 1_000_000_000 + np.where(ok, nsec, 0).astype(np.int64)
        return _nat(ns, ok), "seconds + nanoseconds fields"
    for role, f in (("stamp_ns", 1), ("stamp_us", 1_000), ("stamp_ms", 1_000_000)):
        if role in cols:
            if np.asarray(cols[role]).dtype.kind in "iu":  # integers: exact
                return np.asarray(cols[role], dtype=np.int64) * f, role
            v = np.asarray(cols[role], dtype=np.float64)
            ok = np.isfinite(v)
            return _nat((np.where(ok, v, 0) * f).astype(np.int64), ok), role
    if "stamp_s" in cols:
        from ._streams import stamp_scale

        if np.asarray(cols["stamp_s"]).dtype.kind in "iu":  # integers: exact
            iv = np.asarray(cols["stamp_s"], dtype=np.int64)
            f, unit = stamp_scale(iv.astype(np.float64))
            return iv * round(f * 1e9), f"integer {unit}"
        v = np.asarray(cols["stamp_s"], dtype=np.float64)
        ok = np.isfinite(v)
        f, unit = stamp_scale(v)
        if f != 1.0:  # ms / us / ns in a 'stamp' or 'timestamp' field
            ns = np.round(np.where(ok, v, 0) * (f * 1e9)).astype(np.int64)
            return _nat(ns, ok), f"float {unit} (from the magnitude)"
        whole = np.floor(np.where(ok, v, 0))
        ns = whole.astype(np.int64) * 1_000_000_000 + np.round((np.where(ok, v, 0) - whole) * 1e9).astype(np.int64)
        return _nat(ns, ok), "float seconds"
    if "stamp_sec" in cols:  # seconds without a nanoseconds field: may carry a fraction
        return column_stamp({"stamp_s": cols["stamp_sec"]})
    return None, ""


_NAT = np.iinfo(np.int64).min


def _nat(ns: np.ndarray, ok: np.ndarray) -> np.ndarray:
    ns = ns.copy()
    ns[~ok] = _NAT
    return ns


def ns_to_s(ns: np.ndarray) -> np.ndarray:
    s = ns_to_seconds(ns)
    s[ns == _NAT] = np.nan
    return s


def imu_from_columns(
    cols: dict[str, np.ndarray],
    n: int,
    *,
    source: str,
    topic: str | None,
    msgtype: str | None,
    vnymr: Sequence[str] | None = None,
    on_error: str = "skip",
) -> RawImu:
    """A :class:`RawImu` from role columns, completed from raw ``$VNYMR`` lines."""
    inferences: list[str] = []
    skipped: dict[str, int] = {}
    acc = _stack(cols, "acc", n)
    gyro = _stack(cols, "gyro", n)
    mag = _stack(cols, "mag", n)
    quat = _stack(cols, "quat", n, "xyzw")
    ypr = None
    ypr_units = ypr_recorded = None
    ypr_source = "the format"
    if any(k in cols for k in ("yaw", "pitch", "roll")):
        ypr = np.column_stack(
            [np.asarray(cols[k], float) if k in cols else np.full(n, np.nan) for k in ("yaw", "pitch", "roll")]
        )
    elif quat is not None and not _absent(quat):
        with np.errstate(over="ignore", invalid="ignore"):  # garbage values: inf, not 1
            norm = np.linalg.norm(quat, axis=1)
        if np.nanmedian(np.abs(norm - 1.0)) < 1e-3:
            ypr = quat_to_ypr(quat)
            ypr_units = "rad"
            ypr_source = "the quaternion conversion"
            inferences.append("yaw/pitch/roll from the orientation quaternion (ZYX)")
    mag_units = None
    valid = None
    if vnymr is not None:
        need = [name for name, a in (("acc", acc), ("gyro", gyro), ("mag", mag), ("ypr", ypr)) if _absent(a)]
        from ..protocol import vn100

        if need:
            blk = vn100.parse_vnymr_block(list(vnymr), on_error=on_error, source=source)
            for reason, c in blk.bad.items():
                skipped[f"vnymr_{reason}"] = c
            vals = {"acc": blk.acc, "gyro": blk.gyro, "mag": blk.mag, "ypr": blk.ypr}
            if "acc" in need:
                acc = vals["acc"]
            if "gyro" in need:
                gyro = vals["gyro"]
            if "mag" in need:
                mag = vals["mag"]
                mag_units = "tesla"  # the parser's unit; the line carries gauss
            if "ypr" in need:
                ypr = vals["ypr"]
                ypr_units, ypr_recorded = "rad", "deg"  # the parser's unit; the line's
                ypr_source = "the raw $VNYMR strings"
            inferences.append(
                f"{', '.join(need)} parsed from the raw $VNYMR strings ({blk.n_ok} of {n} valid)"
            )
            if {"acc", "gyro", "mag"} <= set(need):
                valid = blk.ok  # the raw line was all there was
        elif ypr is not None and ypr_units == "rad" and n:
            # the quaternion's convention is the driver's: check it against the raw line
            k = min(n, 50)
            ref = np.full((k, 3), np.nan)
            for i, line in enumerate(vnymr[:k]):  # a few lines: the single-line parser
                try:
                    ref[i] = vn100.parse_vnymr(line, source=source).ypr
                except Exception:  # a bad line is simply not used for the check
                    continue
            good = np.all(np.isfinite(ref), axis=1)
            if good.any():
                d = np.angle(np.exp(1j * (ypr[:k][good] - ref[good])))
                err = float(np.degrees(np.max(np.abs(d))))
                if err > 0.5:
                    blk = vn100.parse_vnymr_block(list(vnymr), on_error=on_error, source=source)
                    ypr = blk.ypr
                    ypr_recorded, ypr_source = "deg", "the raw $VNYMR strings"
                    inferences.remove("yaw/pitch/roll from the orientation quaternion (ZYX)")
                    inferences.append(
                        f"yaw/pitch/roll from the raw $VNYMR strings (the orientation "
                        f"quaternion differs by up to {err:.3g} deg)"
                    )
                else:
                    inferences.append(
                        f"the quaternion's yaw/pitch/roll agree with $VNYMR within {err:.2g} deg"
                    )
    nan3 = np.full((n, 3), np.nan)
    return RawImu(
        source=source,
        topic=topic,
        msgtype=msgtype,
        acc=acc if acc is not None else nan3,
        gyro=gyro if gyro is not None else nan3.copy(),
        mag=mag if mag is not None else nan3.copy(),
        ypr=ypr,
        ypr_units=ypr_units,
        ypr_recorded_units=ypr_recorded,
        ypr_units_source=ypr_source,
        mag_units=mag_units,
        mag_recorded_units="gauss" if mag_units else None,
        mag_units_source="the raw $VNYMR strings" if mag_units else "the format",
        valid=valid,
        inferences=inferences,
        skipped=skipped,
    )


def parse_gga_lines(lines: Sequence[str]) -> dict[str, np.ndarray] | None:
    """GGA fields of each line (NaN where bad) with the nmea parser, or None if absent."""
    try:
        from ..protocol import nmea
    except ImportError:  # pragma: no cover - the drivers' module is part of the package
        return None
    if not hasattr(nmea, "parse_nmea_block"):
        return None
    n = len(lines)
    blk = nmea.parse_nmea_block(list(lines), allow_no_checksum=True)
    out = {k: np.full(n, np.nan) for k in ("lat", "lon", "alt", "hdop", "fix_quality", "num_sats",
                                            "utc_s", "speed", "course")}
    merged = np.zeros(n, dtype=bool)
    ri = np.asarray(blk.rmc_index, dtype=np.int64)
    idx = np.asarray(blk.gga_index, dtype=np.int64)
    if ri.size:  # RMC: speed, course, and the position when a line has no GGA
        out["speed"][ri] = blk.rmc_speed_mps
        out["course"][ri] = blk.rmc_course_rad
        out["lat"][ri] = blk.rmc_lat_deg
        out["lon"][ri] = blk.rmc_lon_deg
        out["utc_s"][ri] = blk.rmc_utc_s
    if idx.size:
        out["lat"][idx] = blk.gga_lat_deg
        out["lon"][idx] = blk.gga_lon_deg
        out["alt"][idx] = blk.gga_alt_m
        out["hdop"][idx] = blk.gga_hdop
        out["fix_quality"][idx] = blk.gga_fix_quality
        out["num_sats"][idx] = blk.gga_num_sats
        out["utc_s"][idx] = blk.gga_utc_s
    if ri.size and idx.size:
        # one fix per second: the RMC of a GGA's UTC second goes into that GGA's record
        k = rmc_of_gga(blk.gga_utc_s, blk.rmc_utc_s)
        has = k >= 0
        out["speed"][idx[has]] = blk.rmc_speed_mps[k[has]]
        out["course"][idx[has]] = blk.rmc_course_rad[k[has]]
        merged[ri[k[has]]] = True
    out["merged"] = merged
    out["bad"] = blk.bad  # type: ignore[assignment]
    return out


def rmc_of_gga(gga_utc_s: np.ndarray, rmc_utc_s: np.ndarray) -> np.ndarray:
    """For each GGA, the index of the RMC with the same UTC time of day (-1: none).

    A receiver sends a GGA and an RMC per fix, with the same time: they are one record
    (position from GGA; speed, course and the date from RMC). The last RMC of a time wins.
    """
    g = np.asarray(gga_utc_s, dtype=float)
    r = np.asarray(rmc_utc_s, dtype=float)
    out = np.full(g.shape, -1, dtype=np.int64)
    if not (g.size and r.size):
        return out
    order = np.argsort(r, kind="stable")
    rs = r[order]
    j = np.clip(np.searchsorted(rs, g, side="right") - 1, 0, rs.size - 1)
    hit = rs[j] == g  # NaN never equals
    out[hit] = order[j[hit]]
    return out


def gps_from_columns(
    cols: dict[str, np.ndarray],
    n: int,
    *,
    source: str,
    topic: str | None,
    msgtype: str | None,
    gga: Sequence[str] | None = None,
) -> RawGps:
    """A :class:`RawGps` from role columns, completed and checked with raw GGA lines."""
    inferences: list[str] = []
    skipped: dict[str, int] = {}

    def get(role: str) -> np.ndarray | None:
        if role not in cols:
            return None
        a = np.asarray(cols[role], dtype=float)
        return a if np.isfinite(a).any() else None  # an empty column is an absent one

    lat, lon = get("lat"), get("lon")
    alt, hdop, fixq, nsat = get("alt"), get("hdop"), get("fix_quality"), get("num_sats")
    lat_h = lon_h = utc = merged = None
    speed, course = get("speed"), get("course_deg")  # m/s; degrees (the NMEA convention)
    if course is not None:
        course = np.radians(course)
    if gga is not None:
        g = parse_gga_lines(gga)
        if g is not None:
            for reason, c in dict(g.pop("bad")).items():  # type: ignore[call-overload]
                skipped[f"gga_{reason}"] = int(c)
            merged = g.pop("merged")
            if merged.any():
                inferences.append(f"{int(merged.sum())} RMC sentences merged into the GGA of "
                                  "the same UTC second (speed, course)")
            if _absent(lat) or _absent(lon):
                lat, lon = g["lat"], g["lon"]
                inferences.append("latitude/longitude parsed from the raw GGA strings")
            else:
                ok = np.isfinite(g["lon"])
                lon_h = np.where(ok, np.sign(np.nan_to_num(g["lon"])), 0).astype(np.int8)
                lat_h = np.where(np.isfinite(g["lat"]), np.sign(np.nan_to_num(g["lat"])), 0).astype(np.int8)
            if alt is None:
                alt = g["alt"]
            if hdop is None:
                hdop = g["hdop"]
            if fixq is None:
                fixq = g["fix_quality"]
            if nsat is None:
                nsat = g["num_sats"]
            if speed is None and np.isfinite(g["speed"]).any():
                speed = g["speed"]
            if course is None and np.isfinite(g["course"]).any():
                course = g["course"]
            utc = g["utc_s"]
    if lat is None or lon is None:
        lat = np.full(n, np.nan)
        lon = np.full(n, np.nan)
    return RawGps(
        source=source,
        topic=topic,
        msgtype=msgtype,
        lat_deg=lat,
        lon_deg=lon,
        alt_m=alt,
        hdop=hdop,
        fix_quality=None if fixq is None else np.nan_to_num(fixq, nan=-1).astype(np.int16),
        num_sats=None if nsat is None else np.nan_to_num(nsat, nan=-1).astype(np.int16),
        speed_mps=speed,
        course_rad=course,
        utm_e_m=get("utm_e"),
        utm_n_m=get("utm_n"),
        utm_zone_stated=get("utm_zone"),
        lon_hemisphere=lon_h,
        lat_hemisphere=lat_h,
        utc_s=utc,
        merged=merged if merged is not None and merged.any() else None,
        inferences=inferences,
        skipped=skipped,
    )
