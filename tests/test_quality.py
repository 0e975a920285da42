"""Never a silent wrong answer: the self-checks (imunav.quality), the automatic choices
by data scores (imunav.selection), and where the flags show (metrics.json, the summary,
the report's banner).

Oracles: analytic cases for the checks; the simulator's truth for the choices (a drive
whose unit reports a wrong pitch, forced into the velocity; graded drives for the
magnetometer levelling); the real Ruggles drive for "no worse than before" (numbers of
the analysis before the self-checks existed: velocity 0.38 m/s, adaptive CF 3.5 deg, lab
comparison within 2 m for 36.9 s, fair 73.7 m after 60 s).
"""

from __future__ import annotations

import json
import math
from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest

from conftest import real_path
from imunav import sim
from imunav.analyze import AnalyzeSettings, analyze, summary_text, truth_from_sim, write_outputs
from imunav.calibration import fit_calibration
from imunav.cli import main
from imunav.heading import HeadingSettings, estimate_headings
from imunav.quality import (
    DriveQuality,
    QualityFlag,
    StageQuality,
    assess,
    check_deadreckon,
    check_heading,
    check_velocity,
    worst,
)
from imunav.selection import gyro_consistency_rad, heldout_folds
from imunav.sim.scenarios import Scenario, driving
from imunav.units import wrap_rad
from imunav.velocity import VelocitySettings


def _vel(rms: float, method: str = "gps_ls", n: int = 600):
    score = SimpleNamespace(rms_mps=rms, n=n)
    return SimpleNamespace(score=score, method=method, pitch_source="gps")


# --------------------------------------------------------------------------- the checks


def test_worst_and_stage_levels():
    assert worst([]) == "ok"
    assert worst(["ok", "failed", "doubtful"]) == "failed"
    q = StageQuality("velocity", (QualityFlag("a", "ok", "note"),
                                  QualityFlag("b", "doubtful", "meh")))
    assert q.level == "doubtful" and q.reason == "meh"
    d = DriveQuality((q, StageQuality("heading", (QualityFlag("c", "failed", "bad"),))))
    assert d.status == "failed"
    assert d.problems()[0] == ("heading", "failed", "bad")
    assert d.banner_lines() == ["QUALITY FAILED: heading: bad", "QUALITY DOUBTFUL: velocity: meh"]
    js = json.loads(json.dumps(d.to_json()))
    assert js["status"] == "failed" and js["stages"]["velocity"]["level"] == "doubtful"
    assert js["stages"]["velocity"]["flags"][0]["value"] is None  # NaN -> null


def test_velocity_check_against_the_drive_speed():
    # the motivating drive: 32.6 m/s RMS in-sample at a 6.8 m/s moving mean speed
    assert check_velocity(_vel(32.6), 6.8).level == "failed"
    assert check_velocity(_vel(0.38), 6.8).level == "ok"
    assert check_velocity(_vel(0.83, "interp"), 6.8).level == "ok"
    assert check_velocity(_vel(1.8), 6.8).level == "doubtful"  # > 20 % of 6.8 m/s
    # a fit that looks fine in-sample but is off on held-out fixes is not ok
    q = check_velocity(_vel(0.4), 6.8, heldout_rms_mps=4.0)
    assert q.level == "failed" and "held out" in q.reason
    # the limits scale with the speed: on a 30 m/s highway 3 m/s RMS is ok, 8 doubtful
    assert check_velocity(_vel(3.0), 30.0).level == "ok"
    assert check_velocity(_vel(8.0), 30.0).level == "doubtful"
    assert check_velocity(_vel(float("nan"), n=0), 6.8).level == "ok"  # nothing to judge


