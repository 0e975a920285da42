"""Behaviour unchanged: ``metrics.json`` of the demo and of the shared real Ruggles drive
against numbers recorded once from an earlier version.

The reference (``tests/data/metrics_reference.json``: derived numbers only, never the
recording) comes from the code before the pipeline was restructured (issue 13), with
``imunav demo`` and ``imunav analyze`` of the Ruggles circles bag and driving CSV + GPS
bag: first commit 31a636d (the restructured code gave its numbers, every field), then
main at 3fc7574 (31a636d plus the quality checks, the velocity's held-out choice and the
import's inference texts, merged in parallel: only new fields and one inference sentence
differ from 31a636d), which the restructured code merged with main reproduces; since
then regenerated for the other developers' intended changes (the tilt choice, the GPS/INS
filter's new ``fusion.*`` fields and stage: every other field unchanged). Every
field is compared on its own, numbers to 1e-9 relative, and a failure lists each field
that moved with both values.

When a change of behaviour is intended (a new automatic choice, a new field), regenerate
the reference in one place and say why in the commit::

    .venv/bin/python tests/test_metrics_reference.py --update   # demo and, if present, Ruggles

Fields that cannot be equal between runs are in :data:`IGNORED`: wall times, the version,
and where the data folder is (the file names are kept).
"""

from __future__ import annotations

import json
import math
import re
import sys
from pathlib import Path

import pytest

if __package__ in (None, ""):  # run as a script (--update): conftest is a sibling
    sys.path.insert(0, str(Path(__file__).resolve().parent))

from conftest import real_path
from imunav.cli import main

REFERENCE = Path(__file__).resolve().parent / "data" / "metrics_reference.json"
"""The one file holding the reference numbers (``{"demo": {...}, "ruggles": {...}}``)."""

REL_TOL = 1e-9
ABS_TOL = 1e-12
"""Numbers equal when within REL_TOL relative (ABS_TOL absolute, for values near 0)."""

IGNORED = (
    r"imunav_version",
    r"analysis_seconds",
    r"import_seconds",
    r"stages\.[a-z_]+\.seconds",
)
"""Flattened keys (regular expressions, whole key) that are not compared."""

RUGGLES = ("ruggles-2024-ros1/circles/circle_imu.bag",
           ("ruggles-2024-ros1/driving/town_imu.csv", "ruggles-2024-ros1/driving/town_gps.bag"))


def flatten(x, prefix: str = "") -> dict[str, object]:
    """Nested JSON -> {"a.b[2].c": leaf}; paths of input files reduced to their names
    (the data folder differs between machines)."""
    out: dict[str, object] = {}
    if isinstance(x, dict):
        for k, v in x.items():
            out.update(flatten(v, f"{prefix}.{k}" if prefix else str(k)))
    elif isinstance(x, list):
        if not x:
            out[prefix] = []
        for i, v in enumerate(x):
            out.update(flatten(v, f"{prefix}[{i}]"))
    else:
        if isinstance(x, str) and re.search(r"(^|\.)(sources\[\d+\]|source)$", prefix):
            x = Path(x).name
        out[prefix] = x
    return out


def _ignored(key: str) -> bool:
    return any(re.fullmatch(p, key) for p in IGNORED)


def differences(expected: dict, got: dict) -> list[str]:
    """One line per field that differs (missing, new, other value)."""
    exp = {k: v for k, v in flatten(expected).items() if not _ignored(k)}
    new = {k: v for k, v in flatten(got).items() if not _ignored(k)}
    lines = []
    for k in sorted(exp.keys() | new.keys()):
        if k not in new:
            lines.append(f"{k}: missing now (was {exp[k]!r})")
        elif k not in exp:
            lines.append(f"{k}: new field {new[k]!r} (not in the reference)")
        elif not _same(exp[k], new[k]):
            lines.append(f"{k}: {exp[k]!r} before, {new[k]!r} now")
    return lines


def _same(a, b) -> bool:
    num = (int, float)
    if isinstance(a, num) and isinstance(b, num) and not isinstance(a, bool) \
            and not isinstance(b, bool):
        return math.isclose(a, b, rel_tol=REL_TOL, abs_tol=ABS_TOL)
    return a == b


def demo_metrics(out: Path) -> dict:
    """metrics.json of ``imunav demo`` (no report: the metrics are the same)."""
    assert main(["demo", "-o", str(out), "--no-report", "-q"]) == 0
    return json.loads((out / "metrics.json").read_text(encoding="utf-8"))


def ruggles_metrics(out: Path) -> dict:
    circles = real_path(RUGGLES[0])
    driving = [real_path(p) for p in RUGGLES[1]]
    assert main(["analyze", "--circles", str(circles), "--driving", *map(str, driving),
                 "-o", str(out), "--no-report", "-q"]) == 0
    return json.loads((out / "metrics.json").read_text(encoding="utf-8"))


def _reference(name: str) -> dict:
    return json.loads(REFERENCE.read_text(encoding="utf-8"))[name]


def _check(name: str, got: dict) -> None:
    diff = differences(_reference(name), got)
    assert not diff, (f"{name}: {len(diff)} fields of metrics.json differ from "
                      f"{REFERENCE.name} (regenerate it with --update if intended):\n  "
                      + "\n  ".join(diff))


def test_demo_metrics_equal_the_reference(tmp_path):
    _check("demo", demo_metrics(tmp_path / "demo"))


def test_ruggles_metrics_equal_the_reference(tmp_path):
    _check("ruggles", ruggles_metrics(tmp_path / "ruggles"))


def test_the_comparison_finds_a_changed_field():
    """The comparison itself: a number moved by 1e-8 relative, a changed string, a
    dropped and an added field are each reported; a wall time and the data folder not."""
    ref = _reference("demo")
    got = json.loads(json.dumps(ref))
    got["analysis_seconds"] = 1e6
    got["inputs"]["driving"]["sources"] = ["/elsewhere/" + Path(s).name
                                           for s in got["inputs"]["driving"]["sources"]]
    assert differences(ref, got) == []
    got["velocity"]["rms_vs_gps_mps"] *= 1 + 1e-8
    got["velocity"]["method"] = "lab"
    del got["dynamics"]["x_c_m"]
    got["heading"]["new"] = 1.0
    diff = differences(ref, got)
    assert [d.split(":")[0] for d in diff] == [
        "dynamics.x_c_m", "heading.new", "velocity.method", "velocity.rms_vs_gps_mps"]


def _update() -> None:  # pragma: no cover - run by hand
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        data = {"demo": demo_metrics(Path(tmp) / "demo")}
        try:
            data["ruggles"] = ruggles_metrics(Path(tmp) / "ruggles")
        except pytest.skip.Exception:
            data["ruggles"] = _reference("ruggles")
            print("Ruggles drive absent: its reference kept", file=sys.stderr)
    REFERENCE.write_text(json.dumps(data, indent=1, sort_keys=True) + "\n", encoding="utf-8")
    print(f"wrote {REFERENCE}")


if __name__ == "__main__" and "--update" in sys.argv:  # pragma: no cover
    _update()
