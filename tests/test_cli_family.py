"""The CLI as one family: every registered command takes the common options from one place
(``--quiet``, ``--json [PATH]``, and the import options for a command that reads
recordings), and they do what they say: ``--json`` writes the command's result as JSON,
``--quiet`` leaves standard output empty."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest

from imunav.cli import build_parser, main
from imunav.cli._common import COMMON_TITLE, IMPORT_TITLE, add_common_args

NO_RECORDING_READ = {
    "demo": "simulates its two runs",
    "simulate": "writes recordings, reads none",
    "record": "records serial devices",
}
"""The commands without the import options, and why."""


def _subparsers() -> dict[str, argparse.ArgumentParser]:
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(sub.choices)


def _group(p: argparse.ArgumentParser, title: str):
    return next((g for g in p._action_groups if g.title == title), None)


def _signature(group, *, defaults: bool = True) -> list[tuple]:
    """What each option of a group is (``defaults=False``: except its default; batch
    passes only the import options given on to each run, so its defaults are unset)."""
    return [(tuple(a.option_strings), a.dest, a.nargs, a.const,
             a.default if defaults else None, a.help, getattr(a, "choices", None))
            for a in group._group_actions]


def _reference(imports: bool) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser()
    add_common_args(p, imports=imports)
    return p


def test_every_command_has_the_common_options_from_one_place():
    cmds = _subparsers()
    assert {"analyze", "demo", "info", "velocity", "deadreckon", "allan", "batch"} <= set(cmds)
    common = _signature(_group(_reference(False), COMMON_TITLE))
    imports = _signature(_group(_reference(True), IMPORT_TITLE), defaults=False)
    for name, p in cmds.items():
        g = _group(p, COMMON_TITLE)
        assert g is not None, f"imunav {name}: no common options"
        assert _signature(g) == common, f"imunav {name}: its own --quiet/--json"
        opts = {o for a in p._actions for o in a.option_strings}
        assert {"-q", "--quiet", "--json"} <= opts, name
        ig = _group(p, IMPORT_TITLE)
        if name in NO_RECORDING_READ:
            assert ig is None, f"imunav {name} reads no recording: no import options"
        else:
            assert ig is not None, f"imunav {name}: no import options"
            assert _signature(ig, defaults=False) == imports, (
                f"imunav {name}: its own import options")
    assert set(NO_RECORDING_READ) <= set(cmds)


def test_a_new_command_without_them_would_fail_the_check():
    """The check above is not vacuous: a parser built without add_common_args has no
    common group."""
    p = argparse.ArgumentParser()
    p.add_argument("--quiet", action="store_true")
    assert _group(p, COMMON_TITLE) is None


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """A short simulated circles run and drive written as mcap bags by the simulate
    command, with its --json result."""
    root = tmp_path_factory.mktemp("family")
    out = {}
    for scen, dur in (("circles", None), ("driving", "200")):
        args = ["simulate", scen, "-o", str(root / scen), "--json", str(root / f"{scen}.json")]
        if dur:
            args += ["--duration", dur]
        assert main(args) == 0
        res = json.loads((root / f"{scen}.json").read_text())
        assert res["scenario"] == scen and res["imu_samples"] > 1000
        out[scen] = res["files"][:1]  # the mcap bag: IMU and GPS in one recording
    out["root"] = root
    return out


def _json_and_quiet(capsys, argv: list[str]) -> dict:
    """Run ``argv`` with ``--json -`` (stdout is the JSON only) and with ``--quiet``
    (stdout empty); returns the JSON."""
    assert main([*argv, "--json", "-"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert main([*argv, "--quiet"]) == 0
    assert capsys.readouterr().out == ""
    return res


def test_json_and_quiet_do_what_they_say(runs, capsys, tmp_path):
    circles, drive = runs["circles"], runs["driving"]
    info = _json_and_quiet(capsys, ["info", *drive])
    assert {s["kind"] for s in info["streams"]} >= {"imu", "gps"}
    cal = _json_and_quiet(capsys, ["calibrate", *circles, "-o", str(tmp_path / "cal.json")])
    assert cal["calibration"]["format"] == "imunav-mag-calibration"
    vel = _json_and_quiet(capsys, ["velocity", *drive, "-o", str(tmp_path / "v.csv")])
    assert np.isfinite(vel["velocity"]["rms_vs_gps_mps"])
    head = _json_and_quiet(capsys, ["heading", *drive, "--calibration",
                                    str(tmp_path / "cal.json"), "-o", str(tmp_path / "h.csv")])
    assert head["scores_vs_gps_course"] and head["samples"] > 1000
    exp = _json_and_quiet(capsys, ["export", *drive, "-o", str(tmp_path / "tables")])
    assert any(f.endswith("imu.csv") for f in exp["files"])
    # --json PATH writes a file and leaves the text on stdout
    assert main(["info", *drive, "--json", str(tmp_path / "info.json")]) == 0
    assert "imu" in capsys.readouterr().out
    assert json.loads((tmp_path / "info.json").read_text()) == info


def test_json_to_an_unwritable_place_is_a_one_line_error(runs, capsys, tmp_path):
    rc = main(["info", *runs["driving"], "--json", str(tmp_path / "no" / "such" / "x.json")])
    err = capsys.readouterr().err
    assert rc == 2 and len(err.strip().splitlines()) == 1 and "does not exist" in err
