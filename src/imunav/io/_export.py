"""Summaries (``imunav info``) and tables (``imunav export``) of a recording."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import FormatError
from ..model import Recording
from ..units import GAUSS_PER_TESLA
from ._streams import _MAG_UNITS, RAD_PER_DEG

__all__ = ["info_json", "info_text", "export_tables", "IMU_COLUMNS", "GPS_COLUMNS"]

IMU_COLUMNS = (
    "stamp_s", "acc_x_mps2", "acc_y_mps2", "acc_z_mps2", "gyro_x_radps", "gyro_y_radps",
    "gyro_z_radps", "mag_x_gauss", "mag_y_gauss", "mag_z_gauss", "yaw_deg", "pitch_deg",
    "roll_deg",
)
GPS_COLUMNS = (
    "stamp_s", "lat_deg", "lon_deg", "alt_m", "utm_e_m", "utm_n_m", "utm_zone", "fix_quality",
    "hdop",
)


def info_json(rec: Recording) -> dict:
    """The ``imunav info --json`` structure: streams (StreamInfo.to_json) and warnings."""
    return {
        "sources": list(rec.sources),
        "streams": [s.to_json() for s in rec.streams],
        "warnings": list(rec.warnings),
        "topics": [t.to_json() for t in rec.topics],
    }


def info_text(rec: Recording) -> str:
    """A human summary: per stream type, count, rate, duration, units, clock, gaps."""
    lines = [f"sources: {', '.join(rec.sources)}"]
    for s in rec.streams:
        rate = f"{s.rate_hz:.2f} Hz" if np.isfinite(s.rate_hz) else "n/a"
        lines.append(
            f"{s.kind.upper():4s} {s.topic or '-'}  {s.msgtype or ''}\n"
            f"     {s.count} samples, {rate}, {s.duration_s:.1f} s; clock: {s.clock} "
            f"({s.clock_reason})"
        )
        if s.mag_units:
            lines.append(f"     magnetometer recorded in {s.mag_units}")
        for inf in s.inferences:
            if not inf.startswith("clock: "):  # shown on the first line
                lines.append(f"     inferred: {inf}")
        if s.gaps:
            t0 = rec.t0
            shown = ", ".join(f"{b:.2f} s at t={a - t0:.1f} s" for a, b in s.gaps[:5])
            more = f" (+{len(s.gaps) - 5} more)" if len(s.gaps) > 5 else ""
            lines.append(f"     {len(s.gaps)} gaps > 3 periods: {shown}{more}")
        if s.skipped:
            lines.append("     skipped/flagged: " + ", ".join(f"{k} {v}" for k, v in s.skipped.items()))
    if not rec.streams:
        lines.append("no IMU or GPS stream")
    if rec.topics:
        lines.append("topics:")
        for t in rec.topics:
            lines.append(f"     {t.topic}  {t.msgtype}  {t.count} msgs: {t.use}"
                         + (f" ({t.reason})" if t.reason else ""))
    for w in rec.warnings:
        lines.append(f"warning: {w}")
    return "\n".join(lines)


def _fmt(a: np.ndarray, to_si: float | None = None, si: np.ndarray | None = None) -> list[str]:
    """Shortest text of each value that reads back to the same float64; empty where NaN/inf.

    ``a`` is in the file's unit, converted from the SI values ``si``; ``to_si`` is the
    factor the importer multiplies that column by (gauss -> tesla, degrees -> radians).
    Then the unit conversion's float noise
    is not written (``0.0729`` rather than ``0.07290000000000002`` for 7.29e-6 T): the
    text is the shortest whose value times ``to_si`` is the recorded SI value exactly,
    else ``repr`` (the shortest that reads back to ``a`` itself).
    """
    vals = a.tolist()
    cells = list(map(repr, vals))
    if to_si is not None and si is not None:
        # a repr of 15+ significant digits is where conversion noise shows
        pending = [i for i, c in enumerate(cells) if len(c) > 16 and "n" not in c]
        for prec in range(1, 16):
            if not pending:
                break
            cand = [f"{vals[i]:.{prec}g}" for i in pending]
            back = np.array(list(map(float, cand))) * to_si
            hit = back == si[pending]
            still = []
            for i, c, h in zip(pending, cand, hit.tolist(), strict=True):
                if h:
                    cells[i] = repr(float(c))  # repr style: '3.0', not '%g' style '3'
                else:
                    still.append(i)
            pending = still
    for i in np.flatnonzero(~np.isfinite(a)).tolist():
        cells[i] = ""
    return cells


def _write_csv(path: Path, header: tuple[str, ...], cols: list[list[str]]) -> None:
    # numbers and empty cells only: no quoting needed, one join per row
    with path.open("w", newline="", encoding="utf-8") as f:
        f.write(",".join(header) + "\n")
        f.write("".join(f"{row}\n" for row in map(",".join, zip(*cols, strict=True))))


def export_tables(rec: Recording, out_dir: str | Path, parquet: bool = False) -> list[Path]:
    """Write ``imu.csv`` / ``gps.csv`` (and ``.parquet`` with ``parquet=True``) to ``out_dir``.

    IMU: ``stamp_s`` (UNIX s), acc m/s^2, gyro rad/s, mag gauss, yaw/pitch/roll deg,
    empty where absent. GPS: ``stamp_s``, lat/lon deg, alt m, UTM e/n m, zone, fix quality,
    hdop. Each number as the shortest text that reads back to the same value (that
    exports -> load returns the same SI numbers, without the float noise of the
    tesla -> gauss and radian -> degree conversions).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    tables: list[tuple[str, tuple[str, ...], list[np.ndarray]]] = []
    to_si: dict[str, tuple[float, np.ndarray]] = {}
    if rec.imu is not None:
        imu = rec.imu
        ypr = np.degrees(imu.ypr) if imu.ypr is not None else np.full((len(imu), 3), np.nan)
        mag = imu.mag_b * GAUSS_PER_TESLA
        tables.append(("imu", IMU_COLUMNS, [imu.stamp_s, *imu.acc_b.T, *imu.gyro_b.T, *mag.T, *ypr.T]))
        # the SI values of the converted columns and the importer's factor back to SI
        # (mag_x_gauss, yaw_deg: the unit is in the name)
        ypr_rad = imu.ypr if imu.ypr is not None else ypr
        to_si = {h: (_MAG_UNITS["gauss"], imu.mag_b[:, k]) for k, h in enumerate(IMU_COLUMNS[7:10])}
        to_si.update({h: (RAD_PER_DEG, ypr_rad[:, k]) for k, h in enumerate(IMU_COLUMNS[10:13])})
    if rec.gps is not None:
        g = rec.gps
        tables.append(("gps", GPS_COLUMNS, [
            g.stamp_s, g.lat_deg, g.lon_deg, g.alt_m, g.utm_e_m, g.utm_n_m,
            np.full(len(g), float(g.utm_zone)), g.fix_quality.astype(float), g.hdop,
        ]))
    if not tables:
        raise FormatError(f"{', '.join(rec.sources)}: nothing to export (no IMU or GPS stream)")
    for name, header, arrays in tables:
        p = out / f"{name}.csv"
        cols = []
        for h, a in zip(header, arrays, strict=True):
            if h in ("utm_zone", "fix_quality"):
                cols.append(["" if not np.isfinite(v) else str(int(v)) for v in a.tolist()])
            else:
                cols.append(_fmt(np.asarray(a, float), *to_si.get(h, (None, None))))
        _write_csv(p, header, cols)
        written.append(p)
        if parquet:
            try:
                import pyarrow as pa
                import pyarrow.parquet as pq
            except ImportError as err:
                raise FormatError("--parquet needs pyarrow: pip install 'imunav[parquet]'") from err
            pq.write_table(pa.table({h: np.asarray(a) for h, a in zip(header, arrays, strict=True)}),
                           out / f"{name}.parquet")
            written.append(out / f"{name}.parquet")
    return written
