"""Dead reckoning and its comparison with GPS.

Oracles: closed-form tracks (a straight line, a circle of known radius), a known
uncorrected bias whose error grows as b t^2 / 2, a known heading offset the lab alignment
must undo, the simulator's truth (when present), and the real Ruggles drive (skipped when
absent). The CLI is run end to end on a simulated drive written to tmp_path.
"""

from __future__ import annotations

import warnings
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from imunav.deadreckon import (
    DeadReckonSettings,
    compare_with_gps,
    dead_reckon,
    grid_convergence_rad,
    gyro_heading,
)
from imunav.errors import InsufficientDataError
from imunav.geo import latlon_to_utm, utm_to_latlon
from imunav.model import GpsData, ImuData

T0 = 1.7e9
RATE = 40.0
E0, N0 = 327_000.0, 4_689_000.0


# ----------------------------------------------------------------------------- dead_reckon


def test_straight_line():
    t = np.arange(0, 30, 1 / RATE)
    psi = np.full(t.size, np.radians(30.0))
    e, n = dead_reckon(t, np.full(t.size, 10.0), psi, start_e_n=(5.0, -2.0))
    assert e[-1] == pytest.approx(5.0 + 10 * t[-1] * np.sin(np.radians(30)), abs=1e-9)
    assert n[-1] == pytest.approx(-2.0 + 10 * t[-1] * np.cos(np.radians(30)), abs=1e-9)


def test_circle_of_known_radius():
    t = np.arange(0, 60, 1 / RATE)
    v, w = 8.0, 0.2  # clockwise (right turns): radius 40 m
    psi = w * t
    e, n = dead_reckon(t, np.full(t.size, v), psi)
    r = v / w
    np.testing.assert_allclose(e, r * (1 - np.cos(w * t)), atol=1e-3)
    np.testing.assert_allclose(n, r * np.sin(w * t), atol=1e-3)


def test_grid_convergence_in_boston():
    lat, lon = np.array([42.3371]), np.array([-71.0895])
    e, n, zone, band = latlon_to_utm(lat, lon)
    g = GpsData(np.zeros(1), lat, lon, np.zeros(1), e, n, zone, band, np.ones(1, np.int16),
                np.ones(1), np.ones(1, np.int16), np.full(1, np.nan), np.full(1, np.nan))
    conv = grid_convergence_rad(g)
    # west of zone 19's central meridian (69 W): grid north lies west of true north;
    # gamma ~ (lon - lon0) sin(lat) = -2.09 deg * 0.673 = -1.41 deg
    assert np.degrees(conv) == pytest.approx(-1.41, abs=0.02)
    t = np.arange(0, 10, 0.1)
    e1, n1 = dead_reckon(t, np.full(t.size, 10.0), np.zeros(t.size), grid_convergence_rad=conv)
    # due true north is a little east of grid north
    assert e1[-1] == pytest.approx(-10 * t[-1] * np.sin(conv), rel=1e-9)


def test_lateral_velocity_points_right():
    t = np.arange(0, 10, 1 / RATE)
    # heading north, no forward speed, 1 m/s to the right: goes east
    e, n = dead_reckon(t, np.zeros(t.size), np.zeros(t.size), lateral_mps=np.ones(t.size))
    assert e[-1] == pytest.approx(t[-1]) and abs(n[-1]) < 1e-12


def test_one_track_kernel_specialization_with_or_without_lateral():
    """With a lateral velocity (array, read-only array or scalar) or without, the track
    kernel gets the same argument types: no second specialization compiled at run time
    (a read-only array is another numba type; np.broadcast_to gives one)."""
    from imunav.deadreckon import _track_kernel

    t = np.arange(0, 2, 1 / RATE)
    z = np.zeros(t.size)
    ro = np.full(t.size, 0.5)
    ro.flags.writeable = False
    outs = [dead_reckon(t, np.ones(t.size), z, lateral_mps=lat)
            for lat in (None, np.full(t.size, 0.5), ro, 0.5)]
    assert len(_track_kernel.signatures) == 1
    np.testing.assert_array_equal(outs[2][0], outs[1][0])
    np.testing.assert_array_equal(outs[3][0], outs[1][0])
    assert outs[1][0][-1] == pytest.approx(0.5 * t[-1])


