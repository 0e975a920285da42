"""The batch manifest: which runs to analyse (a CSV or a TOML file).

A run is a name, the files of its circles recording and the files of its driving
recording (each one or more files of the same run, as ``imunav analyze --circles ...
--driving ...`` takes them), and optionally ``imunav analyze`` options for that run only
(``--mag-units gauss --msg-dir msgs``).

CSV: a header line with the columns ``name,circles,driving`` and optionally ``options``;
several files of one run are separated by ``;``. TOML: ``[[run]]`` tables with the same
keys (``circles`` / ``driving`` a string or a list of strings, ``options`` a string or a
list of argument tokens). Relative paths are relative to the manifest's folder.
"""

from __future__ import annotations

import csv
import io
import re
import shlex
import tomllib
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

from ..errors import ImunavError

__all__ = [
    "ManifestError",
    "RunSpec",
    "Manifest",
    "read_manifest",
    "parse_manifest_csv",
    "parse_manifest_toml",
    "manifest_csv_text",
    "RESERVED_OPTIONS",
    "PATH_OPTIONS",
    "absolute_path_options",
]

RESERVED_OPTIONS = ("-o", "--out", "--circles", "--driving")
"""``imunav analyze`` options a manifest may not set: batch chooses them per run."""

PATH_OPTIONS = ("--msg-dir", "--allan")
"""``imunav analyze`` options whose value is a path: made absolute (relative to the
manifest's folder, or to the current folder on the command line), because the workers
that read them may run elsewhere."""

_NAME_OK = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._+-]{0,99}$")


class ManifestError(ImunavError):
    """A manifest that cannot be read (the message names the file and the line)."""


@dataclass(frozen=True)
class RunSpec:
    """One run of a batch."""

    name: str
    """Unique name; also the folder ``OUT/runs/NAME/`` (letters, digits, ``._+-``)."""
    circles: tuple[str, ...]
    """Files of the going-in-circles recording (absolute paths, or as given when the
    manifest has no folder)."""
    driving: tuple[str, ...]
    """Files of the driving recording."""
    options: tuple[str, ...] = ()
    """``imunav analyze`` argument tokens for this run only (after the batch's own)."""


@dataclass(frozen=True)
class Manifest:
    """The runs of a batch, in manifest order."""

    runs: tuple[RunSpec, ...]
    source: str = ""
    """The manifest file ('' when built in Python)."""

    def __post_init__(self) -> None:
        seen: set[str] = set()
        for r in self.runs:
            if r.name in seen:
                raise ManifestError(f"{self.source or 'manifest'}: the name {r.name!r} is used "
                                    "twice; give every run its own name")
            seen.add(r.name)

    def __len__(self) -> int:
        return len(self.runs)


def _files(value: object, base: Path | None, where: str, key: str) -> tuple[str, ...]:
    if isinstance(value, str):
        items = [v.strip() for v in value.split(";")]
    elif isinstance(value, Sequence) and all(isinstance(v, str) for v in value):
        items = [str(v).strip() for v in value]
    else:
        raise ManifestError(f"{where}: {key} must be a path or a list of paths, "
                            f"not {type(value).__name__}")
    items = [v for v in items if v]
    if not items:
        raise ManifestError(f"{where}: no {key} file; give at least one")
    out = []
    for v in items:
        p = Path(v).expanduser()
        if base is not None and not p.is_absolute():
            p = base / p
        out.append(str(p))
    return tuple(out)


def absolute_path_options(tokens: Sequence[str], base: str | Path) -> tuple[str, ...]:
    """``tokens`` with the values of :data:`PATH_OPTIONS` made absolute against ``base``
    (``--msg-dir DIR`` and ``--msg-dir=DIR`` alike)."""
    out: list[str] = []
    after = False
    for t in tokens:
        flag, eq, val = t.partition("=")
        if after:
            out.append(str(Path(base) / Path(t).expanduser()))
            after = False
        elif flag in PATH_OPTIONS and eq:
            out.append(f"{flag}={Path(base) / Path(val).expanduser()}")
        else:
            out.append(t)
            after = t in PATH_OPTIONS
    return tuple(out)


def _options(value: object, where: str, base: Path | None) -> tuple[str, ...]:
    if value is None or value == "":
        return ()
    if isinstance(value, str):
        try:
            toks = shlex.split(value)
        except ValueError as err:
            raise ManifestError(f"{where}: options {value!r}: {err}") from err
    elif isinstance(value, Sequence) and all(isinstance(v, str) for v in value):
        toks = [str(v) for v in value]
    else:
        raise ManifestError(f"{where}: options must be a string or a list of strings")
    bad = [t for t in toks if t.split("=", 1)[0] in RESERVED_OPTIONS]
    if bad:
        raise ManifestError(f"{where}: options may not set {', '.join(bad)} (batch sets the "
                            "files and OUT/runs/NAME itself)")
    return absolute_path_options(toks, base) if base is not None else tuple(toks)


