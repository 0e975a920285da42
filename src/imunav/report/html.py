"""The self-contained HTML report, built by one pure function.

:func:`build_html` takes a :class:`ReportDoc` (text, tables and PNG bytes) and returns one
HTML string: figures are embedded as base64 ``data:`` URIs, the style sheet is inline and
there is no script, no font, no CDN: the file opens offline, in any browser, forever.
Nothing here touches files; :mod:`imunav.analyze` writes the string.

Every piece of user text is escaped; a paragraph may mark spans with ``**bold**`` (the one
markup it understands) so that findings can stress their conclusion.
"""

from __future__ import annotations

import base64
import html
import re
from collections.abc import Mapping
from dataclasses import dataclass, field, replace

__all__ = ["FigureBlock", "Table", "Section", "ReportDoc", "build_html", "with_figures"]



@dataclass(frozen=True)
class FigureBlock:
    """One figure of the report with the sentence that reads it."""

    key: str
    """File stem and HTML id, e.g. ``'fig0_mag_xy'`` (letters, digits, ``_`` and ``-``)."""
    title: str
    """Heading shown above the figure, e.g. 'Magnetometer X-Y before and after correction'."""
    caption: str
    """The sentence(s) reading the figure, with this run's numbers."""
    png: bytes | None = None
    """The rendered PNG, or None when the figure could not be made."""
    missing_reason: str = ""
    """Why there is no figure (shown instead of it) when ``png`` is None."""


@dataclass(frozen=True)
class Table:
    """A small table of text cells."""

    header: tuple[str, ...]
    rows: tuple[tuple[str, ...], ...]
    caption: str = ""


@dataclass(frozen=True)
class Section:
    """A titled part of the report: paragraphs, then tables, then figures."""

    id: str
    """HTML anchor (letters, digits, ``_`` and ``-``)."""
    title: str
    paragraphs: tuple[str, ...] = ()
    tables: tuple[Table, ...] = ()
    figures: tuple[FigureBlock, ...] = ()
    bullets: tuple[str, ...] = ()
    """A bulleted list shown after the paragraphs."""


@dataclass(frozen=True)
class ReportDoc:
    """Everything the report shows, in order."""

    title: str
    subtitle: str = ""
    summary: tuple[str, ...] = ()
    """The key conclusions, shown in a box at the top."""
    sections: tuple[Section, ...] = ()
    footer: str = ""
    notices: tuple[str, ...] = field(default_factory=tuple)
    """Warnings shown prominently at the top (missing stages, no GPS, import warnings)."""


_ID_RE = re.compile(r"^[A-Za-z][A-Za-z0-9_-]*$")

_CSS = """
:root { --fg:#1b1f24; --muted:#59636e; --line:#d0d7de; --accent:#0a5cad; --warn:#9a6700;
        --warnbg:#fff8c5; --okbg:#eef6ff; }
* { box-sizing: border-box; }
body { font: 15px/1.5 -apple-system, "Segoe UI", Roboto, "Helvetica Neue", Arial, sans-serif;
       color: var(--fg); margin: 0; background: #fff; }
main { max-width: 1060px; margin: 0 auto; padding: 24px 20px 60px; }
h1 { font-size: 26px; margin: 0 0 4px; }
h2 { font-size: 20px; margin: 36px 0 8px; padding-bottom: 4px; border-bottom: 1px solid var(--line); }
h3 { font-size: 16px; margin: 22px 0 6px; }
.subtitle { color: var(--muted); margin: 0 0 16px; }
nav { font-size: 14px; margin: 8px 0 18px; }
nav a { color: var(--accent); text-decoration: none; margin-right: 14px; white-space: nowrap; }
.summary { background: var(--okbg); border: 1px solid #b6d4fe; border-radius: 6px;
           padding: 10px 16px; }
.summary li { margin: 3px 0; }
.notice { background: var(--warnbg); border: 1px solid #d4a72c; border-radius: 6px;
          padding: 8px 14px; margin: 8px 0; color: #4d3800; }
figure { margin: 14px 0 26px; }
figure img { display: block; max-width: 100%; height: auto; border: 1px solid var(--line);
             border-radius: 4px; }
figcaption { color: var(--fg); font-size: 14px; margin-top: 6px; }
.missing { border: 1px dashed var(--warn); color: #4d3800; background: var(--warnbg);
           border-radius: 4px; padding: 16px; }
table { border-collapse: collapse; margin: 10px 0 16px; font-size: 14px; display: block;
        overflow-x: auto; max-width: 100%; }
th, td { border: 1px solid var(--line); padding: 4px 10px; text-align: left; vertical-align: top; }
th { background: #f6f8fa; }
td.num { text-align: right; font-variant-numeric: tabular-nums; }
caption { caption-side: bottom; color: var(--muted); font-size: 13px; text-align: left; padding-top: 4px; }
footer { color: var(--muted); font-size: 13px; margin-top: 40px; border-top: 1px solid var(--line);
         padding-top: 8px; }
code { font-family: ui-monospace, SFMono-Regular, Menlo, Consolas, monospace; font-size: 13px; }
"""