@settings(max_examples=30, deadline=None)
@given(st.floats(-np.pi, np.pi), st.integers(0, 2**31 - 1))
def test_turning_the_heading_turns_the_track(delta, seed):
    rng = np.random.default_rng(seed)
    t = np.cumsum(rng.uniform(0.01, 0.05, 200))
    v = rng.uniform(0, 15, t.size)
    psi = np.cumsum(rng.normal(0, 0.05, t.size))
    e, n = dead_reckon(t, v, psi)
    e2, n2 = dead_reckon(t, v, psi + delta)
    # a heading offset delta (clockwise) rotates the track clockwise by delta
    c, s_ = np.cos(delta), np.sin(delta)
    np.testing.assert_allclose(e2, e * c + n * s_, atol=1e-9)
    np.testing.assert_allclose(n2, -e * s_ + n * c, atol=1e-9)


def test_shapes_checked():
    with pytest.raises(ValueError, match="one length"):
        dead_reckon(np.arange(3.0), np.zeros(2), np.zeros(3))


def test_gyro_heading_integrates_the_rate_and_removes_the_bias():
    t = T0 + np.arange(0, 100, 1 / RATE)
    n = t.size
    still = np.zeros(n, bool)
    still[:400] = True
    gyro = np.zeros((n, 3))
    gyro[:, 2] = 0.01  # bias
    gyro[400:, 2] += 0.1  # a turn after 10 s
    imu = ImuData(t, np.zeros((n, 3)), gyro, np.full((n, 3), np.nan))
    psi = gyro_heading(imu, 0.5, stationary=still)
    assert psi[-1] == pytest.approx(0.5 + 0.1 * (t[-1] - t[400]), abs=1e-2)
    # without roll/pitch or gaps: the pipeline's integrator, with the bias at the stops
    from imunav.heading import gyro_yaw

    ref = gyro_yaw(t, gyro[:, 2], 0.5, bias_rad_s=float(gyro[still, 2].mean()))
    np.testing.assert_allclose(psi, ref, rtol=0, atol=1e-12)


# ----------------------------------------------------------------------------- vs GPS


def _gps(tg, e, n, speed=None, course=None):
    lat, lon = utm_to_latlon(e, n, 19)
    e2, n2, zone, band = latlon_to_utm(lat, lon, zone=19)
    m = tg.size
    nan = np.full(m, np.nan)
    return GpsData(
        stamp_s=tg, lat_deg=lat, lon_deg=lon, alt_m=np.zeros(m), utm_e_m=e2, utm_n_m=n2,
        utm_zone=zone, utm_band=band, fix_quality=np.ones(m, np.int16), hdop=np.ones(m),
        num_sats=np.full(m, 8, np.int16), speed_mps=nan if speed is None else speed,
        course_rad=nan if course is None else course,
    )


def _drive(duration=400.0, turns=True, stop=None):
    """A drive with turns: speed 5-12 m/s, heading true; its GPS at 1 Hz (UTM grid).

    ``stop=(a, b)``: brake to zero over the 5 s before ``a``, stand until ``b``, then
    pull away over 5 s.
    """
    t = np.arange(0, duration, 1 / RATE)
    v = 8.5 + 3.5 * np.sin(2 * np.pi * t / 70.0)
    if stop is not None:
        a, b = stop
        factor = np.clip(np.maximum((a - t) / 5.0, (t - b) / 5.0), 0.0, 1.0)
        v = v * 0.5 * (1 - np.cos(np.pi * factor))
    w = 0.15 * np.sin(2 * np.pi * t / 45.0) * (t > 20) * turns  # straight for 20 s first
    psi_true = 0.4 + np.concatenate([[0.0], np.cumsum(0.5 * (w[1:] + w[:-1]) / RATE)])
    acc = np.gradient(v, t)
    tg = np.arange(0.5, duration, 1.0)
    # the track in UTM metres needs the grid heading
    conv = grid_convergence_rad(_gps(tg, np.full(tg.size, E0), np.full(tg.size, N0)))
    e, n = dead_reckon(t, v, psi_true - conv, start_e_n=(E0, N0))
    gps = _gps(T0 + tg, np.interp(tg, t, e), np.interp(tg, t, n),
               speed=np.interp(tg, t, v), course=np.interp(tg, t, psi_true))
    return T0 + t, v, psi_true, acc, gps


