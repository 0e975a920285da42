"""`imunav analyze` / `imunav demo` end to end, checked against the simulation truth.

Oracles: the simulator's truth (read from the simulator directly, not from the report's
own truth block), the real Ruggles lab recordings (numbers a separate reference analysis
found, see ../shared/data/README.md), and deliberately broken inputs.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from conftest import real_path
from imunav.analyze import AnalyzeSettings, analyze, summary_text, write_outputs
from imunav.cli import main
from imunav.errors import CalibrationError, ImunavError
from imunav.sim import simulate, write_run
from imunav.units import GAUSS_PER_TESLA

SEED = 3  # demo uses seed for the circles and seed + 1 for the driving run


def _csv(path: Path) -> dict[str, np.ndarray]:
    """A CSV written by imunav as columns (empty cells -> NaN)."""
    lines = path.read_text().splitlines()
    header = lines[0].split(",")
    rows = [[float(c) if c else np.nan for c in ln.split(",")] for ln in lines[1:]]
    arr = np.array(rows, float)
    return {h: arr[:, i] for i, h in enumerate(header)}


def _wrap(a):
    return (np.asarray(a) + 180.0) % 360.0 - 180.0


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    rc = main(["demo", "-o", str(out), "--seed", str(SEED), "--quiet"])
    assert rc == 0
    return out


@pytest.fixture(scope="module")
def truth():
    c = simulate("circles", seed=SEED)
    d = simulate("driving", seed=SEED + 1)
    return c.truth, d.truth


def test_demo_writes_every_output(demo):
    for name in ("report.html", "metrics.json", "calibration.json", "heading.csv",
                 "velocity.csv", "gps.csv", "trajectory.csv"):
        assert (demo / name).is_file(), name
    figs = sorted(p.name for p in (demo / "figures").glob("*.png"))
    assert len(figs) == 12  # the ten of the lab + errors against the truth + fusion
    for p in (demo / "figures").glob("*.png"):
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    m = json.loads((demo / "metrics.json").read_text())
    assert len(m["calibration"]["hard_iron_gauss"]) in (2, 3)
    assert np.asarray(m["calibration"]["soft_iron"]).shape in ((2, 2), (3, 3))
    for est in ("mag_raw", "mag", "gyro", "cf", "imu"):
        assert m["heading"][est]["rms_vs_gps_course_deg"] > 0
    assert m["velocity"]["rms_vs_gps_mps"] > 0
    assert m["dead_reckoning"]["time_within_2m_s"] >= 0
    assert math.isfinite(m["dead_reckoning"]["lever_arm_m"])
    assert all(s["state"] == "ok" for s in m["stages"].values()), m["stages"]


def test_calibration_matches_truth(demo, truth):
    ct, _ = truth
    m = json.loads((demo / "metrics.json").read_text())
    cal = json.loads((demo / "calibration.json").read_text())
    assert cal["hard_iron_gauss"] == pytest.approx(m["calibration"]["hard_iron_gauss"])
    h = np.asarray(ct.hard_iron_t) * GAUSS_PER_TESLA
    s = np.asarray(ct.soft_iron)
    if m["calibration"]["model"] == "2d":
        # level circles: the soft iron's x-z, y-z terms shift the centre by S_xz m_z
        mz = np.mean(np.asarray(ct.mag_true_b)[:, 2]) * GAUSS_PER_TESLA
        ref = h[:2] + s[:2, 2] * mz
    else:
        ref = h
    err_mg = 1000 * np.linalg.norm(np.asarray(m["calibration"]["hard_iron_gauss"]) - ref)
    assert err_mg < 5.0
    n = len(ref)
    prod = np.asarray(m["calibration"]["soft_iron"]) @ s[:n, :n]
    prod /= abs(np.linalg.det(prod)) ** (1 / n)
    np.testing.assert_allclose(prod, np.eye(n), atol=0.01)  # undoes S up to a scale


def test_heading_csv_against_truth(demo, truth):
    _, dt = truth
    h = _csv(demo / "heading.csv")
    assert h["t"][0] == 0.0
    np.testing.assert_allclose(h["stamp"] - h["t"], dt.stamp_s[0], atol=1e-3)
    assert h["t"].shape == dt.stamp_s.shape
    for col in ("yaw_mag_raw_deg", "yaw_mag_deg", "yaw_gyro_deg", "yaw_cf_deg", "yaw_imu_deg"):
        y = h[col]
        assert np.all((y > -180.0) & (y <= 180.0)), col  # wrapped to (-180, 180]
    truth_deg = np.degrees(dt.yaw_mag_rad)
    rms = {c: float(np.sqrt(np.nanmean(_wrap(h[c] - truth_deg) ** 2)))
           for c in ("yaw_mag_raw_deg", "yaw_mag_deg", "yaw_cf_deg")}
    assert rms["yaw_cf_deg"] < 1.5
    assert rms["yaw_mag_deg"] < 3.0
    assert rms["yaw_mag_raw_deg"] > 10 * rms["yaw_mag_deg"]  # the calibration matters


def test_velocity_gps_and_trajectory_against_truth(demo, truth):
    _, dt = truth
    v = _csv(demo / "velocity.csv")
    assert np.sqrt(np.mean((v["v_imu_mps"] - dt.speed_mps) ** 2)) < 0.5
    assert np.sqrt(np.mean((v["v_imu_raw_mps"] - dt.speed_mps) ** 2)) > 1.0  # raw drifts
    g = _csv(demo / "gps.csv")
    te = np.interp(g["stamp"], dt.stamp_s, dt.pos_e_m)
    tn = np.interp(g["stamp"], dt.stamp_s, dt.pos_n_m)
    assert np.sqrt(np.mean((g["e_m"] - te) ** 2 + (g["n_m"] - tn) ** 2)) < 6.0
    moving = g["v_gps_mps"] > 3
    ts = np.interp(g["stamp"], dt.stamp_s, dt.speed_mps)
    assert np.nanmedian(np.abs(g["v_gps_mps"][moving] - ts[moving])) < 0.5
    tr = _csv(demo / "trajectory.csv")
    err = np.hypot(tr["e_m"] - dt.pos_e_m, tr["n_m"] - dt.pos_n_m)
    path = np.sum(np.hypot(np.diff(dt.pos_e_m), np.diff(dt.pos_n_m)))
    assert np.sqrt(np.mean(err**2)) < 0.02 * path  # within 2% of the distance driven
    m = json.loads((demo / "metrics.json").read_text())
    assert m["dead_reckoning"]["lever_arm_m"] == pytest.approx(dt.lever_arm_x_m, abs=0.8)
    assert m["truth"]["hard_iron_error_norm_mgauss"] < 5.0


def test_report_numbers_come_from_metrics(demo):
    html = (demo / "report.html").read_text()
    m = json.loads((demo / "metrics.json").read_text())
    assert "http://" not in html and "https://" not in html and "<script" not in html
    assert html.count('src="data:image/png;base64,') == 12
    hi = "[" + ", ".join(f"{v:+.3f}" for v in m["calibration"]["hard_iron_gauss"]) + "]"
    assert hi in html
    assert f"{m['heading']['cf']['rms_vs_gps_course_deg']:.1f} deg" in html
    assert f"{m['velocity']['rms_vs_gps_mps']:.2f} m/s" in html
    assert f"{m['dead_reckoning']['scale']:.3f}" in html
    assert "Against the simulation truth" in html
    for q in ("Which distortions were found", "Which heading should be trusted",
              "Why do the accelerometer and GPS velocities differ", "within 2 m",
              "datasheet"):
        assert q in html
    assert "magnetic" in html and "true north" in html
    text = re.sub(r'src="data:[^"]*"', "", html)
    text = re.sub(r"<td[^>]*>n/a</td>", "", text)  # table cells may say n/a (not applicable)
    assert "n/a" not in text  # every number in the sentences was available


_FAST = ["--duration", "200", "--no-report", "--no-ahrs"]


def test_summary_and_progress(tmp_path, capsys):
    rc = main(["demo", "-o", str(tmp_path / "o"), *_FAST, "--progress", "--cutoff", "0.01"])
    assert rc == 0
    m = json.loads((tmp_path / "o" / "metrics.json").read_text())
    assert m["heading"]["cutoff_hz"] == pytest.approx(0.01)  # the option reached the stage
    cap = capsys.readouterr()
    assert "heading vs GPS course" in cap.out and "metrics:" in cap.out
    assert len(cap.out.splitlines()) < 40  # one screen
    assert "[1/12]" in cap.err and "[12/12]" in cap.err and "written" in cap.err
    assert not (tmp_path / "o" / "figures").exists()
    assert not (tmp_path / "o" / "report.html").exists()
    assert (tmp_path / "o" / "metrics.json").exists()


def test_bad_option_is_one_line(tmp_path, capsys):
    rc = main(["demo", "-o", str(tmp_path / "x"), "--cutoff", "fast"])
    err = capsys.readouterr().err
    assert rc == 2 and "--cutoff 'fast'" in err and len(err.strip().splitlines()) == 1


def test_quiet_prints_nothing(tmp_path, capsys):
    rc = main(["demo", "-o", str(tmp_path / "q"), *_FAST, "--quiet", "--progress"])
    cap = capsys.readouterr()
    assert rc == 0 and cap.out == "" and cap.err == ""  # --quiet wins over --progress


# --------------------------------------------------------------------------- bad inputs


@pytest.fixture(scope="module")
def runs():
    return simulate("circles", seed=1), simulate("driving", seed=2, duration_s=200)


def test_swapped_runs_are_refused_with_advice(runs):
    c, d = runs
    with pytest.raises(CalibrationError, match="swap --circles and --driving"):
        analyze(d.recording, c.recording)


def test_no_full_circle(runs):
    c, _ = runs
    short = simulate("driving", seed=2, duration_s=60)
    with pytest.raises(CalibrationError, match=r"no full circle.*swap --circles and --driving"):
        analyze(short.recording, c.recording)


def test_swapped_full_loop_and_check_disabled(runs):
    c, _ = runs
    loop = simulate("driving", seed=2)  # the whole loop: a full turn, but mostly straight
    with pytest.raises(CalibrationError, match="look swapped; swap --circles and --driving"):
        analyze(loop.recording, c.recording)
    a = analyze(loop.recording, c.recording, AnalyzeSettings(swap_check=False, run_ahrs=False))
    assert any("look swapped" in w for w in a.warnings)


def test_no_gps_in_driving_run(runs, tmp_path):
    c, d = runs
    rec = replace(d.recording, gps=None, imu=replace(d.recording.imu, ypr=None),
                  streams=tuple(s for s in d.recording.streams if s.kind != "gps"))
    a = analyze(c.recording, rec, AnalyzeSettings(run_ahrs=False))
    assert a.stage("gps").state == "skipped"
    (tmp_path / "gps.csv").write_text("stale from an earlier run\n")  # must not linger
    (tmp_path / "notes.txt").write_text("the user's own file\n")  # must be kept
    files = write_outputs(a, tmp_path, figures=False)
    assert (tmp_path / "notes.txt").exists()
    m = json.loads(files.metrics_json.read_text())
    assert m["gps"]["available"] is False
    assert "rms_vs_gps_course_deg" not in json.dumps(m["heading"])
    assert m["dead_reckoning"]["compared_with_gps"] is False
    assert not (tmp_path / "gps.csv").exists()
    for name in ("heading.csv", "velocity.csv", "trajectory.csv", "calibration.json"):
        assert (tmp_path / name).exists()
    html = files.report_html.read_text()
    assert "no GPS" in html and "not compared with GPS" in html
    text = re.sub(r'src="data:[^"]*"', "", html)
    assert "n/a" not in re.sub(r"<td[^>]*>n/a</td>", "", text)  # no GPS number left blank
    assert np.isnan(_csv(tmp_path / "heading.csv")["yaw_imu_deg"]).all()  # no unit yaw: empty
    assert 'data-missing="fig5_velocity_gps"' in html
    assert "no GPS stream" in summary_text(a, files) or "no GPS" in " ".join(a.warnings)


def test_runs_in_different_mag_units_via_files(runs, tmp_path, capsys):
    """Circles from CSV (gauss), driving as a ROS 2 bag (tesla): both inferred, converted,
    and said so; forcing the wrong unit on one run is a one-line error naming the flag."""
    c, d = runs
    cdir, ddir = tmp_path / "c", tmp_path / "d"
    write_run(c, cdir, ["csv"])
    paths = write_run(d, ddir, ["mcap"])
    bag = next(p for p in paths if p.is_dir())
    out = tmp_path / "out"
    rc = main(["analyze", "--circles", str(cdir / "csv" / "imu.csv"), "--driving", str(bag),
               "-o", str(out), "--quiet", "--no-report", "--no-ahrs"])
    assert rc == 0
    m = json.loads((out / "metrics.json").read_text())
    units = {k: {s["mag_units"] for s in m["inputs"][k]["streams"] if s["kind"] == "imu"}
             for k in ("circles", "driving")}
    assert units == {"circles": {"gauss"}, "driving": {"tesla"}}  # what the writers use
    assert any("gauss" in w and "tesla" in w and "converted" in w for w in m["warnings"])
    assert m["calibration"]["hard_iron_gauss"][0] == pytest.approx(
        c.truth.hard_iron_t[0] * GAUSS_PER_TESLA, abs=0.02)  # gauss file read as gauss
    rc = main(["analyze", "--circles", str(cdir / "csv" / "imu.csv"), "--driving", str(bag),
               "-o", str(tmp_path / "bad"), "--quiet", "--circles-mag-units", "tesla"])
    err = capsys.readouterr().err
    assert rc == 2 and "--circles-mag-units gauss" in err and len(err.strip().splitlines()) == 1



def test_wrong_units_message(runs, capsys):
    c, d = runs
    imu = c.recording.imu
    bad = replace(c.recording, imu=replace(imu, mag_b=imu.mag_b * GAUSS_PER_TESLA))
    with pytest.raises(ImunavError, match="--circles-mag-units gauss"):
        analyze(bad, d.recording)
    tiny = replace(d.recording, imu=replace(d.recording.imu, mag_b=d.recording.imu.mag_b * 1e-4))
    with pytest.raises(ImunavError, match="--driving-mag-units tesla"):
        analyze(c.recording, tiny)


def test_cli_error_is_one_line(tmp_path, capsys):
    rc = main(["analyze", "--circles", str(tmp_path / "nope.bag"), "--driving",
               str(tmp_path / "nope.csv"), "-o", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == 2 and len(err.strip().splitlines()) == 1 and "nope.bag" in err


def test_failed_and_missing_stages_are_reported_not_faked(runs, tmp_path, monkeypatch):
    """A stage that raises is 'failed' with the error and the others still run; a stage
    without a result (here: marked 'missing', as a result of another version says) gets
    the report's box instead of a figure, and its CSV and metrics are absent."""
    from dataclasses import replace

    import imunav.analyze as an

    def broken(*args, **kwargs):
        raise RuntimeError("boom")

    monkeypatch.setattr(an, "_stage_noise", broken)
    c, d = runs
    a = analyze(c.recording, d.recording, AnalyzeSettings(run_ahrs=False))
    assert a.stage("noise").state == "failed" and "internal error RuntimeError: boom" in (
        a.stage("noise").message)
    assert a.stage("velocity").state == "ok"  # the other stages still ran
    assert a.stage("deadreckon").state == "ok" and a.trajectory is not None
    stages = tuple(an.StageStatus("deadreckon", "missing", "not in this version")
                   if st.key == "deadreckon" else st for st in a.stages)
    a = replace(a, stages=stages, deadreckon=None, trajectory=None)
    files = write_outputs(a, tmp_path, figures=False)
    html = files.report_html.read_text()
    assert 'data-missing="fig6_trajectory"' in html and "deadreckon stage was missing" in html
    assert not (tmp_path / "trajectory.csv").exists()
    m = json.loads(files.metrics_json.read_text())
    assert m["stages"]["deadreckon"]["state"] == "missing"
    assert m["dead_reckoning"] == {} and m["datasheet"] == {}
    assert "Stage noise failed" in html


