"""Date-time text in tables (MATLAB ``writetable``, pandas ``to_csv``, spreadsheets) to
UNIX seconds, and the time zone such text was written in.

MATLAB writes a ``datetime`` column in the format the script set (``2022/10/24/21:04:52.379547``,
``24-Oct-2022 21:04:52.379``), in the computer's local time zone without saying which;
pandas writes ``2024-03-24 18:39:43.123456789`` (ISO, optionally ``+00:00``). The zone is
inferred from a second clock in the same table when there is one (epoch header stamps:
the offset is local minus epoch; UTC seconds of day of a GPS header or a GGA sentence: local
seconds of day minus those), rounded to the 15 minutes every zone is a multiple of, or
given (``ImportOptions.timezone``: an IANA name such as ``America/New_York``, ``UTC`` or a
fixed offset such as ``-04:00``). Pure functions on arrays.
"""

from __future__ import annotations

import re

import numpy as np

from ..errors import FormatError

__all__ = ["parse_datetimes", "looks_like_datetime", "utc_offset_s", "infer_utc_offset",
           "format_offset", "date_seconds_of_day"]

_MONTHS = {m: i + 1 for i, m in enumerate(
    ("jan", "feb", "mar", "apr", "may", "jun", "jul", "aug", "sep", "oct", "nov", "dec"))}
_ISO = re.compile(
    r"\s*(\d{4})[-/.](\d{1,2})[-/.](\d{1,2})[ T/_-]+(\d{1,2}):(\d{2}):(\d{2}(?:[.,]\d*)?)"
    r"\s*(Z|UTC|GMT|[+-]\d{2}:?\d{2})?\s*")
_DMY = re.compile(
    r"\s*(\d{1,2})[- ]([A-Za-z]{3})[- ](\d{4})[ T/_-]+(\d{1,2}):(\d{2}):(\d{2}(?:[.,]\d*)?)"
    r"\s*(Z|UTC|GMT|[+-]\d{2}:?\d{2})?\s*")


def looks_like_datetime(cells: list[str]) -> bool:
    """True when most of the first non-empty cells are date-time text."""
    head = [c for c in cells[:50] if c.strip()]
    if not head:
        return False
    hits = sum(bool(_ISO.fullmatch(c) or _DMY.fullmatch(c)) for c in head)
    return hits >= 0.8 * len(head)


