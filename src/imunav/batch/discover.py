"""``imunav batch --discover DIR``: a manifest from a folder tree of recordings.

Every recording under DIR (a ROS 1 ``.bag``, a ROS 2 bag folder, a ``.mcap`` / ``.db3``
file, a CSV export or a text log) gets a role and a run key from its path:

* role: the nearest path part (the file's own name first, then its folders) that names
  one: ``circle``/``circles`` (and words starting with ``circ``) for the circles run;
  ``driving``, ``drive``, ``town``, ``road``, ``route`` for the driving run;
* key: the path's words without the role words and the sensor words (``imu``, ``gps``,
  ``mag``, ``vn100``, ``nmea``, ...), so ``team3/circles_imu.bag``,
  ``team3/circles_gps.csv`` and ``team3/driving/town_imu.csv`` all have the key
  ``team3``.

The circles and driving recordings of one key make a run. Where one stream exists in
several formats (``circle_imu.bag`` and ``circle_imu.csv``, the team's flattening of the
same messages), the bag is used and the other listed as a duplicate: the importer would
otherwise see two IMUs. Whatever has no role, no partner or is a duplicate is returned in
:attr:`Discovery.unpaired` with the reason.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

from ..errors import ImunavError
from .manifest import Manifest, RunSpec

__all__ = ["Discovery", "discover"]

_CIRCLES = ("circles", "circle", "circling", "circ")
_DRIVING = ("driving", "drive", "drives", "town", "road", "route")
_SENSORS = ("imu", "gps", "mag", "vn100", "vectornav", "nmea", "gnss", "fix", "data")
_SUFFIXES = {".bag": 0, ".mcap": 1, ".db3": 1, ".csv": 3, ".log": 4, ".txt": 4, ".nmea": 4}
"""Recording file suffixes and their preference when one stream exists in several
formats (lower is preferred; a ROS 2 bag folder counts as 1)."""
_WORDS = sorted((*_CIRCLES, *_DRIVING, *_SENSORS), key=len, reverse=True)


@dataclass(frozen=True)
class Discovery:
    """What :func:`discover` found."""

    manifest: Manifest
    unpaired: tuple[tuple[str, str], ...]
    """(path, why it is not in a run), sorted by path."""


def _tokens(text: str) -> list[str]:
    return [t for t in re.split(r"[^a-z0-9]+", text.lower()) if t]


def _role(parts: list[str]) -> str | None:
    for part in reversed(parts):
        toks = _tokens(part)
        # 'gpsdriving' or 'imugoing_in_circles' name their role inside a word
        c = any(w in t for t in toks for w in _CIRCLES)
        d = any(w in t for t in toks for w in _DRIVING)
        if c != d:
            return "circles" if c else "driving"
    return None


def _strip(tok: str) -> str:
    for w in _WORDS:
        tok = tok.replace(w, "")
    return tok


def _sensor(stem: str) -> str:
    toks = _tokens(stem)
    imu = any(("imu" in t or "vn100" in t or "vectornav" in t) for t in toks)
    gps = any(("gps" in t or "nmea" in t or "gnss" in t) for t in toks)
    return "imu" if imu and not gps else "gps" if gps and not imu else "all"


def _recordings(root: Path) -> list[Path]:
    out: list[Path] = []
    bag_dirs: list[Path] = []
    for p in sorted(root.rglob("*")):
        if any(p.is_relative_to(b) for b in bag_dirs):
            continue
        if p.is_dir() and (p / "metadata.yaml").is_file():
            bag_dirs.append(p)
            out.append(p)
        elif p.is_file() and p.suffix.lower() in _SUFFIXES:
            out.append(p)
    return out


def discover(root: str | Path) -> Discovery:
    """Pair the circles and driving recordings under ``root`` into a manifest."""
    base = Path(root)
    if not base.is_dir():
        raise ImunavError(f"--discover {base}: not a folder; give the folder that holds the "
                          "recordings")
    groups: dict[tuple[str, str], dict[str, list[Path]]] = {}
    unpaired: list[tuple[str, str]] = []
    for p in _recordings(base):
        rel = p.relative_to(base)
        parts = [*rel.parent.parts, rel.stem if p.is_file() else rel.name]
        role = _role(parts)
        if role is None:
            unpaired.append((str(p), "neither circles nor driving in its name or folders"))
            continue
        key = "-".join(s for s in (_strip(t) for part in parts for t in _tokens(part)) if s)
        groups.setdefault((key or base.name, role), {}).setdefault(
            _sensor(parts[-1]), []).append(p)
    runs: dict[str, dict[str, list[str]]] = {}
    for (key, role), by_sensor in groups.items():
        chosen: list[Path] = []
        if "all" in by_sensor:  # a bag with both streams: it is the recording
            best = sorted(by_sensor["all"], key=_rank)
            chosen.append(best[0])
            dup = best[1:] + [q for s, qs in by_sensor.items() if s != "all" for q in qs]
            unpaired.extend((str(q), f"same {role} run as {best[0].name}; not used") for q in dup)
        else:
            for qs in by_sensor.values():
                qs = sorted(qs, key=_rank)
                chosen.append(qs[0])
                unpaired.extend((str(q), f"the same stream as {qs[0].name} in another "
                                 "format; not used") for q in qs[1:])
        runs.setdefault(key, {})[role] = [str(q) for q in sorted(chosen)]
    specs = []
    for key in sorted(runs):
        r = runs[key]
        if "circles" in r and "driving" in r:
            specs.append(RunSpec(name=_name(key), circles=tuple(r["circles"]),
                                 driving=tuple(r["driving"])))
        else:
            have, lack = ("circles", "driving") if "circles" in r else ("driving", "circles")
            unpaired.extend((q, f"a {have} recording (run {key!r}) without a {lack} recording")
                            for q in r[have])
    return Discovery(Manifest(tuple(specs), source=f"discovered in {base}"),
                     tuple(sorted(unpaired)))


def _rank(p: Path) -> tuple[int, str]:
    return (1 if p.is_dir() else _SUFFIXES.get(p.suffix.lower(), 9), p.name)


def _name(key: str) -> str:
    name = re.sub(r"[^A-Za-z0-9._+-]+", "-", key).strip("-._+")[:100]
    return name or "run"