def test_a_stage_that_cannot_run_says_why(runs):
    """Without GPS the GPS stage is skipped with the reason and the prepared drive still
    feeds the velocity (IMU-only stops); the dead reckoning runs without a comparison."""
    from dataclasses import replace

    c, d = runs
    driving = replace(d.recording, gps=None)
    a = analyze(c.recording, driving, AnalyzeSettings(run_ahrs=False))
    assert a.stage("gps").state == "skipped" and "no GPS" in a.stage("gps").message
    assert a.stage("velocity").state == "ok" and a.velocity is not None
    assert a.deadreckon is None and a.trajectory is not None
    assert a.gps_latency_s == 0.0 and a.gps_latency_source == "no GPS"


# --------------------------------------------------------------------------- real data


@pytest.mark.realdata
def test_ruggles_real_recordings(tmp_path):
    circles = real_path("ruggles-2024-ros1", "circles", "circle_imu.bag")
    imu = real_path("ruggles-2024-ros1", "driving", "town_imu.csv")
    gps = real_path("ruggles-2024-ros1", "driving", "town_gps.bag")
    out = tmp_path / "out"
    rc = main(["analyze", "--circles", str(circles), "--driving", str(imu), str(gps),
               "-o", str(out), "--quiet", "--no-ahrs"])
    assert rc == 0
    for name in ("report.html", "metrics.json", "calibration.json", "heading.csv",
                 "velocity.csv", "gps.csv", "trajectory.csv"):
        assert (out / name).is_file(), name
    assert len(list((out / "figures").glob("*.png"))) == 11
    html = (out / "report.html").read_text()
    assert html.count('src="data:image/png;base64,') == 11 and "data-missing" not in html
    m = json.loads((out / "metrics.json").read_text())
    assert all(s["state"] == "ok" for k, s in m["stages"].items() if k not in ("truth", "ahrs"))
    hi = np.asarray(m["calibration"]["hard_iron_gauss"])
    assert 0.05 < np.hypot(*hi[:2]) < 0.4  # a real, sizeable hard-iron offset
    hd = m["heading"]
    # the reference analysis (README of the data): raw 33.5, calibrated 11.4, VN-100 8.3 deg
    assert 28 < hd["mag_raw"]["rms_vs_gps_course_deg"] < 40
    assert hd["mag"]["rms_vs_gps_course_deg"] < 15
    assert hd["cf"]["rms_vs_gps_course_deg"] < hd["mag"]["rms_vs_gps_course_deg"]
    assert m["velocity"]["rms_vs_gps_mps"] < 1.0 < m["velocity"]["raw_rms_vs_gps_mps"]
    assert 3000 < m["gps"]["distance_m"] < 4200  # a 3.6 km loop
    assert m["gps"]["loop_closure_m"] < 10
    h = _csv(out / "heading.csv")
    assert h["t"][0] == 0 and np.all(np.diff(h["t"]) > 0)
    # one GPS latency (0.62 +/- 0.03 s on this drive), and the same dead reckoning as the
    # `imunav deadreckon` command on the same data (QA: 0.9 s vs 36.9 s, 25 m vs 72 m)
    assert 0.5 < m["gps_latency"]["used_s"] < 0.75
    assert m["heading"]["gps_latency_s"] == m["gps_latency"]["used_s"]
    assert m["field_match"]["matches"] is True
    assert main(["calibrate", str(circles), "-o", str(tmp_path / "cal.json")]) == 0
    assert main(["deadreckon", str(imu), str(gps), "--calibration", str(tmp_path / "cal.json"),
                 "-o", str(tmp_path / "tr.csv"), "--json", str(tmp_path / "dr.json")]) == 0
    ref = json.loads((tmp_path / "dr.json").read_text())
    dr = m["dead_reckoning"]
    assert ref["velocity"]["gps_lag_s"] == pytest.approx(m["gps_latency"]["used_s"], abs=1e-6)
    assert dr["time_within_2m_s"] == pytest.approx(ref["dead_reckoning"]["lab"]["time_within_2m_s"],
                                                   rel=1e-3)
    assert dr["fair"]["median_err_at_m"] == pytest.approx(
        ref["dead_reckoning"]["fair"]["median_err_at_m"], rel=1e-3)
    assert dr["fair"]["median_drift_pct"] == pytest.approx(
        ref["dead_reckoning"]["fair"]["median_drift_pct"], rel=1e-3)


