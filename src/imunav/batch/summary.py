"""The batch summary: one row per run, from each run's ``metrics.json``.

The numbers are read from ``metrics.json`` generically, by dotted path patterns
(:data:`KEY_COLUMNS`: ``*`` is one level, ``**`` any depth), so a heading estimate, a
``fusion.*`` block or a ``quality`` block that a newer analysis writes flows into the
table without a change here. Column names are the dotted paths, so each carries the
unit its ``metrics.json`` key carries (``..._deg``, ``..._mps``, ``..._m``, ``..._s``).

A run's status (:func:`assess`): ``metrics["quality"]``'s overall verdict (when the
analysis gives one), made at least ``doubtful`` by what those checks do not see (a
stage that failed, a calibration that does not match the drive, the importer's warnings
about damaged files).
"""

from __future__ import annotations

import csv
import io
import math
import os
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

__all__ = [
    "LEAD_COLUMNS",
    "KEY_COLUMNS",
    "assess",
    "key_numbers",
    "failure_reason",
    "summary_records",
    "summary_table",
    "table_csv_text",
    "write_outputs",
    "BatchFiles",
]

LEAD_COLUMNS = ("name", "status", "error", "reason", "doubtful_reasons", "reused",
                "seconds", "report", "cpu_seconds")
"""The columns every summary starts with: ``reason`` is the error with file names and
numbers masked (failures with the same cause share it); ``report`` is the run's
``report.html`` relative to OUT; ``seconds`` the wall time of its analysis and
``cpu_seconds`` the worker's CPU time meanwhile, s."""

KEY_COLUMNS = (
    "quality.**",
    "calibration.model",
    "calibration.quality.radius_rel_std",
    "calibration.quality.coverage_deg",
    "calibration.driving_vs_circles_radius_spread",
    "field_match.matches",
    "heading.*.rms_vs_gps_course_deg",
    "heading.best_estimate",
    "heading.best_rms_vs_gps_course_deg",
    "velocity.method",
    "velocity.rms_vs_gps_mps",
    "dynamics.x_c_m",
    "dead_reckoning.time_within_2m_s",
    "dead_reckoning.lever_arm_m",
    "dead_reckoning.fair.median_time_within_2m_s",
    "fusion.**",
    "gps.duration_s",
    "gps.distance_m",
    "inputs.driving.imu_samples",
)
"""Dotted-path patterns of the ``metrics.json`` values the summary keeps (scalars only)."""

_STATUSES = ("ok", "doubtful", "failed")


def _leaves(d: Mapping[str, Any], prefix: str = "") -> Iterable[tuple[str, Any]]:
    for k, v in d.items():
        path = f"{prefix}{k}"
        if isinstance(v, Mapping):
            yield from _leaves(v, path + ".")
        else:
            yield path, v


def _pattern(p: str) -> re.Pattern[str]:
    parts = [r"[^.]+(?:\.[^.]+)*" if s == "**" else r"[^.]+" if s == "*" else re.escape(s)
             for s in p.split(".")]
    return re.compile(r"\.".join(parts) + r"\Z")


_KEY_RES = tuple(_pattern(p) for p in KEY_COLUMNS)


def key_numbers(metrics: Mapping[str, Any]) -> dict[str, Any]:
    """The summary's scalar values of one ``metrics.json`` (dotted path -> value), in
    :data:`KEY_COLUMNS` order."""
    leaves = [(k, v) for k, v in _leaves(metrics)
              if v is None or isinstance(v, str | bool | int | float)]
    out: dict[str, Any] = {}
    for rx in _KEY_RES:
        for k, v in leaves:
            if k not in out and rx.match(k):
                out[k] = v
    return out


def _quality_verdict(q: Any) -> tuple[str | None, list[str]]:
    """(overall status or None, reasons) of a ``metrics["quality"]`` block."""
    if isinstance(q, str):
        return (q if q in _STATUSES else None), []
    if not isinstance(q, Mapping):
        return None, []
    status = next((q[k] for k in ("overall", "status", "state", "level")
                   if isinstance(q.get(k), str) and q[k] in _STATUSES), None)
    if status is None and isinstance(q.get("overall"), Mapping):
        return _quality_verdict(q["overall"])
    reasons: list[str] = []
    for k in ("reason", "reasons", "message"):
        v = q.get(k)
        if isinstance(v, str) and v:
            reasons.append(v)
        elif isinstance(v, list):
            reasons.extend(str(x) for x in v if x)
    for k, v in q.items():  # per-stage verdicts: {"heading": {"state": "doubtful", ...}}
        if isinstance(v, Mapping):
            st, why = _quality_verdict(v)
            if st in ("doubtful", "failed") or (st is None and why):
                head = "" if k == "stages" else f"{k}: "
                reasons.extend(f"{head}{w}" for w in (why or [st]))
    return status, list(dict.fromkeys(reasons))


