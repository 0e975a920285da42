"""Which field or column is which: names as drivers and CSV exports spell them.

Works on plain lists of names (CSV header cells, dotted message field paths), any
capitalisation, with ``.``, ``/``, ``_`` or ``:`` as separators and the prefixes that
``rostopic echo -p`` (``field.``, ``%time``) and rosbag-to-CSV tools add. Pure functions.
"""

from __future__ import annotations

import re
from collections.abc import Sequence

__all__ = ["normalise", "unit_hint", "match_imu", "match_gps", "match_stamp", "COLUMN_ROLES"]

COLUMN_ROLES = (
    "stamp_s", "stamp_ns", "stamp_us", "stamp_ms", "stamp_sec", "stamp_nsec",
    "acc_x", "acc_y", "acc_z", "gyro_x", "gyro_y", "gyro_z", "mag_x", "mag_y", "mag_z",
    "yaw", "pitch", "roll", "quat_x", "quat_y", "quat_z", "quat_w", "vnymr",
    "lat", "lon", "alt", "hdop", "fix_quality", "num_sats", "utm_e", "utm_n", "gga",
    "speed", "course_deg", "utm_zone", "utm_band",
)
"""Roles a ``--columns`` spec may name (``role=index``)."""

_EXCLUDE = re.compile(r"covariance|corr|calib|_cal(_|$)|bias|comp(ensated)?(_|$)|std|var(_|$)")


def normalise(name: str) -> str:
    """Lower case, separators to '_', no 'field.' / '%' prefix, no unit suffix or '(unit)'."""
    n = re.sub(r"\s*[\(\[][^\)\]]*[\)\]]\s*$", "", name.strip().strip('"')).lower()
    n = n.lstrip("%")
    n = re.sub(r"[./:\-\s\[\]]+", "_", n).strip("_")
    if n.startswith("field_"):
        n = n[6:]
    return _UNIT_SUFFIX.sub("", n)


_UNIT_SUFFIX = re.compile(r"_(mps2|m_s2|ms2|radps|rad_s|dps|deg_s|gauss|tesla|ut|nt|mg|deg|rad|m)$")


def unit_hint(name: str) -> str | None:
    """The unit a column name states: 'gauss', 'tesla', 'microtesla', 'deg', 'rad' or None."""
    n = name.strip().lower()
    for suffix, unit in (("_gauss", "gauss"), ("_tesla", "tesla"), ("_ut", "microtesla"),
                         ("_nt", "nanotesla"), ("_deg", "deg"), ("_rad", "rad")):
        if n.endswith(suffix):
            return unit
    return None


def _axis_role(n: str) -> tuple[str, str] | None:
    m = re.match(r"^(.*?)_?([xyzw])$", n)
    if not m:
        return None
    base, axis = m.group(1), m.group(2)
    if _EXCLUDE.search(base):
        return None
    if axis == "w" or "orientation" in base or "quat" in base:
        if "orientation" in base or "quat" in base:
            return "quat", axis
        return None
    if ("angular_velocity" in base or "angularvelocity" in base or "gyr" in base or "angular_rate" in base
            or "angularrate" in base or base.endswith(("ang_vel", "angvel", "omega"))
            or base in ("w", "g")):
        return "gyro", axis
    if ("magnetic_field" in base or "magneticfield" in base or re.search(r"(^|_)mag", base)
            or base == "m"):
        return "mag", axis
    if ("linear_acceleration" in base or "linearacceleration" in base
            or re.search(r"(^|_)acc", base) or base == "a"):
        return "acc", axis
    return None