_NUM_RE = re.compile(r"^[-+]?(\d[\d,]*\.?\d*|\.\d+)([eE][-+]?\d+)?\s*%?$")


def _text(s: str) -> str:
    """Escape ``s`` and turn ``**x**`` into ``<strong>x</strong>`` and ```x``` into code."""
    out = html.escape(s, quote=False)
    out = re.sub(r"\*\*(.+?)\*\*", r"<strong>\1</strong>", out)
    out = re.sub(r"`([^`]+)`", r"<code>\1</code>", out)
    return out


def _check_id(s: str) -> str:
    if not _ID_RE.match(s):
        raise ValueError(f"report id {s!r} must start with a letter and hold only [A-Za-z0-9_-]")
    return s


def _table(t: Table) -> str:
    parts = ["<table>"]
    if t.caption:
        parts.append(f"<caption>{_text(t.caption)}</caption>")
    parts.append("<thead><tr>" + "".join(f"<th>{_text(h)}</th>" for h in t.header) + "</tr></thead>")
    parts.append("<tbody>")
    for row in t.rows:
        cells = []
        for c in row:
            cls = ' class="num"' if _NUM_RE.match(c.strip() or "x") else ""
            cells.append(f"<td{cls}>{_text(c)}</td>")
        parts.append("<tr>" + "".join(cells) + "</tr>")
    parts.append("</tbody></table>")
    return "\n".join(parts)


def with_figures(doc: ReportDoc, blocks: Mapping[str, FigureBlock]) -> ReportDoc:
    """``doc`` with each figure block whose key is in ``blocks`` replaced by that block
    (figures drawn by another process while the document was made)."""
    return replace(doc, sections=tuple(
        replace(sec, figures=tuple(blocks.get(f.key, f) for f in sec.figures))
        for sec in doc.sections))


def _figure(f: FigureBlock) -> str:
    fid = _check_id(f.key)
    head = f'<figure id="{fid}">\n<h3>{_text(f.title)}</h3>'
    if f.png is not None:
        if not f.png.startswith(b"\x89PNG\r\n\x1a\n"):
            raise ValueError(f"figure {f.key!r}: the bytes are not a PNG image")
        data = base64.b64encode(f.png).decode("ascii")
        body = (
            f'<img src="data:image/png;base64,{data}" alt="{html.escape(f.title)}" '
            f'data-figure="{fid}">'
        )
    else:
        reason = f.missing_reason or "this figure could not be made"
        body = f'<div class="missing" data-missing="{fid}">Not shown: {_text(reason)}</div>'
    cap = f"<figcaption>{_text(f.caption)}</figcaption>" if f.caption else ""
    return f"{head}\n{body}\n{cap}\n</figure>"


def _section(s: Section) -> str:
    sid = _check_id(s.id)
    parts = [f'<section id="{sid}">', f"<h2>{_text(s.title)}</h2>"]
    parts += [f"<p>{_text(p)}</p>" for p in s.paragraphs]
    if s.bullets:
        parts.append("<ul>" + "".join(f"<li>{_text(b)}</li>" for b in s.bullets) + "</ul>")
    parts += [_table(t) for t in s.tables]
    parts += [_figure(f) for f in s.figures]
    parts.append("</section>")
    return "\n".join(parts)


def build_html(doc: ReportDoc) -> str:
    """The whole report as one self-contained HTML5 string (UTF-8, no external resource).

    Raises ``ValueError`` on a malformed id or non-PNG figure bytes (a programming error,
    not a user error).
    """
    ids = [s.id for s in doc.sections] + [f.key for s in doc.sections for f in s.figures]
    dup = {i for i in ids if ids.count(i) > 1}
    if dup:
        raise ValueError(f"duplicate report ids: {sorted(dup)}")
    nav = " ".join(f'<a href="#{_check_id(s.id)}">{_text(s.title)}</a>' for s in doc.sections)
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en">',
        "<head>",
        '<meta charset="utf-8">',
        '<meta name="viewport" content="width=device-width, initial-scale=1">',
        # No script, no remote resource: forbid them outright.
        '<meta http-equiv="Content-Security-Policy" content="default-src \'none\'; '
        "img-src data:; style-src 'unsafe-inline'\">",
        f"<title>{html.escape(doc.title)}</title>",
        f"<style>{_CSS}</style>",
        "</head>",
        "<body>",
        "<main>",
        f"<h1>{_text(doc.title)}</h1>",
    ]
    if doc.subtitle:
        parts.append(f'<p class="subtitle">{_text(doc.subtitle)}</p>')
    parts += [f'<div class="notice">{_text(n)}</div>' for n in doc.notices]
    if doc.summary:
        parts.append(
            '<div class="summary"><strong>Summary</strong><ul>'
            + "".join(f"<li>{_text(s)}</li>" for s in doc.summary)
            + "</ul></div>"
        )
    if nav:
        parts.append(f"<nav>{nav}</nav>")
    parts += [_section(s) for s in doc.sections]
    if doc.footer:
        parts.append(f"<footer>{_text(doc.footer)}</footer>")
    parts += ["</main>", "</body>", "</html>", ""]
    return "\n".join(parts)