@pytest.mark.realdata
def test_circles_of_another_car_and_year_give_a_banner(tmp_path, capsys):
    """The 2025 ROS 2 circles with the 2024 Ruggles drive: the calibration does not belong
    to the drive (QA: only a 2.2x warning and an acf RMS of 20 deg reported as a result)."""
    circles = real_path("ros2-mcap-2025-circles", "going_in_circles1")
    imu = real_path("ruggles-2024-ros1", "driving", "town_imu.csv")
    gps = real_path("ruggles-2024-ros1", "driving", "town_gps.bag")
    out = tmp_path / "mix"
    rc = main(["analyze", "--circles", str(circles), "--driving", str(imu), str(gps),
               "-o", str(out), "--no-ahrs", "--no-figures"])
    assert rc == 0
    summary = capsys.readouterr().out.splitlines()
    assert summary[1].startswith("!!! THE CIRCLES RUN DOES NOT MATCH THE DRIVING RUN")
    m = json.loads((out / "metrics.json").read_text())
    assert m["field_match"]["matches"] is False
    assert m["field_match"]["driving_over_circles_radius"] < 0.77
    html = (out / "report.html").read_text()
    assert 0 < html.find("THE CIRCLES RUN DOES NOT MATCH") < html.find("<h2")


@pytest.mark.realdata
def test_real_runs_in_different_units_are_both_converted():
    """A ROS 2 circles bag in tesla with the Ruggles drive in gauss (two real files)."""
    from imunav.analyze import check_runs, load_runs

    circles = real_path("ros2-mcap-2025-circles", "going_in_circles1")
    imu = real_path("ruggles-2024-ros1", "driving", "town_imu.csv")
    c, d = load_runs([circles], [imu])
    warns, turn = check_runs(c, d)
    assert any("tesla" in w and "gauss" in w and "converted" in w for w in warns)
    assert abs(turn) > 4 * 330  # four circles
    for rec in (c, d):  # both in tesla inside: an Earth-sized field
        b = np.median(np.linalg.norm(rec.imu.mag_b, axis=1))
        assert 1e-5 < b < 1e-4