def match_imu(names: Sequence[str]) -> dict[str, int]:
    """role -> index of the IMU roles found among ``names`` (first, shortest name wins)."""
    found: dict[str, tuple[int, int]] = {}

    def put(role: str, i: int, n: str) -> None:
        depth = n.count("_")
        if role not in found or depth < found[role][1]:
            found[role] = (i, depth)

    for i, raw in enumerate(names):
        n = normalise(raw)
        ar = _axis_role(n)
        if ar:
            put(f"{ar[0]}_{ar[1]}", i, n)
            continue
        for ang in ("yaw", "pitch", "roll"):
            if re.search(rf"(^|_){ang}(_deg|_rad)?$", n) and not _EXCLUDE.search(n):
                put(ang, i, n)
    out = {k: v[0] for k, v in found.items()}
    out.update(match_stamp(names))
    return out


def match_stamp(names: Sequence[str]) -> dict[str, int]:
    """Stamp roles: stamp_s (float seconds), stamp_ns, or split stamp_sec + stamp_nsec."""
    out: dict[str, tuple[int, int]] = {}
    for i, raw in enumerate(names):
        n = normalise(raw)
        nested = bool(re.match(r"^(imu|mag|magnetic|mag_field|magfield|gps|raw)_", n))
        rank = 1 if nested else 0
        role = None
        if n in ("time", "%time") and raw.strip().startswith("%"):
            role = "stamp_ns"
        elif (re.search(r"(^|_)(header_?)?(stamp|time)_?(sec|secs)$", n) and not n.endswith("timesec")
              or n in ("sec", "secs")):
            role = "stamp_sec"
        elif (re.search(r"(^|_)(header_?)?(stamp|time)_?(nsec|nsecs|nanosec)$", n)
              or n in ("nsec", "nsecs", "nanosec")):
            role = "stamp_nsec"
        elif re.search(r"header_stamp$", n) and raw.strip().lower().startswith("field."):
            role = "stamp_ns"
        elif n in ("stamp", "header_stamp", "timestamp", "time", "t", "stamp_s", "time_s",
                   "unix_time", "epoch", "timestamp_s") or re.search(r"(^|_)header_stamp$", n):
            role = "stamp_s"
        elif n in ("stamp_ns", "time_ns", "timestamp_ns"):
            role = "stamp_ns"
        elif n in ("stamp_us", "time_us", "timestamp_us"):
            role = "stamp_us"
        elif n in ("stamp_ms", "time_ms", "timestamp_ms"):
            role = "stamp_ms"
        if role and (role not in out or rank < out[role][1]):
            out[role] = (i, rank)
    return {k: v[0] for k, v in out.items()}


_GPS_PATTERNS: tuple[tuple[str, str], ...] = (
    ("lat", r"(^|_)(lat|latitude)(_deg)?$"),
    ("lon", r"(^|_)(lon|lng|long|longitude)(_deg)?$"),
    ("alt", r"(^|_)(alt|altitude|height)(_m)?$"),
    ("hdop", r"(^|_)hdop$"),
    ("fix_quality", r"(^|_)(fix_quality|quality|fix|status_status|gps_qual)$"),
    ("num_sats", r"(^|_)(num_sats|satellites|sats|num_satellites|numsv)$"),
    ("utm_e", r"(^|_)(utm_easting|easting|utm_e)(_m)?$"),
    ("utm_n", r"(^|_)(utm_northing|northing|utm_n)(_m)?$"),
    ("speed", r"(^|_)(speed|ground_speed|speed_over_ground|sog)$"),
    ("course_deg", r"(^|_)(course|course_over_ground|cog|track)$"),
    ("utm_zone", r"(^|_)(utm_)?zone(_number)?$"),
    ("utm_band", r"(^|_)(utm_)?(letter|band|zone_letter)$"),
)


def match_gps(names: Sequence[str]) -> dict[str, int]:
    """role -> index of the GPS roles found among ``names``."""
    out: dict[str, int] = {}
    for i, raw in enumerate(names):
        n = normalise(raw)
        for role, pat in _GPS_PATTERNS:
            if role not in out and re.search(pat, n):
                out[role] = i
                break
    out.update(match_stamp(names))
    return out
