"""What the documentation says about the fusion is what the code does: the defaults table
of docs/fusion.md against :class:`imunav.fusion.FusionSettings`, and the README's
``imunav fuse`` options table against the command's parser (every option documented,
no option documented that the command does not have)."""

from __future__ import annotations

import ast
import dataclasses
import re
from pathlib import Path

import pytest

from imunav.cli import build_parser
from imunav.fusion import FusionSettings

ROOT = Path(__file__).resolve().parents[2]
NOT_IN_TABLE = {"noise", "mount", "lever_arm_v_m", "latency_s", "withhold", "mag_calibration",
                "declination_deg", "init_sigma"}
"""Fields that are inputs of one drive (given with an option or measured), not defaults
of the table (``init_sigma`` has its own sentence)."""


def _defaults_table() -> dict[str, object]:
    text = (ROOT / "docs" / "fusion.md").read_text(encoding="utf-8")
    rows = re.findall(r"^\| `(\w+)` \| `([^`]*)` \|", text, flags=re.MULTILINE)
    assert rows, "docs/fusion.md has no defaults table"
    return {name: ast.literal_eval(value) for name, value in rows}


def test_docs_defaults_are_the_settings_defaults():
    table = _defaults_table()
    s = FusionSettings()
    fields = {f.name for f in dataclasses.fields(FusionSettings)}
    assert set(table) <= fields, set(table) - fields  # no field that does not exist
    missing = fields - NOT_IN_TABLE - set(table)
    assert not missing, f"docs/fusion.md's defaults table lacks {sorted(missing)}"
    for name, value in table.items():
        assert getattr(s, name) == pytest.approx(value) if isinstance(value, float) else \
            getattr(s, name) == value, (name, value, getattr(s, name))


def _fuse_options() -> set[str]:
    parser = build_parser()
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    fuse = sub.choices["fuse"]
    common = {"--quiet", "--json", "--help"}
    opts = set()
    for action in fuse._actions:
        longs = [o for o in action.option_strings if o.startswith("--")]
        if longs and action.container.title != "common options" and longs[0] not in common:
            opts.add(longs[0])
    return opts


def test_readme_lists_every_fuse_option():
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    a = text.index("## GPS-aided inertial navigation: `imunav fuse`")
    section = text[a:text.index("\n## ", a + 10)]
    documented = set(re.findall(r"^\| `(--[a-z-]+)", section, flags=re.MULTILINE))
    own = {o for o in _fuse_options() if o not in _import_options()}
    assert own, "no options found on the fuse parser"
    assert own <= documented, f"README's imunav fuse table lacks {sorted(own - documented)}"
    assert documented <= own, f"README documents {sorted(documented - own)}, not options"


def _import_options() -> set[str]:
    """The import options every reading command shares (documented once, elsewhere)."""
    parser = build_parser()
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    info = sub.choices["info"]
    return {o for a in info._actions for o in a.option_strings if o.startswith("--")}