def test_deadreckon_check_rotation_and_scale():
    bad = check_deadreckon(SimpleNamespace(rotation_rad=math.radians(176.0), scale=0.14))
    assert bad.level == "failed"
    assert {f.check for f in bad.flags if f.level == "failed"} == {"deadreckon_rotation",
                                                                    "deadreckon_scale"}
    ok = check_deadreckon(SimpleNamespace(rotation_rad=math.radians(5.4), scale=0.998))
    assert ok.level == "ok"
    assert check_deadreckon(SimpleNamespace(rotation_rad=math.radians(-30.0),
                                            scale=1.0)).level == "doubtful"
    assert check_deadreckon(SimpleNamespace(rotation_rad=0.0, scale=1.3)).level == "doubtful"


def test_heading_check_against_the_raw_magnetometer():
    def sc(x):
        return SimpleNamespace(rms_deg=x)

    worse = SimpleNamespace(scores={"mag_raw": sc(10.0), "mag": sc(12.0), "acf": sc(14.0)})
    q = check_heading(worse, "acf")
    assert q.level == "failed" and "worse than the raw magnetometer" in q.reason
    good = SimpleNamespace(scores={"mag_raw": sc(33.7), "mag": sc(12.1), "acf": sc(3.5)})
    assert check_heading(good, "acf").level == "ok"
    cal_bad = SimpleNamespace(scores={"mag_raw": sc(5.0), "mag": sc(9.0), "acf": sc(4.0)})
    assert check_heading(cal_bad, "acf").level == "doubtful"
    assert assess(heading=worse, velocity=_vel(0.2), mean_speed_mps=7.0).status == "failed"


def test_heldout_folds_never_open_a_long_gap():
    t = 1.7e9 + np.arange(40.0)
    t = np.delete(t, [10, 11])  # a 3 s gap
    e = np.arange(t.size, dtype=float) * 5.0
    e[25] = e[24]  # a repeated fix
    gps = SimpleNamespace(stamp_s=t, utm_e_m=e, utm_n_m=np.zeros(t.size))
    f = heldout_folds(gps)
    assert set(np.unique(f)) == {-1, 0, 1}
    for k in (0, 1):
        kept = t[f != k]
        assert np.diff(kept).max() <= 3.0 + 1e-9  # only the gap that was there
    assert f[9] == -1 and f[10] == -1  # the neighbours of the gap stay in
    assert f[24] == -1 and f[25] == -1 and f[26] == -1  # and those of the repeated fix
    assert np.all((f[1:] < 0) | (f[:-1] < 0) | (f[1:] != f[:-1]))  # no neighbours together


# --------------------------------------------------------------------------- simulated


def _wobbly_pitch(rec):
    """The drive as a unit whose attitude filter wobbles would record it: its own pitch
    10 deg off, oscillating with a 45 s period (every sample keeps its other channels)."""
    imu = rec.require_imu()
    t = imu.stamp_s
    ypr = np.array(imu.ypr, float)
    ypr[:, 1] += np.radians(10.0) * np.sin(2 * np.pi * (t - t[0]) / 45.0)
    return replace(rec, imu=replace(imu, ypr=ypr))


@pytest.fixture(scope="module")
def wobbly():
    c = sim.simulate("circles", seed=0)
    d = sim.simulate("driving", seed=1)
    return c.recording, _wobbly_pitch(d.recording), truth_from_sim(c, d)


def test_forced_diverging_velocity_is_flagged_everywhere(wobbly, tmp_path):
    circles, drive, truth = wobbly
    forced = AnalyzeSettings(velocity=VelocitySettings(method="gps_ls", pitch_source="ypr"),
                             run_ahrs=False)
    a = analyze(circles, drive, forced, truth=truth)
    assert a.velocity.pitch_source == "ypr" and a.velocity_choice is None  # as asked
    assert a.velocity.score.rms_mps > 3.0  # it diverged (measured 7.7 m/s)
    assert a.quality.stage("velocity").level == "failed"
    assert a.quality.status == "failed"
    files = write_outputs(a, tmp_path / "out", figures=False)
    m = json.loads(files.metrics_json.read_text())
    assert m["quality"]["status"] == "failed"
    qv = m["quality"]["stages"]["velocity"]
    assert qv["level"] == "failed" and "gps_ls (pitch ypr)" in qv["reason"]
    assert m["velocity"]["heldout_rms_vs_gps_mps"] > 3.0  # its honest score too
    text = summary_text(a, files)
    assert "quality: failed" in text and "QUALITY FAILED: velocity" in text
    html = files.report_html.read_text()
    body = html[html.index("<body"):]
    # the banner: before the first section of the report
    first = body.index('class="notice"')
    assert "QUALITY FAILED: velocity" in body[first:first + 2000]
    assert first < body.index("<h2")