def test_progress_rewrites_one_line_on_a_terminal():
    import io

    from imunav.cli._progress import StageProgress

    class Tty(io.StringIO):
        def isatty(self):
            return True

    out = Tty()
    p = StageProgress(enabled=True, stream=out)
    p("first stage", 1, 2)
    p("second", 2, 2)
    p.note("writing")
    p.done("finished")
    text = out.getvalue()
    assert text.count("\n") == 1 and text.endswith("\n")  # one line, rewritten with \r
    assert text.count("\r") == 4 and "[2/2] second" in text and "finished" in text
    off = Tty()
    StageProgress(enabled=False, stream=off)("x", 1, 1)
    assert off.getvalue() == ""


@settings(max_examples=40, deadline=None)
@given(st.lists(st.one_of(st.floats(-1e6, 1e6, allow_nan=False), st.just(float("nan"))),
                min_size=0, max_size=50))
def test_csv_writer_round_trip(tmp_path_factory, values):
    from imunav.analyze import _write_csv

    a = np.asarray(values, float)
    b = -2.0 * a
    p = _write_csv(tmp_path_factory.mktemp("csv") / "x.csv", ["a", "b"], [a, b],
                   ["%.3f", "%.6f"])
    lines = p.read_text().splitlines()
    assert lines[0] == "a,b" and len(lines) == 1 + a.size
    back = _csv(p) if a.size else {"a": np.empty(0), "b": np.empty(0)}
    np.testing.assert_array_equal(np.isnan(back["a"]), np.isnan(a))  # NaN <-> empty cell
    ok = np.isfinite(a)
    # exactly what Python's own formatting gives (stricter than a tolerance: a tie such as
    # 32.0625 -> "32.062" is off by exactly 5e-4 plus the binary representation error,
    # which failed the earlier atol=5e-4 check on a correct writer)
    np.testing.assert_array_equal(back["a"][ok], [float(f"{x:.3f}") for x in a[ok]])
    np.testing.assert_array_equal(back["b"][ok], [float(f"{x:.6f}") for x in b[ok]])
    np.testing.assert_allclose(back["a"][ok], a[ok], atol=5e-4 + 1e-9, rtol=0)


