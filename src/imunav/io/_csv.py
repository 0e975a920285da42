"""CSV exports of IMU and GPS messages, in the layouts people produce.

* Named columns, matched by :mod:`._names` (``mag_x``, ``MagField.magnetic_field.x``,
  ``field.header.stamp``, ``%time``, split ``secs``/``nsecs``...).
* Header-less files: a ``--columns`` spec (``role=index,...``), or detected by content as
  the flattening of a common driver message (:data:`._layouts.COMMON_LAYOUTS`, ROS 1 with
  ``seq`` or ROS 2 without): string columns hold text, numeric columns numbers, and the raw
  ``$VNYMR`` / ``$GPGGA`` sentence (possibly split over the remaining cells) comes last.
* Raw sentences stored as Python byte-string reprs (``b'$VNYMR,...\\r\\n'``), quoted
  fields with embedded newlines, blank lines between rows.
"""

from __future__ import annotations

import csv
import io
import re
from dataclasses import replace
from operator import itemgetter, methodcaller
from pathlib import Path

import numpy as np

from ..errors import FormatError, StreamNotFoundError
from ..model import Recording
from ._assemble import column_stamp, gps_from_columns, imu_from_columns, ns_to_s
from ._names import COLUMN_ROLES, match_gps, match_imu, unit_hint
from ._streams import build_gps, build_imu, stamp_scale
from .options import DEFAULT_OPTIONS, ImportOptions

__all__ = ["read_csv", "read_csv_text", "parse_columns_spec", "looks_like_log", "flat_layouts"]

_NUM = re.compile(r"^\s*[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?\s*$|^\s*[-+]?(nan|inf)\s*$", re.I)
_SENTENCE = re.compile(r"^(b['\"])?\$(VNYMR|GPGGA|GNGGA|GPRMC|GNRMC)")


def looks_like_log(head: bytes) -> bool:
    """True for raw text logs: most non-empty lines are (stamped) ``$`` sentences."""
    text = head.decode("latin-1", "replace")
    lines = [ln.strip() for ln in text.splitlines()[:-1] or text.splitlines() if ln.strip()]
    if not lines:
        return False
    pat = re.compile(r"^(\S+[ \t,;]+)?\$[A-Z]{5},")
    hits = sum(1 for ln in lines[:50] if pat.match(ln) and ln.count(",") > 3
               and not _csv_like_stamp_prefix(ln))
    return hits >= 0.6 * min(len(lines), 50)


def _csv_like_stamp_prefix(line: str) -> bool:
    # a CSV row "sec,nsec,frame,...": more than one comma-separated cell before the '$'
    before = line.split("$", 1)[0]
    return before.count(",") > 1


_VECTORS = (("acc_x", "acc_y", "acc_z"), ("gyro_x", "gyro_y", "gyro_z"),
            ("mag_x", "mag_y", "mag_z"), ("quat_x", "quat_y", "quat_z", "quat_w"),
            ("lat", "lon"))
"""Roles that are only meaningful together: a spec names all of a group or none."""