def test_defaults_choose_a_plausible_velocity_and_say_what_was_rejected(wobbly, tmp_path):
    circles, drive, truth = wobbly
    a = analyze(circles, drive, AnalyzeSettings(run_ahrs=False), truth=truth)
    ch = a.velocity_choice
    assert ch is not None and ch.plausible
    assert (ch.method, ch.pitch_source) != ("gps_ls", "ypr")
    assert (a.velocity.method, a.velocity.pitch_source) == (ch.method, ch.pitch_source)
    by = {(c.method, c.pitch_source): c for c in ch.candidates}
    assert by["gps_ls", "ypr"].level == "failed"  # the unit's wobbly pitch
    assert "gps_ls/ypr" in ch.note and "not chosen" in ch.note
    # the one chosen has the lowest held-out score of the plausible ones
    ok = [c for c in ch.candidates if c.level == "ok"]
    assert ch.heldout_rms_mps == min(c.rms_heldout_mps for c in ok)
    # and against the truth it is right
    v_true = np.interp(a.velocity.stamp_s, truth.stamp_s, truth.speed_mps)
    assert np.sqrt(np.mean((a.velocity.v_mps - v_true) ** 2)) < 0.4
    assert a.quality.stage("velocity").level == "ok"
    assert a.quality.status == "ok"
    files = write_outputs(a, tmp_path / "out", report=False)
    m = json.loads(files.metrics_json.read_text())
    assert m["velocity"]["choice"]["method"] == ch.method
    assert m["quality"]["stages"]["velocity"]["flags"][0]["check"] == "velocity_choice"
    assert "not chosen as implausible: gps_ls/ypr" in summary_text(a, files)


def _graded(amp: float) -> Scenario:
    """The city loop with hills of grade ``amp`` (up, down) on every other leg."""
    p = driving().profile
    k = np.arange(p.t_s.size)
    g = np.where(k % 4 == 1, amp, np.where(k % 4 == 3, -amp, 0.0))
    g = np.where(p.speed_mps > 3.0, g, 0.0)
    return Scenario("graded", replace(p, grade_rad=g), description="graded city loop")


def _mag_rms_deg(res, truth) -> float:
    return float(np.degrees(np.sqrt(np.mean(wrap_rad(res.yaw_mag - truth.yaw_mag_rad) ** 2))))


@pytest.mark.parametrize("seed", [0, 2])
def test_default_magnetometer_heading_on_graded_drives(seed):
    c = sim.simulate("circles", seed=seed)
    d = sim.simulate(_graded(0.05), seed=seed + 1)
    cal = fit_calibration(c.recording.require_imu())
    imu, gps = d.recording.require_imu(), d.recording.gps
    auto = estimate_headings(imu, gps, cal, HeadingSettings())
    flat = estimate_headings(imu, gps, cal, HeadingSettings(tilt_compensate=False))
    unit = estimate_headings(imu, gps, cal, HeadingSettings(tilt_compensate=True))
    assert _mag_rms_deg(flat, d.truth) > 2.0  # the grades matter (measured 2.6)
    assert _mag_rms_deg(auto, d.truth) < 1.0  # measured 0.91, 0.96
    assert _mag_rms_deg(auto, d.truth) < _mag_rms_deg(unit, d.truth)  # the unit's: 1.1-1.2
    assert any(n.startswith("tilt compensation: gps (auto") for n in auto.notes)


