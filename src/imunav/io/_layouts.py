"""Message definitions for bags that do not embed them (older ROS 2 sqlite3 bags).

Two sources: a folder of ``.msg`` files (``ImportOptions.msg_dir``), and the layouts lab
drivers commonly use. A guessed layout is accepted only if it decodes every byte of
every payload of the topic (:func:`imunav.io._bulk.decode_bulk` checks the end of each).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import FormatError
from ._bulk import BulkUnsupported, LayoutMismatch, Payloads, decode_bulk

__all__ = ["COMMON_LAYOUTS", "types_from_dir", "guess_layout", "infer_gps_layout"]

COMMON_LAYOUTS: tuple[tuple[str, str], ...] = (
    (
        "VN-100 driver message: header, nested sensor_msgs/Imu, nested "
        "sensor_msgs/MagneticField, raw string",
        "std_msgs/Header header\nsensor_msgs/Imu imu\nsensor_msgs/MagneticField mag_field\n"
        "string raw\n",
    ),
    (
        "GPS driver message: header, latitude, longitude, altitude, UTM, zone, letter, "
        "hdop, raw GPGGA",
        "std_msgs/Header header\nfloat64 latitude\nfloat64 longitude\nfloat64 altitude\n"
        "float64 utm_easting\nfloat64 utm_northing\nuint8 zone\nstring letter\nfloat64 hdop\n"
        "string gpgga_read\n",
    ),
    (
        "GPS driver message: header, latitude, longitude, altitude, UTM, zone, letter",
        "std_msgs/Header header\nfloat64 latitude\nfloat64 longitude\nfloat64 altitude\n"
        "float64 utm_easting\nfloat64 utm_northing\nuint8 zone\nstring letter\n",
    ),
    (
        "GPS driver message: header, latitude, longitude, altitude, UTM, zone, letter, raw "
        "GPGGA",
        "std_msgs/Header header\nfloat64 latitude\nfloat64 longitude\nfloat64 altitude\n"
        "float64 utm_easting\nfloat64 utm_northing\nuint8 zone\nstring letter\n"
        "string gpgga_read\n",
    ),
    ("sensor_msgs/Imu", "std_msgs/Header header\ngeometry_msgs/Quaternion orientation\n"
     "float64[9] orientation_covariance\ngeometry_msgs/Vector3 angular_velocity\n"
     "float64[9] angular_velocity_covariance\ngeometry_msgs/Vector3 linear_acceleration\n"
     "float64[9] linear_acceleration_covariance\n"),
    ("sensor_msgs/MagneticField", "std_msgs/Header header\ngeometry_msgs/Vector3 magnetic_field\n"
     "float64[9] magnetic_field_covariance\n"),
)


def _store(is2: bool):
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_HUMBLE if is2 else Stores.ROS1_NOETIC)


def types_from_dir(msg_dir: Path, msgtypes: list[str]) -> dict:
    """Type definitions for ``msgtypes`` from the ``.msg`` files under ``msg_dir``.

    A file ``Name.msg`` defines every wanted type whose last component is ``Name``
    (``pkg/msg/Name``); the other files are registered under their folder's package.
    """
    from rosbags.typesys import get_types_from_msg

    if not msg_dir.is_dir():
        raise FormatError(f"--msg-dir {msg_dir}: not a folder of .msg files")
    files = sorted(msg_dir.rglob("*.msg"))
    if not files:
        raise FormatError(f"--msg-dir {msg_dir}: no .msg files in it")
    typs: dict = {}
    for f in files:
        text = f.read_text(encoding="utf-8", errors="replace")
        names = [t for t in msgtypes if t.rsplit("/", 1)[-1] == f.stem]
        if not names:
            pkg = f.parent.parent.name if f.parent.name == "msg" else f.parent.name
            names = [f"{pkg}/msg/{f.stem}"]
        for name in names:
            try:
                typs.update(get_types_from_msg(text, name))
            except Exception as err:
                raise FormatError(f"{f}: not a valid .msg definition ({err})") from err
    return typs


def guess_layout(pay: Payloads, msgtype: str, is2: bool) -> tuple[dict, str] | None:
    """(fielddefs, sentence) of the first common layout that decodes every payload."""
    from rosbags.typesys import get_types_from_msg

    if len(pay) == 0:
        return None
    for label, text in COMMON_LAYOUTS:
        store = _store(is2)
        try:
            store.register(get_types_from_msg(text, msgtype))
        except Exception:  # a name clash with a standard type; try the next layout
            continue
        try:
            decode_bulk(pay, store.fielddefs, msgtype, is2, want=lambda _p: False)
        except (LayoutMismatch, BulkUnsupported):
            continue
        return store.fielddefs, (
            f"no definition of {msgtype} in the bag: the layout '{label}' decodes every byte "
            f"of all {len(pay)} messages and was used (pass --msg-dir to give the real one)"
        )
    return None


# ------------------------------------------------------------ GPS types without a layout

_PRINTABLE = np.zeros(256, dtype=bool)
_PRINTABLE[32:127] = True
_PRINTABLE[[9, 10, 13]] = True


def _align(p: int, a: int, cdr: bool) -> int:
    """``p`` moved to CDR alignment ``a`` (relative to the end of the encapsulation header)."""
    return p if not cdr else p + (-(p - 4)) % a


def _string_at(b: bytes, arr: np.ndarray, p: int, cdr: bool) -> int | None:
    """The end of a plausible non-empty string (length prefix, printable text, CDR's NUL)
    at ``p``, or None."""
    q = _align(p, 4, cdr)
    if q + 4 > len(b):
        return None
    n = int.from_bytes(b[q:q + 4], "little")
    body = n - 1 if cdr else n
    if n < 1 or body < (0 if cdr else 1) or q + 4 + n > len(b):
        return None
    if not _PRINTABLE[arr[q + 4:q + 4 + body]].all() or (cdr and b[q + 4 + body] != 0):
        return None
    return q + 4 + n


def _step(b: bytes, arr: np.ndarray, p: int, typ: str, cdr: bool) -> int | None:
    """The end of a field of ``typ`` at ``p`` in one payload, or None where it cannot be."""
    if typ == "string":
        e = _string_at(b, arr, p, cdr)
        if e is None and not cdr and p + 4 <= len(b) and not any(b[p:p + 4]):
            e = p + 4  # ROS 1's empty string
        elif e is None and cdr:
            q = _align(p, 4, cdr)
            if q + 5 <= len(b) and b[q:q + 5] == b"\x01\x00\x00\x00\x00" and not any(b[p:q]):
                e = q + 5  # CDR's empty string: length 1, the NUL
        return e
    size = {"float64": 8, "int32": 4, "uint8": 1}[typ]
    q = _align(p, size, cdr)
    if q + size > len(b) or (cdr and any(b[p:q])):  # CDR padding is zero
        return None
    if typ == "float64":
        v = abs(float(np.frombuffer(b, "<f8", 1, q)[0]))
        if not (v == 0.0 or 1e-30 < v < 1e30):
            return None  # small integers or text read as a double: not a double
    return q + size


def _tokens(bs: list[bytes], starts: tuple[int, ...], cdr: bool, limit: int = 4000):
    """Field sequences (each 'float64' | 'string' | 'int32' | 'uint8') that consume every
    payload of ``bs`` from its ``starts`` exactly, walked in lockstep (a field must fit in
    each: payloads of different lengths pin the strings down), most likely first (strings
    where a plausible length prefix and printable text are, then doubles, then integers);
    at most ``limit`` steps tried."""
    arrs = [np.frombuffer(b, np.uint8) for b in bs]
    ends = tuple(len(b) for b in bs)
    dead: set[tuple[int, ...]] = set()
    budget = [limit]

    def walk(ps: tuple[int, ...], acc: list[str]):
        if ps == ends:
            yield list(acc)
            return
        if ps in dead or budget[0] <= 0:
            return
        budget[0] -= 1
        found = False
        for typ in ("string", "float64", "int32", "uint8"):
            nxt = []
            for b, arr, p, e in zip(bs, arrs, ps, ends, strict=True):
                q = _step(b, arr, p, typ, cdr)
                if q is None or q > e:
                    break
                nxt.append(q)
            else:
                acc.append(typ)
                for sol in walk(tuple(nxt), acc):
                    found = True
                    yield sol
                acc.pop()
        if not found:
            dead.add(ps)

    yield from walk(starts, [])


def _header_end(b: bytes, cdr: bool) -> int | None:
    """Where a leading std_msgs/Header ends in one payload (None: no plausible header)."""
    p = 4  # ROS 2: after the 4-byte encapsulation; ROS 1: after the uint32 seq
    if len(b) < p + 12:
        return None
    sec = int.from_bytes(b[p:p + 4], "little")
    nsec = int.from_bytes(b[p + 4:p + 8], "little")
    if nsec >= 1_000_000_000 or not (sec == 0 or 0 < sec < 4_102_444_800):
        return None
    n = int.from_bytes(b[p + 8:p + 12], "little")
    body = n - 1 if cdr else n
    q = p + 12
    if body < 0 or q + n > len(b) or not _PRINTABLE[np.frombuffer(b[q:q + body], np.uint8)].all():
        return None
    return q + n


def _pair_in_range(bs: list[bytes], starts: tuple[int, ...], toks: list[str], cdr: bool) -> bool:
    """A cheap look before the full decode: two adjacent doubles of the sample payloads
    with latitude / longitude values (in range, not unit-vector sized, not tiny)."""
    vals = np.full((len(bs), len(toks)), np.nan)
    for r, (b, p) in enumerate(zip(bs, starts, strict=True)):
        arr = np.frombuffer(b, np.uint8)
        for k, typ in enumerate(toks):
            q = _step(b, arr, p, typ, cdr)
            if typ == "float64" and q is not None:
                vals[r, k] = np.frombuffer(b, "<f8", 1, q - 8)[0]
            p = q  # type: ignore[assignment]
    for k in range(len(toks) - 1):
        la, lo = vals[:, k], vals[:, k + 1]
        if not (np.isfinite(la).all() and np.isfinite(lo).all()):
            continue
        if np.all(np.abs(la) <= 90) and np.all(np.abs(lo) <= 180) and not (
                np.all(np.abs(la) <= 1) and np.all(np.abs(lo) <= 1)) and np.all(np.abs(la) > 1e-6):
            return True
    return False


def _moves_like_a_car(lat: np.ndarray, lon: np.ndarray, t_s: np.ndarray | None) -> bool:
    """Latitude/longitude of a receiver on a car: in range, not unit-vector sized, varying
    a little from fix to fix, at most 100 m/s between fixes."""
    ok = np.isfinite(lat) & np.isfinite(lon)
    if ok.sum() < 3 or not ok.mean() > 0.9:
        return False
    la, lo = lat[ok], lon[ok]
    if np.any(np.abs(la) > 90) or np.any(np.abs(lo) > 180) or np.all(la == 0):
        return False
    tiny = ((la != 0) & (np.abs(la) < 1e-6)) | ((lo != 0) & (np.abs(lo) < 1e-6))
    if tiny.any():
        return False  # bytes of other fields read as doubles
    if np.all(np.abs(la) <= 1.0) and np.all(np.abs(lo) <= 1.0):
        return False  # quaternion / direction components, not a position on Earth
    step_m = np.hypot(np.diff(la) * 111e3, np.diff(lo) * 111e3 * np.cos(np.radians(np.median(la))))
    if t_s is not None and t_s.size == lat.size:
        dt = np.diff(t_s[ok])
        fast = (dt > 0) & (step_m > 100.0 * np.maximum(dt, 0.05) + 30.0)
        if np.mean(fast) > 0.05:
            return False
    elif np.median(step_m) > 200.0:
        return False
    return bool(np.ptp(la) + np.ptp(lo) > 0)  # a fix that never changes is a constant


def infer_gps_layout(pay: Payloads, msgtype: str, is2: bool, stamps_ns: np.ndarray | None = None
                     ) -> tuple[dict, str] | None:
    """(fielddefs, sentence) of a GPS message without a definition, inferred from its bytes.

    The first payload is cut into fields (a std_msgs/Header if one is plausible, then
    strings, doubles and integers that consume every byte); each cut is kept only if it
    decodes every byte of every payload (:func:`decode_bulk`), and only if two adjacent
    doubles are a latitude and longitude that move like a car (the next one, when in
    range, the altitude). None when no cut qualifies.
    """
    from rosbags.typesys import get_types_from_msg

    if len(pay) < 3 or int(pay.length[0]) > 4096:  # a GPS fix is small
        return None
    # payloads of other lengths, walked with the first, pin down where the strings are
    bs = [pay.raw(int(i)) for i in sorted(np.unique(pay.length, return_index=True)[1][:7])]
    hdrs = [_header_end(b, is2) for b in bs]
    cuts: list[tuple[bool, tuple[int, ...]]] = []
    if all(h is not None for h in hdrs):
        cuts.append((True, tuple(hdrs)))  # type: ignore[arg-type]
    cuts.append((False, tuple(4 if is2 else 0 for _ in bs)))
    t_s = None if stamps_ns is None else np.asarray(stamps_ns, np.int64) / 1e9
    tried = 0
    for with_header, starts in cuts:
        for seen, toks in enumerate(_tokens(bs, starts, is2)):
            if seen > 1500:  # a bounded search: many cuts fit payloads of one length
                break
            if sum(t == "float64" for t in toks) < 2 or not _pair_in_range(bs, starts, toks, is2):
                continue
            tried += 1
            if tried > 50:
                break
            names = [f"{t[0]}{i}" for i, t in enumerate(toks)]
            lines = (["std_msgs/Header header"] if with_header else []) + [
                f"{t} {n}" for t, n in zip(toks, names, strict=True)]
            store = _store(is2)
            try:
                store.register(get_types_from_msg("\n".join(lines) + "\n", msgtype))
                cols = decode_bulk(pay, store.fielddefs, msgtype, is2,
                                   want=lambda p: p[0] == "f" and p[1:].isdigit())
            except (LayoutMismatch, BulkUnsupported):
                continue
            except Exception:  # e.g. a name clash with a registered type
                continue
            dbl = [i for i, t in enumerate(toks) if t == "float64"]
            for a, b in zip(dbl, dbl[1:], strict=False):
                if b != a + 1:
                    continue
                lat = np.asarray(cols[names[a]], float)
                lon = np.asarray(cols[names[b]], float)
                if not _moves_like_a_car(lat, lon, t_s):
                    continue
                rename = {names[a]: "latitude", names[b]: "longitude"}
                c = b + 1
                if c < len(toks) and toks[c] == "float64":
                    alt = np.asarray(cols[names[c]], float)
                    if np.all(np.isfinite(alt)) and np.all((alt > -500) & (alt < 9000)) \
                            and np.all(np.abs(np.diff(alt)) < 100):
                        rename[names[c]] = "altitude"
                final = (["std_msgs/Header header"] if with_header else []) + [
                    f"{t} {rename.get(n, n)}" for t, n in zip(toks, names, strict=True)]
                store = _store(is2)
                store.register(get_types_from_msg("\n".join(final) + "\n", msgtype))
                shape = ", ".join(f"{t} {rename.get(n, n)}" for t, n in zip(toks, names, strict=True)
                                  if n in rename or t == "string")
                return store.fielddefs, (
                    f"no definition of {msgtype} in the bag: a GPS layout was inferred from "
                    f"the bytes ({'header, ' if with_header else ''}{len(toks)} fields; "
                    f"{shape}): it decodes every byte of all {len(pay)} messages and the "
                    "latitude/longitude move like a car (pass --msg-dir with its .msg file "
                    "to give the real one)")
    return None