def test_heading_error_vs_course_analytic():
    from types import SimpleNamespace

    from imunav.analyze import heading_error_vs_course

    t = np.linspace(0.0, 100.0, 4001)
    yaw = np.radians(170.0) + np.radians(20.0) * t / 100.0  # 170 -> 190 deg: crosses the wrap
    yaw_wrapped = (yaw + np.pi) % (2 * np.pi) - np.pi
    tg = np.arange(0.0, 101.0)
    decl = np.radians(-14.0)
    course = (np.radians(170.0 + 0.2 * tg) + decl + np.radians(3.0) + np.pi) % (2 * np.pi) - np.pi
    speed = np.where(tg < 20, 1.0, 10.0)  # the slow fixes are not scored
    g = SimpleNamespace(stamp_s=tg, speed_mps=speed, course_rad=course)
    ts, err = heading_error_vs_course(t, yaw_wrapped, g, decl, 3.0)
    np.testing.assert_array_equal(ts, tg[tg >= 20])
    np.testing.assert_allclose(err, -3.0, atol=1e-9)  # heading 3 deg left of the course


# --------------------------------------------------------------------------- QA defects


@pytest.mark.parametrize("cmd, opt, value", [
    ("analyze", "--declination", "400"),
    ("analyze", "--declination", "nan"),
    ("analyze", "--min-speed", "-5"),
    ("analyze", "--min-coverage", "0"),
    ("analyze", "--min-coverage", "361"),
    ("analyze", "--cutoff", "-1"),
    ("analyze", "--gps-lag", "9"),
    ("demo", "--rate", "0"),
    ("demo", "--duration", "-3"),
    ("demo", "--seed", "-1"),
    ("demo", "--seed", "1.5"),
])
def test_numeric_options_out_of_range_are_refused_in_one_line(tmp_path, capsys, cmd, opt,
                                                               value):
    runs = ["--circles", "c.bag", "--driving", "d.bag"] if cmd == "analyze" else []
    rc = main([cmd, *runs, "-o", str(tmp_path / "o"), opt, value])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert len(err.strip().splitlines()) == 1 and f"{opt} {value}" in err.replace("'", "")
    assert not (tmp_path / "o" / "metrics.json").exists()  # refused before any work


