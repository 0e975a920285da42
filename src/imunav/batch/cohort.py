"""``cohort.html``: one self-contained page comparing every run of a batch.

A pure function of the summary table (:func:`build_cohort_html`): a table sortable by
any column (click its header) with a link to each run's ``report.html``; the
distribution of each key number over the runs (an inline SVG strip chart per number:
one dot per run, its name on hover, the median marked); the runs their own checks flag
as doubtful, with the reasons; the failures grouped by reason. No external resource:
styles, script and charts are inline.
"""

from __future__ import annotations

import html
import math
import statistics
from collections.abc import Sequence
from typing import Any

__all__ = ["TABLE_COLUMNS", "DISTRIBUTION_COLUMNS", "build_cohort_html"]

TABLE_COLUMNS = (
    ("status", "status"),
    ("calibration.quality.radius_rel_std", "calibrated radius std (rel.)"),
    ("heading.mag.rms_vs_gps_course_deg", "heading RMS, calibrated magnetometer (deg)"),
    ("heading.acf.rms_vs_gps_course_deg", "heading RMS, adaptive CF (deg)"),
    ("heading.imu.rms_vs_gps_course_deg", "heading RMS, VN-100 yaw (deg)"),
    ("heading.best_rms_vs_gps_course_deg", "best heading RMS (deg)"),
    ("velocity.rms_vs_gps_mps", "velocity RMS vs GPS (m/s)"),
    ("dead_reckoning.time_within_2m_s", "time within 2 m (s)"),
    ("dead_reckoning.lever_arm_m", "lever arm (m)"),
    ("seconds", "analysis time (s)"),
    ("reused", "reused"),
)
"""(summary column, header) of the cohort table, when the column exists; every
``fusion.*`` number follows them."""

DISTRIBUTION_COLUMNS = tuple(c for c, _ in TABLE_COLUMNS[1:-2])
"""Summary columns whose distribution over the runs is drawn (plus ``fusion.*``)."""

_CSS = """
body{font:14px/1.45 system-ui,sans-serif;margin:24px auto;max-width:1200px;color:#222}
h1{font-size:22px}h2{font-size:18px;margin-top:28px;border-bottom:1px solid #ddd}
table.runs{border-collapse:collapse;width:100%;font-size:13px}
table.runs th,table.runs td{border-bottom:1px solid #e4e4e4;padding:4px 6px;text-align:right}
table.runs th{cursor:pointer;background:#f4f4f4;position:sticky;top:0;user-select:none}
table.runs th.asc::after{content:" \\25B2"}table.runs th.desc::after{content:" \\25BC"}
table.runs td:first-child,table.runs th:first-child,td.txt{text-align:left}
.ok{color:#16794a}.doubtful{color:#a86400;font-weight:600}.failed{color:#b3261e;font-weight:600}
.counts span{margin-right:18px}.dist{display:flex;flex-wrap:wrap;gap:12px}
.dist figure{margin:0;border:1px solid #e4e4e4;padding:6px}.dist figcaption{font-size:12px}
code{font-size:12px}li{margin:3px 0}
"""

_JS = """
document.querySelectorAll('table.runs th').forEach(function(th, col){
  th.addEventListener('click', function(){
    var table = th.closest('table'), body = table.tBodies[0];
    var asc = !th.classList.contains('asc');
    table.querySelectorAll('th').forEach(function(h){h.classList.remove('asc','desc');});
    th.classList.add(asc ? 'asc' : 'desc');
    var rows = Array.prototype.slice.call(body.rows);
    rows.sort(function(a, b){
      var x = a.cells[col].getAttribute('data-v'), y = b.cells[col].getAttribute('data-v');
      var nx = parseFloat(x), ny = parseFloat(y), r;
      if (x === '' && y === '') r = 0; else if (x === '') return 1; else if (y === '') return -1;
      else if (!isNaN(nx) && !isNaN(ny)) r = nx - ny; else r = x < y ? -1 : (x > y ? 1 : 0);
      return asc ? r : -r;
    });
    rows.forEach(function(r){body.appendChild(r);});
  });
});
"""


def _finite(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def _fmt(v: Any) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return ""
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.1f}" if abs(v) >= 100 else f"{v:.3g}"
    return str(v)


def _strip_svg(values: Sequence[tuple[str, float]], width: int = 260, height: int = 64) -> str:
    """One dot per run along a linear axis, its name on hover; the median as a bar."""
    xs = [v for _, v in values]
    lo, hi = min(xs), max(xs)
    span = hi - lo if hi > lo else (abs(hi) or 1.0)
    if hi == lo:
        lo, hi = lo - span / 2, hi + span / 2
        span = hi - lo
    pad = 10

    def px(x: float) -> float:
        return pad + (x - lo) / span * (width - 2 * pad)

    order = sorted(range(len(values)), key=lambda i: xs[i])
    dots = []
    for rank, i in enumerate(order):  # lanes so that equal values stay visible
        name, x = values[i]
        y = 14 + (rank % 4) * 7
        dots.append(f'<circle cx="{px(x):.1f}" cy="{y}" r="3.5" fill="#2b6cb0" '
                    f'fill-opacity="0.75"><title>{html.escape(name)}: {_fmt(x)}</title></circle>')
    med = statistics.median(xs)
    return (f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" '
            f'role="img"><line x1="{pad}" y1="44" x2="{width - pad}" y2="44" stroke="#999"/>'
            f'<line x1="{px(med):.1f}" y1="8" x2="{px(med):.1f}" y2="46" stroke="#c05621" '
            f'stroke-width="2"><title>median {_fmt(med)}</title></line>{"".join(dots)}'
            f'<text x="{pad}" y="60" font-size="10">{_fmt(lo)}</text>'
            f'<text x="{width - pad}" y="60" font-size="10" text-anchor="end">{_fmt(hi)}</text>'
            "</svg>")