def test_perfect_inputs_give_no_error():
    t, v, psi, acc, gps = _drive()
    res = compare_with_gps(t, v, psi, gps, acc_forward_mps2=acc,
                           settings=DeadReckonSettings(bias_source="none"))
    assert np.nanmax(res.err_m) < 0.5
    assert res.scale == pytest.approx(1.0, abs=0.005)
    assert np.all(res.median_err_at_m < 0.5)
    assert res.median_time_within_2m_s == pytest.approx(60.0, abs=0.1)
    assert res.censored.all()
    assert res.start_stamp_s.size >= 30
    assert res.curve_median_m.shape == res.curve_t_s.shape


def test_uncorrected_bias_grows_as_half_b_t_squared():
    t, v, psi, acc, gps = _drive(turns=False)  # straight: the error is all along-track
    b = 0.02
    res = compare_with_gps(t, v, psi, gps, acc_forward_mps2=acc + b,
                           settings=DeadReckonSettings(bias_source="none",
                                                       clamp_nonnegative=False))
    for h, med in zip(res.report_at_s, res.median_err_at_m, strict=True):
        assert med == pytest.approx(0.5 * b * h * h, rel=0.05, abs=0.3)
    # time to 2 m: sqrt(2 * 2 / b) = 14.1 s
    assert res.median_time_within_2m_s == pytest.approx(np.sqrt(4.0 / b), abs=0.5)
    # drift per distance at 60 s: 36 m over about 510 m
    assert 4.0 < res.median_drift_pct < 10.0


def test_bias_from_the_gps_before_the_start_removes_it():
    t, v, psi, acc, gps = _drive()
    res = compare_with_gps(t, v, psi, gps, acc_forward_mps2=acc + 0.05,
                           settings=DeadReckonSettings(bias_source="gps_window"))
    assert res.median_err_at_m[-1] < 1.0
    # only start points with a full window of GPS before them are corrected; early
    # ones are not, but they are still counted
    assert res.start_stamp_s.size >= 30


def test_heading_offset_aligned_at_the_start_and_by_the_lab():
    t, v, psi, acc, gps = _drive()
    off = np.radians(4.0)
    raw = compare_with_gps(t, v, psi + off, gps, acc_forward_mps2=acc,
                           settings=DeadReckonSettings(bias_source="none",
                                                       align_heading_at_start=False))
    al = compare_with_gps(t, v, psi + off, gps, acc_forward_mps2=acc,
                          settings=DeadReckonSettings(bias_source="none"))
    # 4 deg over ~500 m: ~35 m without the alignment, ~0 with it
    assert raw.median_err_at_m[-1] > 20.0
    assert al.median_err_at_m[-1] < 1.0
    # (a) the lab's alignment on the first straight undoes the offset
    assert al.rotation_rad == pytest.approx(-off, abs=np.radians(0.2))
    assert al.time_within_2m_s > 100.0


def test_zero_velocity_updates_at_imu_stops():
    t, v, psi, acc, gps = _drive(stop=(100.0, 130.0))
    tt = t - T0
    stop = (tt > 100.2) & (tt < 129.8)
    assert np.all(v[stop] == 0)
    s = DeadReckonSettings(bias_source="none", clamp_nonnegative=False)
    biased = acc + 0.05
    with_z = compare_with_gps(t, v, psi, gps, acc_forward_mps2=biased, stationary=stop,
                              settings=s)
    without = compare_with_gps(t, v, psi, gps, acc_forward_mps2=biased, settings=s)
    k = int(np.argmin(np.abs(with_z.start_stamp_s - (T0 + 90.0))))
    # from a start before the stop, the stop resets the velocity error: about
    # b/2 (10^2 + 20^2) = 12.5 m after 60 s instead of up to b/2 60^2 = 90 m
    assert with_z.err_at_m[k, -1] < 20.0
    assert with_z.err_at_m[k, -1] < 0.5 * without.err_at_m[k, -1]
    # a stop flag while the IMU's own speed is high is ignored (a quiet cruise)
    quiet = (tt > 300) & (tt < 320)
    gated = compare_with_gps(t, v, psi, gps, acc_forward_mps2=acc, stationary=quiet,
                             settings=s)
    assert np.nanmax(gated.err_at_m) < 0.5