def test_angle_rounding_then_wrapping():
    from imunav.report.series import angle_deg_for_csv

    got = angle_deg_for_csv(np.array([-179.9996, -180.0, 180.0, 179.9996, 540.0, -0.0001]))
    assert np.all((got > -180.0) & (got <= 180.0))
    assert got[:5] == pytest.approx([180.0] * 5) and got[5] == pytest.approx(0.0)
    assert np.isnan(angle_deg_for_csv(np.array([np.nan]))).all()


def test_every_angle_column_of_every_csv_is_in_range(demo, runs, tmp_path):
    # the demo's CSVs, and a run whose GPS course sits just above -180 deg
    c, d = runs
    gps = d.recording.gps
    a = analyze(c.recording, d.recording, AnalyzeSettings(run_ahrs=False))
    course = np.asarray(a.gps_vel.course_rad, float).copy()
    course[::7] = -math.pi + math.radians(0.0004)  # prints as -180.000 if wrapped first
    a = replace(a, gps_vel=replace(a.gps_vel, course_rad=course))
    write_outputs(a, tmp_path, report=False)
    assert gps is not None
    n_cols = 0
    for folder in (demo, tmp_path):
        for path in sorted(folder.glob("*.csv")):
            lines = path.read_text().splitlines()
            header = lines[0].split(",")
            for j, name in enumerate(header):
                if not name.endswith("_deg"):
                    continue
                cells = [ln.split(",")[j] for ln in lines[1:]]
                vals = np.array([float(x) for x in cells if x], float)
                n_cols += 1
                assert np.all((vals > -180.0) & (vals <= 180.0)), (path.name, name, vals.min())
    assert n_cols >= 6