def assess(metrics: Mapping[str, Any]) -> tuple[str, tuple[str, ...]]:
    """(status, reasons) of an analysed run from its ``metrics.json``.

    With the analysis' own verdict (``metrics["quality"]``): that verdict, made at least
    ``doubtful`` by what its checks of the results do not see: a stage that failed, a
    calibration that does not match the drive, and the importer's warnings about the
    files (a damaged bag salvaged up to the damage, skipped records). Without one (an
    older analysis): ``doubtful`` for any of these and for any analysis warning."""
    q_status, q_why = _quality_verdict(metrics.get("quality"))
    why: list[str] = []
    for key, st in (metrics.get("stages") or {}).items():
        if isinstance(st, Mapping) and st.get("state") == "failed":
            why.append(f"stage {key} failed: {st.get('message', '')}".rstrip(": "))
    fm = metrics.get("field_match") or {}
    if fm.get("matches") is False:
        why.append(str(fm.get("message") or "the circles run's calibration does not match "
                                             "the driving run"))
    if q_status is None:
        warns = list(metrics.get("warnings") or ())
    else:
        inputs = metrics.get("inputs") or {}
        warns = [w for run in ("circles", "driving")
                 for w in (inputs.get(run) or {}).get("warnings") or ()]
    why.extend(f"warning: {w}" for w in warns)
    own = "doubtful" if why else "ok"
    status = max(q_status or "ok", own, key=_STATUSES.index)
    if status == "failed" and not q_why:
        q_why = ["the analysis' quality checks failed it"]
    return status, tuple(dict.fromkeys([*q_why, *why]))


_PATHISH = re.compile(r"(?:[A-Za-z]:)?(?:[\w.+-]*[/\\])+[\w.+-]*|\b[\w-]+\.(?:bag|mcap|db3|csv|log|txt|yaml|json)\b")
_NUMBER = re.compile(r"[-+]?\d+(?:\.\d+)?(?:[eE][-+]?\d+)?")


def failure_reason(error: str) -> str:
    """``error`` with file paths and numbers masked: failures with the same cause, in
    different files and with different numbers, share it (the cohort report groups by
    it)."""
    text = _PATHISH.sub("FILE", error)
    return _NUMBER.sub("#", text)


def _row(o: Any, out_dir: Path) -> dict[str, Any]:
    rep = ""
    if o.report:
        try:
            rep = Path(os.path.relpath(o.report, out_dir)).as_posix()
        except ValueError:
            rep = o.report
    return {"name": o.name, "status": o.status, "error": o.error,
            "reason": failure_reason(o.error) if o.error else "",
            "doubtful_reasons": " | ".join(o.reasons) if o.status == "doubtful" else "",
            "reused": bool(o.reused), "seconds": float(o.seconds), "report": rep,
            "cpu_seconds": float(o.cpu_seconds),
            **key_numbers(o.metrics)}


def summary_records(outcomes: Sequence[Any], out_dir: str | Path) -> tuple[list[str],
                                                                          list[dict[str, Any]]]:
    """(columns, one dict per run) of :class:`~imunav.batch.RunOutcome` s; a run without
    a column's value has None there."""
    recs = [_row(o, Path(out_dir)) for o in outcomes]
    cols = list(LEAD_COLUMNS)
    for r in recs:
        cols.extend(k for k in r if k not in cols)
    return cols, [{c: r.get(c) for c in cols} for r in recs]


def _arrow_column(values: list[Any]):
    import pyarrow as pa

    present = [v for v in values if v is not None]
    if present and all(isinstance(v, bool) for v in present):
        return pa.array(values, pa.bool_())
    if present and all(isinstance(v, int | float) and not isinstance(v, bool)
                       for v in present):
        return pa.array([float("nan") if v is None else float(v) for v in values],
                        pa.float64())
    return pa.array([None if v is None else str(v) for v in values], pa.string())


def summary_table(outcomes: Sequence[Any], out_dir: str | Path):
    """The summary as a :class:`pyarrow.Table`: :data:`LEAD_COLUMNS`, then the
    :func:`key_numbers` of every run (numbers float64 with NaN where a run has none,
    flags bool, the rest strings)."""
    try:
        import pyarrow as pa
    except ImportError as err:
        from ..errors import ImunavError

        raise ImunavError("the batch summary needs pyarrow; install it with "
                          "pip install 'imunav[batch]'") from err
    cols, recs = summary_records(outcomes, out_dir)
    return pa.table({c: _arrow_column([r[c] for r in recs]) for c in cols})


def _cell(v: Any) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return ""
    if isinstance(v, float):
        return repr(v)
    return str(v)


def table_csv_text(table: Any) -> str:
    """CSV text of a summary table (one header line, one line per run; empty cells for
    missing values; floats written so they read back exactly)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(table.column_names)
    cols = [table.column(c).to_pylist() for c in table.column_names]
    for i in range(table.num_rows):  # one line per run (a handful to thousands)
        w.writerow([_cell(c[i]) for c in cols])
    return buf.getvalue()


@dataclass(frozen=True)
class BatchFiles:
    """The batch-level files :func:`write_outputs` wrote into OUT."""

    summary_csv: Path
    summary_parquet: Path
    cohort_html: Path


def write_outputs(table: Any, out_dir: str | Path) -> BatchFiles:
    """Write ``summary.csv``, ``summary.parquet`` and ``cohort.html`` into ``out_dir``;
    returns :class:`~imunav.batch.BatchFiles`."""
    import pyarrow.parquet as pq

    from .cohort import build_cohort_html

    out = Path(out_dir)
    files = BatchFiles(out / "summary.csv", out / "summary.parquet", out / "cohort.html")
    files.summary_csv.write_text(table_csv_text(table), encoding="utf-8")
    pq.write_table(table, files.summary_parquet)
    files.cohort_html.write_text(build_cohort_html(table), encoding="utf-8")
    return files