def test_default_magnetometer_heading_on_the_flat_drive_is_not_worse():
    c = sim.simulate("circles", seed=2)
    d = sim.simulate("driving", seed=3)  # one gentle 3 % hill
    cal = fit_calibration(c.recording.require_imu())
    imu, gps = d.recording.require_imu(), d.recording.gps
    auto = estimate_headings(imu, gps, cal, HeadingSettings())
    flat = estimate_headings(imu, gps, cal, HeadingSettings(tilt_compensate=False))
    assert _mag_rms_deg(auto, d.truth) < _mag_rms_deg(flat, d.truth) + 0.05


def test_gyro_consistency_sees_a_tilt_taken_for_a_turn():
    t = 1.7e9 + np.arange(0, 600, 0.025)
    gyro = np.cumsum(np.full(t.size, 0.001))  # turning slowly
    wobble = np.radians(3.0) * np.sin(2 * np.pi * (t - t[0]) / 40.0)
    clean = gyro + 0.7  # any offset: filtered out
    assert gyro_consistency_rad(t, clean, gyro) < 1e-6
    score = gyro_consistency_rad(t, clean + wobble, gyro)
    assert score == pytest.approx(np.radians(3.0) / np.sqrt(2), rel=0.05)


# --------------------------------------------------------------------------- real