def test_pipeline_uses_one_latency_and_the_deadreckon_commands_inputs(runs):
    """analyze's dead reckoning = `imunav deadreckon`'s on the same data: the same GPS
    latency everywhere, the IMU-only forward acceleration in the fair test, the lever arm
    iterated with the velocity."""
    from imunav.deadreckon import compare_with_gps
    from imunav.report.metrics import collect_metrics
    from imunav.stationary import detect_stationary
    from imunav.velocity import (
        VelocitySettings,
        forward_acceleration,
        forward_velocity_with_lever_arm,
    )

    c, d = runs
    a = analyze(c.recording, d.recording, AnalyzeSettings(run_ahrs=False))
    lat = a.gps_latency_s
    assert a.heading.gps_latency_s == lat and a.velocity.gps_lag_s == lat
    m = collect_metrics(a)
    assert m["gps_latency"]["used_s"] == pytest.approx(lat)
    assert m["dead_reckoning"]["gps_latency_s"] == pytest.approx(lat)
    imu, gps = d.recording.imu, d.recording.gps
    vel, dyn = forward_velocity_with_lever_arm(imu, gps, VelocitySettings(gps_lag_s=lat))
    lever = float(dyn.x_c_m)
    pitch = np.nan_to_num(imu.ypr[:, 1])
    ref = compare_with_gps(imu.stamp_s, vel.v_mps, a.heading.heading_true, gps,
                           acc_forward_mps2=forward_acceleration(imu, pitch, lever_arm_m=lever),
                           stationary=detect_stationary(imu), yaw_rate_rps=imu.gyro_b[:, 2],
                           lever_arm_m=lever, gps_lag_s=lat)
    dr = a.deadreckon
    assert dr.time_within_2m_s == pytest.approx(ref.time_within_2m_s)
    assert dr.median_err_at_m == pytest.approx(ref.median_err_at_m)
    assert dr.median_drift_pct == pytest.approx(ref.median_drift_pct)
    assert a.deadreckon_heading == "acf"


def test_report_names_the_heading_used_and_the_alignment(demo):
    html = (demo / "report.html").read_text()
    m = json.loads((demo / "metrics.json").read_text())
    dr = m["dead_reckoning"]
    assert dr["heading"] == "acf" and dr["heading_label"] == "adaptive complementary filter"
    assert "adaptive complementary filter true heading" in html
    assert "complementary-filter true heading" not in html
    assert f"rotated about that fix by <strong>{dr['rotation_deg']:+.1f} deg" in html
    # one mean speed: the GPS section's is the datasheet budget's
    assert m["gps"]["mean_speed_mps"] == pytest.approx(m["datasheet"]["speed_mps"])
    assert f"while moving (&gt; 1 m/s) {m['gps']['mean_speed_mps']:.1f} m/s" in html
    # the one GPS latency, with where it came from, stated in the GPS section
    lat = m["gps_latency"]["used_s"]
    assert m["heading"]["gps_latency_s"] == lat == m["dead_reckoning"]["gps_latency_s"]
    assert f"GPS latency: {lat:+.2f}" in html and "this one value is taken off" in html


def test_summary_time_is_the_wall_time(tmp_path, capsys):
    import time as _time

    t0 = _time.perf_counter()
    rc = main(["demo", "-o", str(tmp_path / "o"), *_FAST])
    wall = _time.perf_counter() - t0
    assert rc == 0
    first = capsys.readouterr().out.splitlines()[0]
    got = re.search(r"wall time ([\d.]+) s \(simulation ([\d.]+) s, analysis ([\d.]+) s, "
                    r"report and files ([\d.]+) s\)", first)
    assert got, first
    total, parts = float(got[1]), [float(x) for x in got.groups()[1:]]
    # what was measured (the summary rounds to 0.1 s)
    assert total <= wall + 0.05 and total >= 0.8 * wall - 0.05
    assert sum(parts) <= total + 0.15


def test_no_gps_summary_says_no_comparison(runs):
    c, d = runs
    rec = replace(d.recording, gps=None,
                  streams=tuple(s for s in d.recording.streams if s.kind != "gps"))
    a = analyze(c.recording, rec, AnalyzeSettings(run_ahrs=False))
    text = summary_text(a)
    assert "no GPS in the driving run: no comparison" in text
    assert "n/a m/s" not in text


def test_circles_from_another_car_is_a_banner(runs, tmp_path):
    c, d = runs
    imu = d.recording.imu
    ok = analyze(c.recording, d.recording, AnalyzeSettings(run_ahrs=False))
    assert ok.field_mismatch == "" and abs(ok.field_radius_ratio - 1) < 0.1
    # the same drive seen through a field 2.2x stronger (another car, place, mounting)
    rec = replace(d.recording, imu=replace(imu, mag_b=np.asarray(imu.mag_b) * 2.2))
    a = analyze(c.recording, rec, AnalyzeSettings(run_ahrs=False))
    assert a.field_radius_ratio > 1.3 and "DOES NOT MATCH" in a.field_mismatch
    assert a.warnings[0] == a.field_mismatch
    assert any(line.startswith("!!! THE CIRCLES RUN DOES NOT MATCH") for line in
               summary_text(a).splitlines()[:3])
    files = write_outputs(a, tmp_path, figures=False)
    html = files.report_html.read_text()
    i_banner = html.find("THE CIRCLES RUN DOES NOT MATCH")
    assert 0 < i_banner < html.find("<h2")  # at the top, before the first section
    assert "None of the calibrated headings can be trusted" in html
    m = json.loads(files.metrics_json.read_text())
    assert m["field_match"]["matches"] is False