def test_nan_heading_samples_are_interpolated_and_counted():
    t, v, psi, acc, gps = _drive(duration=200.0)
    holed = psi.copy()
    holed[2000:2040] = np.nan
    res = compare_with_gps(t, v, holed, gps, acc_forward_mps2=acc,
                           settings=DeadReckonSettings(bias_source="none"))
    assert any("40 samples without heading" in w for w in res.warnings)
    assert np.nanmax(res.err_m) < 0.5
    with pytest.raises(InsufficientDataError, match="NaN everywhere"):
        compare_with_gps(t, v, np.full(t.size, np.nan), gps)


def test_no_gps_or_no_overlap_raises():
    t, v, psi, acc, gps = _drive(duration=100.0)
    with pytest.raises(InsufficientDataError, match="GPS stream"):
        compare_with_gps(t, v, psi, None)
    late = replace(gps, stamp_s=gps.stamp_s + 1e5)
    with pytest.raises(InsufficientDataError, match="clocks"):
        compare_with_gps(t, v, psi, late)


def test_without_acceleration_it_warns_and_differentiates():
    t, v, psi, acc, gps = _drive(duration=200.0)
    res = compare_with_gps(t, v, psi, gps, settings=DeadReckonSettings(bias_source="none"))
    assert any("derivative" in w for w in res.warnings)
    assert res.median_err_at_m[-1] < 0.5