def parse_columns_spec(spec: str, width: int | None = None) -> dict[str, int]:
    """``"stamp_sec=0,stamp_nsec=1,acc_x=31"`` -> {role: index} (roles: COLUMN_ROLES).

    Checked: ``role=index`` items, known roles, each role once, indices non-negative
    integers (below ``width``, the row width, when given), complete vectors
    (``acc_x`` with ``acc_y`` and ``acc_z``; ``quat_x..w``; ``lat`` with ``lon``) and a
    nanoseconds field only with its seconds field.
    """
    out: dict[str, int] = {}
    for part in spec.split(","):
        part = part.strip()
        if not part:
            continue
        if "=" not in part:
            raise FormatError(f"--columns: '{part}' is not role=index")
        role, idx = (s.strip() for s in part.split("=", 1))
        if role not in COLUMN_ROLES:
            raise FormatError(f"--columns: unknown role '{role}'; known: {', '.join(COLUMN_ROLES)}")
        if role in out:
            raise FormatError(f"--columns: '{role}' is given twice")
        try:
            j = int(idx)
        except ValueError as err:
            raise FormatError(f"--columns: index of '{role}' is not an integer: '{idx}'") from err
        if j < 0:
            raise FormatError(f"--columns: '{part}': the index must be >= 0 (columns count "
                              "from 0 at the left)")
        if width is not None and j >= width:
            raise FormatError(f"--columns: '{part}': the rows have {width} columns "
                              f"(indices 0-{width - 1})")
        out[role] = j
    if not out:
        raise FormatError("--columns: an empty spec; give role=index items, e.g. "
                          "'stamp_sec=0,stamp_nsec=1,acc_x=31,acc_y=32,acc_z=33'")
    for group in _VECTORS:
        given = [r for r in group if r in out]
        if given and len(given) < len(group):
            missing = [r for r in group if r not in out]
            raise FormatError(f"--columns: '{given[0]}' without {', '.join(missing)}; give "
                              "every component of a vector")
    if "stamp_nsec" in out and "stamp_sec" not in out:
        raise FormatError("--columns: 'stamp_nsec' without 'stamp_sec'")
    return out


def _unrepr(cell: str) -> str:
    """A Python bytes repr (``b'...\\r\\n'``) as its text; other cells unchanged."""
    c = cell.strip()
    if len(c) >= 3 and c[0] == "b" and c[1] in "'\"" and c[-1] == c[1]:
        c = c[2:-1]
        c = c.replace("\\r", "\r").replace("\\n", "\n").replace("\\t", "\t")
    return c.strip()


def _is_num(cell: str) -> bool:
    return bool(_NUM.match(cell))


def _to_int(cells: list[str]) -> np.ndarray | None:
    """Column of integer strings as int64, or None when any cell is not an integer."""
    try:
        return np.array(cells, dtype=np.int64)
    except (ValueError, OverflowError):
        return None


def _to_float(cells: list[str]) -> tuple[np.ndarray, int]:
    """Column of strings as float64 (NaN where empty or not a number) and the bad count."""
    try:
        return np.fromiter(map(float, cells), dtype=np.float64, count=len(cells)), 0
    except ValueError:
        out = np.full(len(cells), np.nan)
        bad = 0
        for i, c in enumerate(cells):
            try:
                out[i] = float(c)
            except ValueError:
                if c.strip():
                    bad += 1
        return out, bad


# ------------------------------------------------------------------ header-less layouts


