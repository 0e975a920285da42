"""The CLI's own mechanisms: output checks before work, one-line errors and warnings."""

import sys
import warnings

import pytest

from imunav.cli import build_parser, main
from imunav.cli import check_output_path as check
from imunav.errors import ImunavError


def test_every_command_registers_and_has_help(capsys):
    parser = build_parser()
    names = set(parser._subparsers._group_actions[0].choices)  # noqa: SLF001
    assert {"demo", "analyze", "info", "export", "simulate", "calibrate", "heading",
            "velocity", "deadreckon", "allan"} <= names
    for name in sorted(names):
        with pytest.raises(SystemExit) as e:
            main([name, "--help"])
        assert e.value.code == 0
        assert name in capsys.readouterr().out


def test_output_file_in_missing_folder_is_refused_before_work(tmp_path, capsys):
    missing = tmp_path / "nope" / "cal.json"
    # the input does not exist either: the output check comes first, before any reading
    rc = main(["calibrate", str(tmp_path / "no-such-input.bag"), "-o", str(missing)])
    err = capsys.readouterr().err
    assert rc == 2
    assert len(err.strip().splitlines()) == 1
    assert "does not exist" in err and "-o" in err and "Traceback" not in err


def test_output_checks(tmp_path):
    f = tmp_path / "a.txt"
    f.write_text("x")
    with pytest.raises(ImunavError, match="is a file"):
        check(f, "dir")
    with pytest.raises(ImunavError, match="is a folder"):
        check(tmp_path, "file")
    check(tmp_path / "new" / "deeper", "dir")  # creatable
    check(tmp_path / "out.csv", "file")
    with pytest.raises(ImunavError, match="not a writable folder"):
        check(f / "sub", "dir")


def _fake_cli(monkeypatch, run):
    import argparse

    import imunav.cli as cli

    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers(dest="command")
    sub.add_parser("fake").set_defaults(func=run)
    monkeypatch.setattr(cli, "build_parser", lambda: parser)
    return cli


def test_os_errors_become_one_line(tmp_path, capsys, monkeypatch):
    def run(args):
        raise PermissionError(13, "Permission denied", str(tmp_path / "x"))

    cli = _fake_cli(monkeypatch, run)
    assert cli.main(["fake"]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1
    assert "Permission denied" in err and str(tmp_path / "x") in err and "Traceback" not in err


def test_library_warnings_are_one_line(capsys, monkeypatch):
    def run(args):
        warnings.warn("something odd\nover two lines", RuntimeWarning, stacklevel=1)
        return 0

    cli = _fake_cli(monkeypatch, run)
    with warnings.catch_warnings():
        warnings.simplefilter("always")
        assert cli.main(["fake"]) == 0
    err = capsys.readouterr().err
    assert err.strip() == "imunav: warning: something odd over two lines"


@pytest.mark.parametrize(
    "argv, flag",
    [
        (["deadreckon", "x.csv", "--horizon", "-5"], "--horizon"),
        (["deadreckon", "x.csv", "--declination", "400"], "--declination"),
        (["deadreckon", "x.csv", "--every", "abc"], "--every"),
        (["analyze", "--circles", "c.bag", "--driving", "d.csv", "-o", "out",
          "--declination", "400"], "--declination"),
    ],
)
def test_bad_numeric_options_are_one_line_before_any_work(argv, flag, capsys, tmp_path,
                                                          monkeypatch):
    monkeypatch.chdir(tmp_path)  # the inputs do not exist: the option check comes first
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and flag in err and "Traceback" not in err


def _entry(code: str, *args: str):
    import os
    import subprocess

    # block-buffered standard streams, as a user's pipe has them (not PYTHONUNBUFFERED)
    env = {k: v for k, v in os.environ.items() if k != "PYTHONUNBUFFERED"}
    return subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True,
                          timeout=300, env=env)


def test_the_console_entry_flushes_runs_atexit_and_keeps_the_exit_code():
    # entry() leaves with os._exit (no interpreter teardown): what it prints, what an
    # atexit handler prints after it and the exit code must all still arrive
    code = ("import atexit, sys; atexit.register(lambda: print('atexit ran'));"
            "sys.argv = ['imunav', *sys.argv[1:]]; from imunav.cli import entry; entry()")
    r = _entry(code, "info", "/nonexistent/run.bag")
    assert r.returncode == 2
    assert "/nonexistent/run.bag" in r.stderr and r.stdout == "atexit ran\n"


def test_the_console_entry_delivers_a_long_output_whole(tmp_path):
    # more than any stdio buffer, written just before the quick exit
    code = ("import sys; sys.argv = ['imunav', 'nothing'];"
            "import imunav.cli as c; c.main = lambda: (print('x' * 200000), 0)[1]; c.entry()")
    r = _entry(code)
    assert r.returncode == 0 and r.stdout == "x" * 200000 + "\n"


def test_analyze_leaves_matplotlib_to_the_renderer(tmp_path):
    # the figures are drawn in the forked renderer: the command's own process never
    # imports matplotlib or the figures' code (0.45 s of CPU), and the report is whole
    import os

    if not hasattr(os, "fork") or os.environ.get("IMUNAV_FORK") == "0":
        pytest.skip("no forked renderer here: the figures are drawn in-process")
    out = tmp_path / "demo"
    code = ("import sys; from imunav.cli import main;"
            f"rc = main(['demo', '--duration', '120', '-o', {str(out)!r}]);"
            "print(rc, 'matplotlib' in sys.modules, 'imunav.report.figures' in sys.modules)")
    r = _entry(code)
    assert r.returncode == 0, r.stderr
    assert r.stdout.splitlines()[-1] == "0 False False"
    assert (out / "report.html").stat().st_size > 10_000
    assert len(list((out / "figures").glob("fig*.png"))) >= 8


def test_a_short_command_holds_off_full_collections_and_restores_them(monkeypatch):
    """While a command of seconds runs the oldest generation is not collected (its
    threshold out of reach); after it, the collector is as it was."""
    import gc

    seen = []

    def run(args):
        seen.append(gc.get_threshold())
        return 0

    before = gc.get_threshold()
    cli = _fake_cli(monkeypatch, run)
    assert cli.main(["fake"]) == 0 and len(seen) == 1
    assert seen[0][:2] == before[:2] and seen[0][2] >= 1 << 30
    assert gc.get_threshold() == before
