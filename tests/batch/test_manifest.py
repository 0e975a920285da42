"""The batch manifest (CSV and TOML) and ``--discover``: round trips, errors, pairing."""

from __future__ import annotations

import string
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from conftest import DATA_DIR
from imunav.batch import (
    Manifest,
    ManifestError,
    RunSpec,
    discover,
    manifest_csv_text,
    parse_manifest_csv,
    parse_manifest_toml,
    read_manifest,
)
from imunav.cli import main


def test_csv_manifest_resolves_paths_and_splits_files(tmp_path):
    text = ("name,circles,driving,options\n"
            "# a comment line\n"
            "team1,c/imu.bag,d/imu.csv;d/gps.bag,--mag-units gauss --msg-dir 'my msgs'\n"
            "team2,/abs/c.bag,/abs/d.bag,\n")
    m = parse_manifest_csv(text, base_dir=tmp_path)
    assert [r.name for r in m.runs] == ["team1", "team2"]
    t1 = m.runs[0]
    assert t1.circles == (str(tmp_path / "c/imu.bag"),)
    assert t1.driving == (str(tmp_path / "d/imu.csv"), str(tmp_path / "d/gps.bag"))
    # a path option's value is made absolute like the files (workers may run elsewhere)
    assert t1.options == ("--mag-units", "gauss", "--msg-dir", str(tmp_path / "my msgs"))
    assert m.runs[1].circles == ("/abs/c.bag",) and m.runs[1].options == ()


def test_toml_manifest_same_fields(tmp_path):
    p = tmp_path / "runs.toml"
    p.write_text('[[run]]\nname = "a"\ncircles = "c.bag"\ndriving = ["d.csv", "g.bag"]\n'
                 'options = ["--model", "2d"]\n\n[[run]]\nname = "b"\ncircles = "c2.bag"\n'
                 'driving = "d2.bag"\noptions = "--no-ahrs"\n')
    m = read_manifest(p)
    assert m.runs[0] == RunSpec("a", (str(tmp_path / "c.bag"),),
                                (str(tmp_path / "d.csv"), str(tmp_path / "g.bag")),
                                ("--model", "2d"))
    assert m.runs[1].options == ("--no-ahrs",)


@pytest.mark.parametrize("text, needle", [
    ("name,circles\nx,c.bag\n", "lacks driving"),
    ("name,circles,driving\nx,c.bag,d.bag\nx,c.bag,d.bag\n", "used twice"),
    ("name,circles,driving\nbad/name,c.bag,d.bag\n", "not usable as a folder"),
    ("name,circles,driving\nx,c.bag,\n", "no driving file"),
    ("name,circles,driving,options\nx,c.bag,d.bag,-o elsewhere\n", "may not set -o"),
    ("name,circles,driving,options\nx,c.bag,d.bag,--msg-dir 'open\n", "options"),
    ("", "empty"),
])
def test_csv_manifest_errors_name_the_line(text, needle):
    with pytest.raises(ManifestError, match=needle):
        parse_manifest_csv(text, source="m.csv")


def test_path_options_made_absolute():
    from imunav.batch.manifest import absolute_path_options

    got = absolute_path_options(["--msg-dir", "m", "--allan=a.json", "--model", "2d",
                                 "--msg-dir", "/abs"], "/base")
    assert got == ("--msg-dir", "/base/m", "--allan=/base/a.json", "--model", "2d",
                   "--msg-dir", "/abs")


def test_toml_errors():
    with pytest.raises(ManifestError, match="not TOML"):
        parse_manifest_toml("[[run]\n", source="m.toml")
    with pytest.raises(ManifestError, match="no \\[\\[run\\]\\] tables"):
        parse_manifest_toml("title = 'x'\n", source="m.toml")
    with pytest.raises(ManifestError, match="unknown field"):
        parse_manifest_toml('[[run]]\nname="a"\ncircles="c"\ndriving="d"\nspeed=3\n')


_name = st.text(string.ascii_letters + string.digits + "._+-", min_size=1, max_size=20).filter(
    lambda s: s[0].isalnum())
_path = st.text(string.ascii_letters + string.digits + " ,;_-", min_size=1, max_size=12).map(
    lambda s: "/data/" + s.replace(";", "_").strip() + "x.bag")