def flat_layouts() -> list[tuple[str, list[str], list[str]]]:
    """(label, column names, column kinds 'n'|'s') of flattened common driver messages."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    from ._bulk import leaf_paths
    from ._layouts import COMMON_LAYOUTS

    out = []
    for ros, store_id in (("ROS 2", Stores.ROS2_HUMBLE), ("ROS 1", Stores.ROS1_NOETIC)):
        for label, text in COMMON_LAYOUTS:
            store = get_typestore(store_id)
            store.register(get_types_from_msg(text, "flat/msg/Flat"))
            names, kinds = [], []
            for path, typ in leaf_paths(store.fielddefs, "flat/msg/Flat"):
                m = re.match(r"^(\w+)\[(\d+)\]$", typ)
                if m:
                    for i in range(int(m.group(2))):
                        names.append(f"{path}[{i}]")
                        kinds.append("n")
                else:
                    names.append(path)
                    kinds.append("s" if typ == "string" else "n")
            out.append((f"{label} ({ros}, flattened)", names, kinds))
    return out


def _match_flat(row: list[str]) -> tuple[str, list[str]] | None:
    """The flattened layout that fits a data row by content, with the names of its cells."""
    for label, names, kinds in flat_layouts():
        k = len(names)
        last_string = kinds[-1] == "s"
        if len(row) < k or (len(row) > k and not last_string):
            continue
        ok = True
        for cell, kind, name in zip(row[:k], kinds, names, strict=False):
            if kind == "n" and not _is_num(cell):
                ok = False
                break
            if kind == "s" and _is_num(cell) and not name.endswith(("letter",)):
                ok = False
                break
        if not ok:
            continue
        if last_string and not _SENTENCE.match(_unrepr(row[k - 1])):
            continue
        return label, names
    return None


# ------------------------------------------------------------------------------ reader


class _Flat:
    """Rectangular rows kept as one flat list of cells (row i = cells[i*w:(i+1)*w]):
    one split for the whole file, and columns by slicing instead of a loop per row."""

    def __init__(self, cells: list[str], width: int, offset: int = 0) -> None:
        self.cells = cells
        self.width = width
        self.offset = offset
        self.n = len(cells) // width

    @classmethod
    def of(cls, lines: list[str], delim: str, width: int) -> _Flat:
        return cls(delim.join(lines).split(delim), width)

    def __len__(self) -> int:
        return self.n - self.offset

    def __bool__(self) -> bool:
        return len(self) > 0

    def __getitem__(self, i):
        if isinstance(i, slice):
            if i.step not in (None, 1) or i.stop is not None:
                raise IndexError("only [k:] slices")
            return _Flat(self.cells, self.width, self.offset + (i.start or 0))
        if not 0 <= i < len(self):
            raise IndexError(i)
        w, k = self.width, i + self.offset
        return self.cells[k * w : (k + 1) * w]

    def __iter__(self):
        w = self.width
        for k in range(self.offset, self.n):
            yield self.cells[k * w : (k + 1) * w]

    def column(self, j: int) -> list[str]:
        return self.cells[self.offset * self.width + j :: self.width]


def _rows(text: str) -> tuple[list[list[str]], str]:
    # ';' or TAB on every one of the first lines is the delimiter (numbers never hold
    # them; a ',' may be a decimal comma then); otherwise ','
    head = [ln for ln in text[:8192].splitlines()[:20] if ln.strip()]
    delim = ","
    for d in (";", "\t"):
        if head and all(ln.count(d) > 0 for ln in head) and len({ln.count(d) for ln in head}) == 1:
            delim = d
            break
    if '"' not in text:  # no quoting: plain splits are several times faster
        lines = [ln for ln in text.splitlines() if ln.strip(" \t\r" + delim)]
        counts = set(map(methodcaller("count", delim), lines))
        if len(counts) == 1 and len(lines) > 2:
            return _Flat.of(lines, delim, counts.pop() + 1), delim  # type: ignore[return-value]
        return [ln.split(delim) for ln in lines], delim
    # blank lines dropped (a one-cell row of spaces too); a row of empty cells is kept
    # and counted later as a record without a stamp
    rows = [r for r in csv.reader(io.StringIO(text), delimiter=delim)
            if len(r) > 1 or (r and r[0].strip())]
    return rows, delim


def read_csv(path: Path, options: ImportOptions = DEFAULT_OPTIONS) -> Recording:
    """Read one CSV file (IMU or GPS) into a :class:`Recording`."""
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError as err:
        raise FormatError(f"{path}: cannot read ({err})") from err
    return read_csv_text(text, str(path), options)


def read_csv_text(text: str, source: str, options: ImportOptions = DEFAULT_OPTIONS) -> Recording:
    """The CSV reader on text already in memory (``source`` names it in messages)."""
    rows, delim = _rows(text)
    if not rows:
        raise FormatError(f"{source}: empty CSV file")
    first = rows[0]
    inferences: list[str] = []
    numeric_first = sum(_is_num(c) for c in first)
    has_header = numeric_first <= 0.25 * len(first) and not any(_SENTENCE.match(_unrepr(c)) for c in first)
    if options.columns:
        data = rows[1:] if has_header else rows
        if not data:
            raise FormatError(f"{source}: no data rows")
        spec_width = data.width if isinstance(data, _Flat) else max(len(r) for r in data)
        try:
            roles = parse_columns_spec(options.columns, spec_width)
        except FormatError as err:
            raise FormatError(f"{source}: {err}") from err
        names = None
        layout = "columns given by --columns"
    elif has_header:
        names = [c.strip() for c in first]
        data = rows[1:]
        layout = "named columns"
        roles = None
    else:
        data = rows
        m = _match_flat(first)
        if m is None:
            raise FormatError(
                f"{source}: a CSV file without a header row in an unknown layout; pass "
                "--columns, e.g. 'stamp_sec=0,stamp_nsec=1,acc_x=31,acc_y=32,acc_z=33'"
            )
        layout, names = m
        roles = None
        inferences.append("header-less CSV: layout recognised by content")
    if not data:
        raise FormatError(f"{source}: a header row but no data rows")
    width = data.width if isinstance(data, _Flat) else max(len(r) for r in data)
    ncol = len(names) if names is not None else width
    # raw sentence columns: the first cell of a data row that starts with $VNYMR / $GPGGA
    sentence_col = None
    probe = data[0]
    for j, c in enumerate(probe):
        if _SENTENCE.match(_unrepr(c)):
            sentence_col = j
            break
    if roles is None:
        assert names is not None
        imu_roles = match_imu(names)
        gps_roles = match_gps(names)
        is_imu = ("acc_x" in imu_roles and "gyro_x" in imu_roles) or "mag_x" in imu_roles
        is_gps = "lat" in gps_roles and "lon" in gps_roles
        if sentence_col is not None and not (is_imu or is_gps):
            kind_s = _unrepr(probe[sentence_col])
            is_imu = "VNYMR" in kind_s
            is_gps = not is_imu
        roles = imu_roles if is_imu else gps_roles if is_gps else {}
        if not roles or not (is_imu or is_gps):
            raise StreamNotFoundError(
                f"{source}: no IMU (acc/gyro/mag) or GPS (latitude/longitude) columns among "
                f"{', '.join(names[:30])}; pass --columns"
            )
        dt_col = _datetime_column(names, data, sentence_col)
        if dt_col is not None:  # date-time text (MATLAB, pandas): not a numeric stamp
            roles = {r: j for r, j in roles.items() if j != dt_col}
    else:
        dt_col = None
        is_imu = any(r.startswith(("acc", "gyro", "mag", "vnymr")) for r in roles)
        is_gps = not is_imu
        if "vnymr" in roles:
            sentence_col = roles["vnymr"]
        if "gga" in roles:
            sentence_col = roles["gga"]
    ragged = not isinstance(data, _Flat) and any(len(r) != width for r in data)
    pad = [r + [""] * (width - len(r)) for r in data] if ragged else data
    n = len(data)
    cols: dict[str, np.ndarray] = {}
    bad_values = 0
    band = None
    for role, j in roles.items():
        if role in ("vnymr", "gga"):
            continue
        if role == "utm_band":  # a letter: text
            band = (pad.column(j) if isinstance(pad, _Flat) else list(map(itemgetter(j), pad)))
            continue
        if j >= width:
            raise FormatError(f"{source}: column {j} ({role}) is beyond the {width} columns")
        cells = pad.column(j) if isinstance(pad, _Flat) else list(map(itemgetter(j), pad))
        if delim != "," and any("," in c for c in cells[:50]):  # decimal commas (1,5)
            cells = [c.replace(",", ".") for c in cells]
        if role.startswith("stamp") and (ints := _to_int(cells)) is not None:
            cols[role] = ints  # exact: int ns (~1.7e18) do not fit a float64's 53 bits
            continue
        cols[role], b = _to_float(cells)
        if b and options.on_error == "raise":
            raise FormatError(f"{source}: column {j} ({role}) has {b} values that are not "
                              "numbers (--on-error skip keeps the rows with NaN there)")
        bad_values += b
    sentences = None
    if sentence_col is not None:
        j = sentence_col
        if width > j + 1 and (names is None or len(names) <= j + 1 or ncol <= j + 1):
            sentences = [_unrepr(",".join(r[j:])) for r in data]
        else:
            sentences = [_unrepr(r[j]) for r in pad]
    hdr_ns, how = column_stamp(cols)
    file_stamp = None
    if hdr_ns is not None:
        file_stamp = ns_to_s(hdr_ns)
        if "stamp_s" in cols and how == "float seconds":
            file_stamp = cols["stamp_s"]  # as written: no round trip through ns
        elif "stamp_s" in cols and cols["stamp_s"].dtype.kind == "f" and how.startswith("float"):
            f, _ = stamp_scale(cols["stamp_s"])
            file_stamp = cols["stamp_s"] * f
        inferences.append(f"stamps from the {how} column(s)")
    extra_warnings: list[str] = []
    utc_offset = None
    if dt_col is not None:
        cells = pad.column(dt_col) if isinstance(pad, _Flat) else list(map(itemgetter(dt_col), pad))
        gga_utc = None
        if not is_imu and sentences is not None:
            from ._assemble import parse_gga_lines

            g = parse_gga_lines(sentences)
            gga_utc = None if g is None else g["utc_s"]
        assert names is not None
        file_stamp, notes, warns, utc_offset = _datetime_stamps(
            cells, names[dt_col], file_stamp, gga_utc, options, source)
        inferences.extend(notes)
        extra_warnings.extend(warns)
    inferences.insert(0, f"{'IMU' if is_imu else 'GPS'} CSV ({layout})")
    skipped = {"unparsable_values": bad_values} if bad_values else {}
    if is_imu:
        raw = imu_from_columns(cols, n, source=source, topic=None, msgtype=f"csv: {layout}",
                               vnymr=sentences, on_error=options.on_error)
        raw.file_stamp_s = file_stamp
        if names is not None:
            hint_m = unit_hint(names[roles["mag_x"]]) if "mag_x" in roles else None
            hint_a = unit_hint(names[roles["yaw"]]) if "yaw" in roles else None
            if hint_m and raw.mag_units is None:
                raw.mag_units = hint_m
                raw.mag_units_source = f"the column name '{names[roles['mag_x']]}'"
            if hint_a in ("deg", "rad") and raw.ypr_units is None:
                raw.ypr_units = hint_a
                raw.ypr_units_source = f"the column name '{names[roles['yaw']]}'"
        if file_stamp is None and sentences is None:
            raise FormatError(f"{source}: no stamp column found; pass --columns with stamp_s=INDEX")
        raw.inferences[:0] = inferences
        raw.skipped.update(skipped)
        raw.warnings.extend(extra_warnings)
        imu, info, warnings = build_imu(raw, options)
        info = replace(info, utc_offset_s=utc_offset)
        return Recording(imu=imu, gps=None, streams=(info,), warnings=tuple(warnings), sources=(source,))
    raw_g = gps_from_columns(cols, n, source=source, topic=None, msgtype=f"csv: {layout}", gga=sentences)
    raw_g.file_stamp_s = file_stamp
    raw_g.inferences[:0] = inferences
    raw_g.skipped.update(skipped)
    raw_g.warnings.extend(extra_warnings)
    if "utm_zone" in cols or band is not None:
        raw_g.utm_zone_stated = cols.get("utm_zone")
        raw_g.utm_band_stated = band
    gps, info, warnings = build_gps(raw_g, options)
    info = replace(info, utc_offset_s=utc_offset)
    return Recording(imu=None, gps=gps, streams=(info,), warnings=tuple(warnings), sources=(source,))


# ------------------------------------------------------------------------ date-time text

_DT_NAMES = ("time", "date", "datetime", "date_time", "timestamp", "stamp", "time_local",
             "localtime", "local_time", "rostime", "ros_time", "")


def _datetime_column(names: list[str], data, sentence_col: int | None) -> int | None:
    """The column holding date-time text (MATLAB's ``time``, pandas' index), or None."""
    from ._datetime import looks_like_datetime
    from ._names import normalise

    probe = data[0]
    order = sorted(range(min(len(names), len(probe))),
                   key=lambda j: normalise(names[j]) not in _DT_NAMES)
    for j in order:
        if j == sentence_col or _is_num(probe[j]) or not probe[j].strip():
            continue
        cells = data.column(j)[:50] if isinstance(data, _Flat) else [r[j] for r in data[:50] if len(r) > j]
        if looks_like_datetime(cells):
            return j
    return None


def _datetime_stamps(cells: list[str], name: str, other_s: np.ndarray | None,
                     gga_utc_s: np.ndarray | None, options: ImportOptions, source: str
                     ) -> tuple[np.ndarray | None, list[str], list[str], float]:
    """(stamps UNIX s, inferences, warnings, UTC offset s or NaN when unknown) of a table
    with a date-time text column.

    Epoch stamps in another column stay the clock (the text only tells its time zone);
    UTC seconds of day (a GPS header) are dated by the text; otherwise the text is the
    clock, converted to UTC with the zone given, stated in the text, or inferred from
    the seconds of day of the raw GGA sentences; failing all, taken as UTC with a warning.
    """
    from ._datetime import (
        date_seconds_of_day,
        format_offset,
        infer_utc_offset,
        parse_datetimes,
        utc_offset_s,
    )
    from ._streams import _describe_stamps

    local, stated, bad = parse_datetimes(cells)
    notes: list[str] = []
    warns: list[str] = []
    if bad:
        warns.append(f"{source}: {bad} cells of the date-time column '{name}' are not date-time text")
    kind = "none"
    if other_s is not None and np.isfinite(other_s).any():
        ok, why = _describe_stamps(other_s)
        fin = other_s[np.isfinite(other_s)]
        if ok:
            kind = "epoch"
        elif "seconds of day" in why and np.any(fin != 0):
            kind = "sod"
    inferred, how = None, ""
    known = True
    if kind == "epoch":
        inferred, _ = infer_utc_offset(local, other_s, of_day=False)  # type: ignore[arg-type]
        how = "the epoch header stamps"
    elif kind == "sod":
        inferred, _ = infer_utc_offset(local, other_s, of_day=True)  # type: ignore[arg-type]
        how = "the header's UTC seconds of day"
    elif gga_utc_s is not None and np.isfinite(gga_utc_s).any():
        inferred, _ = infer_utc_offset(local, gga_utc_s, of_day=True)
        how = "the raw GGA sentences' UTC times"
    if options.timezone:
        offset = utc_offset_s(options.timezone, local)
        zone = f"{options.timezone} (--timezone)"
        fin = offset[np.isfinite(offset)]
        if inferred is not None and fin.size and abs(float(np.median(fin)) - inferred) > 60:
            warns.append(f"{source}: --timezone {options.timezone} ({format_offset(float(np.median(fin)))}) "
                         f"disagrees with {how}, which give {format_offset(inferred)} for the "
                         f"'{name}' column")
    elif stated is not None:
        offset, zone = stated, f"{format_offset(float(stated[0]))} (stated in the text)"
    elif inferred is not None:
        offset = np.full(local.shape, inferred)
        zone = f"{format_offset(inferred)} (inferred from {how}; override with --timezone)"
    else:
        offset = np.zeros(local.shape)
        zone = "UTC (assumed)"
        known = False
        if kind != "epoch":
            warns.append(f"{source}: the date-time column '{name}' does not say its time zone and "
                         "nothing in the file tells it: taken as UTC; pass --timezone (e.g. "
                         "America/New_York) if it is local time")
    utc = local - offset
    fin = offset[np.isfinite(offset)]
    off = float(np.median(fin)) if fin.size and known else float("nan")
    if kind == "epoch":
        notes.append(f"the date-time column '{name}' is local time {zone}; the epoch stamps "
                     "are the clock")
        return other_s, notes, warns, off
    if kind == "sod":
        notes.append(f"the header stamps are UTC seconds of day, dated with the date-time column "
                     f"'{name}' in {zone}")
        return date_seconds_of_day(other_s, utc), notes, warns, off  # type: ignore[arg-type]
    notes.append(f"stamps from the date-time column '{name}' in {zone}")
    return utc, notes, warns, off