@pytest.mark.realdata
def test_ruggles_numbers_are_not_worse(tmp_path):
    circles = real_path("ruggles-2024-ros1", "circles", "circle_imu.bag")
    imu = real_path("ruggles-2024-ros1", "driving", "town_imu.csv")
    gps = real_path("ruggles-2024-ros1", "driving", "town_gps.bag")
    out = tmp_path / "out"
    assert main(["analyze", "--circles", str(circles), "--driving", str(imu), str(gps),
                 "-o", str(out), "--quiet", "--no-ahrs", "--no-report"]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["quality"]["status"] == "ok"
    v = m["velocity"]
    assert (v["method"], v["pitch_source"]) == ("gps_ls", "gps")  # chosen by the score
    assert v["rms_vs_gps_mps"] < 0.385  # before: 0.382
    assert v["heldout_rms_vs_gps_mps"] < 0.40  # measured 0.39
    assert m["heading"]["acf"]["rms_vs_gps_course_deg"] < 3.54  # before: 3.533
    assert any(n.startswith("tilt compensation: none (auto") for n in m["heading"]["notes"])
    dr = m["dead_reckoning"]
    assert dr["time_within_2m_s"] > 36.8  # before: 36.87
    assert dr["fair"]["median_err_at_m"][-1] < 73.8  # before: 73.74
    # an override is honoured and judged: the unit's pitch, forced
    out2 = tmp_path / "forced"
    assert main(["analyze", "--circles", str(circles), "--driving", str(imu), str(gps),
                 "-o", str(out2), "--quiet", "--no-ahrs", "--no-report",
                 "--velocity-method", "interp", "--pitch", "none",
                 "--tilt-compensate", "on"]) == 0
    m2 = json.loads((out2 / "metrics.json").read_text())
    assert (m2["velocity"]["method"], m2["velocity"]["pitch_source"]) == ("interp", "none")
    assert "choice" not in m2["velocity"]
    assert not any("(auto" in n for n in m2["heading"]["notes"])


def test_dead_reckoning_heading_chosen_by_its_score():
    from imunav.selection import choose_heading

    def sc(x):
        return SimpleNamespace(rms_deg=x)

    # an adaptive filter that went wrong (worse than the raw magnetometer) is not used
    h = SimpleNamespace(scores={"mag_raw": sc(10.0), "mag": sc(6.0), "cf": sc(7.0),
                                "acf": sc(14.0), "gyro": sc(1.0)})
    key, note = choose_heading(h)
    assert key == "mag" and "acf 14.0 deg" in note  # never the drifting gyro
    assert check_heading(h, key).level == "ok"
    assert check_heading(h, "acf").level == "failed"
    tie = SimpleNamespace(scores={"acf": sc(2.2), "cf": sc(2.2), "mag": sc(2.3)})
    assert choose_heading(tie)[0] == "acf"
    assert choose_heading(SimpleNamespace(scores={}))[0] == "acf"


def test_when_no_velocity_is_plausible_the_stage_says_so():
    from imunav.selection import choose_velocity

    d = sim.simulate("driving", seed=5, duration_s=300.0)
    rec = d.recording
    g = rec.gps
    # a GPS whose speed is three times the car's (a unit error in the speed and track)
    e0, n0 = g.utm_e_m[0], g.utm_n_m[0]
    bad = replace(g, utm_e_m=e0 + 3.0 * (g.utm_e_m - e0), utm_n_m=n0 + 3.0 * (g.utm_n_m - n0),
                  speed_mps=3.0 * g.speed_mps)
    ch = choose_velocity(rec.require_imu(), bad, VelocitySettings(gps_lag_s=0.0),
                         mean_speed_mps=3.0 * 7.0)
    assert not ch.plausible
    assert all(c.level != "ok" for c in ch.candidates)
    assert ch.note.startswith("NO PLAUSIBLE FORWARD VELOCITY")
    a = analyze(sim.simulate("circles", seed=0).recording,
                replace(rec, gps=bad), AnalyzeSettings(run_ahrs=False))
    assert a.quality.stage("velocity").level in ("doubtful", "failed")
    assert a.quality.status != "ok"


def test_speed_scale_seen_by_the_imu_alone():
    from imunav.quality import check_dynamics, speed_scale_flag

    rng = np.random.default_rng(1)
    ay = rng.normal(0.0, 1.0, 500)

    def dyn(k):
        return SimpleNamespace(used=np.ones(500, bool), wx_mps2=k * ay, ay_obs_mps2=ay,
                               correlation=1.0, x_c_m=1.0)

    assert speed_scale_flag(dyn(1.0)).level == "ok"
    assert speed_scale_flag(dyn(0.9)).level == "ok"
    assert speed_scale_flag(dyn(1.5)).level == "doubtful"
    assert speed_scale_flag(dyn(1 / 1.5)).level == "doubtful"  # symmetric
    assert check_dynamics(dyn(3.0)).level == "failed"
    assert speed_scale_flag(SimpleNamespace(used=np.zeros(5, bool))) is None


def test_speed_scale_not_telling_where_turning_does_not_explain_the_lateral_acceleration():
    """A drive that barely turns: the lateral acceleration is vibration, any velocity gives a
    tiny ratio; the check says it is not telling instead of failing a good velocity (a
    truncated 34 s simulated drive gave 0.04 and 'no plausible velocity'). A scaled but
    correlated velocity is still caught (the correlation does not see the scale)."""
    from imunav.quality import speed_scale_flag

    rng = np.random.default_rng(2)
    ay = rng.normal(0.0, 1.0, 500)
    wx = 0.05 * rng.normal(0.0, 1.0, 500)  # uncorrelated with ay, 20x smaller
    flag = speed_scale_flag(SimpleNamespace(used=np.ones(500, bool), wx_mps2=wx,
                                            ay_obs_mps2=ay))
    assert flag.level == "ok" and "not telling" in flag.reason
    noisy = 3.0 * (ay + 0.5 * rng.normal(0.0, 1.0, 500))  # 3x, correlated ~0.9
    flag = speed_scale_flag(SimpleNamespace(used=np.ones(500, bool), wx_mps2=noisy,
                                            ay_obs_mps2=ay))
    assert flag.level == "failed"