def build_cohort_html(table: Any, *, title: str = "imunav batch") -> str:
    """The cohort page of a summary table (:func:`imunav.batch.summary.summary_table`)."""
    names = table.column_names
    data = {c: table.column(c).to_pylist() for c in names}
    n = table.num_rows
    status = data.get("status", ["ok"] * n)
    run = data.get("name", [str(i) for i in range(n)])
    fusion = [c for c in names if c.startswith("fusion.")
              and any(_finite(v) for v in data[c])]
    cols = [(c, h) for c, h in TABLE_COLUMNS if c in data] + [(c, c) for c in fusion]
    esc = html.escape
    counts = {s: sum(x == s for x in status) for s in ("ok", "doubtful", "failed")}
    reused = sum(bool(v) for v in data.get("reused", []))
    parts = [f"<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>"
             f"<title>{esc(title)}: {n} runs</title><style>{_CSS}</style></head><body>",
             f"<h1>{esc(title)}: {n} runs</h1><p class='counts'>"
             + "".join(f"<span class='{s}'>{counts[s]} {s}</span>" for s in counts)
             + f"<span>{reused} reused from an earlier invocation</span></p>"]
    # the table
    parts.append("<h2>Runs</h2><p>Click a column header to sort by it. "
                 "Every number of every run is in <code>summary.csv</code>.</p>"
                 "<table class='runs' id='runs'><thead><tr><th>run</th>"
                 + "".join(f"<th title='{esc(c)}'>{esc(h)}</th>" for c, h in cols)
                 + "</tr></thead><tbody>")
    reports = data.get("report", [""] * n)
    for i in range(n):
        link = (f"<a href='{esc(reports[i])}'>{esc(run[i])}</a>" if reports[i]
                else esc(run[i]))
        cells = [f"<td data-v='{esc(run[i])}'>{link}</td>"]
        for c, _ in cols:
            v = data[c][i]
            sort_v = "" if v is None or (isinstance(v, float) and math.isnan(v)) else (
                str(int(v)) if isinstance(v, bool) else str(v))
            cls = f" class='{esc(str(v))} txt'" if c == "status" else (
                " class='txt'" if isinstance(v, str) else "")
            cells.append(f"<td data-v='{esc(sort_v)}'{cls}>{esc(_fmt(v))}</td>")
        parts.append(f"<tr data-run='{esc(run[i])}'>{''.join(cells)}</tr>")
    parts.append("</tbody></table>")
    # distributions
    figs = []
    for c in [*DISTRIBUTION_COLUMNS, *fusion]:
        if c not in data:
            continue
        vals = [(run[i], float(v)) for i, v in enumerate(data[c]) if _finite(v)]
        if not vals:
            continue
        label = dict(cols).get(c, c)
        figs.append(f"<figure data-column='{esc(c)}'>{_strip_svg(vals)}<figcaption>"
                    f"{esc(label)}: {len(vals)} runs</figcaption></figure>")
    parts.append("<h2>Distributions</h2>"
                 + (f"<div class='dist'>{''.join(figs)}</div>" if figs
                    else "<p>No run gave these numbers.</p>"))
    # doubtful runs
    why = data.get("doubtful_reasons", [""] * n)
    doubt = [i for i in range(n) if status[i] == "doubtful"]
    parts.append(f"<h2>Doubtful runs ({len(doubt)})</h2>")
    if doubt:
        parts.append("<ul id='doubtful'>" + "".join(
            f"<li><b>{esc(run[i])}</b>: {esc(why[i] or 'flagged by its quality checks')}</li>"
            for i in doubt) + "</ul>")
    else:
        parts.append("<p>None: no analysed run is flagged by its own checks.</p>")
    # failures grouped by reason
    reason = data.get("reason", [""] * n)
    error = data.get("error", [""] * n)
    groups: dict[str, list[int]] = {}
    for i in range(n):
        if status[i] == "failed":
            groups.setdefault(reason[i] or error[i] or "unknown", []).append(i)
    parts.append(f"<h2>Failures ({sum(map(len, groups.values()))}), by reason</h2>")
    if groups:
        parts.append("<div id='failures'>")
        for r, idx in sorted(groups.items(), key=lambda kv: (-len(kv[1]), kv[0])):
            parts.append(f"<h3 class='failed'>{len(idx)} &times; {esc(r)}</h3><ul>" + "".join(
                f"<li><b>{esc(run[i])}</b>: {esc(error[i])}</li>" for i in idx) + "</ul>")
        parts.append("</div>")
    else:
        parts.append("<p>None: every run was analysed.</p>")
    parts.append(f"<script>{_JS}</script></body></html>")
    return "\n".join(parts)