_opt = st.lists(st.sampled_from(["--no-ahrs", "--model", "2d", "--msg-dir", "a b", "it's"]),
                max_size=4)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(_name, st.lists(_path, min_size=1, max_size=3),
                          st.lists(_path, min_size=1, max_size=3), _opt),
                max_size=5, unique_by=lambda r: r[0]))
def test_csv_round_trip(rows):
    """manifest_csv_text -> parse_manifest_csv gives the runs back (quoting of commas,
    spaces and quotes in paths and options included)."""
    runs = tuple(RunSpec(n, tuple(c), tuple(d), tuple(o)) for n, c, d, o in rows)
    if not runs:
        return
    back = parse_manifest_csv(manifest_csv_text(runs))
    assert back.runs == runs


def test_duplicate_names_refused_in_python():
    r = RunSpec("a", ("c",), ("d",))
    with pytest.raises(ManifestError, match="twice"):
        Manifest((r, r))


def _touch(p: Path) -> None:
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_bytes(b"x")


def test_discover_pairs_by_name_and_lists_the_rest(tmp_path, capsys):
    root = tmp_path / "term"
    _touch(root / "team1" / "circles_imu.bag")
    _touch(root / "team1" / "circles_gps.bag")
    _touch(root / "team1" / "circles_imu.csv")  # the team's flattening of the same bag
    _touch(root / "team1" / "driving" / "town_imu.csv")
    _touch(root / "team1" / "driving" / "town_gps.bag")
    _touch(root / "team2" / "circle" / "metadata.yaml")  # a ROS 2 bag folder
    _touch(root / "team2" / "circle" / "circle_0.mcap")
    _touch(root / "team2" / "drive" / "metadata.yaml")
    _touch(root / "team2" / "drive" / "drive_0.mcap")
    _touch(root / "team3" / "gpsdriving1.csv")  # a drive without circles
    _touch(root / "team3" / "notes.txt")
    _touch(root / "msg" / "Vectornav.msg")  # not a recording
    found = discover(root)
    runs = {r.name: r for r in found.manifest.runs}
    assert set(runs) == {"team1", "team2"}
    t1 = runs["team1"]
    assert [Path(p).name for p in t1.circles] == ["circles_gps.bag", "circles_imu.bag"]
    assert [Path(p).name for p in t1.driving] == ["town_gps.bag", "town_imu.csv"]
    assert [Path(p).name for p in runs["team2"].circles] == ["circle"]
    why = {Path(p).name: w for p, w in found.unpaired}
    assert "another format" in why["circles_imu.csv"]
    assert "without a circles recording" in why["gpsdriving1.csv"]
    assert "neither circles nor driving" in why["notes.txt"]
    assert "Vectornav.msg" not in why
    # the CLI prints the same manifest (readable back) and the list on stderr
    assert main(["batch", "--discover", str(root)]) == 0
    out, err = capsys.readouterr()
    back = parse_manifest_csv(out)
    assert back.runs == found.manifest.runs
    assert "2 runs paired" in err and "gpsdriving1.csv" in err


def test_discover_real_lab_folder():
    root = DATA_DIR / "ruggles-2024-ros1"
    if not root.is_dir():
        pytest.skip(f"real recording {root} is absent (set IMUNAV_DATA to the shared/data "
                    "folder)")
    found = discover(root)
    assert len(found.manifest.runs) == 1
    r = found.manifest.runs[0]
    assert sorted(Path(p).name for p in r.circles) == ["circle_gps.bag", "circle_imu.bag"]
    assert sorted(Path(p).name for p in r.driving) == ["town_gps.bag", "town_imu.csv"]


def test_cli_errors_are_one_line(tmp_path, capsys):
    assert main(["batch", str(tmp_path / "none.csv"), "-o", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "cannot read the manifest" in err
    assert main(["batch", "-o", str(tmp_path / "o")]) == 2
    assert "no MANIFEST" in capsys.readouterr().err
    m = tmp_path / "m.csv"
    m.write_text("name,circles,driving\na,c.bag,d.bag\n")
    assert main(["batch", str(m), "-o", str(tmp_path / "o"), "--workers", "0"]) == 2
    assert "--workers" in capsys.readouterr().err