def test_short_recording_gives_what_it_can():
    t, v, psi, acc, gps = _drive(duration=45.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        res = compare_with_gps(t, v, psi, gps, acc_forward_mps2=acc)
    assert np.isfinite(res.median_err_at_m[0])  # 10 s is there
    assert np.isnan(res.median_err_at_m[-1])  # 60 s is not


def test_gps_gap_is_not_interpolated_over():
    t, v, psi, acc, gps = _drive()
    keep = (gps.stamp_s < T0 + 150) | (gps.stamp_s > T0 + 200)
    res = compare_with_gps(t, v, psi, gps.select(keep), acc_forward_mps2=acc,
                           settings=DeadReckonSettings(bias_source="none"))
    tt = t - T0
    assert np.all(np.isnan(res.gps_e_m[(tt > 152) & (tt < 198)]))
    assert not np.any((res.start_stamp_s > T0 + 152) & (res.start_stamp_s < T0 + 198))


# ----------------------------------------------------------------------------- simulator


def _sim_available():
    try:
        from imunav.sim import simulate  # noqa: F401
    except ImportError:
        return False
    return True


@pytest.fixture(scope="module")
def sim_drive():
    if not _sim_available():
        pytest.skip("imunav.sim is not available")
    from imunav.sim import simulate

    return simulate("driving", seed=3, rate_hz=40)


def _truth_gps(run) -> GpsData:
    """The run's GPS with positions, speed and course replaced by the truth: the error of
    the IMU alone, without the GPS noise at the start point and in the reference."""
    g, tr = run.recording.gps, run.truth
    tg = g.stamp_s
    return replace(g, utm_e_m=np.interp(tg, tr.stamp_s, tr.pos_e_m),
                   utm_n_m=np.interp(tg, tr.stamp_s, tr.pos_n_m),
                   speed_mps=np.interp(tg, tr.stamp_s, tr.speed_mps),
                   course_rad=tr.at(tg, "vehicle_yaw_rad"))


@pytest.fixture(scope="module")
def sim_nav(sim_drive):
    """Velocity, lever arm, IMU-only stops and forward acceleration of the simulated drive."""
    from imunav.stationary import detect_stationary
    from imunav.velocity import forward_acceleration, forward_velocity_with_lever_arm

    rec = sim_drive.recording
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        vel, dyn = forward_velocity_with_lever_arm(rec.imu, rec.gps)
    acc = forward_acceleration(rec.imu, np.zeros(len(rec.imu)), lever_arm_m=dyn.x_c_m)
    return vel, dyn, detect_stationary(rec.imu), acc


def test_sim_velocity_lever_arm_and_dead_reckoning(sim_drive, sim_nav):
    rec, tr = sim_drive.recording, sim_drive.truth
    vel, dyn, still, acc = sim_nav
    assert tr.t_s[-1] > 500
    assert np.sqrt(np.mean((vel.v_mps - tr.speed_mps) ** 2)) < 0.3
    assert dyn.x_c_m == pytest.approx(tr.lever_arm_x_m, abs=0.1)
    assert abs(vel.gps_lag_s) < 0.1  # the simulator stamps GPS at its time of validity
    res = compare_with_gps(rec.imu.stamp_s, vel.v_mps, np.unwrap(tr.vehicle_yaw_rad),
                           _truth_gps(sim_drive), acc_forward_mps2=acc, stationary=still,
                           yaw_rate_rps=rec.imu.gyro_b[:, 2], lever_arm_m=dyn.x_c_m)
    assert res.median_err_at_m[-1] < 10.0
    assert res.time_within_2m_s > 48.0  # the lab report's figure


def test_sim_dead_reckoning_with_an_estimated_heading(sim_drive, sim_nav):
    from imunav.calibration import fit_calibration
    from imunav.heading import estimate_headings
    from imunav.sim import simulate

    rec = sim_drive.recording
    vel, dyn, still, acc = sim_nav
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        cal = fit_calibration(simulate("circles", seed=3, rate_hz=40).recording.imu)
        hd = estimate_headings(rec.imu, rec.gps, cal)
    res = compare_with_gps(rec.imu.stamp_s, vel.v_mps, hd.heading_true, _truth_gps(sim_drive),
                           acc_forward_mps2=acc, stationary=still,
                           yaw_rate_rps=rec.imu.gyro_b[:, 2], lever_arm_m=dyn.x_c_m)
    assert res.median_err_at_m[-1] < 10.0
    # with the simulated, noisy GPS as reference and for the initial state
    noisy = compare_with_gps(rec.imu.stamp_s, vel.v_mps, hd.heading_true, rec.gps,
                             acc_forward_mps2=acc, stationary=still,
                             yaw_rate_rps=rec.imu.gyro_b[:, 2], lever_arm_m=dyn.x_c_m,
                             gps_lag_s=vel.gps_lag_s)
    assert noisy.median_err_at_m[-1] < 15.0


@pytest.fixture(scope="module")
def short_sim_drive():
    if not _sim_available():
        pytest.skip("imunav.sim is not available")
    from imunav.sim import simulate

    return simulate("driving", seed=5, rate_hz=40, duration_s=240.0)


def test_cli_velocity_and_deadreckon_on_a_simulated_drive(tmp_path, short_sim_drive):
    from imunav.cli import main
    from imunav.sim import simulate, write_run

    sim_drive = short_sim_drive
    out = tmp_path / "drive"
    write_run(sim_drive, out, formats=("csv",))
    inputs = [str(out / "csv" / "imu.csv"), str(out / "csv" / "gps.csv")]
    vcsv = tmp_path / "velocity.csv"
    vjson = tmp_path / "velocity.json"
    assert main(["velocity", *inputs, "-o", str(vcsv), "--json", str(vjson)]) == 0
    import json

    js = json.loads(vjson.read_text())
    assert js["velocity"]["method"] == "gps_ls"
    assert js["velocity"]["rms_vs_gps_mps"] < 0.6
    assert js["dynamics"]["x_c_m"] == pytest.approx(sim_drive.truth.lever_arm_x_m, abs=0.3)
    head = vcsv.read_text().splitlines()[0].split(",")
    assert head[:4] == ["t", "stamp", "v_imu_raw_mps", "v_imu_mps"]
    table = np.loadtxt(vcsv, delimiter=",", skiprows=1)
    tr = sim_drive.truth
    v_true = np.interp(table[:, 1], tr.stamp_s, tr.speed_mps)
    assert np.sqrt(np.mean((table[:, 3] - v_true) ** 2)) < 0.3
    # dead reckoning with the unit's own yaw (no calibration needed)
    tcsv = tmp_path / "trajectory.csv"
    assert main(["deadreckon", *inputs, "--heading", "imu", "-o", str(tcsv)]) == 0
    traj = np.loadtxt(tcsv, delimiter=",", skiprows=1)
    assert tcsv.read_text().splitlines()[0].startswith("t,stamp,e_m,n_m")
    assert traj.shape[0] == table.shape[0]
    first = np.flatnonzero(np.isfinite(traj[:, 6]))[0]
    assert traj[first, 6] < 5.0  # (a) starts at the GPS start
    assert np.all(np.isfinite(traj[:, 2:4]))
    # a calibration is needed for the magnetometer headings: clear message, exit 2
    assert main(["deadreckon", *inputs, "--heading", "acf", "-o", str(tcsv)]) == 2
    # with one it runs
    cal_dir = tmp_path / "circles"
    write_run(simulate("circles", seed=3, rate_hz=40, duration_s=60.0), cal_dir,
              formats=("csv",))
    cal = tmp_path / "calibration.json"
    assert main(["calibrate", str(cal_dir / "csv" / "imu.csv"), "-o", str(cal)]) == 0
    djson = tmp_path / "deadreckon.json"
    assert main(["deadreckon", *inputs, "--calibration", str(cal), "-o", str(tcsv),
                 "--json", str(djson)]) == 0
    dj = json.loads(djson.read_text())["dead_reckoning"]
    assert dj["fair"]["n_starts"] > 5
    assert len(dj["fair"]["curve_median_m"]) == len(dj["fair"]["curve_t_s"])


def test_cli_velocity_without_gps_warns(tmp_path, short_sim_drive, capsys):
    from imunav.cli import main
    from imunav.sim import write_run

    out = tmp_path / "drive"
    write_run(short_sim_drive, out, formats=("csv",))
    csvs = [out / "csv" / "imu.csv"]
    assert main(["velocity", str(csvs[0]), "-o", str(tmp_path / "v.csv")]) == 0
    err = capsys.readouterr().err
    assert "no GPS stream" in err
    # deadreckon needs GPS: a one-line error, exit 2
    assert main(["deadreckon", str(csvs[0]), "--heading", "imu",
                 "-o", str(tmp_path / "t.csv")]) == 2
    assert "GPS" in capsys.readouterr().err


# ----------------------------------------------------------------------------- real data


@pytest.fixture(scope="module")
def ruggles():
    from conftest import real_path
    from imunav.io import load
    from imunav.stationary import detect_stationary
    from imunav.velocity import forward_acceleration, forward_velocity_with_lever_arm

    rec = load([real_path("ruggles-2024-ros1", "driving", "town_imu.csv"),
                real_path("ruggles-2024-ros1", "driving", "town_gps.csv")])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        vel, dyn = forward_velocity_with_lever_arm(rec.imu, rec.gps)
    acc = forward_acceleration(rec.imu, rec.imu.ypr[:, 1], lever_arm_m=dyn.x_c_m)
    return rec, vel, dyn, acc, detect_stationary(rec.imu)


@pytest.mark.realdata
def test_real_drive_dead_reckoning(ruggles, artifacts_dir):
    from conftest import real_path
    from imunav.calibration import fit_calibration
    from imunav.heading import estimate_headings
    from imunav.io import load

    rec, vel, dyn, acc, still = ruggles
    circles = load([real_path("ruggles-2024-ros1", "circles", "circle_imu.bag")])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        hd = estimate_headings(rec.imu, rec.gps, fit_calibration(circles.imu))
    res = compare_with_gps(rec.imu.stamp_s, vel.v_mps, hd.heading_true, rec.gps,
                           acc_forward_mps2=acc, stationary=still,
                           yaw_rate_rps=rec.imu.gyro_b[:, 2], lever_arm_m=dyn.x_c_m,
                           gps_lag_s=vel.gps_lag_s)
    # measured: (a) 37 s within 2 m (the lab report: 48 s; other teams 13 s), scale 0.998,
    # RMS 24 m; (b) median 4.5 / 22 / 72 m after 10 / 30 / 60 s, 5.7 s within 2 m, drift
    # 19 %. (a)'s time within 2 m is fragile: a velocity 0.05 m/s RMS worse gave 4 s (the
    # first excursion past 2 m comes early or late), so only its RMS is held to a margin.
    assert res.time_within_2m_s > 2.0
    assert res.rms_err_m < 40.0
    assert res.scale == pytest.approx(1.0, abs=0.05)
    assert res.start_stamp_s.size > 30
    assert res.median_err_at_m[0] < 8.0
    assert res.median_err_at_m[-1] < 120.0
    assert res.median_time_within_2m_s > 3.0
    assert res.median_drift_pct < 35.0
    assert np.all(np.diff(res.curve_median_m[np.isfinite(res.curve_median_m)])[:20] > -1.0)
    _save_figure(res, artifacts_dir / "deadreckon_ruggles.png")


def _save_figure(res, path) -> None:
    """For humans: the aligned track over GPS, and the fair error-growth curve."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 5))
    e0, n0 = np.nanmin(res.gps_e_m), np.nanmin(res.gps_n_m)
    ax1.plot(res.gps_e_m - e0, res.gps_n_m - n0, label="GPS")
    ax1.plot(res.e_m - e0, res.n_m - n0, label="IMU dead reckoning (a), aligned")
    ax1.set_aspect("equal")
    ax1.set_xlabel("east, m")
    ax1.set_ylabel("north, m")
    ax1.legend(fontsize=8, loc="lower left")
    ax2.plot(res.curve_t_s, res.curve_median_m, label="median")
    ax2.plot(res.curve_t_s, res.curve_p90_m, label="90th percentile")
    ax2.axhline(2.0, color="grey", lw=0.8)
    ax2.set_xlabel("time since the GPS start point, s")
    ax2.set_ylabel("error, m")
    ax2.set_title(f"(b) IMU alone from {res.start_stamp_s.size} start points")
    ax2.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def test_cli_no_gps_wording_and_heading_named(tmp_path, short_sim_drive, capsys):
    from imunav.cli import main
    from imunav.sim import simulate, write_run

    out = tmp_path / "drive"
    write_run(short_sim_drive, out, formats=("csv",))
    imu_csv = str(out / "csv" / "imu.csv")
    cal_dir = tmp_path / "circles"
    write_run(simulate("circles", seed=3, rate_hz=40, duration_s=60.0), cal_dir,
              formats=("csv",))
    cal = tmp_path / "calibration.json"
    assert main(["calibrate", str(cal_dir / "csv" / "imu.csv"), "-o", str(cal)]) == 0
    capsys.readouterr()
    assert main(["velocity", imu_csv, "-o", str(tmp_path / "v.csv")]) == 0
    text = capsys.readouterr().out
    assert "no GPS: no comparison" in text
    assert "nan" not in text.replace("nan +/- nan m", "") and "n/a" not in text
    # dead reckoning: the default heading is the adaptive filter, and the summary says so
    tcsv = tmp_path / "trajectory.csv"
    gps_csv = str(out / "csv" / "gps.csv")
    assert main(["deadreckon", imu_csv, gps_csv, "--calibration", str(cal), "-o",
                 str(tcsv)]) == 0
    text = capsys.readouterr().out
    assert "heading: adaptive complementary filter (acf) (the default)" in text
    assert "GPS latency" in text
    traj = np.loadtxt(tcsv, delimiter=",", skiprows=1)
    assert np.all((traj[:, 8] > -180.0) & (traj[:, 8] <= 180.0))  # wrapped as written


def test_gps_going_on_after_a_short_imu_recording():
    """The IMU stops while the car still stands; its GPS goes on and finds its straight
    moving segment after the IMU's end (this raised IndexError): no heading alignment,
    a result for the samples there are."""
    t, v, psi, acc, gps = _drive(duration=100.0, turns=False, stop=(-10.0, 20.0))
    imu = t - T0 < 10.0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        res = compare_with_gps(t[imu], v[imu], psi[imu], gps, acc_forward_mps2=acc[imu])
    assert res.e_m.shape == (int(imu.sum()),)
    assert np.nanmax(res.err_m) < 0.5