def test_allan_budget_next_to_the_datasheet(tmp_path, capsys):
    still = tmp_path / "still"
    assert main(["simulate", "stationary", "--duration", "600", "-o", str(still),
                 "--format", "csv"]) == 0
    assert main(["allan", str(still / "csv" / "imu.csv"), "-o", str(tmp_path / "al"),
                 "--no-plots"]) == 0
    capsys.readouterr()
    out = tmp_path / "o"
    assert main(["demo", "-o", str(out), "--duration", "200", "--no-ahrs", "--no-figures",
                 "--allan", str(tmp_path / "al" / "allan.json")]) == 0
    m = json.loads((out / "metrics.json").read_text())
    ds = m["datasheet"]
    assert ds["measured"]["time_to_2m_s"] > 0 and ds["time_to_2m_s"] > 0
    assert ds["measured"]["speed_mps"] == pytest.approx(ds["speed_mps"])
    # the simulator's VN-100 has the datasheet's noise: its measured budget is the datasheet's
    assert ds["measured"]["time_to_2m_s"] == pytest.approx(ds["time_to_2m_s"], rel=0.2)
    assert "allan.json" in ds["measured"]["allan_source"]
    html = (out / "report.html").read_text()
    assert "measured budget" in html and "Allan" in html
    assert "measured noise (Allan" in capsys.readouterr().out
    rc = main(["demo", "-o", str(out), "--allan", str(out / "metrics.json")])
    err = capsys.readouterr().err
    assert rc == 2 and "--allan" in err and len(err.strip().splitlines()) == 1


def test_demo_metrics_have_the_fusion(tmp_path):
    """metrics.json fusion.*: position RMS vs GPS, heading RMS vs the GPS course, outage
    medians per duration next to the IMU alone, checked against the simulation truth."""
    from imunav.analyze import run_demo

    a, _ = run_demo(tmp_path / "demo")
    m = json.loads((tmp_path / "demo" / "metrics.json").read_text())
    f = m["fusion"]
    assert m["stages"]["fusion"]["state"] == "ok"
    assert f["position_rms_vs_gps_m"] < 3.0
    assert f["heading_rms_vs_gps_course_deg"] < 2.0
    assert f["position_rms_vs_truth_m"] < 3.0
    assert set(f["outage_median_m"]) == {"10", "30", "60"}
    assert f["outage_median_m"]["60"] < f["outage_imu_only_median_m"]["60"]
    assert f["quality"] == "ok"
    html = (tmp_path / "demo" / "report.html").read_text()
    assert "GPS/INS fusion and the outage test" in html


# ------------------------------------------- the fusion stage on the second core


@pytest.fixture(scope="module")
def short_runs():
    return (simulate("circles", seed=4, rate_hz=40).recording,
            simulate("driving", seed=5, rate_hz=40, duration_s=240.0).recording)


def _numbers(a) -> str:
    from imunav.report.metrics import collect_metrics, to_json_text

    # every number of metrics.json but the wall times
    return re.sub(r'"[a-z_]*seconds[a-z_]*": [-0-9.e+]+', "", to_json_text(collect_metrics(a)))


def test_forked_fusion_gives_the_numbers_of_an_in_process_one(short_runs, monkeypatch):
    from imunav._parallel import can_fork

    if not can_fork():
        pytest.skip("no fork here: the fusion runs in-process either way")
    forked = analyze(*short_runs)
    assert dict((st.key, st.state) for st in forked.stages)["fusion"] == "ok"
    monkeypatch.setenv("IMUNAV_FORK", "0")
    here = analyze(*short_runs)
    assert _numbers(forked) == _numbers(here)
    for name in ("t_s", "pos_e_m", "vel_n_mps"):
        x, y = getattr(forked.fusion, name, None), getattr(here.fusion, name, None)
        if x is not None:
            assert np.array_equal(x, y, equal_nan=True)


@pytest.mark.parametrize("fork", ["1", "0"])
def test_a_failing_or_warning_fusion_is_reported_as_in_process(short_runs, monkeypatch, fork):
    # deliberate failure: the forked stage hands it back to this process, which runs it
    # again, so the stage's status and the warning are those of a run here
    import warnings

    import imunav.analyze as A

    monkeypatch.setenv("IMUNAV_FORK", fork)

    def broken(*args):
        raise ValueError("deliberately broken fusion")

    monkeypatch.setattr(A, "_stage_fusion", broken)
    a = analyze(*short_runs)
    st = {s.key: s for s in a.stages}["fusion"]
    assert st.state == "failed" and st.message == "ValueError: deliberately broken fusion"

    def warning(*args):
        warnings.warn("deliberate fusion warning", RuntimeWarning, stacklevel=1)
        return None, None, {"deliberate": 1}

    monkeypatch.setattr(A, "_stage_fusion", warning)
    with pytest.warns(RuntimeWarning, match="deliberate fusion warning"):
        a = analyze(*short_runs)
    assert a.fusion_summary == {"deliberate": 1}