def _days_from_civil(y: np.ndarray, m: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Days since 1970-01-01 of proleptic Gregorian dates (H. Hinnant's algorithm)."""
    y = y - (m <= 2)
    era = np.floor_divide(y, 400)
    yoe = y - era * 400
    mp = (m + 9) % 12
    doy = (153 * mp + 2) // 5 + d - 1
    doe = yoe * 365 + yoe // 4 - yoe // 100 + doy
    return era * 146097 + doe - 719468


def _fields(cells: list[str]) -> tuple[np.ndarray, list[str | None], np.ndarray]:
    """((n, 6) year, month, day, hour, minute, second; zone texts; matched) of the cells.

    The common case (every cell in one of the two formats) is one regex pass over the
    joined text; only a column with bad cells is matched cell by cell."""
    n = len(cells)
    text = "\n".join(cells)
    multiline = n > 0 and text.count("\n") != n - 1  # a cell with a line break
    for pat, dmy in ((_ISO, False), (_DMY, True)):
        if multiline:
            break
        found = re.findall(rf"^(?:{pat.pattern})$", text, flags=re.M)
        if len(found) != n:
            continue
        g = np.array(found, dtype=object).reshape(n, 7)
        if dmy:
            mon = [_MONTHS.get(str(x).lower(), 0) for x in g[:, 1]]
            g = g[:, [2, 1, 0, 3, 4, 5, 6]]
            g[:, 1] = mon
        cols = [np.asarray(g[:, k], dtype=str) for k in range(6)]
        cols[5] = np.char.replace(cols[5], ",", ".")  # a decimal comma
        num = np.column_stack([c.astype(float) for c in cols])
        zones = [z or None for z in g[:, 6].tolist()]
        return num, zones, np.ones(n, dtype=bool)
    parts = np.zeros((n, 6))
    zone: list[str | None] = [None] * n
    ok = np.zeros(n, dtype=bool)
    for i, c in enumerate(cells):  # a column with bad cells: which ones
        m = _ISO.fullmatch(c)
        if m is not None:
            y, mo, d, hh, mi, ss, z = m.groups()
        else:
            m = _DMY.fullmatch(c)
            if m is None:
                continue
            d, mon, y, hh, mi, ss, z = m.groups()
            mo = _MONTHS.get(mon.lower())
            if mo is None:
                continue
        parts[i] = (float(y), float(mo), float(d), float(hh), float(mi), float(ss.replace(",", ".")))
        zone[i] = z
        ok[i] = True
    return parts, zone, ok


_FAST = re.compile(r"^[ \t]*(\d{4})[-/.](\d{2})[-/.](\d{2})[ T/_-](\d{2}):(\d{2}):(\d{2}(?:\.\d{1,9})?)[ \t\r]*$",
                   re.M)


def _fast(cells: list[str]) -> np.ndarray | None:
    """Seconds of zero-padded ISO-like text without a zone (MATLAB's, pandas' naive
    index), by one regex substitution to ISO and numpy's own date-time parser; None when
    any cell is not of that form."""
    n = len(cells)
    text = "\n".join(cells)
    if n == 0 or text.count("\n") != n - 1:
        return None
    iso, k = _FAST.subn(r"\1-\2-\3T\4:\5:\6", text)
    if k != n:
        return None
    try:
        t = np.array(iso.split("\n"), dtype="datetime64[ns]")
    except ValueError:
        return None
    ns = t.astype(np.int64)
    return (ns // 1_000_000_000) + (ns % 1_000_000_000) * 1e-9  # one rounding


def parse_datetimes(cells: list[str]) -> tuple[np.ndarray, np.ndarray | None, int]:
    """(seconds as if the wall-clock time were UTC, stated UTC offset s or None, bad count).

    NaN where a cell is not date-time text. The offset is returned only when every
    parsed cell states one (``Z``, ``+02:00``) and they agree; then the first array minus
    it is UNIX time.
    """
    n = len(cells)
    fast = _fast(cells)
    if fast is not None:
        return fast, None, 0
    parts, zone, ok = _fields(cells)
    y, mo, d = (parts[:, k].astype(np.int64) for k in range(3))
    valid = ok & (mo >= 1) & (mo <= 12) & (d >= 1) & (d <= 31) & (parts[:, 3] < 24) \
        & (parts[:, 4] < 60) & (parts[:, 5] < 61)
    days = _days_from_civil(y, np.where(valid, mo, 1), np.where(valid, d, 1))
    out = days * 86400.0 + parts[:, 3] * 3600.0 + parts[:, 4] * 60.0 + parts[:, 5]
    out[~valid] = np.nan
    empty = np.fromiter((not c.strip() for c in cells), dtype=bool, count=n)
    bad = int(np.count_nonzero(~valid & ~empty))
    stated = {zone[i] for i in np.flatnonzero(valid).tolist()}
    offset = None
    if stated and None not in stated:
        offs = {_fixed_offset(z) for z in stated}  # type: ignore[arg-type]
        if len(offs) == 1 and None not in offs:
            offset = np.full(n, offs.pop())
    return out, offset, bad


def _fixed_offset(text: str) -> float | None:
    t = text.strip().upper()
    if t in ("Z", "UTC", "GMT"):
        return 0.0
    m = re.fullmatch(r"(?:UTC|GMT)?\s*([+-])(\d{1,2})(?::?(\d{2}))?", t)
    if m is None:
        return None
    s = 1.0 if m.group(1) == "+" else -1.0
    return s * (int(m.group(2)) * 3600.0 + int(m.group(3) or 0) * 60.0)


def utc_offset_s(timezone: str, local_s: np.ndarray) -> np.ndarray:
    """The UTC offset (s, local minus UTC) of ``timezone`` at each wall-clock time
    ``local_s`` (seconds as if UTC): an IANA name (daylight saving time applied per
    sample), ``UTC`` or a fixed offset (``-04:00``, ``+5``, ``UTC+02:00``)."""
    fixed = _fixed_offset(timezone)
    if fixed is not None:
        return np.full(np.shape(local_s), fixed)
    import datetime as dt
    from zoneinfo import ZoneInfo, ZoneInfoNotFoundError

    try:
        zi = ZoneInfo(timezone)
    except (ZoneInfoNotFoundError, ValueError) as err:
        raise FormatError(f"--timezone {timezone!r}: not a time zone; give an IANA name such as "
                          "America/New_York, UTC, or an offset such as -04:00") from err
    local = np.asarray(local_s, dtype=float)
    out = np.full(local.shape, np.nan)
    fin = np.isfinite(local)
    hours = np.floor(local[fin] / 3600.0)
    uniq, inv = np.unique(hours, return_inverse=True)  # offsets change on the hour at most
    vals = np.empty(uniq.shape)
    for k, h in enumerate(uniq.tolist()):
        t = dt.datetime(1970, 1, 1) + dt.timedelta(seconds=h * 3600.0)
        vals[k] = t.replace(tzinfo=zi).utcoffset().total_seconds()  # type: ignore[union-attr]
    out[fin] = vals[inv]
    return out


def infer_utc_offset(local_s: np.ndarray, utc_s: np.ndarray, *, of_day: bool) -> tuple[float | None, float]:
    """(UTC offset s rounded to 15 min, or None; spread s) from wall-clock times and UTC
    times of the same samples (``of_day``: UTC seconds of day, the offset then modulo a
    day into (-11 h, +13 h]: of the zones a day apart, Hawaii's -10 h rather than Kiribati's
    +14 h, Tonga's +13 h rather than Samoa's -11 h; --timezone settles the others). None
    when the samples disagree by more than 5 minutes (not one clock, or not the same
    samples)."""
    a = np.asarray(local_s, float)
    b = np.asarray(utc_s, float)
    ok = np.isfinite(a) & np.isfinite(b)
    if not ok.any():
        return None, float("nan")
    d = a[ok] - b[ok]
    if of_day:
        d = np.mod(d, 86400.0)
        d = np.where(d > 13 * 3600.0 + 450.0, d - 86400.0, d)
    med = float(np.median(d))
    spread = float(np.median(np.abs(d - med)))
    if spread > 300.0 or abs(med) > 14.5 * 3600.0:
        return None, spread
    return float(np.round(med / 900.0) * 900.0), spread


def format_offset(offset_s: float) -> str:
    """'UTC-04:00' of -14400."""
    sign = "-" if offset_s < 0 else "+"
    m = int(round(abs(offset_s) / 60.0))
    return f"UTC{sign}{m // 60:02d}:{m % 60:02d}"


def date_seconds_of_day(sod_s: np.ndarray, approx_utc_s: np.ndarray) -> np.ndarray:
    """UNIX seconds of UTC seconds of day ``sod_s``, dated by approximate UTC times of the
    same samples (within 12 h: the day nearest each)."""
    sod = np.asarray(sod_s, float)
    approx = np.asarray(approx_utc_s, float)
    day = np.floor(approx / 86400.0) * 86400.0
    t = day + sod
    t = np.where(t - approx > 43200.0, t - 86400.0, t)
    return np.where(approx - t > 43200.0, t + 86400.0, t)