def _spec(fields: dict, base: Path | None, where: str) -> RunSpec:
    name = str(fields.get("name") or "").strip()
    if not _NAME_OK.match(name):
        raise ManifestError(f"{where}: run name {name!r} is empty or not usable as a folder "
                            "name; use letters, digits and ._+- (at most 100)")
    for key in ("circles", "driving"):
        if fields.get(key) in (None, ""):
            raise ManifestError(f"{where}: run {name!r} has no {key} file")
    unknown = set(fields) - {"name", "circles", "driving", "options"}
    if unknown:
        raise ManifestError(f"{where}: unknown field(s) {', '.join(sorted(unknown))}; "
                            "a run has name, circles, driving and options")
    return RunSpec(name=name,
                   circles=_files(fields["circles"], base, where, "circles"),
                   driving=_files(fields["driving"], base, where, "driving"),
                   options=_options(fields.get("options"), where, base))


def parse_manifest_csv(text: str, *, base_dir: str | Path | None = None,
                       source: str = "manifest.csv") -> Manifest:
    """A manifest from CSV text (header ``name,circles,driving[,options]``)."""
    base = Path(base_dir) if base_dir is not None else None
    rows = list(csv.reader(io.StringIO(text)))
    rows = [(i, r) for i, r in enumerate(rows, 1)
            if r and any(c.strip() for c in r) and not r[0].lstrip().startswith("#")]
    if not rows:
        raise ManifestError(f"{source}: empty; write a header name,circles,driving[,options] "
                            "and one line per run")
    head = [c.strip().lower() for c in rows[0][1]]
    missing = [c for c in ("name", "circles", "driving") if c not in head]
    if missing:
        raise ManifestError(f"{source}: line {rows[0][0]}: the header lacks "
                            f"{', '.join(missing)}; it must name the columns "
                            "name,circles,driving[,options]")
    runs = []
    for lineno, r in rows[1:]:
        where = f"{source}: line {lineno}"
        if len(r) > len(head):
            raise ManifestError(f"{where}: {len(r)} cells for {len(head)} columns (quote a "
                                "cell that contains a comma)")
        fields = {h: c.strip() for h, c in zip(head, r, strict=False)}
        runs.append(_spec(fields, base, where))
    return Manifest(tuple(runs), source=source)


def parse_manifest_toml(text: str, *, base_dir: str | Path | None = None,
                        source: str = "manifest.toml") -> Manifest:
    """A manifest from TOML text (``[[run]]`` tables)."""
    base = Path(base_dir) if base_dir is not None else None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ManifestError(f"{source}: not TOML ({err})") from err
    runs = data.get("run", data.get("runs"))
    if not isinstance(runs, list) or not runs:
        raise ManifestError(f"{source}: no [[run]] tables; write one [[run]] with name, "
                            "circles and driving per run")
    specs = []
    for i, r in enumerate(runs, 1):
        if not isinstance(r, dict):
            raise ManifestError(f"{source}: run {i} is not a table")
        specs.append(_spec(dict(r), base, f"{source}: run {i}"))
    return Manifest(tuple(specs), source=source)


def read_manifest(path: str | Path) -> Manifest:
    """A manifest file: TOML when it ends in ``.toml``, CSV otherwise."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8-sig")
    except OSError as err:
        raise ManifestError(f"{p}: cannot read the manifest ({err.strerror})") from err
    except UnicodeDecodeError as err:
        raise ManifestError(f"{p}: not a text file ({err.reason})") from err
    base = p.resolve().parent
    if p.suffix.lower() == ".toml":
        return parse_manifest_toml(text, base_dir=base, source=str(p))
    return parse_manifest_csv(text, base_dir=base, source=str(p))


def manifest_csv_text(runs: Iterable[RunSpec], *, relative_to: str | Path | None = None) -> str:
    """CSV text of ``runs`` (the format :func:`parse_manifest_csv` reads back); paths are
    written relative to ``relative_to`` where they lie under it."""
    base = Path(relative_to).resolve() if relative_to is not None else None

    def rel(p: str) -> str:
        if base is not None:
            try:
                return str(Path(p).resolve().relative_to(base))
            except ValueError:
                pass
        return p

    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["name", "circles", "driving", "options"])
    for r in runs:
        w.writerow([r.name, ";".join(rel(p) for p in r.circles),
                    ";".join(rel(p) for p in r.driving), shlex.join(r.options)])
    return buf.getvalue()
